// The trials page (trials.html): start and abort a timed run of the cable gripping task,
// and the report: Table 3 (mean step times by mode, reduction, paired t-test), Figure 12
// (box plots), the list of trials and a CSV download. Everything comes from the REST
// routes under /api/v1/trials (docs/trials.md); the token handling is the operator page's.

import { getToken, takeTokenFromUrl, forgetToken, askForToken } from "./auth.js";
import { createRest, apiUrl, ApiError } from "./api.js";

const POLL_MS = 1000;
const ROWS = ["approaching", "seizing", "displacing", "total"];
const $ = (id) => document.getElementById(id);

let pollTimer = null;
let lastKey = null; // what the current trial looked like at the last poll
let figureUrl = null;
let polling = false;
let pollFailed = false; // the message line shows a polling error, to clear once it works

const rest = createRest({
  getToken,
  onUnauthorized: () => {
    stop();
    forgetToken();
    askForToken("The backend refused this token: paste a valid one.", start);
  },
});

// -- formatting ------------------------------------------------------------------------
const seconds = (v) => (v === null || v === undefined ? "–" : v.toFixed(2));
const percent = (v) => (v === null || v === undefined ? "–" : `${v.toFixed(2)} %`);
const pValue = (p) => (p === null || p === undefined ? "–" : p < 0.001 ? "< 0.001" : p.toFixed(3));
const when = (epoch) => new Date(epoch * 1000).toLocaleString();

function cell(row, text, className) {
  const td = document.createElement("td");
  td.textContent = text; // user text (names, notes) is never parsed as HTML
  if (className) td.className = className;
  row.append(td);
  return td;
}

function message(text, kind = "") {
  const line = $("trials-message");
  line.textContent = text;
  line.dataset.kind = kind;
}

function failed(err) {
  if (err instanceof ApiError && err.status === 401) return; // the token form is up
  message(err instanceof ApiError ? err.detail : String(err), "error");
}

// -- Table 3 ---------------------------------------------------------------------------
function showReport(report) {
  const body = $("table3-body");
  body.replaceChildren();
  for (const step of ROWS) {
    const row = report.rows.find((r) => r.step === step);
    const tr = document.createElement("tr");
    tr.dataset.step = step;
    if (step === "total") tr.className = "total";
    cell(tr, step);
    cell(tr, seconds(row.mean_conventional_s));
    cell(tr, seconds(row.mean_assisted_s));
    cell(tr, percent(row.reduction_pct));
    cell(tr, pValue(row.p) + (row.significant ? " *" : ""));
    body.append(tr);
  }
  const notes = [
    `${report.n_pairs} (operator, set) pair(s) complete in both modes; paired t-test, ` +
      `* p < ${report.alpha}.`,
  ];
  if (report.note) notes.push(report.note + ".");
  if (report.unpaired || report.superseded) {
    notes.push(
      `Left out: ${report.unpaired} complete trial(s) without the other mode, ` +
        `${report.superseded} superseded by a later run.`,
    );
  }
  $("table3-notes").textContent = notes.join(" ");
}

// -- the list --------------------------------------------------------------------------
function showTrials(trials) {
  const body = $("trials-list");
  body.replaceChildren();
  for (const t of [...trials].reverse()) {
    const tr = document.createElement("tr");
    tr.dataset.status = t.status;
    tr.dataset.id = t.id;
    cell(tr, String(t.id));
    cell(tr, t.operator, "text");
    cell(tr, String(t.set_index));
    cell(tr, t.mode, "text");
    cell(tr, t.source, "text");
    cell(tr, t.status === "running" ? `running: ${t.step}` : t.status, "text");
    cell(tr, when(t.started_at), "text");
    for (const v of [t.approaching_s, t.seizing_s, t.displacing_s, t.total_s]) cell(tr, seconds(v));
    cell(tr, t.notes, "text");
    body.append(tr);
  }
}

// -- the figure and downloads ------------------------------------------------------------
// <img src> and <a href> cannot send the bearer token, so files are fetched and handed
// over as blob URLs.
async function fetchBlob(path) {
  const res = await fetch(apiUrl(path), {
    headers: { Authorization: `Bearer ${getToken()}` },
    cache: "no-store",
  });
  if (!res.ok) {
    let detail = `${res.status} ${res.statusText}`;
    try {
      detail = (await res.json()).detail ?? detail;
    } catch {
      /* not JSON */
    }
    throw new ApiError(res.status, `http_${res.status}`, detail);
  }
  return res.blob();
}

async function showFigure() {
  const blob = await fetchBlob("/trials/boxplot.svg");
  const img = $("boxplot");
  if (figureUrl) URL.revokeObjectURL(figureUrl);
  figureUrl = URL.createObjectURL(blob);
  img.src = figureUrl;
}

async function download(path, filename) {
  try {
    const url = URL.createObjectURL(await fetchBlob(path));
    const a = document.createElement("a");
    a.href = url;
    a.download = filename;
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  } catch (err) {
    failed(err);
  }
}

// -- the current trial -----------------------------------------------------------------
function showCurrent(trial) {
  const box = $("trial-current");
  box.dataset.state = trial ? "running" : "idle";
  $("btn-trial-abort").disabled = !trial;
  $("btn-trial-start").disabled = Boolean(trial);
  $("btn-trial-start").title = trial ? "a trial is running: finish or abort it first" : "";
  const steps = trial ? ["approaching", "seizing", "displacing"] : [];
  for (const span of $("trial-steps").children) {
    const i = steps.indexOf(span.dataset.step);
    const now = trial ? steps.indexOf(trial.step) : -1;
    span.dataset.state = i < 0 ? "" : i < now ? "done" : i === now ? "now" : "";
  }
  if (!trial) {
    $("trial-current-title").textContent = "No trial running";
    $("trial-current-detail").textContent = "Start one; the switch events then time its steps.";
    return;
  }
  const elapsed = Math.max(0, Date.now() / 1000 - trial.started_at);
  $("trial-current-title").textContent =
    `#${trial.id} ${trial.operator}, set ${trial.set_index}, ${trial.mode}: ${trial.step}`;
  $("trial-current-detail").textContent = `running for ${elapsed.toFixed(0)} s, ` +
    `approaching ${seconds(trial.approaching_s)} s, seizing ${seconds(trial.seizing_s)} s`;
}

// The list changes with every step; the table and the figure only when a trial ends
// (running trials do not count), and drawing the figure is the backend's slowest answer.
async function refresh({ report }) {
  const [trials, table] = await Promise.all([
    rest.get("/trials"),
    report ? rest.get("/trials/report") : null,
  ]);
  showTrials(trials);
  if (table) {
    showReport(table);
    await showFigure();
  }
}

async function poll() {
  if (polling) return; // a slow answer must not pile up requests
  polling = true;
  try {
    const trial = await rest.get("/trials/current");
    showCurrent(trial);
    const key = trial ? `${trial.id}:${trial.step}` : "none";
    if (key !== lastKey) {
      const first = lastKey === undefined;
      await refresh({ report: first || trial === null });
      if (!first && lastKey !== "none" && trial === null) {
        message("The trial ended: the report is updated.", "ok");
      }
      lastKey = key; // only once shown: a failed refresh is tried again at the next poll
    }
    if (pollFailed) message("");
    pollFailed = false;
    document.body.dataset.ready = "true";
  } catch (err) {
    pollFailed = true;
    failed(err);
  } finally {
    polling = false;
  }
}

function stop() {
  clearInterval(pollTimer);
  pollTimer = null;
}

function start() {
  stop();
  lastKey = undefined; // the first poll loads everything
  poll();
  pollTimer = setInterval(poll, POLL_MS);
}

// -- wiring ----------------------------------------------------------------------------
$("trial-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const form = new FormData(ev.target);
  const body = {
    operator: String(form.get("operator")).trim(),
    set_index: Number(form.get("set_index")),
    mode: form.get("mode"),
    notes: String(form.get("notes") ?? ""),
  };
  try {
    const trial = await rest.post("/trials/start", body);
    message(`Trial #${trial.id} started: approaching until the jaw opens.`, "ok");
    await poll();
  } catch (err) {
    failed(err);
  }
});

$("btn-trial-abort").addEventListener("click", async () => {
  try {
    const trial = await rest.post("/trials/abort", { reason: $("abort-reason").value.trim() });
    $("abort-reason").value = "";
    message(`Trial #${trial.id} aborted.`, "ok");
    await poll();
  } catch (err) {
    failed(err);
  }
});

$("btn-trials-csv").addEventListener("click", () => download("/trials/export.csv", "uw3hil-trials.csv"));
$("btn-figure-svg").addEventListener("click", () => download("/trials/boxplot.svg", "uw3hil-fig12.svg"));
$("btn-figure-png").addEventListener("click", () => download("/trials/boxplot.png", "uw3hil-fig12.png"));

if (takeTokenFromUrl()) start();
else askForToken("Paste the access token for this station.", start);

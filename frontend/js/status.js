// What the operator reads: the status bar, the joint bars (with the jog buttons either
// side), the clearance while jogging, the fault banner, the link-lost banner and the
// motion progress. Text is only written when it changes, so 25 state messages a second
// cost little and nothing flickers.

import { app, CAMERAS, holder, myName } from "./store.js";
import {
  capitalize, deg, describe, finite, h, num, RAD_TO_DEG, setHidden, setLine, setText, solidName,
} from "./format.js";
import { JOINT_KEYS } from "./jog.js";

const $ = (id) => document.getElementById(id);
const rows = [];
// A jog slowed by a few per cent is not worth the operator's eye (the line would flicker
// between two texts at the slowdown distance's edge); the tooltip has the exact scale.
const SLOWED_SHOWN = 0.9;

function stat(id, text, level = "") {
  const el = $(id);
  setText(el.querySelector(".v"), text);
  if ((el.dataset.level ?? "") !== level) el.dataset.level = level;
}

// A row for every joint with jog keys exists from the start, so the jog buttons are there
// before the first state; a joint the state lists beyond those gets its row then.
export function buildJointRows() {
  for (let i = 0; i < JOINT_KEYS.length; i += 1) addJointRow(i);
}

function addJointRow(i) {
  const container = $("joint-bars");
  const n = i + 1;
  const [plusKey, minusKey] = JOINT_KEYS[i] ?? [];
  const jog = (dir, sign, key) => h("button", {
    class: "jog", type: "button", "data-joint": String(n), "data-dir": dir,
    title: `Joint ${n} ${sign} while held${key ? ` (${key})` : ""}`, "aria-label": `Joint ${n} ${sign}`,
  }, sign);
  const row = {
    el: h("div", { class: "joint-row", "data-joint": String(n) }),
    name: h("span", { class: "jname" }, ""),
    value: h("span", { class: "jval" }, "–"),
    speed: h("span", { class: "jvel" }, ""),
    badge: h("span", { class: "jbadge" }, "AT LIMIT"),
    soft: h("div", { class: "soft", style: "left: 0; width: 100%" }),
    marker: h("div", { class: "pos", hidden: "" }),
    lo: h("span", { class: "lim lo" }, ""),
    hi: h("span", { class: "lim hi" }, ""),
  };
  const head = h("div", { class: "joint-head" }, h("span", { class: "jn" }, `J${n}`), row.name,
    row.badge, row.value, row.speed);
  const track = h("div", { class: "track" }, row.soft, row.lo, row.hi, row.marker);
  row.el.append(jog("-1", "−", minusKey), h("div", { class: "joint-bar" }, head, track), jog("+1", "+", plusKey));
  container.append(row.el);
  rows.push(row);
}

function wrapAngle(rad) {
  return Math.atan2(Math.sin(rad), Math.cos(rad));
}

function renderJoint(row, joint) {
  const continuous = !finite(joint.lower_rad) || !finite(joint.upper_rad);
  const lower = continuous ? -Math.PI : joint.lower_rad;
  const upper = continuous ? Math.PI : joint.upper_rad;
  const frac = (x) => Math.min(1, Math.max(0, (x - lower) / (upper - lower)));
  const pos = continuous ? wrapAngle(joint.position_rad) : joint.position_rad;
  const softLo = finite(joint.soft_lower_rad) ? frac(joint.soft_lower_rad) : 0;
  const softHi = finite(joint.soft_upper_rad) ? frac(joint.soft_upper_rad) : 1;
  setText(row.name, (joint.name ?? "").replaceAll("_", " "));
  setText(row.value, deg(joint.position_rad));
  setText(row.speed, `${num((joint.velocity_rad_s ?? 0) * RAD_TO_DEG, 1)}°/s`);
  setText(row.lo, continuous ? "−180° · continuous" : `${num(lower * RAD_TO_DEG)}°`);
  setText(row.hi, `${num(upper * RAD_TO_DEG)}°`);
  row.soft.style.left = `${softLo * 100}%`;
  row.soft.style.width = `${Math.max(0, softHi - softLo) * 100}%`;
  row.marker.hidden = !finite(pos); // no feedback yet: no position to show
  if (finite(pos)) row.marker.style.left = `${frac(pos) * 100}%`;
  row.el.classList.toggle("at-limit", !!joint.at_limit);
  row.el.title = `${joint.name}: hard limits ${deg(lower, 0)} … ${deg(upper, 0)}, `
    + `soft ${deg(joint.soft_lower_rad, 0)} … ${deg(joint.soft_upper_rad, 0)}, `
    + `max ${num(joint.max_velocity_rad_s * RAD_TO_DEG)}°/s`;
}

const levelOf = (value, good, bad) => (good.includes(value) ? "ok" : bad.includes(value) ? "bad" : "warn");

export function renderState(state) {
  const c = state.controller ?? {};
  stat("status-controller", c.state ?? "no feedback", levelOf(c.state, ["ENABLED"], ["ESTOP", "FAULT"]));
  $("status-controller").title = `Arm controller: ${c.state ?? "no feedback"}${c.mode ? `, mode ${c.mode}` : ""}`
    + `${c.fault_code && c.fault_code !== "NONE" ? `, fault ${c.fault_code}` : ""}`;
  stat("status-mode", capitalize(state.mode ?? "–"));
  stat("status-activity", capitalize(state.activity ?? "–"), state.activity === "hold" ? "" : "active");
  renderCanLink(state.link ?? {});
  const loop = state.loop ?? {};
  const jitterDigits = loop.jitter_ms_p99 < 1 ? 2 : 1;
  if (loop.status === "gone") stat("status-loop", "gone", "bad"); // the loop process is not there
  else stat("status-loop", `${num(loop.rate_hz)} Hz · ${num(loop.jitter_ms_p99, jitterDigits)} ms · ${num(loop.overruns)}`,
    loop.overruns > 0 ? "warn" : "");
  const cams = state.cameras ?? {};
  const camText = CAMERAS.map((n) => `${n[0].toUpperCase()} ${cams[n]?.status ?? "–"} ${num(cams[n]?.age_ms)}`);
  stat("status-cameras", camText.join(" · "),
    CAMERAS.every((n) => cams[n]?.status === "live") ? "ok" : "warn");
  const who = holder();
  stat("status-control", who ? (who === myName() ? `${who} (me)` : who) : "free", who === myName() ? "ok" : "");

  const joints = state.joints ?? [];
  while (rows.length < joints.length) addJointRow(rows.length);
  joints.forEach((joint, i) => renderJoint(rows[i], joint));
  const g = state.gripper ?? {};
  setText($("jaw-state"), `${(g.jaw_state ?? "–").toLowerCase()} · ${num((g.jaw_opening_m ?? NaN) * 1000)} mm`);
  setText($("tool-state"), `${(g.tool_state ?? "–").toLowerCase()}${finite(g.tool_opening) ? ` · ${num(g.tool_opening * 100)} % open` : ""}`);
  renderClearance(state);

  const fault = describe(state.fault);
  setHidden($("fault-banner"), !fault);
  setText($("fault-text"), fault ? `Fault${busNow(state)}: ${fault}` : "");
  setText($("fault-hint"), fault ? (state.hint ?? "") : "");
  setLine($("hint"), !fault && state.hint ? `Next: ${state.hint}` : "");
  renderMotion(state);
}

// The CAN link cell: the CAN controller's error state word (ERROR-ACTIVE, ERROR-WARNING,
// ERROR-PASSIVE, BUS-OFF) on its label line, and the feedback's status with its age, or
// with the error frames seen once there are any (the tooltip has both, and the counters).
function renderCanLink(link) {
  const word = link.bus_state ?? "–";
  let level = levelOf(link.status, ["ok"], ["down"]);
  if (word === "BUS-OFF") level = "bad";
  else if (level === "ok" && word !== "ERROR-ACTIVE") level = "warn";
  const el = $("status-link");
  const label = el.querySelector(".k");
  setText(label, `CAN link · ${word}`);
  if (label.dataset.short !== `CAN ${word}`) label.dataset.short = `CAN ${word}`; // narrow screens
  const unusual = word === "ERROR-ACTIVE" || word === "–" ? "" : word; // beside the icon
  if (label.dataset.word !== unusual) label.dataset.word = unusual;
  const tail = link.error_frames ? `${num(link.error_frames)} err` : `${num(link.feedback_age_ms)} ms`;
  stat("status-link", `${link.status ?? "–"} · ${tail}`, level);
  const counters = Number.isFinite(link.tx_errors) ? `, tx errors ${link.tx_errors}, rx errors ${link.rx_errors}` : "";
  const title = `CAN link to the arm controller: ${link.status ?? "–"}, feedback age `
    + `${num(link.feedback_age_ms)} ms${link.detail ? ` (${link.detail})` : ""}; `
    + `CAN controller ${word}, ${num(link.error_frames ?? 0)} error frames${counters}`;
  if (el.title !== title) el.title = title;
}

// A fault of the bus says what the bus is now: the operator waits for it to be back.
const BUS_FAULTS = ["bus_off", "bus_error_passive"];
function busNow(state) {
  const link = state.link ?? {};
  if (!BUS_FAULTS.includes(state.fault_code) || !link.bus_state) return "";
  return ` (CAN bus now ${link.bus_state}, ${num(link.error_frames ?? 0)} error frames)`;
}

// While jogging, the clearance takes the jog card's reason line (which then only says "hold
// a button to move"): the card keeps its height, and the joint rows under the operator's
// finger never move. The whole of it, the nearest pair too, is in the tooltip.
function renderClearance(state) {
  const line = clearanceLine(state.clearance, state.activity);
  const el = $("clearance");
  setHidden($("jog-reason"), line !== null);
  setHidden(el, line === null);
  if (!line) return;
  setText(el, line.text);
  if (el.title !== line.title) el.title = line.title;
  if ((el.dataset.level ?? "") !== line.level) el.dataset.level = line.level;
}

// The nearest two solids and their distance, or what the clearance guard does about the
// pair that slows the jog; null when not jogging (the backend reports the clearance while
// tele-operating only, and a jog with nothing within the guard's reach has no pair).
export function clearanceLine(clearance, activity) {
  if (activity !== "teleop") return null;
  if (!clearance) return { text: "Nearest: nothing near", title: "Nothing near the arm", level: "" };
  const [arm, other] = clearance.bodies ?? [];
  const mm = `${num(clearance.distance_mm)} mm`;
  const nearest = `Nearest: ${solidName(arm)} – ${solidName(other)} ${mm}`;
  const scale = clearance.scale;
  const by = clearance.slowed_by ?? [arm, other];
  const pair = `${solidName(by[0])} – ${solidName(by[1])}`;
  const exact = scale > 0 ? `slowed ×${num(scale, 3)} by ${pair}` : `stopped by ${pair}`;
  const title = `${nearest}; ${scale < 1 ? exact : "not slowed"}`;
  if (!(scale < SLOWED_SHOWN)) return { text: nearest, title, level: "" };
  // The distance is the nearest pair's: said only when that is the pair that slows the jog.
  const same = by[0] === arm && by[1] === other;
  const near = same ? `${mm} from ${solidName(by[1])}` : `near ${solidName(by[1])}`;
  const text = scale > 0 ? `Slowed ×${num(scale, scale < 0.1 ? 2 : 1)}, ${near}` : `Stopped ${near} — back out`;
  return { text, title, level: scale > 0 ? "warn" : "bad" };
}

function renderMotion(state) {
  const bar = $("motion-progress");
  const m = state.motion;
  const value = m ? Math.min(1, Math.max(0, m.progress ?? 0)) : 0;
  if (Math.abs(bar.value - value) > 1e-4) bar.value = value;
  bar.dataset.active = m ? "true" : "false";
  let text = "No motion";
  if (m) {
    text = `Moving ${num(m.elapsed_s, 1)} of ${num(m.duration_s, 1)} s (${num(value * 100)} %)`;
  } else if (state.last_result) {
    const r = state.last_result;
    text = r.reached ? `Last path: reached, error ${num(r.position_error_mm, 1)} mm` : "Last path: stopped before the goal";
  }
  setText($("motion-text"), text);
}

export function renderMe(me) {
  stat("status-role", me ? `${me.name} · ${me.role}` : "–");
}

export function renderLink(up, info = {}) {
  stat("status-backend", up ? "connected" : info.delayMs ? "lost" : "connecting…", up ? "ok" : "bad");
  setHidden($("link-lost"), up || !info.delayMs);
  if (!up && info.delayMs) {
    setText($("link-lost-detail"), `Reconnecting (attempt ${info.attempt}, next in ${num(info.delayMs / 1000, 1)} s).`);
  }
  document.body.classList.toggle("link-down", !up);
}

// Which instant a frame's age counts from: the camera's own capture time where the source
// stamps its frames, else the frame's arrival at the backend (state.cameras.*.time_source).
const AGE_FROM = {
  camera: [" since capture", "age since the camera captured the frame (its own time stamp)"],
  receipt: [" since arrival", "age since the frame reached the backend: this source gives no capture time"],
};

// The age, then where it counts from (its own span: a narrow view leaves that out).
function renderAge(el, text, from) {
  if (!el.firstChild || el.firstChild.nodeType !== Node.ELEMENT_NODE) {
    el.replaceChildren(h("span", { class: "age-text" }), h("span", { class: "age-from" }));
  }
  setText(el.firstChild, text);
  setText(el.lastChild, from);
}

// Frame ages change between frames too, so they tick on a timer rather than on messages.
// A view whose frame is older than the age limit is marked stale (data-stale on its
// figure): nothing fresh has come, what it shows is the past.
export function tick(views) {
  for (const name of CAMERAS) {
    const view = views[name];
    const age = view.frameAgeMs();
    const stale = view.isStale();
    const el = $(`age-${name}`);
    const [from, why] = AGE_FROM[app.state?.cameras?.[name]?.time_source] ?? ["", ""];
    renderAge(el, age === null ? "no video" : `${stale ? "STALE · " : ""}frame age ${num(age)} ms`, from);
    if (el.title !== why) el.title = why;
    const level = age === null || stale ? "bad" : age > view.maxAgeMs() / 2 ? "warn" : "";
    if ((el.dataset.level ?? "") !== level) el.dataset.level = level;
    const figure = view.canvas.closest("figure");
    if (figure && figure.dataset.stale !== String(stale)) figure.dataset.stale = String(stale);
    if (view.drawnStale !== (stale && view.bitmap !== null)) view.invalidate(); // dim it, or not
  }
  const recent = app.stats.glass_ms.slice(-100).sort((a, b) => a - b);
  stat("status-glass", recent.length ? `${num(recent[recent.length >> 1])} ms` : "–");
}

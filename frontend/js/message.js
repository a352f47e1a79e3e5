// The transient message line in the action bar: command results and refusals, with the
// backend's own detail text. Errors stay longer than confirmations; a newer message replaces
// an older one so the line never grows.

const INFO_MS = 4000;
const ERROR_MS = 9000;
let timer = null;

export function showMessage(text, kind = "info", ms = kind === "error" ? ERROR_MS : INFO_MS) {
  const el = document.getElementById("message");
  if (!el) return;
  el.textContent = text;
  el.dataset.kind = kind;
  el.setAttribute("role", kind === "error" ? "alert" : "status");
  clearTimeout(timer);
  timer = setTimeout(() => {
    el.textContent = "";
    delete el.dataset.kind;
  }, ms);
}

// `what` names the command, so "Go refused (409): the arm is busy" reads on its own.
export function showError(what, err) {
  const status = err?.status ? ` (${err.status})` : "";
  const detail = err?.detail ?? err?.message ?? String(err);
  showMessage(`${what} refused${status}: ${detail}`, "error");
}

// Formatting for the operator: SI inside, degrees and millimetres on screen. Numbers use a
// real minus sign and fixed decimals so columns of values do not jitter.

export const RAD_TO_DEG = 180 / Math.PI;
const MINUS = "\u2212";

export const finite = (x) => typeof x === "number" && Number.isFinite(x);

export function num(x, digits = 0) {
  if (!finite(x)) return "–";
  const s = x.toFixed(digits);
  return s.startsWith("-") ? MINUS + s.slice(1) : s;
}

export function signed(x, digits = 0) {
  if (!finite(x)) return "–";
  const s = num(x, digits);
  return x >= 0 ? "+" + s : s;
}

export const deg = (rad, digits = 1) => (finite(rad) ? `${signed(rad * RAD_TO_DEG, digits)}°` : "–");
export const mm = (m, digits = 0) => (finite(m) ? `${num(m * 1000, digits)} mm` : "–");

export function setText(el, text) {
  if (el && el.textContent !== text) el.textContent = text;
}

// For one-line fields that may cut their text off: the whole text stays in the tooltip.
export function setLine(el, text) {
  setText(el, text);
  if (el && el.title !== text) el.title = text;
}

export function setHidden(el, hidden) {
  if (el && el.hidden !== hidden) el.hidden = hidden;
}

// Disable a button and say why, both as a tooltip and (where given) in a visible line:
// a touch screen has no hover, so the tooltip alone would not reach the operator.
export function setEnabled(button, enabled, why = "") {
  if (!button) return;
  if (button.disabled === enabled) button.disabled = !enabled;
  const base = button.dataset.title ?? (button.dataset.title = button.title || "");
  const title = enabled || !why ? base : `${base} — unavailable: ${why}`;
  if (button.title !== title) button.title = title;
}

// Small element builder for the few places that build DOM (joint rows, info lists).
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "class") el.className = value;
    else if (key === "dataset") Object.assign(el.dataset, value);
    else el.setAttribute(key, value);
  }
  for (const child of children.flat()) {
    if (child !== null && child !== undefined) el.append(child);
  }
  return el;
}

// A fault may be a string or an object, depending on where it was raised.
export function describe(value) {
  if (value === null || value === undefined) return "";
  if (typeof value === "string") return value;
  return value.reason ?? value.detail ?? value.message ?? value.text ?? JSON.stringify(value);
}

// A solid's name as the backend gives it (a URDF link, a site part) in plain words:
// "wrist_roll_link" reads "wrist roll link", "bucket_wall_-y" "bucket wall -y".
export const solidName = (name) => (name ?? "–").replaceAll("_", " ");

export const capitalize = (s) => (s ? s[0].toUpperCase() + s.slice(1) : s);

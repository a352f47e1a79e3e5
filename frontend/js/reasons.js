// Why a command is not available right now, in the operator's words. One place, so the
// buttons, the keyboard and the gamepad all give the same answer. An empty string means
// "available"; the backend still has the last word and its refusals are shown as they come.

import { app, holder, iHoldControl, mayOperate, myRole } from "./store.js";
import { finite, num, solidName } from "./format.js";

export function commandReason() {
  if (!app.linkUp) return "no link to the backend";
  if (!mayOperate()) return `${myRole() ?? "this"} login: watch and stop only`;
  if (!iHoldControl()) return holder() ? `${holder()} has control: ask for it` : "take control first";
  return "";
}

export function readyReason() {
  const state = app.state;
  if (state?.fault) return "clear the fault with Enable / reset";
  const controller = state?.controller?.state;
  if (controller && controller !== "ENABLED") return `controller ${controller}: press Enable / reset`;
  return "";
}

const busy = () => (app.state?.activity && app.state.activity !== "hold") || app.state?.motion;

export function planReason() {
  return commandReason()
    || (!app.target ? "place all six points first" : "")
    || (app.state?.mode !== "assist" ? "switch to Assist mode" : "")
    || (busy() ? "the arm is moving: wait, or STOP" : "");
}

export function goReason() {
  return commandReason()
    || (app.refused ? "the path was refused" : "") // the path panel says what to do
    || (!app.state?.pending_plan ? "preview a path first" : "")
    // A plan made elsewhere (or before a reload) has no path on this screen: never run
    // something the operator has not seen.
    || (!app.preview ? "preview the path on this screen first" : "")
    || (app.state?.mode !== "assist" ? "switch to Assist mode" : "")
    || readyReason()
    || (busy() ? "the arm is moving: wait, or STOP" : "");
}

export function jogReason() {
  return commandReason()
    || (app.state?.mode !== "teleop" ? "switch to Teleop mode to jog" : "")
    || readyReason()
    || (app.state?.activity === "assist" ? "an assisted motion is running: STOP it first" : "");
}

export function describeRefusal(what, err) {
  const status = err?.status ? ` (${err.status})` : "";
  return `${what} refused${status}: ${err?.detail ?? err?.message ?? String(err)}`;
}

// A path refused as too close (the answer's `collision`), in plain words: the two solids,
// how near and where along the path (the stretch drawn red on the views).
export function describeCollision(collision) {
  const [arm, other] = (collision.bodies ?? []).map(solidName);
  const nearest = num(Math.max(collision.clearance_mm, 0));
  return `Path refused: ${arm} would come within ${nearest} mm of ${other}`
    + ` (margin ${num(collision.margin_mm)} mm), ${whereOnPath(collision)}.`;
}

function whereOnPath({ samples, stretch_s: stretch, fraction }) {
  const duration = samples?.at(-1)?.t_s;
  if (!(duration > 0) || !finite(stretch?.[0]) || !finite(stretch?.[1])) {
    return `at ${num(fraction * 100)} % of the path`;
  }
  const pct = (t) => num((100 * t) / duration);
  return `from ${pct(stretch[0])} % to ${pct(stretch[1])} % of the path`;
}

// What to do about it: the path cannot be pushed through, only another one planned. One
// short line: the card's height is fixed, and the views show where (the red stretch).
export const COLLISION_ADVICE = "Move the target or approach from elsewhere.";

// Which taps a refused estimate asks to place again (the answer's `redo`, likeliest
// first), in plain words; the views ring the same markers.
export function describeRedo(redo) {
  if (!Array.isArray(redo) || !redo.length) return "";
  const view = ({ camera, tap }) => `${tap.toUpperCase()} in the ${camera} view`;
  const [first, ...others] = redo;
  const rest = others.length ? ` (or ${others.map(view).join(", or ")})` : "";
  return `Place again: ${view(first)}${rest}.`;
}

// Why a command is not available right now, in the operator's words. One place, so the
// buttons, the keyboard and the gamepad all give the same answer. An empty string means
// "available"; the backend still has the last word and its refusals are shown as they come.

import { app, holder, iHoldControl, mayOperate, myRole } from "./store.js";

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

// The control lock (take, release, hand over), the mode switch, tool possession and
// Enable. Buttons show the server's state, never a guess: a press sends the request and
// the next state message moves the toggle.

import { app, holder, iHoldControl, mayOperate, myName } from "./store.js";
import { num, setEnabled, setHidden, setLine, setText } from "./format.js";
import { showError, showMessage } from "./message.js";
import { commandReason } from "./reasons.js";

const $ = (id) => document.getElementById(id);
const DEFAULT_HANDOVER_S = 10;

export class Controls {
  constructor(rest) {
    this.rest = rest;
    this.busy = new Set(); // requests in flight, by button id: no double sends
    this.click("btn-control", () => this.toggleControl());
    this.click("btn-request-control", () => this.call("btn-request-control", "Asking for control",
      () => rest.post("/control/request", {}), "Asked for control."));
    this.click("btn-handover-release", () => this.handOver());
    this.click("btn-handover-deny", () => this.call("btn-handover-deny", "Deny",
      () => rest.post("/control/deny", {}), "Hand-over denied."));
    this.click("mode-teleop", () => this.setMode("teleop"));
    this.click("mode-assist", () => this.setMode("assist"));
    this.click("tool-possession", () => this.toggleTool());
    for (const id of ["btn-enable", "btn-fault-enable"]) {
      this.click(id, () => this.call(id, "Enable", () => rest.post("/enable", {}, { timeoutMs: 8000 }),
        "Enable sent: the controller resets and enables; nothing moves by itself."));
    }
  }

  click(id, fn) {
    $(id).addEventListener("click", fn);
  }

  async call(id, what, request, done) {
    if (this.busy.has(id)) return null;
    this.busy.add(id);
    this.render();
    try {
      const answer = await request();
      if (done) showMessage(done);
      return answer ?? true;
    } catch (err) {
      if (err.status !== 401) showError(what, err);
      return null;
    } finally {
      this.busy.delete(id);
      this.render();
    }
  }

  toggleControl() {
    if (iHoldControl()) {
      this.call("btn-control", "Release control", () => this.rest.post("/control/release", {}),
        "Control released: this station now only watches (STOP still works).");
    } else {
      this.call("btn-control", "Take control", () => this.rest.post("/control/acquire", {}),
        "You have control.");
    }
  }

  handOver() {
    const to = app.state?.control?.handover_request?.from;
    if (!to) return;
    this.call("btn-handover-release", "Hand-over", () => this.rest.post("/control/release", { to }),
      `Control handed to ${to}.`);
  }

  setMode(mode) {
    if (app.state?.mode === mode) return;
    this.call(`mode-${mode}`, "Mode switch", () => this.rest.put("/mode", { mode }),
      `Mode ${mode}: the arm holds until you command it.`);
  }

  // The goal moves with the tool's length (eq. 5); assist.js estimates again when the
  // state shows the change.
  toggleTool() {
    const holding = !app.state?.holding_tool;
    this.call("tool-possession", "Tool possession",
      () => this.rest.put("/tool-possession", { holding_tool: holding }),
      holding ? "Holding the tool: goals back off by the tool's length too." : "Not holding the tool.");
  }

  render() {
    const state = app.state;
    const control = state?.control ?? {};
    const who = holder();
    const mine = iHoldControl();
    const me = myName();
    const request = control.handover_request ?? null;

    setLine($("control-holder"), !app.linkUp ? "Control: ? (no link)"
      : mine ? "Control: you" : who ? `Control: ${who}${control.holder_role ? ` (${control.holder_role})` : ""}` : "Control: free");
    $("control-holder").dataset.level = mine ? "ok" : who ? "other" : "";

    const controlButton = $("btn-control");
    setText(controlButton, mine ? "Release control" : "Take control");
    controlButton.classList.toggle("active", mine);
    const controlWhy = !app.linkUp ? "no link to the backend"
      : !mayOperate() ? "this login may only watch and stop"
      : who && !mine ? `${who} holds it` : this.busy.has("btn-control") ? "waiting for the backend" : "";
    setEnabled(controlButton, !controlWhy, controlWhy);

    // Asking is only meaningful when someone else holds it.
    const askButton = $("btn-request-control");
    const canAsk = app.linkUp && mayOperate() && who && !mine;
    setHidden(askButton, !canAsk);
    const asked = request?.from === me;
    setText(askButton, asked ? `Asked ${who}…` : `Ask ${who ?? "holder"} for control`);
    setEnabled(askButton, canAsk && !asked && !this.busy.has("btn-request-control"),
      asked ? "already asked; granted when they release or do not answer" : "");

    let reason = "";
    if (app.linkUp && !mayOperate()) reason = "Watching only: STOP and E-STOP work from here.";
    else if (asked) reason = `Waiting for ${who}: granted when they release, or ${this.countdown(request)}.`;
    else if (app.linkUp && !who) reason = "Take control to command the arm.";
    setLine($("control-reason"), reason);

    const prompt = mine && request && request.from !== me;
    setHidden($("handover-prompt"), !prompt);
    if (prompt) {
      setText($("handover-text"), `${request.from} asks for control. If you do not answer, it is handed over ${this.countdown(request)}.`);
      setText($("btn-handover-release"), `Release to ${request.from}`);
    }

    const why = commandReason();
    for (const mode of ["teleop", "assist"]) {
      const button = $(`mode-${mode}`);
      const on = state?.mode === mode;
      if (button.getAttribute("aria-pressed") !== String(on)) button.setAttribute("aria-pressed", String(on));
      setEnabled(button, !why && !this.busy.has(button.id), why);
    }
    const tool = $("tool-possession");
    const holding = !!state?.holding_tool;
    if (tool.getAttribute("aria-pressed") !== String(holding)) tool.setAttribute("aria-pressed", String(holding));
    setText(tool, holding ? "Holding tool" : "No tool");
    setEnabled(tool, !why && !this.busy.has(tool.id), why);

    for (const id of ["btn-enable", "btn-fault-enable"]) {
      setEnabled($(id), !why && !this.busy.has(id), why);
    }
    setLine($("mode-reason"), why ? `Mode, tool and Enable: ${why}.` : "");
  }

  // The backend says how long is left (granted_in_s); docs/api.md only promises `at`.
  countdown(request) {
    let left = request.granted_in_s;
    if (!Number.isFinite(left)) {
      const timeout = app.hello?.limits?.handover_timeout_s ?? DEFAULT_HANDOVER_S;
      const now = app.state?.time ?? Date.now() / 1000;
      left = Math.max(0, (request.at ?? now) + timeout - now);
    }
    return `in ${num(left)} s`;
  }
}

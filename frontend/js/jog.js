// Hold-to-move tele-operation from the on-screen buttons, the keyboard and a gamepad.
// Every input is a "hold" (a joint and an amount in −1..1, or a valve and an action);
// while any hold exists one teleop message goes out at once and then every 100 ms, well
// inside the backend's 0.3 s deadman. When the last hold ends, one all-zero message goes
// out and sending stops. A hold ended by STOP, blur, a hidden page, a lost link, a gamepad
// that went away or a refusal stays dead until the finger, key or stick is let go, so
// nothing starts again by itself.

import { app } from "./store.js";
import { setEnabled, setLine } from "./format.js";
import { showMessage } from "./message.js";
import { jogReason } from "./reasons.js";

const PERIOD_MS = 100;
const DEADZONE = 0.15;
// The [+, −] keys of joints 1, 2, …: a layout for the left hand (one column per joint,
// + above −), written out as a design choice; a joint beyond it has its buttons only.
export const JOINT_KEYS = [["Q", "A"], ["W", "S"], ["E", "D"], ["R", "F"], ["T", "G"], ["Y", "H"]];
const KEYS = {
  ...Object.fromEntries(JOINT_KEYS.flatMap(([plus, minus], i) => [[`Key${plus}`, [i + 1, 1]], [`Key${minus}`, [i + 1, -1]]])),
  KeyO: ["jaw", "open"], KeyL: ["jaw", "close"], KeyI: ["tool", "open"], KeyK: ["tool", "close"],
};
// The gamepad's sticks and shoulder buttons are a mapping for the hands too, not one per joint.
const PAD_AXES = [[0, 1, 1], [1, 2, -1], [2, 3, 1], [3, 4, -1]]; // [axis, joint, sign]: stick up = +
const PAD_JOINT_BUTTONS = [[7, 5, 1], [6, 5, -1], [5, 6, 1], [4, 6, -1]]; // triggers, bumpers
const PAD_VALVE_BUTTONS = [[3, "jaw", "open"], [0, "jaw", "close"], [2, "tool", "open"], [1, "tool", "close"]];
const PAD_START = 9;

// One velocity per joint the state document lists (a hold needs a state, so it is there).
const jointZeros = () => (app.state?.joints ?? []).map(() => 0);
const zeroCommand = () => ({ type: "teleop", velocities_rad_s: jointZeros(), jaw: "stop", tool: "stop" });
const holdFrom = (a, b) => (typeof a === "number" ? { joint: a, amount: b } : { valve: a, action: b });
const deadzone = (v) => (Math.abs(v) < DEADZONE ? 0 : (Math.sign(v) * (Math.abs(v) - DEADZONE)) / (1 - DEADZONE));

export class Jog {
  constructor(link, { onStop }) {
    this.link = link;
    this.onStop = onStop;
    this.holds = new Map(); // source id -> hold
    this.latched = new Set(); // sources that must be let go before they count again
    this.pointers = new Map(); // pointerId -> button
    this.timer = null;
    this.sentIds = new Set();
    this.padStart = false;
    this.batching = false; // inside a gamepad poll: changes are sent once, at its end
    this.batchChanged = false;
    this.lastRefusal = 0;
    this.speed = document.getElementById("jog-speed");
    this.speed.addEventListener("input", () => this.showSpeed());
    this.showSpeed();
    this.listenButtons();
    this.listenKeys();
    // Focus or the page gone: whatever is still held counts again only once let go (a
    // key's auto-repeat or a pushed stick must not restart motion when they come back).
    const releaseAll = () => this.releaseAll(true);
    window.addEventListener("blur", releaseAll);
    document.addEventListener("visibilitychange", () => document.hidden && releaseAll());
    window.addEventListener("gamepaddisconnected", (ev) => this.padGone(ev.gamepad.index));
    requestAnimationFrame(() => this.pollGamepads());
  }

  showSpeed() {
    setLine(document.getElementById("jog-speed-value"), `${this.speed.value} %`);
  }

  // -- holds → messages -----------------------------------------------------------------
  press(id, hold) {
    if (this.latched.has(id) || this.holds.has(id)) return;
    const why = jogReason();
    if (why) {
      if (performance.now() - this.lastRefusal > 2000) showMessage(`Jog unavailable: ${why}.`, "error");
      this.lastRefusal = performance.now();
      return;
    }
    this.holds.set(id, hold);
    // The timer first: a send that fails releases everything, timer included; made after
    // it, the timer would outlive the holds and send zeros for ever.
    if (!this.timer) this.timer = setInterval(() => this.send(), PERIOD_MS);
    if (this.batching) this.batchChanged = true; // one message for a whole gamepad poll
    else this.send();
  }

  release(id) {
    this.latched.delete(id);
    if (!this.holds.delete(id)) return;
    if (!this.holds.size) this.finish();
    else if (this.batching) this.batchChanged = true;
    else this.send();
  }

  // Ends every hold at once (STOP, blur, link loss, refusal); `latch` keeps the ones still
  // physically held from coming back until they are let go.
  releaseAll(latch = false) {
    for (const [pointerId, button] of this.pointers) {
      button.classList.remove("held");
      if (latch) this.latched.add(`ptr:${pointerId}`);
    }
    if (!latch) this.pointers.clear();
    if (latch) for (const id of this.holds.keys()) this.latched.add(id);
    const had = this.holds.size > 0;
    this.holds.clear();
    if (had) this.finish();
  }

  // A pad that is gone (unplugged, out of range, a flat battery) reports nothing more,
  // not even its stick coming back: its holds end now, latched until they are let go.
  padGone(index) {
    const gone = [...this.holds.keys()].filter((id) => id.startsWith(`pad:${index}:`));
    if (!gone.length) return;
    for (const id of gone) {
      this.holds.delete(id);
      this.latched.add(id);
    }
    if (!this.holds.size) this.finish();
    else if (this.batching) this.batchChanged = true;
    else this.send();
  }

  finish() {
    clearInterval(this.timer);
    this.timer = null;
    this.transmit(zeroCommand());
  }

  command() {
    const joints = app.state?.joints ?? [];
    const fraction = Number(this.speed.value) / 100;
    const sum = joints.map(() => 0);
    const valves = { jaw: new Set(), tool: new Set() };
    for (const hold of this.holds.values()) {
      if (hold.valve) valves[hold.valve].add(hold.action);
      else sum[hold.joint - 1] += hold.amount;
    }
    const velocities = sum.map((s, i) => {
      const max = joints[i]?.max_velocity_rad_s ?? 0;
      return Math.max(-1, Math.min(1, s)) * fraction * max;
    });
    const valve = (set) => (set.size === 1 ? [...set][0] : "stop"); // open + close = stop
    return { type: "teleop", velocities_rad_s: velocities, jaw: valve(valves.jaw), tool: valve(valves.tool) };
  }

  send() {
    if (!this.transmit(this.command())) this.releaseAll(true);
  }

  transmit(message) {
    const id = this.link.send(message);
    if (id === null) return false;
    this.sentIds.add(id);
    if (this.sentIds.size > 50) this.sentIds.delete(this.sentIds.values().next().value);
    return true;
  }

  // A refused teleop (wrong mode, not ready) would be refused ten times a second: stop.
  // Returns true when the error was about one of ours.
  onError(message) {
    if (!this.sentIds.has(message.id)) return false;
    if (this.holds.size) {
      this.releaseAll(true);
      showMessage(`Jog refused: ${message.detail ?? message.error}`, "error");
    }
    return true;
  }

  // Called on every state message: a jog that became impossible ends now.
  onState() {
    const why = jogReason();
    if (why && this.holds.size) {
      this.releaseAll(true);
      showMessage(`Jog stopped: ${why}.`, "error");
    }
    setLine(document.getElementById("jog-reason"), why ? `Jog: ${why}.` : "Hold a button to move; release to stop.");
    for (const button of document.querySelectorAll("button.jog")) setEnabled(button, !why, why);
  }

  // -- inputs -----------------------------------------------------------------------------
  listenButtons() {
    const holdOf = (b) => (b.dataset.valve ? holdFrom(b.dataset.valve, b.dataset.dir) : holdFrom(Number(b.dataset.joint), Number(b.dataset.dir)));
    document.addEventListener("pointerdown", (ev) => {
      const button = ev.target.closest?.("button.jog");
      if (!button || (ev.pointerType === "mouse" && ev.button !== 0)) return;
      ev.preventDefault(); // no focus ring, no text selection, no emulated mouse events
      if (button.disabled) return;
      try {
        button.setPointerCapture(ev.pointerId); // the release arrives even off the button
      } catch {
        return;
      }
      this.pointers.set(ev.pointerId, button);
      button.classList.add("held");
      this.press(`ptr:${ev.pointerId}`, holdOf(button));
      if (!this.holds.has(`ptr:${ev.pointerId}`)) button.classList.remove("held");
    });
    const end = (ev) => {
      const button = this.pointers.get(ev.pointerId);
      if (!button) return;
      this.pointers.delete(ev.pointerId);
      button.classList.remove("held");
      this.release(`ptr:${ev.pointerId}`);
    };
    for (const type of ["pointerup", "pointercancel", "lostpointercapture"]) document.addEventListener(type, end);
    document.addEventListener("contextmenu", (ev) => ev.target.closest?.("button.jog") && ev.preventDefault());
  }

  listenKeys() {
    document.addEventListener("keydown", (ev) => {
      // The stop keys come before any filter: STOP and E-STOP work whatever has focus,
      // the speed slider included. Shift+Space is E-STOP (no browser takes it; Shift+Esc
      // is a browser's task manager on Linux and Windows).
      if (ev.code === "Space" && !ev.ctrlKey && !ev.metaKey && !ev.altKey) {
        ev.preventDefault(); // not also "click" the focused button, nor move a slider
        if (!ev.repeat) this.onStop(ev.shiftKey ? "estop" : "stop");
        return;
      }
      if (ev.target.closest?.("input, textarea, select") || ev.ctrlKey || ev.metaKey || ev.altKey) return;
      const map = KEYS[ev.code];
      if (!map || ev.shiftKey) return;
      ev.preventDefault();
      const id = `key:${ev.code}`;
      if (!ev.repeat) this.latched.delete(id); // a fresh press after blur ate the keyup
      this.press(id, holdFrom(...map));
    });
    document.addEventListener("keyup", (ev) => {
      if (ev.code === "Space") ev.preventDefault();
      if (KEYS[ev.code]) this.release(`key:${ev.code}`);
    });
  }

  pollGamepads() {
    requestAnimationFrame(() => this.pollGamepads());
    const pads = navigator.getGamepads ? navigator.getGamepads() : [];
    let start = false;
    this.batching = true;
    this.batchChanged = false;
    try {
      const present = new Set([...pads].filter((pad) => pad?.connected).map((pad) => pad.index));
      for (const id of this.holds.keys()) {
        const index = id.startsWith("pad:") ? Number(id.split(":")[1]) : null;
        if (index !== null && !present.has(index)) this.padGone(index);
      }
      for (const pad of pads) {
        if (!pad || !pad.connected) continue;
        const p = `pad:${pad.index}`;
        for (const [axis, joint, sign] of PAD_AXES) this.analog(`${p}:a${axis}`, joint, sign * deadzone(pad.axes[axis] ?? 0));
        for (const [b, joint, sign] of PAD_JOINT_BUTTONS) this.analog(`${p}:b${b}`, joint, sign * deadzone(pad.buttons[b]?.value ?? 0));
        for (const [b, valve, action] of PAD_VALVE_BUTTONS) {
          const id = `${p}:b${b}`;
          if (pad.buttons[b]?.pressed) this.press(id, holdFrom(valve, action));
          else this.release(id);
        }
        start ||= !!pad.buttons[PAD_START]?.pressed;
      }
    } finally {
      this.batching = false;
    }
    if (this.batchChanged && this.holds.size) this.send();
    if (start && !this.padStart) this.onStop("stop");
    this.padStart = start;
  }

  // Stick and trigger holds keep their id while deflected; the value is updated in place
  // and goes out with the next 100 ms message. Back to centre ends the hold (zeros once).
  analog(id, joint, amount) {
    if (amount === 0) {
      this.release(id);
    } else if (this.holds.has(id)) {
      this.holds.get(id).amount = amount;
    } else {
      this.press(id, { joint, amount });
    }
  }
}

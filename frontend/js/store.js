// Shared page state and a tiny event bus.
//
// `app` is also `window.uw3hil`: the browser tests and the latency benchmark read it, so
// its first eight names (state, target, preview, taps, stats, imageToClient, ws, ready)
// are a contract. Modules keep their own working state; they publish here what others
// (and the tests) need to see.

export const CAMERAS = ["left", "right"];
export const POINTS = ["t", "x", "y"];
const GLASS_KEEP = 1000;

export const emptyTaps = () => ({ t: null, x: null, y: null });

export const app = {
  state: null, // the newest State message (the server is the truth)
  target: null, // the Target this page estimated (or found current at load)
  preview: null, // the Preview of the pending plan, while it is valid
  taps: { left: emptyTaps(), right: emptyTaps() }, // image px, (0, 0) = top-left pixel centre
  stats: { glass_ms: [], frames: { left: 0, right: 0 }, state_messages: 0 },
  imageToClient: () => null, // set by main.js once the views exist
  ws: null, // the current WebSocket
  ready: false, // hello received and both canvases sized

  // Not part of the test contract.
  hello: null,
  me: null, // {name, role} from hello
  linkUp: false, // WebSocket open and hello received
  epipolar: { left: null, right: null }, // guide drawn IN that view (from the other's T)
  drag: null, // {camera, key, pos} while a marker is being placed or dragged
};
window.uw3hil = app;

export function recordGlass(ms) {
  const list = app.stats.glass_ms;
  list.push(ms);
  if (list.length > GLASS_KEEP) list.splice(0, list.length - GLASS_KEEP);
}

const listeners = new Map();

export function on(name, fn) {
  if (!listeners.has(name)) listeners.set(name, []);
  listeners.get(name).push(fn);
}

// One failing listener must not keep the others (e.g. the stop path) from running.
export function emit(name, detail) {
  for (const fn of listeners.get(name) || []) {
    try {
      fn(detail);
    } catch (err) {
      console.error(`while handling "${name}":`, err);
    }
  }
}

export const myName = () => app.me?.name ?? null;
export const myRole = () => app.me?.role ?? null;
export const mayOperate = () => myRole() === "operator" || myRole() === "system";
export const holder = () => app.state?.control?.holder ?? null;
export const iHoldControl = () => app.linkUp && holder() !== null && holder() === myName();

export function tapsComplete(taps = app.taps) {
  return CAMERAS.every((c) => POINTS.every((k) => Array.isArray(taps[c][k])));
}

export const otherCamera = (camera) => (camera === "left" ? "right" : "left");

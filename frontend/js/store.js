// Shared page state and a tiny event bus.
//
// `app` is also `window.uw3hil`: the browser tests and the latency benchmark read it, so
// its first nine names (state, target, preview, refused, taps, stats, imageToClient, ws,
// ready) are a contract. Modules keep their own working state; they publish here what others
// (and the tests) need to see.

export const CAMERAS = ["left", "right"];
export const POINTS = ["t", "x", "y"];
const GLASS_KEEP = 1000;
// Where a frame's time goes, per frame drawn (ms): the hops of docs/api.md, "Video".
export const HOPS = [
  "capture_to_served", // rendered and encoded, waited for the camera server's writer
  "served_to_received", // camera server -> the backend's camera client
  "received_to_relayed", // waited in the backend for this page's turn
  "relayed_to_page", // backend -> this page's WebSocket handler
  "page_to_drawn", // decoded, then drawn at the next animation frame
];
const SPLITS = ["page_to_decoded"]; // part of page_to_drawn: the decode alone

function newVideoStats() {
  return {
    hops_ms: Object.fromEntries([...HOPS, ...SPLITS].map((hop) => [hop, []])),
    received: 0, // frames that reached the page
    stale: { arrival: 0, decoded: 0, draw: 0 }, // dropped for age, and where
    superseded: 0, // a newer frame of the camera came before this one was drawn
    max_age_ms: null, // the backend's video_max_frame_age_s, once hello came
  };
}

export const emptyTaps = () => ({ t: null, x: null, y: null });

export const app = {
  state: null, // the newest State message (the server is the truth)
  target: null, // the Target this page estimated (or found current at load)
  preview: null, // the Preview of the pending plan, while it is valid
  refused: null, // a path refused as too close (the answer's `collision`), until replaced
  taps: { left: emptyTaps(), right: emptyTaps() }, // image px, (0, 0) = top-left pixel centre
  stats: { glass_ms: [], frames: { left: 0, right: 0 }, state_messages: 0, video: newVideoStats() },
  imageToClient: () => null, // set by main.js once the views exist
  ws: null, // the current WebSocket
  ready: false, // hello received and both canvases sized

  // Not part of the test contract.
  hello: null,
  me: null, // {name, role} from hello
  linkUp: false, // WebSocket open and hello received
  epipolar: { left: null, right: null }, // guide drawn IN that view (from the other's T)
  drag: null, // {camera, key, pos} while a marker is being placed or dragged
  redo: [], // [{camera, tap}]: the taps a refused estimate asks to place again
  snap: null, // the snap suggestion for the point being placed (POST /vision/snap + asked)
  snapped: null, // {camera, key, raw, at}: the last point placed on a snap, until changed
};
window.uw3hil = app;

function keep(list, value) {
  list.push(value);
  if (list.length > GLASS_KEEP) list.splice(0, list.length - GLASS_KEEP);
}

export function recordGlass(ms) {
  keep(app.stats.glass_ms, ms);
}

// One drawn frame's hops; a time the frame does not carry (header version 1, or a camera
// that does not say when it served the frame) leaves its hops out.
export function recordHops(frame, drawnAt) {
  const ms = (later, earlier) => (later - earlier) * 1000;
  const relay = frame.relayTime;
  const values = {
    capture_to_served: ms(frame.servedTime, frame.captureTime),
    served_to_received: ms(frame.backendTime, frame.servedTime),
    received_to_relayed: ms(relay, frame.backendTime),
    relayed_to_page: frame.receivedAt - relay * 1000,
    page_to_drawn: drawnAt - frame.receivedAt,
    page_to_decoded: frame.decodedAt - frame.receivedAt,
  };
  const hops = app.stats.video.hops_ms;
  for (const hop of [...HOPS, ...SPLITS]) if (Number.isFinite(values[hop])) keep(hops[hop], values[hop]);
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

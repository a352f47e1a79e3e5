// The page's wiring: token, REST, WebSocket, the views and the panels, STOP and E-STOP.
// Modules do one thing each; this file only connects their inputs and outputs.

import { app, CAMERAS, on } from "./store.js";
import { askForToken, forgetToken, getToken, takeTokenFromUrl } from "./auth.js";
import { createRest, Link } from "./api.js";
import { DEFAULT_MAX_AGE_MS, LatestDecoder, parseFrame } from "./frames.js";
import { fitViews, View } from "./views.js";
import { Loupe } from "./loupe.js";
import { Taps } from "./taps.js";
import { Zoom } from "./zoom.js";
import { Snapper } from "./snap.js";
import { Assist } from "./assist.js";
import { Controls } from "./controls.js";
import { Jog } from "./jog.js";
import { buildJointRows, renderLink, renderMe, renderState, tick } from "./status.js";
import { showError, showMessage } from "./message.js";

const $ = (id) => document.getElementById(id);
const STOP_ACK_MS = 600; // no ack by then: say it again over REST

const views = { left: new View("left", $("view-left")), right: new View("right", $("view-right")) };
// Redraw both views now (the tests change an overlay and read the canvases back).
app.redraw = () => CAMERAS.forEach((name) => views[name].invalidate());
app.imageToClient = (camera, u, v) => views[typeof camera === "number" ? CAMERAS[camera] : camera].imageToClient(u, v);
app.clientToImage = (camera, x, y) => views[camera].clientToImage(x, y);
buildJointRows();

const rest = createRest({ getToken, onUnauthorized });
const assist = new Assist(rest, views);
// A snap suggestion came or went: the view draws it, the step line says where T goes.
const snapper = new Snapper(rest, {
  onChanged: (camera) => {
    views[camera].invalidate();
    taps.update();
  },
});
const taps = new Taps(views, new Loupe($("loupe")), snapper, {
  onPlaced: (camera, key) => assist.tapPlaced(camera, key),
  onMoving: (camera, key, pos) => assist.tapsMoving(camera, key, pos),
  onCleared: () => assist.tapsCleared(),
  onRemoved: (camera, key) => assist.tapRemoved(camera, key),
});
new Zoom(views, taps);
const controls = new Controls(rest);
// The backend's age limit for a frame (hello.limits): older ones are dropped, not shown.
const maxAgeMs = () => {
  const seconds = app.hello?.limits?.video_max_frame_age_s;
  return seconds > 0 ? seconds * 1000 : DEFAULT_MAX_AGE_MS;
};
for (const name of CAMERAS) views[name].maxAgeMs = maxAgeMs;
const decoder = new LatestDecoder((frame, bitmap) => {
  views[frame.camera].setFrame(frame, bitmap);
  if (!app.ready) checkReady();
}, { maxAgeMs, onStale: (frame, where) => (app.stats.video.stale[where] += 1) });
const link = new Link({
  getToken,
  onSocket: (ws) => (app.ws = ws),
  onHello,
  onMessage,
  onFrame: (buffer, receivedAt) => {
    const frame = parseFrame(buffer, receivedAt);
    if (!frame) return;
    link.ackFrame(frame); // at once: the next frame travels while this one is decoded
    app.stats.video.received += 1;
    decoder.push(frame);
  },
  onDown,
  onRejected: (why) => onUnauthorized({ detail: why }),
});
const jog = new Jog(link, { onStop: sendStop });

on("taps", () => {
  taps.update();
  assist.refresh();
});

// -- the link ---------------------------------------------------------------------------

function cameraSize(cameras, name) {
  const entry = cameras?.[name] ?? cameras?.cameras?.[name];
  const cal = entry?.calibration ?? entry?.intrinsics ?? entry;
  const width = cal?.width ?? entry?.width;
  const height = cal?.height ?? entry?.height;
  return width > 0 && height > 0 ? [width, height] : null;
}

function sizeViews(cameras) {
  for (const name of CAMERAS) {
    const size = cameraSize(cameras, name);
    if (size) views[name].setSize(...size);
  }
  checkReady();
}

function checkReady() {
  app.ready = app.hello !== null && CAMERAS.every((name) => views[name].sized);
}

function onHello(message) {
  app.hello = message;
  app.me = message.principal ?? null;
  app.linkUp = true;
  renderMe(app.me);
  renderLink(true);
  sizeViews(message.cameras);
  if (!CAMERAS.every((name) => views[name].sized)) {
    rest.get("/cameras").then(sizeViews).catch((err) => showError("Reading the camera calibration", err));
  }
  app.stats.video.max_age_ms = maxAgeMs();
  sendVideo();
  if (!app.target) assist.loadCurrent();
  refreshPanels();
}

function onMessage(message) {
  switch (message.type) {
    case "state":
      app.state = message;
      app.stats.state_messages += 1;
      renderState(message);
      refreshPanels();
      assist.onState(message);
      break;
    case "ack":
      stopAcknowledged(message.id, true);
      break;
    case "error":
      if (stopAcknowledged(message.id, false) || jog.onError(message)) break;
      showMessage(`Refused (${message.error}): ${message.detail}`, "error");
      break;
    default:
      break; // pong, and anything newer than this page
  }
}

function refreshPanels() {
  controls.render();
  jog.onState();
  assist.refresh();
  // The path fades when its plan is no longer pending; redraw on those changes only.
  const live = !!(app.state?.pending_plan || app.state?.motion);
  if (app.preview && live !== refreshPanels.live) for (const name of CAMERAS) views[name].invalidate();
  refreshPanels.live = live;
}

function onDown(info) {
  app.linkUp = false;
  jog.releaseAll(true); // what is still held counts again only once let go
  renderLink(false, info);
  refreshPanels();
  // A browser is not told why a handshake failed: ask REST whether the token is the reason
  // (revoked while connected). Now and then only: with the backend down it only adds noise.
  if (!info.hadHello && (info.attempt === 2 || info.attempt % 5 === 0)) {
    rest.get("/state").catch(() => {});
  }
}

function onUnauthorized(err) {
  link.stop();
  app.linkUp = false;
  forgetToken();
  renderLink(false);
  refreshPanels();
  askForToken(`The backend refused the token (401): ${err?.detail ?? "unknown token"}. Paste a valid one.`, start);
}

async function start() {
  try {
    app.state = await rest.get("/state");
    renderState(app.state);
  } catch (err) {
    if (err.status === 401) return; // the form is up
    // Anything else (backend still starting, no network): the socket's backoff retries.
  }
  link.start();
}

// -- STOP and E-STOP ----------------------------------------------------------------------
// STOP is sent over the WebSocket at once, and over REST when the socket is down or no ack
// comes back in time; E-STOP over both at once. Both are accepted from any login in any
// state, whatever has focus on the page (jog.js checks their keys first).

const pendingStops = new Map(); // ws id -> {kind, timer}

function sendStop(kind) {
  jog.releaseAll(true);
  // E-STOP goes on both channels at once (the controller takes duplicates): no waiting
  // for a socket that may be stuck. STOP tries the socket first, REST if no ack comes.
  if (kind === "estop") {
    stopOverRest(kind);
    link.send({ type: kind });
    return;
  }
  const id = link.send({ type: kind });
  if (id === null) {
    stopOverRest(kind);
    return;
  }
  const timer = setTimeout(() => {
    pendingStops.delete(id);
    stopOverRest(kind);
  }, STOP_ACK_MS);
  pendingStops.set(id, { kind, timer });
}

function stopAcknowledged(id, accepted) {
  const pending = pendingStops.get(id);
  if (!pending) return false;
  clearTimeout(pending.timer);
  pendingStops.delete(id);
  if (accepted) stopDone(pending.kind);
  else stopOverRest(pending.kind);
  return true;
}

function stopDone(kind) {
  showMessage(kind === "estop"
    ? "E-STOP accepted: the controller is latched until Enable / reset."
    : "STOP accepted: the arm holds where it comes to rest.", kind === "estop" ? "error" : "info");
}

function stopOverRest(kind) {
  rest.post(`/${kind}`, {}, { timeoutMs: 3000 })
    .then(() => stopDone(kind))
    .catch((err) => showMessage(`${kind === "estop" ? "E-STOP" : "STOP"} NOT CONFIRMED: ${err.detail}. Use the hardware stop.`, "error", 20000));
}

// pointerdown, not click: a stop must not wait for the finger to lift, nor be lost when
// it slides. The click that follows (and keyboard activation) is folded into the same press.
for (const [id, kind] of [["btn-stop", "stop"], ["btn-estop", "estop"]]) {
  const button = $(id);
  let pressedAt = -Infinity;
  button.addEventListener("pointerdown", () => {
    pressedAt = performance.now();
    sendStop(kind);
  });
  button.addEventListener("click", () => {
    if (performance.now() - pressedAt > 1000) sendStop(kind);
  });
}

// -- the side panel as a drawer (tablets), the views' sizes --------------------------------

const drawer = $("btn-drawer");
function toggleDrawer(open = !document.body.classList.contains("drawer-open")) {
  document.body.classList.toggle("drawer-open", open);
  drawer.setAttribute("aria-expanded", String(open));
}
drawer.addEventListener("click", () => toggleDrawer());
$("btn-drawer-close").addEventListener("click", () => toggleDrawer(false));
app.toggleDrawer = toggleDrawer;

const fit = () => fitViews($("views"), views);
for (const name of CAMERAS) views[name].fitter = fit;
new ResizeObserver(fit).observe($("views"));

// -- help, visibility, timers ---------------------------------------------------------------

function toggleHelp(show = $("help").hidden) {
  $("help").hidden = !show;
  if (show) $("btn-help-close").focus();
}
$("btn-help").addEventListener("click", () => toggleHelp());
$("btn-help-close").addEventListener("click", () => toggleHelp(false));
$("help").addEventListener("pointerdown", (ev) => ev.target === $("help") && toggleHelp(false));
document.addEventListener("keydown", (ev) => {
  if (ev.target.closest?.("input, textarea")) return;
  if (ev.key === "?") toggleHelp();
  else if (ev.key === "Escape" && !ev.shiftKey && !$("help").hidden) toggleHelp(false);
});

// A hidden tab does not need 2 x 20 JPEGs a second. The page acknowledges each frame (one
// per camera in flight) and asks for the hop times (header version 2).
function sendVideo() {
  link.send({ type: "video", enabled: !document.hidden, ack: true, timings: true });
}
document.addEventListener("visibilitychange", sendVideo);

// A window moved to a screen of another pixel density keeps its CSS size, so no resize
// comes (and not every browser reports the density's media query changing): look.
let density = window.devicePixelRatio;
setInterval(() => {
  tick(views);
  if (window.devicePixelRatio !== density) {
    density = window.devicePixelRatio;
    fit();
  }
}, 250);

if (takeTokenFromUrl()) start();
else askForToken("Paste the access token for this station (the backend prints the page's address with it).", start);

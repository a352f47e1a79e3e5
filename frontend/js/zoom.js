// Zoom and pan in each camera view, for taps more precise than the whole image allows:
// two fingers pinch (zoom about their midpoint) and pan (the midpoint moves the image), a
// double tap zooms in on the point or back out to the whole image, and a mouse wheel zooms
// about the pointer. A tap is still a tap at any zoom: views.js maps it to image pixels
// through the zoom. The listeners sit on each view's box in the capture phase, before the
// canvas's tap handlers (taps.js): a second finger ends the tap the first one began, and
// neither finger places a point.

import { app, CAMERAS } from "./store.js";
import { num, setText } from "./format.js";

const DOUBLE_TAP_MS = 300;
const DOUBLE_TAP_CSS = 30; // between the two taps' positions
const DOUBLE_TAP_ZOOM = 3;
const WHEEL_RATE = 0.002; // zoom factor e^(-deltaY * rate)

export class Zoom {
  constructor(views, taps) {
    this.views = views;
    this.taps = taps;
    this.pointers = new Map(); // pointerId -> {view, x, y} of the fingers down on a view
    this.pinch = null; // {view, startDistance, startZoom, edge}
    this.swallow = new Set(); // pointers whose events go no further (a pinch's, a double tap's)
    this.lastTap = null; // {camera, x, y, time} of the last touch released, for double taps
    for (const camera of CAMERAS) this.listen(views[camera]);
    app.zoomView = (camera, zoom, u, v) => this.zoomOn(views[camera], zoom, u, v);
    app.zoomOf = (camera) => views[camera].zoom;
  }

  listen(view) {
    const box = view.wrap;
    const opts = { capture: true };
    box.addEventListener("pointerdown", (ev) => this.down(view, ev), opts);
    box.addEventListener("pointermove", (ev) => this.move(view, ev), opts);
    for (const type of ["pointerup", "pointercancel", "lostpointercapture"]) {
      box.addEventListener(type, (ev) => this.up(view, ev), opts);
    }
    box.addEventListener("wheel", (ev) => this.wheel(view, ev), { passive: false });
    box.addEventListener("dblclick", (ev) => ev.preventDefault());
  }

  // Zoom `zoom` on image point (u, v), shown at the view's centre (tests, keys).
  zoomOn(view, zoom, u, v) {
    view.setZoom(zoom, [u + 0.5, v + 0.5], [view.width / 2, view.height / 2]);
    this.render(view);
  }

  down(view, ev) {
    const here = { view, x: ev.clientX, y: ev.clientY };
    if (ev.pointerType === "touch" && this.isDoubleTap(view, ev)) {
      ev.stopPropagation();
      this.swallow.add(ev.pointerId);
      this.lastTap = null;
      this.taps.undoLast(view.name); // the first tap of the two placed a point: not meant
      const at = view.clientToBuffer(ev.clientX, ev.clientY);
      view.setZoom(view.zoom > 1 ? 1 : DOUBLE_TAP_ZOOM, view.bufferToEdge(at), at);
      this.render(view);
      return;
    }
    this.pointers.set(ev.pointerId, here);
    const fingers = this.fingersOn(view);
    if (fingers.length < 2) return;
    // A second finger: the first one's tap is off, and this is a pinch.
    ev.stopPropagation();
    this.taps.cancel(view.name);
    for (const [id] of fingers) this.swallow.add(id);
    const [a, b] = fingers.map(([, p]) => p);
    const mid = view.clientToBuffer((a.x + b.x) / 2, (a.y + b.y) / 2);
    this.pinch = {
      view,
      startDistance: Math.max(Math.hypot(a.x - b.x, a.y - b.y), 1),
      startZoom: view.zoom,
      edge: view.bufferToEdge(mid),
    };
  }

  move(view, ev) {
    const p = this.pointers.get(ev.pointerId);
    if (p) Object.assign(p, { x: ev.clientX, y: ev.clientY });
    if (!this.swallow.has(ev.pointerId)) return;
    ev.stopPropagation();
    const pinch = this.pinch;
    const fingers = this.fingersOn(view);
    if (!pinch || pinch.view !== view || fingers.length < 2) return;
    const [a, b] = fingers.map(([, q]) => q);
    const zoom = (pinch.startZoom * Math.hypot(a.x - b.x, a.y - b.y)) / pinch.startDistance;
    // The image point first under the fingers' midpoint stays under it: zoom and pan at once.
    view.setZoom(zoom, pinch.edge, view.clientToBuffer((a.x + b.x) / 2, (a.y + b.y) / 2));
    this.render(view);
  }

  up(view, ev) {
    if (ev.type === "lostpointercapture") {
      // A cancelled tap lets its finger go (taps.js): the finger is still down, pinching.
      if (this.swallow.has(ev.pointerId)) ev.stopPropagation();
      return;
    }
    const swallowed = this.swallow.delete(ev.pointerId);
    const p = this.pointers.get(ev.pointerId);
    this.pointers.delete(ev.pointerId);
    if (this.pinch?.view === view && this.fingersOn(view).length < 2) this.pinch = null;
    if (swallowed) {
      ev.stopPropagation();
      return;
    }
    if (ev.type === "pointerup" && ev.pointerType === "touch" && p) {
      this.lastTap = { camera: view.name, x: ev.clientX, y: ev.clientY, time: performance.now() };
    }
  }

  isDoubleTap(view, ev) {
    const last = this.lastTap;
    return !!last && last.camera === view.name && this.fingersOn(view).length === 0
      && performance.now() - last.time < DOUBLE_TAP_MS
      && Math.hypot(ev.clientX - last.x, ev.clientY - last.y) < DOUBLE_TAP_CSS;
  }

  wheel(view, ev) {
    ev.preventDefault();
    const at = view.clientToBuffer(ev.clientX, ev.clientY);
    view.setZoom(view.zoom * Math.exp(-ev.deltaY * WHEEL_RATE), view.bufferToEdge(at), at);
    this.render(view);
  }

  fingersOn(view) {
    return [...this.pointers].filter(([, p]) => p.view === view);
  }

  // The caption says how far in the view is (nothing at 1x).
  render(view) {
    const el = document.getElementById(`zoom-${view.name}`);
    if (el) setText(el, view.zoom > 1.01 ? `${num(view.zoom, 1)}×` : "");
  }
}

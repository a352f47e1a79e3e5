// Tapping T, X and Y on each view, and moving them. One gesture at a time (a second finger
// is ignored): pointerdown picks up a marker within reach or starts a new point, the loupe
// follows the pointer, release places the point where the pointer (or the dragged marker) is.
// Pointer Events make mouse, pen and touch behave alike; capture keeps the release even
// when the finger slides off the canvas.

import { app, CAMERAS, emit, emptyTaps, POINTS } from "./store.js";
import { COLORS } from "./draw.js";
import { pointLetter } from "./views.js";
import { setText } from "./format.js";

const GRAB_RADIUS_CSS = 30;
const DRAG_SLOP_CSS = 8;
const UNDO_MS = 1000; // a double tap's first tap is taken back only this soon after
const WHAT = {
  t: "the grip centre",
  x: "a point along the approach direction",
  y: "a point along the normal",
};

export class Taps {
  constructor(views, loupe, snapper, { onPlaced, onMoving, onCleared, onRemoved }) {
    this.views = views; // {left: View, right: View}
    this.loupe = loupe;
    this.snapper = snapper;
    this.onPlaced = onPlaced; // (camera, key) after a point is placed or moved
    this.onMoving = onMoving; // (camera, key, [u, v]) while a point is moved
    this.onCleared = onCleared;
    this.onRemoved = onRemoved; // (camera, key) after a point just placed is taken back
    this.lastPlaced = null; // {camera, key, previous, time}: what undoLast takes back
    this.gesture = null;
    this.lastCamera = "left";
    this.notice = "";
    for (const camera of CAMERAS) this.listen(views[camera]);
    document.getElementById("btn-clear-taps").addEventListener("click", () => this.clear());
    this.unsnapButton = document.getElementById("btn-unsnap");
    this.unsnapButton.addEventListener("click", () => this.unsnap());
    this.update();
  }

  nextKey(camera) {
    return POINTS.find((k) => !app.taps[camera][k]) ?? null;
  }

  // The view the operator is working on, else the first one with something missing.
  nextStep() {
    const order = this.nextKey(this.lastCamera) ? [this.lastCamera] : CAMERAS;
    for (const camera of order) {
      const key = this.nextKey(camera);
      if (key) return { camera, key };
    }
    return null;
  }

  listen(view) {
    const canvas = view.canvas;
    canvas.addEventListener("pointerdown", (ev) => this.down(view, ev));
    canvas.addEventListener("pointermove", (ev) => this.move(view, ev));
    canvas.addEventListener("pointerup", (ev) => this.end(view, ev, true));
    canvas.addEventListener("pointercancel", (ev) => this.end(view, ev, false));
    // Capture lost without a pointerup (the page lost focus, the element moved): keep the
    // point where it was last seen rather than guessing further.
    canvas.addEventListener("lostpointercapture", (ev) => this.end(view, ev, true));
    canvas.addEventListener("contextmenu", (ev) => ev.preventDefault()); // long press on touch
  }

  nearestMarker(view, x, y) {
    let best = null;
    for (const key of POINTS) {
      const p = app.taps[view.name][key];
      if (!p) continue;
      const c = view.imageToClient(p[0], p[1]);
      const d = Math.hypot(c.x - x, c.y - y);
      if (d <= GRAB_RADIUS_CSS && (!best || d < best.d)) best = { key, d, p };
    }
    return best;
  }

  // On a view still missing points, a press near a marker is ambiguous: X and Y are
  // often only a few pixels from T. Released in place it places the next point (the step
  // line asks for it); slid further than DRAG_SLOP_CSS it picks the marker up instead.
  // On a complete view a press near a marker always picks it up.
  down(view, ev) {
    if (this.gesture || (ev.pointerType === "mouse" && ev.button !== 0)) return;
    ev.preventDefault();
    const { u, v } = view.clientToImage(ev.clientX, ev.clientY);
    const hit = this.nearestMarker(view, ev.clientX, ev.clientY);
    const next = this.nextKey(view.name);
    let gesture;
    if (hit && !next) {
      // Keep the grab offset: the marker does not jump under the finger when picked up.
      gesture = { key: hit.key, original: hit.p, offset: [hit.p[0] - u, hit.p[1] - v] };
    } else if (next) {
      gesture = { key: next, original: null, offset: [0, 0], candidate: hit ? { ...hit, u, v } : null };
    } else {
      this.notice = `${label(view.name)} view is complete: drag a marker to move it, or Clear taps.`;
      this.update();
      return;
    }
    this.gesture = { ...gesture, view, pointerId: ev.pointerId, startX: ev.clientX, startY: ev.clientY };
    this.lastCamera = view.name;
    this.notice = "";
    try {
      view.canvas.setPointerCapture(ev.pointerId);
    } catch {
      /* the pointer is already gone; pointerup will not come, lostpointercapture will */
    }
    this.track(ev);
  }

  // The ambiguous press became a drag: from now on it moves the marker near the press.
  pickUpCandidate(ev) {
    const g = this.gesture;
    const c = g.candidate;
    if (!c || Math.hypot(ev.clientX - g.startX, ev.clientY - g.startY) <= DRAG_SLOP_CSS) return;
    Object.assign(g, { key: c.key, original: c.p, offset: [c.p[0] - c.u, c.p[1] - c.v], candidate: null });
  }

  track(ev) {
    const g = this.gesture;
    const { u, v } = g.view.clientToImage(ev.clientX, ev.clientY);
    const pos = g.view.clampToImage(u + g.offset[0], v + g.offset[1]);
    app.drag = { camera: g.view.name, key: g.key, pos };
    const anchor = g.view.imageToClient(pos[0], pos[1]);
    // The loupe centres on the point being placed, offset from where the finger is.
    this.loupe.show(g.view, pos[0], pos[1], anchor.x, anchor.y, COLORS[g.key]);
    this.snapper.track(g.view.name, pos);
    g.view.invalidate();
    this.update();
  }

  move(view, ev) {
    const g = this.gesture;
    if (!g || g.view !== view || g.pointerId !== ev.pointerId) {
      if (!g && ev.pointerType !== "touch") {
        // Show what a press would do: pick up a marker, or place the next point.
        const next = this.nextKey(view.name);
        const grab = !next && this.nearestMarker(view, ev.clientX, ev.clientY);
        view.canvas.style.cursor = next ? "crosshair" : grab ? "grab" : "default";
      }
      return;
    }
    this.pickUpCandidate(ev);
    this.track(ev);
    if (g.key === "t") this.onMoving(view.name, "t", app.drag.pos);
  }

  end(view, ev, commit) {
    const g = this.gesture;
    if (!g || g.view !== view || g.pointerId !== ev.pointerId) return;
    if (commit && ev.type === "pointerup") this.track(ev); // the release point is the point
    this.gesture = null;
    const raw = app.drag?.pos;
    // Released on the suggestion shown: the point goes to the snapped one.
    const snapped = raw ? this.snapper.take(view.name, raw) : null;
    const pos = snapped ?? raw;
    app.drag = null;
    this.loupe.hide();
    app.snapped = null;
    if (commit && pos) {
      this.lastPlaced = { camera: view.name, key: g.key, previous: g.original, time: performance.now() };
      app.taps[view.name][g.key] = [pos[0], pos[1]];
      if (snapped) app.snapped = { camera: view.name, key: g.key, raw: [raw[0], raw[1]], at: pos };
    } else if (g.original) {
      app.taps[view.name][g.key] = g.original; // a cancelled drag puts the marker back
    }
    view.invalidate();
    this.update();
    if (commit && pos) this.onPlaced(view.name, g.key);
    emit("taps");
  }

  // A second finger came (a pinch, zoom.js): the tap the first one began is off, nothing
  // is placed or moved.
  cancel(camera) {
    const g = this.gesture;
    if (!g || g.view.name !== camera) return;
    this.gesture = null;
    try {
      g.view.canvas.releasePointerCapture(g.pointerId);
    } catch {
      /* already released */
    }
    this.snapper.drop();
    this.loupe.hide();
    app.drag = null;
    g.view.invalidate();
    this.update();
  }

  // The point the last tap on `camera` placed or moved, taken back: it was the first of a
  // double tap (a zoom, zoom.js), not meant as a point.
  undoLast(camera) {
    const last = this.lastPlaced;
    this.lastPlaced = null;
    if (!last || last.camera !== camera || performance.now() - last.time > UNDO_MS) return;
    app.taps[camera][last.key] = last.previous;
    if (app.snapped?.camera === camera) app.snapped = null;
    this.views[camera].invalidate();
    this.update();
    if (last.previous) this.onPlaced(camera, last.key);
    else this.onRemoved(camera, last.key);
    emit("taps");
  }

  // "Keep my tap": the last snapped point back where the finger released it.
  unsnap() {
    const s = app.snapped;
    if (!s || this.gesture) return;
    app.snapped = null;
    const p = app.taps[s.camera][s.key];
    if (!p || p[0] !== s.at[0] || p[1] !== s.at[1]) return this.update(); // moved since
    app.taps[s.camera][s.key] = s.raw;
    this.views[s.camera].invalidate();
    this.update();
    this.onPlaced(s.camera, s.key);
    emit("taps");
  }

  clear() {
    app.snapped = null;
    if (this.gesture) {
      this.snapper.drop();
      this.loupe.hide();
      this.gesture = null;
      app.drag = null;
    }
    for (const camera of CAMERAS) app.taps[camera] = emptyTaps();
    this.lastCamera = "left";
    this.notice = "";
    for (const camera of CAMERAS) this.views[camera].invalidate();
    this.update();
    this.onCleared();
    emit("taps");
  }

  // The step line under the views and the per-view checklist in each caption.
  update() {
    const stepEl = document.getElementById("tap-step");
    const g = this.gesture;
    const step = this.nextStep();
    let text;
    if (g) {
      const letter = pointLetter(g.key);
      const near = g.candidate ? ` (slide to move ${pointLetter(g.candidate.key)} instead)` : "";
      const onto = app.snap?.camera === g.view.name ? ` on the ${app.snap.kind} (ring)` : "";
      text = g.original
        ? `${label(g.view.name)} view: moving ${letter} — release to put it here${onto}.`
        : `${label(g.view.name)} view: release to place ${letter}${onto} — ${WHAT[g.key]}${near}.`;
    } else if (this.notice) {
      text = this.notice;
    } else if (step) {
      const guided = step.key === "t" && app.epipolar[step.camera] ? ", on the dashed line" : "";
      text = `${label(step.camera)} view: tap ${pointLetter(step.key)} — ${WHAT[step.key]}${guided}.`;
    } else {
      text = "All six points placed. Drag a marker to adjust it, or Clear taps to start again.";
    }
    const s = app.snapped;
    if (s && !g) {
      const d = Math.hypot(s.at[0] - s.raw[0], s.at[1] - s.raw[1]);
      text = `${pointLetter(s.key)} snapped ${d.toFixed(1)} px (Keep my tap undoes it). ${text}`;
    }
    setText(stepEl, text);
    stepEl.dataset.camera = g?.view.name ?? step?.camera ?? "";
    stepEl.dataset.point = g?.key ?? step?.key ?? "";
    for (const camera of CAMERAS) {
      const list = POINTS.map((k) => `${pointLetter(k)} ${app.taps[camera][k] ? "✓" : "·"}`).join("  ");
      setText(document.getElementById(`taps-${camera}`), list);
    }
    this.unsnapButton.hidden = !app.snapped || Boolean(g);
    const any = CAMERAS.some((c) => POINTS.some((k) => app.taps[c][k]));
    document.getElementById("btn-clear-taps").disabled = !any && !app.target;
  }
}

const label = (camera) => (camera === "left" ? "Left" : "Right");

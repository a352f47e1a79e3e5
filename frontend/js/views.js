// The two camera views. Each canvas's drawing buffer is the camera's native resolution, so
// at 1x image pixel coordinates are canvas coordinates (plus half a pixel); CSS scales it
// uniformly to fit its box. Zoomed in (zoom.js), the buffer shows the part of the image
// from `origin` on, `zoom` times larger; every mapping below goes through both.
// On a dense screen, where the view has more device pixels than the camera, the buffer is
// a whole multiple of the camera's resolution (`density`), so markers and text stay sharp.
// Everything on a view (frame, path, target frames, epipolar guide, tap markers) is
// redrawn from `app` at the next animation frame after a frame arrives or something
// changes: at most once per display refresh, and only the newest decoded frame (one that
// came too late for its turn is closed unseen).

import { app, POINTS, recordGlass, recordHops } from "./store.js";
import { DEFAULT_MAX_AGE_MS, frameAgeMs } from "./frames.js";
import {
  closedLine, COLORS, cone, frameAxes, label, marker, placeholder, polyline, redoRing, snapSuggestion,
  warningLine,
} from "./draw.js";

const LETTERS = { t: "T", x: "X", y: "Y" };
export const MAX_ZOOM = 8;

export class View {
  constructor(name, canvas) {
    this.name = name;
    this.canvas = canvas;
    // Opaque: every pixel is the camera's, so the compositor need not blend the canvas.
    this.ctx = canvas.getContext("2d", { alpha: false });
    this.wrap = canvas.parentElement;
    this.width = canvas.width;
    this.height = canvas.height;
    this.sized = false; // true once the size came from the camera's calibration or a frame
    this.unit = 1; // image px per CSS px, as shown (zoom included)
    this.baseUnit = 1; // image px per CSS px at 1x
    this.zoom = 1;
    this.origin = [0, 0]; // the image's top-left corner in view, image px from its edge
    this.density = 1; // buffer px per image px at 1x: 1 unless the screen has more
    this.bitmap = null;
    this.next = null; // {frame, bitmap}: decoded, waiting for the next animation frame
    this.shownFrame = null; // the frame whose bitmap is on the canvas
    this.drawnStale = false; // the canvas shows it dimmed as the past
    this.maxAgeMs = () => DEFAULT_MAX_AGE_MS;
    this.frameQueued = false;
    this.onRendered = null; // the loupe refreshes itself from here while it is shown
    this.fitter = null; // sizes both views together (fitViews), set by main.js
    this.invalidate();
  }

  setSize(width, height) {
    if (!(width > 0 && height > 0)) return;
    this.sized = true;
    if (width === this.width && height === this.height && this.canvas.width === width * this.density) return;
    this.width = width;
    this.height = height;
    this.canvas.width = width * this.density;
    this.canvas.height = height * this.density;
    this.zoom = 1;
    this.origin = [0, 0];
    this.fit();
    this.render();
  }

  fit() {
    this.fitter?.();
  }

  // Uniform scale: the same factor on both axes, so the image is never stretched. The
  // view's box is the image's, so no band is left inside it (the leftover is the page's).
  fitTo(boxW, boxH) {
    if (!(boxW > 0 && boxH > 0)) return;
    const scale = Math.min(boxW / this.width, boxH / this.height);
    const w = `${this.width * scale}px`;
    const h = `${this.height * scale}px`;
    const density = Math.max(1, Math.ceil(scale * (window.devicePixelRatio || 1) - 0.01));
    if (density !== this.density) {
      this.density = density;
      this.canvas.width = this.width * density;
      this.canvas.height = this.height * density;
    } else if (this.canvas.style.width === w && this.canvas.style.height === h) {
      return;
    }
    this.canvas.style.width = this.wrap.style.width = w;
    this.canvas.style.height = this.wrap.style.height = h;
    this.baseUnit = 1 / scale;
    this.unit = this.baseUnit / this.zoom;
    this.invalidate();
  }

  // Zoom `zoom` (1 = the whole image) with the image point at `edge` (image px from the
  // image's top-left edge) shown at view point `at` (image px at 1x). Kept inside the image.
  setZoom(zoom, edge, at) {
    const z = Math.min(Math.max(zoom, 1), MAX_ZOOM);
    const clamp = (o, size) => Math.min(Math.max(o, 0), size - size / z);
    this.zoom = z;
    this.origin = [clamp(edge[0] - at[0] / z, this.width), clamp(edge[1] - at[1] / z, this.height)];
    this.unit = this.baseUnit / z;
    this.invalidate();
  }

  // A client point in the view's own image px at 1x (the buffer's at density 1), and the
  // image edge coordinates under such a point at the present zoom.
  clientToBuffer(x, y) {
    const r = this.canvas.getBoundingClientRect();
    return [((x - r.left) * this.width) / r.width, ((y - r.top) * this.height) / r.height];
  }

  bufferToEdge([bx, by]) {
    return [bx / this.zoom + this.origin[0], by / this.zoom + this.origin[1]];
  }

  // Client (viewport) coordinates of image pixel (u, v), and back. The rectangle is read
  // each time: the page may have been resized or scrolled since the last frame.
  imageToClient(u, v) {
    const r = this.canvas.getBoundingClientRect();
    const [ox, oy] = this.origin;
    return {
      x: r.left + ((u + 0.5 - ox) * this.zoom * r.width) / this.width,
      y: r.top + ((v + 0.5 - oy) * this.zoom * r.height) / this.height,
    };
  }

  clientToImage(x, y) {
    const [eu, ev] = this.bufferToEdge(this.clientToBuffer(x, y));
    return { u: eu - 0.5, v: ev - 0.5 };
  }

  clampToImage(u, v) {
    return [Math.min(Math.max(u, -0.5), this.width - 0.5), Math.min(Math.max(v, -0.5), this.height - 0.5)];
  }

  // A decoded frame: drawn at the next animation frame unless a newer one comes first.
  setFrame(frame, bitmap) {
    if (this.next) {
      this.next.bitmap.close();
      app.stats.video.superseded += 1;
    }
    this.next = { frame, bitmap };
    this.invalidate();
  }

  // The waiting frame becomes the one shown, unless it has grown too old meanwhile.
  takeNext() {
    const next = this.next;
    this.next = null;
    if (!next) return false;
    if (frameAgeMs(next.frame) > this.maxAgeMs()) {
      next.bitmap.close();
      app.stats.video.stale.draw += 1;
      return false;
    }
    const { frame, bitmap } = next;
    if (!this.sized) this.setSize(bitmap.width, bitmap.height); // no calibration in hello
    this.bitmap?.close();
    this.bitmap = bitmap;
    this.shownFrame = frame;
    return true;
  }

  // Coalesce redraws (a new frame, overlay changes) into the next animation frame.
  invalidate() {
    if (this.frameQueued) return;
    this.frameQueued = true;
    requestAnimationFrame(() => {
      this.frameQueued = false;
      const fresh = this.takeNext();
      this.render();
      if (fresh) this.recordDrawn(this.shownFrame);
    });
  }

  // Glass latency: capture to pixels on this canvas (the compositor adds at most a frame).
  recordDrawn(frame) {
    const now = Date.now();
    app.stats.frames[this.name] += 1;
    recordGlass(now - frame.captureTime * 1000);
    recordHops(frame, now);
  }

  render() {
    const ctx = this.ctx;
    const k = this.zoom * this.density; // buffer px per image px
    const z = this.zoom;
    // The origin is kept inside the image, so the image covers the whole buffer.
    ctx.setTransform(k, 0, 0, k, -this.origin[0] * k, -this.origin[1] * k);
    if (this.bitmap) {
      ctx.drawImage(this.bitmap, 0, 0, this.width, this.height);
    } else {
      placeholder(ctx, this.width, this.height, "No video");
    }
    // The past, on the picture itself: dimmed (it can still be tapped), and said so.
    this.drawnStale = this.bitmap !== null && this.isStale();
    if (this.drawnStale) {
      ctx.fillStyle = "rgba(0, 0, 0, 0.5)";
      ctx.fillRect(this.origin[0], this.origin[1], this.width / z, this.height / z);
    }
    ctx.translate(0.5, 0.5); // image coordinates: (0, 0) at the first pixel's centre
    this.drawOverlays(ctx, this.unit, { showDrag: true });
    if (this.drawnStale) {
      const [ox, oy] = this.origin;
      label(ctx, "STALE", ox + this.width / z / 2, oy + 20 * this.unit, this.unit, "#ff8a8a",
        { size: 18, align: "center" });
    }
    this.onRendered?.(this);
  }

  // Also used by the loupe with its own transform; it leaves out the marker being moved
  // so that its crosshair shows the image underneath.
  drawOverlays(ctx, unit, { showDrag }) {
    // The operator's markers under the estimate, so the estimated frame can be checked
    // against them.
    const taps = app.taps[this.name];
    const drag = app.drag?.camera === this.name ? app.drag : null;
    for (const key of POINTS) {
      if (drag?.key === key) continue;
      marker(ctx, taps[key], LETTERS[key], COLORS[key], unit);
    }
    for (const { camera, tap } of app.redo ?? []) {
      if (camera === this.name && drag?.key !== tap) redoRing(ctx, taps[tap], unit);
    }
    // The guide under the target: it passes through T, where the ellipse is drawn.
    const guide = app.epipolar[this.name];
    if (guide) {
      ctx.save();
      ctx.globalAlpha = taps.t ? 0.5 : 1; // its job is done once T is placed here
      polyline(ctx, guide, unit, { color: COLORS.epipolar, width: 2, dash: [10, 7] });
      ctx.restore();
    }
    const overlay = app.target?.overlay?.[this.name];
    if (overlay) {
      frameAxes(ctx, overlay.goal, unit, { dashed: true, name: "goal" });
      // The estimate's 95 % bounds: each axis's cone under its line, the position's
      // ellipse over the origin (it is often only a few pixels across).
      for (const [axis, color] of [["x", COLORS.axisX], ["y", COLORS.axisY], ["z", COLORS.axisZ]]) {
        cone(ctx, overlay.cones?.[axis], unit, color);
      }
      frameAxes(ctx, overlay.object, unit, { name: "object" });
      closedLine(ctx, overlay.ellipse, unit, { color: COLORS.ellipse });
    }
    // The path last (but for a marker being moved): after Preview it is what is checked.
    const state = app.state;
    const path = app.preview?.path?.[this.name];
    if (path) {
      const live = state?.pending_plan || state?.motion;
      ctx.save();
      ctx.globalAlpha = live ? 1 : 0.45; // an executed or dropped plan stays as a faint trace
      polyline(ctx, path, unit, { color: COLORS.path, width: 3, minWidthPx: 3 });
      ctx.restore();
    }
    const refused = app.refused;
    if (!path && refused?.path?.[this.name]) drawRefused(ctx, refused, refused.path[this.name], unit);
    if (drag && app.snap?.camera === this.name) snapSuggestion(ctx, app.snap, unit);
    if (drag && showDrag) marker(ctx, drag.pos, LETTERS[drag.key], COLORS[drag.key], unit, { lifted: true });
  }

  // Milliseconds since the newest drawn frame was captured, or null before the first one.
  frameAgeMs() {
    return this.shownFrame === null ? null : frameAgeMs(this.shownFrame);
  }

  // Nothing fresh to show: the frame on the glass is older than the age limit.
  isStale() {
    const age = this.frameAgeMs();
    return age !== null && age > this.maxAgeMs();
  }
}

// A refused path, at full strength (it is what the operator has to read): magenta where it
// keeps its clearance, the warning line over the stretch where it comes too close, on top.
function drawRefused(ctx, refused, points, unit) {
  const runs = refusedRuns(points, refused.samples ?? [], refused.stretch_s ?? []);
  for (const run of runs.filter((r) => !r.tooClose)) {
    polyline(ctx, run.points, unit, { color: COLORS.path, width: 3, minWidthPx: 3 });
  }
  for (const run of runs.filter((r) => r.tooClose)) {
    warningLine(ctx, run.points, unit, { color: COLORS.collision });
  }
}

// The path cut into runs that are clear or too close: a segment is too close when either
// end's sample time lies in the stretch, so the red begins no later than the trouble does.
// Consecutive runs share a point, so the line stays unbroken where the colour changes.
function refusedRuns(points, samples, [from, to] = []) {
  const inStretch = (i) => {
    const t = samples[i]?.t_s;
    return Number.isFinite(t) && t >= from && t <= to;
  };
  const runs = [];
  for (let i = 0; i + 1 < points.length; i += 1) {
    const tooClose = inStretch(i) || inStretch(i + 1);
    const run = runs.at(-1);
    if (run?.tooClose === tooClose) run.points.push(points[i + 1]);
    else runs.push({ tooClose, points: [points[i], points[i + 1]] });
  }
  return runs;
}

export const pointLetter = (key) => LETTERS[key];

// Both views as large as their container allows: side by side, or stacked where the
// stylesheet says so (--views-flow: column, portrait). Each gets an equal cell, less its
// caption and border.
export function fitViews(container, views) {
  const style = getComputedStyle(container);
  const stacked = style.getPropertyValue("--views-flow").trim() === "column";
  const list = Object.values(views);
  const gap = (parseFloat(stacked ? style.rowGap : style.columnGap) || 0) * (list.length - 1);
  const cellW = stacked ? container.clientWidth : (container.clientWidth - gap) / list.length;
  const cellH = stacked ? (container.clientHeight - gap) / list.length : container.clientHeight;
  for (const view of list) {
    const figure = view.canvas.closest("figure");
    const chromeW = figure.offsetWidth - figure.clientWidth; // its border
    const chromeH = figure.offsetHeight - view.wrap.offsetHeight;
    view.fitTo(Math.floor(cellW - chromeW), Math.floor(cellH - chromeH));
    figure.style.width = `${view.wrap.offsetWidth + chromeW}px`; // not the caption's width
  }
}

// The magnifier shown while a pointer is down on a view: 3x what the view shows, centred on
// the point that will be placed, floating above and to the left of the finger so the
// finger does not cover it (flipped when that would leave the screen).

import { COLORS } from "./draw.js";

const SIZE_CSS = 160;
const ZOOM = 3;
const OFFSET_CSS = 110; // from the finger to the loupe's centre, along each axis
const EDGE_CSS = 6;

export class Loupe {
  constructor(element) {
    this.el = element;
    this.canvas = element.querySelector("canvas");
    this.ctx = this.canvas.getContext("2d");
    this.view = null;
    this.point = null; // image px
    this.color = "#ffffff";
    this.dpr = 0;
    element.style.width = element.style.height = `${SIZE_CSS}px`;
  }

  // (u, v): the image point under the crosshair; (x, y): the finger, client px.
  show(view, u, v, x, y, color) {
    if (this.view && this.view !== view) this.view.onRendered = null;
    this.view = view;
    this.point = [u, v];
    this.color = color;
    view.onRendered = () => this.draw();
    this.place(x, y);
    this.el.hidden = false;
    this.draw();
  }

  hide() {
    if (this.view) this.view.onRendered = null;
    this.view = null;
    this.el.hidden = true;
  }

  place(x, y) {
    let cx = x - OFFSET_CSS;
    let cy = y - OFFSET_CSS;
    const half = SIZE_CSS / 2;
    if (cx - half < EDGE_CSS) cx = x + OFFSET_CSS;
    if (cy - half < EDGE_CSS) cy = y + OFFSET_CSS;
    cx = Math.min(cx, window.innerWidth - half - EDGE_CSS);
    cy = Math.min(cy, window.innerHeight - half - EDGE_CSS);
    this.el.style.transform = `translate(${cx - half}px, ${cy - half}px)`;
  }

  draw() {
    const view = this.view;
    if (!view) return;
    const dpr = window.devicePixelRatio || 1;
    if (dpr !== this.dpr) {
      this.dpr = dpr;
      this.canvas.width = this.canvas.height = Math.round(SIZE_CSS * dpr);
    }
    const ctx = this.ctx;
    const half = SIZE_CSS / 2;
    const s = ZOOM / view.unit; // loupe CSS px per image px
    const [u, v] = this.point;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    ctx.setTransform(dpr * s, 0, 0, dpr * s, dpr * (half - s * (u + 0.5)), dpr * (half - s * (v + 0.5)));
    // Sharp pixels once they are big enough to pick one; smooth below that.
    ctx.imageSmoothingEnabled = s < 3;
    ctx.fillStyle = "#0d141b";
    ctx.fillRect(-1, -1, view.width + 2, view.height + 2);
    if (view.bitmap) ctx.drawImage(view.bitmap, 0, 0, view.width, view.height);
    ctx.translate(0.5, 0.5);
    view.drawOverlays(ctx, view.unit / ZOOM, { showDrag: false });

    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    this.crosshair(ctx, half);
  }

  crosshair(ctx, half) {
    const gap = 7;
    const arm = 34;
    const lines = () => {
      ctx.beginPath();
      for (const [dx, dy] of [[1, 0], [-1, 0], [0, 1], [0, -1]]) {
        ctx.moveTo(half + dx * gap, half + dy * gap);
        ctx.lineTo(half + dx * arm, half + dy * arm);
      }
      ctx.stroke();
    };
    ctx.lineCap = "round";
    ctx.strokeStyle = COLORS.outline;
    ctx.lineWidth = 4;
    lines();
    ctx.strokeStyle = this.color;
    ctx.lineWidth = 2;
    lines();
    ctx.beginPath();
    ctx.arc(half, half, 1.5, 0, 2 * Math.PI);
    ctx.fillStyle = this.color;
    ctx.fill();
  }
}

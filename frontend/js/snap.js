// Snapping a tap to what the camera sees (POST /vision/snap): while a point is being placed,
// the backend is asked for the strongest edge line or corner near the point under the
// loupe's crosshair. The page draws that suggestion (a ring on the snapped point, the edge
// it lies on) in the view and in the loupe; releasing there places the point on it. The
// operator refuses a snap by sliding away from it, by turning snapping off, or afterwards
// with "Keep my tap", which puts the point back where the finger was.

import { app } from "./store.js";

// A suggestion is only taken for the pixel it was asked for: released further from it than
// this, the finger has moved on and the suggestion shown is not the one for the release.
const SAME_PIXEL_PX = 1.0;
const STORAGE_KEY = "uw3hil.snap";

export class Snapper {
  constructor(rest, { onChanged }) {
    this.rest = rest;
    this.onChanged = onChanged; // a suggestion came or went: redraw that view
    this.busy = false;
    this.pending = null; // the newest {camera, pixel} waiting for the one in flight
    this.generation = 0; // bumped on release and on a toggle: older answers are dropped
    this.enabled = localStorage.getItem(STORAGE_KEY) !== "off";
    this.button = document.getElementById("btn-snap");
    this.button.addEventListener("click", () => this.toggle());
    this.render();
  }

  toggle() {
    this.enabled = !this.enabled;
    localStorage.setItem(STORAGE_KEY, this.enabled ? "on" : "off");
    this.drop();
    this.render();
  }

  render() {
    this.button.setAttribute("aria-pressed", String(this.enabled));
    this.button.textContent = this.enabled ? "Snap: on" : "Snap: off";
    this.button.title = this.enabled
      ? "A point being placed snaps to the nearest strong edge or corner (the ring): slide away from the ring to keep your own point"
      : "Points are placed exactly where released";
  }

  // The point under the crosshair moved: ask for its snap (at most one request in flight).
  track(camera, pixel) {
    if (!this.enabled) return;
    this.pending = { camera, pixel: [pixel[0], pixel[1]], generation: this.generation };
    if (!this.busy) this.next();
  }

  async next() {
    const job = this.pending;
    if (!job) return;
    this.pending = null;
    this.busy = true;
    try {
      const answer = await this.rest.post("/vision/snap", { camera: job.camera, pixel: job.pixel });
      if (job.generation === this.generation && app.drag?.camera === job.camera) {
        app.snap = answer?.snapped ? { ...answer, asked: job.pixel } : null;
        this.onChanged(job.camera);
      }
    } catch {
      // No frame yet, or the backend is away: the point is placed where released.
    } finally {
      this.busy = false;
      if (this.pending) this.next();
    }
  }

  // The point is released at `pos`: the snapped point if the suggestion shown is for it.
  take(camera, pos) {
    const s = app.snap;
    this.drop();
    if (!this.enabled || !s || s.camera !== camera) return null;
    const moved = Math.hypot(pos[0] - s.asked[0], pos[1] - s.asked[1]);
    return moved <= SAME_PIXEL_PX ? [s.snapped[0], s.snapped[1]] : null;
  }

  drop() {
    this.generation += 1;
    this.pending = null;
    const camera = app.snap?.camera;
    app.snap = null;
    if (camera) this.onChanged(camera);
  }
}

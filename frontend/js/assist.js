// The assistance workflow after the taps: epipolar guides, the target estimate, the path
// preview and Go. Each request carries a generation number so a late answer to an older
// set of taps never overwrites a newer one.

import { app, emit, iHoldControl, otherCamera, tapsComplete } from "./store.js";
import { h, num, setEnabled, setLine, setText } from "./format.js";
import { showError, showMessage } from "./message.js";
import {
  COLLISION_ADVICE, describeCollision, describeRedo, describeRefusal, planReason, goReason,
} from "./reasons.js";

// Display hints only (the backend decides what it refuses): a wide ray gap or a shallow
// plane angle make the estimate less trustworthy (the paper, eqs. 2-3; docs/assistance.md).
const RAY_GAP_WARN_MM = 30;
const PLANE_ANGLE_WARN_DEG = 10;

export class Assist {
  constructor(rest, views) {
    this.rest = rest;
    this.views = views;
    this.generation = 0; // bumped by every change of the taps
    this.clears = 0; // bumped by Clear taps: guides asked for before it are stale
    this.epi = { left: { busy: false, pending: null }, right: { busy: false, pending: null } };
    this.planning = false;
    this.going = false;
    this.estimateEl = document.getElementById("estimate-info");
    this.planEl = document.getElementById("plan-info");
    this.planButton = document.getElementById("btn-plan");
    this.goButton = document.getElementById("btn-go");
    this.planButton.addEventListener("click", () => this.plan());
    this.goButton.addEventListener("click", () => this.go());
    this.fetching = false;
    this.inflight = 0; // target estimates on their way
    this.targetSetAt = 0;
    this.previewRan = false;
    this.refusal = null;
    this.planRefusal = null;
    this.forgetting = Promise.resolve();
  }

  redraw() {
    this.views.left.invalidate();
    this.views.right.invalidate();
  }

  // -- epipolar guides ------------------------------------------------------------------
  // At most one request in flight per view; a newer pixel replaces the waiting one.
  epipolar(camera, pixel) {
    const slot = this.epi[camera];
    slot.pending = { pixel: [pixel[0], pixel[1]], clears: this.clears };
    if (!slot.busy) this.nextEpipolar(camera);
  }

  async nextEpipolar(camera) {
    const slot = this.epi[camera];
    const job = slot.pending;
    if (!job) return;
    slot.pending = null;
    slot.busy = true;
    try {
      const answer = await this.rest.post("/vision/epipolar", { camera, pixel: job.pixel });
      if (job.clears === this.clears && (app.taps[camera].t || app.drag?.camera === camera)) {
        app.epipolar[answer?.camera ?? otherCamera(camera)] = answer?.points ?? null;
        this.views[otherCamera(camera)].invalidate();
        emit("taps"); // the step line mentions the guide
      }
    } catch (err) {
      if (err.status !== 401) showError("Epipolar guide", err);
    } finally {
      slot.busy = false;
      if (slot.pending) this.nextEpipolar(camera);
    }
  }

  // -- taps → target --------------------------------------------------------------------
  tapsMoving(camera, key, pos) {
    if (key === "t") this.epipolar(camera, pos);
  }

  tapPlaced(camera, key) {
    this.generation += 1;
    app.redo = []; // the taps changed: the last refusal's advice is spent
    if (key === "t") this.epipolar(camera, app.taps[camera].t);
    // Only the holder of the control lock sets the target (the one Go drives to).
    if (tapsComplete() && iHoldControl()) this.estimate();
    else this.renderEstimate("idle");
  }

  // A point just placed was taken back (the first tap of a double tap): no estimate from
  // it, no guide from a T that is gone, and no target from taps that are now incomplete.
  tapRemoved(camera, key) {
    this.generation += 1;
    if (key === "t") app.epipolar[otherCamera(camera)] = null;
    this.dropTarget();
  }

  tapsCleared() {
    this.generation += 1;
    this.clears += 1;
    app.epipolar = { left: null, right: null };
    this.dropTarget();
  }

  // The target, its preview and any refusal gone, here and on the backend.
  dropTarget() {
    const hadTarget = app.target !== null;
    app.target = null;
    app.preview = null;
    this.setPlanRefusal(null);
    this.refusal = null;
    app.redo = [];
    this.renderEstimate("idle");
    this.renderPlan();
    this.redraw();
    if (hadTarget) this.forgetOnServer();
  }

  // A refused or cleared estimate leaves the backend's older target in place (a refused
  // command changes nothing): forget it there too, so no one plans to a target that is no
  // longer on screen.
  forgetOnServer() {
    if (!iHoldControl()) return; // the target is the holder's: nobody else may change it
    // Kept as a promise: the next estimate waits for it, or a slow DELETE could land after
    // the new POST and forget the new target instead.
    this.forgetting = this.rest.del("/targets/current").catch((err) => {
      if (err.status !== 404) showError("Forgetting the target", err);
    });
  }

  async estimate() {
    const generation = this.generation;
    const taps = structuredClone(app.taps);
    this.inflight += 1;
    this.renderEstimate("estimating");
    try {
      await this.forgetting;
      if (generation !== this.generation) return;
      const target = await this.rest.post("/targets", taps, { timeoutMs: 15000 });
      if (generation !== this.generation) return;
      this.setTarget(target);
    } catch (err) {
      if (generation !== this.generation) return;
      app.target = null;
      app.preview = null;
      this.setPlanRefusal(null); // it was a path to the old target
      this.refusal = err;
      app.redo = err.body?.redo ?? [];
      if (err.status === 422) this.forgetOnServer();
      this.renderEstimate("refused");
      this.renderPlan();
      this.redraw();
    } finally {
      this.inflight -= 1;
    }
  }

  setTarget(target) {
    app.target = target;
    if (target) app.redo = [];
    this.targetSetAt = performance.now();
    app.preview = null; // planned for another goal
    this.setPlanRefusal(null); // so was a refused path
    this.renderEstimate(target ? "ok" : "idle");
    this.renderPlan();
    this.redraw();
    emit("taps"); // Clear taps also clears a target
  }

  // The page was (re)loaded: show the target the backend already has, if any.
  loadCurrent() {
    if (app.state?.has_target !== false) this.fetchCurrent();
  }

  // -- plan and go ----------------------------------------------------------------------
  async plan() {
    const generation = this.generation;
    this.planning = true;
    this.setPlanRefusal(null); // the old refused path is not what is being checked now
    this.redraw();
    this.refresh();
    this.planEl.dataset.state = "planning";
    setText(this.planEl, "Planning and checking the path…");
    try {
      app.preview = await this.rest.post("/plan", {}, { timeoutMs: 30000 });
      this.previewRan = false;
    } catch (err) {
      app.preview = null;
      // A path refused for taps moved meanwhile is not about the target now on screen.
      if (generation === this.generation) this.setPlanRefusal(err);
    } finally {
      this.planning = false;
    }
    this.renderPlan();
    this.redraw();
    this.refresh();
  }

  // A refused path that came too close is drawn on the views (views.js) until a new target
  // or a new plan replaces it; it is not a plan: nothing is pending, Go stays disabled.
  setPlanRefusal(err) {
    this.planRefusal = err;
    app.refused = err?.kind === "collision" ? err.body?.collision ?? null : null;
  }

  async go() {
    if (this.going) return;
    this.going = true; // a double tap must not send a second Go
    this.refresh();
    try {
      // Go names the plan it confirms: a plan made since (another target) is refused.
      await this.rest.post("/go", { plan_id: app.preview.plan_id });
      showMessage("Moving to the goal. STOP ends the motion at any time.");
    } catch (err) {
      showError("Go", err);
    } finally {
      this.going = false;
      this.refresh();
    }
  }

  // -- state → buttons ------------------------------------------------------------------
  onState(state) {
    this.refresh();
    // The backend recomputes the goal for the present tool possession (eq. 5): fetch it.
    if (app.target && state.holding_tool !== app.target.holding_tool && !this.fetching) {
      this.fetchCurrent();
    }
    // Cleared elsewhere (another station, or a backend restart): do not show a target the
    // backend no longer has. The taps stay, to estimate again from.
    const settled = performance.now() - this.targetSetAt > 1000; // not a state from before it
    if (app.target && state.has_target === false && settled && !this.fetching && !this.inflight) {
      this.setTarget(null);
      showMessage("The backend has no target any more: move a marker or tap again to estimate.");
    }
    if (app.preview && state.motion) this.previewRan = true;
    this.renderPlanStatus(state);
  }

  async fetchCurrent() {
    const generation = this.generation;
    const shown = app.target;
    this.fetching = true;
    try {
      const target = await this.rest.get("/targets/current");
      if (this.unchangedSince(generation, shown)) this.setTarget(target);
    } catch (err) {
      if (err.status === 404) {
        if (this.unchangedSince(generation, shown)) this.setTarget(null);
      } else if (err.status !== 401) showError("Reading the current target", err);
    } finally {
      this.fetching = false;
    }
  }

  // A fetched target is older news than an estimate started or shown since the fetch
  // began: a "no target" answer must not wipe the estimate that landed meanwhile.
  unchangedSince(generation, shown) {
    return generation === this.generation && app.target === shown && !this.inflight;
  }

  refresh() {
    const planWhy = this.planning ? "planning…" : planReason();
    setEnabled(this.planButton, !planWhy, planWhy);
    const goWhy = this.going ? "starting…" : goReason();
    setEnabled(this.goButton, !goWhy, goWhy);
    // Without control the control card already says why. Otherwise name the next step:
    // what stands in the way of the preview while there is none, then what blocks Go.
    let shown = "";
    if (app.state?.motion) shown = ""; // the status line says it is running
    else if (iHoldControl() && planWhy && !app.state?.pending_plan) shown = `Preview path: ${planWhy}.`;
    else if (iHoldControl() && goWhy) shown = `Go: ${goWhy}.`;
    setLine(document.getElementById("go-reason"), shown);
  }

  // -- rendering --------------------------------------------------------------------------
  renderEstimate(status) {
    const el = this.estimateEl;
    el.dataset.state = status;
    const t = app.target;
    if (status === "estimating") {
      el.replaceChildren("Estimating the target…");
    } else if (status === "refused") {
      const redo = describeRedo(app.redo);
      el.replaceChildren(h("div", { class: "refusal" }, describeRefusal("Estimate", this.refusal)),
        redo ? h("div", { class: "advice", id: "estimate-redo" }, redo) : null,
        h("div", { class: "dim" }, "Move a marker to try again, or Clear taps."));
    } else if (status === "ok" && t) {
      const p = t.position_m ?? [];
      const gapWarn = t.ray_gap_mm > RAY_GAP_WARN_MM;
      const angleWarn = Math.min(t.plane_angle_x_deg, t.plane_angle_y_deg) < PLANE_ANGLE_WARN_DEG;
      const kept = t.kept === "y" ? "Y kept" : "X kept";
      const u = t.uncertainty;
      el.replaceChildren(h("dl", { class: "facts" },
        fact("Position", `x ${num(p[0] * 1000)}  y ${num(p[1] * 1000)}  z ${num(p[2] * 1000)} mm`),
        u ? fact("95 % within", `±${(u.position_95_mm ?? []).map((v) => num(v)).join(" × ±")} mm`,
          "", "estimate-position-95") : null,
        u ? fact("Axes 95 %", (u.rotation_95_deg ?? []).map((v, i) => `${"XYZ"[i]} ±${num(v, 1)}°`)
          .join("  "), "", "estimate-axes-95") : null,
        fact("Ray gap", `${num(t.ray_gap_mm, 1)} mm`, gapWarn ? "check T in both views" : ""),
        fact("Plane angles",
          `X ${num(t.plane_angle_x_deg, 1)}°  Y ${num(t.plane_angle_y_deg, 1)}° (${kept})`,
          angleWarn ? "shallow" : ""),
        fact("Offset", `${num(t.offset_mm)} mm ${t.holding_tool ? "(with tool)" : "(no tool)"}`)));
    } else if (tapsComplete() && !iHoldControl()) {
      el.replaceChildren("Take control to estimate a target from these taps.");
    } else {
      el.replaceChildren("Tap T, X and Y on both views.");
    }
  }

  renderPlan() {
    const el = this.planEl;
    const p = app.preview;
    if (this.planRefusal && !p && app.refused) {
      el.dataset.state = "collision";
      el.replaceChildren(h("div", { class: "refusal" }, describeCollision(app.refused)),
        h("div", { class: "advice" }, COLLISION_ADVICE));
    } else if (this.planRefusal && !p) {
      el.dataset.state = "refused";
      el.replaceChildren(h("div", { class: "refusal" }, describeRefusal("Path", this.planRefusal)));
    } else if (p) {
      el.dataset.state = "ok";
      el.replaceChildren(h("dl", { class: "facts" },
        fact("Duration", `${num(p.duration_s, 1)} s`),
        fact("Checks", `min σ ${num(p.min_sigma, 3)} · max error ${num(p.max_check_error_mm, 1)} mm`),
        fact("Goal", p.goal?.position_m ? p.goal.position_m.map((v) => num(v * 1000)).join("  ") + " mm" : "–"),
        fact("Plan", p.plan_id, "", "plan-id"),
        fact("Status", "", "", "plan-status")));
      this.renderPlanStatus(app.state);
    } else {
      el.dataset.state = "idle";
      el.replaceChildren(app.target ? "Press Preview path to plan to the goal." : "No path yet.");
    }
  }

  renderPlanStatus(state) {
    const el = document.getElementById("plan-status");
    if (!el || !state) return;
    let text = "not run";
    if (state.motion) text = `running (${num((state.motion.progress ?? 0) * 100)} %)`;
    else if (state.pending_plan) text = "checked — press Go to run it";
    else if (this.previewRan && state.last_result?.reached) {
      text = `reached, error ${num(state.last_result.position_error_mm, 1)} mm`;
    } else if (this.previewRan) text = "stopped before the goal: preview again to go on";
    else text = "no longer pending: preview again";
    setText(el, text);
  }
}

function fact(name, value, warning = "", id = null) {
  const dd = h("dd", id ? { id } : {}, value);
  if (warning) dd.append(h("span", { class: "warn" }, ` — ${warning}`));
  return [h("dt", {}, name), dd];
}

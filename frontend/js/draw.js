// Canvas primitives for the camera views and the loupe. Coordinates are image pixels with
// (0, 0) at the centre of the top-left pixel: callers translate the context by half a pixel
// first. `unit` is image pixels per CSS pixel, so markers, labels and line widths keep the
// same size on screen whatever the view's scale, and stay readable on murky video: every
// stroke has a dark outline under it.

export const COLORS = {
  t: "#ffd400", // T, the grip centre: yellow
  x: "#ff6b6b", // X, along the approach: red like the x axis
  y: "#5dff8f", // Y, along the normal: green like the y axis
  axisX: "#ff3b3b",
  axisY: "#2ee66b",
  axisZ: "#4f8dff",
  epipolar: "#00e5ff",
  path: "#ff00ff", // the previewed path (the tests look for this magenta)
  // A refused path's too-close stretch: a red of its own, apart from the x axis's and the
  // X marker's (the tests look for this one exactly).
  collision: "#ff2020",
  // The 95 % position ellipse: an orange of its own, apart from T's yellow (the tests look
  // for this one exactly).
  ellipse: "#ff9a1f",
  redo: "#ffb020", // a tap the backend asks to place again: the page's warning colour
  // A snap suggestion: white, apart from every marker's colour (the tests look for it).
  snap: "#ffffff",
  outline: "rgba(0, 0, 0, 0.85)",
};
const CONE_FILL_ALPHA = 0.3;

export const MARKER_RADIUS_CSS = 13;
// Each letter sits in its own direction from its ring: T, X and Y are often only a few
// pixels apart, and their tags must not cover each other.
const TAG_DIRECTION = { T: [1, -1], X: [1, 1], Y: [-1, -1] };
const FONT = "system-ui, -apple-system, 'Segoe UI', sans-serif";

const isPoint = (p) => Array.isArray(p) && p.length >= 2 && Number.isFinite(p[0]) && Number.isFinite(p[1]);

function strokePath(ctx, points) {
  ctx.beginPath();
  let started = false;
  for (const p of points) {
    if (!isPoint(p)) {
      started = false; // a gap (a point behind the camera) breaks the line
      continue;
    }
    if (started) ctx.lineTo(p[0], p[1]);
    else ctx.moveTo(p[0], p[1]);
    started = true;
  }
  ctx.stroke();
}

// width and dash are in CSS px; minWidthPx is a floor in image px.
export function polyline(ctx, points, unit, { color, width = 3, dash = null, minWidthPx = 0 }) {
  if (!Array.isArray(points) || points.length < 2) return;
  const lw = Math.max(width * unit, minWidthPx);
  ctx.save();
  ctx.setLineDash(dash ? dash.map((d) => d * unit) : []);
  outlined(ctx, points, unit, color, lw);
  ctx.restore();
}

// The line in its colour over a dark outline 3 CSS px wider, so it reads on any water.
function outlined(ctx, points, unit, color, lw) {
  ctx.lineJoin = "round";
  ctx.lineCap = "round";
  ctx.strokeStyle = COLORS.outline;
  ctx.lineWidth = lw + 3 * unit;
  strokePath(ctx, points);
  ctx.strokeStyle = color;
  ctx.lineWidth = lw;
  strokePath(ctx, points);
}

// A stretch to warn of: twice as thick as a path, in its colour all along, with a dark
// dashed line down its middle, so it stands apart from a plain line by its width and
// pattern too, not by colour alone (red and magenta are close for a colour-blind eye).
export function warningLine(ctx, points, unit, { color, width = 7, dash = [6, 5] }) {
  if (!Array.isArray(points) || points.length < 2) return;
  const lw = width * unit;
  ctx.save();
  outlined(ctx, points, unit, color, lw);
  ctx.lineCap = "butt"; // square dash ends: the gaps stay open
  ctx.setLineDash(dash.map((d) => d * unit));
  ctx.strokeStyle = COLORS.outline;
  ctx.lineWidth = lw / 3;
  strokePath(ctx, points);
  ctx.restore();
}

// A closed outline (the 95 % position ellipse): the outlined line, closed on itself.
export function closedLine(ctx, points, unit, { color, width = 2 }) {
  if (!Array.isArray(points) || points.length < 3 || !points.every(isPoint)) return;
  ctx.save();
  outlined(ctx, [...points, points[0]], unit, color, width * unit);
  ctx.restore();
}

// A 95 % cone around an axis (its image, a convex polygon): a translucent fill in the
// axis's colour with a thin edge in it over a dark one, under the axis line itself.
export function cone(ctx, points, unit, color) {
  if (!Array.isArray(points) || points.length < 3 || !points.every(isPoint)) return;
  ctx.save();
  ctx.beginPath();
  points.forEach(([u, v], i) => (i ? ctx.lineTo(u, v) : ctx.moveTo(u, v)));
  ctx.closePath();
  ctx.globalAlpha = CONE_FILL_ALPHA;
  ctx.fillStyle = color;
  ctx.fill();
  ctx.globalAlpha = 1;
  ctx.lineJoin = "round";
  ctx.strokeStyle = COLORS.outline;
  ctx.lineWidth = 3 * unit;
  ctx.stroke();
  ctx.strokeStyle = color;
  ctx.lineWidth = 1.5 * unit;
  ctx.stroke();
  ctx.restore();
}

// A snap suggestion while a point is placed: the edge it lies on (thin, dashed) and a ring on
// the snapped point with a dot at its centre, where the point goes on release.
export function snapSuggestion(ctx, snap, unit) {
  if (!isPoint(snap?.snapped)) return;
  if (Array.isArray(snap.line)) polyline(ctx, snap.line, unit, { color: COLORS.snap, width: 1.5, dash: [4, 3] });
  const [u, v] = snap.snapped;
  ctx.save();
  for (const [color, width] of [[COLORS.outline, 5], [COLORS.snap, 2.5]]) {
    ctx.beginPath();
    ctx.arc(u, v, 6 * unit, 0, 2 * Math.PI);
    ctx.strokeStyle = color;
    ctx.lineWidth = width * unit;
    ctx.stroke();
  }
  ctx.beginPath();
  ctx.arc(u, v, 1.5 * unit, 0, 2 * Math.PI);
  ctx.fillStyle = COLORS.snap;
  ctx.fill();
  ctx.restore();
}

// A tap the backend asks to place again: a dashed ring in the warning colour around its
// marker and "redo" beside it, so the operator sees which one to move.
export function redoRing(ctx, p, unit) {
  if (!isPoint(p)) return;
  const r = MARKER_RADIUS_CSS * unit * 2;
  ctx.save();
  ctx.setLineDash([5 * unit, 4 * unit]);
  for (const [color, width] of [[COLORS.outline, 6], [COLORS.redo, 3]]) {
    ctx.beginPath();
    ctx.arc(p[0], p[1], r, 0, 2 * Math.PI);
    ctx.strokeStyle = color;
    ctx.lineWidth = width * unit;
    ctx.stroke();
  }
  ctx.restore();
  label(ctx, "redo", p[0], p[1] + r + 12 * unit, unit, COLORS.redo, { size: 13, align: "center" });
}

export function label(ctx, text, u, v, unit, color, { size = 15, align = "left" } = {}) {
  ctx.save();
  ctx.font = `700 ${size * unit}px ${FONT}`;
  ctx.textAlign = align;
  ctx.textBaseline = "middle";
  const w = ctx.measureText(text).width;
  const pad = 4 * unit;
  const x0 = align === "left" ? u : align === "right" ? u - w : u - w / 2;
  ctx.fillStyle = "rgba(0, 0, 0, 0.72)";
  ctx.fillRect(x0 - pad, v - size * unit * 0.62, w + 2 * pad, size * unit * 1.24);
  ctx.fillStyle = color;
  ctx.fillText(text, u, v);
  ctx.restore();
}

// A tap marker: ring, crosshair with an open centre (the exact pixel stays visible), a
// centre dot, and the letter on a dark tag up and to the right.
export function marker(ctx, p, letter, color, unit, { lifted = false } = {}) {
  if (!isPoint(p)) return;
  const [u, v] = p;
  const r = MARKER_RADIUS_CSS * unit * (lifted ? 1.25 : 1);
  ctx.save();
  const ring = () => {
    ctx.beginPath();
    ctx.arc(u, v, r, 0, 2 * Math.PI);
    for (const [dx, dy] of [[1, 0], [-1, 0], [0, 1], [0, -1]]) {
      ctx.moveTo(u + dx * r * 0.4, v + dy * r * 0.4);
      ctx.lineTo(u + dx * r * 1.45, v + dy * r * 1.45);
    }
    ctx.stroke();
  };
  ctx.strokeStyle = COLORS.outline;
  ctx.lineWidth = 6 * unit;
  ring();
  ctx.strokeStyle = color;
  ctx.lineWidth = 2.5 * unit;
  ring();
  ctx.beginPath();
  ctx.arc(u, v, 1.6 * unit, 0, 2 * Math.PI);
  ctx.fillStyle = color;
  ctx.fill();
  ctx.restore();
  const [dx, dy] = TAG_DIRECTION[letter] ?? [1, -1];
  label(ctx, letter, u + dx * r * 1.25, v + dy * r * 1.25, unit, color,
    { size: 16, align: dx > 0 ? "left" : "right" });
}

// A projected frame {origin, x, y, z} (each [u, v]): axes red, green, blue with letters.
export function frameAxes(ctx, frame, unit, { dashed = false, name = "" } = {}) {
  if (!frame || !isPoint(frame.origin)) return;
  const dash = dashed ? [9, 6] : null;
  const axes = [["x", COLORS.axisX], ["y", COLORS.axisY], ["z", COLORS.axisZ]];
  for (const [axis, color] of axes) {
    if (!isPoint(frame[axis])) continue;
    polyline(ctx, [frame.origin, frame[axis]], unit, { color, width: 3, dash });
    label(ctx, axis, frame[axis][0] + 6 * unit, frame[axis][1], unit, color, { size: 14 });
  }
  ctx.save();
  ctx.beginPath();
  ctx.arc(frame.origin[0], frame.origin[1], 4 * unit, 0, 2 * Math.PI);
  ctx.fillStyle = "#ffffff";
  ctx.strokeStyle = COLORS.outline;
  ctx.lineWidth = 2 * unit;
  ctx.fill();
  ctx.stroke();
  ctx.restore();
  if (name) {
    label(ctx, name, frame.origin[0] - 8 * unit, frame.origin[1] + 14 * unit, unit, "#ffffff",
      { size: 12, align: "right" });
  }
}

export function placeholder(ctx, width, height, text) {
  ctx.save();
  ctx.fillStyle = "#0d141b";
  ctx.fillRect(0, 0, width, height);
  ctx.fillStyle = "#7f93a6";
  ctx.font = `600 ${Math.round(height / 16)}px ${FONT}`;
  ctx.textAlign = "center";
  ctx.textBaseline = "middle";
  ctx.fillText(text, width / 2, height / 2);
  ctx.restore();
}

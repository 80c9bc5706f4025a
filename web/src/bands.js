// How sure the estimate is, drawn the same way on the live and review plots: the 95 %
// interval as a band around the estimate, the proven range as a lighter band around that
// (while the joint is held by friction, what the robot's data prove about the ankle torque,
// wider than the interval; while it moves, the interval itself), and grey spans where the
// joint is held (there the ankle torque is only known within the band). No inline styles:
// the legend's look is in talus.css (classes band-legend, swatch, band, proven, held).
import { el } from "./common.js";

export const BAND_FILL = "rgba(192,57,43,0.18)";
/** Lighter than the interval: a wider statement, what is proven rather than likely. */
export const PROVEN_FILL = "rgba(192,57,43,0.07)";
export const PASSIVE_FILL = "rgba(40,116,216,0.14)";
export const ACTIVE_FILL = "rgba(230,126,34,0.16)";
export const HELD_FILL = "rgba(90,100,120,0.16)";
export const BAND_TEXT = "95 % interval: the ankle torque lies in the band with 95 % confidence";
export const HELD_TEXT = "held by friction: the ankle torque is only known within the band";
export const PROVEN_TEXT = "proven range (joint held: what the robot's data prove)";
/** A point counts as held when at least this share of its samples is (decimated data). */
export const HELD_SHARE = 0.5;

/** ``[t0, t1]`` spans where ``held[i] >= HELD_SHARE`` (``t`` increasing; null: unknown). */
export function heldSpans(t, held) {
  const spans = [];
  let start = null;
  for (let i = 0; i < t.length; i++) {
    const on = held[i] != null && held[i] >= HELD_SHARE;
    if (on && start === null) start = t[i];
    if (!on && start !== null) {
      spans.push([start, t[i]]);
      start = null;
    }
  }
  if (start !== null && t.length) spans.push([start, t[t.length - 1]]);
  return spans;
}

/** A uPlot plugin that shades ``getSpans()`` under the series; ``onDraw(n)`` gets the
 *  number of spans drawn (for tests and the benchmark). */
export function heldShade(getSpans, onDraw = () => {}) {
  return {
    hooks: {
      drawClear: [(u) => {
        const spans = getSpans();
        const { ctx, bbox } = u;
        const xmin = u.scales.x.min;
        const xmax = u.scales.x.max;
        let drawn = 0;
        ctx.save();
        ctx.fillStyle = HELD_FILL;
        for (const [a, b] of spans) {
          if (b < xmin || a > xmax) continue;
          const x0 = u.valToPos(Math.max(a, xmin), "x", true);
          const x1 = u.valToPos(Math.min(b, xmax), "x", true);
          ctx.fillRect(x0, bbox.top, Math.max(1, x1 - x0), bbox.height);
          drawn++;
        }
        ctx.restore();
        onDraw(drawn);
      }],
    },
  };
}

/** The legend under a plot with bands: what the two bands and the grey spans mean. */
export function bandLegend(id) {
  return el("div", { class: "band-legend", id },
    el("span", { class: "item" }, el("span", { class: "swatch band" }), BAND_TEXT),
    el("span", { class: "item" }, el("span", { class: "swatch proven" }), PROVEN_TEXT),
    el("span", { class: "item" }, el("span", { class: "swatch held" }), HELD_TEXT));
}

/** Points where the proven range shows beyond the 95 % interval (for tests: the lighter
 *  band is drawn only where it is wider). */
export function provenPoints(lo, hi, min, max) {
  let n = 0;
  for (let i = 0; i < lo.length; i++) {
    if (min[i] == null || max[i] == null || lo[i] == null || hi[i] == null) continue;
    if (max[i] - min[i] > hi[i] - lo[i] + 1e-6) n++;
  }
  return n;
}

/** The lower and upper series of a band (uPlot draws the fill between them, no line). */
export const edge = (label) => ({ label, stroke: "rgba(0,0,0,0)", width: 0,
  points: { show: false } });

/** Observable share and coverage as percentages for the tables (null: "—"). */
export const pct = (v) => (v == null ? null : 100 * v);

/* Time plots with the vendored uPlot (web/vendor/uplot, MIT): the live
 * history of a run (tau_hat, k_hat, y - d, d / r / y / F) with pause, zoom,
 * a cursor readout and a time window, and the overlays of the compare view.
 * A run with two actuators adds its extra plots (actuators.js), which
 * follow the same zoom, cursor and window.
 *
 * Zoom: drag across a plot (its x range goes to every live plot, and the
 * view stops following the run); double-click or "Live" returns to it.
 * The cursor is shared by the live plots; each plot's legend reads the
 * values under it. */
import uPlot from "../vendor/uplot/uPlot.esm.js";
import {$} from "./format.js";

export const COLORS = {
  est: "#1f77b4", truth: "#555", d: "#2ca02c", r: "#e0a400", y: "#1f77b4", F: "#9467bd", err: "#c2185b",
  target: "#d62728",
};
// the compare view's recordings, in order
export const PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2"];

const HEIGHT = 170;
const AXIS_SIZE = 64;     // px of each y axis, left and right, so the time axes line up
const DRAW_MS = 200;      // live plots redraw at most 5 times a second: the loop's machine may be this one

/* One uPlot in ``container``, as wide as it; ``series``: [{label, stroke,
 * dash, scale, value}] after the time axis; ``axes``: the y axes by scale. */
export function timePlot(container, {title, series, axes, sync, onZoom}) {
  const opts = {
    title, width: Math.max(200, container.clientWidth), height: HEIGHT,
    cursor: {sync: sync ? {key: sync, setSeries: false} : undefined, drag: {x: true, y: false}},
    // an empty plot still draws its axes: a range before there is data
    scales: {x: {time: false, range: (u, min, max) => min == null || max == null ? [0, 1] : [min, max]},
             ...Object.fromEntries([...new Set(axes.map(a => a.scale || "y"))].map(k => [k, {
               range: (u, min, max) => min == null || max == null ? [0, 1]
                 : uPlot.rangeNum(min, max, 0.1, true)}]))},
    legend: {live: true},
    series: [{label: "t (s)", value: (u, v) => v == null ? "–" : v.toFixed(3)}, ...series.map(s => ({
      label: s.label, stroke: s.stroke, width: s.width || 1.5, dash: s.dash, scale: s.scale || "y",
      spanGaps: Boolean(s.spanGaps), points: {show: false},
      value: s.value || ((u, v) => v == null ? "–" : Number(v.toPrecision(4)).toString()),
    }))],
    axes: [
      {label: "t (s)", size: 34, labelSize: 16, values: (u, ticks) => ticks.map(v => `${+v.toFixed(3)}`)},
      ...axes.map(a => ({scale: a.scale || "y", label: a.label, side: a.side === "right" ? 1 : 3, size: AXIS_SIZE,
                        labelSize: 16, grid: {show: a.side !== "right"}, ...(a.values ? {values: a.values} : {})})),
      // a blank right axis where a plot has none: every plot's time axis then spans the same width
      ...(axes.some(a => a.side === "right") ? [] : [{scale: axes[0].scale || "y", side: 1, size: AXIS_SIZE,
        grid: {show: false}, ticks: {show: false}, values: (u, ticks) => ticks.map(() => "")}]),
    ],
    hooks: {setSelect: [u => {
      if (u.select.width > 2 && onZoom) {
        onZoom(u.posToVal(u.select.left, "x"), u.posToVal(u.select.left + u.select.width, "x"));
      }
      u.setSelect({left: 0, top: 0, width: 0, height: 0}, false);
    }]},
  };
  // the zoom is ours to apply (to every live plot), not uPlot's
  opts.cursor.drag.setScale = false;
  const plot = new uPlot(opts, [[], ...series.map(() => [])], container);
  return plot;
}

/* Keep each plot as wide as its box. */
export function fitWidth(plots) {
  for (const p of plots) {
    const w = Math.max(200, p.root.parentElement.clientWidth);
    if (Math.abs(w - p.width) > 1) p.setSize({width: w, height: HEIGHT});
  }
}

/* --- the live plots ------------------------------------------------------ */
export class LivePlots {
  constructor() {
    const zoom = (a, b) => this.zoom(a, b);
    const ms = {value: (u, v) => v == null ? "–" : v.toFixed(2)};
    this.tau = timePlot($("plot-tau"), {title: "τ̂ (ms)", sync: "live", onZoom: zoom, axes: [{label: "τ̂ (ms)"}], series: [
      {label: "tau_hat", stroke: COLORS.est, ...ms}, {label: "tau true", stroke: COLORS.truth, dash: [6, 4], ...ms}]});
    this.k = timePlot($("plot-k"), {title: "k̂ (dimensionless)", sync: "live", onZoom: zoom, axes: [{label: "k̂ (1)"}], series: [
      {label: "k_hat", stroke: COLORS.est}, {label: "k true", stroke: COLORS.truth, dash: [6, 4]}]});
    this.err = timePlot($("plot-error"), {title: "tracking error y − d (mm)", sync: "live", onZoom: zoom,
      axes: [{label: "y − d (mm)"}], series: [{label: "y − d", stroke: COLORS.err, ...ms}]});
    this.dry = timePlot($("plot-dry"), {title: "d, r, y (mm) and F (kN)", sync: "live", onZoom: zoom,
      axes: [{label: "d, r, y (mm)"}, {scale: "F", label: "F (kN)", side: "right",
              values: (u, ticks) => ticks.map(v => this.force === false ? "" : String(+v.toPrecision(4)))}], series: [
        {label: "d desired", stroke: COLORS.d, width: 3, ...ms}, {label: "r command", stroke: COLORS.r, ...ms},
        {label: "y measured", stroke: COLORS.y, ...ms}, {label: "F", stroke: COLORS.F, scale: "F", ...ms},
        // an OpenSees run: the target each analysis step heads for (shown once there is one)
        {label: "target (OpenSees)", stroke: COLORS.target, dash: [4, 3], ...ms}]});
    this.own = [this.tau, this.k, this.err, this.dry];
    this.all = this.own;
    this.extra = null;         // a run with two actuators: actuators.actuatorPlots
    this.paused = false;
    this.range = null;         // [t0, t1] while zoomed
    this.windowS = Infinity;
    this.samples = null;
    this.pending = false;
    for (const p of this.own) p.over.addEventListener("dblclick", () => this.live());
    $("plot-pause").addEventListener("click", () => this.setPaused(!this.paused));
    $("plot-live").addEventListener("click", () => this.live());
    $("plot-window").addEventListener("change", ev => {
      this.windowS = ev.target.value === "all" ? Infinity : Number(ev.target.value);
      this.range = null;
      this.draw(true);
    });
    window.addEventListener("resize", () => fitWidth(this.all));
    this.showControls();
  }

  /* A new run: its samples (``stream.Samples``), whether its rig has true
   * values and a force; ``extra``: a run with two actuators' plots
   * (``actuators.actuatorPlots``), or null: none, as before. */
  follow(samples, {simulated, force, extra = null}) {
    if (this.extra) this.extra.remove();
    this.extra = extra ? extra({first: {tau: this.tau, k: this.k, err: this.err, dry: this.dry},
                                onZoom: (a, b) => this.zoom(a, b), onLive: () => this.live(), force}) : null;
    this.all = this.extra ? [...this.own, ...this.extra.plots] : this.own;
    this.samples = samples;
    this.range = null;
    this.setPaused(false);
    this.tau.setSeries(2, {show: simulated});
    this.k.setSeries(2, {show: simulated});
    this.dry.setSeries(4, {show: force});
    this.target = null;         // shown or not: decided by the first draw with samples
    // the axis keeps its width (the time axes line up); without a force it is blank
    this.force = force;
    this.dry.axes[2].label = force ? "F (kN)" : "";
    this.draw(true);
  }

  setPaused(paused) {
    this.paused = paused;
    this.showControls();
    if (!paused) this.draw(true);
  }

  zoom(t0, t1) {
    this.range = [Math.min(t0, t1), Math.max(t0, t1)];
    this.showControls();
    this.applyRange();
  }

  live() {
    this.range = null;
    this.setPaused(false);
  }

  showControls() {
    $("plot-pause").textContent = this.paused ? "Resume" : "Pause";
    $("plot-pause").setAttribute("aria-pressed", String(this.paused));
    $("plot-live").hidden = !(this.paused || this.range);
    const what = this.range ? `zoomed to ${this.range[0].toFixed(2)}–${this.range[1].toFixed(2)} s`
      : this.paused ? "paused: the run goes on, the plots wait" : "following the run";
    $("plot-state").textContent = what;
    $("plots").dataset.state = this.range ? "zoomed" : this.paused ? "paused" : "live";
  }

  /* New samples arrived: redraw soon (unless paused), at most every DRAW_MS. */
  changed() {
    if (this.paused || this.pending) return;
    this.pending = true;
    setTimeout(() => requestAnimationFrame(() => { this.pending = false; this.draw(); }), DRAW_MS);
  }

  draw(force = false) {
    const s = this.samples;
    if (!s || (this.paused && !force)) return;
    fitWidth(this.all);
    const c = s.columns;
    this.tau.setData([c.t, c.tau_hat_ms, c.tau_true_ms], false);
    this.k.setData([c.t, c.k_hat, c.k_true], false);
    this.err.setData([c.t, c.error_mm], false);
    this.dry.setData([c.t, c.d_mm, c.r_mm, c.y_mm, c.F_kN, c.target_mm], false);
    if (this.extra) this.extra.draw(c);
    const target = c.target_mm.some(v => v != null);
    if (target !== this.target) {
      this.target = target;
      this.dry.setSeries(5, {show: target});
    }
    $("plots").dataset.target = String(target);
    $("plots").dataset.points = String(c.t.length);
    this.applyRange();
  }

  applyRange() {
    const t = this.samples ? this.samples.columns.t : [];
    const last = t.length ? t[t.length - 1] : 1;
    const [t0, t1] = this.range || [Number.isFinite(this.windowS) ? Math.max(0, last - this.windowS) : 0,
                                    Math.max(last, 1e-3)];
    for (const p of this.all) p.setScale("x", {min: t0, max: t1});
    $("plots").dataset.range = `${t0},${t1}`;
  }
}

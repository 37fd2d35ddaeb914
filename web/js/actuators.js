/* A run with two actuators (rig.kind = marths: status.actuators = 2) on the
 * Test tab: actuator 2's history plots beside actuator 1's (tau_hat, k_hat,
 * y - d, d / r / y / F), the DOFs X and theta asked and imposed, their
 * synchronisation errors imposed minus asked as a plot and as numbers (the
 * peak and the RMS of the last second), the inter-actuator delay of the
 * last whole second (status.latest.sync), and a set of interlock margin
 * bars per actuator, each against its own limits (status.actuator_safety:
 * rig.safety with rig.actuators[i].safety, health.js renderMargins).
 *
 * Every element here is made when such a run is followed and removed when
 * another is (each carries data-actuators2): a one-actuator run's page is
 * the page it always was, element for element. */
import {$, el, fmtFixed, fmtSig} from "./format.js";
import {MARGINS_2, marginRow} from "./health.js";
import {COLORS, timePlot} from "./plots.js";

const MARK = "data-actuators2";
const RECENT_S = 1.0;            // the synchronisation numbers: the last second of the run
const THETA = {asked: "#ff7f0e", imposed: "#9467bd"};
const ACTUATOR_1 = " · actuator 1";

function made(node) {
  node.setAttribute(MARK, "");
  return node;
}

/* --- the plots (LivePlots.follow takes them as its extra plots) ---------- */

/* Actuator 2's plots, each after actuator 1's of the same quantity, and the
 * DOFs' two; ``first``: LivePlots' own ({tau, k, err, dry}), which are
 * titled "actuator 1" meanwhile.  Returns {plots, draw(columns), remove()}. */
export function actuatorPlots({first, onZoom, onLive, force}) {
  const ms = {value: (u, v) => v == null ? "–" : v.toFixed(2)};
  const mmOrMrad = {value: (u, v) => v == null ? "–" : v.toFixed(3)};
  const box = (after, id) => {
    const node = made(el("div", {cls: "plot", testid: id, id}));
    after.after(node);
    return node;
  };
  const containers = {tau: $("plot-tau"), k: $("plot-k"), err: $("plot-error"), dry: $("plot-dry")};
  const tau = timePlot(box(containers.tau, "plot-tau-2"), {title: "τ̂ (ms) · actuator 2", sync: "live", onZoom,
    axes: [{label: "τ̂ (ms)"}], series: [{label: "tau_hat_2", stroke: COLORS.est, ...ms}]});
  const k = timePlot(box(containers.k, "plot-k-2"), {title: "k̂ (dimensionless) · actuator 2", sync: "live", onZoom,
    axes: [{label: "k̂ (1)"}], series: [{label: "k_hat_2", stroke: COLORS.est}]});
  const err = timePlot(box(containers.err, "plot-error-2"), {title: "tracking error y − d (mm) · actuator 2",
    sync: "live", onZoom, axes: [{label: "y − d (mm)"}], series: [{label: "y_2 − d_2", stroke: COLORS.err, ...ms}]});
  const dry = timePlot(box(containers.dry, "plot-dry-2"), {title: "d, r, y (mm) and F (kN) · actuator 2", sync: "live",
    onZoom, axes: [{label: "d, r, y (mm)"}, {scale: "F", label: force ? "F (kN)" : "", side: "right",
      values: (u, ticks) => ticks.map(v => force ? String(+v.toPrecision(4)) : "")}], series: [
      {label: "d_2 desired", stroke: COLORS.d, width: 3, ...ms}, {label: "r_2 command", stroke: COLORS.r, ...ms},
      {label: "y_2 measured", stroke: COLORS.y, ...ms}, {label: "F_2", stroke: COLORS.F, scale: "F", ...ms}]});
  dry.setSeries(4, {show: force});
  // the specimen's DOFs, after both actuators' d / r / y: asked (the substructure's) and imposed (the strokes')
  const dofsBox = box(dry.root.parentElement, "plot-dofs");
  const dofs = timePlot(dofsBox, {title: "DOFs: X (mm) and θ (mrad), asked and imposed", sync: "live", onZoom,
    axes: [{label: "X (mm)"}, {scale: "theta", label: "θ (mrad)", side: "right"}], series: [
      {label: "X asked", stroke: COLORS.d, width: 3, ...mmOrMrad}, {label: "X imposed", stroke: COLORS.y, ...mmOrMrad},
      {label: "θ asked", stroke: THETA.asked, width: 3, scale: "theta", ...mmOrMrad},
      {label: "θ imposed", stroke: THETA.imposed, scale: "theta", ...mmOrMrad}]});
  const sync = timePlot(box(dofsBox, "plot-sync"), {title: "synchronisation: imposed − asked, X (mm) and θ (mrad)",
    sync: "live", onZoom, axes: [{label: "X − X* (mm)"}, {scale: "theta", label: "θ − θ* (mrad)", side: "right"}],
    series: [{label: "X imposed − asked", stroke: COLORS.est, ...mmOrMrad},
             {label: "θ imposed − asked", stroke: THETA.imposed, scale: "theta", ...mmOrMrad}]});
  const plots = [tau, k, err, dry, dofs, sync];
  for (const p of plots) p.over.addEventListener("dblclick", onLive);
  const titles = Object.values(first).map(p => p.root.querySelector(".u-title"));
  for (const t of titles) t.textContent += ACTUATOR_1;
  $("plots").dataset.actuators = "2";
  return {
    plots,
    draw(c) {
      tau.setData([c.t, c.tau_hat_2_ms], false);
      k.setData([c.t, c.k_hat_2], false);
      err.setData([c.t, c.error_2_mm], false);
      dry.setData([c.t, c.d_2_mm, c.r_2_mm, c.y_2_mm, c.F_2_kN], false);
      dofs.setData([c.t, c.X_target_mm, c.X_mm, c.theta_target_mrad, c.theta_mrad], false);
      sync.setData([c.t, c.X_error_mm, c.theta_error_mrad], false);
    },
    remove() {
      for (const p of plots) {
        const node = p.root.parentElement;
        p.destroy();
        node.remove();
      }
      for (const t of titles) {
        if (t.textContent.endsWith(ACTUATOR_1)) t.textContent = t.textContent.slice(0, -ACTUATOR_1.length);
      }
      delete $("plots").dataset.actuators;
    },
  };
}

/* --- the margin bars and the numbers ------------------------------------- */

/* Lay the Test tab out for ``actuators``: with two, actuator 2's margin bars
 * (after a heading per actuator, before the stability margin, which is the
 * run's) and the synchronisation numbers; with one, none of them. */
export function showActuators(actuators) {
  const built = document.querySelector(`#margins [${MARK}]`) !== null;
  if (actuators > 1 && !built) build();
  if (actuators <= 1 && built) {
    for (const node of [...document.querySelectorAll(`#margins [${MARK}], .live [${MARK}]`)]) node.remove();
  }
}

function build() {
  const margins = $("margins");
  const stability = margins.querySelector('[data-testid="margin-stability_margin"]');
  margins.prepend(made(el("div", {cls: "margin-group", testid: "margin-group-1", text: "actuator 1"})));
  const heading = made(el("div", {cls: "margin-group", testid: "margin-group-2", text: "actuator 2"}));
  margins.insertBefore(heading, stability);
  for (const m of MARGINS_2) margins.insertBefore(made(marginRow(m)), stability);

  const numbers = document.querySelector(".live .numbers");
  for (const label of numbers.querySelectorAll(".num-label")) {
    label.append(made(el("span", {cls: "sym", text: "actuator 1"})));
  }
  const tile = (label, sym, valueId, unit, subId) => el("div", {cls: "num"},
    el("div", {cls: "num-label", text: label}, el("span", {cls: "sym", text: sym})),
    el("div", {cls: "num-value"}, el("span", {id: valueId, testid: valueId, text: "–"}),
       el("span", {cls: "num-unit", text: unit})),
    el("div", {cls: "num-true", id: subId, testid: subId}));
  numbers.after(made(el("div", {cls: "numbers sync-numbers", testid: "sync-numbers"},
    tile("X imposed − asked", "peak |X − X_target|, last 1 s", "sync-X", "mm", "sync-X-more"),
    tile("θ imposed − asked", "peak |theta − theta_target|, last 1 s", "sync-theta", "mrad", "sync-theta-more"),
    tile("inter-actuator delay", "actuator 2's delay − actuator 1's, last whole 1 s", "sync-delay", "samples",
         "sync-delays"),
    tile("τ̂ actuator 2", "tau_hat_2", "tau-hat-2", "ms", "k-hat-2")),
  ));
}

/* The numbers that change with every message: the DOFs' synchronisation
 * (the largest |imposed - asked| of the last second, from each window's
 * min and max, so no peak between two samples is lost; the RMS of the
 * samples of that second; the run's peak) and actuator 2's estimates. */
export function renderActuators(samples, latest) {
  if (!samples || samples.actuators < 2 || !$("sync-X")) return;
  // the run's own figure (engine.marths.run.live_sync: the criteria's finddelay per actuator)
  const live = latest && latest.sync != null;
  $("sync-delay").textContent = live ? String(latest.sync) : "–";
  $("sync-delays").textContent = live ? `actuator 1 ${latest.delay_1}, actuator 2 ${latest.delay_2} samples `
    + `(to ${fmtFixed(latest.sync_t, 0)} s)` : "";
  const sync = (key, peakName, column, scale, unit) => {
    const now = samples.recent(peakName, RECENT_S);
    $(key).textContent = now == null ? "–" : fmtSig(now * scale);
    const rms = samples.rms(column, RECENT_S);
    $(key).dataset.peak = now == null ? "" : String(now);
    $(`${key}-more`).textContent = rms == null ? "" : `RMS ${fmtSig(rms)} ${unit} (1 s) · run peak `
      + `${fmtSig(samples.runPeak[peakName] * scale)} ${unit}`;
  };
  sync("sync-X", "abs_X_error", "X_error_mm", 1e3, "mm");
  sync("sync-theta", "abs_theta_error", "theta_error_mrad", 1e3, "mrad");
  const tau = samples.lastFinite("tau_hat_2_ms"), k = samples.lastFinite("k_hat_2");
  $("tau-hat-2").textContent = tau == null ? "–" : fmtFixed(tau, 2);
  $("k-hat-2").textContent = k == null ? "" : `k̂ actuator 2 ${fmtFixed(k, 4)}`;
}

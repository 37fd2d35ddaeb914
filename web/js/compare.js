/* The compare view: two or more recordings overlaid (tau_hat, the tracking
 * error y - d) with their J1-J3 side by side.  Each recording comes from
 * GET /api/recordings/{id}/signals?points=N: per bucket the minimum and
 * maximum of each signal, drawn as a line through both (an envelope that
 * keeps every peak), at most N values a signal whatever the run's length.
 *
 * When a recording of two actuators is among them (its body has tau_hat_2),
 * actuator 2's tau_hat and y - d are overlaid too, and the DOFs'
 * synchronisation errors X - X_target and theta - theta_target; a
 * one-actuator recording has no line there.  The table then gains
 * actuator 2's J2, the inter-actuator delay sync and J7 of X and theta
 * (a one-actuator row shows "–" there).  Those plots and columns exist
 * only then (data-actuators2): comparing one-actuator recordings is as it
 * was. */
import uPlot from "../vendor/uplot/uPlot.esm.js";
import {api, reportError} from "./api.js";
import {$, compensatorLabel, el, fmtFixed, fmtTime} from "./format.js";
import {fitWidth, PALETTE, timePlot} from "./plots.js";
import {metricsVoid} from "./recordings.js";

// [metric, header, unit, tooltip, digits] of a comparison with a two-actuator recording
const ACTUATOR2_COLUMNS = [
  ["J2_2", "J2 · act. 2", "%", "actuator 2's rms(y - d) / rms(d); J1-J3, τ̂ and k̂ are actuator 1's", 2],
  ["sync", "sync", "samples", "delay between the two actuators' tracking (finddelay)", 0],
  ["J7_X", "J7 X", "%", "NRMS of the imposed X against the reference structure's", 2],
  ["J7_theta", "J7 θ", "%", "NRMS of the imposed θ against the reference structure's", 2],
];

const POINTS = 1200;
let plots = [];

export function initCompare() {
  $("compare-close").addEventListener("click", () => { $("compare").hidden = true; });
  window.addEventListener("resize", () => fitWidth(plots));
}

function label(rec) {
  return `${rec.preset || "custom"} · ${compensatorLabel(rec)} · ${rec.mode || ""} · ${fmtTime(rec.start_time).slice(5)}`;
}

/* [x, y] of a signal's envelope: min then max of each bucket, half a bucket apart. */
function envelope(body, name, scale) {
  const env = body.signals[name];
  const x = [], y = [];
  if (!env) return [x, y];
  const half = body.every * body.dt / 2;
  body.t.forEach((t, i) => {
    x.push(t, t + half);
    y.push(env.min[i] == null ? null : env.min[i] * scale, env.max[i] == null ? null : env.max[i] * scale);
  });
  return [x, y];
}

export async function openCompare(recs) {
  const view = $("compare");
  view.hidden = false;
  $("compare-status").textContent = `loading ${recs.length} recordings…`;
  let bodies;
  try {
    bodies = await Promise.all(recs.map(r => api("GET", `/api/recordings/${encodeURIComponent(r.id)}/signals?points=${POINTS}`)));
  } catch (err) {
    $("compare-status").textContent = err.message;
    reportError(err, "Compare");
    return;
  }
  const warnings = bodies.map((b, i) => b.warning ? `${label(recs[i])}: ${b.warning}` : null).filter(Boolean);
  $("compare-status").textContent = `${recs.length} recordings, at most ${POINTS} values a signal each `
    + "(minimum and maximum per bucket: no peak is lost)" + (warnings.length ? `. ${warnings.join(" ")}` : "");
  for (const p of plots) p.destroy();
  const series = recs.map((r, i) => ({label: label(r), stroke: PALETTE[i % PALETTE.length], spanGaps: true, width: 1.3,
                                      value: (u, v) => v == null ? "–" : v.toFixed(3)}));
  const make = (id, title, unit, name, scale) => {
    const data = uPlot.join(bodies.map(b => envelope(b, name, scale)));
    const plot = timePlot($(id), {title, axes: [{label: title}], series, sync: "compare"});
    plot.setData(data);
    $(id).dataset.series = String(bodies.filter(b => b.signals[name]).length);
    $(id).dataset.points = String(Math.max(...bodies.map(b => b.signals[name] ? 2 * b.t.length : 0)));
    return plot;
  };
  for (const node of [...document.querySelectorAll("#compare [data-actuators2]")]) node.remove();
  $("compare-tau").replaceChildren();
  $("compare-error").replaceChildren();
  const two = bodies.some(b => b.signals.tau_hat_2);
  const which = two ? " · actuator 1" : "";
  plots = [make("compare-tau", `τ̂ (ms)${which}`, "ms", "tau_hat", 1e3),
           make("compare-error", `tracking error y − d (mm)${which}`, "mm", "error", 1e3)];
  if (two) {
    const box = id => {
      const node = el("div", {cls: "plot", id, testid: id, "data-actuators2": ""});
      $("compare-error").parentElement.append(node);
      return id;
    };
    plots.push(make(box("compare-tau-2"), "τ̂ (ms) · actuator 2", "ms", "tau_hat_2", 1e3),
               make(box("compare-error-2"), "tracking error y − d (mm) · actuator 2", "mm", "error_2", 1e3),
               make(box("compare-X"), "X imposed − asked (mm)", "mm", "X_error", 1e3),
               make(box("compare-theta"), "θ imposed − asked (mrad)", "mrad", "theta_error", 1e3));
  }
  fitWidth(plots);
  // two actuators: their criteria beside J1-J3 (actuator 1's), the benchmark's names
  const extra = two ? ACTUATOR2_COLUMNS : [];
  const head = document.querySelector("#compare thead tr");
  head.append(...extra.map(([, name, unit, why]) => el("th", {cls: "r", title: why, "data-actuators2": ""},
                                                        name, el("span", {cls: "u", text: unit}))));
  $("compare-body").replaceChildren(...recs.map((r, i) => {
    const m = bodies[i].metrics || {};
    const why = metricsVoid(r);
    const mc = why ? "r void" : "r";
    const swatch = el("i", {cls: "sw-box"});
    swatch.style.background = PALETTE[i % PALETTE.length];
    return el("tr", {testid: "compare-row", "data-id": r.id},
      el("td", {}, swatch, label(r)), el("td", {text: r.mode || "–"}), el("td", {text: r.rig || "–"}),
      el("td", {text: compensatorLabel(r)}),
      el("td", {testid: "compare-state", title: r.reason || ""},
         el("span", {cls: `badge verdict-${r.verdict || r.state}`, text: r.verdict || r.state})),
      el("td", {text: r.cause || "", testid: "compare-cause", title: r.reason || ""}),
      el("td", {cls: mc, text: fmtFixed(m.delay_ms, 2), testid: "compare-j1", title: why}),
      el("td", {cls: mc, text: fmtFixed(m.nrms_pct, 2), testid: "compare-j2", title: why}),
      el("td", {cls: mc, text: fmtFixed(m.peak_pct, 2), testid: "compare-j3", title: why}),
      el("td", {cls: mc, text: m.tau_hat != null ? fmtFixed(m.tau_hat * 1e3, 2) : "–", title: why}),
      el("td", {cls: mc, text: fmtFixed(m.k_hat, 4), title: why}),
      ...extra.map(([key, , , , digits]) => el("td", {cls: mc, text: fmtFixed(m[key], digits),
                                                   testid: `compare-${key}`, title: why})));
  }));
  view.scrollIntoView({behavior: "smooth", block: "start"});
}

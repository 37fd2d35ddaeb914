/* The operator's view of a run's safety: the real-time health panel, the
 * interlock margin bars, the alarm log and what Stop and Emergency stop
 * will do.  Colours: ok, warn from 80 % of a limit, alarm at the limit. */
import {$, el, fmtDuration, fmtFixed, fmtInt, fmtMicros, fmtSig, levelOf} from "./format.js";
import {ACTIVE_STATES} from "./state.js";

const RECENT_S = 1.0;       // a margin bar's "now": the peak over the last second of the run

// the rig.safety limits (engine.safety.check_reading / check_command), as bars
const MARGINS = [
  {key: "abs_r", label: "|r| command", limit: "max_r", scale: 1e3, unit: "mm"},
  {key: "abs_y", label: "|y| measured", limit: "max_y", scale: 1e3, unit: "mm"},
  {key: "abs_F", label: "|F| force", limit: "max_F", scale: 1e-3, unit: "kN", force: true},
  {key: "abs_error", label: "|r − y| rig error", limit: "max_error", scale: 1e3, unit: "mm"},
  {key: "rate", label: "|dr/dt| command rate", limit: "max_rate", scale: 1, unit: "m/s"},
  // above 1 is stable; the run ends below rig.safety.min_stability_margin
  {key: "stability_margin", label: "stability margin", limit: "min_stability_margin", scale: 1, unit: "",
   lower: true},
];

// a run with two actuators: actuator 2's bars (actuators.js adds their rows, renderMargins fills them);
// the stability margin is the run's, one bar
export const MARGINS_2 = MARGINS.filter(m => !m.lower).map(m => ({...m, key: `${m.key}_2`, actuator: 2}));

/* --- margin bars ---------------------------------------------------------- */
export function marginRow(m) {
  return el("div", {cls: "margin", testid: `margin-${m.key}`},
    el("span", {cls: "margin-label", text: m.label}),
    el("div", {cls: "margin-bar"}, el("div", {cls: "margin-fill"}), el("div", {cls: "margin-peak"}),
       el("div", {cls: "margin-warn"})),
    el("span", {cls: "margin-text", text: "–"}));
}

export function buildMargins() {
  $("margins").replaceChildren(...MARGINS.map(marginRow));
}

/* ``status``: the run's (its ``safety`` limits, ``has_force``); ``samples``:
 * the stream's peaks (``stream.Samples``), or null before any. */
export function renderMargins(status, samples, active, plan = null) {
  if (!status && plan) {        // before any run: the form's (with two actuators, each one's limits)
    status = {safety: plan.safety, has_force: plan.has_force, actuator_safety: plan.actuator_safety};
  }
  const limits = (status && status.safety) || {};
  // a run with two actuators: each actuator's bars against its own limits (rig.safety with its
  // rig.actuators[i].safety, as the engine holds each to); the stability margin against the run's
  const own = status && status.actuator_safety;
  for (const m of [...MARGINS, ...MARGINS_2]) {
    const row = $("margins").querySelector(`[data-testid="margin-${m.key}"]`);
    if (!row) continue;          // actuator 2's, on a page laid out for one actuator
    const limit = (own && !m.lower ? own[(m.actuator || 1) - 1] : limits)[m.limit];
    const now = samples ? samples.recent(m.key, RECENT_S) : null;
    const peak = samples ? (m.lower ? samples.runMinMargin : samples.runPeak[m.key]) : null;
    const shown = active ? now : peak;
    let fraction = NaN, peakFraction = NaN, text;
    const stability = m.lower && status ? status.stability : null;
    if (m.force && status && !status.has_force) {
      text = "this rig reports no force";
    } else if (m.lower && !stability) {
      text = "–";   // no substructure (or no estimate yet): no RTHS loop to be unstable
    } else if (limit === null || limit === undefined) {
      text = `${fmtSig(shown == null ? null : shown * m.scale)} ${m.unit} · no limit set (rig.safety.${m.limit})`;
    } else if (shown === null || shown === undefined || !Number.isFinite(shown)) {
      text = `limit ${m.lower ? "at least " : ""}${fmtSig(limit * m.scale)} ${m.unit}`;
    } else {
      // the fraction of the way to the trip: value / limit, or limit / value for a margin
      fraction = m.lower ? limit / shown : shown / limit;
      peakFraction = m.lower ? limit / peak : peak / limit;
      const what = active ? "last 1 s" : "run peak";
      text = `${what} ${fmtSig(shown * m.scale)} ${m.unit} of ${m.lower ? "at least " : ""}${fmtSig(limit * m.scale)} `
        + `${m.unit} (${fmtFixed(fraction * 100, 0)} %)` + (active ? ` · run peak ${fmtSig(peak * m.scale)}` : "");
    }
    if (stability) {
      // the margin's parts: the loop's critical delay against the delay measured (engine.stability)
      text += ` · now ${fmtSig(stability.margin)} (critical ${fmtFixed(stability.critical_delay_ms, 1)} ms, `
        + `effective ${fmtFixed(stability.effective_delay_ms, 1)} ms)`;
    }
    row.dataset.state = levelOf(fraction);
    row.dataset.peak = peak != null && Number.isFinite(peak) ? String(peak) : "";
    row.dataset.fraction = Number.isFinite(fraction) ? fraction.toFixed(4) : "";
    row.querySelector(".margin-fill").style.width = `${Math.min(1, Number.isFinite(fraction) ? fraction : 0) * 100}%`;
    const tick = row.querySelector(".margin-peak");
    tick.hidden = !Number.isFinite(peakFraction);
    tick.style.left = `${Math.min(1, peakFraction || 0) * 100}%`;
    row.querySelector(".margin-text").textContent = text;
  }
}

/* --- real-time health ----------------------------------------------------- */
function tile(id, label, value, level, hint) {
  const node = $(id);
  node.querySelector(".tile-label").textContent = label;
  node.querySelector(".tile-value").textContent = value;
  node.querySelector(".tile-hint").textContent = hint || "";
  node.dataset.state = level;
}

/* What the watchdog will hold a run of the form to (POST /api/config/plan). */
function plannedWatchdog(plan) {
  const w = plan && plan.watchdog;
  if (!plan) return "";
  if (!w) return " This run is in fast mode: no deadlines to keep.";
  const parts = [w.max_consecutive_overruns ? `${w.max_consecutive_overruns} late steps in a row` : null,
                 w.max_overrun_fraction < 1 ? `${fmtFixed(w.max_overrun_fraction * 100, 1)} % of `
                   + `${fmtInt(w.overrun_window_steps)} steps late` : null].filter(Boolean);
  return parts.length ? ` The realtime watchdog will end it at ${parts.join(" or ")}.`
    : " The realtime watchdog is off for this run.";
}

/* ``dt``: the run's control period, s (a step is late past it); ``plan``:
 * what a run of the form would hold to, shown before any run. */
export function renderHealth(status, dt, plan = null) {
  const panel = $("health");
  const t = (status && status.timing) || {};
  const m = (status && status.metrics) || {};
  const timed = status && (status.mode === "realtime" || t.rtt_p50_us != null);
  $("health-off").hidden = Boolean(timed);
  $("health-tiles").hidden = !timed;
  panel.dataset.state = "none";
  if (!timed) {
    $("health-off").textContent = status ? "Fast mode on a simulated rig: no deadlines to keep. The health panel "
      + "follows realtime runs and real rigs." : "No run yet." + plannedWatchdog(plan);
    return;
  }
  const ended = !ACTIVE_STATES.has(status.state);
  const dtUs = dt ? dt * 1e6 : NaN;
  const fractionLimit = t.max_overrun_fraction;
  const watchdogOn = (t.max_consecutive_overruns || 0) > 0 || (fractionLimit !== undefined && fractionLimit < 1);
  const pct = t.overrun_pct != null ? t.overrun_pct : m.overrun_pct;
  const overruns = t.overruns != null ? t.overruns : m.overruns;
  const overrunLevel = watchdogOn && fractionLimit < 1 ? levelOf(pct / 100 / fractionLimit) : (overruns ? "info" : "ok");
  tile("health-overruns", "overruns", pct === undefined ? "–" : `${fmtFixed(pct, 2)} %`, overrunLevel,
       `${fmtInt(overruns)} of ${fmtInt(status.steps)} steps late`);
  const p99 = ended && m.lateness_p99_us != null ? m.lateness_p99_us : t.lateness_p99_us;
  tile("health-lateness-p99", ended ? "lateness p99 (run)" : "lateness p99 (last 1 s)", fmtMicros(p99),
       levelOf(p99 / dtUs), `a step is late past dt = ${fmtMicros(dtUs)}`);
  const worst = t.lateness_max_us != null ? t.lateness_max_us : m.lateness_max_us;
  tile("health-lateness-max", "worst lateness", fmtMicros(worst), levelOf(worst / dtUs),
       t.stretched_s ? `the test stretched by ${fmtDuration(t.stretched_s)}` : "the schedule held");
  const hasRtt = t.rtt_p50_us != null;
  $("health-rtt").hidden = !hasRtt;
  if (hasRtt) {
    tile("health-rtt", "network round trip", `${fmtMicros(t.rtt_p50_us)} / ${fmtMicros(t.rtt_p99_us)}`,
         levelOf(t.rtt_p99_us / dtUs), "p50 / p99 of the last second");
  }
  const window = t.overrun_window_steps;
  const tripped = String(status.cause || "").startsWith("watchdog:");
  if (tripped) {
    // the watchdog ended (or is ending) the run: the tile says so, not "on"
    tile("health-watchdog", "watchdog", "TRIPPED", "alarm", `${status.cause.slice(9)}: ${status.reason || ""}`);
  } else tile("health-watchdog", "watchdog", watchdogOn ? "on" : "off", watchdogOn ? "ok" : "info",
       watchdogOn ? [t.max_consecutive_overruns ? `${t.max_consecutive_overruns} late in a row` : null,
                     fractionLimit < 1 ? `${fmtFixed(fractionLimit * 100, 1)} % of ${fmtInt(window)} steps` : null]
                      .filter(Boolean).join(" or ") + " end the run"
         : "max_consecutive_overruns = 0, max_overrun_fraction = 1: no overrun ends the run");
  const levels = [...panel.querySelectorAll(".tile:not([hidden])")].map(n => n.dataset.state);
  panel.dataset.state = levels.includes("alarm") ? "alarm" : levels.includes("warn") ? "warn" : "ok";
}

/* --- alarm log ------------------------------------------------------------- */
function wallTime(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? iso : d.toLocaleTimeString("en-GB");
}

export function renderAlarms(events) {
  // an acknowledgement covers every alarm before it: those are shown acknowledged
  const lastAck = events.map(e => e.kind).lastIndexOf("acknowledge");
  const alarms = events.map((e, i) => ({...e, acked: i < lastAck}))
    .filter(e => e.severity === "warning" || e.severity === "alarm" || e.kind === "acknowledge");
  const counts = {warning: 0, alarm: 0};
  for (const e of alarms) if (e.severity in counts) counts[e.severity]++;
  $("alarm-count").textContent = `${counts.alarm} alarm${counts.alarm === 1 ? "" : "s"}, `
    + `${counts.warning} warning${counts.warning === 1 ? "" : "s"}`;
  $("alarm-log").dataset.state = counts.alarm ? "alarm" : counts.warning ? "warn" : "ok";
  $("alarm-empty").hidden = alarms.length > 0;
  $("alarm-list").replaceChildren(...alarms.slice().reverse().map(e => el("li",
    {cls: `alarm severity-${e.severity}${e.acked ? " acked" : ""}`, testid: e.kind === "acknowledge" ? "alarm-ack" : "alarm-item",
     "data-severity": e.severity, "data-kind": e.kind, "data-acked": String(e.acked)},
    el("span", {cls: "alarm-wall", text: wallTime(e.wall), title: e.wall || "no wall-clock time (an older run)"}),
    el("span", {cls: "alarm-t", text: `${fmtFixed(e.t, 3)} s`, title: "test time"}),
    el("span", {cls: `sev sev-${e.severity}`, text: e.severity}),
    el("span", {cls: "alarm-kind", text: e.kind}),
    el("span", {cls: "alarm-msg", text: e.message}))));
}

/* --- what Stop will do ------------------------------------------------------- */
export function renderStopPlan(status, presetConfig, planned = null) {
  let stop, emergency;
  // a live run's plan from where its command is; before a run, the form's from rest (the engine's rules)
  const plan = (status && status.stop_plan) || (planned && planned.stop_plan);
  if (!status && planned) status = {safety: planned.safety};
  if (plan) {
    const mm = fmtSig(plan.r_hold * 1e3);
    const total = plan.hold_s + plan.ramp_s;
    const eTotal = plan.emergency_hold_s + plan.emergency_ramp_s;
    const rate = status.safety && status.safety.max_rate;
    const how = plan.rate_limited ? `at max_rate ${fmtSig(rate)} m/s` : "over emergency_ramp_time";
    if (plan.paced) {
      stop = `Stop holds r = ${mm} mm for ${fmtDuration(plan.hold_s)}, then ramps it to rest over `
        + `${fmtDuration(plan.ramp_s)}: ${fmtDuration(total)} in all before the run ends "stopped".`;
      emergency = `Emergency stop: one step of hold, then a ramp ${how}: ${fmtDuration(eTotal)} from r = ${mm} mm.`;
    } else {
      stop = `Stop: the safe state (hold ${fmtDuration(plan.hold_s)}, ramp ${fmtDuration(plan.ramp_s)} of run time) `
        + "is computed at once in fast mode: the run ends at the next step.";
      emergency = `Emergency stop: one step of hold, then a ramp ${how} (${fmtDuration(eTotal)} of run time).`;
    }
  } else {
    const s = (presetConfig && presetConfig.rig && presetConfig.rig.safety) || {};
    const rate = s.max_rate;
    stop = `Stop holds the command for ${fmtDuration(s.hold_time)}, then ramps it to rest over `
      + `${fmtDuration(s.ramp_time)} (longer if max_rate needs it), paced in realtime.`;
    emergency = "Emergency stop: one step of hold, then a ramp "
      + (rate ? `at max_rate ${fmtSig(rate)} m/s.` : `over ${fmtDuration(s.emergency_ramp_time)}.`);
  }
  $("stop-explain").textContent = stop;
  $("emergency-explain").textContent = emergency;
}

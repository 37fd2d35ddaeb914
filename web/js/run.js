/* The run on the rig: Start, Stop and Emergency stop, following a run
 * (whoever started it) through its stream, and showing its state,
 * progress, estimates, health, margins, alarms and events. */
import {actuatorPlots, renderActuators, showActuators} from "./actuators.js";
import {api, ApiError, hideBanner, reportError, showBanner} from "./api.js";
import {$, el, fmtFixed, fmtInt, fmtSigned} from "./format.js";
import {clearFieldErrors, clearFormError, currentPreset, invalidFields, runRequest, setLocked, showFieldErrors,
        showRunConfig} from "./form.js";
import {renderAlarms, renderHealth, renderMargins, renderStopPlan} from "./health.js";
import {initStation, latched, refreshAlarms, renderStation, unacknowledged, verdictOf} from "./station.js";
import {ACTIVE_STATES, app, isActive} from "./state.js";
import {openStream, Samples} from "./stream.js";

let plots = null;             // plots.LivePlots
let samples = null;           // stream.Samples of the followed run
let ws = null;
let onEnded = () => {};

/* ``livePlots``: the page's LivePlots; ``ended()`` when a followed run ends. */
export function initRun(livePlots, ended) {
  plots = livePlots;
  onEnded = ended;
  $("start").addEventListener("click", startRun);
  $("stop").addEventListener("click", () => stopRun(false));
  $("emergency-stop").addEventListener("click", () => stopRun(true));
  initStation(() => stopRun(true), updateButtons);
  renderRun();
}

export async function startRun() {
  if (!currentPreset() || app.posting || isActive() || invalidFields().length) return;
  hideBanner();
  clearFieldErrors();
  clearFormError();
  app.posting = true;
  updateButtons();
  try {
    const status = await api("POST", "/api/runs", runRequest());
    attach(status, true);
    // Start is disabled now: the focus goes to Stop, in the station bar, never to <body>
    if (document.activeElement === $("start") || document.activeElement === document.body) $("stop").focus();
  } catch (err) {
    if (err instanceof ApiError && err.status === 422 && Array.isArray(err.detail)) {
      showFieldErrors(err.detail);
    } else if (err instanceof ApiError && err.status === 409) {
      showBanner(`Not started: ${err.message.replace(/^409 on \S+: /, "")}. `
        + "This page now follows that run: its Stop button ends it.", "error");
      followActive();
    } else {
      reportError(err, "Start");
    }
  } finally {
    app.posting = false;
    updateButtons();
  }
}

/* Stop (hold, then ramp to rest) or Emergency stop (one step of hold, then
 * the shortest ramp that is never a jump); either answers once the run has
 * ended.  An emergency stop may follow a Stop under way: it shortens it. */
async function stopRun(emergency) {
  if (!app.run || !isActive()) return;
  if (emergency ? app.stopping === "emergency" : app.stopping) return;
  app.stopping = emergency ? "emergency" : "stop";
  if (emergency) renderStation("safe-state");   // at once: the answer comes once the rig is at rest
  updateButtons();
  const id = app.run.id;
  try {
    const status = await api("POST", `/api/runs/${encodeURIComponent(id)}/${emergency ? "emergency-stop" : "stop"}`);
    if (app.run && app.run.id === id) updateRun(status, true);
    // the pressed button is disabled now: the focus goes where the operator goes next, never to <body>
    await refreshAlarms();
    if (document.activeElement === document.body || document.activeElement.disabled) {
      const next = [$("ack"), $("start"), $("preset")].find(b => !b.hidden && !b.disabled);
      if (next) next.focus();
    }
  } catch (err) {
    app.stopping = null;
    reportError(err, emergency ? "Emergency stop" : "Stop");
    updateButtons();
  }
}

/* Follow the rig's active run, if there is one (the callers know it is
 * not followed yet). */
export async function followActive() {
  const active = app.health && app.health.active_run;
  if (!active) return;
  try {
    const status = await api("GET", `/api/runs/${encodeURIComponent(active)}`);
    attach(status, false);
  } catch (err) {
    reportError(err, "Run status");
  }
}

/* Follow a run: its config in the form, its stream into the plots. */
export function attach(status, mine) {
  closeStream();
  app.events = [];
  app.runConfig = status.config || null;
  app.freshRecording = status.recording_id || null;
  app.mine = mine;
  // a run with two actuators says so (status.actuators); a one-actuator run's page is as it was
  const actuators = status.actuators || 1;
  samples = new Samples(actuators);
  showActuators(actuators);
  // true tau and k: a simulated first-order plant's; two actuators' plant has none (as in Rerun)
  plots.follow(samples, {simulated: status.rig !== "openfresco-tcp" && actuators === 1,
                         force: Boolean(status.has_force), extra: actuators > 1 ? actuatorPlots : null});
  if (status.config) showRunConfig(status.preset, status.config);
  updateRun(status, true);
  if (isActive()) stream(status.id);
}

function stream(runId) {
  ws = openStream(runId, {
    onSamples: msg => { samples.push(msg); plots.changed(); renderLive(); },
    onStatus: msg => updateRun(msg, false),
    onError: text => showBanner(`Live stream: ${text}`, "error"),
    onClose: (socket, got) => {
      if (ws !== socket) return;
      ws = null;
      finish(runId, got);
    },
  });
}

function closeStream() {
  if (ws) {
    const socket = ws;
    ws = null;
    socket.close();
  }
}

/* The stream closed: the final word is GET /api/runs/{id} (all events, final
 * metrics); without a stream, poll until the run ends. */
async function finish(runId, streamed) {
  try {
    const status = await api("GET", `/api/runs/${encodeURIComponent(runId)}`);
    if (!app.run || app.run.id !== runId) return;
    updateRun(status, true);
    if (ACTIVE_STATES.has(status.state)) {
      if (streamed) stream(runId);
      else setTimeout(() => finish(runId, false), 250);
    }
  } catch (err) {
    reportError(err, "Run status");
  }
}

/* Status from POST/GET (all events) or from the stream (new_events only). */
function updateRun(status, allEvents) {
  const prev = app.run;
  const same = prev && prev.id === status.id;
  app.run = {...(same ? prev : {}), ...status};
  if (status.config) app.runConfig = status.config;
  const full = allEvents && Array.isArray(status.events);
  const added = !full && Array.isArray(status.new_events) && status.new_events.length > 0;
  if (full) app.events = status.events.slice();
  else if (added) {
    // new_events are events[n_events - new_events.length : n_events]: placed by
    // index, a stream opened after a full GET (or reopened) repeats nothing
    const start = (status.n_events ?? app.events.length + status.new_events.length) - status.new_events.length;
    if (app.events.length > start) app.events.length = Math.max(0, start);
    app.events.push(...status.new_events);
  }
  if (status.recording_id) app.freshRecording = status.recording_id;
  renderRun(full || added || !same);
  updateButtons();
  if (same && ACTIVE_STATES.has(prev.state) && !ACTIVE_STATES.has(status.state)) {
    onEnded();
    refreshAlarms();       // a trip latches: the server logged it before the run showed ended
  }
}

/* The form changed (its plan, its validity): the views that show it. */
export function formChanged() {
  updateButtons();
  renderRun(false);
}

/* ``eventsChanged``: the alarm log and the events list are built again only
 * then (most stream statuses bring no event). */
function renderRun(eventsChanged = true) {
  const r = app.run;
  renderStopPlan(isActive() ? r : null, currentPreset() && currentPreset().config, app.plan);
  renderHealth(r, app.runConfig && app.runConfig.dt, app.plan);
  if (eventsChanged) renderEvents();
  const active = isActive();
  setLocked(active, active && r ? `Showing the config of run ${r.id}${app.mine ? "" : ", started by another client"}; `
    + "it cannot be changed while the run is on the rig." : "");
  if (!r) {
    // before any run the form's plan lays the bars out: one set per actuator it would drive
    showActuators((app.plan && app.plan.actuators) || 1);
    renderMargins(r, samples, active, app.plan);   // renderLive draws them once a run is followed
    renderStation();
    return;
  }
  $("run-id").textContent = `${r.preset || "custom"} · ${r.id}`;
  $("run-id").dataset.runId = r.id;
  $("run-id").dataset.recordingId = r.recording_id || "";
  const verdict = verdictOf(r);
  const badge = $("run-state");
  badge.textContent = verdict;
  badge.className = `badge verdict-${verdict}`;
  badge.dataset.state = r.state;
  const reason = $("run-reason");
  reason.textContent = r.reason ? r.reason : "";
  reason.hidden = !r.reason;
  reason.className = `run-reason ${verdict === "completed" ? "" : "state-text-" + r.state}`;

  const p = Math.max(0, Math.min(1, Number(r.progress) || 0));
  const pct = r.state === "completed" ? 100 : Math.floor(p * 100);
  $("progress-fill").style.width = `${(r.state === "completed" ? 1 : p) * 100}%`;
  $("progress-fill").className = `progress-fill state-${r.state} verdict-${verdict}`;
  $("progress").setAttribute("aria-valuenow", String(pct));
  $("progress-pct").textContent = `${pct} %`;
  $("progress-pct").classList.toggle("on-bar", pct >= 50);
  const total = r.n_steps && r.steps > 0 && r.simulated_s !== undefined ? r.simulated_s * r.n_steps / r.steps : null;
  const simulated = `simulated ${fmtFixed(r.simulated_s, 2)}${total ? " / " + fmtFixed(total, 2) : ""} s`;
  const speed = r.elapsed_s > 0 && r.simulated_s > 0 ? ` (${fmtFixed(r.simulated_s / r.elapsed_s, 1)}× real time)` : "";
  $("progress-times").textContent = `${simulated} · elapsed ${fmtFixed(r.elapsed_s, 1)} s${speed}`
    + ` · step ${fmtInt(r.steps)} of ${fmtInt(r.n_steps)} · ${r.mode || ""} · ${r.rig || ""} · ${r.compensator || ""}`;
  renderLive();
}

function renderEvents() {
  renderAlarms(app.events);
  $("events").replaceChildren(...app.events.map(e => el("li",
    {cls: `event severity-${e.severity || "info"} kind-${String(e.kind).replace(/[^a-z0-9_-]/gi, "")}`},
    el("span", {cls: "event-t", text: `${fmtFixed(e.t, 3)} s`}),
    el("span", {cls: `sev sev-${e.severity || "info"}`, text: e.severity || "info"}),
    el("span", {cls: "event-kind", text: e.kind}),
    el("span", {cls: "event-msg", text: e.message}))));
  $("events-count").textContent = String(app.events.length);
}

/* The numbers that change with every message. */
function renderLive() {
  const r = app.run;
  renderStation();
  if (!r) return;
  const latest = r.latest || {};
  const m = r.metrics || {};
  $("tau-hat").textContent = latest.tau_hat != null ? fmtFixed(latest.tau_hat * 1e3, 2) : "–";
  $("k-hat").textContent = latest.k_hat != null ? fmtFixed(latest.k_hat, 4) : "–";
  $("tracking-error").textContent = latest.tracking_error != null ? fmtSigned(latest.tracking_error * 1e3, 3) : "–";
  const tauTrue = m.tau_true != null ? m.tau_true * 1e3 : samples && samples.lastFinite("tau_true_ms");
  const kTrue = m.k_true != null ? m.k_true : samples && samples.lastFinite("k_true");
  $("tau-true").textContent = tauTrue != null ? `true ${fmtFixed(tauTrue, 2)} ms` : "";
  $("k-true").textContent = kTrue != null ? `true ${fmtFixed(kTrue, 4)}` : "";
  const parts = [];
  if (m.nrms_pct != null) parts.push(`NRMS ${fmtFixed(m.nrms_pct, 2)} %`);
  if (m.delay_ms != null) parts.push(`delay ${fmtFixed(m.delay_ms, 1)} ms`);
  $("nrms").textContent = parts.join(" · ");
  renderMargins(r, samples, isActive());
  renderActuators(samples, latest);
}

export function updateButtons() {
  const active = isActive();
  if (!active) app.stopping = null;
  const invalid = active ? [] : invalidFields();
  const start = $("start");
  const latch = !active && latched();
  start.disabled = active || app.posting || !currentPreset() || invalid.length > 0 || latch;
  start.textContent = app.posting ? "Starting…" : active ? "Running…" : "Start";
  start.title = invalid.length ? `fix the marked field${invalid.length > 1 ? "s" : ""} first: ${invalid.join(", ")}` : "";
  $("start-why").textContent = latch ? `A trip is latched (${unacknowledged()} unacknowledged): acknowledge it in `
    + "the station bar before the next run." : "";
  start.dataset.latched = String(latch);
  $("stop").disabled = !active || Boolean(app.stopping);
  $("stop").textContent = app.stopping === "stop" ? "Stopping…" : "Stop";
  $("emergency-stop").disabled = !active || app.stopping === "emergency";
  $("emergency-stop").firstChild.textContent = app.stopping === "emergency" ? "Emergency stopping… " : "Emergency stop ";
}

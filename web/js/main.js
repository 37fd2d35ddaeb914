/* eadc-lab operator console: ES modules, no build step, nothing from the
 * internet (uPlot is vendored in web/vendor/uplot).
 *
 *   api.js         the REST API, its errors in words, the token, the banner
 *   form.js        the test setup form, built from the run config's schema
 *   run.js         Start / Stop / Emergency stop, following the rig's run
 *   stream.js      the live WebSocket stream and the run's samples
 *   plots.js       uPlot time plots: live history, pause, zoom, cursor, window
 *   health.js      real-time health, interlock margins, alarm log, stop plan
 *   actuators.js   a run with two actuators: actuator 2's plots and margin bars, the DOFs, their sync
 *   recordings.js  the recordings table: filters, notes, actions
 *   compare.js     recordings overlaid, with J1-J3 side by side
 *   report.js      the engine's report figures
 *   campaigns.js   the Campaigns tab: spec form, start, progress, report, list
 *   campaign-spec.js  a campaign spec from the form: count, TOML and JSON text
 *   markdown.js    a campaign report's Markdown as DOM nodes (no HTML)
 *   format.js      numbers, units and elements
 *
 * Tabs: each is a button in nav.tabs and a section[data-tab-panel]. */
import {api, hideBanner, reportError, saveToken, showBanner, showTokenBox} from "./api.js";
import {campaignsReady, initCampaigns, showCampaigns} from "./campaigns.js";
import {initCompare, openCompare} from "./compare.js";
import {$} from "./format.js";
import {buildForm, currentPreset, fillForm, onFormChange} from "./form.js";
import {buildMargins} from "./health.js";
import {LivePlots} from "./plots.js";
import {initRecordings, refreshRecordings} from "./recordings.js";
import {followActive, formChanged, initRun, updateButtons} from "./run.js";
import {refreshAlarms} from "./station.js";
import {app, isActive} from "./state.js";
import {runRequest} from "./form.js";

const POLL_MS = 3000;              // health and recordings, while no run is live
const PLAN_MS = 250;               // the form's plan, this long after the last change
let pollTimer = null;
let planTimer = null;
let planAsked = 0;
let healthDown = false;

/* What a run of the form would hold to (limits, stop plan, watchdog), from
 * the engine's own rules (POST /api/config/plan): shown before any run. */
function schedulePlan() {
  clearTimeout(planTimer);
  planTimer = setTimeout(async () => {
    const asked = ++planAsked;
    let plan = null;
    try {
      plan = await api("POST", "/api/config/plan", runRequest());
    } catch (err) {
      plan = null;      // an invalid form: its fields say why; no plan until it is valid
    }
    if (asked !== planAsked) return;
    app.plan = plan;
    formChanged();
  }, PLAN_MS);
}

/* --- tabs ------------------------------------------------------------------ */
function showTab(name) {
  for (const b of document.querySelectorAll("nav.tabs [data-tab]")) {
    b.setAttribute("aria-selected", String(b.dataset.tab === name));
    b.tabIndex = b.dataset.tab === name ? 0 : -1;     // one tab stop; the arrows move within (WAI-ARIA tabs)
  }
  for (const p of document.querySelectorAll("[data-tab-panel]")) p.hidden = p.dataset.tabPanel !== name;
  document.body.dataset.tab = name;
  if (name === "campaigns") showCampaigns();
  window.dispatchEvent(new Event("resize"));     // plots drawn while hidden take their width now
}

/* --- health, viewer ---------------------------------------------------------- */
async function checkHealth() {
  try {
    const h = await api("GET", "/api/health");
    app.health = h;
    $("server-status").textContent = `server ${h.version} · ${h.rig ? "rig " + h.rig : "simulated rigs"}`;
    $("server-status").className = "server-status ok";
    $("recordings-folder").textContent = h.recordings || "";
    renderViewerLink(h.viewer);
    if (h.token_required) showTokenBox(false);
    if (!app.alarms || app.alarms.latched !== h.alarms_latched
        || app.alarms.unacknowledged !== h.alarms_unacknowledged) await refreshAlarms();
    if (healthDown && $("banner").classList.contains("network")) hideBanner();
    healthDown = false;
    // a run on the rig (started from here before a reload, or by another client)
    if (h.active_run && (!app.run || app.run.id !== h.active_run || !isActive())) await followActive();
  } catch (err) {
    healthDown = true;
    $("server-status").textContent = "server unreachable";
    $("server-status").className = "server-status down";
    if (err.status === 0) showBanner(err.message, "error network");
  }
}

/* The viewer's URLs are built by the server from the name this page reached
 * it by, so the link works from any machine of the lab. */
function renderViewerLink(viewer) {
  const link = $("viewer-link");
  if (viewer && viewer.web_url) {
    link.href = viewer.web_url;
    link.textContent = "Open Rerun viewer ↗";
    link.classList.remove("off");
    link.title = `${viewer.web_url}\nnative viewer: rerun ${viewer.grpc_url}`;
    link.removeAttribute("aria-disabled");
    $("viewer-embed").hidden = false;
  } else {
    link.removeAttribute("href");
    link.textContent = "Rerun viewer off";
    link.classList.add("off");
    link.title = "this server runs without the Rerun viewer (eadc serve --no-viewer)";
    link.setAttribute("aria-disabled", "true");
    $("viewer-embed").hidden = true;
    $("viewer-panel").hidden = true;
  }
}

function toggleViewer(show) {
  const panel = $("viewer-panel");
  const url = app.health && app.health.viewer && app.health.viewer.web_url;
  if (show && url) {
    if ($("viewer-frame").src !== url) $("viewer-frame").src = url;
    panel.hidden = false;
    $("viewer-embed").textContent = "Hide viewer";
    panel.scrollIntoView({behavior: "smooth", block: "start"});
  } else {
    panel.hidden = true;
    $("viewer-embed").textContent = "Show viewer here";
  }
}

function poll() {
  clearTimeout(pollTimer);
  pollTimer = setTimeout(async () => {
    if (!isActive()) {
      await checkHealth();
      if (!isActive()) await refreshRecordings();
    }
    poll();
  }, POLL_MS);
}

/* --- start-up ------------------------------------------------------------------ */
async function init() {
  const tabs = [...document.querySelectorAll("nav.tabs [data-tab]")];
  for (const b of tabs) b.addEventListener("click", () => showTab(b.dataset.tab));
  document.querySelector("nav.tabs").addEventListener("keydown", ev => {
    const i = tabs.indexOf(document.activeElement);
    if (i < 0) return;
    const j = {ArrowRight: i + 1, ArrowLeft: i - 1, Home: 0, End: tabs.length - 1}[ev.key];
    if (j === undefined) return;
    ev.preventDefault();
    const next = tabs[(j + tabs.length) % tabs.length];
    showTab(next.dataset.tab);
    next.focus();
  });
  $("reset").addEventListener("click", () => { fillForm(currentPreset()); updateButtons(); schedulePlan(); });
  $("preset").addEventListener("change", () => { fillForm(currentPreset()); updateButtons(); schedulePlan(); });
  $("banner-close").addEventListener("click", hideBanner);
  $("token-box").addEventListener("submit", saveToken);
  $("viewer-embed").addEventListener("click", () => toggleViewer($("viewer-panel").hidden));
  $("viewer-hide").addEventListener("click", () => toggleViewer(false));
  $("report-close").addEventListener("click", () => $("report").close());
  $("report").addEventListener("click", ev => { if (ev.target === $("report")) $("report").close(); });
  buildMargins();
  initRun(new LivePlots(), refreshRecordings);
  initRecordings(recs => { showTab("recordings"); openCompare(recs); });
  initCompare();
  initCampaigns();
  onFormChange(() => { updateButtons(); schedulePlan(); });
  showTab("test");

  try {
    const [schema, presets] = await Promise.all([api("GET", "/api/config/schema"), api("GET", "/api/presets")]);
    app.schema = schema;
    app.presets = presets;
  } catch (err) {
    reportError(err, "Loading the presets and the config schema");
    return;
  }
  buildForm();
  const select = $("preset");
  select.replaceChildren(...app.presets.map(p => new Option(p.name, p.name)));
  const wanted = new URLSearchParams(location.search).get("preset");
  if (wanted && app.presets.some(p => p.name === wanted)) select.value = wanted;
  fillForm(currentPreset());
  updateButtons();
  schedulePlan();
  await checkHealth();
  campaignsReady();
  await refreshRecordings();
  document.body.dataset.ready = "true";
  poll();
}

document.addEventListener("DOMContentLoaded", init);

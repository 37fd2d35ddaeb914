/* eadc-lab dashboard: plain JavaScript, no build step, no internet.
 *
 * Talks to the eadc-lab REST API served from the same origin:
 *   GET  /api/health, /api/presets, /api/config/schema
 *   POST /api/runs {preset, overrides}; GET /api/runs/{id}; POST /api/runs/{id}/stop
 *   WS   /api/runs/{id}/stream?rate=20  ({type: "status"} and {type: "samples"} messages)
 *   GET  /api/recordings, /api/recordings/{id}, .../mcap, .../report/{figure}.png
 *   POST /api/recordings/{id}/replay {speed}; DELETE /api/recordings/{id}
 *
 * The form is built from the run config's JSON schema (ranges, choices,
 * descriptions); a run is sent as the preset plus the fields that differ
 * from it.  The server is the authority on what is valid: its 422 messages
 * are shown next to the fields they name.
 */
"use strict";

const TOKEN_KEY = "eadc-lab.token";
const STREAM_RATE = 20;            // WebSocket messages per second
const POLL_MS = 3000;              // health and recordings, while no run is live
const DY_WINDOW_S = 3;             // the d/y plot shows the last seconds
const MAX_TAU_POINTS = 6000;       // the tau_hat history is thinned above this
const ACTIVE_STATES = new Set(["created", "running"]);

/* ---------------------------------------------------------------------------
 * The form: which config keys it shows, and when.  ``when`` reads the
 * current values of the form (dotted keys); hidden fields are not sent.
 * ``scaleOf`` marks a multiplier of the preset's value (Q and R).
 */
const GROUPS = [
  {title: "Run", fields: [
    {key: "duration", label: "Duration", unit: "s"},
    {key: "dt", label: "Control period dt", unit: "s"},
    {key: "mode", label: "Mode"},
  ]},
  {title: "Rig (ETS)", fields: [
    {key: "rig.kind", label: "Rig"},
    {key: "rig.tau", label: "Plant τ", unit: "s", when: v => v["rig.kind"] === "first-order"},
    {key: "rig.k", label: "Plant gain k", when: v => v["rig.kind"] === "first-order"},
    {key: "rig.kp", label: "P gain Kp", when: v => v["rig.kind"] === "servo-hydraulic"},
    {key: "rig.specimen", label: "Specimen", when: v => v["rig.kind"] === "servo-hydraulic"},
    {key: "rig.host", label: "Controller host", when: v => v["rig.kind"] === "openfresco-tcp"},
    {key: "rig.port", label: "Controller port", when: v => v["rig.kind"] === "openfresco-tcp"},
  ]},
  {title: "Compensator", fields: [
    {key: "compensator.kind", label: "Compensator"},
    {key: "compensator.alpha", label: "α (eq. 19)", when: v => v["compensator.kind"] === "eadc"},
    {key: "compensator.tau", label: "Fixed τ", unit: "s", when: v => v["compensator.kind"] === "model-based"},
    {key: "compensator.k", label: "Fixed k", when: v => v["compensator.kind"] === "model-based"},
    {key: "compensator.delay", label: "Delay", unit: "s",
     when: v => v["compensator.kind"] === "polynomial" || v["compensator.kind"] === "ats"},
  ]},
  {title: "Excitation", fields: [
    {key: "excitation.kind", label: "Excitation"},
    {key: "excitation.amplitude", label: "Amplitude", unit: "m", when: v => v["excitation.kind"] === "sine"},
    {key: "excitation.frequency", label: "Frequency", unit: "Hz", when: v => v["excitation.kind"] === "sine"},
    {key: "excitation.rms", label: "RMS", unit: "m", when: v => v["excitation.kind"] === "noise"},
    {key: "excitation.cutoff", label: "Cut-off", unit: "Hz", when: v => v["excitation.kind"] === "noise"},
    {key: "excitation.file", label: "Record file", when: v => v["excitation.kind"] === "ground-motion",
     placeholder: "empty: the embedded synthetic accelerogram"},
    {key: "excitation.pga", label: "Scale to PGA", unit: "g", when: v => v["excitation.kind"] === "ground-motion",
     placeholder: "as recorded"},
  ]},
  {title: "Numerical substructure", when: v => v["excitation.kind"] === "ground-motion" || v["substructure.kind"] !== "none",
   fields: [
    {key: "substructure.kind", label: "Substructure"},
    {key: "substructure.isolated_period", label: "Isolated period", unit: "s",
     when: v => v["substructure.kind"] === "base-isolated"},
    {key: "substructure.fixed_base_period", label: "Fixed-base period", unit: "s",
     when: v => v["substructure.kind"] === "base-isolated"},
  ]},
  {title: "Estimator (EKF)", fields: [
    {key: "estimator.discretisation", label: "Discretisation"},
    {key: "estimator.tau0", label: "Initial τ̂", unit: "s"},
    {key: "estimator.k0", label: "Initial k̂"},
    {key: "estimator.Q", label: "Q scale", unit: "×", scaleOf: "estimator.Q"},
    {key: "estimator.R", label: "R scale", unit: "×", scaleOf: "estimator.R"},
  ]},
];

/* ------------------------------------------------------------------------- */
const $ = id => document.getElementById(id);

const app = {
  health: null,
  presets: [],
  schema: null,
  fields: {},          // key -> {def, schema, input, row, error}
  run: null,           // the run's last status
  events: [],
  ws: null,
  pollTimer: null,
  posting: false,
  stopping: null,      // id of the run a Stop was sent to, until it ends
  samples: null,
  freshRecording: null,
  recordingsKey: null,
  replaySpeeds: {},    // recording id -> the speed chosen in its row
  drawPending: false,
};

/* --- API ------------------------------------------------------------------ */
class ApiError extends Error {
  constructor(status, detail, path) {
    super(ApiError.words(status, detail, path));
    this.status = status;
    this.detail = detail;
  }
  static words(status, detail, path) {
    if (status === 0) return `The server at ${location.host} cannot be reached (${detail}). Is eadc serve running?`;
    let text;
    if (typeof detail === "string") text = detail;
    else if (Array.isArray(detail)) text = detail.map(e => `${e.key}: ${e.message}`).join("; ");
    else if (detail && typeof detail.detail !== "undefined") return ApiError.words(status, detail.detail, path);
    else text = detail ? JSON.stringify(detail) : "";
    return `${status} on ${path}${text ? ": " + text : ""}`;
  }
}

async function api(method, path, body) {
  const headers = {Accept: "application/json"};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const token = localStorage.getItem(TOKEN_KEY);
  if (token) headers.Authorization = `Bearer ${token}`;
  let res;
  try {
    res = await fetch(path, {method, headers, body: body === undefined ? undefined : JSON.stringify(body)});
  } catch (err) {
    throw new ApiError(0, err.message, path);
  }
  const text = await res.text();
  let data = null;
  if (text) {
    try { data = JSON.parse(text); } catch { data = text; }
  }
  if (!res.ok) throw new ApiError(res.status, data && data.detail !== undefined ? data.detail : data, path);
  return data;
}

/* --- banner (409, 401, 5xx, network; and notices) --------------------------- */
function showBanner(text, kind = "error") {
  $("banner-text").textContent = text;
  $("banner").className = `banner ${kind}`;
  $("banner").hidden = false;
}

function hideBanner() { $("banner").hidden = true; }

function reportError(err, what) {
  if (!(err instanceof ApiError)) {
    showBanner(`${what}: ${err.message || err}`);
    return;
  }
  if (err.status === 401) {
    showTokenBox(true);
    showBanner(`${what}: this server needs an API token. Enter it in the "API token" box at the top right `
      + `(the token eadc serve printed at start) and try again. Server said: ${err.message}`, "error");
  } else if (err.status === 0) {
    showBanner(err.message, "error");
  } else if (err.status >= 500) {
    showBanner(`${what}: the server failed (${err.message})`, "error");
  } else {
    showBanner(`${what}: ${err.message}`, "error");
  }
}

/* --- token ------------------------------------------------------------------ */
function showTokenBox(focus = false) {
  $("token-box").hidden = false;
  $("token").value = localStorage.getItem(TOKEN_KEY) || "";
  if (focus) $("token").focus();
}

function saveToken(ev) {
  ev.preventDefault();
  const value = $("token").value.trim();
  if (value) localStorage.setItem(TOKEN_KEY, value);
  else localStorage.removeItem(TOKEN_KEY);
  showBanner(value ? "Token saved in this browser: it is sent with Start, Stop, Replay and Delete."
                   : "Token removed from this browser.", "info");
}

/* --- schema ----------------------------------------------------------------- */
function schemaOf(key) {
  const root = app.schema;
  let node = root;
  for (const part of key.split(".")) {
    node = resolve(node);
    if (!node || !node.properties || !node.properties[part]) return null;
    node = node.properties[part];
  }
  return resolve(node);
}

function resolve(node) {
  if (node && node.$ref) {
    const name = node.$ref.split("/").pop();
    return {...app.schema.$defs[name], ...node, $ref: undefined};
  }
  if (node && node.anyOf) {
    // "number or null": keep the number's rules, remember it may be empty
    const real = node.anyOf.find(s => s.type !== "null");
    if (real) {
      const r = resolve(real);
      return {...node, ...r, nullable: node.anyOf.some(s => s.type === "null"), anyOf: undefined};
    }
  }
  return node;
}

function rangeText(s, name) {
  const lo = s.exclusiveMinimum !== undefined ? `${fmtNum(s.exclusiveMinimum)} < `
    : s.minimum !== undefined ? `${fmtNum(s.minimum)} ≤ ` : "";
  const hi = s.exclusiveMaximum !== undefined ? ` < ${fmtNum(s.exclusiveMaximum)}`
    : s.maximum !== undefined ? ` ≤ ${fmtNum(s.maximum)}` : "";
  return lo || hi ? `${lo}${name}${hi}` : "";
}

/* --- config tree helpers -------------------------------------------------------- */
function getPath(tree, key) {
  return key.split(".").reduce((node, part) => (node == null ? undefined : node[part]), tree);
}

function setPath(tree, key, value) {
  const parts = key.split(".");
  let node = tree;
  for (const part of parts.slice(0, -1)) node = node[part] = node[part] || {};
  node[parts[parts.length - 1]] = value;
}

function same(a, b) {
  if (typeof a === "number" && typeof b === "number") {
    return a === b || Math.abs(a - b) <= 1e-12 * Math.max(Math.abs(a), Math.abs(b));
  }
  return JSON.stringify(a) === JSON.stringify(b);
}

function currentPreset() {
  return app.presets.find(p => p.name === $("preset").value) || null;
}

/* --- building the form ---------------------------------------------------------- */
function buildForm() {
  const form = $("config-form");
  form.replaceChildren();
  app.fields = {};
  for (const group of GROUPS) {
    const fs = document.createElement("fieldset");
    const legend = document.createElement("legend");
    legend.textContent = group.title;
    fs.append(legend);
    group.el = fs;
    for (const def of group.fields) {
      const s = def.scaleOf ? null : schemaOf(def.key);
      if (!def.scaleOf && !s) continue;       // a key this server's config does not have
      fs.append(buildField(def, s));
    }
    form.append(fs);
  }
}

function buildField(def, s) {
  const id = `f-${def.key.replace(/\./g, "-")}`;
  const row = document.createElement("div");
  row.className = "field";
  row.dataset.key = def.key;

  const label = document.createElement("label");
  label.htmlFor = id;
  label.textContent = def.label;
  label.title = def.key;

  let input;
  if (s && s.enum) {
    input = document.createElement("select");
    for (const option of s.enum) input.append(new Option(option, option));
  } else {
    input = document.createElement("input");
    const numeric = def.scaleOf || (s && (s.type === "number" || s.type === "integer"));
    input.type = numeric ? "number" : "text";
    if (numeric) input.step = "any";
    input.inputMode = numeric ? "decimal" : "text";
    if (def.placeholder) input.placeholder = def.placeholder;
  }
  input.id = id;
  input.name = def.key;
  input.dataset.testid = `field-${def.key}`;

  const hint = document.createElement("span");
  hint.className = def.scaleOf ? "hint below" : "hint";
  const unit = def.unit ? `<b>${def.unit}</b>` : "";
  const range = s ? rangeText(s, "x") : "";
  hint.innerHTML = unit + (range ? ` <span class="range">${escapeHtml(range)}</span>` : "");
  const description = def.scaleOf ? `multiplier of the preset's ${def.scaleOf}` : (s && s.description) || "";
  row.title = `${def.key}${description ? ": " + description : ""}`;

  const error = document.createElement("div");
  error.className = "field-error";
  error.id = `err-${def.key.replace(/\./g, "-")}`;
  error.dataset.testid = `error-${def.key}`;
  error.setAttribute("role", "alert");
  error.hidden = true;
  input.setAttribute("aria-describedby", error.id);

  if (input.type === "text" && !def.unit) {
    row.classList.add("wide");      // a file path or a host name: the whole width
    row.append(label, input, error);
  } else {
    row.append(label, input, hint, error);
  }
  app.fields[def.key] = {def, schema: s, input, row, error, hint};

  input.addEventListener("input", () => onFieldChange(def.key));
  input.addEventListener("change", () => onFieldChange(def.key));
  return row;
}

function fillForm(preset) {
  const cfg = preset ? preset.config : {};
  for (const [key, f] of Object.entries(app.fields)) {
    const v = f.def.scaleOf ? 1 : getPath(cfg, key);
    f.input.value = v === null || v === undefined ? "" : String(v);
    setFieldError(key, null);
  }
  $("preset-description").textContent = preset ? preset.description : "";
  clearFormError();
  refreshForm();
}

/* The value of one field, as the config wants it (or undefined: invalid). */
function fieldValue(key) {
  const f = app.fields[key];
  const raw = f.input.value.trim();
  if (f.schema && f.schema.enum) return raw;
  const numeric = f.def.scaleOf || f.schema.type === "number" || f.schema.type === "integer";
  if (raw === "") return (f.schema && f.schema.nullable) ? null : undefined;
  if (!numeric) return raw;
  const n = Number(raw);
  return Number.isFinite(n) ? n : undefined;
}

function formValues() {
  const v = {};
  for (const key of Object.keys(app.fields)) v[key] = fieldValue(key);
  return v;
}

/* The schema's check of one field: null when it is fine, else a sentence. */
function checkField(key, value) {
  const f = app.fields[key];
  if (f.def.scaleOf) {
    if (value === undefined) return "enter a number (1 keeps the preset's value)";
    const base = getPath(currentPreset() ? currentPreset().config : {}, f.def.scaleOf);
    if (Array.isArray(base)) return value >= 0 ? null : "must be ≥ 0 (a multiplier of the preset's value)";
    return value > 0 ? null : "must be > 0 (a multiplier of the preset's value)";
  }
  const s = f.schema;
  const raw = f.input.value.trim();
  if (value === undefined) return raw === "" ? "required" : `"${raw}" is not a number`;
  if (value === null || typeof value !== "number") return null;
  if (s.type === "integer" && !Number.isInteger(value)) return "must be a whole number";
  const bad = (s.exclusiveMinimum !== undefined && !(value > s.exclusiveMinimum))
    || (s.minimum !== undefined && !(value >= s.minimum))
    || (s.exclusiveMaximum !== undefined && !(value < s.exclusiveMaximum))
    || (s.maximum !== undefined && !(value <= s.maximum));
  return bad ? `allowed: ${rangeText(s, key)}` : null;
}

function onFieldChange(key) {
  const problem = checkField(key, fieldValue(key));
  setFieldError(key, problem, "check");
  refreshForm();
}

function setFieldError(key, message, kind = "server") {
  const f = app.fields[key];
  if (!f) return;
  f.error.textContent = message || "";
  f.error.hidden = !message;
  f.error.dataset.kind = kind;
  f.row.classList.toggle("invalid", Boolean(message));
  f.input.setAttribute("aria-invalid", message ? "true" : "false");
}

function clearFieldErrors() {
  for (const key of Object.keys(app.fields)) setFieldError(key, null);
}

function clearFormError() {
  $("form-error").hidden = true;
  $("form-error").replaceChildren();
}

/* Show/hide fields for the current kinds, mark changed ones, preview the overrides. */
function refreshForm() {
  const values = formValues();
  for (const group of GROUPS) {
    let shown = 0;
    for (const def of group.fields) {
      const f = app.fields[def.key];
      if (!f) continue;
      const visible = !def.when || def.when(values);
      f.row.hidden = !visible;
      f.visible = visible;
      if (visible) shown++;
    }
    if (group.el) group.el.hidden = shown === 0 || (group.when && !group.when(values));
    if (group.el && group.el.hidden) {
      for (const def of group.fields) if (app.fields[def.key]) app.fields[def.key].visible = false;
    }
  }
  const preset = currentPreset();
  const changed = preset ? changedKeys(preset, values) : [];
  for (const [key, f] of Object.entries(app.fields)) f.row.classList.toggle("changed", changed.includes(key));
  for (const [key, f] of Object.entries(app.fields)) {
    if (f.def.scaleOf && preset) {
      const base = getPath(preset.config, f.def.scaleOf);
      const scale = values[key];
      const eff = typeof scale === "number" ? scaled(base, scale) : base;
      const name = f.def.scaleOf.split(".").pop();
      // non-breaking hyphens: "1e-12" never wraps after its minus
      f.hint.innerHTML = `<span class="range">× preset: ${name} = ${escapeHtml(fmtArray(eff)).replace(/-/g, "\u2011")}</span>`;
    }
  }
  $("overrides").textContent = changed.length
    ? `Changed from ${preset.name}: ` + changed.map(k => `${k} = ${fmtArray(overrideValue(preset, k, values[k]))}`).join(", ")
    : (preset ? `Runs ${preset.name} as it is.` : "");
}

function scaled(base, scale) {
  return Array.isArray(base) ? base.map(x => x * scale) : base * scale;
}

function overrideValue(preset, key, value) {
  const f = app.fields[key];
  return f.def.scaleOf ? scaled(getPath(preset.config, f.def.scaleOf), value) : value;
}

function changedKeys(preset, values) {
  const out = [];
  for (const [key, f] of Object.entries(app.fields)) {
    if (!f.visible) continue;
    const v = values[key];
    if (f.def.scaleOf) {
      if (v === undefined || v !== 1) out.push(key);
    } else if (v === undefined || !same(v, getPath(preset.config, key))) {
      out.push(key);
    }
  }
  return out;
}

/* The request body: the preset and the changed fields as a nested tree.  A
 * field the browser cannot read as a number is sent as typed, so the server
 * names it in its own words. */
function runRequest() {
  const preset = currentPreset();
  const values = formValues();
  const overrides = {};
  for (const key of changedKeys(preset, values)) {
    const f = app.fields[key];
    let v = values[key];
    if (v === undefined) v = f.input.value.trim();
    else v = overrideValue(preset, key, v);
    setPath(overrides, key, v);
  }
  return {preset: preset.name, overrides};
}

/* Which form field a 422 entry belongs to: its key, the key its message starts
 * with ("excitation.kind = ...", "estimator.Q must ..."), or a parent key. */
function fieldFor(entry) {
  const key = String(entry.key || "");
  if (app.fields[key]) return key;
  const m = /^([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z0-9_]+)+)\b/.exec(String(entry.message || ""));
  if (m && app.fields[m[1]]) return m[1];
  const parts = key.split(".");
  while (parts.length > 1) {
    parts.pop();
    if (app.fields[parts.join(".")]) return parts.join(".");
  }
  return null;
}

function showFieldErrors(entries) {
  clearFieldErrors();
  clearFormError();
  const loose = [];
  let first = null;
  for (const entry of entries) {
    const key = fieldFor(entry);
    const f = key && app.fields[key];
    if (f && f.visible) {
      const before = f.error.hidden ? "" : f.error.textContent + " ";
      setFieldError(key, before + entry.message);
      first = first || f.input;
    } else {
      loose.push(entry);
    }
  }
  if (loose.length) {
    const box = $("form-error");
    const title = document.createElement("strong");
    title.textContent = "The server refused the configuration:";
    const list = document.createElement("ul");
    for (const e of loose) {
      const li = document.createElement("li");
      li.textContent = e.key && e.key !== "(config)" ? `${e.key}: ${e.message}` : e.message;
      list.append(li);
    }
    box.replaceChildren(title, list);
    box.hidden = false;
  }
  if (first) first.focus({preventScroll: false});
}

/* --- runs ------------------------------------------------------------------------ */
async function startRun() {
  if (!currentPreset() || app.posting || isActive()) return;
  hideBanner();
  clearFieldErrors();
  clearFormError();
  app.posting = true;
  updateButtons();
  try {
    const status = await api("POST", "/api/runs", runRequest());
    attach(status);
  } catch (err) {
    if (err instanceof ApiError && err.status === 422 && Array.isArray(err.detail)) {
      showFieldErrors(err.detail);
    } else if (err instanceof ApiError && err.status === 409) {
      showBanner(`Not started: ${err.message.replace(/^409 on \S+: /, "")}. `
        + "This page now follows that run: its Stop button ends it.", "error");
      checkHealth();     // show the run the rig is busy with
    } else {
      reportError(err, "Start");
    }
  } finally {
    app.posting = false;
    updateButtons();
  }
}

async function stopRun() {
  if (!app.run || !isActive() || app.stopping) return;
  // the rig goes to its safe state first (hold, then ramp to rest): the run
  // may take a moment to end, and the button says so meanwhile
  app.stopping = app.run.id;
  updateButtons();
  try {
    const status = await api("POST", `/api/runs/${encodeURIComponent(app.run.id)}/stop`);
    updateRun(status, true);
  } catch (err) {
    app.stopping = null;
    reportError(err, "Stop");
    updateButtons();
  }
}

function isActive() {
  return Boolean(app.run && ACTIVE_STATES.has(app.run.state));
}

/* Follow a run: show it, open its stream. */
function attach(status) {
  closeStream();
  app.events = [];
  app.samples = {t: [], tau_hat: [], tau_true: [], k_true: [], td: [], d: [], y: []};
  app.freshRecording = status.recording_id || null;
  updateRun(status, true);
  scheduleDraw();
  if (isActive()) openStream(status.id);
}

function openStream(runId) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const url = `${proto}//${location.host}/api/runs/${encodeURIComponent(runId)}/stream?rate=${STREAM_RATE}`;
  let ws;
  try {
    ws = new WebSocket(url);
  } catch (err) {
    pollRun(runId);
    return;
  }
  app.ws = ws;
  let gotMessage = false;
  ws.onmessage = ev => {
    gotMessage = true;
    const msg = JSON.parse(ev.data);
    if (msg.type === "samples") addSamples(msg);
    else if (msg.type === "status") updateRun(msg, false);
    else if (msg.type === "error") showBanner(`Live stream: ${msg.message}`, "error");
  };
  ws.onclose = () => {
    if (app.ws !== ws) return;
    app.ws = null;
    // the final word comes from GET /api/runs/{id} (all events, final metrics)
    if (!gotMessage) pollRun(runId);
    else finishRun(runId);
  };
}

function closeStream() {
  if (app.ws) {
    const ws = app.ws;
    app.ws = null;
    ws.close();
  }
}

/* Without a stream: poll the run until it ends. */
async function pollRun(runId) {
  try {
    const status = await api("GET", `/api/runs/${encodeURIComponent(runId)}`);
    updateRun(status, true);
    if (ACTIVE_STATES.has(status.state)) setTimeout(() => pollRun(runId), 250);
    else refreshRecordings();
  } catch (err) {
    reportError(err, "Run status");
  }
}

async function finishRun(runId) {
  try {
    const status = await api("GET", `/api/runs/${encodeURIComponent(runId)}`);
    updateRun(status, true);
    if (ACTIVE_STATES.has(status.state)) { openStream(runId); return; }
  } catch (err) {
    reportError(err, "Run status");
  }
  refreshRecordings();
}

/* Status from POST/GET (full events) or from the stream (new_events only). */
function updateRun(status, fullEvents) {
  const prev = app.run;
  app.run = {...(prev && prev.id === status.id ? prev : {}), ...status};
  if (fullEvents && Array.isArray(status.events)) app.events = status.events.slice();
  else if (Array.isArray(status.new_events)) app.events.push(...status.new_events);
  if (status.recording_id) app.freshRecording = status.recording_id;
  renderRun();
  updateButtons();
  if (prev && prev.id === status.id && ACTIVE_STATES.has(prev.state) && !ACTIVE_STATES.has(status.state)) {
    refreshRecordings();
  }
}

function renderRun() {
  const r = app.run;
  if (!r) return;
  $("run-id").textContent = `${r.preset || "custom"} · ${r.id}`;
  $("run-id").dataset.runId = r.id;
  $("run-id").dataset.recordingId = r.recording_id || "";
  const badge = $("run-state");
  badge.textContent = r.state;
  badge.className = `badge state-${r.state}`;
  const reason = $("run-reason");
  reason.textContent = r.reason ? r.reason : "";
  reason.hidden = !r.reason;
  reason.className = `run-reason ${r.state === "completed" ? "" : "state-text-" + r.state}`;

  const p = Math.max(0, Math.min(1, Number(r.progress) || 0));
  const pct = r.state === "completed" ? 100 : Math.floor(p * 100);
  $("progress-fill").style.width = `${(r.state === "completed" ? 1 : p) * 100}%`;
  $("progress-fill").className = `progress-fill state-${r.state}`;
  $("progress").setAttribute("aria-valuenow", String(pct));
  $("progress-pct").textContent = `${pct} %`;
  $("progress-pct").classList.toggle("on-bar", pct >= 50);
  const total = r.n_steps && r.steps !== undefined && r.simulated_s !== undefined && r.steps > 0
    ? r.simulated_s * r.n_steps / r.steps : null;
  const simulated = `simulated ${fmtFixed(r.simulated_s, 2)}${total ? " / " + fmtFixed(total, 2) : ""} s`;
  const speed = r.elapsed_s > 0 && r.simulated_s > 0 ? ` (${fmtFixed(r.simulated_s / r.elapsed_s, 1)}× real time)` : "";
  $("progress-times").textContent = `${simulated} · elapsed ${fmtFixed(r.elapsed_s, 1)} s${speed}`
    + ` · step ${fmtInt(r.steps)} of ${fmtInt(r.n_steps)} · ${r.mode || ""}`;

  const latest = r.latest || {};
  const m = r.metrics || {};
  $("tau-hat").textContent = latest.tau_hat != null ? fmtFixed(latest.tau_hat * 1e3, 2) : "–";
  $("k-hat").textContent = latest.k_hat != null ? fmtFixed(latest.k_hat, 4) : "–";
  $("tracking-error").textContent = latest.tracking_error != null ? fmtSigned(latest.tracking_error * 1e3, 3) : "–";
  const s = app.samples;
  const tauTrue = m.tau_true != null ? m.tau_true : lastFinite(s && s.tau_true);
  const kTrue = m.k_true != null ? m.k_true : lastFinite(s && s.k_true);
  $("tau-true").textContent = tauTrue != null ? `true ${fmtFixed(tauTrue * 1e3, 2)} ms` : "";
  $("k-true").textContent = kTrue != null ? `true ${fmtFixed(kTrue, 4)}` : "";
  const parts = [];
  if (m.nrms_pct != null) parts.push(`NRMS ${fmtFixed(m.nrms_pct, 2)} %`);
  if (m.delay_ms != null) parts.push(`delay ${fmtFixed(m.delay_ms, 1)} ms`);
  $("nrms").textContent = parts.join(" · ");
  showStability(r.stability);

  const list = $("events");
  list.replaceChildren(...app.events.map(e => {
    const li = document.createElement("li");
    li.className = `event kind-${String(e.kind).replace(/[^a-z0-9_-]/gi, "")}`;
    const t = document.createElement("span");
    t.className = "event-t";
    t.textContent = `${fmtFixed(e.t, 3)} s`;
    const kind = document.createElement("span");
    kind.className = "event-kind";
    kind.textContent = e.kind;
    const msg = document.createElement("span");
    msg.className = "event-msg";
    msg.textContent = e.message;
    li.append(t, kind, msg);
    return li;
  }));
  $("events-count").textContent = String(app.events.length);
}

// The live stability margin of an RTHS run (engine/stability.py): "–"
// without a substructure or before the first estimate; "∞" where the loop
// is stable whatever the delay, or the compensation leads.
function showStability(st) {
  const value = $("stability-margin");
  const delays = $("stability-delays");
  if (!st) {
    value.textContent = "–";
    value.parentElement.classList.remove("unstable");
    delays.textContent = "";
    return;
  }
  value.textContent = st.margin != null ? fmtFixed(st.margin, 2) : "∞";
  value.parentElement.classList.toggle("unstable", st.margin != null && st.margin < 1);
  if (st.delay_independent) {
    delays.textContent = "stable whatever the delay";
  } else {
    delays.textContent = `critical ${fmtFixed(st.critical_delay_ms, 1)} ms · effective `
      + `${st.effective_delay_ms != null ? fmtFixed(st.effective_delay_ms, 1) : "–"} ms`;
  }
}

function updateButtons() {
  const active = isActive();
  if (!active || !app.run || app.stopping !== app.run.id) app.stopping = null;
  $("start").disabled = active || app.posting || !currentPreset();
  $("stop").disabled = !active || Boolean(app.stopping);
  $("start").textContent = app.posting ? "Starting…" : active ? "Running…" : "Start";
  $("stop").textContent = app.stopping ? "Stopping…" : "Stop";
}

/* --- live samples and plots -------------------------------------------------------- */
function addSamples(msg) {
  const s = app.samples;
  if (!s || !Array.isArray(msg.t)) return;
  for (let i = 0; i < msg.t.length; i++) {
    const t = msg.t[i];
    s.t.push(t);
    s.tau_hat.push(num(msg.tau_hat && msg.tau_hat[i]));
    s.tau_true.push(num(msg.tau_true && msg.tau_true[i]));
    s.k_true.push(num(msg.k_true && msg.k_true[i]));
    s.td.push(t);
    s.d.push(num(msg.d && msg.d[i]));
    s.y.push(num(msg.y && msg.y[i]));
  }
  if (s.t.length > MAX_TAU_POINTS) {
    // keep every other point of the history: the plot stays light on long runs
    for (const name of ["t", "tau_hat", "tau_true", "k_true"]) s[name] = s[name].filter((_, i) => i % 2 === 0);
  }
  const last = s.td.length ? s.td[s.td.length - 1] : 0;
  let cut = 0;
  while (cut < s.td.length && s.td[cut] < last - DY_WINDOW_S * 1.2) cut++;
  if (cut > 0) for (const name of ["td", "d", "y"]) s[name].splice(0, cut);
  scheduleDraw();
}

function num(v) { return v === null || v === undefined ? NaN : Number(v); }

function lastFinite(a) {
  if (!a) return null;
  for (let i = a.length - 1; i >= 0; i--) if (Number.isFinite(a[i])) return a[i];
  return null;
}

function scheduleDraw() {
  if (app.drawPending) return;
  app.drawPending = true;
  requestAnimationFrame(() => {
    app.drawPending = false;
    drawPlots();
  });
}

function drawPlots() {
  const s = app.samples || {t: [], tau_hat: [], tau_true: [], td: [], d: [], y: []};
  const tEnd = s.t.length ? s.t[s.t.length - 1] : 1;
  drawPlot($("plot-tau"), {
    x0: 0, x1: Math.max(tEnd, 1e-3),
    series: [
      {x: s.t, y: s.tau_true.map(v => v * 1e3), color: "#333", dash: [5, 4]},
      {x: s.t, y: s.tau_hat.map(v => v * 1e3), color: "#1f77b4"},
    ],
  });
  const last = s.td.length ? s.td[s.td.length - 1] : DY_WINDOW_S;
  const x0 = Math.max(0, last - DY_WINDOW_S);
  drawPlot($("plot-dy"), {
    x0, x1: Math.max(x0 + DY_WINDOW_S, last),
    series: [
      // d as a wide band under y: where y tracks d well, both stay visible
      {x: s.td, y: s.d.map(v => v * 1e3), color: "rgba(31, 119, 180, 0.55)", width: 4.5},
      {x: s.td, y: s.y.map(v => v * 1e3), color: "#ff7f0e", width: 1.6},
    ],
  });
}

/* A small time plot: axes, grid, ticks, polylines.  Non-finite y breaks a line. */
function drawPlot(canvas, {x0, x1, series}) {
  const dpr = window.devicePixelRatio || 1;
  const cssW = canvas.clientWidth || 400;
  const cssH = canvas.clientHeight || 150;
  if (canvas.width !== Math.round(cssW * dpr) || canvas.height !== Math.round(cssH * dpr)) {
    canvas.width = Math.round(cssW * dpr);
    canvas.height = Math.round(cssH * dpr);
  }
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, cssW, cssH);
  const pad = {l: 52, r: 10, t: 8, b: 22};
  const w = cssW - pad.l - pad.r;
  const h = cssH - pad.t - pad.b;

  let lo = Infinity, hi = -Infinity;
  for (const sr of series) {
    for (let i = 0; i < sr.x.length; i++) {
      const v = sr.y[i];
      if (sr.x[i] >= x0 && sr.x[i] <= x1 && Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
    }
  }
  const empty = !Number.isFinite(lo);
  if (empty) { lo = 0; hi = 1; }
  if (hi - lo < 1e-9 * Math.max(1, Math.abs(hi))) { lo -= 0.5 * Math.max(Math.abs(lo) * 0.1, 1e-6); hi += 0.5 * Math.max(Math.abs(hi) * 0.1, 1e-6); }
  const span = hi - lo;
  lo -= span * 0.06; hi += span * 0.06;

  const X = x => pad.l + (x - x0) / (x1 - x0 || 1) * w;
  const Y = y => pad.t + (1 - (y - lo) / (hi - lo)) * h;

  g.font = "11px system-ui, sans-serif";
  g.fillStyle = "#5b6573";
  g.strokeStyle = "#e3e7ec";
  g.lineWidth = 1;
  g.textAlign = "right";
  g.textBaseline = "middle";
  for (const v of ticks(lo, hi, 4)) {
    const y = Math.round(Y(v)) + 0.5;
    g.beginPath(); g.moveTo(pad.l, y); g.lineTo(pad.l + w, y); g.stroke();
    g.fillText(fmtTick(v), pad.l - 6, y);
  }
  g.textAlign = "center";
  g.textBaseline = "top";
  for (const v of ticks(x0, x1, 6)) {
    const x = Math.round(X(v)) + 0.5;
    g.beginPath(); g.moveTo(x, pad.t); g.lineTo(x, pad.t + h); g.stroke();
    g.fillText(`${fmtTick(v)} s`, x, pad.t + h + 5);
  }
  g.strokeStyle = "#aab3be";
  g.strokeRect(pad.l + 0.5, pad.t + 0.5, w, h);

  g.save();
  g.beginPath(); g.rect(pad.l, pad.t, w, h); g.clip();
  for (const sr of series) {
    g.strokeStyle = sr.color;
    g.lineWidth = sr.width || 1.6;
    g.setLineDash(sr.dash || []);
    g.beginPath();
    let pen = false;
    for (let i = 0; i < sr.x.length; i++) {
      const v = sr.y[i];
      if (!Number.isFinite(v) || sr.x[i] < x0 - (x1 - x0) * 0.05) { pen = false; continue; }
      const px = X(sr.x[i]), py = Y(v);
      if (pen) g.lineTo(px, py); else g.moveTo(px, py);
      pen = true;
    }
    g.stroke();
  }
  g.restore();
  if (empty) {
    g.fillStyle = "#8a94a1";
    g.textAlign = "center";
    g.textBaseline = "middle";
    g.fillText("waiting for samples", pad.l + w / 2, pad.t + h / 2);
  }
}

function ticks(lo, hi, n) {
  const span = hi - lo;
  if (!(span > 0)) return [lo];
  const raw = span / n;
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 2.5, 5, 10].map(m => m * mag).find(st => st >= raw) || 10 * mag;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  return out;
}

function fmtTick(v) {
  const a = Math.abs(v);
  if (a === 0) return "0";
  if (a >= 1000 || a < 0.01) return v.toExponential(0);
  return String(Number(v.toPrecision(3)));
}

/* --- recordings --------------------------------------------------------------- */
async function refreshRecordings() {
  let list;
  try {
    list = await api("GET", "/api/recordings");
  } catch (err) {
    reportError(err, "Recordings");
    return;
  }
  list.sort((a, b) => String(b.start_time || "").localeCompare(String(a.start_time || "")));
  renderRecordings(list);
}

function renderRecordings(list) {
  const body = $("recordings-body");
  const canReplay = Boolean(app.health && app.health.viewer);
  // redraw only on a change, so a periodic refresh never resets a select or
  // moves a button from under the pointer
  const key = JSON.stringify([list, canReplay, app.freshRecording]);
  if (key === app.recordingsKey) return;
  app.recordingsKey = key;
  body.replaceChildren(...list.map(rec => recordingRow(rec, canReplay)));
  $("recordings-empty").hidden = list.length > 0;
}

function recordingRow(rec, canReplay) {
  const m = rec.metrics || {};
  const tr = document.createElement("tr");
  tr.dataset.testid = "recording-row";
  tr.dataset.id = rec.id;
  if (rec.id === app.freshRecording) tr.classList.add("fresh");
  const cells = [
    [fmtTime(rec.start_time), "time"],
    [rec.preset || "custom", ""],
    null,
    [fmtFixed(rec.duration_s, 2), "r"],
    [fmtFixed(m.nrms_pct, 2), "r"],
    [fmtFixed(m.delay_ms, 1), "r"],
    [m.tau_hat != null ? fmtFixed(m.tau_hat * 1e3, 2) : "–", "r"],
    [fmtFixed(m.k_hat, 4), "r"],
  ];
  for (const c of cells) {
    const td = document.createElement("td");
    if (c === null) {
      const badge = document.createElement("span");
      badge.className = `badge state-${rec.state}`;
      badge.textContent = rec.state;
      badge.dataset.testid = "recording-state";
      td.append(badge);
      if (rec.reason || rec.error) td.title = rec.reason || rec.error;
    } else {
      td.textContent = c[0];
      td.className = c[1];
    }
    tr.append(td);
  }
  tr.children[0].title = rec.id;

  const actions = document.createElement("td");
  actions.className = "row-actions";
  const download = document.createElement("a");
  download.className = "btn small";
  download.href = `/api/recordings/${encodeURIComponent(rec.id)}/mcap`;
  download.setAttribute("download", `${rec.id}.mcap`);
  download.textContent = "Download";
  download.dataset.testid = "download";
  download.title = `${rec.id}.mcap (${fmtBytes(rec.size_bytes)}): opens in the mcap tools, Foxglove and Rerun`;

  const speed = document.createElement("select");
  speed.className = "small";
  speed.dataset.testid = "replay-speed";
  speed.setAttribute("aria-label", "replay speed");
  for (const [value, text] of [["1", "1×"], ["10", "10×"], ["max", "max"]]) speed.append(new Option(text, value));
  speed.value = app.replaySpeeds[rec.id] || "1";
  speed.addEventListener("change", () => { app.replaySpeeds[rec.id] = speed.value; });
  const replay = document.createElement("button");
  replay.type = "button";
  replay.className = "small";
  replay.textContent = "Replay";
  replay.dataset.testid = "replay";
  replay.disabled = !canReplay;
  speed.disabled = !canReplay;
  replay.title = canReplay ? "stream this recording into the Rerun viewer"
    : `no Rerun viewer on this server (started with --no-viewer): replay from a shell with eadc replay ${rec.id}.mcap`;
  replay.addEventListener("click", () => replayRecording(rec, speed.value, replay));

  const report = document.createElement("button");
  report.type = "button";
  report.className = "small";
  report.textContent = "Report";
  report.dataset.testid = "report-open";
  report.disabled = rec.state === "unreadable" || rec.state === "running";
  report.addEventListener("click", () => openReport(rec));

  const del = document.createElement("button");
  del.type = "button";
  del.className = "small danger-outline";
  del.textContent = "Delete";
  del.dataset.testid = "delete";
  del.addEventListener("click", () => deleteRecording(rec));

  actions.append(download, speed, replay, report, del);
  tr.append(actions);
  return tr;
}

async function replayRecording(rec, speedValue, button) {
  const speed = speedValue === "max" ? "max" : Number(speedValue);
  button.disabled = true;
  try {
    const out = await api("POST", `/api/recordings/${encodeURIComponent(rec.id)}/replay`, {speed});
    const url = out && out.viewer && out.viewer.web_url;
    showBanner(`Replaying ${rec.preset || rec.id} at ${speed === "max" ? "full speed" : speed + "×"} into the `
      + `Rerun viewer as a new recording${url ? " (open it with the Rerun viewer link at the top)" : ""}.`, "info");
  } catch (err) {
    reportError(err, `Replay of ${rec.id}`);
  } finally {
    button.disabled = false;
  }
}

async function deleteRecording(rec) {
  const ok = window.confirm(`Delete the recording ${rec.id} (${rec.preset || "custom"}, ${fmtTime(rec.start_time)})?\n`
    + "The MCAP file is removed from the server; this cannot be undone.");
  if (!ok) return;
  try {
    await api("DELETE", `/api/recordings/${encodeURIComponent(rec.id)}`);
  } catch (err) {
    reportError(err, `Delete of ${rec.id}`);
  }
  refreshRecordings();
}

/* --- report figures -------------------------------------------------------------- */
const FIGURE_TITLES = {
  "estimates": "τ̂, k̂", "tracking": "d, r, y", "r-y": "r–y", "d-y": "d–y", "F-y": "F–y", "accelerations": "accelerations",
};

async function openReport(rec) {
  const dialog = $("report");
  $("report-title").textContent = `${rec.preset || "custom"} · ${rec.id}`;
  $("report-tabs").replaceChildren();
  $("report-img").removeAttribute("src");
  $("report-img").hidden = true;
  $("report-status").textContent = "loading…";
  if (!dialog.open) dialog.showModal();
  let names = (app.health && app.health.figures) || [];
  try {
    const detail = await api("GET", `/api/recordings/${encodeURIComponent(rec.id)}`);
    if (Array.isArray(detail.figures) && detail.figures.length) names = detail.figures;
  } catch (err) {
    $("report-status").textContent = err.message;
    return;
  }
  if (!names.length) {
    $("report-status").textContent = "This server offers no report figures.";
    return;
  }
  const tabs = names.map(name => {
    const b = document.createElement("button");
    b.type = "button";
    b.role = "tab";
    b.className = "tab";
    b.textContent = FIGURE_TITLES[name] || name;
    b.title = name;
    b.dataset.figure = name;
    b.dataset.testid = `figure-tab-${name}`;
    b.addEventListener("click", () => showFigure(rec, name));
    return b;
  });
  $("report-tabs").replaceChildren(...tabs);
  showFigure(rec, names[0]);
  // figures that do not apply to this run (e.g. accelerations without a
  // substructure) are greyed out once the server refuses them
  for (const name of names.slice(1)) probeFigure(rec, name);
}

function figureUrl(rec, name) {
  return `/api/recordings/${encodeURIComponent(rec.id)}/report/${encodeURIComponent(name)}.png`;
}

function showFigure(rec, name) {
  const img = $("report-img");
  for (const b of $("report-tabs").children) b.setAttribute("aria-selected", String(b.dataset.figure === name));
  $("report-status").textContent = `rendering ${name}…`;
  $("report-open").href = figureUrl(rec, name);
  img.hidden = true;
  img.onload = () => { $("report-status").textContent = ""; img.hidden = false; };
  img.onerror = async () => {
    img.hidden = true;
    $("report-status").textContent = `The figure ${name} is not available for this run: ${await figureProblem(rec, name)}`;
    markFigure(name, false);
  };
  img.alt = `${name} figure of ${rec.id}`;
  img.src = figureUrl(rec, name);
}

async function probeFigure(rec, name) {
  try {
    const res = await fetch(figureUrl(rec, name), {method: "GET"});
    markFigure(name, res.ok);
  } catch {
    /* the tab stays; clicking it says why */
  }
}

async function figureProblem(rec, name) {
  try {
    const res = await fetch(figureUrl(rec, name));
    const text = await res.text();
    try { return JSON.parse(text).detail || `${res.status}`; } catch { /* not JSON */ }
    return res.status >= 500 ? `the server could not draw it (${res.status} ${text.slice(0, 200)})`
                             : `${res.status} ${text.slice(0, 200)}`;
  } catch (err) {
    return err.message;
  }
}

function markFigure(name, ok) {
  for (const b of $("report-tabs").children) {
    if (b.dataset.figure === name) {
      b.classList.toggle("unavailable", !ok);
      if (!ok) b.title = `${name}: does not apply to this run`;
    }
  }
}

/* --- health, viewer ----------------------------------------------------------------- */
async function checkHealth() {
  try {
    const h = await api("GET", "/api/health");
    const wasDown = app.health === null || app.healthDown;
    app.health = h;
    app.healthDown = false;
    $("server-status").textContent = `server ${h.version} · ${h.rig ? "rig " + h.rig : "simulated rigs"}`;
    $("server-status").className = "server-status ok";
    $("recordings-folder").textContent = h.recordings || "";
    renderViewerLink(h.viewer);
    if (h.token_required) showTokenBox(false);
    if (wasDown && $("banner").classList.contains("network")) hideBanner();
    if (h.active_run && (!app.run || app.run.id !== h.active_run || !isActive())) {
      // a run is on the rig (started from here before a reload, or by another client)
      const status = await api("GET", `/api/runs/${encodeURIComponent(h.active_run)}`);
      if (!app.run || app.run.id !== status.id || !app.ws) attach(status);
    }
  } catch (err) {
    app.healthDown = true;
    $("server-status").textContent = "server unreachable";
    $("server-status").className = "server-status down";
    if (err.status === 0) { showBanner(err.message, "error network"); }
  }
}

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
  clearTimeout(app.pollTimer);
  app.pollTimer = setTimeout(async () => {
    if (!isActive()) {
      await checkHealth();
      if (!isActive()) await refreshRecordings();
    }
    poll();
  }, POLL_MS);
}

/* --- formatting ---------------------------------------------------------------------- */
function fmtFixed(v, digits) {
  return v === null || v === undefined || !Number.isFinite(Number(v)) ? "–" : Number(v).toFixed(digits);
}

function fmtSigned(v, digits) {
  const s = fmtFixed(v, digits);
  return Number(v) > 0 ? `+${s}` : s.replace("-", "−");
}

function fmtInt(v) {
  return v === null || v === undefined ? "–" : Number(v).toLocaleString("en-US");
}

function fmtNum(v) {
  if (typeof v !== "number") return String(v);
  return Math.abs(v) >= 1e5 || (v !== 0 && Math.abs(v) < 1e-3) ? v.toExponential() : String(v);
}

function fmtArray(v) {
  if (Array.isArray(v)) return `[${v.map(x => fmtNum(Number(x.toPrecision(6)))).join(", ")}]`;
  if (typeof v === "number") return fmtNum(Number(v.toPrecision(6)));
  return v === null ? "none" : JSON.stringify(v);
}

function fmtTime(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return iso;
  const p = n => String(n).padStart(2, "0");
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
}

function fmtBytes(n) {
  if (!Number.isFinite(n)) return "?";
  return n >= 1e6 ? `${(n / 1e6).toFixed(1)} MB` : `${Math.max(1, Math.round(n / 1e3))} kB`;
}

function escapeHtml(s) {
  return String(s).replace(/[&<>"']/g, c => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}[c]));
}

/* --- start-up ------------------------------------------------------------------------- */
async function init() {
  $("start").addEventListener("click", startRun);
  $("stop").addEventListener("click", stopRun);
  $("reset").addEventListener("click", () => fillForm(currentPreset()));
  $("preset").addEventListener("change", () => { fillForm(currentPreset()); updateButtons(); });
  $("banner-close").addEventListener("click", hideBanner);
  $("token-box").addEventListener("submit", saveToken);
  $("recordings-refresh").addEventListener("click", refreshRecordings);
  $("viewer-embed").addEventListener("click", () => toggleViewer($("viewer-panel").hidden));
  $("viewer-hide").addEventListener("click", () => toggleViewer(false));
  $("report-close").addEventListener("click", () => $("report").close());
  $("report").addEventListener("click", ev => { if (ev.target === $("report")) $("report").close(); });
  window.addEventListener("resize", scheduleDraw);
  app.samples = null;
  drawPlots();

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
  await checkHealth();
  await refreshRecordings();
  document.body.dataset.ready = "true";
  poll();
}

document.addEventListener("DOMContentLoaded", init);

/* The test setup form, built from the run config's JSON schema (ranges,
 * choices, descriptions); a run is sent as the preset plus the fields that
 * differ from it.  The server is the authority on what is valid: its 422
 * messages are shown next to the fields they name.  While a run is on the
 * rig the form shows that run's config, whoever started it, and is locked. */
import {$, escapeHtml, fmtArray, fmtNum} from "./format.js";
import {app} from "./state.js";

const fields = {};          // key -> {def, schema, input, row, error, hint, visible}

/* ---------------------------------------------------------------------------
 * The form: which config keys it shows, and when.  A field of a section
 * with kinds (rig, compensator, excitation, substructure: tagged unions in
 * the schema) is shown only while its section's kind has it, as the
 * schema's discriminator mapping says (``kindRule``).  ``when`` adds other
 * conditions on the current values of the form (dotted keys; a field the
 * current kind does not have reads as undefined); hidden fields are not
 * sent.  ``scaleOf`` marks a multiplier of the preset's value (Q and R).
 */
export const GROUPS = [
  {title: "Run", fields: [
    {key: "duration", label: "Duration", unit: "s"},
    {key: "dt", label: "Control period dt", unit: "s"},
    {key: "mode", label: "Mode"},
    {key: "max_consecutive_overruns", label: "Watchdog: late in a row", placeholder: "default for dt",
     when: v => v.mode === "realtime"},
    {key: "max_overrun_fraction", label: "Watchdog: late fraction", when: v => v.mode === "realtime"},
  ]},
  {title: "Rig (ETS)", fields: [
    {key: "rig.kind", label: "Rig"},
    {key: "rig.tau", label: "Plant τ", unit: "s"},
    {key: "rig.k", label: "Plant gain k"},
    {key: "rig.kp", label: "P gain Kp"},
    {key: "rig.specimen", label: "Specimen"},
    {key: "rig.host", label: "Controller host"},
    {key: "rig.port", label: "Controller port"},
    {key: "rig.feedback", label: "Substructure feedback"},
  ]},
  {title: "Interlocks (rig.safety)", fields: [
    {key: "rig.safety.max_r", label: "max |r|", unit: "m", placeholder: "rig.stroke"},
    {key: "rig.safety.max_y", label: "max |y|", unit: "m", placeholder: "rig.stroke"},
    {key: "rig.safety.max_F", label: "max |F|", unit: "N"},
    {key: "rig.safety.max_error", label: "max |r − y|", unit: "m", placeholder: "0.25 rig.stroke"},
    {key: "rig.safety.max_rate", label: "max |dr/dt|", unit: "m/s", placeholder: "no limit"},
    {key: "rig.safety.hold_time", label: "Stop: hold", unit: "s"},
    {key: "rig.safety.ramp_time", label: "Stop: ramp", unit: "s"},
    {key: "rig.safety.emergency_ramp_time", label: "E-stop ramp", unit: "s"},
  ]},
  // a rig with several actuators (rig.actuators: the schema's marths kind alone has it): each
  // actuator's own limits and alpha, a group each; a field left empty is the shared one's
  ...[1, 2].map(n => ({title: `Actuator ${n}'s own settings (rig.actuators[${n - 1}])`, fields: [
    {key: `rig.actuators.${n - 1}.safety.max_r`, label: "max |r|", unit: "m", placeholder: "rig.safety's"},
    {key: `rig.actuators.${n - 1}.safety.max_y`, label: "max |y|", unit: "m", placeholder: "rig.safety's"},
    {key: `rig.actuators.${n - 1}.safety.max_F`, label: "max |F|", unit: "N", placeholder: "rig.safety's"},
    {key: `rig.actuators.${n - 1}.safety.max_error`, label: "max |r − y|", unit: "m", placeholder: "rig.safety's"},
    {key: `rig.actuators.${n - 1}.safety.max_rate`, label: "max |dr/dt|", unit: "m/s", placeholder: "rig.safety's"},
    {key: `rig.actuators.${n - 1}.compensator.alpha`, label: "α (eq. 19)", placeholder: "compensator.alpha's",
     when: hasSharedAlpha},
  ]})),
  {title: "Compensator", fields: [
    {key: "compensator.kind", label: "Compensator"},
    {key: "compensator.inverse", label: "Inverse"},
    {key: "compensator.alpha", label: "α (eq. 19)", when: v => v["compensator.inverse"] !== "exact"},
    {key: "compensator.feedback", label: "Feedback on d − y"},
    {key: "compensator.feedback_speed", label: "Feedback speed", unit: "× 1/τ̂",
     when: v => v["compensator.feedback"] === "pi"},
    {key: "compensator.feedback_limit", label: "Feedback bound", unit: "m",
     when: v => v["compensator.feedback"] === "pi"},
    {key: "compensator.tau", label: "Fixed τ", unit: "s"},
    {key: "compensator.k", label: "Fixed k"},
    {key: "compensator.delay", label: "Delay", unit: "s"},
  ]},
  {title: "Excitation", fields: [
    {key: "excitation.kind", label: "Excitation"},
    {key: "excitation.amplitude", label: "Amplitude", unit: "m"},
    {key: "excitation.frequency", label: "Frequency", unit: "Hz"},
    {key: "excitation.rms", label: "RMS", unit: "m"},
    {key: "excitation.cutoff", label: "Cut-off", unit: "Hz"},
    {key: "excitation.file", label: "Record file", placeholder: "empty: the embedded synthetic accelerogram"},
    {key: "excitation.pga", label: "Scale to PGA", unit: "g", placeholder: "as recorded"},
  ]},
  // the run's rule, not a field's kind: a ground motion drives a substructure
  {title: "Numerical substructure", when: v => v["excitation.kind"] === "ground-motion" || v["substructure.kind"] !== "none",
   fields: [
    {key: "substructure.kind", label: "Substructure"},
    {key: "substructure.isolated_period", label: "Isolated period", unit: "s"},
    {key: "substructure.fixed_base_period", label: "Fixed-base period", unit: "s"},
  ]},
  {title: "Estimator (EKF)", fields: [
    {key: "estimator.discretisation", label: "Discretisation"},
    {key: "estimator.tau0", label: "Initial τ̂", unit: "s"},
    {key: "estimator.k0", label: "Initial k̂"},
    {key: "estimator.Q", label: "Q scale", unit: "×", scaleOf: "estimator.Q"},
    {key: "estimator.R", label: "R scale", unit: "×", scaleOf: "estimator.R"},
  ]},
];

/* An actuator's own alpha is for the compensator kinds that have compensator.alpha (the schema's). */
function hasSharedAlpha(values) {
  return Boolean(fields["compensator.alpha"]) && ofCurrentKind("compensator.alpha", values);
}

/* --- schema ----------------------------------------------------------------- */
export function schemaOf(key) {
  const root = app.schema;
  let node = root;
  for (const part of key.split(".")) {
    node = resolve(node);
    if (node && node.items && /^\d+$/.test(part)) { node = node.items; continue; }   // rig.actuators.1
    if (!node || !node.properties || !node.properties[part]) return null;
    node = node.properties[part];
  }
  return resolve(node);
}

/* Which kinds of its section a field belongs to, from the schema's tagged
 * unions: {kindKey: "rig.kind", kinds: ["servo-hydraulic"]}, or null for a
 * field every kind has (or one outside a section with kinds). */
export function kindRule(key) {
  let node = app.schema, rule = null;
  const parts = key.split(".");
  for (let i = 0; i < parts.length; i++) {
    node = resolve(node);
    if (!node || !node.properties || !node.properties[parts[i]]) return rule;
    const owners = node.kindsOf && node.kindsOf[parts[i]];
    if (owners && owners.length < node.allKinds.length) {
      rule = {kindKey: [...parts.slice(0, i), node.kindKey].join("."), kinds: owners};
    }
    node = node.properties[parts[i]];
  }
  return rule;
}

/* Each kind's own schema of a field that several kinds of its section have
 * ({kind: schema}), or null: a field two kinds share may differ between
 * them (rig.host: required for openfresco-tcp, none for marths). */
export function kindSchemas(key) {
  let node = app.schema;
  const parts = key.split(".");
  for (let i = 0; i < parts.length - 1; i++) {
    node = resolve(node);
    if (!node || !node.properties || !node.properties[parts[i]]) return null;
    node = node.properties[parts[i]];
  }
  node = resolve(node);
  const own = node && node.schemasOf && node.schemasOf[parts[parts.length - 1]];
  return own ? Object.fromEntries(Object.entries(own).map(([kind, s]) => [kind, resolve(s)])) : null;
}

/* A tagged union (oneOf + discriminator) as one section node: every kind's
 * properties (the first kind's schema of each), ``kindsOf`` (property ->
 * the kinds that have it), ``schemasOf`` (property -> each kind's schema),
 * the kind as a choice of the kinds in the schema's order. */
function resolveUnion(node) {
  const kindKey = node.discriminator.propertyName;
  const byRef = Object.fromEntries(Object.entries(node.discriminator.mapping).map(([k, ref]) => [ref, k]));
  const allKinds = node.oneOf.map(s => byRef[s.$ref]).filter(Boolean);
  const properties = {}, kindsOf = {}, schemasOf = {};
  let kindSchema = null;
  for (const kind of allKinds) {
    const branch = resolve({$ref: node.discriminator.mapping[kind]});
    for (const [name, s] of Object.entries(branch.properties || {})) {
      if (name === kindKey) { kindSchema = kindSchema || s; continue; }
      if (!(name in properties)) properties[name] = s;
      (kindsOf[name] = kindsOf[name] || []).push(kind);
      (schemasOf[name] = schemasOf[name] || {})[kind] = s;
    }
  }
  properties[kindKey] = {...(kindSchema || {}), const: undefined, enum: allKinds, default: allKinds[0]};
  return {...node, oneOf: undefined, discriminator: undefined, type: "object", properties, kindsOf, schemasOf,
          allKinds, kindKey};
}

function resolve(node) {
  if (node && node.oneOf && node.discriminator && node.discriminator.mapping) return resolveUnion(node);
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

export function rangeText(s, name) {
  const lo = s.exclusiveMinimum !== undefined ? `${fmtNum(s.exclusiveMinimum)} < `
    : s.minimum !== undefined ? `${fmtNum(s.minimum)} ≤ ` : "";
  const hi = s.exclusiveMaximum !== undefined ? ` < ${fmtNum(s.exclusiveMaximum)}`
    : s.maximum !== undefined ? ` ≤ ${fmtNum(s.maximum)}` : "";
  return lo || hi ? `${lo}${name}${hi}` : "";
}

/* --- config tree helpers -------------------------------------------------------- */
export function getPath(tree, key) {
  return key.split(".").reduce((node, part) => (node == null ? undefined : node[part]), tree);
}

function setPath(tree, key, value) {
  const parts = key.split(".");
  let node = tree;
  parts.slice(0, -1).forEach((part, i) => {
    node = node[part] = node[part] || (/^\d+$/.test(parts[i + 1]) ? [] : {});
  });
  node[parts[parts.length - 1]] = value;
}

function same(a, b) {
  if (a == null && b == null) return true;      // a limit left at none, as a config without the key
  if (typeof a === "number" && typeof b === "number") {
    return a === b || Math.abs(a - b) <= 1e-12 * Math.max(Math.abs(a), Math.abs(b));
  }
  return JSON.stringify(a) === JSON.stringify(b);
}

export function currentPreset() {
  return app.presets.find(p => p.name === $("preset").value) || null;
}

/* --- building the form ---------------------------------------------------------- */
export function buildForm() {
  const form = $("config-form");
  form.replaceChildren();
  for (const key of Object.keys(fields)) delete fields[key];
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
  const kinds = def.scaleOf ? null : kindRule(def.key);
  fields[def.key] = {def, schema: s, input, row, error, hint, kinds, byKind: kinds ? kindSchemas(def.key) : null};

  input.addEventListener("input", () => onFieldChange(def.key));
  input.addEventListener("change", () => onFieldChange(def.key));
  return row;
}

export function fillForm(preset, config = null) {
  const cfg = config || (preset ? preset.config : {});
  for (const [key, f] of Object.entries(fields)) {
    let v = f.def.scaleOf ? scaleOf(preset, config, f.def.scaleOf) : getPath(cfg, key);
    // a field of another kind than the config's: its kind's default, ready if that kind is chosen
    if (v === undefined && f.schema) v = f.schema.default;
    f.input.value = v === null || v === undefined ? "" : String(v);
    setFieldError(key, null);
  }
  $("preset-description").textContent = preset ? preset.description : "";
  clearFormError();
  refreshForm();
}

/* The multiplier of the preset's value (Q, R) that a run's config has. */
function scaleOf(preset, config, key) {
  if (!config || !preset) return 1;
  const base = getPath(preset.config, key), value = getPath(config, key);
  const b = Array.isArray(base) ? base : [base], v = Array.isArray(value) ? value : [value];
  const i = b.findIndex(x => Number(x) !== 0);
  return i < 0 || v[i] === undefined ? 1 : Number((v[i] / b[i]).toPrecision(6));
}

/* Show a run's config, whoever started it: its preset (if this server has
 * it) with its values, the fields that differ marked as changed. */
export function showRunConfig(presetName, config) {
  const select = $("preset");
  if (presetName && app.presets.some(p => p.name === presetName)) select.value = presetName;
  fillForm(currentPreset(), config);
}

/* While a run is on the rig its config is shown, not edited. */
export function setLocked(locked, note = "") {
  for (const f of Object.values(fields)) f.input.disabled = locked;
  $("preset").disabled = locked;
  $("reset").disabled = locked;
  $("form-lock").textContent = note;
  $("form-lock").hidden = !locked || !note;
}

/* The visible fields the schema's check refuses now (their keys). */
export function invalidFields() {
  return Object.entries(fields).filter(([key, f]) => f.visible && !f.input.disabled
    && checkField(key, fieldValue(key)) !== null).map(([key]) => key);
}

/* A field's schema for its section's kind in the form now. */
function schemaNow(f) {
  const kind = f.byKind && fields[f.kinds.kindKey] ? fields[f.kinds.kindKey].input.value : null;
  return (kind && f.byKind[kind]) || f.schema;
}

/* The value of one field, as the config wants it (or undefined: invalid). */
function fieldValue(key) {
  const f = fields[key];
  const schema = schemaNow(f);
  const raw = f.input.value.trim();
  if (schema && schema.enum) return raw;
  const numeric = f.def.scaleOf || schema.type === "number" || schema.type === "integer";
  if (raw === "") return (schema && schema.nullable) ? null : undefined;
  if (!numeric) return raw;
  const n = Number(raw);
  return Number.isFinite(n) ? n : undefined;
}

/* A field of a section with kinds is part of the config only while its
 * section's kind has it. */
function ofCurrentKind(key, values) {
  const rule = fields[key].kinds;
  return !rule || rule.kinds.includes(values[rule.kindKey]);
}

function formValues() {
  const v = {};
  for (const key of Object.keys(fields)) v[key] = fieldValue(key);
  for (const key of Object.keys(fields)) if (!ofCurrentKind(key, v)) v[key] = undefined;
  return v;
}

/* The schema's check of one field: null when it is fine, else a sentence. */
function checkField(key, value) {
  const f = fields[key];
  if (f.def.scaleOf) {
    if (value === undefined) return "enter a number (1 keeps the preset's value)";
    const base = getPath(currentPreset() ? currentPreset().config : {}, f.def.scaleOf);
    if (Array.isArray(base)) return value >= 0 ? null : "must be ≥ 0 (a multiplier of the preset's value)";
    return value > 0 ? null : "must be > 0 (a multiplier of the preset's value)";
  }
  const s = schemaNow(f);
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

let changed = () => {};

/* ``listener()`` after every edit (the buttons follow the form's validity). */
export function onFormChange(listener) { changed = listener; }

function onFieldChange(key) {
  const problem = checkField(key, fieldValue(key));
  setFieldError(key, problem, "check");
  refreshForm();
  changed();
}

function setFieldError(key, message, kind = "server") {
  const f = fields[key];
  if (!f) return;
  f.error.textContent = message || "";
  f.error.hidden = !message;
  f.error.dataset.kind = kind;
  f.row.classList.toggle("invalid", Boolean(message));
  f.input.setAttribute("aria-invalid", message ? "true" : "false");
}

export function clearFieldErrors() {
  for (const key of Object.keys(fields)) setFieldError(key, null);
}

export function clearFormError() {
  $("form-error").hidden = true;
  $("form-error").replaceChildren();
}

/* Show/hide fields for the current kinds, mark changed ones, preview the overrides. */
export function refreshForm() {
  const values = formValues();
  for (const group of GROUPS) {
    let shown = 0;
    for (const def of group.fields) {
      const f = fields[def.key];
      if (!f) continue;
      const visible = ofCurrentKind(def.key, values) && (!def.when || def.when(values));
      f.row.hidden = !visible;
      f.visible = visible;
      if (visible) shown++;
    }
    if (group.el) group.el.hidden = shown === 0 || (group.when && !group.when(values));
    if (group.el && group.el.hidden) {
      for (const def of group.fields) if (fields[def.key]) fields[def.key].visible = false;
    }
  }
  const preset = currentPreset();
  const changed = preset ? changedKeys(preset, values) : [];
  for (const [key, f] of Object.entries(fields)) f.row.classList.toggle("changed", changed.includes(key));
  for (const [key, f] of Object.entries(fields)) {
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
  const f = fields[key];
  return f.def.scaleOf ? scaled(getPath(preset.config, f.def.scaleOf), value) : value;
}

function changedKeys(preset, values) {
  const out = [];
  for (const [key, f] of Object.entries(fields)) {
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
export function runRequest() {
  const preset = currentPreset();
  const values = formValues();
  const overrides = {};
  const keys = changedKeys(preset, values);
  if (keys.some(k => k.startsWith("rig.actuators."))) {
    // a list is sent whole, one entry per actuator of the form: the preset's, the changed fields set on them
    const own = getPath(preset.config, "rig.actuators") || [];
    const n = Math.max(own.length, ...Object.keys(fields).filter(k => k.startsWith("rig.actuators."))
      .map(k => 1 + Number(k.split(".")[2])));
    setPath(overrides, "rig.actuators", Array.from({length: n}, (_, i) => JSON.parse(JSON.stringify(own[i] || {}))));
  }
  for (const key of keys) {
    const f = fields[key];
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
  if (fields[key]) return key;
  const m = /^([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z0-9_]+)+)\b/.exec(String(entry.message || ""));
  if (m && fields[m[1]]) return m[1];
  const parts = key.split(".");
  while (parts.length > 1) {
    parts.pop();
    if (fields[parts.join(".")]) return parts.join(".");
  }
  return null;
}

export function showFieldErrors(entries) {
  clearFieldErrors();
  clearFormError();
  const loose = [];
  let first = null;
  for (const entry of entries) {
    const key = fieldFor(entry);
    const f = key && fields[key];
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


/* A campaign spec (docs/campaigns.md, engine/campaign/spec.py) from what the
 * Campaigns tab's form holds: its sample count, and its text as the TOML
 * that `eadc campaign SPEC.toml` reads and as the JSON body of
 * POST /api/campaigns.  Pure functions of plain objects: no DOM.
 *
 * The form's values are typed as in TOML: numbers, true / false, "quoted"
 * or 'quoted' strings, [lists]; a bare word (forward, exact, sim3) is a
 * string.  The server is the authority on what a key may hold: here only
 * the spelling of keys and values is checked. */

const DOTTED_KEY = /^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$/;
const BARE_WORD = /^[A-Za-z][A-Za-z0-9_.+-]*$/;
export const DISTRIBUTIONS = ["uniform", "log_uniform"];
export const SCALE_SUFFIX = "_scale";     // a tuple key times a factor (estimator.Q_scale)

/* One value as typed; throws an Error saying what is wrong. */
export function parseValue(text) {
  const t = String(text).trim();
  if (!t) throw new Error("no value");
  if (/^'[^']*'$/.test(t)) return t.slice(1, -1);
  let v;
  try {
    v = JSON.parse(t);
  } catch {
    if (BARE_WORD.test(t)) return t;
    throw new Error(`${t} is not a value: write a number, true / false, a "string" or a [list]`);
  }
  if (!validValue(v)) throw new Error(`${t}: TOML has no null or tables here; write a number, a string or a list`);
  return v;
}

function validValue(v) {
  if (Array.isArray(v)) return v.every(validValue);
  return typeof v === "number" ? Number.isFinite(v) : typeof v === "string" || typeof v === "boolean";
}

/* "10, 20" or "[1, 2], [3, 4]": the values of a list, split at the commas
 * outside brackets and quotes. */
export function parseList(text) {
  const parts = [];
  let depth = 0, quote = null, start = 0;
  const s = String(text);
  for (let i = 0; i < s.length; i++) {
    const c = s[i];
    if (quote) { if (c === quote && s[i - 1] !== "\\") quote = null; continue; }
    if (c === '"' || c === "'") quote = c;
    else if (c === "[") depth++;
    else if (c === "]") depth--;
    else if (c === "," && depth === 0) { parts.push(s.slice(start, i)); start = i + 1; }
  }
  parts.push(s.slice(start));
  if (parts.length > 1 && !parts[parts.length - 1].trim()) parts.pop();   // a trailing comma
  return parts.map(parseValue);
}

export function checkKey(key) {
  if (!key) throw new Error("no key");
  if (!DOTTED_KEY.test(key)) throw new Error(`${key} is not a config key: dotted names as in --set (compensator.alpha)`);
  return key;
}

/* ``key = value`` lines (the [set] table); # starts a comment. */
export function parseAssignments(text) {
  const out = {}, problems = [];
  String(text).split("\n").forEach((raw, i) => {
    const line = raw.replace(/^\s*#.*$/, "").trim();
    if (!line) return;
    const at = line.indexOf("=");
    const where = `[set] line ${i + 1}`;
    if (at < 0) { problems.push({where, key: null, message: `"${line}": write key = value`}); return; }
    const key = line.slice(0, at).trim().replace(/^"(.*)"$/, "$1");
    try {
      checkKey(key);
      if (key in out) throw new Error(`${key} is given twice`);
      out[key] = parseValue(line.slice(at + 1));
    } catch (err) {
      problems.push({where, key, message: err.message});
    }
  });
  return {values: out, problems};
}

/* The spec and its problems from the form's fields:
 *   {preset, repeats, keepFiles, rehearse, set (text), workers,
 *    grid: [{key, values (text)}], random: {n, seed, keys: [{key, dist, lo, hi}]}}
 * Rows without a key are ignored.  Returns {spec, workers, problems}; each
 * problem {where, key, message} names the form's row. */
export function buildSpec(form) {
  const problems = [];
  const spec = {};
  if (form.preset) spec.preset = form.preset;
  spec.repeats = wholeNumber(form.repeats, "repeats", 1, problems);
  if (form.keepFiles) spec.keep_files = true;
  if (form.rehearse) spec.rehearse = form.rehearse;
  const set = parseAssignments(form.set || "");
  problems.push(...set.problems);
  if (Object.keys(set.values).length) spec.set = set.values;

  const grid = {};
  form.grid.forEach((row, i) => {
    const key = row.key.trim();
    if (!key && !row.values.trim()) return;
    const where = `[grid] row ${i + 1}`;
    try {
      checkKey(key);
      if (key in grid) throw new Error(`${key} is in the grid twice`);
      const values = parseList(row.values);
      grid[key] = values;
    } catch (err) {
      problems.push({where, key: key || null, message: err.message});
    }
  });
  if (Object.keys(grid).length) spec.grid = grid;

  const keys = {};
  form.random.keys.forEach((row, i) => {
    const key = row.key.trim();
    if (!key) return;
    const where = `[random] row ${i + 1}`;
    try {
      checkKey(key);
      if (key in keys) throw new Error(`${key} is drawn twice`);
      if (!DISTRIBUTIONS.includes(row.dist)) throw new Error(`${row.dist}: allowed ${DISTRIBUTIONS.join(", ")}`);
      const lo = parseValue(row.lo), hi = parseValue(row.hi);
      if (typeof lo !== "number" || typeof hi !== "number") throw new Error("lo and hi are numbers");
      keys[key] = {[row.dist]: [lo, hi]};
    } catch (err) {
      problems.push({where, key, message: err.message});
    }
  });
  if (Object.keys(keys).length) {
    spec.random = {n: wholeNumber(form.random.n, "[random] n", 1, problems),
                   seed: wholeNumber(form.random.seed, "[random] seed", 0, problems), ...keys};
  }
  const workers = String(form.workers ?? "").trim() === "" ? null : wholeNumber(form.workers, "workers", 1, problems);
  return {spec, workers, problems};
}

function wholeNumber(text, where, min, problems) {
  const t = String(text ?? "").trim();
  const v = Number(t);
  if (t === "" || !Number.isInteger(v) || v < min) {
    problems.push({where, key: null, message: `${where} = ${t || "(empty)"}: a whole number ≥ ${min}`});
    return t;
  }
  return v;
}

/* How many samples the spec makes, as engine.campaign.spec.plan counts
 * them: every grid combination times every random draw (the grid times n
 * when both are given), each point ``repeats`` times. */
export function sampleCount(spec) {
  const gridValues = Object.values(spec.grid || {}).map(v => v.length);
  const points = gridValues.reduce((a, b) => a * b, 1);
  const draws = spec.random ? Number(spec.random.n) : 1;
  const repeats = Number(spec.repeats);
  return {gridValues, points, draws, random: Boolean(spec.random), repeats, samples: points * draws * repeats};
}

/* How the count comes: ``2 × 2 grid values × 1 repeat (seeds)`` */
export function countText(c) {
  const factors = [];
  if (c.gridValues.length) factors.push(`${c.gridValues.join(" × ")} grid values`);
  if (c.draws !== 1 || c.random) factors.push(`${c.draws} random draw${c.draws === 1 ? "" : "s"}`);
  if (!factors.length) factors.push("1 point (no grid, no random keys)");
  factors.push(`${c.repeats} repeat${c.repeats === 1 ? "" : "s"} (seeds)`);
  return factors.join(" × ");
}

/* --- text ---------------------------------------------------------------- */
function tomlKey(key) {
  return /^[A-Za-z0-9_-]+$/.test(key) ? key : JSON.stringify(key);
}

function tomlValue(v) {
  if (Array.isArray(v)) return `[${v.map(tomlValue).join(", ")}]`;
  if (typeof v === "string") return JSON.stringify(v);      // a JSON string is a TOML basic string
  if (typeof v === "number") return String(v);                // 10, 0.005, 1e-12: TOML reads them all
  if (v && typeof v === "object") {
    return `{ ${Object.entries(v).map(([k, x]) => `${tomlKey(k)} = ${tomlValue(x)}`).join(", ")} }`;
  }
  return String(v);
}

/* The spec as a TOML file for ``eadc campaign``.  ``rehearsePath``: where
 * the rehearsed recording is on the server's machine (the API takes its
 * id, the command line a path). */
export function specToml(spec, {workers = null, rehearsePath = null} = {}) {
  const lines = [`# eadc campaign SPEC.toml --out DIR${workers ? ` --workers ${workers}` : ""}`];
  // config: through the API a file of the server's data folders, on the
  // command line a path from the spec's folder
  for (const key of ["preset", "config", "repeats", "keep_files"]) {
    if (spec[key] !== undefined) lines.push(`${key} = ${tomlValue(spec[key])}`);
  }
  if (spec.rehearse !== undefined) {
    lines.push(`rehearse = ${tomlValue(rehearsePath || spec.rehearse)}` + (rehearsePath ? "" : "   # a path to the .mcap"));
  }
  for (const table of ["set", "grid"]) {
    if (!spec[table]) continue;
    lines.push("", `[${table}]`);
    for (const [k, v] of Object.entries(spec[table])) lines.push(`${tomlKey(k)} = ${tomlValue(v)}`);
  }
  if (spec.random) {
    lines.push("", "[random]");
    for (const [k, v] of Object.entries(spec.random)) lines.push(`${tomlKey(k)} = ${tomlValue(v)}`);
  }
  return lines.join("\n") + "\n";
}

/* The body of POST /api/campaigns. */
export function requestBody(spec, workers) {
  return workers ? {spec, workers} : {spec};
}

/* Every dotted key of the run config's JSON schema (leaves), with the
 * _scale form of its tuple keys: the form's key suggestions. */
export function configKeys(schema) {
  const out = [];
  const defs = schema.$defs || {};
  const resolve = node => {
    if (node && node.$ref) return defs[node.$ref.split("/").pop()] || {};
    if (node && node.anyOf) return resolve(node.anyOf.find(s => s.type !== "null") || {});
    if (node && node.oneOf) {   // a section with kinds: the keys of every kind, each once
      const properties = {};
      for (const branch of node.oneOf) Object.assign(properties, {...resolve(branch).properties, ...properties});
      return {type: "object", properties};
    }
    return node || {};
  };
  const walk = (node, prefix, depth) => {
    for (const [name, sub] of Object.entries(resolve(node).properties || {})) {
      const key = prefix + name;
      const s = resolve(sub);
      if (s.properties && depth < 4) { walk(s, `${key}.`, depth + 1); continue; }
      out.push(key);
      if (s.type === "array" && s.prefixItems && s.prefixItems.every(p => p.type === "number")) out.push(key + SCALE_SUFFIX);
    }
  };
  walk(schema, "", 0);
  return out;
}

/* --- the other way: a spec's text into the form --------------------------- */
const TOP_KEYS = ["preset", "config", "repeats", "keep_files", "rehearse", "set", "grid", "random"];

/* A value as the form's fields type it (parseValue reads it back): a
 * string as a bare word where that word is not also JSON (true, null). */
export function formValue(v) {
  return typeof v === "string" && BARE_WORD.test(v) && !["true", "false", "null"].includes(v) ? v : tomlValue(v);
}

/* Nested tables as dotted keys, as the engine reads them (``_flatten``);
 * ``isLeaf`` keeps a table whole ({uniform: [lo, hi]}). */
function flatten(table, isLeaf = () => false, prefix = "") {
  const out = {};
  for (const [k, v] of Object.entries(table || {})) {
    if (v && typeof v === "object" && !Array.isArray(v) && !isLeaf(v)) Object.assign(out, flatten(v, isLeaf, `${prefix}${k}.`));
    else out[`${prefix}${k}`] = v;
  }
  return out;
}

/* The form's fields (buildSpec's input) from a parsed spec: the TOML of
 * ``eadc campaign`` or the JSON body of POST /api/campaigns ({spec,
 * workers}).  ``recordings``: the ids a rehearsal may name.  Returns
 * {form, problems}; a problem is a sentence naming the key. */
export function formFromSpec(tree, {recordings = []} = {}) {
  const problems = [];
  let workers = "";
  if (tree && typeof tree.spec === "object" && !Array.isArray(tree.spec)) {
    workers = tree.workers ?? "";
    tree = tree.spec;
  }
  if (!tree || typeof tree !== "object" || Array.isArray(tree)) {
    return {form: null, problems: ["a spec is a table: preset, repeats, [set], [grid], [random] (docs/campaigns.md)"]};
  }
  const unknown = Object.keys(tree).filter(k => !TOP_KEYS.includes(k));
  if (unknown.length) problems.push(`unknown key(s) ${unknown.join(", ")}: a spec takes ${TOP_KEYS.join(", ")} `
                                    + "(run config keys go under [set])");
  const form = {preset: tree.preset ?? "", config: "", repeats: String(tree.repeats ?? 1), workers: String(workers),
                keepFiles: tree.keep_files === true, rehearse: "", set: "", grid: [],
                random: {n: "10", seed: "1", keys: []}};
  if (tree.config !== undefined) {
    if (typeof tree.config === "string") form.config = tree.config;
    else problems.push("config: the form takes a file of the server's data folders; put an inline table's keys under [set]");
  }
  if (tree.rehearse !== undefined) {
    // the command line names a path to the .mcap, the API a recording's id
    const id = String(tree.rehearse).split(/[\\/]/).pop().replace(/\.mcap$/, "");
    if (recordings.includes(id)) form.rehearse = id;
    else problems.push(`rehearse = ${tree.rehearse}: no recording ${id} on this server; pick one under "Rehearse on"`);
  }
  form.set = Object.entries(flatten(tree.set)).map(([k, v]) => `${k} = ${formValue(v)}`).join("\n");
  for (const [key, values] of Object.entries(flatten(tree.grid))) {
    if (Array.isArray(values)) form.grid.push({key, values: values.map(formValue).join(", ")});
    else problems.push(`[grid] ${key}: a grid key takes a list of values`);
  }
  if (tree.random) {
    const {n, seed, ...rest} = tree.random;
    if (n !== undefined) form.random.n = String(n);
    if (seed !== undefined) form.random.seed = String(seed);
    const keys = flatten(rest, v => Object.keys(v).some(k => DISTRIBUTIONS.includes(k)));
    for (const [key, dist] of Object.entries(keys)) {
      const [name, range] = dist && typeof dist === "object" ? Object.entries(dist)[0] || [] : [];
      if (DISTRIBUTIONS.includes(name) && Array.isArray(range) && range.length === 2) {
        form.random.keys.push({key, dist: name, lo: formValue(range[0]), hi: formValue(range[1])});
      } else {
        problems.push(`[random] ${key}: write { uniform = [lo, hi] } or { log_uniform = [lo, hi] }`);
      }
    }
  }
  return {form, problems};
}

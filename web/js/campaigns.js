/* The Campaigns tab: write a campaign spec (preset, repeats, [set], [grid],
 * [random], workers), see how many samples it makes and its text as TOML
 * for `eadc campaign` and JSON for POST /api/campaigns; start it, watch
 * its samples done / failed of the total, stop it; read its report
 * (Markdown and figures) and download its results; open earlier ones.
 * Campaigns are simulation only: the server runs them on a local Dask
 * cluster and refuses one while a realtime run is live. */
import {api, ApiError, reportError} from "./api.js";
import {parse as parseToml} from "../vendor/smol-toml/index.js";
import {buildSpec, configKeys, countText, DISTRIBUTIONS, formFromSpec, requestBody, sampleCount, SCALE_SUFFIX,
        specToml} from "./campaign-spec.js";
import {$, el, fmtTime} from "./format.js";
import {rangeText, schemaOf} from "./form.js";
import {renderMarkdown} from "./markdown.js";
import {app} from "./state.js";

const camp = app.campaign;         // this tab's state (state.js)

const DIST_LABELS = {uniform: "uniform", log_uniform: "log-uniform"};

export function initCampaigns() {
  $("camp-start").addEventListener("click", startCampaign);
  $("camp-stop").addEventListener("click", stopCampaign);
  $("camp-refresh").addEventListener("click", refreshCampaigns);
  $("camp-add-grid").addEventListener("click", () => { addGridRow(); preview(); });
  $("camp-add-random").addEventListener("click", () => { addRandomRow(); preview(); });
  $("camp-text-format").addEventListener("change", preview);
  $("camp-copy").addEventListener("click", copySpec);
  $("camp-load-apply").addEventListener("click", loadSpec);
  $("camp-load-file").addEventListener("change", openSpecFile);
  for (const id of ["camp-preset", "camp-config", "camp-repeats", "camp-workers", "camp-set", "camp-random-n",
                    "camp-random-seed", "camp-rehearse", "camp-keep-files"]) {
    $(id).addEventListener("input", preview);
    $(id).addEventListener("change", preview);
  }
  addGridRow();
  preview();
}

/* The presets and the config's keys are known (after the page's first GETs). */
export function campaignsReady() {
  const select = $("camp-preset");
  select.replaceChildren(new Option("— none (the config file's, or the defaults)", ""),
                         ...app.presets.map(p => new Option(p.name, p.name)));
  select.value = app.presets.some(p => p.name === "sim3") ? "sim3" : (app.presets[0] || {}).name || "";
  const keys = app.schema ? configKeys(app.schema) : [];
  $("camp-keys").replaceChildren(...keys.map(k => new Option(k, k)));
  preview();
  followRunning();
}

/* The tab is shown: its lists are fetched fresh, and kept fresh (the one
 * loop below) while the tab stays open. */
export function showCampaigns() {
  refreshRehearsals();
  wake(0, {list: true});
}

/* --- the one loop ------------------------------------------------------------- */
/* One timer keeps the tab up to date: while a followed campaign runs, its
 * status every POLL_MS (POLL_MS x 4 after a failed poll: the server is
 * back later); while the tab is shown, the list every LIST_MS (another
 * client may start a campaign: it is listed, and followed if this page
 * follows none yet).  With neither, the loop stops until woken. */
const POLL_MS = 500;
const LIST_MS = 3000;
const loop = {timer: null, turn: 0, listedAt: -Infinity, backoff: false};

function tabShown() {
  const panel = document.querySelector("[data-tab-panel=campaigns]");
  return Boolean(panel && !panel.hidden);
}

/* The next tick in ``delay`` ms, replacing any pending one (``list``: the
 * list is due then, however recent the last). */
function wake(delay, {list = false} = {}) {
  if (list) loop.listedAt = -Infinity;
  clearTimeout(loop.timer);
  const turn = ++loop.turn;
  loop.timer = setTimeout(() => tick(turn), delay);
}

async function tick(turn) {
  if (running()) await poll();
  if (turn !== loop.turn) return;              // following another campaign woke a newer tick
  if (tabShown() && performance.now() - loop.listedAt >= LIST_MS) {
    loop.listedAt = performance.now();
    try {
      await listAndFollow();
    } catch (err) {
      if (err.status === 0) reportError(err, "Campaigns");
    }
    if (turn !== loop.turn) return;
  }
  const delay = running() ? POLL_MS * (loop.backoff ? 4 : 1)
    : tabShown() ? Math.max(0, LIST_MS - (performance.now() - loop.listedAt)) : null;
  if (delay !== null) loop.timer = setTimeout(() => tick(turn), delay);
}

/* --- the form --------------------------------------------------------------- */
function keyInput(testid, placeholder) {
  return el("input", {type: "text", list: "camp-keys", placeholder, testid, spellcheck: "false",
                      autocomplete: "off", "aria-label": "config key"});
}

function removeButton(row) {
  const b = el("button", {type: "button", cls: "small", text: "×", title: "remove this key", "aria-label": "remove"});
  b.addEventListener("click", () => { row.remove(); preview(); });
  return b;
}

function rowError() {
  const e = el("div", {cls: "field-error", testid: "camp-row-error", role: "alert"});
  e.hidden = true;
  return e;
}

export function addGridRow(key = "", values = "") {
  const row = el("div", {cls: "spec-row grid-row", testid: "camp-grid-row"});
  const k = keyInput("camp-grid-key", "compensator.alpha");
  const v = el("input", {type: "text", placeholder: "10, 20", testid: "camp-grid-values", spellcheck: "false",
                         autocomplete: "off", "aria-label": "grid values, comma-separated"});
  k.value = key;
  v.value = values;
  const hint = el("span", {cls: "key-hint"});
  row.append(k, v, removeButton(row), hint, rowError());
  for (const input of [k, v]) input.addEventListener("input", preview);
  $("camp-grid").append(row);
  return row;
}

export function addRandomRow(key = "", dist = "uniform", lo = "", hi = "") {
  const row = el("div", {cls: "spec-row random-row", testid: "camp-random-row"});
  const k = keyInput("camp-random-key", "rig.tau");
  const d = el("select", {cls: "small", testid: "camp-random-dist", "aria-label": "distribution"});
  for (const name of DISTRIBUTIONS) d.append(new Option(DIST_LABELS[name], name));
  const l = el("input", {type: "text", placeholder: "lo", testid: "camp-random-lo", "aria-label": "low end",
                         inputmode: "decimal"});
  const h = el("input", {type: "text", placeholder: "hi", testid: "camp-random-hi", "aria-label": "high end",
                         inputmode: "decimal"});
  k.value = key;
  d.value = dist;
  l.value = lo;
  h.value = hi;
  row.append(k, d, l, h, removeButton(row), el("span", {cls: "key-hint"}), rowError());
  for (const input of [k, d, l, h]) { input.addEventListener("input", preview); input.addEventListener("change", preview); }
  $("camp-random").append(row);
  $("camp-random-params").hidden = false;
  return row;
}

function readForm() {
  const val = id => $(id).value;
  return {
    preset: val("camp-preset"), config: val("camp-config").trim(), repeats: val("camp-repeats"),
    workers: val("camp-workers"), set: val("camp-set"), rehearse: val("camp-rehearse"),
    keepFiles: $("camp-keep-files").checked,
    grid: [...$("camp-grid").children].map(r => ({key: r.children[0].value, values: r.children[1].value})),
    random: {n: val("camp-random-n"), seed: val("camp-random-seed"),
             keys: [...$("camp-random").children].map(r => ({key: r.children[0].value, dist: r.children[1].value,
                                                               lo: r.children[2].value, hi: r.children[3].value}))},
  };
}

/* What one key may hold, from the run config's schema. */
function keyHint(key) {
  if (!key) return "";
  if (key === "preset") return "a preset per value: the same grid on several scenarios";
  if (key.endsWith(SCALE_SUFFIX)) {
    const base = key.slice(0, -SCALE_SUFFIX.length);
    return schemaOf(base) ? `× every element of the preset's ${base}` : `${base} is not a tuple key of the config`;
  }
  const s = schemaOf(key);
  if (!s) return app.schema ? "not a key of the run config" : "";
  if (s.properties) return `${key} is a table: name one of its keys`;
  const choices = s.enum ? `one of ${s.enum.join(", ")}` : rangeText(s, key);
  return [choices, s.description].filter(Boolean).join("; ");
}

/* Rebuild the spec from the form: its count, its text, its problems. */
function preview() {
  const form = readForm();
  const built = camp.built = buildSpec(form);
  if (form.config) built.spec = {config: form.config, ...built.spec};
  const rows = {grid: [...$("camp-grid").children], random: [...$("camp-random").children]};
  for (const row of [...rows.grid, ...rows.random]) {
    const hint = row.querySelector(".key-hint");
    hint.textContent = keyHint(row.children[0].value.trim());
    hint.classList.toggle("bad", /^not |is not a/.test(hint.textContent));
    showRowError(row, null);
  }
  $("camp-set").classList.remove("invalid");
  $("camp-set-error").hidden = true;
  for (const p of built.problems) {
    const m = /^\[(grid|random)\] row (\d+)$/.exec(p.where);
    if (m) showRowError(rows[m[1]][Number(m[2]) - 1], p.message);
  }
  const setProblems = built.problems.filter(p => p.where.startsWith("[set]"));
  if (setProblems.length) showSetError(setProblems.map(p => `${p.where}: ${p.message}`).join("; "));
  const other = built.problems.filter(p => !/^\[(grid|random|set)\] (row|line)/.test(p.where));
  $("camp-form-problems").textContent = other.map(p => p.message).join("; ");
  $("camp-form-problems").hidden = !other.length;
  $("camp-random-params").hidden = rows.random.length === 0;

  if (built.problems.length) {
    $("camp-sample-count").textContent = "–";
    $("camp-sample-count").dataset.samples = "";
    $("camp-count-formula").textContent = `fix the form first (${built.problems.length} problem`
      + `${built.problems.length === 1 ? "" : "s"})`;
  } else {
    const c = sampleCount(built.spec);
    $("camp-sample-count").textContent = c.samples.toLocaleString("en-US");
    $("camp-sample-count").dataset.samples = String(c.samples);
    $("camp-count-formula").textContent = `= ${countText(c)}`;
  }
  const format = $("camp-text-format").value;
  $("camp-spec-text").textContent = format === "json"
    ? JSON.stringify(requestBody(built.spec, built.workers), null, 2)
    : specToml(built.spec, {workers: built.workers, rehearsePath: rehearsePath(built.spec.rehearse)});
  $("camp-spec-text").dataset.format = format;
  updateButtons();
}

/* A recording id as the command line needs it: the file on the server's machine. */
function rehearsePath(id) {
  const folder = app.health && app.health.recordings;
  return id && folder ? `${folder.replace(/\/$/, "")}/${id}.mcap` : null;
}

function showRowError(row, message) {
  if (!row) return;
  const err = row.querySelector(".field-error");
  err.textContent = message || "";
  err.hidden = !message;
  row.classList.toggle("invalid", Boolean(message));
}

function showSetError(message) {
  $("camp-set").classList.add("invalid");
  $("camp-set-error").textContent = message;
  $("camp-set-error").hidden = false;
}

async function copySpec() {
  const text = $("camp-spec-text").textContent;
  try {
    await navigator.clipboard.writeText(text);
    $("camp-copy").textContent = "Copied";
  } catch {
    // no clipboard outside a secure context (http:// from another machine): select it instead
    getSelection().selectAllChildren($("camp-spec-text"));
    $("camp-copy").textContent = "Selected: Ctrl+C";
  }
  setTimeout(() => { $("camp-copy").textContent = "Copy"; }, 2000);
}

/* --- loading a spec's text ---------------------------------------------------- */
const MAX_SPEC_BYTES = 256 * 1024;   // a spec is a few lines; the server takes no larger body

async function openSpecFile() {
  const file = $("camp-load-file").files[0];
  if (!file) return;
  if (file.size > MAX_SPEC_BYTES) {
    showLoadProblems([`${file.name} is ${Math.round(file.size / 1024)} KiB: a spec is a few lines (at most 256 KiB)`]);
    return;
  }
  $("camp-load-text").value = await file.text();
  loadSpec();
}

/* The pasted text into the form: TOML, or JSON where it starts with "{".
 * Text that does not parse leaves the form as it was. */
function loadSpec() {
  const text = $("camp-load-text").value;
  let tree;
  try {
    tree = /^\s*\{/.test(text) ? JSON.parse(text) : parseToml(text);
  } catch (err) {
    const where = err.line ? `TOML line ${err.line}, column ${err.column}: ` : "";
    showLoadProblems([`${where}${String(err.message).split("\n")[0].replace(/^Invalid TOML document: /, "")}; `
                      + "the form is unchanged"]);
    return;
  }
  const recordings = [...$("camp-rehearse").options].map(o => o.value).filter(Boolean);
  const {form, problems} = formFromSpec(tree, {recordings});
  if (!form) { showLoadProblems(problems); return; }
  const presets = [...$("camp-preset").options].map(o => o.value);
  if (!presets.includes(form.preset)) {
    problems.push(`preset = ${form.preset}: not a preset of this server (allowed ${presets.filter(Boolean).join(", ")})`);
    form.preset = "";
  }
  fillForm(form);
  preview();
  showLoadProblems(problems);
}

function fillForm(form) {
  $("camp-preset").value = form.preset;
  $("camp-config").value = form.config;
  $("camp-repeats").value = form.repeats;
  $("camp-workers").value = form.workers;
  $("camp-rehearse").value = form.rehearse;
  $("camp-keep-files").checked = form.keepFiles;
  $("camp-set").value = form.set;
  $("camp-grid").replaceChildren();
  for (const row of form.grid) addGridRow(row.key, row.values);
  if (!form.grid.length) addGridRow();
  $("camp-random").replaceChildren();
  for (const row of form.random.keys) addRandomRow(row.key, row.dist, row.lo, row.hi);
  $("camp-random-n").value = form.random.n;
  $("camp-random-seed").value = form.random.seed;
}

function showLoadProblems(problems) {
  const box = $("camp-load-error");
  box.replaceChildren(...problems.map(p => el("div", {text: p, testid: "camp-load-problem"})));
  box.hidden = !problems.length;
}

/* --- starting, refusals ------------------------------------------------------- */
function running() {
  return Boolean(camp.followed && camp.followed.state === "running");
}

function updateButtons() {
  const start = $("camp-start");
  start.disabled = camp.posting || running() || camp.built.problems.length > 0;
  start.title = running() ? `campaign ${camp.followed.id} is running: one at a time`
    : camp.built.problems.length ? "fix the form first" : "";
  $("camp-stop").disabled = !running() || camp.stopping;
  $("camp-stop").textContent = camp.stopping ? "Stopping…" : "Stop";
}

async function startCampaign() {
  preview();
  const built = camp.built;
  if (built.problems.length || camp.posting || running()) return;
  clearRefusal();
  camp.posting = true;
  updateButtons();
  try {
    const status = await api("POST", "/api/campaigns", requestBody(built.spec, built.workers));
    follow(status);
    refreshCampaigns();
  } catch (err) {
    showRefusal(err);
    if (err instanceof ApiError && (err.status === 401 || err.status === 0 || err.status >= 500)) {
      reportError(err, "Campaign start");
    }
  } finally {
    camp.posting = false;
    updateButtons();
  }
}

function clearRefusal() {
  $("camp-refusal").hidden = true;
  $("camp-refusal").replaceChildren();
}

/* The dotted keys a refusal's message names ("compensator.alpha = 0.5: ..."). */
function namedKeys(message) {
  return [...String(message).matchAll(/(?:^|[\s({\[])([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z0-9_]+)*) = /g)]
    .map(m => m[1]);
}

/* A 422 beside the form with the key it names (and that key's row marked),
 * a 409 saying what is running, anything else in words. */
function showRefusal(err) {
  const box = $("camp-refusal");
  const status = err instanceof ApiError ? err.status : null;
  box.dataset.status = String(status ?? "");
  const title = status === 422 ? "The server refused the spec:"
    : status === 409 ? "Not started:" : status === 401 ? "Not started: this server needs its API token." : "Not started:";
  const list = el("ul");
  const entries = status === 422 && Array.isArray(err.detail) ? err.detail
    : [{key: null, message: err instanceof ApiError ? String(err.detail?.detail ?? err.detail ?? err.message)
                                                    : String(err.message || err)}];
  for (const entry of entries) {
    const keys = namedKeys(entry.message);
    const key = keys.length ? keys[keys.length - 1] : entry.key;
    const li = el("li", {testid: "camp-refusal-entry"});
    if (key) li.append(el("strong", {cls: "key", text: key, testid: "camp-refusal-key"}), ": ");
    li.append(String(entry.message).trim());
    list.append(li);
    if (status === 422) markKey(key, entry.message);
  }
  box.replaceChildren(el("strong", {text: title}), list);
  if (status === 401) box.append(el("p", {text: 'Enter it in the "API token" box at the top right and Start again.'}));
  box.hidden = false;
}

function markKey(key, message) {
  if (!key) return;
  const rows = [...$("camp-grid").children, ...$("camp-random").children];
  const row = rows.find(r => r.children[0].value.trim() === key);
  if (row) { showRowError(row, String(message).trim()); return; }
  const set = buildSpec(readForm()).spec.set || {};
  if (key in set) showSetError(String(message).trim());
}

/* --- following a campaign ------------------------------------------------------- */
async function followRunning() {
  try {
    await listAndFollow();
  } catch (err) {
    reportError(err, "Campaigns");
  }
}

/* The list, and where the page follows none (a report being read stays on
 * the page) a running campaign followed, or else the newest one started
 * since the last list: a short campaign can start and end between two
 * lists, and its operator still wants its outcome on the card. */
async function listAndFollow() {
  const list = await api("GET", "/api/campaigns");
  renderList(list);
  if (!camp.followed) {
    const fresh = camp.listed && list.find(c => !camp.listed.has(c.id));
    const live = list.find(c => c.state === "running") || fresh;
    if (live) follow(live);
  }
  camp.listed = new Set(list.map(c => c.id));
}

function follow(status) {
  const fresh = !camp.followed || camp.followed.id !== status.id;
  camp.followed = status;
  if (fresh) {
    camp.stopping = false;
    camp.reportShown = null;
    $("camp-report").hidden = true;
  }
  renderProgress();
  loop.backoff = false;
  if (status.state === "running") wake(POLL_MS);
  else if (camp.reportShown !== status.id) loadReport(status);
}

/* The followed campaign's status, once (the loop's tick). */
async function poll() {
  const id = camp.followed.id;
  try {
    const status = await api("GET", `/api/campaigns/${encodeURIComponent(id)}`);
    if (!camp.followed || camp.followed.id !== id) return;
    const ended = status.state !== "running";
    follow(status);
    if (ended) refreshCampaigns();
  } catch (err) {
    if (camp.followed && camp.followed.id === id) loop.backoff = true;
    if (err.status === 0) reportError(err, "Campaign progress");
  }
}

function renderProgress() {
  const c = camp.followed;
  $("camp-live").dataset.campaignId = c ? c.id : "";
  $("camp-id").textContent = c ? c.id : "no campaign yet";
  const state = c ? c.state : "idle";
  $("camp-state").textContent = state;
  $("camp-state").className = `badge state-${state}`;
  const done = c ? c.done || 0 : 0, failed = c ? c.failed || 0 : 0, total = c ? c.total || 0 : 0;
  const pct = c ? Math.round(100 * (c.progress || 0)) : 0;
  $("camp-progress").setAttribute("aria-valuenow", String(pct));
  $("camp-progress").dataset.done = String(done);
  $("camp-progress").dataset.failed = String(failed);
  $("camp-progress").dataset.total = String(total);
  $("camp-progress-fill").style.width = `${pct}%`;
  $("camp-progress-fill").className = `progress-fill state-${state}`;
  $("camp-progress-text").textContent = total ? `${done} / ${total}` : c ? (state === "running" ? "planning…" : "–") : "–";
  $("camp-progress-text").classList.toggle("on-bar", pct >= 55);
  $("camp-counts").textContent = !c ? "Start a campaign, or open one from the list."
    : `${done} of ${total} samples done, ${failed} failed (aborted by an interlock or in error)`
      + (c.started_at ? ` · started ${fmtTime(c.started_at)}` : "");
  $("camp-counts").classList.toggle("has-failed", failed > 0);
  $("camp-reason").textContent = c && c.reason ? c.reason : "";
  $("camp-reason").hidden = !(c && c.reason);
  updateButtons();
}

async function stopCampaign() {
  if (!running() || camp.stopping) return;
  camp.stopping = true;
  updateButtons();
  const id = camp.followed.id;
  try {
    // answers once the samples under way have ended
    const status = await api("POST", `/api/campaigns/${encodeURIComponent(id)}/stop`);
    if (camp.followed && camp.followed.id === id) follow(status);
  } catch (err) {
    reportError(err, "Campaign stop");
  } finally {
    camp.stopping = false;
    updateButtons();
  }
}

/* --- the report --------------------------------------------------------------- */
function fileUrl(id, name) {
  return `/api/campaigns/${encodeURIComponent(id)}/files/${encodeURIComponent(name)}`;
}

async function loadReport(status) {
  const id = status.id;
  camp.reportShown = id;
  const card = $("camp-report");
  card.hidden = false;
  card.dataset.campaignId = id;
  $("camp-report-title").textContent = id;
  $("camp-report-body").replaceChildren();
  $("camp-downloads").hidden = true;
  if (status.state === "unreadable") {
    $("camp-report-status").textContent = status.reason || "this campaign's folder cannot be read";
    return;
  }
  $("camp-report-status").textContent = "writing the report…";
  let report;
  try {
    report = await api("GET", `/api/campaigns/${encodeURIComponent(id)}/report`);
  } catch (err) {
    if (camp.reportShown !== id) return;
    $("camp-report-status").textContent = status.state === "failed" && err.status === 404
      ? "No report: the campaign failed before any sample ended." : `No report: ${err.message}`;
    return;
  }
  if (camp.reportShown !== id) return;
  const figures = new Set(report.figures);
  const body = renderMarkdown(report.markdown, {
    headingShift: 1, figureUrl: name => (figures.has(name) ? fileUrl(id, name) : null)});
  $("camp-report-body").replaceChildren(body);
  $("camp-report-status").textContent = `${report.figures.length} figure${report.figures.length === 1 ? "" : "s"}`;
  for (const [link, name] of [["camp-download-results", "results.parquet"], ["camp-download-report", "report.md"]]) {
    $(link).href = fileUrl(id, name);
    $(link).setAttribute("download", `${id}-${name}`);
  }
  $("camp-downloads").hidden = false;
}

/* --- the list ----------------------------------------------------------------- */
export async function refreshCampaigns() {
  try {
    renderList(await api("GET", "/api/campaigns"));
  } catch (err) {
    reportError(err, "Campaigns");
  }
}

function presetOf(c) {
  const spec = c.spec || {};
  if (spec.grid && spec.grid.preset) return spec.grid.preset.join(", ");
  if (typeof spec.preset === "string") return spec.preset;
  if (typeof spec.spec === "string") return spec.spec;        // from an earlier server: where its spec came from
  return "–";
}

function renderList(list) {
  $("camp-list-count").textContent = String(list.length);
  $("camp-list-empty").hidden = list.length > 0;
  $("camp-list-body").replaceChildren(...list.map(c => {
    const tr = el("tr", {testid: "camp-list-row", "data-id": c.id, "data-state": c.state});
    const open = el("button", {type: "button", cls: "small", text: c.state === "running" ? "Watch" : "Report",
                               testid: "camp-open"});
    open.addEventListener("click", () => follow(c));
    tr.append(el("td", {cls: "time", text: fmtTime(c.started_at)}), el("td", {cls: "mono", text: c.id}),
              el("td", {text: presetOf(c), title: JSON.stringify(c.spec || {})}),
              el("td", {title: c.reason || ""}, el("span", {cls: `badge state-${c.state}`, text: c.state})),
              el("td", {cls: "r", text: c.total ? `${c.done} / ${c.total}` : "–"}),
              el("td", {cls: "r", text: String(c.failed ?? "–")}), el("td", {}, open));
    return tr;
  }));
}

async function refreshRehearsals() {
  let recs;
  try {
    recs = await api("GET", "/api/recordings");
  } catch {
    return;     // the recordings tab says why
  }
  const select = $("camp-rehearse");
  const current = select.value;
  const usable = recs.filter(r => r.state === "completed" || r.state === "stopped" || r.state === "aborted")
    .sort((a, b) => String(b.start_time || "").localeCompare(String(a.start_time || "")));
  select.replaceChildren(new Option("none: the preset's simulated rig", ""),
                         ...usable.map(r => new Option(`${r.preset || "custom"} · ${fmtTime(r.start_time)} · ${r.id}`, r.id)));
  select.value = usable.some(r => r.id === current) ? current : "";
  preview();
}

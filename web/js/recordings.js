/* The recordings table: every run file of the server's folder, with its
 * mode, rig and compensator, filters, the operator's notes, and the
 * actions (download, replay, report, compare, delete).  A recording still
 * being written (its run is on the rig) offers none of them yet. */
import {api, reportError, showBanner} from "./api.js";
import {$, compensatorLabel, el, fmtBytes, fmtFixed, fmtTime} from "./format.js";
import {openReport} from "./report.js";
import {app} from "./state.js";

let list = [];
let shownKey = null;
const selected = new Set();          // ids chosen for the compare view
const replaySpeeds = {};             // id -> the speed chosen in its row
let onCompare = () => {};

const FILTERS = ["mode", "rig", "compensator", "state"];

export function initRecordings(compare) {
  onCompare = compare;
  $("recordings-refresh").addEventListener("click", refreshRecordings);
  $("filter-text").addEventListener("input", render);
  for (const key of FILTERS) $(`filter-${key}`).addEventListener("change", render);
  $("compare-open").addEventListener("click", () => onCompare(list.filter(r => selected.has(r.id))));
  $("compare-clear").addEventListener("click", () => { selected.clear(); shownKey = null; render(); });
  $("notes-form").addEventListener("submit", saveNotes);
  $("notes-cancel").addEventListener("click", () => $("notes").close());
}

export async function refreshRecordings() {
  try {
    list = await api("GET", "/api/recordings");
  } catch (err) {
    reportError(err, "Recordings");
    return;
  }
  list.sort((a, b) => String(b.start_time || "").localeCompare(String(a.start_time || "")));
  for (const id of [...selected]) if (!list.some(r => r.id === id && r.state !== "running")) selected.delete(id);
  fillFilterChoices();
  render();
}

function fillFilterChoices() {
  for (const key of FILTERS) {
    const select = $(`filter-${key}`);
    const values = [...new Set(list.map(r => r[key]).filter(Boolean))].sort();
    const want = ["", ...values];
    const have = [...select.options].map(o => o.value);
    if (JSON.stringify(want) === JSON.stringify(have)) continue;
    const current = select.value;
    select.replaceChildren(new Option(`all`, ""), ...values.map(v => new Option(v, v)));
    select.value = values.includes(current) ? current : "";
  }
}

function matches(rec) {
  for (const key of FILTERS) {
    const want = $(`filter-${key}`).value;
    if (want && rec[key] !== want) return false;
  }
  const text = $("filter-text").value.trim().toLowerCase();
  if (!text) return true;
  return [rec.id, rec.preset, rec.notes, rec.excitation, rec.reason].some(v => v && String(v).toLowerCase().includes(text));
}

function render() {
  const canReplay = Boolean(app.health && app.health.viewer);
  const shown = list.filter(matches);
  // redraw only on a change, so a periodic refresh never resets a select or
  // moves a button from under the pointer
  const key = JSON.stringify([shown, canReplay, app.freshRecording, [...selected]]);
  if (key !== shownKey) {
    shownKey = key;
    $("recordings-body").replaceChildren(...shown.map(rec => row(rec, canReplay)));
  }
  $("recordings-empty").hidden = list.length > 0;
  $("recordings-filtered").hidden = !(list.length > 0 && shown.length === 0);
  $("recordings-count").textContent = shown.length === list.length ? `${list.length}` : `${shown.length} of ${list.length}`;
  $("compare-open").disabled = selected.size < 2;
  $("compare-open").textContent = `Compare selected (${selected.size})`;
  $("compare-clear").hidden = selected.size === 0;
}

function cell(text, cls = "", title = "") {
  return el("td", {cls, text, title});
}

function row(rec, canReplay) {
  const m = rec.metrics || {};
  const writing = rec.state === "running";
  const why = writing ? "its run is still writing it: wait until the run ends" : "";
  const tr = el("tr", {testid: "recording-row", "data-id": rec.id, "data-state": rec.state});
  if (rec.id === app.freshRecording) tr.classList.add("fresh");

  const pick = el("input", {type: "checkbox", testid: "compare-select", "aria-label": `compare ${rec.id}`});
  pick.checked = selected.has(rec.id);
  pick.disabled = writing || rec.state === "unreadable";
  pick.title = writing ? why : "overlay this recording in the compare view";
  pick.addEventListener("change", () => {
    if (pick.checked) selected.add(rec.id); else selected.delete(rec.id);
    render();
  });
  const badge = el("span", {cls: `badge state-${rec.state}`, text: rec.state, testid: "recording-state"});
  // a damaged or cut file: what it lost (recovered_note); otherwise why the run ended
  const lost = rec.state === "damaged" || rec.state === "incomplete" ? rec.recovered_note : null;
  const state = el("td", {title: lost || rec.reason || rec.error || ""}, badge);
  const notes = el("td", {cls: "notes-cell", testid: "recording-notes", title: rec.notes || ""},
                   rec.notes ? el("span", {cls: "note-text", text: rec.notes}) : "");
  tr.append(el("td", {}, pick), cell(fmtTime(rec.start_time), "time", rec.id), cell(rec.preset || "custom"),
            cell(rec.mode || "–", "", "", ), cell(rec.rig || "–"), cell(compensatorLabel(rec)), state,
            cell(fmtFixed(rec.duration_s, 2), "r"), cell(fmtFixed(m.nrms_pct, 2), "r"), cell(fmtFixed(m.delay_ms, 1), "r"),
            cell(m.tau_hat != null ? fmtFixed(m.tau_hat * 1e3, 2) : "–", "r"), cell(fmtFixed(m.k_hat, 4), "r"), notes);
  tr.children[3].dataset.testid = "recording-mode";
  tr.children[5].dataset.testid = "recording-compensator";
  tr.children[7].dataset.testid = "recording-duration";

  const download = el("a", {cls: "btn small", text: "Download", testid: "download"});
  if (writing) {
    download.classList.add("disabled");
    download.setAttribute("aria-disabled", "true");
    download.title = why;
  } else {
    download.href = `/api/recordings/${encodeURIComponent(rec.id)}/mcap`;
    download.setAttribute("download", `${rec.id}.mcap`);
    download.title = `${rec.id}.mcap (${fmtBytes(rec.size_bytes)}): opens in the mcap tools, Foxglove and Rerun`;
  }
  const speed = el("select", {cls: "small", testid: "replay-speed", "aria-label": "replay speed"});
  for (const [value, text] of [["1", "1×"], ["10", "10×"], ["max", "max"]]) speed.append(new Option(text, value));
  speed.value = replaySpeeds[rec.id] || "1";
  speed.addEventListener("change", () => { replaySpeeds[rec.id] = speed.value; });
  const replay = button("Replay", "replay", () => replayRecording(rec, speed.value, replay));
  replay.disabled = speed.disabled = !canReplay || writing;
  replay.title = writing ? why : canReplay ? "stream this recording into the Rerun viewer"
    : `no Rerun viewer on this server (started with --no-viewer): replay from a shell with eadc replay ${rec.id}.mcap`;
  const report = button("Report", "report-open", () => openReport(rec));
  report.disabled = rec.state === "unreadable" || writing;
  report.title = writing ? why : "";
  const note = button("Notes", "notes-open", () => openNotes(rec));
  note.disabled = rec.state === "unreadable";
  const del = button("Delete", "delete", () => deleteRecording(rec), "small danger-outline");
  del.disabled = writing;
  del.title = writing ? why : "delete the file and its notes";
  tr.append(el("td", {cls: "row-actions"}, download, speed, replay, report, note, del));
  return tr;
}

function button(text, testid, onClick, cls = "small") {
  const b = el("button", {type: "button", cls, text, testid});
  b.addEventListener("click", onClick);
  return b;
}

async function replayRecording(rec, speedValue, button) {
  const body = speedValue === "max" ? {fastest: true} : {speed: Number(speedValue)};
  button.disabled = true;
  try {
    await api("POST", `/api/recordings/${encodeURIComponent(rec.id)}/replay`, body);
    showBanner(`Replaying ${rec.preset || rec.id} at ${body.fastest ? "full speed" : body.speed + "×"} into the `
      + "Rerun viewer as a new recording (open it with the Rerun viewer link at the top).", "info");
  } catch (err) {
    reportError(err, `Replay of ${rec.id}`);
  } finally {
    button.disabled = false;
  }
}

async function deleteRecording(rec) {
  const ok = window.confirm(`Delete the recording ${rec.id} (${rec.preset || "custom"}, ${fmtTime(rec.start_time)})?\n`
    + "The MCAP file and its notes are removed from the server; this cannot be undone.");
  if (!ok) return;
  try {
    await api("DELETE", `/api/recordings/${encodeURIComponent(rec.id)}`);
    selected.delete(rec.id);
  } catch (err) {
    reportError(err, `Delete of ${rec.id}`);
  }
  refreshRecordings();
}

/* --- notes ------------------------------------------------------------------ */
async function openNotes(rec) {
  const dialog = $("notes");
  dialog.dataset.id = rec.id;
  $("notes-title").textContent = `${rec.preset || "custom"} · ${rec.id}`;
  $("notes-status").textContent = "loading…";
  $("notes-text").value = "";
  $("notes-save").disabled = true;
  dialog.showModal();
  try {
    const notes = await api("GET", `/api/recordings/${encodeURIComponent(rec.id)}/notes`);
    $("notes-text").value = notes.text;
    $("notes-status").textContent = notes.updated_at ? `last saved ${fmtTime(notes.updated_at)}` : "no notes yet";
  } catch (err) {
    $("notes-status").textContent = `${err.message} Saving replaces that file.`;
  }
  $("notes-save").disabled = false;
  $("notes-text").focus();
}

async function saveNotes(ev) {
  ev.preventDefault();
  const id = $("notes").dataset.id;
  $("notes-save").disabled = true;
  try {
    await api("POST", `/api/recordings/${encodeURIComponent(id)}/notes`, {text: $("notes-text").value});
    $("notes").close();
    refreshRecordings();
  } catch (err) {
    $("notes-status").textContent = err.message;
    reportError(err, `Notes of ${id}`);
  } finally {
    $("notes-save").disabled = false;
  }
}

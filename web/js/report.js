/* The report dialog: the engine's PNG figures of a recording, one tab each. */
import {api} from "./api.js";
import {$} from "./format.js";
import {app} from "./state.js";

const FIGURE_TITLES = {
  "estimates": "τ̂, k̂", "tracking": "d, r, y", "r-y": "r–y", "d-y": "d–y", "F-y": "F–y", "accelerations": "accelerations",
};

export async function openReport(rec) {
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


/* Numbers, times and text as the dashboard shows them. */

export const $ = id => document.getElementById(id);

export function fmtFixed(v, digits) {
  return v === null || v === undefined || !Number.isFinite(Number(v)) ? "–" : Number(v).toFixed(digits);
}

export function fmtSigned(v, digits) {
  const s = fmtFixed(v, digits);
  return Number(v) > 0 ? `+${s}` : s.replace("-", "−");
}

export function fmtInt(v) {
  return v === null || v === undefined ? "–" : Number(v).toLocaleString("en-US");
}

export function fmtNum(v) {
  if (typeof v !== "number") return String(v);
  return Math.abs(v) >= 1e5 || (v !== 0 && Math.abs(v) < 1e-3) ? v.toExponential() : String(v);
}

/* A value with about three significant digits, no exponent for lab magnitudes. */
export function fmtSig(v) {
  if (v === null || v === undefined || !Number.isFinite(Number(v))) return "–";
  const a = Math.abs(v);
  if (a === 0) return "0";
  if (a >= 100) return v.toFixed(0);
  if (a >= 10) return v.toFixed(1);
  if (a >= 1) return v.toFixed(2);
  return Number(v.toPrecision(3)).toString();
}

export function fmtArray(v) {
  if (Array.isArray(v)) return `[${v.map(x => fmtNum(Number(x.toPrecision(6)))).join(", ")}]`;
  if (typeof v === "number") return fmtNum(Number(v.toPrecision(6)));
  return v === null ? "none" : JSON.stringify(v);
}

/* Seconds as "0.50 s" or "12 ms" for short durations. */
export function fmtDuration(s) {
  if (!Number.isFinite(s)) return "–";
  return s < 0.1 ? `${fmtSig(s * 1e3)} ms` : `${s.toFixed(s < 10 ? 2 : 1)} s`;
}

/* Microseconds as "850 µs" or "26.1 ms". */
export function fmtMicros(us) {
  if (us === null || us === undefined || !Number.isFinite(us)) return "–";
  return us >= 1000 ? `${fmtSig(us / 1e3)} ms` : `${fmtSig(us)} µs`;
}

export function fmtTime(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return iso;
  const p = n => String(n).padStart(2, "0");
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
}

/* A recording's compensator, with EADC's alpha (eq. 19) or its exact inverse and feedback. */
export function compensatorLabel(rec) {
  if (rec.compensator === "eadc" && rec.inverse === "exact") return rec.feedback === "pi" ? "eadc exact + PI" : "eadc exact";
  const label = rec.compensator === "eadc" && rec.alpha != null ? `eadc α ${rec.alpha}` : rec.compensator || "–";
  return rec.compensator === "eadc" && rec.feedback === "pi" ? `${label} + PI` : label;
}

export function fmtBytes(n) {
  if (!Number.isFinite(n)) return "?";
  return n >= 1e6 ? `${(n / 1e6).toFixed(1)} MB` : `${Math.max(1, Math.round(n / 1e3))} kB`;
}

export function escapeHtml(s) {
  return String(s).replace(/[&<>"']/g, c => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}[c]));
}

/* An element with a class, text and attributes (data-testid as testid). */
export function el(tag, {cls, text, title, testid, ...attrs} = {}, ...children) {
  const node = document.createElement(tag);
  if (cls) node.className = cls;
  if (text !== undefined) node.textContent = text;
  if (title) node.title = title;
  if (testid) node.dataset.testid = testid;
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  node.append(...children);
  return node;
}

/* ok / warn / alarm of a value against its limit: warn from 80 % of it. */
export const WARN_FRACTION = 0.8;

export function levelOf(fraction) {
  if (!Number.isFinite(fraction)) return "none";
  return fraction >= 1 ? "alarm" : fraction >= WARN_FRACTION ? "warn" : "ok";
}

/* The live stream of a run (WebSocket /api/runs/{id}/stream?peaks=true)
 * and what the page keeps of it: the whole run at display resolution.
 *
 * The server's tap holds the whole run in windows of ``every`` steps (it
 * merges pairs of windows on long runs); each message brings the newest
 * windows: their first row, and with peaks=true each window's min and max
 * and the maxima of what the interlocks check (|r|, |y|, |F|, the rig's
 * tracking error |r_{k-1} - y_k| and the command rate).  ``Samples`` keeps
 * every window in plot-ready columns (ms, mm, kN), halving itself past
 * ``MAX_POINTS`` so a long run stays light.
 *
 * A run with two actuators (status.actuators = 2) streams actuator 2's
 * columns and peaks too (``_2``), and the DOFs X and theta asked and
 * imposed with their errors imposed minus asked (X_error, theta_error):
 * ``new Samples(2)`` keeps those as well (mm, mrad), and per window the
 * largest |error| of each DOF from its min and max. */

export const STREAM_RATE = 20;     // messages per second
const MAX_POINTS = 40000;

const PLOTTED = {
  t: ["t", 1], tau_hat_ms: ["tau_hat", 1e3], tau_true_ms: ["tau_true", 1e3], k_hat: ["k_hat", 1],
  k_true: ["k_true", 1], d_mm: ["d", 1e3], r_mm: ["r", 1e3], y_mm: ["y", 1e3], F_kN: ["F", 1e-3],
  target_mm: ["target", 1e3],   // an OpenSees run's target (null in any other)
};
export const PEAKS = ["abs_r", "abs_y", "abs_F", "abs_error", "rate"];
// two actuators: actuator 2's and the DOFs' columns, and actuator 2's interlock peaks
const PLOTTED_2 = {
  tau_hat_2_ms: ["tau_hat_2", 1e3], k_hat_2: ["k_hat_2", 1], d_2_mm: ["d_2", 1e3], r_2_mm: ["r_2", 1e3],
  y_2_mm: ["y_2", 1e3], F_2_kN: ["F_2", 1e-3],
  X_target_mm: ["X_target", 1e3], X_mm: ["X", 1e3], X_error_mm: ["X_error", 1e3],
  theta_target_mrad: ["theta_target", 1e3], theta_mrad: ["theta", 1e3], theta_error_mrad: ["theta_error", 1e3],
};
export const PEAKS_2 = PEAKS.map(name => `${name}_2`);
// the DOFs' synchronisation: a window's largest |imposed - asked|, the larger of |min| and |max|
export const SYNC_PEAKS = {abs_X_error: "X_error", abs_theta_error: "theta_error"};

export class Samples {
  /* ``actuators``: the run's (status.actuators, 1 where absent). */
  constructor(actuators = 1) {
    this.actuators = actuators;
    const two = actuators > 1;
    this.plotted = two ? {...PLOTTED, ...PLOTTED_2} : PLOTTED;
    this.peakNames = two ? [...PEAKS, ...PEAKS_2, ...Object.keys(SYNC_PEAKS)] : PEAKS;
    this.columns = Object.fromEntries([...Object.keys(this.plotted), "error_mm", ...(two ? ["error_2_mm"] : [])]
      .map(k => [k, []]));
    this.peaks = Object.fromEntries([...this.peakNames, "stability_margin"].map(k => [k, []]));
    this.runPeak = Object.fromEntries(this.peakNames.map(k => [k, 0]));
    this.runMinMargin = Infinity;
    this.every = 1;
    this.dt = null;
    this.lost = 0;
  }

  get length() { return this.columns.t.length; }

  /* One ``samples`` message. */
  push(msg) {
    const n = Array.isArray(msg.t) ? msg.t.length : 0;
    const c = this.columns;
    for (const [key, [name, scale]] of Object.entries(this.plotted)) {
      const src = msg[name];
      for (let i = 0; i < n; i++) c[key].push(src && src[i] != null ? src[i] * scale : null);
    }
    const error = (key, yName, dName) => {
      for (let i = 0; i < n; i++) {
        const y = msg[yName] && msg[yName][i], d = msg[dName] && msg[dName][i];
        c[key].push(y != null && d != null ? (y - d) * 1e3 : null);
      }
    };
    error("error_mm", "y", "d");
    if (this.actuators > 1) error("error_2_mm", "y_2", "d_2");
    const peak = {...(msg.peak || {})};
    for (const [name, signal] of Object.entries(SYNC_PEAKS)) {
      if (!(name in this.runPeak)) continue;   // a one-actuator run: none
      const lo = (msg.min || {})[signal] || [], hi = (msg.max || {})[signal] || [];
      peak[name] = Array.from({length: n}, (_, i) => lo[i] == null || hi[i] == null ? null
        : Math.max(Math.abs(lo[i]), Math.abs(hi[i])));
    }
    for (const name of this.peakNames) {
      const src = peak[name] || [];
      for (let i = 0; i < n; i++) {
        const v = src[i] == null ? null : src[i];
        this.peaks[name].push(v);
        if (v != null && v > this.runPeak[name]) this.runPeak[name] = v;
      }
    }
    const margin = (msg.min || {}).stability_margin;
    for (let i = 0; i < n; i++) {
      const v = margin && margin[i] != null ? margin[i] : null;
      this.peaks.stability_margin.push(v);
      if (v != null && v < this.runMinMargin) this.runMinMargin = v;
    }
    this.every = msg.every || this.every;
    this.dt = msg.dt || this.dt;
    this.lost += msg.lost || 0;
    if (this.length > MAX_POINTS) this.halve();
  }

  /* Every other window: the run stays whole at half the resolution (the
   * peaks of the dropped windows are kept in their neighbours). */
  halve() {
    const keep = (a) => a.filter((_, i) => i % 2 === 0);
    for (const k of Object.keys(this.columns)) this.columns[k] = keep(this.columns[k]);
    for (const k of Object.keys(this.peaks)) {
      const a = this.peaks[k], out = [];
      const pick = k === "stability_margin" ? Math.min : Math.max;
      for (let i = 0; i < a.length; i += 2) {
        const pair = [a[i], a[i + 1]].filter(v => v != null);
        out.push(pair.length ? pick(...pair) : null);
      }
      this.peaks[k] = out;
    }
  }

  /* The largest (``stability_margin``: smallest) value of a peak column
   * over the last ``seconds`` of simulated time. */
  recent(name, seconds) {
    const t = this.columns.t, a = this.peaks[name];
    if (!t.length || !a) return null;
    const from = t[t.length - 1] - seconds;
    const margin = name === "stability_margin";
    let best = null;
    for (let i = t.length - 1; i >= 0 && t[i] >= from; i--) {
      const v = a[i];
      if (v != null && (best === null || (margin ? v < best : v > best))) best = v;
    }
    return best;
  }

  /* The root mean square of a column's samples over the last ``seconds``
   * of simulated time (of the samples: the windows' first rows). */
  rms(key, seconds) {
    const t = this.columns.t, a = this.columns[key];
    if (!t.length || !a) return null;
    const from = t[t.length - 1] - seconds;
    let sum = 0, n = 0;
    for (let i = t.length - 1; i >= 0 && t[i] >= from; i--) {
      if (a[i] != null) { sum += a[i] * a[i]; n++; }
    }
    return n ? Math.sqrt(sum / n) : null;
  }

  lastFinite(key) {
    const a = this.columns[key];
    for (let i = a.length - 1; i >= 0; i--) if (a[i] != null && Number.isFinite(a[i])) return a[i];
    return null;
  }
}

/* Open the stream of ``runId``; the handlers get each message; ``onClose(got)``
 * whether any message came. */
export function openStream(runId, {onSamples, onStatus, onError, onClose}) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const url = `${proto}//${location.host}/api/runs/${encodeURIComponent(runId)}/stream?rate=${STREAM_RATE}&peaks=true`;
  const ws = new WebSocket(url);
  let got = false;
  ws.onmessage = ev => {
    got = true;
    const msg = JSON.parse(ev.data);
    if (msg.type === "samples") onSamples(msg);
    else if (msg.type === "status") onStatus(msg);
    else if (msg.type === "error") onError(msg.message);
  };
  ws.onclose = () => onClose(ws, got);
  return ws;
}

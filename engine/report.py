"""PNG figures of a recorded run, like the paper's.

* ``estimates`` -- tau_hat and k_hat against time with the true values (Figs. 3-4, 8, 12-13, 16, 21, 25);
* ``tracking`` -- d, r and y against time, and the tracking error y - d (Figs. 5-7, 22, 26);
* ``r-y`` and ``d-y`` -- the controller's and the compensation's diagrams (Figs. 14-17, 23, 27);
* ``F-y`` -- the specimen's force-displacement loop (Fig. 18), for runs with a specimen;
* ``accelerations`` -- ground and base acceleration (Figs. 20, 24), for runs with a substructure;
* ``actuators`` and ``dofs`` -- a run with two actuators (``rig.kind = marths``): each actuator's
  target and stroke with their errors, and the specimen's X and theta asked for and imposed, titled
  with the benchmark's J2, inter-actuator delay and J5 (docs/marths.md).

A run that ended early (stopped, aborted, failed, a cut file) still gets
every figure: its title says where and why the run ended, and what cannot
be shown (no tracking metrics before ``metrics_start``, nothing to draw
where no step was recorded) is said in the figure instead of failing.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .recording import Recording, load_every, summary
from .rigs import reports_force

FIGURES = ("estimates", "tracking", "r-y", "d-y", "F-y", "accelerations", "actuators", "dofs")
_MAX_POINTS = 20_000


def figures_for(config: dict, substructure: bool) -> tuple[str, ...]:
    """The figures that mean something for a run of this config: F-y where
    the rig measures a specimen force, the accelerations where a
    substructure turns a ground motion into d."""
    names = ["estimates", "tracking", "r-y", "d-y"]
    if reports_force(config.get("rig") or {}):
        names.append("F-y")
    if substructure:
        names.append("accelerations")
    if actuators_of(config) > 1:
        names += ["actuators", "dofs"]
    return tuple(names)


def actuators_of(config: dict) -> int:
    """The actuators of a run of this config (its rig kind's ``ACTUATORS``)."""
    from .config import RigConfig

    model = RigConfig.KINDS.get((config.get("rig") or {}).get("kind", RigConfig.DEFAULT_KIND))
    return model.ACTUATORS if model is not None else 1


def available(rec: Recording) -> tuple[str, ...]:
    """``figures_for`` a loaded recording."""
    return figures_for(rec.config, "a_abs" in rec.signals)


def _thin(*arrays):
    step = max(1, len(arrays[0]) // _MAX_POINTS)
    return [a[::step] for a in arrays]


def load_for_figures(path: str | Path) -> Recording:
    """The recording at ``path`` with the steps its figures draw (what
    ``_thin`` would keep of them all): a figure of a run of any length takes
    one chunk's memory and fewer than 2 _MAX_POINTS steps."""
    every = max(1, summary(path, verify=False)["n_steps"] // _MAX_POINTS)
    rec = load_every(path, every)
    if rec.damage:
        _break_at_gaps(rec, every)
    return rec


def _break_at_gaps(rec: Recording, every: int) -> None:
    """A NaN row where a damaged file lost steps, so no line is drawn across them."""
    t, dt = rec.signals.get("t"), (rec.config or {}).get("dt")
    if t is None or not dt or len(t) < 2:
        return
    gaps = np.flatnonzero(np.diff(t) > 1.5 * every * dt) + 1
    rec.signals = {name: np.insert(x, gaps, np.nan) for name, x in rec.signals.items()}


def _test_steps(rec: Recording) -> int:
    """Steps of the test itself (without a safe state's)."""
    m = rec.metrics or {}
    return int(m.get("test_steps", m.get("steps", rec.n_steps)) or 0)


def _ended(rec: Recording) -> str | None:
    """Where and why a run that did not complete ended, in a few words."""
    if rec.state == "completed":
        return None
    cfg = rec.config or {}
    dt, duration = cfg.get("dt"), cfg.get("duration")
    planned = f" of {int(round(duration / dt))}" if dt and duration else ""
    reason = f": {rec.reason}" if rec.reason else ""
    if len(reason) > 90:
        reason = reason[:87] + "..."
    return f"{rec.state} at step {_test_steps(rec)}{planned}{reason}"


def _damaged(rec: Recording) -> str | None:
    """Which steps a damaged file lost, in a few words (None: intact)."""
    if not rec.damage:
        return None
    d = rec.damage[0]
    lost = (f"steps {d['first_step']}-{d['resumed_at'] - 1}" if d["resumed_at"] is not None
            else f"steps from {d['first_step']} on")
    more = f" and {len(rec.damage) - 1} more stretches" if len(rec.damage) > 1 else ""
    return f"DAMAGED FILE: {lost}{more} lost, not drawn"


def _title(rec: Recording, what: str) -> str:
    title = f"{rec.info.get('preset') or 'custom'} - {what}  ({rec.run_id})"
    lines = [line for line in (_ended(rec), _damaged(rec)) if line]
    return "\n".join([title, *lines])


def _nothing(fig, rec: Recording, what: str) -> None:
    """A figure that says why there is nothing to draw."""
    ax = fig.subplots()
    ax.set_axis_off()
    ax.text(0.5, 0.5, f"nothing to draw: {what}", ha="center", va="center", wrap=True)
    ax.set_title(_title(rec, "no data"))


def _tracking_metrics(rec: Recording) -> str:
    """': NRMS 1.23 %, delay 0.45 ms', or why there are none."""
    m, cfg = rec.metrics or {}, rec.config or {}
    dt, start = cfg.get("dt") or 0.0, cfg.get("metrics_start") or 0.0
    n = _test_steps(rec)
    if m.get("nrms_pct") is None or n * dt <= start:
        return f": no tracking metrics: the run ended at step {n} ({n * dt:.3g} s), before metrics_start = {start:g} s"
    out = f": NRMS {m['nrms_pct']:.2f} %"
    delay = m.get("delay_ms")
    return out + (f", delay {delay:.2f} ms" if delay is not None else ", delay not measured")


def _estimates(fig, rec):
    s = rec.signals
    t, tau_hat, k_hat = _thin(s["t"], s["tau_hat"], s["k_hat"])
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(t, tau_hat * 1e3, label="tau_hat")
    ax2.plot(t, k_hat, label="k_hat")
    if "tau_true" in s and np.any(np.isfinite(s["tau_true"])):
        _, tau_true, k_true = _thin(s["t"], s["tau_true"], s["k_true"])
        ax1.plot(t, tau_true * 1e3, "k--", label="true")
        ax2.plot(t, k_true, "k--", label="true")
    ax1.set_ylabel("time constant tau (ms)")
    ax2.set_ylabel("amplitude gain k")
    ax2.set_xlabel("time (s)")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")
    ax1.set_title(_title(rec, "EKF estimates"))


def _tracking(fig, rec):
    s = rec.signals
    t, d, r, y = _thin(s["t"], s["d"], s["r"], s["y"])
    ax1, ax2 = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ax1.plot(t, d * 1e3, label="d desired")
    ax1.plot(t, r * 1e3, label="r command", alpha=0.7)
    ax1.plot(t, y * 1e3, "--", label="y measured")
    ax1.set_ylabel("displacement (mm)")
    ax1.legend(loc="best")
    ax2.plot(t, (y - d) * 1e3, color="tab:red")
    ax2.set_ylabel("y - d (mm)")
    ax2.set_xlabel("time (s)")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    ax1.set_title(_title(rec, "tracking" + _tracking_metrics(rec)))


def _xy(title, x_name, x_label, y_name, y_label, scale_x=1e3, scale_y=1e3):
    def draw(fig, rec):
        s = rec.signals
        x, y = _thin(s[x_name], s[y_name])
        finite = np.abs(np.concatenate([x, y]))
        finite = finite[np.isfinite(finite)]
        if len(finite) == 0:
            _nothing(fig, rec, f"no finite {x_name} and {y_name} were recorded")
            return
        ax = fig.subplots()
        ax.plot(x * scale_x, y * scale_y, lw=0.8)
        if x_name != "F" and y_name != "F":
            lim = finite.max() * max(scale_x, scale_y)
            ax.plot([-lim, lim], [-lim, lim], "k:", lw=0.8, label="slope 1")
            ax.set_aspect("equal", adjustable="datalim")
            ax.legend(loc="best")
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.grid(True, alpha=0.3)
        ax.set_title(_title(rec, f"diagram ({title})"))
    return draw


def _peak(rec: Recording, metric: str, a: np.ndarray) -> str:
    """The run's peak from its metrics (every step); else of the steps drawn."""
    value = (rec.metrics or {}).get(metric)
    if value is None:
        finite = np.abs(a[np.isfinite(a)])
        value = finite.max() if len(finite) else None
    return f"{value:.2f} m/s^2" if value is not None else "none recorded"


def _accelerations(fig, rec):
    s = rec.signals
    t, xg, a = _thin(s["t"], s["xg_dd"], s["a_abs"])
    ax = fig.subplots()
    ax.plot(t, xg, label=f"ground (peak {_peak(rec, 'pga', s['xg_dd'])})", alpha=0.8)
    ax.plot(t, a, label=f"base (peak {_peak(rec, 'peak_base_acceleration', s['a_abs'])})", alpha=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("absolute acceleration (m/s^2)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(_title(rec, "ground and base acceleration"))


def _criteria(rec: Recording, *names: str) -> str:
    """': J2_1 7.39 %, J2_2 3.26 %, sync -2 samples', from the run's metrics
    (none for a run that did not finish them)."""
    m = rec.metrics or {}
    parts = [f"{n} {m[n]:.3g} {'samples' if n == 'sync' else '%'}" for n in names if m.get(n) is not None]
    return (": " + ", ".join(parts)) if parts else ""


def _actuators(fig, rec):
    s = rec.signals
    t, d1, y1, d2, y2 = _thin(s["t"], s["d"], s["y"], s["d_2"], s["y_2"])
    axes = fig.subplots(3, 1, sharex=True)
    for ax, d, y, i in ((axes[0], d1, y1, 1), (axes[1], d2, y2, 2)):
        ax.plot(t, d * 1e3, label=f"d{i} target")
        ax.plot(t, y * 1e3, "--", label=f"y{i} measured")
        ax.set_ylabel(f"actuator {i} (mm)")
        ax.legend(loc="best")
    axes[2].plot(t, (y1 - d1) * 1e3, label="actuator 1")
    axes[2].plot(t, (y2 - d2) * 1e3, label="actuator 2", alpha=0.8)
    axes[2].set_ylabel("y - d (mm)")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(loc="best")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].set_title(_title(rec, "both actuators" + _criteria(rec, "J2_1", "J2_2", "sync")))


def _dofs(fig, rec):
    s = rec.signals
    t, xa, x, ta, th = _thin(s["t"], s["X_target"], s["X"], s["theta_target"], s["theta"])
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(t, xa * 1e3, label="X asked for")
    ax1.plot(t, x * 1e3, "--", label="X imposed")
    ax1.set_ylabel("X (mm)")
    ax2.plot(t, ta * 1e3, label="theta asked for")
    ax2.plot(t, th * 1e3, "--", label="theta imposed")
    ax2.set_ylabel("theta (mrad)")
    ax2.set_xlabel("time (s)")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")
    ax1.set_title(_title(rec, "the specimen's DOFs" + _criteria(rec, "J5_X", "J5_theta")))


_DRAW = {
    "estimates": _estimates,
    "tracking": _tracking,
    "r-y": _xy("r-y", "r", "r command (mm)", "y", "y measured (mm)"),
    "d-y": _xy("d-y", "d", "d desired (mm)", "y", "y measured (mm)"),
    "F-y": _xy("F-y", "y", "y displacement (mm)", "F", "F force (kN)", 1e3, 1e-3),
    "accelerations": _accelerations,
    "actuators": _actuators,
    "dofs": _dofs,
}


def draw(rec: Recording, name: str):
    """One figure of a loaded recording (a matplotlib ``Figure``)."""
    if name not in FIGURES:
        raise KeyError(f"unknown figure {name!r}: allowed {', '.join(FIGURES)}")
    if name not in available(rec):
        raise KeyError(f"figure {name!r} does not apply to run {rec.run_id}: it has {', '.join(available(rec))}")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 6) if name in ("estimates", "tracking", "actuators", "dofs") else (6.5, 6), dpi=100,
                 layout="constrained")
    if rec.n_steps == 0:
        _nothing(fig, rec, "the run recorded no step")
    else:
        _DRAW[name](fig, rec)
    return fig


def render(rec: Recording, name: str) -> bytes:
    """One figure of a loaded recording as PNG bytes."""
    fig = draw(rec, name)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def render_figure(path: str | Path, name: str) -> bytes:
    """One figure of the recording at ``path`` as PNG bytes."""
    return render(load_for_figures(path), name)


def write_report(path: str | Path, out: str | Path | None = None) -> list[Path]:
    """Write every figure that applies to ``<out>/<run-id>-<figure>.png``;
    ``out`` defaults to the recording's folder.  Returns the paths."""
    rec = load_for_figures(path)
    out_dir = Path(out) if out else Path(path).parent
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name in available(rec):
        target = out_dir / f"{rec.run_id}-{name}.png"
        target.write_bytes(render(rec, name))
        written.append(target)
    return written

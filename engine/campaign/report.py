"""The report of a campaign folder: J2 heat maps, the stable region, the
recommended setting, as PNG figures (matplotlib, Agg) and ``report.md``.

J2 is the NRMS tracking error ``nrms_pct`` (100 rms(y - d) / rms(d)).  A
point is one combination of the grid / random values; its samples differ in
their seed.  A sample has *diverged* when

* it did not complete (aborted by an interlock, or failed), or
* tau_hat or k_hat ended at its guard floor (``estimator.tau_floor`` /
  ``k_floor`` of its config): the EKF ran off and was held there, or
* its J2 is not finite or exceeds 3 times the median J2 of its point.

Where the rig knows its true first-order lag (simulated rigs), the report
also maps the error of the final estimates, 100 |tau_hat - tau_true| /
tau_true and the same for k: the EKF's convergence that the paper ties to
Q and R.  The stable region is the set of points where no sample diverged.  The
recommended setting is the point with the best (lowest) median J2 among
those that never aborted, with the spread of J2 over its seeds.
"""
from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np

from .store import ResultsError, read_results

REPORT_FILE = "report.md"
MAX_PANELS = 12
FLOOR_TOLERANCE = 1e-9  # relative: an estimate this close to its floor sits on it
OUTLIER_FACTOR = 3.0


def _label(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return "[" + ", ".join(f"{v:.3g}" for v in value) + "]"
    return str(value)


def _sort_key(value):
    return (0, value, "") if isinstance(value, (int, float)) and not isinstance(value, bool) else (1, 0, json.dumps(value))


def diverged(row: dict, point_median: float) -> str | None:
    """Why a sample diverged (module docstring), or None."""
    if row["state"] != "completed":
        return row["state"]
    est = json.loads(row["config"])["estimator"] if row.get("config") else {}
    for name, floor in (("tau_hat", est.get("tau_floor")), ("k_hat", est.get("k_floor"))):
        v = row.get(name)
        if v is not None and floor is not None and v <= floor * (1 + FLOOR_TOLERANCE):
            return f"{name} at its floor"
    j2 = row.get("nrms_pct")
    if j2 is None or not math.isfinite(j2):
        return "J2 not finite"
    if math.isfinite(point_median) and j2 > OUTLIER_FACTOR * point_median:
        return f"J2 above {OUTLIER_FACTOR:g}x its point's median"
    return None


def summarise(rows: list[dict], keys: list[str]) -> list[dict]:
    """One entry per point: its values, the J2 / J1 statistics over its
    seeds, how many samples diverged or aborted."""
    groups: dict[str, list[dict]] = {}
    for row in rows:
        groups.setdefault(json.dumps([row.get(k) for k in keys]), []).append(row)
    points = []
    for ident, members in groups.items():
        j2 = np.array([r["nrms_pct"] for r in members if r.get("nrms_pct") is not None], float)
        j2 = j2[np.isfinite(j2)]
        median = float(np.median(j2)) if j2.size else math.nan
        why = [diverged(r, median) for r in members]
        j1 = np.array([r["delay_ms"] for r in members if r.get("delay_ms") is not None], float)
        errors = {name: [100 * abs(r[name] - r[truth]) / abs(r[truth]) for r in members
                         if r.get(name) is not None and r.get(truth)]
                  for name, truth in (("tau_hat", "tau_true"), ("k_hat", "k_true"))}
        points.append({
            "values": dict(zip(keys, json.loads(ident))), "n": len(members),
            "j2_median": median, "j2_min": float(j2.min()) if j2.size else math.nan,
            "j2_max": float(j2.max()) if j2.size else math.nan,
            "j2_q25": float(np.percentile(j2, 25)) if j2.size else math.nan,
            "j2_q75": float(np.percentile(j2, 75)) if j2.size else math.nan,
            "j1_median": float(np.median(j1)) if j1.size else math.nan,
            "tau_err_median": float(np.median(errors["tau_hat"])) if errors["tau_hat"] else math.nan,
            "k_err_median": float(np.median(errors["k_hat"])) if errors["k_hat"] else math.nan,
            "aborted": sum(r["state"] != "completed" for r in members),
            "diverged": sum(w is not None for w in why),
            "why": sorted({w for w in why if w}),
        })
    return points


def recommended(points: list[dict]) -> dict | None:
    """The best median J2 among the points that never aborted."""
    ok = [p for p in points if p["aborted"] == 0 and math.isfinite(p["j2_median"])]
    return min(ok, key=lambda p: p["j2_median"]) if ok else None


HEAT_MAPS = (("j2_median", "j2", "J2 = NRMS(y - d), % (median over seeds)"),
             ("tau_err_median", "tau_error", "|tau_hat - tau_true| / tau_true, % (median over seeds)"),
             ("k_err_median", "k_error", "|k_hat - k_true| / k_true, % (median over seeds)"))


def _heat_maps(points, grid, out_dir, plt, stat="j2_median", prefix="j2",
               label="J2 = NRMS(y - d), % (median over seeds)") -> list[Path]:
    from matplotlib import patheffects
    from matplotlib.colors import LogNorm

    outline = [patheffects.withStroke(linewidth=2, foreground="white")]

    paths = []
    multi = [k for k in grid if len({json.dumps(p["values"][k]) for p in points}) > 1]
    for a, b in itertools.combinations(multi, 2):
        others = [k for k in multi if k not in (a, b)]
        panels = sorted({json.dumps([p["values"][k] for k in others]) for p in points})
        facet = len(panels) <= MAX_PANELS
        if not facet:
            panels = [json.dumps(None)]
        xs = sorted({json.dumps(p["values"][a]) for p in points}, key=lambda v: _sort_key(json.loads(v)))
        ys = sorted({json.dumps(p["values"][b]) for p in points}, key=lambda v: _sort_key(json.loads(v)))
        cols = min(3, len(panels))
        nrow = math.ceil(len(panels) / cols)
        fig, axes = plt.subplots(nrow, cols, figsize=(4.6 * cols + 1.2, 3.8 * nrow + 0.6), squeeze=False,
                                 layout="constrained")
        finite = [p[stat] for p in points if math.isfinite(p[stat]) and p[stat] > 0]
        norm = LogNorm(vmin=min(finite), vmax=max(finite)) if finite else None
        image = None
        for ax, panel in zip(axes.ravel(), panels):
            grid_j2 = np.full((len(ys), len(xs)), np.nan)
            bad = np.zeros((len(ys), len(xs)), bool)
            cells: dict[tuple[int, int], list[dict]] = {}
            for p in points:
                if facet and json.dumps([p["values"][k] for k in others]) != panel:
                    continue
                cells.setdefault((ys.index(json.dumps(p["values"][b])), xs.index(json.dumps(p["values"][a]))),
                                 []).append(p)
            for (i, j), ps in cells.items():
                grid_j2[i, j] = np.nanmedian([p[stat] for p in ps]) if any(
                    math.isfinite(p[stat]) for p in ps) else np.nan
                bad[i, j] = any(p["diverged"] for p in ps)
            image = ax.imshow(grid_j2, origin="lower", aspect="auto", cmap="viridis_r", norm=norm)
            for i, j in itertools.product(range(len(ys)), range(len(xs))):
                if np.isfinite(grid_j2[i, j]):
                    ax.text(j, i, f"{grid_j2[i, j]:.3g}", ha="center", va="center", fontsize=7,
                            color="red" if bad[i, j] else "black", fontweight="bold" if bad[i, j] else None,
                            path_effects=outline)
                if bad[i, j]:
                    ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="xx",
                                               edgecolor="red", linewidth=0))
            ax.set_xticks(range(len(xs)), [_label(json.loads(v)) for v in xs], rotation=45, fontsize=7)
            ax.set_yticks(range(len(ys)), [_label(json.loads(v)) for v in ys], fontsize=7)
            ax.set_xlabel(a)
            ax.set_ylabel(b)
            if facet and others:
                ax.set_title(", ".join(f"{k}={_label(v)}" for k, v in zip(others, json.loads(panel))), fontsize=8)
            elif others:
                ax.set_title(f"median over {', '.join(others)}", fontsize=8)
        for ax in axes.ravel()[len(panels):]:
            ax.set_axis_off()
        if image is not None:
            fig.colorbar(image, ax=axes.ravel().tolist(), label=label)
        fig.suptitle(f"{label.split(',')[0]} over {a} and {b}\n"
                     "hatched red: a sample diverged (outside the stable region)", fontsize=9)
        path = out_dir / f"{prefix}_{a}__{b}.png".replace("/", "_")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def _scatter(rows, points, keys, random_keys, grid, out_dir, plt) -> list[Path]:
    """J2 against each random key, one colour per grid combination (a few),
    and the stable region over the first two random keys."""
    paths = []
    medians = {json.dumps([p["values"][k] for k in keys]): p["j2_median"] for p in points}
    flags = np.array([diverged(r, medians.get(json.dumps([r.get(k) for k in keys]), math.nan)) is not None
                      for r in rows])
    j2 = np.array([r.get("nrms_pct") if r.get("nrms_pct") is not None else np.nan for r in rows], float)
    combos = [json.dumps([r.get(k) for k in grid]) for r in rows]
    groups = sorted(set(combos))
    if len(groups) > 8:
        groups, combos = ["all"], ["all"] * len(rows)
    combos = np.array(combos)
    top = np.nanmax(j2) if np.any(np.isfinite(j2)) else 1.0

    def name(group):
        return "all" if group == "all" else ", ".join(f"{k}={_label(v)}" for k, v in zip(grid, json.loads(group)))

    def column(key):
        return np.array([r.get(key) if r.get(key) is not None else np.nan for r in rows], float)

    def log_if_wide(ax, axis, v):
        if np.all(v[np.isfinite(v)] > 0) and np.nanmax(v) / max(np.nanmin(v), 1e-300) > 50:
            getattr(ax, f"set_{axis}scale")("log")

    for key in random_keys:
        x = column(key)
        fig, ax = plt.subplots(figsize=(7, 4.5), layout="constrained")
        for group in groups:
            sel = (combos == group) & ~flags
            ax.scatter(x[sel], j2[sel], s=8, alpha=0.6, label=name(group) if group != "all" else "stable")
        ax.scatter(x[flags], np.where(np.isfinite(j2[flags]), j2[flags], top), s=14, marker="x", color="black",
                   label="diverged (J2 not finite: at the top)")
        log_if_wide(ax, "x", x)
        ax.set_yscale("log")
        ax.set_xlabel(key)
        ax.set_ylabel("J2 = NRMS(y - d), %")
        ax.legend(fontsize=7)
        path = out_dir / f"j2_vs_{key}.png".replace("/", "_")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    if len(random_keys) >= 2:
        a, b = random_keys[:2]
        x, y = column(a), column(b)
        fig, axes = plt.subplots(1, len(groups), figsize=(4.5 * len(groups) + 1, 4.2), squeeze=False,
                                 layout="constrained", sharey=True)
        from matplotlib.colors import LogNorm

        positive = j2[np.isfinite(j2) & (j2 > 0)]
        norm = LogNorm(vmin=positive.min(), vmax=positive.max()) if positive.size else None
        sc = None
        for ax, group in zip(axes[0], groups):
            ok = (combos == group) & ~flags
            bad = (combos == group) & flags
            sc = ax.scatter(x[ok], y[ok], c=j2[ok], s=12, cmap="viridis_r", norm=norm)
            ax.scatter(x[bad], y[bad], marker="x", color="red", s=20, label="diverged")
            log_if_wide(ax, "x", x)
            log_if_wide(ax, "y", y)
            ax.set_xlabel(a)
            ax.set_title(f"{name(group)}: {int(bad.sum())} of {int(ok.sum() + bad.sum())} diverged", fontsize=8)
        axes[0][0].set_ylabel(b)
        if sc is not None:
            fig.colorbar(sc, ax=axes[0].tolist(), label="J2, %")
        fig.suptitle("stable region: dots (coloured by J2); diverged samples: red x", fontsize=9)
        path = out_dir / f"stable_{a}__{b}.png".replace("/", "_")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def _fmt(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) and math.isfinite(v) else ("-" if isinstance(v, float) else _label(v))


def _best_lines(best) -> list[str]:
    if best is None:
        return ["None: every point aborted at least once."]
    setting = ", ".join(f"`{k} = {_label(v)}`" for k, v in best["values"].items() if k != "preset")
    return [setting or "(the base config)", "",
            f"median J2 {best['j2_median']:.3g} % over {best['n']} seeds (spread {best['j2_min']:.3g} - "
            f"{best['j2_max']:.3g} %, IQR {best['j2_q25']:.3g} - {best['j2_q75']:.3g} %), median J1 "
            f"{best['j1_median']:.3g} ms; {best['diverged']} of its samples diverged."]


def _markdown(rows, points, keys, grid, best, figures, meta) -> str:
    states = {s: sum(r["state"] == s for r in rows) for s in ("completed", "aborted", "failed", "stopped")}
    stable = [p for p in points if p["diverged"] == 0]
    lines = ["# Campaign report", "",
             f"{len(rows)} samples at {len(points)} points ({', '.join(f'{n} {s}' for s, n in states.items() if n)}); "
             f"{sum(p['diverged'] for p in points)} samples diverged. Spec: `{meta.get('spec')}`, "
             f"engine {meta.get('version')}.", "",
             "J2 = NRMS(y - d) in %, J1 = delay of y behind d in ms. A sample diverged when it aborted or "
             "failed, when tau_hat or k_hat ended at its guard floor, or when its J2 exceeds 3x its point's "
             "median.", "", "## Recommended setting", "",
             "The point with the best median J2 over its seeds among the points that never aborted"
             + (" (for each preset: presets are different tests)." if "preset" in keys else "."), ""]
    if "preset" in keys:
        for preset in sorted({p["values"]["preset"] for p in points}):
            lines += [f"**{preset}**: "
                      + "\n".join(_best_lines(recommended([p for p in points if p["values"]["preset"] == preset]))), ""]
    else:
        lines += _best_lines(best)
    settings = [k for k in grid if k != "preset"]
    if settings and len(grid) < len(keys):  # random keys too: each grid setting over every draw
        lines += ["", "### Each grid setting over all its random draws and seeds", "",
                  "| " + " | ".join([*grid, "samples", "did not complete", "J2 median", "J2 90th pct"]) + " |",
                  "|" + "---|" * (len(grid) + 4)]
        groups: dict[str, list[dict]] = {}
        for r in rows:
            groups.setdefault(json.dumps([r.get(k) for k in grid]), []).append(r)
        for ident, members in sorted(groups.items()):
            j2 = np.array([r["nrms_pct"] for r in members if r["state"] == "completed"
                           and r.get("nrms_pct") is not None], float)
            lines.append("| " + " | ".join([*(_label(v) for v in json.loads(ident)), str(len(members)),
                                             str(sum(r["state"] != "completed" for r in members)),
                                             _fmt(float(np.median(j2))) if j2.size else "-",
                                             _fmt(float(np.percentile(j2, 90))) if j2.size else "-"]) + " |")
    lines += ["", "## Stable region", "",
              f"{len(stable)} of {len(points)} points had no diverged sample."]
    for key in keys:
        values = sorted({json.dumps(p["values"][key]) for p in points}, key=lambda v: _sort_key(json.loads(v)))
        if len(values) > 12:
            continue
        ok = [_label(json.loads(v)) for v in values
              if all(p["diverged"] == 0 for p in points if json.dumps(p["values"][key]) == v)]
        lines.append(f"- `{key}`: always stable at {', '.join(ok) if ok else 'no value'} "
                     f"(of {', '.join(_label(json.loads(v)) for v in values)})")
    lines += ["", "## Points, best median J2 first", "",
              "| " + " | ".join([*keys, "n", "J2 median", "J2 min-max", "J1 median", "tau_hat error %",
                                  "diverged", "why"]) + " |",
              "|" + "---|" * (len(keys) + 7)]
    for p in sorted(points, key=lambda p: (p["j2_median"] if math.isfinite(p["j2_median"]) else math.inf))[:40]:
        lines.append("| " + " | ".join([*(_label(p["values"][k]) for k in keys), str(p["n"]), _fmt(p["j2_median"]),
                                         f"{_fmt(p['j2_min'])}-{_fmt(p['j2_max'])}", _fmt(p["j1_median"]),
                                         _fmt(p["tau_err_median"]), str(p["diverged"]), "; ".join(p["why"])]) + " |")
    if len(points) > 40:
        lines.append(f"\n({len(points) - 40} more points in the results file.)")
    lines += ["", "## Figures", ""] + [f"![{f.stem}]({f.name})" for f in figures]
    return "\n".join(lines) + "\n"


def write_campaign_report(directory: str | Path) -> list[Path]:
    """Write the figures and ``report.md`` into the campaign folder.

    Returns
    -------
    list of Path
        The files written, the Markdown summary last.

    Raises
    ------
    ResultsError
        No readable results file in the folder, or no sample in it.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(directory)
    rows, meta = read_results(out_dir / "results.parquet")
    if not rows:
        raise ResultsError(f"{out_dir}/results.parquet holds no sample yet")
    keys = [k for k in meta.get("param_keys", []) if k in rows[0]]
    random_keys = [k for k in meta.get("random", []) if k in keys]
    grid = [k for k in keys if k not in random_keys]
    points = summarise(rows, keys)
    best = recommended(points)
    figures = []
    for stat, prefix, label in HEAT_MAPS:
        if any(math.isfinite(p[stat]) for p in points):
            figures += _heat_maps(points, grid, out_dir, plt, stat, prefix, label)
    figures += _scatter(rows, points, keys, random_keys, grid, out_dir, plt)
    report = out_dir / REPORT_FILE
    report.write_text(_markdown(rows, points, keys, grid, best, figures, meta))
    return [*figures, report]

"""A campaign spec (TOML) and its plan: the list of samples to run.

::

    preset = "sim3"              # or config = "base.toml" (relative to the spec)
    repeats = 2                  # seeds per point: rig.seed = its base value + 0, 1, ... (rig.kind = marths:
                                 # rig.noise_seed; its rig.seed is the plant's draw)
    keep_files = false           # true: record every sample's MCAP under DIR/runs/
    rehearse = "earlier.mcap"    # optional: run on the rig identified from this recording
    [set]                        # fixed overrides, dotted keys as in --set
    duration = 2.0
    [grid]                       # every combination of these
    "compensator.alpha" = [10.0, 20.0]
    "estimator.Q_scale" = [0.1, 1.0, 10.0]   # a tuple key times a factor, element by element
    [random]                     # n samples, seeded; uniform or log_uniform per key
    n = 50
    seed = 1
    "estimator.R" = { log_uniform = [1e-12, 1e-8] }

A point is one combination of the grid's values and one random draw (the
grid times n draws when both are given); each point runs ``repeats`` times.
``preset`` may be a grid key (the study then spans several presets).  A
tuple key (``estimator.Q``, ``estimator.P0``) takes a whole list per value
in the grid, or a factor through its ``_scale`` key (``estimator.Q_scale``,
grid or random), which multiplies every element of the value the preset and
``[set]`` give it.

Every sample's config is resolved and validated here, before anything runs:
a bad value in any sample refuses the whole campaign, naming the sample.
"""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from .. import __version__
from ..config import ConfigError, RunConfig, format_validation_error
from ..rigs import is_simulated
from ..presets import PRESETS, _merge, build_config, set_dotted
from ..toml_file import TomlFileError, read_toml

SCALE_SUFFIX = "_scale"
DISTRIBUTIONS = ("uniform", "log_uniform")
TOP_KEYS = ("preset", "config", "repeats", "keep_files", "rehearse", "set", "grid", "random")


class SpecError(ConfigError):
    """A campaign spec is wrong; the message says which key and how to fix it."""


@dataclass(frozen=True)
class Sample:
    """One run of a campaign: its key (hash of resolved config, seed and
    engine version), the grid / random values of its point, its seed and
    its resolved config (JSON-able)."""

    key: str
    point: dict
    seed: int
    config: dict


@dataclass
class CampaignSpec:
    preset: str | None = None
    config: dict = field(default_factory=dict)
    config_file: str | None = None
    repeats: int = 1
    keep_files: bool = False
    rehearse: Path | None = None
    set: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list] = field(default_factory=dict)
    random: dict[str, tuple[str, float, float]] = field(default_factory=dict)
    random_n: int = 0
    random_seed: int = 0
    source: str | None = None

    @property
    def param_keys(self) -> list[str]:
        """The keys that vary: grid keys, then random keys (one column each)."""
        return [*self.grid, *self.random]


def _flatten(table: dict, is_leaf, prefix: str = "") -> dict[str, Any]:
    """``{"rig": {"tau": x}}`` and ``{"rig.tau": x}`` alike -> ``{"rig.tau": x}``
    (TOML makes tables of unquoted dotted keys)."""
    out = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict) and not is_leaf(value):
            out.update(_flatten(value, is_leaf, f"{dotted}."))
        else:
            out[dotted] = value
    return out


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and check a spec file (relative paths in it are from its folder),
    within the limits of ``engine.toml_file``."""
    p = Path(path)
    spec = parse_spec(_read_toml(path, "campaign spec", "SPEC.toml"), p.parent)
    spec.source = str(p)
    return spec


def _read_toml(name, what: str, key: str) -> dict:
    """``engine.toml_file.read_toml``, its refusal a ``SpecError``."""
    try:
        return read_toml(name, what=what, key=key)
    except TomlFileError as exc:
        raise SpecError(str(exc)) from None


def parse_spec(tree: dict, base_dir: str | Path = ".") -> CampaignSpec:
    """A spec from its parsed TOML (or a REST body); raises ``SpecError``."""
    base_dir = Path(base_dir)
    unknown = sorted(set(tree) - set(TOP_KEYS))
    if unknown:
        raise SpecError(f"campaign spec: unknown key(s) {', '.join(unknown)}: a spec takes "
                        f"{', '.join(TOP_KEYS)} (run config keys go under [set])")
    spec = CampaignSpec()
    spec.preset = tree.get("preset")
    if spec.preset is not None and spec.preset not in PRESETS:
        raise SpecError(f"campaign spec: preset = {spec.preset!r} is unknown: allowed {', '.join(PRESETS)}")
    if "config" in tree:
        if not isinstance(tree["config"], str):
            raise SpecError(f"campaign spec: config = {str(tree['config'])[:80]}: allowed the name of a TOML file, "
                            "relative to the spec's folder (config = \"base.toml\"); put single keys under [set]")
        spec.config_file = str(base_dir / tree["config"])
        spec.config = _read_toml(spec.config_file, "config file", "the spec's config")
        spec.preset = spec.preset or spec.config.pop("preset", None)
        spec.config.pop("preset", None)
    repeats = tree.get("repeats", 1)
    if not isinstance(repeats, int) or isinstance(repeats, bool) or not 1 <= repeats <= 10_000:
        raise SpecError(f"campaign spec: repeats = {repeats!r}: allowed a whole number 1..10000 (seeds per point)")
    spec.repeats = repeats
    keep = tree.get("keep_files", False)
    if not isinstance(keep, bool):
        raise SpecError(f"campaign spec: keep_files = {keep!r}: allowed true or false")
    spec.keep_files = keep
    if "rehearse" in tree:
        spec.rehearse = base_dir / str(tree["rehearse"])
        if not spec.rehearse.is_file():
            raise SpecError(f"campaign spec: rehearse = {tree['rehearse']!r}: no such recording "
                            f"({spec.rehearse}); paths are relative to the spec's folder")
    spec.set = _flatten(_table(tree, "set"), lambda v: False)
    if "mode" in spec.set and spec.set["mode"] != "fast":
        raise SpecError(f"campaign spec: [set] mode = {spec.set['mode']!r}: campaign samples run headless "
                        "in fast mode; remove the key")
    spec.grid = _flatten(_table(tree, "grid"), lambda v: False)
    for key, values in spec.grid.items():
        if not isinstance(values, list) or not values:
            raise SpecError(f"campaign spec: [grid] {key} = {values!r}: allowed a non-empty list of values "
                            "(a tuple key takes a list of lists, or use its _scale key)")
        if key == "preset" and any(v not in PRESETS for v in values):
            raise SpecError(f"campaign spec: [grid] preset = {values!r}: allowed presets {', '.join(PRESETS)}")
    spec.random = _parse_random(_table(tree, "random"), spec)
    both = (set(spec.grid) & set(spec.random)) | (set(spec.set) & set(spec.param_keys))
    if both:
        raise SpecError(f"campaign spec: {', '.join(sorted(both))} given twice ([set], [grid], [random]): "
                        "keep each key in one place")
    return spec


_TABLE_EXAMPLES = {"set": '[set] duration = 2.0', "grid": '[grid] "compensator.alpha" = [10, 20]',
                   "random": '[random] n = 8, "rig.tau" = { uniform = [0.02, 0.03] }'}


def _table(tree: dict, name: str) -> dict:
    """The [set], [grid] or [random] table of a spec ({} where absent), or
    ``SpecError`` where it is not a table."""
    table = tree.get(name, {})
    if not isinstance(table, dict):
        raise SpecError(f"campaign spec: {name} = {str(table)[:80]}: allowed a table of dotted keys, e.g. "
                        f"{_TABLE_EXAMPLES[name]}")
    return table


def _parse_random(table: dict, spec: CampaignSpec) -> dict:
    table = dict(table)
    n, seed = table.pop("n", None), table.pop("seed", 0)
    keys = _flatten(table, lambda v: bool(set(v) & set(DISTRIBUTIONS)))
    if not keys:
        if n is not None:
            raise SpecError("campaign spec: [random] n is given but no key to draw: add e.g. "
                            '"estimator.R" = { log_uniform = [1e-12, 1e-8] }')
        return {}
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= 1_000_000:
        raise SpecError(f"campaign spec: [random] n = {n!r}: allowed a whole number 1..1000000 (samples to draw)")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise SpecError(f"campaign spec: [random] seed = {seed!r}: allowed a whole number >= 0")
    spec.random_n, spec.random_seed = n, seed
    out = {}
    for key, dist in keys.items():
        if not isinstance(dist, dict) or len(dist) != 1 or next(iter(dist)) not in DISTRIBUTIONS:
            raise SpecError(f"campaign spec: [random] {key} = {dist!r}: allowed {{ uniform = [lo, hi] }} "
                            "or { log_uniform = [lo, hi] }")
        kind, bounds = next(iter(dist.items()))
        ok = (isinstance(bounds, list) and len(bounds) == 2
              and all(isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b) for b in bounds)
              and bounds[0] < bounds[1] and (kind == "uniform" or bounds[0] > 0))
        if not ok:
            need = "0 < lo < hi" if kind == "log_uniform" else "lo < hi, finite"
            raise SpecError(f"campaign spec: [random] {key} = {{ {kind} = {bounds!r} }}: allowed [lo, hi] with {need}")
        out[key] = (kind, float(bounds[0]), float(bounds[1]))
    return out


def _draws(spec: CampaignSpec) -> list[dict]:
    """The random points, drawn one after the other (a larger n keeps the first ones)."""
    if not spec.random:
        return [{}]
    rng = np.random.default_rng(spec.random_seed)
    out = []
    for _ in range(spec.random_n):
        point = {}
        for key, (kind, lo, hi) in spec.random.items():
            u = rng.random()
            point[key] = lo + u * (hi - lo) if kind == "uniform" else math.exp(
                math.log(lo) + u * (math.log(hi) - math.log(lo)))
        out.append(point)
    return out


def _get(cfg: RunConfig, dotted: str):
    node = cfg
    for part in dotted.split("."):
        node = getattr(node, part, None)
    return node


def sample_key(config: dict, seed: int, version: str | None = None) -> str:
    """Hash of a resolved config, its seed and the engine version (this
    one's unless ``version`` names the one a recording was made with)."""
    text = json.dumps({"config": config, "seed": seed, "version": version or __version__}, sort_keys=True,
                      separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _resolve(spec: CampaignSpec, point: dict, base: dict) -> RunConfig:
    """The config of one point: the preset, then ``base`` (its layers: the
    spec's config, [set], the rehearsed rig), then the point's own values as
    a layer over them, so an axis that changes a kind (``compensator.kind``)
    drops the base's fields of the kind it replaces (``engine.presets``)."""
    preset = point.get("preset", spec.preset)
    layer: dict = {}
    scales = {}
    for key, value in point.items():
        if key == "preset":
            continue
        if key.endswith(SCALE_SUFFIX):
            scales[key[:-len(SCALE_SUFFIX)]] = value
        else:
            set_dotted(layer, key, value)
    cfg = build_config(preset, [*base, layer])
    for key, factor in scales.items():
        value = _get(cfg, key)
        if not isinstance(value, (tuple, list)) or not isinstance(factor, (int, float)):
            raise SpecError(f"campaign spec: {key}{SCALE_SUFFIX} = {factor!r}: a _scale key takes numbers and "
                            f"applies to a tuple key (estimator.Q, estimator.P0); {key} is {value!r}")
        set_dotted(layer, key, [v * factor for v in value])
    return build_config(preset, [*base, layer]) if scales else cfg


def sample_count(spec: CampaignSpec) -> int:
    """How many samples ``plan`` makes: grid combinations x random draws x
    repeats, counted without making any (a bound is checked on it first)."""
    n = spec.repeats * max(1, spec.random_n if spec.random else 1)
    for values in spec.grid.values():
        n *= len(values)
    return n


def longest_duration(spec: CampaignSpec) -> float:
    """The longest ``duration`` a sample of ``spec`` can have, s, from the
    spec alone (its grid or random range, ``[set]``, the base config, each
    preset's own): with ``sample_count`` a bound on the simulated time a
    campaign costs, known before anything is planned."""
    if "duration" in spec.random:
        return spec.random["duration"][2]
    if "duration" in spec.grid:
        values = spec.grid["duration"]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            raise SpecError(f"campaign spec: [grid] duration = {values!r}: allowed numbers (simulated seconds)")
        return float(max(values))
    base = copy.deepcopy(spec.config)
    for key, value in spec.set.items():
        set_dotted(base, key, value)
    longest = 0.0
    for preset in spec.grid.get("preset", [spec.preset]):
        tree = _merge(copy.deepcopy(PRESETS[preset]) if preset in PRESETS else {}, base)
        value = tree.get("duration", RunConfig.model_fields["duration"].default)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            longest = max(longest, float(value))
        # else: not a number, which planning refuses with the key's own message
    return longest


def plan(spec: CampaignSpec, identified=None) -> list[Sample]:
    """Every sample of the campaign (``iter_plan``), as a list."""
    return list(iter_plan(spec, identified))


def iter_plan(spec: CampaignSpec, identified=None):
    """Every sample of the campaign, configs resolved and validated, one at
    a time: a caller that sends each to a worker holds none of them.

    Parameters
    ----------
    spec : CampaignSpec
    identified : engine.identify.Identified, optional
        The rig identified from ``spec.rehearse``: every sample runs on it.

    Yields
    ------
    Sample
        In a fixed order: the same spec plans the same samples.

    Raises
    ------
    SpecError
        A sample whose config is invalid, or one on a network rig.
    """
    settings: dict = {}
    for key, value in spec.set.items():
        set_dotted(settings, key, value)
    base = [copy.deepcopy(spec.config), settings]   # layers, in order (engine.presets.apply_layer)
    if identified is not None:
        base.append({"rig": identified.rig_overrides()})
    draws = _draws(spec)   # seeded: the same points for every grid combination
    for values in itertools.product(*spec.grid.values()):
        combo = dict(zip(spec.grid, values))
        for draw in draws:
            point = {**combo, **draw}
            try:
                cfg = _resolve(spec, point, base)
            except ConfigError as exc:
                raise SpecError(f"campaign sample {json.dumps(point)}: {exc}") from None
            if not is_simulated(cfg.rig):
                raise SpecError(f"campaign sample {json.dumps(point) if point else '(base)'}: rig.kind = "
                                f"{cfg.rig.kind} is a network rig: campaigns are simulation only and never "
                                "move a real rig; use a simulated rig (first-order, servo-hydraulic), or "
                                "rehearse = \"RECORDING.mcap\" to run on a rig identified from a recording")
            tree = cfg.model_dump(mode="json")
            tree["mode"] = "fast"
            noise = cfg.rig.NOISE_SEED   # rig.seed; the maRTHS rig's is rig.noise_seed (its rig.seed is a plant draw)
            base_seed = tree["rig"][noise]
            if base_seed is None and spec.repeats > 1:
                raise SpecError(f"campaign sample {json.dumps(point) if point else '(base)'}: repeats = "
                                f"{spec.repeats} counts up rig.{noise}, which is none (no measurement noise): "
                                f"set rig.{noise} in [set], or repeats = 1")
            for i in range(spec.repeats):
                tree = copy.deepcopy(tree)
                tree["rig"][noise] = base_seed + i if base_seed is not None else None
                try:
                    RunConfig.model_validate(tree)
                except ValidationError as err:
                    raise SpecError(f"campaign sample {json.dumps(point)}: {format_validation_error(err)}") from None
                seed = tree["rig"][noise]
                yield Sample(key=sample_key(tree, seed), point=point, seed=seed, config=tree)

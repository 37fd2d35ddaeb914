"""The paper's scenarios as presets (DESIGN.md, "Paper scenarios").

A preset is a dictionary of overrides on the ``RunConfig`` defaults; a user's
file and ``--set key=value`` overrides go on top, and the result is validated
once, before anything moves.

Layers and kinds (``apply_layer``): the rig, compensator, excitation and
substructure sections are tagged unions on ``kind``, each kind with only
its own fields.  When a later layer changes a section's kind (``--preset
case1 --set rig.kind=benchmark``), the fields the earlier layers gave that
the new kind does not have are dropped: they belonged to the kind that was
replaced, which alone read them.  Fields given in the same layer as the
kind, or in a later one, are checked strictly: one the kind does not have
is refused by name ("rig.kp is a servo-hydraulic field; this rig is
first-order").
"""
from __future__ import annotations

import copy
import json
from typing import Any

from .config import KIND_SECTIONS, ConfigError, RunConfig, section_for_kind, validate_config

# Sect. 2.3: identification with a 20 Hz band-limited white noise as r
# (no compensation, r = d), white noise on y, the EKF started at k=0.1, tau=0.01 s.
_IDENTIFICATION = {
    "duration": 10.0, "dt": 1e-3,
    "excitation": {"kind": "noise", "rms": 0.01, "cutoff": 20.0, "seed": 1},
    "rig": {"kind": "first-order", "noise_rms": 1e-5},
    "compensator": {"kind": "none"},
    # R ten times the noise's variance (1e-5 m rms): while the input is still
    # near zero the filter then does not read the noise as a change of tau
    "estimator": {"tau0": 0.01, "k0": 0.1, "R": 1e-9, "P0": [1e-6, 1e-4, 1e-2]},
}

# Sect. 3: the isolator shear-test rig, P controller of gain Kp driving an
# elastomeric isolator (Bouc-Wen) through a servo-valve and an oil column.
_SHEAR_TEST = {
    "duration": 20.0, "dt": 1e-3,
    # faded in over 0.5 s, as an operator would: a sine started at full
    # speed is a velocity step, which the lead of eq. (19) amplifies by alpha
    "excitation": {"kind": "sine", "amplitude": 0.10, "frequency": 0.5, "ramp": 0.5},
    "rig": {"kind": "servo-hydraulic", "specimen": "bouc-wen", "noise_rms": 2e-6, "kp": 400.0},
    "compensator": {"kind": "eadc", "alpha": 10.0},
    # A controlled actuator has k close to 1: a tight prior on k (and tau)
    # keeps the EKF from reading the valve's and oil column's first
    # milliseconds (which a first-order model sees as dead time) as a
    # collapse of k, which would make the compensator command a jump to the
    # stroke at the start.
    "estimator": {"tau0": 0.01, "k0": 1.0, "P0": [1e-6, 1e-4, 1e-4]},
}

# Sect. 4: RTHS of a base-isolated building, central difference at dt = 0.1 ms,
# 10 s of ground motion (the embedded synthetic stand-in for Friuli 1976).
_RTHS = {
    "duration": 10.0, "dt": 1e-4,
    "excitation": {"kind": "ground-motion", "file": None, "seed": 1976},
    "substructure": {"kind": "base-isolated", "isolated_period": 1.0, "fixed_base_period": 0.4,
                     "damping_ratio": 0.02, "isolator_stiffness": 800e3},
    "rig": {"kind": "servo-hydraulic", "specimen": "bouc-wen", "noise_rms": 2e-6, "kp": 800.0},
    "compensator": {"kind": "eadc", "alpha": 10.0},
    "estimator": {"tau0": 0.01, "k0": 1.0, "P0": [1e-6, 1e-4, 1e-4]},
}


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


PRESETS: dict[str, dict[str, Any]] = {
    "sim1": _merge(_IDENTIFICATION, {"rig": {"tau": 0.02, "k": 0.2}}),
    "sim2": _merge(_IDENTIFICATION, {"rig": {"tau": 0.04, "k": 0.15}}),
    "sim3": {
        "duration": 10.0, "dt": 1e-3,
        "excitation": {"kind": "sine", "amplitude": 0.05, "frequency": 2.0, "ramp": 0.5},
        "rig": {"kind": "first-order", "tau": 0.025, "k": 0.97, "noise_rms": 1e-5},
        "compensator": {"kind": "eadc", "alpha": 10.0},
        "estimator": {"tau0": 0.01, "k0": 1.0, "R": 1e-10},
    },
    # sim3's test on the RTHS benchmark plant (Silva et al. 2020): a plant
    # the first-order model (1) only approximates (servo-valve, oil column,
    # a 67 Hz lightly damped mode), with sim3's estimator settings as they are
    "benchmark": {
        "duration": 10.0, "dt": 1e-3,
        "excitation": {"kind": "sine", "amplitude": 0.05, "frequency": 2.0, "ramp": 0.5},
        "rig": {"kind": "benchmark", "noise_rms": 1e-5},
        "compensator": {"kind": "eadc", "alpha": 10.0},
        "estimator": {"tau0": 0.01, "k0": 1.0, "R": 1e-10},
    },
    "test-a": _SHEAR_TEST,
    "test-b": _merge(_SHEAR_TEST, {"rig": {"kp": 800.0}}),
    "test-c": _merge(_SHEAR_TEST, {"excitation": {"amplitude": 0.05, "frequency": 1.0}, "rig": {"kp": 800.0}}),
    "case1": _RTHS,
    "case2": _merge(_RTHS, {"substructure": {"isolated_period": 2.0}}),
    # the multi-axial benchmark (docs/marths.md): two actuators, the coupled
    # EADC, at the benchmark's dt; the embedded synthetic record at 0.12 g
    # (about its 0.4 x El Centro) and 5 s of decay after it.  A PEER record:
    # --set excitation.file=I-ELC180.AT2 --set excitation.pga=0.125
    "marths": {
        "duration": 15.0, "dt": 1 / 1024,
        "excitation": {"kind": "ground-motion", "file": None, "seed": 1, "pga": 0.12},
        "substructure": {"kind": "marths"},
        "rig": {"kind": "marths"},
        "compensator": {"kind": "coupled", "alpha": 10.0},
        # R the strokes' noise variance (the Band-Limited White Noise's 1.5e-7 mm^2 s at dt)
        "estimator": {"tau0": 0.01, "k0": 1.0, "R": 1.536e-10, "P0": [1e-6, 1e-4, 1e-2]},
    },
}
# the benchmark's own tests: its three records, embedded, at its intensity
# 0.4 (main_vmaRTHS.m: EQ_intensity), each run to its last sample (S1_Input_Data.m: tend)
_MARTHS_RECORDS = {"elcentro": ("el-centro", 41.18), "kobe": ("kobe", 50.94), "morgan": ("morgan-hill", 39.97)}
for _name, (_record, _tend) in _MARTHS_RECORDS.items():
    PRESETS[f"marths-{_name}"] = _merge(PRESETS["marths"], {
        "duration": _tend, "excitation": {"record": _record, "scale": 0.4, "pga": None}})

DESCRIPTIONS = {
    "sim1": "EKF identification: 20 Hz band-limited noise, plant k=0.2, tau=0.02 s",
    "sim2": "EKF identification: 20 Hz band-limited noise, plant k=0.15, tau=0.04 s",
    "sim3": "EADC tracking: sine 0.05 m at 2 Hz, plant k=0.97, tau=0.025 s",
    "benchmark": "EADC tracking on the RTHS benchmark plant: sine 0.05 m at 2 Hz, sim3's settings",
    "test-a": "isolator shear test: sine 0.10 m at 0.5 Hz, servo-hydraulic rig, Kp=400",
    "test-b": "isolator shear test: as test-a with Kp=800",
    "test-c": "isolator shear test: sine 0.05 m at 1 Hz, Kp=800",
    "case1": "RTHS base-isolated building, isolated period 1 s, dt=0.1 ms, 10 s ground motion",
    "case2": "RTHS base-isolated building, isolated period 2 s, dt=0.1 ms, 10 s ground motion",
    "marths": "multi-axial benchmark: 2 actuators on a frame, coupled EADC, 29-DOF substructure, synthetic record",
    "marths-elcentro": "multi-axial benchmark on its El Centro record x 0.4 (41.2 s)",
    "marths-kobe": "multi-axial benchmark on its Kobe record x 0.4 (50.9 s)",
    "marths-morgan": "multi-axial benchmark on its Morgan Hill record x 0.4 (40.0 s)",
}


def parse_value(text: str) -> Any:
    """A ``--set`` value: JSON where it parses (numbers, true/false, null,
    lists), a bare word otherwise (so ``compensator.kind=none`` is the word
    "none"; ``excitation.pga=null`` unsets a value)."""
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError):  # nested too deeply for JSON: a word, refused by its key
        return text


def set_dotted(tree: dict, dotted: str, value: Any) -> None:
    """Set ``tree["a"]["b"] = value`` for ``dotted = "a.b"``."""
    parts = dotted.split(".")
    node = tree
    for part in parts[:-1]:
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif not isinstance(child, dict):
            raise ConfigError(f"{dotted}: {part} is a value, not a section")
        node = child
    node[parts[-1]] = value


def apply_layer(tree: dict, layer: dict) -> dict:
    """``layer`` merged over ``tree`` (both nested dictionaries; a new tree).

    Where ``layer`` sets a section's ``kind`` to another kind than the one
    ``tree`` has (its default where it gives none), the fields of ``tree``'s
    section that the new kind does not have are dropped first: they were
    the replaced kind's.  The layer's own fields are kept, to be checked
    strictly."""
    return _merge(drop_replaced(tree, layer), layer)


def drop_replaced(tree: dict, layer: dict) -> dict:
    """``tree`` without the fields of each section whose kind ``layer``
    changes that the new kind does not have (a shallow copy where any go)."""
    out = tree
    for name, base in KIND_SECTIONS.items():
        new, old = layer.get(name), tree.get(name)
        if isinstance(new, dict) and "kind" in new and isinstance(old, dict) \
                and new["kind"] != old.get("kind", base.DEFAULT_KIND):
            out = dict(out) if out is tree else out
            out[name] = section_for_kind(base, old, new["kind"])
    return out


def build_config(preset: str | None = None, overrides: dict | list[dict] | None = None,
                 sets: list[str] | None = None) -> RunConfig:
    """Preset, then a nested ``overrides`` dictionary (a file or a REST body;
    or a list of them, each a layer over the one before), then each
    ``key=value`` string as a layer of its own; validated once (the layers'
    rule on kinds: ``apply_layer``).  Raises ``ConfigError`` with a message
    naming each bad key, its value and what is allowed."""
    if preset is not None and (not isinstance(preset, str) or preset not in PRESETS):
        raise ConfigError(f"unknown preset {preset!r}: allowed {', '.join(PRESETS)}")
    tree = copy.deepcopy(PRESETS[preset]) if preset else {}
    for layer in overrides if isinstance(overrides, list) else [overrides]:
        if layer:
            tree = apply_layer(tree, layer)
    for item in sets or []:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set {item!r}: expected dotted.key=value, e.g. compensator.alpha=50")
        key, value = key.strip(), parse_value(text.strip())
        layer: dict = {}
        set_dotted(layer, key, value)
        tree = drop_replaced(tree, layer)
        set_dotted(tree, key, value)
    if preset:
        tree["preset"] = preset
    return validate_config(tree)

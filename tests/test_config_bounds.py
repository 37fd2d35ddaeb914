"""Every number of the run config is finite, every integer bounded, every
list bounded in length: refused at validation with "key = value: what is
allowed", never accepted to fail later inside the loop."""
from __future__ import annotations

import math
import time
import types
import typing

import pytest
from pydantic import BaseModel

from engine.config import MAX_DOF, MAX_SCHEDULE, ConfigError, RunConfig
from engine.presets import PRESETS, build_config


def refused(preset: str | None = "sim3", overrides: dict | None = None, sets: list[str] | None = None) -> str:
    with pytest.raises(ConfigError) as err:
        build_config(preset, overrides, sets)
    return str(err.value)


@pytest.mark.parametrize("item, line", [
    ("max_consecutive_overruns=18446744073709551617",
     "max_consecutive_overruns = 18446744073709551617: Input should be less than or equal to 50000000; "
     "allowed: 0 <= max_consecutive_overruns <= 50000000"),
    ("estimator.R=Infinity",
     "estimator.R = inf: Input should be a finite number; allowed: 0 < estimator.R <= 1"),
    ("estimator.y0=NaN",
     "estimator.y0 = nan: Input should be a finite number; allowed: -10 <= estimator.y0 <= 10"),
    ("metrics_start=Infinity",
     "metrics_start = inf: Input should be a finite number; allowed: 0 <= metrics_start <= 3600"),
    ("estimator.P0=[1e-6, NaN, 1e-2]", "estimator.P0.1 = nan: Input should be a finite number"),
    ("rig.safety.max_F=-Infinity", "rig.safety.max_F = -inf: Input should be a finite number"),
    ("rig.seed=9223372036854775808", "rig.seed = 9223372036854775808: Input should be less than or equal to "
     "9223372036854775807"),
])
def test_non_finite_numbers_and_unbounded_integers_are_refused_naming_the_key(item, line):
    assert line in refused(sets=[item])


def float_and_int_fields(model: type[BaseModel], prefix: str = "", kinds: tuple = ()):
    """Every (dotted key, annotation, field, the kinds its sections need) of
    the config tree with a float or an int in it, lists and tuples of them
    included; a tagged union's every kind."""
    for name, info in model.model_fields.items():
        key = prefix + name
        ann = info.annotation
        union = typing.get_origin(ann) in (typing.Union, types.UnionType)
        inner = [a for a in typing.get_args(ann) if a is not type(None)] if union else [ann]
        for a in inner:
            if isinstance(a, type) and issubclass(a, BaseModel):
                kind = a.model_fields.get("kind")
                need = ((key + ".kind", kind.default),) if union and kind is not None else ()
                yield from float_and_int_fields(a, key + ".", kinds + need)
            elif typing.get_origin(a) is list and isinstance(typing.get_args(a)[0], type) and \
                    issubclass(typing.get_args(a)[0], BaseModel):
                yield from float_and_int_fields(typing.get_args(a)[0], key + ".0.", kinds)
            elif a in (float, int) or "float" in str(a):
                yield key, a, info, kinds


def test_every_float_refuses_nan_and_infinity_and_every_int_has_an_upper_bound():
    fields = list(float_and_int_fields(RunConfig))
    assert len(fields) > 50
    for key, ann, info, kinds in fields:
        if ann is int:
            upper = [b for m in info.metadata for b in (getattr(m, "le", None), getattr(m, "lt", None))
                     if b is not None]
            assert upper and max(upper) < 2**63, f"{key} has no upper bound an int64 holds"
            continue
        for bad in (math.nan, math.inf, -math.inf):
            arity = len(info.default) if isinstance(info.default, tuple) else 3
            value = [bad] + [0.0] * (arity - 1) if "tuple" in str(ann) else [[bad]] if "list" in str(ann) else bad
            if ".0." in key:   # rig.schedule.0.t, rig.actuators.0.compensator.alpha: in a list of sections
                section, name = key.split(".0.")
                overrides = _nested(section, [_nested(name, value)])
            else:
                overrides = _nested(key, value)
            for kind_key, kind in kinds:   # the field's kind, where its section has kinds
                section, _ = kind_key.rsplit(".", 1)
                overrides.setdefault(section, {})["kind"] = kind
            with pytest.raises(ConfigError, match="finite number"):
                build_config(None, overrides)


def _nested(dotted: str, value) -> dict:
    out: dict = {}
    node = out
    parts = dotted.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return out


def test_a_1500_dof_substructure_is_refused_at_once_without_quoting_it():
    n = 1500
    big = [[0.0] * n for _ in range(n)]
    t0 = time.perf_counter()
    message = refused(None, {"excitation": {"kind": "ground-motion"},
                             "substructure": {"kind": "mdof", "mass": big, "damping": big, "stiffness": big}})
    elapsed = time.perf_counter() - t0
    assert f"substructure.mass: {n} entries; allowed: at most {MAX_DOF} entries (mdof: M, kg)" in message
    assert "substructure.stiffness: 1500 entries" in message
    assert len(message) < 1000, "the matrix is quoted back"
    assert elapsed < 10.0  # loose: the whole matrix was validated (and quoted) for seconds before


def test_a_row_longer_than_the_largest_substructure_is_refused():
    row = [[1.0] * (MAX_DOF + 1)]
    message = refused(None, {"excitation": {"kind": "ground-motion"},
                             "substructure": {"kind": "mdof", "mass": row, "damping": row, "stiffness": row}})
    assert f"substructure.mass.0: {MAX_DOF + 1} entries; allowed: at most {MAX_DOF} entries" in message


def test_the_largest_substructure_allowed_is_accepted():
    n = MAX_DOF
    eye = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    cfg = build_config(None, {"excitation": {"kind": "ground-motion"}, "substructure": {
        "kind": "mdof", "mass": eye, "damping": eye, "stiffness": eye, "interface_dof": n - 1}})
    assert len(cfg.substructure.mass) == n
    assert "substructure.interface_dof = 200" in refused(None, {
        "excitation": {"kind": "ground-motion"}, "substructure": {
            "kind": "mdof", "mass": eye, "damping": eye, "stiffness": eye, "interface_dof": n}})


def test_a_schedule_is_bounded_in_length():
    step = {"t": 1.0, "tau": 0.03}
    assert len(build_config("sim3", {"rig": {"schedule": [step] * MAX_SCHEDULE}}).rig.schedule) == MAX_SCHEDULE
    message = refused("sim3", {"rig": {"schedule": [step] * (MAX_SCHEDULE + 1)}})
    assert f"rig.schedule: {MAX_SCHEDULE + 1} entries; allowed: at most {MAX_SCHEDULE} entries" in message


@pytest.mark.parametrize("preset", list(PRESETS))
def test_every_preset_is_within_the_bounds(preset):
    assert build_config(preset).preset == preset

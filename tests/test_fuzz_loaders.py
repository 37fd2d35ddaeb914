"""Fuzzing the loaders of what users write: ground-motion files (.AT2, text,
CSV) and TOML config files.  Arbitrary bytes and near-misses of the real
formats give a record, a config, or the project's own error with a message
(SignalFileError, ConfigError), never a traceback of another type.

The number of examples is bounded so the file runs in a few seconds;
hypothesis keeps the failures it finds in .hypothesis/ and replays them
first, and each crash it found once is pinned as an ``@example``."""
from __future__ import annotations

import argparse
import math
import typing

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from engine.cli import config_from_args
from engine.config import ConfigError, ExcitationConfig, RunConfig
from engine.presets import build_config
from engine.signals import GroundMotion, SignalFileError, make_excitation, read_at2, read_text

# derandomize: the same examples on every run, so CI is reproducible (a new seed is a local exploration)
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """One file per test, rewritten for every example (hypothesis does not
    mix with function-scoped fixtures)."""
    folder = tmp_path_factory.mktemp("fuzz")

    def write(name: str, data: bytes):
        path = folder / name
        path.write_bytes(data)
        return path
    return write


def check_record(gm: GroundMotion) -> None:
    """What a record that was accepted must be."""
    assert gm.npts > 0 and math.isfinite(gm.dt) and gm.dt > 0
    assert np.isfinite(gm.acc).all()


def check_refusal(exc: SignalFileError, name) -> None:
    assert str(exc).startswith(f"ground-motion file {name}") and exc.reason.strip()


# --------------------------------------------------------------------------
# token and line strategies

NORMAL_VALUE = st.floats(-5.0, 5.0, allow_nan=False).map(lambda v: f"{v:.7E}")
EXTREME_VALUE = st.sampled_from(["0", "-0", "1e308", "-1.7976931348623157e308", "5e-324", "1e-310"])
GOOD_VALUE = st.integers(0, 24).flatmap(lambda i: EXTREME_VALUE if i == 0 else NORMAL_VALUE)  # numbers
ODD_TOKEN = st.one_of(
    st.floats().map(repr),                         # nan, inf, 1e+308, 5e-324
    st.integers(-10**30, 10**30).map(str),
    st.sampled_from(["", "-", "+", ".", "e5", "1e", "1e999", "-1e999", "0x10", "1_000", "1,5", "NaN",
                     "Infinity", "\u0661\u0662", "\u00bd", "1d0", "--1", "1..2", "#", "NPTS", "\x00", "\ufeff1"]),
    st.text(max_size=6),
)
TOKEN = st.one_of(GOOD_VALUE, ODD_TOKEN)
NEWLINE = st.sampled_from(["\n", "\r\n", "\r"])


def encode(draw, text: str) -> bytes:
    data = text.encode("utf-8")
    if draw(st.integers(0, 9)) == 0:  # now and then a cut, or bytes that are not UTF-8
        data = data[:draw(st.integers(0, len(data)))] + draw(st.binary(max_size=8))
    return data


@st.composite
def at2_files(draw) -> bytes:
    """A PEER .AT2 record (valid), nearly one (odd titles, line-4 styles,
    NPTS, DT, a line missing) or a wild one (any tokens as values)."""
    mode = draw(st.sampled_from(["valid", "near", "wild"]))
    values = draw(st.lists(TOKEN if mode == "wild" else GOOD_VALUE, min_size=int(mode == "valid"), max_size=60))
    if mode != "wild" and draw(st.booleans()):  # a record of zeros, or of one tiny value
        values = [draw(st.sampled_from(["0.0", "5e-324"]))] * len(values)
    titles = ["PEER NGA STRONG MOTION DATABASE RECORD", "IMPERIAL VALLEY 5/19/40, EL CENTRO ARRAY #9, 180",
              "ACCELERATION TIME HISTORY IN UNITS OF G"]
    npts, dt = len(values), draw(st.sampled_from([".01000", "0.005", "2.0E-02"]))
    line4 = draw(st.sampled_from(["{n}    {dt}    NPTS, DT", "NPTS=  {n}, DT= {dt} SEC"]))
    cut = None
    if mode != "valid":
        titles = [draw(st.sampled_from(titles + ["VELOCITY TIME HISTORY IN UNITS OF CM/S",
                                                 "DISPLACEMENT TIME HISTORY IN UNITS OF CM", ""]))
                  for _ in range(3)]
        if draw(st.booleans()):
            npts = draw(st.one_of(st.integers(-3, 70), st.just(10**20)))
        if draw(st.booleans()):
            dt = draw(st.one_of(st.sampled_from(["1e-300", "1e300", "inf", "nan", "0", "-0.01", "1e-7", "5"]),
                                st.floats().map(repr)))
        if draw(st.booleans()):
            line4 = draw(st.sampled_from(["NPTS={n},DT={dt}", "{n} {dt}", "{dt} {n} NPTS, DT",
                                          "NPTS= {n}, DT= {dt} S,", "NPTS {n} DT {dt}"]))
        cut = draw(st.one_of(st.none(), st.integers(0, 3)))
    per_line = draw(st.integers(1, 8))
    body = ["  ".join(values[i:i + per_line]) for i in range(0, len(values), per_line)]
    lines = titles + [line4.format(n=npts, dt=dt)] + body
    if cut is not None:
        del lines[cut]
    return encode(draw, draw(NEWLINE).join(lines) + draw(st.sampled_from(["", "\n", "\n\n  \n"])))


@st.composite
def text_files(draw) -> bytes:
    """A one- or two-column text/CSV record, or nearly one: separators,
    header and comment lines, a jittered or repeated time stamp, a bad row."""
    ncol = draw(st.sampled_from([1, 2, 2, 2, 3]))
    n = draw(st.integers(0, 40))
    dt = draw(st.sampled_from([0.01, 0.005, 0.02, 0.01, 1e-300, 1e300, 0.0]))
    t0 = draw(st.floats(-100, 100))
    sep = draw(st.sampled_from([",", ";", " ", "\t", ", ", " ; ", ",,"]))
    lines = []
    if draw(st.booleans()):
        lines.append(draw(st.sampled_from(["time,acc", "t (s); a (g)", "# exported", "acc"])))
    odd = draw(st.sampled_from([None, None, "time", "value"]))   # one row with an odd stamp or value
    odd_row = draw(st.integers(-1, max(n - 1, 0)))
    level = draw(st.sampled_from([None, None, "0", "5e-324"]))  # a record of zeros, or of one tiny value
    for i in range(n):
        t = t0 + i * dt
        if i == odd_row and odd == "time":
            t += draw(st.sampled_from([0.0, 1e-9, dt / 2, -dt]))
        a = level or (draw(GOOD_VALUE) if draw(st.integers(0, 15)) else draw(ODD_TOKEN))
        if i == odd_row and odd == "value":
            a = draw(EXTREME_VALUE)
        row = {1: [a], 2: [repr(t), a], 3: [repr(t), a, "0"]}[ncol]
        line = sep.join(row)
        if draw(st.integers(0, 10)) == 0:
            line += draw(st.sampled_from(["  # note", "#", " ", sep]))
        if draw(st.integers(0, 12)) == 0:
            lines.append(draw(st.sampled_from(["", "# comment", "   "])))
        lines.append(line)
    return encode(draw, draw(NEWLINE).join(lines) + "\n")


# --------------------------------------------------------------------------
# ground-motion loaders

@FUZZ
@given(data=st.binary(max_size=2000))
def test_any_bytes_as_at2_give_a_record_or_a_signal_file_error(scratch, data):
    path = scratch("any.AT2", data)
    try:
        check_record(read_at2(path))
    except SignalFileError as exc:
        check_refusal(exc, path)


@FUZZ
@given(data=st.binary(max_size=2000), dt=st.sampled_from([None, 0.01]))
def test_any_bytes_as_text_give_a_record_or_a_signal_file_error(scratch, data, dt):
    path = scratch("any.txt", data)
    try:
        check_record(read_text(path, dt=dt))
    except SignalFileError as exc:
        check_refusal(exc, path)


AT2_HEAD = b"PEER NGA\nEL CENTRO\nACCELERATION TIME HISTORY IN UNITS OF G\nNPTS=  3, DT= .01000 SEC\n"


@FUZZ
@given(data=at2_files())
@example(data=AT2_HEAD + b"0.1 1e308 0.2\n")                     # overflowed to inf in m/s^2
def test_near_miss_at2_files_give_a_record_or_a_signal_file_error(scratch, data):
    path = scratch("near.AT2", data)
    try:
        check_record(read_at2(path))
    except SignalFileError as exc:
        check_refusal(exc, path)


@FUZZ
@given(data=text_files(), dt=st.sampled_from([None, 0.01, 0.02]), units=st.sampled_from(["g", "m/s2"]))
@example(data=b"0.0  # note\n1e308  # note\n0.0  # note\n", dt=0.01, units="g")   # overflowed to inf
def test_near_miss_text_files_give_a_record_or_a_signal_file_error(scratch, data, dt, units):
    path = scratch("near.csv", data)
    try:
        check_record(read_text(path, dt=dt, units=units))
    except SignalFileError as exc:
        check_refusal(exc, path)


@FUZZ
@given(file=st.one_of(st.tuples(at2_files(), st.just(".AT2")), st.tuples(text_files(), st.just(".txt"))),
       pga=st.sampled_from([None, 0.35]), file_dt=st.sampled_from([None, 0.01]))
@example(file=(b"0 0\n0.01 0\n0.02 0\n", ".txt"), pga=0.35, file_dt=None)         # a ValueError
@example(file=(b"0 5e-324\n0.01 0\n", ".txt"), pga=0.35, file_dt=None)           # scaled to NaN
def test_a_run_built_on_any_file_gets_finite_xg_dd_or_a_signal_file_error(scratch, file, pga, file_dt):
    data, ext = file
    path = scratch("run" + ext, data)
    cfg = ExcitationConfig(kind="ground-motion", file=str(path), pga=pga, file_dt=file_dt)
    try:
        exc = make_excitation(cfg, 0.005, 400)
    except SignalFileError as err:
        check_refusal(err, path)
        return
    assert exc.xg_dd.shape == (400,) and np.isfinite(exc.xg_dd).all()


# --------------------------------------------------------------------------
# TOML config files

def load(scratch, data: bytes) -> RunConfig:
    """The CLI's path: --config FILE.toml (its ``preset`` key included)."""
    path = scratch("run.toml", data)
    return config_from_args(argparse.Namespace(config=str(path), preset=None, set=None))


def check_config_error(exc: ConfigError) -> None:
    text = str(exc)
    assert text.strip() and "Traceback" not in text


@FUZZ
@given(data=st.binary(max_size=2000))
@example(data=b"\x80")                          # UnicodeDecodeError out of tomllib
@example(data=b"a = " + b"[" * 5000)             # RecursionError out of tomllib
def test_any_bytes_as_a_config_file_give_a_config_or_a_config_error(scratch, data):
    try:
        load(scratch, data)
    except ConfigError as exc:
        check_config_error(exc)


# a section's keys: every kind's, for the sections with kinds (tagged unions)
SECTIONS = {name: list(dict.fromkeys(key for model in (typing.get_args(RunConfig.model_fields[name].annotation)
                                                       or (RunConfig.model_fields[name].annotation,))
                                     for key in model.model_fields))
            for name in ("excitation", "substructure", "rig", "estimator", "compensator")}
TOML_VALUE = st.one_of(
    st.integers(-2**70, 2**70).map(str), st.floats().map(lambda v: {"nan": "nan", "inf": "inf", "-inf": "-inf"}
                                                        .get(repr(v), repr(v))),
    st.sampled_from(["true", "false", '"sim3"', '"none"', '"ground-motion"', '"mdof"', '""', "[]", "{}",
                     "[1, 2, 3]", "[[1.0]]", '["a"]', "[nan, 0, 0]", "1979-05-27", "'/dev/zero'", "[[[[1]]]]",
                     '"\\u0000"', "0x7fffffffffffffff", "1e999"]),
    st.text(alphabet=st.characters(codec="utf-8"), max_size=10).map(lambda s: '"' + s.replace("\\", "\\\\")
                                                                     .replace('"', '\\"') + '"'),
)


@st.composite
def toml_near_misses(draw) -> bytes:
    """A run config in TOML with real keys (some misspelt), odd values and
    a broken line now and then."""
    lines = []
    if draw(st.booleans()):
        lines.append("preset = " + draw(st.sampled_from(['"sim3"', '"case1"', '"sim9"', "3", "[1]", "{}"])))
    for key in draw(st.lists(st.sampled_from(["duration", "dt", "mode", "metrics_start", "max_consecutive_overruns",
                                              "dtt"]), max_size=3, unique=True)):
        lines.append(f"{key} = {draw(TOML_VALUE)}")
    for section in draw(st.lists(st.sampled_from(list(SECTIONS) + ["rig.safety", "rigs"]), max_size=3,
                                 unique=True)):
        lines.append(f"[{section}]")
        keys = SECTIONS.get(section.split(".")[0], ["x"]) + ["kindd"]
        for key in draw(st.lists(st.sampled_from(keys), max_size=4, unique=True)):
            lines.append(f"{key} = {draw(TOML_VALUE)}")
    if draw(st.booleans()):
        lines.append(draw(st.sampled_from(["[[rig.schedule]]\nt = 1.0\ntau = 0.03", "rig = 3", "[rig", "x = ",
                                           "= 1", "a.b.c = 1", "[excitation]\nkind = 'sine'"])))
    return encode(draw, "\n".join(lines) + "\n")


@FUZZ
@given(data=toml_near_misses())
@example(data=b"preset = [1]\n")                # TypeError: unhashable preset
def test_near_miss_config_files_give_a_config_or_a_config_error(scratch, data):
    try:
        load(scratch, data)
    except ConfigError as exc:
        check_config_error(exc)


@FUZZ
@given(preset=st.one_of(st.none(), st.sampled_from(["sim3", "case1"])),
       sets=st.lists(st.one_of(
           st.tuples(st.sampled_from(["dt", "rig.kp", "rig.safety.max_F", "estimator.P0", "rig.schedule", "x.y",
                                      "excitation", "rig.kind.x", "", "substructure.mass"]),
                     st.one_of(TOML_VALUE, st.text(max_size=12), st.just("[" * 5000)))
           .map(lambda kv: f"{kv[0]}={kv[1]}"),
           st.text(max_size=20)), max_size=4))
@example(preset=None, sets=["dt=" + "[" * 5000])   # RecursionError out of json
def test_any_set_overrides_give_a_config_or_a_config_error(preset, sets):
    try:
        build_config(preset, None, sets)
    except ConfigError as exc:
        check_config_error(exc)

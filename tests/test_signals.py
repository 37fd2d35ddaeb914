"""engine.signals: the d and xg_dd that drive a run (sine, band-limited noise,
ground motions from PEER .AT2, text files or the embedded synthetic record)."""
from __future__ import annotations

import json
import pickle
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from engine.config import ExcitationConfig
from engine.signals import (
    G,
    Excitation,
    GroundMotion,
    SignalFileError,
    band_limited_noise,
    make_excitation,
    read_at2,
    read_text,
    resample,
    scale_to_pga,
    sine,
    synthetic_accelerogram,
)

RECORDS = Path("/work/shared/data/ground-motions")
needs_records = pytest.mark.skipif(not RECORDS.is_dir(), reason="shared ground-motion records not present")


def _values_after_header(path: Path) -> np.ndarray:
    """The data of an .AT2 file parsed independently of read_at2: every
    whitespace-separated token after the 4 header lines."""
    lines = path.read_text().splitlines()
    return np.array(" ".join(lines[4:]).split(), dtype=float)


def _write_at2(path: Path, line4: str, values: list[str], per_line: int = 5) -> Path:
    rows = [" ".join(values[i:i + per_line]) for i in range(0, len(values), per_line)]
    path.write_text("\n".join(["PEER TEST RECORD", "SOMEWHERE 1/1/00", "ACCELERATION TIME HISTORY IN UNITS OF G",
                               line4, *rows]) + "\n")
    return path


# --------------------------------------------------------------------------
# PEER .AT2


@needs_records
@pytest.mark.parametrize("name, npts, style", [("I-ELC180.AT2", 4000, "NPTS, DT"),
                                               ("NIS000.AT2", 4096, "NPTS=, DT=")])
def test_both_at2_header_styles_load(name, npts, style):
    gm = read_at2(RECORDS / name)
    expected_g = _values_after_header(RECORDS / name)
    assert gm.npts == npts == expected_g.size
    assert gm.dt == pytest.approx(0.01, rel=1e-12)
    assert gm.units == "g" and gm.source == name
    assert gm.header["header_style"] == style
    np.testing.assert_allclose(gm.acc, expected_g * G, rtol=1e-12)
    assert gm.pga_g == pytest.approx(np.max(np.abs(expected_g)), rel=1e-12)
    assert gm.pga == pytest.approx(np.max(np.abs(expected_g)) * G, rel=1e-12)


def test_at2_with_an_unknown_header_style_is_refused_naming_file_and_line_4(tmp_path):
    path = _write_at2(tmp_path / "bad_header.AT2", "NPTS 10 DT 0.01", ["0.01"] * 10)
    with pytest.raises(SignalFileError) as err:
        read_at2(path)
    msg = str(err.value)
    assert "bad_header.AT2" in msg and "line 4" in msg
    assert "NPTS, DT" in msg and "NPTS=" in msg  # both accepted forms are shown
    assert err.value.line == 4


@pytest.mark.parametrize("line4", ["12    0.0050    NPTS, DT", "NPTS=   12, DT= .00500 SEC"])
def test_at2_with_fewer_values_than_npts_says_how_many_were_found(tmp_path, line4):
    path = _write_at2(tmp_path / "short.AT2", line4, ["0.01"] * 10)
    with pytest.raises(SignalFileError) as err:
        read_at2(path)
    msg = str(err.value)
    assert "short.AT2" in msg and "line 4" in msg
    assert "NPTS = 12" in msg and "10 values" in msg


def test_at2_with_more_values_than_npts_is_refused(tmp_path):
    path = _write_at2(tmp_path / "long.AT2", "NPTS=  8, DT= .01 SEC", ["0.01"] * 9)
    with pytest.raises(SignalFileError, match=r"long\.AT2: line 4: .*9 values"):
        read_at2(path)


def test_at2_bad_token_names_its_line(tmp_path):
    values = ["0.01"] * 15
    values[7] = "0.0x2"  # third row of five values -> line 4 + 2 = 6
    path = _write_at2(tmp_path / "token.AT2", "15    0.0100    NPTS, DT", values)
    with pytest.raises(SignalFileError) as err:
        read_at2(path)
    msg = str(err.value)
    assert "token.AT2" in msg and "line 6" in msg and "0.0x2" in msg
    assert err.value.line == 6


def test_at2_nan_is_not_a_value(tmp_path):
    values = ["0.01"] * 5 + ["nan"] + ["0.01"] * 4
    path = _write_at2(tmp_path / "nan.AT2", "10    0.0100    NPTS, DT", values)
    with pytest.raises(SignalFileError, match="line 6"):
        read_at2(path)


def test_at2_velocity_file_is_refused(tmp_path):
    path = tmp_path / "rec.VT2"
    path.write_text("PEER NGA\nX\nVELOCITY TIME HISTORY IN UNITS OF CM/SEC\n2    0.0100    NPTS, DT\n1 2\n")
    with pytest.raises(SignalFileError, match="velocity"):
        read_at2(path)


def test_at2_truncated_header_is_refused(tmp_path):
    path = tmp_path / "stub.AT2"
    path.write_text("PEER NGA\nX\n")
    with pytest.raises(SignalFileError, match=r"stub\.AT2: line 3"):
        read_at2(path)


@pytest.mark.parametrize("dt", ["1e-300", "5.0"])
def test_at2_with_a_dt_no_record_has_is_refused(tmp_path, dt):
    path = _write_at2(tmp_path / "odd_dt.AT2", f"NPTS= 3, DT= {dt} SEC", ["0.01"] * 3)
    with pytest.raises(SignalFileError, match=rf"line 4: DT = {float(dt):g} s is outside 1e-06-1 s"):
        read_at2(path)


def test_text_with_a_time_column_in_milliseconds_is_refused(tmp_path):
    path = tmp_path / "ms.csv"
    path.write_text("".join(f"{10 * i},{0.01 * i}\n" for i in range(5)))
    with pytest.raises(SignalFileError, match=r"line 2: the time column's step = 10 s is outside .*time unit"):
        read_text(path)


@pytest.mark.parametrize("big", ["1e308", "-1.7e308"])
def test_an_acceleration_that_overflows_in_m_per_s2_is_refused_naming_its_line(tmp_path, big):
    at2 = _write_at2(tmp_path / "big.AT2", "NPTS= 2, DT= .01 SEC", ["0.1", big], per_line=1)
    with pytest.raises(SignalFileError, match=rf"line 6: {big} g is too large to be an acceleration"):
        read_at2(at2)
    text = tmp_path / "big.txt"
    text.write_text(f"0.1\n{big}\n")
    with pytest.raises(SignalFileError, match=re.escape(f"line 2: {float(big):g} g is too large to be")):
        read_text(text, dt=0.01)
    assert read_text(text, dt=0.01, units="m/s2").pga == abs(float(big))  # in m/s^2 it is a (silly) number


@pytest.mark.parametrize("reader", [read_at2, read_text])
def test_missing_file_is_a_signal_file_error_naming_it(tmp_path, reader):
    with pytest.raises(SignalFileError, match="nowhere.AT2.*not found"):
        reader(tmp_path / "nowhere.AT2")


@pytest.mark.parametrize("reader", [read_at2, read_text])
def test_folder_instead_of_file_is_refused(tmp_path, reader):
    with pytest.raises(SignalFileError, match=str(tmp_path)):
        reader(tmp_path)


def test_signal_file_error_is_a_value_error_and_survives_pickling():
    err = SignalFileError("x.AT2", "something", line=7)
    assert isinstance(err, ValueError)
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == str(err) and back.line == 7 and back.path == "x.AT2"


# --------------------------------------------------------------------------
# Text files


def test_one_column_text_with_dt(tmp_path):
    path = tmp_path / "one.txt"
    path.write_text("# my record\n0.0\n0.1\n-0.2\n  0.05  \n\n")
    gm = read_text(path, dt=0.02)
    assert gm.dt == 0.02 and gm.npts == 4 and gm.units == "g"
    np.testing.assert_allclose(gm.acc, np.array([0.0, 0.1, -0.2, 0.05]) * G)
    assert gm.header["comments"] == ["my record"]


def test_one_column_text_without_dt_says_to_set_file_dt(tmp_path):
    path = tmp_path / "one.txt"
    path.write_text("0.0\n0.1\n")
    with pytest.raises(SignalFileError, match="excitation.file_dt") as err:
        read_text(path)
    assert "one.txt" in str(err.value)


@pytest.mark.parametrize("sep", [",", ";", " ", "\t", ", "])
def test_two_column_text_with_header_and_comments(tmp_path, sep):
    t = np.arange(6) * 0.005
    a = np.array([0.0, 0.3, -0.1, 0.2, -0.4, 0.0])
    lines = ["# exported by the lab", "time" + sep + "acc"] + [f"{ti:.3f}{sep}{ai}" for ti, ai in zip(t, a)]
    path = tmp_path / "two.csv"
    path.write_text("\n".join(lines) + "\n")
    gm = read_text(path, units="m/s2")
    assert gm.dt == pytest.approx(0.005, rel=1e-12)
    np.testing.assert_allclose(gm.acc, a)  # m/s2: no conversion
    assert gm.header["header_line"] == "time" + sep + "acc"
    assert gm.header["t0"] == 0.0


def test_two_column_text_may_start_after_zero_and_may_agree_with_file_dt(tmp_path):
    path = tmp_path / "late.txt"
    path.write_text("0.01 0.1\n0.02 0.2\n0.03 0.3\n")
    gm = read_text(path, dt=0.01)
    assert gm.dt == pytest.approx(0.01) and gm.header["t0"] == pytest.approx(0.01)
    with pytest.raises(SignalFileError, match="file_dt"):
        read_text(path, dt=0.02)


def test_non_uniform_time_column_names_the_first_offending_line(tmp_path):
    path = tmp_path / "jitter.csv"
    path.write_text("t,a\n0.00,0\n0.01,1\n0.02,2\n0.0301,3\n0.04,4\n0.05,5\n")
    with pytest.raises(SignalFileError) as err:
        read_text(path)
    msg = str(err.value)
    assert "jitter.csv" in msg and "line 5" in msg and "uniform" in msg


def test_one_late_time_stamp_deep_in_a_long_file_is_found(tmp_path):
    t = np.arange(1000) * 0.005
    t[600] += 0.002
    path = tmp_path / "long.txt"
    path.write_text("# comment\n" + "".join(f"{ti:.4f} {0.01 * i}\n" for i, ti in enumerate(t)))
    with pytest.raises(SignalFileError, match=r"long\.txt: line 602: .*not uniformly spaced"):
        read_text(path)


def test_decreasing_time_column_is_refused(tmp_path):
    path = tmp_path / "back.csv"
    path.write_text("0.0,0\n0.01,1\n0.0,2\n0.03,3\n")
    with pytest.raises(SignalFileError, match="line 3"):
        read_text(path)


def test_text_bad_line_after_data_names_it(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("t a\n0 0\n0.1 1\n0.2 oops\n")
    with pytest.raises(SignalFileError, match=r"bad\.txt: line 4"):
        read_text(path)


def test_text_with_three_columns_is_refused(tmp_path):
    path = tmp_path / "three.txt"
    path.write_text("0 1 2\n")
    with pytest.raises(SignalFileError, match=r"line 1: found 3 columns"):
        read_text(path)


def test_text_with_ragged_rows_is_refused(tmp_path):
    path = tmp_path / "ragged.txt"
    path.write_text("0 1\n0.1 2\n0.3\n")
    with pytest.raises(SignalFileError, match="line 3"):
        read_text(path)


@pytest.mark.parametrize("content", ["", "\n\n", "# only a comment\n", "time,acc\n"])
def test_empty_text_file_is_refused_naming_it(tmp_path, content):
    path = tmp_path / "empty.csv"
    path.write_text(content)
    with pytest.raises(SignalFileError, match="empty.csv.*no data"):
        read_text(path, dt=0.01)


# --------------------------------------------------------------------------
# Resampling and scaling


@needs_records
def test_resampling_to_0_1_ms_keeps_the_samples_and_interpolates_linearly():
    gm = read_at2(RECORDS / "I-ELC180.AT2")
    per = 100  # 0.01 s / 1e-4 s
    n = 5000
    xg_dd = resample(gm, 1e-4, n)
    assert xg_dd.shape == (n,)
    # at the record's own instants: the record's samples, exactly
    np.testing.assert_array_equal(xg_dd[::per], gm.acc[: n // per])
    # between them: on the straight line through the neighbours
    i = np.arange(n // per - 1)
    for j, w in [(50, 0.5), (25, 0.25), (73, 0.73)]:
        expected = (1 - w) * gm.acc[i] + w * gm.acc[i + 1]
        np.testing.assert_allclose(xg_dd[i * per + j], expected, rtol=1e-9, atol=1e-12)


def test_resampling_is_zero_after_the_record_ends():
    gm = GroundMotion(acc=np.array([1.0, 2.0, 3.0]), dt=0.01, source="test")
    xg_dd = resample(gm, 0.005, 10)
    np.testing.assert_allclose(xg_dd, [1.0, 1.5, 2.0, 2.5, 3.0, 0, 0, 0, 0, 0])


@needs_records
def test_pga_scaling_reaches_the_target():
    gm = read_at2(RECORDS / "NIS000.AT2")
    scaled = scale_to_pga(gm, 0.35)
    assert scaled.pga_g == pytest.approx(0.35, rel=1e-12)
    np.testing.assert_allclose(scaled.acc, gm.acc * (0.35 / gm.pga_g), rtol=1e-12)
    cfg = ExcitationConfig(kind="ground-motion", file=str(RECORDS / "NIS000.AT2"), pga=0.35)
    exc = make_excitation(cfg, 1e-4, 400_000)  # the whole 40.95 s record at 0.1 ms
    assert np.max(np.abs(exc.xg_dd)) == pytest.approx(0.35 * G, rel=1e-12)
    assert exc.info["pga_g"] == pytest.approx(0.35) and exc.info["pga_g_recorded"] == pytest.approx(gm.pga_g)
    assert "scaled to PGA 0.35 g" in exc.description and "NIS000.AT2" in exc.description


def test_scaling_a_silent_record_is_refused():
    with pytest.raises(ValueError, match="zero"):
        scale_to_pga(GroundMotion(acc=np.zeros(4), dt=0.01, source="flat"), 0.3)


# --------------------------------------------------------------------------
# The synthetic accelerogram


def _ground_displacement(gm: GroundMotion) -> tuple[np.ndarray, np.ndarray]:
    v = cumulative_trapezoid(gm.acc, dx=gm.dt, initial=0.0)
    return v, cumulative_trapezoid(v, dx=gm.dt, initial=0.0)


def test_synthetic_accelerogram_is_deterministic_per_seed_and_differs_across_seeds():
    a = synthetic_accelerogram(1976)
    b = synthetic_accelerogram(1976)
    c = synthetic_accelerogram(1977)
    np.testing.assert_array_equal(a.acc, b.acc)
    assert not np.allclose(a.acc, c.acc)
    assert np.corrcoef(a.acc, c.acc)[0, 1] < 0.5


@pytest.mark.parametrize("seed", [1, 7, 1976])
def test_synthetic_accelerogram_is_a_10_s_record_of_pga_0_35_g_rich_in_1_to_6_hz(seed):
    gm = synthetic_accelerogram(seed)
    assert gm.duration == pytest.approx(10.0) and gm.dt == 0.005
    assert gm.pga_g == pytest.approx(0.35, rel=1e-12)
    # energy = squared Fourier amplitude (Parseval), zero-padded for resolution
    spectrum = np.abs(np.fft.rfft(gm.acc, 8 * gm.npts)) ** 2
    f = np.fft.rfftfreq(8 * gm.npts, gm.dt)
    in_band = spectrum[(f >= 1.0) & (f <= 6.0)].sum() / spectrum.sum()
    assert in_band > 0.5
    # envelope: quiet start, strong phase, decay to rest
    assert abs(gm.acc[0]) < 1e-12 and abs(gm.acc[-1]) < 1e-12
    strong = np.abs(gm.acc[(gm.time > 1.5) & (gm.time < 5.0)]).max()
    late = np.abs(gm.acc[gm.time > 9.0]).max()
    assert late < 0.2 * strong


@pytest.mark.parametrize("seed", [1, 7, 1976])
def test_synthetic_ground_displacement_does_not_drift(seed):
    gm = synthetic_accelerogram(seed)
    v, u = _ground_displacement(gm)
    assert np.ptp(u) < 0.5
    assert abs(v[-1]) < 1e-3 * np.max(np.abs(v))  # ends at rest
    assert abs(u[-1]) < 1e-3 * np.ptp(u)


def test_synthetic_accelerogram_takes_duration_dt_and_pga():
    gm = synthetic_accelerogram(3, duration=5.0, dt=0.01, pga_g=0.2)
    assert gm.npts == 501 and gm.pga_g == pytest.approx(0.2)


# --------------------------------------------------------------------------
# Displacement laws: band-limited noise and sine


def test_band_limited_noise_has_the_requested_rms_and_little_power_above_twice_the_cutoff():
    dt, n, cutoff = 1e-3, 20_000, 20.0
    d = band_limited_noise(0.01, cutoff, dt, n, seed=1)
    assert d.shape == (n,)
    assert np.sqrt(np.mean(d ** 2)) == pytest.approx(0.01, rel=1e-12)
    power = np.abs(np.fft.rfft(d)) ** 2
    f = np.fft.rfftfreq(n, dt)
    assert power[f > 2 * cutoff].sum() < 0.01 * power.sum()
    # and it is not just a narrow band: a fair share of the power lies in 2-20 Hz
    assert power[(f > 2) & (f < cutoff)].sum() > 0.5 * power.sum()


def test_band_limited_noise_is_reproducible_per_seed():
    a = band_limited_noise(0.02, 10.0, 1e-3, 3000, seed=5)
    b = band_limited_noise(0.02, 10.0, 1e-3, 3000, seed=5)
    c = band_limited_noise(0.02, 10.0, 1e-3, 3000, seed=6)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_band_limited_noise_cutoff_above_nyquist_is_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        band_limited_noise(0.01, 600.0, 1e-3, 100, seed=1)


def test_sine_matches_the_formula():
    dt, n, amplitude, frequency = 1e-3, 1234, 0.05, 2.0
    d = sine(amplitude, frequency, dt, n)
    k = np.arange(n)
    np.testing.assert_allclose(d, amplitude * np.sin(2 * np.pi * frequency * k * dt), rtol=0, atol=1e-15)
    assert d[0] == 0.0
    assert d[125] == pytest.approx(amplitude)  # quarter period at 2 Hz is 0.125 s


# --------------------------------------------------------------------------
# The factory


def test_sine_excitation_gives_d_over_n_steps_plus_one_samples():
    exc = make_excitation(ExcitationConfig(kind="sine", amplitude=0.1, frequency=0.5), 1e-3, 2000)
    assert isinstance(exc, Excitation) and exc.xg_dd is None
    assert exc.d.shape == (2001,)
    np.testing.assert_allclose(exc.d, sine(0.1, 0.5, 1e-3, 2001))
    assert "sine" in exc.description
    json.dumps(exc.info)


def test_noise_excitation_is_seeded_by_the_config():
    cfg = ExcitationConfig(kind="noise", rms=0.01, cutoff=20.0, seed=3)
    exc = make_excitation(cfg, 1e-3, 1000)
    assert exc.xg_dd is None and exc.d.shape == (1001,)
    np.testing.assert_array_equal(exc.d, band_limited_noise(0.01, 20.0, 1e-3, 1001, seed=3))
    assert exc.info["seed"] == 3 and "20 Hz" in exc.description
    json.dumps(exc.info)


def test_default_ground_motion_is_the_synthetic_record_resampled_to_dt():
    cfg = ExcitationConfig(kind="ground-motion", seed=1976)
    exc = make_excitation(cfg, 1e-4, 100_000)
    assert exc.d is None and exc.xg_dd.shape == (100_000,)
    gm = synthetic_accelerogram(1976)
    np.testing.assert_array_equal(exc.xg_dd[::50], gm.acc[:-1])  # 0.005 s / 1e-4 s = 50
    assert exc.info["source"] == "synthetic" and exc.info["seed"] == 1976
    assert exc.info["pga_g"] == pytest.approx(0.35) and not exc.info["truncated"]
    assert "synthetic" in exc.description
    json.dumps(exc.info)


def test_ground_motion_from_a_text_file_uses_file_dt_and_units(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("acc\n0\n1\n2\n1\n0\n")
    cfg = ExcitationConfig(kind="ground-motion", file=str(path), file_dt=0.01, units="m/s2")
    exc = make_excitation(cfg, 0.005, 12)
    np.testing.assert_allclose(exc.xg_dd, [0, 0.5, 1, 1.5, 2, 1.5, 1, 0.5, 0, 0, 0, 0])
    assert exc.info["format"] == "text" and exc.info["original_dt"] == 0.01
    assert any("xg_dd = 0 after" in note for note in exc.info["notes"])
    json.dumps(exc.info)


@needs_records
def test_ground_motion_longer_than_the_run_says_so():
    cfg = ExcitationConfig(kind="ground-motion", file=str(RECORDS / "I-ELC180.AT2"))
    exc = make_excitation(cfg, 1e-3, 10_000)
    assert exc.info["truncated"] and "first 10 s used" in exc.description
    assert exc.info["npts"] == 4000 and exc.info["original_dt"] == 0.01
    assert exc.info["scale_factor"] == 1.0
    json.dumps(exc.info)


def test_ground_motion_file_errors_reach_the_caller(tmp_path):
    cfg = ExcitationConfig(kind="ground-motion", file=str(tmp_path / "missing.AT2"))
    with pytest.raises(SignalFileError, match="missing.AT2"):
        make_excitation(cfg, 1e-3, 100)
    path = tmp_path / "one.txt"
    path.write_text("0\n1\n")
    with pytest.raises(SignalFileError, match="file_dt"):
        make_excitation(ExcitationConfig(kind="ground-motion", file=str(path)), 1e-3, 100)


def test_frequency_above_nyquist_of_the_run_is_refused_naming_the_key():
    with pytest.raises(ValueError, match="excitation.frequency"):
        make_excitation(ExcitationConfig(kind="sine", frequency=60.0), 0.01, 100)
    with pytest.raises(ValueError, match="excitation.cutoff"):
        make_excitation(ExcitationConfig(kind="noise", cutoff=60.0), 0.01, 100)


def test_noise_starts_at_a_zero_crossing():
    for seed in range(5):
        x = band_limited_noise(0.01, 20.0, 1e-3, 2000, seed=seed)
        assert abs(x[0]) <= np.max(np.abs(np.diff(x)))


def test_ramp_fades_the_command_in_from_zero():
    from engine.signals import fade_in

    cfg = ExcitationConfig(kind="noise", rms=0.01, cutoff=20.0, seed=3, ramp=0.1)
    d = make_excitation(cfg, 1e-3, 1000).d
    raw = band_limited_noise(0.01, 20.0, 1e-3, 1001, seed=3)
    assert d[0] == 0.0
    np.testing.assert_array_equal(d[100:], raw[100:])
    np.testing.assert_allclose(d[50], raw[50] * 0.5)
    np.testing.assert_array_equal(fade_in(raw, 1e-3, 0.0), raw)


def test_synthetic_filter_is_scipys_bilinear_sections():
    # written out to keep scipy.signal off the run's start-up: the same
    # transfer function as bilinear_zpk + zpk2sos + butter, the same output as sosfilt
    from scipy import signal

    from engine.signals import CP_DAMPING, CP_FREQUENCY, KT_DAMPING, KT_FREQUENCY, LOWPASS_FREQUENCY
    from engine.signals import sos_filter, synthetic_filter

    fs = 200.0
    wg, zg, wf, zf = 2 * np.pi * KT_FREQUENCY, KT_DAMPING, 2 * np.pi * CP_FREQUENCY, CP_DAMPING
    zeros = np.array([-wg / (2 * zg), 0.0, 0.0])
    poles = np.concatenate([np.roots([1.0, 2 * zg * wg, wg ** 2]), np.roots([1.0, 2 * zf * wf, wf ** 2])])
    zd, pd, kd = signal.bilinear_zpk(zeros, poles, 2 * zg * wg, fs)
    reference = np.vstack([signal.zpk2sos(zd, pd, kd),
                           signal.butter(2, LOWPASS_FREQUENCY, btype="low", fs=fs, output="sos")])
    ours = synthetic_filter(fs)
    f = np.linspace(0.01, 99.0, 500)
    _, h_ref = signal.sosfreqz(reference, worN=f, fs=fs)
    _, h_ours = signal.sosfreqz(ours, worN=f, fs=fs)
    np.testing.assert_allclose(h_ours, h_ref, rtol=1e-7, atol=1e-12)
    x = np.random.default_rng(1).standard_normal(5000)
    np.testing.assert_allclose(sos_filter(ours, x), signal.sosfilt(reference, x), rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(sos_filter(reference, x), signal.sosfilt(reference, x), rtol=1e-12, atol=1e-14)

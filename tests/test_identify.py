"""Identification of a rig from its recording, and the rehearsal of a planned
test on it against the same test really run on that rig."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine.identify import IdentificationError, excited_lines, identify, noise_rms

pytestmark = pytest.mark.slow   # identification and rehearsal of whole recorded tests

ROOT = Path(__file__).resolve().parents[1]


def eadc(*args):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "engine.cli", *args], capture_output=True, text=True,
                          env=env, cwd=ROOT, timeout=600)
    return proc


def record(out: Path, *args) -> Path:
    proc = eadc("run", "--out", str(out), "--quiet", "--json", *args)
    assert proc.returncode == 0, proc.stderr
    return Path(json.loads(proc.stdout.strip().splitlines()[-1])["recording"])


@pytest.fixture(scope="module")
def test_c(tmp_path_factory) -> Path:
    """test-c on the servo-hydraulic rig, as the brief's check records it."""
    return record(tmp_path_factory.mktemp("test-c"), "--preset", "test-c")


def test_sim1_identifies_the_first_order_plant(tmp_path):
    """Band-limited noise on the first-order plant k=0.2, tau=20 ms, 10 um of noise on y."""
    idf = identify(record(tmp_path, "--preset", "sim1"))
    assert idf.tau == pytest.approx(0.020, rel=0.01)
    assert idf.k == pytest.approx(0.2, rel=0.01)
    assert idf.noise_rms == pytest.approx(1e-5, rel=0.1)
    fit = idf.fit
    assert fit["excitation"]["max_parameters"] > 4  # broadband: every candidate may be tried
    assert all(c["fitted"] for c in fit["candidates"])
    assert fit["chosen"] == "first-order"  # BIC does not buy parameters the plant does not have
    assert fit["fit_pct"] > 99
    assert idf.specimen["stiffness"] == 0 and "no specimen" in idf.specimen["note"]


def test_single_sine_supports_only_a_first_order_model(test_c):
    idf = identify(test_c)
    ex = idf.fit["excitation"]
    assert ex["lines"] == pytest.approx(1.0, abs=0.3)
    assert ex["frequencies_hz"][0] == pytest.approx(1.0, abs=0.06)
    assert ex["max_parameters"] == 2
    assert idf.fit["chosen"] == "first-order" and idf.fit["order"] == 1
    assert "one frequency" in ex["why"] and "first-order" in ex["why"]
    refused = [c for c in idf.fit["candidates"] if not c["fitted"]]
    assert len(refused) == 4 and all("supports 2" in c["why"] for c in refused)
    # the servo-hydraulic rig at Kp=800 under the isolator: ~23 ms, k ~0.98 (README, test-c)
    assert 0.020 < idf.tau < 0.026 and 0.96 < idf.k < 0.99
    assert idf.noise_rms == pytest.approx(2e-6, rel=0.15)
    # the isolator: K_h,eq about 800 kN/m (DESIGN.md), hysteresis as a dashpot
    assert idf.specimen["stiffness"] == pytest.approx(800e3, rel=0.1)
    assert idf.specimen["damping"] > 0 and idf.specimen["r2"] > 0.95
    assert idf.delay_ms == pytest.approx(1e3 * idf.tau, rel=0.1)  # a lag of tau delays a slow sine by ~tau


def test_broadband_recording_of_the_servo_rig_chooses_a_higher_order(tmp_path):
    rec = record(tmp_path, "--preset", "test-c", "--set", "excitation.kind=noise", "--set", "excitation.rms=0.005",
                 "--set", "compensator.kind=none", "--set", "duration=10")
    fit = identify(rec).fit
    by_name = {c["model"]: c for c in fit["candidates"]}
    assert fit["order"] > 1
    assert fit["fit_pct"] > by_name["first-order"]["fit_pct"] + 5
    assert by_name[fit["chosen"]]["bic"] == min(c["bic"] for c in fit["candidates"] if c["fitted"])


def test_richness_and_noise_estimators():
    n, dt = 20000, 1e-3
    t = np.arange(n) * dt
    one = np.sin(2 * np.pi * 1.3 * t)
    two = one + np.sin(2 * np.pi * 7.1 * t)
    assert excited_lines(one) == pytest.approx(1, abs=0.2)
    assert excited_lines(two) == pytest.approx(2, abs=0.3)
    assert excited_lines(np.random.default_rng(0).standard_normal(n)) > 1000
    y = 0.05 * one + 3e-6 * np.random.default_rng(1).standard_normal(n)
    assert noise_rms(y) == pytest.approx(3e-6, rel=0.05)


def test_a_recording_that_does_not_move_is_refused(tmp_path):
    rec = record(tmp_path, "--preset", "sim3", "--set", "duration=2", "--set", "excitation.amplitude=1e-9")
    with pytest.raises(IdentificationError, match="does not move"):
        identify(rec)


def test_rehearsal_of_case1_from_test_c_predicts_the_real_case1(test_c):
    """The brief's check: J1 within 1 ms, J2 within 25 % of case1 really run on the servo rig."""
    real = eadc("run", "--preset", "case1", "--no-record", "--quiet", "--json")
    assert real.returncode == 0, real.stderr
    real = json.loads(real.stdout.strip().splitlines()[-1])["metrics"]
    proc = eadc("rehearse", str(test_c), "--preset", "case1", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["state"] == "completed"
    assert set(out) >= {"run_id", "recording", "state", "reason", "metrics", "identified"}
    idf = out["identified"]
    assert idf["recording"] == str(test_c) and idf["model"]["source"] == test_c.name
    assert idf["fit"]["chosen"] == "first-order"
    rehearsed = out["metrics"]
    assert abs(rehearsed["delay_ms"] - real["delay_ms"]) < 1.0
    assert abs(rehearsed["nrms_pct"] - real["nrms_pct"]) < 0.25 * real["nrms_pct"]
    # it ran on the identified model at case1's dt, not on the servo-hydraulic rig
    assert rehearsed["steps"] == 100000
    assert rehearsed["tau_true"] == pytest.approx(idf["first_order"]["tau"], rel=0.05)


def test_rehearse_refuses_a_file_that_is_not_a_recording(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file")
    proc = eadc("rehearse", str(bad), "--preset", "case1")
    assert proc.returncode == 1 and "x.mcap" in proc.stderr and "Traceback" not in proc.stderr

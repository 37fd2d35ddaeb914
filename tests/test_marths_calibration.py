"""The RLS-FIR's offline calibration as a lab makes it (issue 21, item 3):
trials without compensation run as an ``eadc campaign`` with their files
kept, ``eadc calibrate`` fitting them, and a run of the RLS-FIR started
from that file, checked against ``rls_fir.fit`` on ``trial.simulate``'s
signals of the same trials and against the trial with that calibration."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine.config import ConfigError
from engine.marths import calibration, plant, rls_fir, trial
from engine.presets import build_config
from engine.recording import load
from engine.run import Run
from engine.signals import make_excitation

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
SECONDS = 1.5       # each trial's; the benchmark's are 20 s (docs/campaigns/rls-fir-calibration.toml)
SCALES = (0.2, 0.6)

SPEC = f"""
keep_files = true
preset = "marths-elcentro"
[set]
"compensator.kind" = "none"
duration = {SECONDS}
[grid]
"excitation.scale" = [{SCALES[0]}, {SCALES[1]}]
"""


def eadc(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "engine.cli", *args], capture_output=True, text=True,
                          env=ENV, cwd=ROOT, timeout=timeout)


def trial_config(*sets: str):
    return build_config("marths-elcentro", {}, [f"duration={SECONDS}", *sets])


def expected_calibration() -> rls_fir.Calibration:
    """``rls_fir.fit`` of each actuator on trial.simulate's targets and
    strokes of the same trials (row k of a recording is sample k of the
    trial's), meaned over the trials."""
    thetas, Ps = [], []
    for scale in SCALES:
        cfg = trial_config("compensator.kind=none", f"excitation.scale={scale}")
        xg = make_excitation(cfg.excitation, cfg.dt, cfg.n_steps + 1).xg_dd
        t = trial.simulate(xg, "none", dt=cfg.dt, with_reference=False).trial
        n = cfg.n_steps
        fits = [rls_fir.fit(t.xa_t[i, 1:n], t.xa_m[i, 1:n]) for i in range(2)]
        thetas.append([f[0] for f in fits])
        Ps.append([f[1] for f in fits])
    return rls_fir.Calibration(theta0=np.mean(thetas, axis=0), P0=np.mean(Ps, axis=0))


@pytest.mark.slow   # a Dask campaign
def test_a_campaign_of_trials_calibrates_the_rls_fir_a_run_then_starts_from(tmp_path):
    spec = tmp_path / "cal.toml"
    spec.write_text(SPEC)
    proc = eadc("campaign", str(spec), "--out", str(tmp_path / "cal"), "--workers", "2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = sorted((tmp_path / "cal" / "runs").glob("*.mcap"))
    assert len(runs) == 2
    out = tmp_path / "rls-fir.json"
    proc = eadc("calibrate", str(tmp_path / "cal" / "runs"), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "2 trials" in proc.stderr and str(out) in proc.stdout
    body = json.loads(out.read_text())
    assert body["format"] == calibration.FORMAT and body["dt"] == plant.DT
    assert sorted(body["trials"]) == [str(p) for p in runs]
    want = expected_calibration()
    np.testing.assert_allclose(body["theta0"], want.theta0, rtol=1e-12, atol=0)
    np.testing.assert_allclose(body["P0"], want.P0, rtol=1e-9, atol=0)
    stored = rls_fir.stored_calibration()
    assert not np.allclose(body["theta0"], stored.theta0, rtol=1e-3)   # not the benchmark's 20 s trials

    # the RLS-FIR run from the file is the trial with that calibration, to the last bit
    cfg = trial_config("compensator.kind=rls-fir", f"compensator.calibration={out}")
    status = Run(cfg, out_dir=tmp_path / "test").execute()
    assert status["state"] == "completed", status["reason"]
    xg = make_excitation(cfg.excitation, cfg.dt, cfg.n_steps + 1).xg_dd
    ref = trial.simulate(xg, "rls-fir", calibration=calibration.read(out, cfg.dt), dt=cfg.dt, with_reference=False)
    s = load(status["recording"]).signals
    volts = plant.volts(np.stack((s["r"], s["r_2"])).T).T
    assert np.array_equal(volts, ref.trial.volts[:, :cfg.n_steps])
    default = trial.simulate(xg, "rls-fir", calibration=stored, dt=cfg.dt, with_reference=False)
    assert not np.array_equal(volts, default.trial.volts[:, :cfg.n_steps])   # the file's taps, not the stored ones


def test_what_is_no_calibration_trial_is_refused_by_name(tmp_path):
    """A maRTHS run with compensation, a one-actuator run, a folder with no
    recording: each refused, the file named and the rule said; no output."""
    eadc_run = Run(trial_config("duration=0.2"), out_dir=tmp_path / "eadc").execute()
    sim3 = Run(build_config("sim3", {}, ["duration=0.2"]), out_dir=tmp_path / "sim3").execute()
    (tmp_path / "empty").mkdir()
    out = tmp_path / "rls-fir.json"
    for trials, says in (([eadc_run["recording"]], "was run with compensator.kind = coupled: a calibration trial "
                                                   "is run without compensation"),
                         ([sim3["recording"]], "is not a run of the maRTHS rig (rig.kind = first-order)"),
                         ([str(tmp_path / "empty")], "holds no recording"),
                         ([str(tmp_path / "nowhere.mcap")], "no such file or folder")):
        proc = eadc("calibrate", *trials, "--out", str(out))
        assert proc.returncode == 2 and says in proc.stderr, proc.stderr
        assert not out.exists() and not out.with_name(out.name + ".part").exists()


def write_calibration(path: Path, **change) -> Path:
    stored = rls_fir.stored_calibration()
    calibration.write(path, stored, plant.DT)
    body = json.loads(path.read_text())
    body.update(change)
    path.write_text(json.dumps(body))
    return path


@pytest.mark.parametrize("change,says", [
    ({"theta0": [[1.0, 0.0, 0.0, 0.0]]}, "theta0 is (1, 4) and P0 (2, 4, 4)"),
    ({"dt": 0.002}, "it was fitted at dt = 0.002 s and this run's dt is 0.000976562 s"),
    ({"format": "something else"}, 'its "format" is not "eadc-lab rls-fir calibration"'),
    ({"P0": (-np.eye(4)[None].repeat(2, axis=0)).tolist()}, "actuator 1's P0 is not symmetric positive definite"),
])
def test_a_calibration_file_a_run_cannot_use_is_refused_before_the_run_starts(tmp_path, change, says):
    bad = write_calibration(tmp_path / "bad.json", **change)
    cfg = trial_config("compensator.kind=rls-fir", f"compensator.calibration={bad}")
    with pytest.raises(ConfigError, match="compensator.calibration") as refused:
        Run(cfg, out_dir=tmp_path / "out").execute()
    assert refused.value.key == "compensator.calibration" and says in str(refused.value), str(refused.value)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())   # no file: nothing started


def test_the_stored_calibration_written_as_a_file_runs_as_the_default(tmp_path):
    """``compensator.calibration`` of the stored taps is the default run, bit
    for bit; the key is the RLS-FIR's alone."""
    path = write_calibration(tmp_path / "stored.json")
    r = []
    for name, sets in (("default", []), ("file", [f"compensator.calibration={path}"])):
        status = Run(trial_config("duration=0.3", "compensator.kind=rls-fir", *sets), out_dir=tmp_path / name).execute()
        assert status["state"] == "completed", status["reason"]
        s = load(status["recording"]).signals
        r.append(np.stack((s["r"], s["r_2"])))
    assert np.array_equal(r[0], r[1])
    with pytest.raises(ConfigError, match="compensator.calibration"):
        build_config("marths", {}, ["compensator.kind=coupled", f"compensator.calibration={path}"])

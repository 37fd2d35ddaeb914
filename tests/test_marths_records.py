"""The maRTHS benchmark's three ground motions, embedded, and the presets
that run the benchmark's own tests on them (issue 21, item 2)."""
from __future__ import annotations

import numpy as np
import pytest

from engine.config import ConfigError
from engine.presets import build_config
from engine.run import Run
from engine.signals import make_excitation
from engine.signals.records import G, benchmark_record


# the benchmark's *AccelNoScaling.mat records (docs/marths.md): samples, dt, PGA (m/s^2)
@pytest.mark.parametrize("name, npts, dt, pga", [
    ("el-centro", 2060, 0.02, 3.13493), ("kobe", 5095, 0.01, 6.32985), ("morgan-hill", 7995, 0.005, 2.38917)])
def test_the_embedded_records_are_the_benchmarks(name, npts, dt, pga):
    gm = benchmark_record(name)
    assert (gm.npts, gm.dt, gm.units) == (npts, dt, "m/s2")
    assert abs(np.abs(gm.acc).max() - pga) < 1e-5
    assert np.all(gm.acc[-round(5 / dt):] == 0.0)    # each ends in its free decay: 5 s of rest


@pytest.mark.parametrize("preset, record, tend", [
    ("marths-elcentro", "el-centro", 41.18), ("marths-kobe", "kobe", 50.94), ("marths-morgan", "morgan-hill", 39.97)])
def test_a_record_preset_runs_its_record_at_the_benchmarks_intensity_to_its_last_sample(preset, record, tend):
    cfg = build_config(preset)
    assert cfg.duration == tend and (cfg.rig.kind, cfg.substructure.kind) == ("marths", "marths")
    gm = benchmark_record(record)
    exc = make_excitation(cfg.excitation, cfg.dt, cfg.n_steps + 1)
    # where a step falls on a record sample (every 0.5 s on 1/1024 s), xg_dd is 0.4 x that sample
    k = np.arange(0, cfg.n_steps + 1, 512)
    assert np.allclose(exc.xg_dd[k], 0.4 * gm.acc[np.rint(k * cfg.dt / gm.dt).astype(int)], rtol=1e-12, atol=1e-12)
    assert exc.info["scale_factor"] == 0.4 and abs(exc.info["pga_g"] - 0.4 * np.abs(gm.acc).max() / G) < 1e-3 * G


def test_a_record_preset_is_a_run():
    status = Run(build_config("marths-elcentro", {}, ["duration=10"]), record=False).execute()
    assert status["state"] == "completed", status["reason"]
    assert status["metrics"]["realizable"] == 1.0 and 0 < status["metrics"]["J2_1"] < 50


@pytest.mark.parametrize("sets, says", [
    (["excitation.file=I-ELC180.AT2"], "excitation.record = el-centro and excitation.file are two ground motions"),
    (["excitation.pga=0.1"], "excitation.scale and excitation.pga both scale the ground motion"),
    (["excitation.record=loma-prieta"], "excitation.record"),
])
def test_what_a_record_preset_cannot_take_is_refused_by_name(sets, says):
    with pytest.raises((ConfigError, ValueError)) as exc:
        build_config("marths-elcentro", {}, sets)
    assert says in str(exc.value), str(exc.value)


def test_the_bench_trial_and_the_preset_take_the_same_ground_motion():
    """bench/bench_marths.py's trials (``trial.ground_motion`` by name) and the
    preset's run step through the same samples, up to the record's tend."""
    from engine.marths import trial

    cfg = build_config("marths-elcentro")
    xg = trial.ground_motion("el-centro", dt=cfg.dt)
    run = make_excitation(cfg.excitation, cfg.dt, cfg.n_steps + 1).xg_dd
    assert len(xg) == cfg.n_steps
    assert np.allclose(xg, run[:cfg.n_steps], rtol=1e-12, atol=1e-15)


@pytest.mark.slow
def test_the_stored_rls_fir_calibration_is_the_offline_calibration_on_the_benchmarks_records():
    """engine/data/marths_rls_fir.npz is what RoDeAC's offline calibration
    gives on the three records (6 trials without compensation)."""
    from engine.marths import rls_fir, trial

    stored, again = rls_fir.stored_calibration(), trial.benchmark_calibration()
    assert np.allclose(stored.theta0, again.theta0, rtol=1e-12, atol=0) and stored.theta0.shape == (2, 4)
    assert np.allclose(stored.P0, again.P0, rtol=1e-9, atol=0)


def test_a_run_with_the_rls_fir_is_the_trial_with_the_stored_calibration(tmp_path):
    from engine.marths import plant, rls_fir, trial
    from engine.recording import load

    cfg = build_config("marths-elcentro", {}, ["duration=2", "compensator.kind=rls-fir"])
    status = Run(cfg, out_dir=tmp_path).execute()
    assert status["state"] == "completed", status["reason"]
    xg = make_excitation(cfg.excitation, cfg.dt, cfg.n_steps + 1).xg_dd
    ref = trial.simulate(xg, "rls-fir", calibration=rls_fir.stored_calibration(), dt=cfg.dt, with_reference=False)
    s = load(status["recording"]).signals
    r = np.stack((s["r"], s["r_2"]))
    assert np.array_equal(plant.volts(r.T).T, ref.trial.volts[:, :cfg.n_steps])
    assert np.all(np.isnan(s["tau_hat"])) and status["metrics"]["realizable"] == 1.0   # no EKF: no estimates


def test_the_rls_fir_is_refused_on_one_actuator():
    with pytest.raises((ConfigError, ValueError), match="compensator.kind = rls-fir is the maRTHS benchmark's baseline"):
        build_config("sim3", {}, ["compensator.kind=rls-fir"])

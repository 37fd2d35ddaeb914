"""The paper's claims, run through the whole loop (rig, EKF, NS, compensator)."""
import numpy as np
import pytest

from engine.presets import build_config
from engine.run import Run


def run(preset, *sets):
    r = Run(build_config(preset, sets=list(sets)), out_dir=None, keep_signals=True)
    status = r.execute()
    assert status["state"] == "completed", status
    return r


@pytest.mark.parametrize("preset", ["sim1", "sim2"])
@pytest.mark.parametrize("discretisation,tolerance", [("forward", 0.04), ("exact", 0.01)])
def test_sim_estimates_converge_in_the_loop(preset, discretisation, tolerance):
    m = run(preset, f"estimator.discretisation={discretisation}").metrics
    assert abs(m["tau_hat"] / m["tau_true"] - 1) < tolerance
    assert abs(m["k_hat"] / m["k_true"] - 1) < tolerance
    assert m["tau_hat_settle_s"] < 2.0 and m["k_hat_settle_s"] < 2.0


def test_uncompensated_sim3_lags_by_the_plant():
    m = run("sim3", "compensator.kind=none").metrics
    assert m["nrms_pct"] >= 25
    assert 20 <= m["delay_ms"] <= 30


def test_eadc_removes_phase_lag_on_sim3():
    m = run("sim3").metrics
    assert m["nrms_pct"] <= 4 and m["delay_ms"] <= 3
    m50 = run("sim3", "compensator.alpha=50").metrics
    assert m50["nrms_pct"] <= 1.5
    # the residual at alpha = 10 is mostly the added pole's lag tau/alpha
    tau = 0.025
    w = 2 * np.pi * 2.0
    pole_only = 100 * abs(1 - 1 / (1 + 1j * w * tau / 10))
    assert m["nrms_pct"] == pytest.approx(pole_only, rel=0.5)


def test_baselines_run_on_the_same_rig():
    none = run("sim3", "compensator.kind=none").metrics["nrms_pct"]
    poly = run("sim3", "compensator.kind=polynomial", "compensator.delay=0.024").metrics["nrms_pct"]
    model = run("sim3", "compensator.kind=model-based", "compensator.tau=0.025", "compensator.k=0.97").metrics["nrms_pct"]
    assert poly < none and model < none
    assert model < 4


def test_higher_kp_gives_a_smaller_estimated_tau():
    tau_a = run("test-a").metrics["tau_hat"]
    tau_b = run("test-b").metrics["tau_hat"]
    assert tau_b < tau_a


def test_eadc_tracks_the_isolator_on_test_c():
    assert run("test-c").metrics["nrms_pct"] < 2


@pytest.fixture(scope="module")
def rths():
    return {p: run(p) for p in ("case1", "case2")}


def test_rths_isolation_lowers_base_acceleration(rths):
    for r in rths.values():
        m = r.metrics
        assert np.all(np.isfinite(r.kept["y"]))
        assert m["peak_base_acceleration"] < m["pga"]
        assert m["nrms_pct"] < 5
    m1, m2 = rths["case1"].metrics, rths["case2"].metrics
    assert m2["peak_isolator_displacement"] > m1["peak_isolator_displacement"]
    assert m2["peak_base_acceleration"] < m1["peak_base_acceleration"]


def test_schedule_change_is_tracked():
    r = run("sim1", "duration=12", 'rig.schedule=[{"t": 6.0, "tau": 0.03, "k": 0.25}]')
    t, tau_hat, k_hat = r.kept["t"], r.kept["tau_hat"], r.kept["k_hat"]
    before = t < 6.0
    assert tau_hat[before][-1] == pytest.approx(0.0205, rel=0.04)
    assert tau_hat[-1] == pytest.approx(0.0305, rel=0.05)
    assert k_hat[-1] == pytest.approx(0.25, rel=0.04)
    assert r.kept["tau_true"][-1] == pytest.approx(0.03)

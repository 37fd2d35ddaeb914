"""The exact one-step inverse of the EKF's model (compensator.inverse = exact)
and the bounded PI feedback on the tracking error (compensator.feedback = pi)."""
import numpy as np
import pytest

from engine.compensator import (S_I, compensate, exact_inverse, feedback_term, in_force, make, pi_gains)
from engine.config import CompensatorConfig, ConfigError, RigConfig
from engine.estimator import EXACT, FORWARD
from engine.presets import build_config
from engine.rigs import make_rig
from engine.run import Run

EXACT_SETS = ["compensator.inverse=exact"]
PI_SETS = EXACT_SETS + ["compensator.feedback=pi"]


def run(preset, *sets, keep=True):
    r = Run(build_config(preset, sets=list(sets)), out_dir=None, keep_signals=keep)
    return r, r.execute()


# ---- the inverse itself -----------------------------------------------------------

@pytest.mark.parametrize("method", [FORWARD, EXACT])
def test_exact_inverse_takes_the_model_to_the_target_in_one_step(method):
    """r_k = (d_k+1 - a d_k) / b: the model y_k+1 = a y_k + b r_k, started
    on the target, is on it at every step (in either discretisation's a, b)."""
    tau, k, dt = 0.025, 0.97, 1e-3
    a, b = (1 - dt / tau, k * dt / tau) if method == FORWARD else (np.exp(-dt / tau), k * (1 - np.exp(-dt / tau)))
    t = np.arange(2000) * dt
    d = 0.05 * np.sin(2 * np.pi * 2.0 * t) + 0.01 * np.sin(2 * np.pi * 7.0 * t)
    y = np.empty_like(d)
    y[0] = d[0]
    for i in range(len(d) - 1):
        y[i + 1] = a * y[i] + b * exact_inverse(d[i + 1], d[i], tau, k, dt, method)
    np.testing.assert_allclose(y, d, rtol=0, atol=1e-15)


def test_the_forward_estimate_is_inverted_as_the_pole_it_fits():
    """A forward-model tau_hat is the discrete pole 1 - dt/tau_hat: on a
    zero-order-hold plant it converges to dt / (1 - exp(-dt/tau)) (25.5 ms
    for 25 ms), and that inverts the plant exactly."""
    tau, k, dt = 0.025, 0.97, 1e-3
    tau_forward = dt / (1 - np.exp(-dt / tau))
    assert tau_forward == pytest.approx(0.0255, abs=1e-4)
    assert exact_inverse(0.011, 0.010, tau_forward, k, dt, FORWARD) == pytest.approx(
        exact_inverse(0.011, 0.010, tau, k, dt, EXACT), rel=1e-12)


@pytest.mark.parametrize("discretisation", ["forward", "exact"])
def test_exact_inverse_tracks_d_on_a_noise_free_first_order_rig(discretisation):
    """The whole loop on sim3's rig without noise: once the estimates have
    converged (t >= 2 s) y follows d to within 1e-6 of the amplitude, where
    eq. (19) at alpha 10 leaves its added pole's lag (about 3 %)."""
    sets = ["rig.noise_rms=0", f"estimator.discretisation={discretisation}", "duration=4"]
    r, status = run("sim3", *sets, *EXACT_SETS)
    assert status["state"] == "completed", status["reason"]
    sel = r.kept["t"] >= 2.0
    error = np.max(np.abs(r.kept["y"][sel] - r.kept["d"][sel]))
    assert error < 1e-6 * 0.05
    assert status["metrics"]["delay_ms"] == pytest.approx(0.0, abs=0.01)
    r19, _ = run("sim3", *sets, "compensator.inverse=eq19")
    assert np.max(np.abs(r19.kept["y"][sel] - r19.kept["d"][sel])) > 1e-2 * 0.05


def test_the_inverse_follows_the_estimates_at_the_rate_limit():
    """max_adapt_rate acts on the tau and k the exact inverse uses, as on eq. (19)."""
    dt = 1e-3
    par, state = make(CompensatorConfig(inverse="exact", max_adapt_rate=20.0), dt, 1.0)
    compensate(par, state, 0.0, 0.0, 0.010, 1.0)
    compensate(par, state, 0.0, 0.0, 0.040, 0.5)
    assert in_force(par, state) == pytest.approx((0.010 * 1.02, 1.0 / 1.02), rel=1e-12)


def test_a_target_not_known_ahead_is_extrapolated_and_never_read():
    """target_ahead = false: r_k must not depend on d_k+1 (a target that
    arrives only at t_k+1); it is the inverse of the quadratic
    extrapolation 3 d_k - 3 d_k-1 + d_k-2, and on a smooth target the loop
    still tracks closely."""
    dt, tau, k = 1e-3, 0.025, 0.97
    d = 0.05 * np.sin(2 * np.pi * 2.0 * np.arange(50) * dt)
    cfg = CompensatorConfig(inverse="exact", target_ahead=False, max_adapt_rate=0.0)
    par, state = make(cfg, dt, 1.0, "exact")
    par2, state2 = make(cfg, dt, 1.0, "exact")
    r1 = [compensate(par, state, x, 0.0, tau, k)[0] for x in d]
    r2 = [compensate(par2, state2, x + (0.3 if i == 40 else 0.0), 0.0, tau, k)[0] for i, x in enumerate(d)]
    assert r1[:41] == r2[:41]                         # the d passed at step 40 is d_41: not used there
    guess = 3 * d[39] - 3 * d[38] + d[37]
    assert r1[40] == pytest.approx(exact_inverse(guess, d[39], tau, k, dt, EXACT), rel=1e-12)
    # ahead (the default), the same step reads it
    ahead, ahead_state = make(CompensatorConfig(inverse="exact", max_adapt_rate=0.0), dt, 1.0, "exact")
    r3 = [compensate(ahead, ahead_state, x, 0.0, tau, k)[0] for x in d]
    assert r3[40] == pytest.approx(exact_inverse(d[40], d[39], tau, k, dt, EXACT), rel=1e-12)
    # in the loop: the extrapolation's error dt^3 d''' (1e-7 m here) a step,
    # accumulated by the plant's pole to dt^3 d''' / (1 - a), 2.5e-6 m
    r, status = run("sim3", "rig.noise_rms=0", "duration=4", *EXACT_SETS, "compensator.target_ahead=false")
    assert status["state"] == "completed"
    sel = r.kept["t"] >= 2.0
    assert np.max(np.abs(r.kept["y"][sel] - r.kept["d"][sel])) < 1e-4 * 0.05


def test_the_exact_inverse_does_not_wind_up_at_the_stroke():
    """The inverse holds no filter state of its own output: from the first
    step back within the stroke, r is exactly the command without a stroke."""
    dt, stroke = 1e-3, 0.1
    t = np.arange(3000) * dt
    d = 0.15 * np.sin(2 * np.pi * 0.5 * t) * (t < 1.0) + 0.05 * np.sin(2 * np.pi * 2.0 * t) * (t >= 1.0)
    cfg = CompensatorConfig(inverse="exact")
    par, state = make(cfg, dt, stroke)
    ref_par, ref_state = make(cfg, dt, 10.0)
    out = np.array([compensate(par, state, di, 0.0, 0.025, 0.97) for di in d])
    ref = np.array([compensate(ref_par, ref_state, di, 0.0, 0.025, 0.97)[0] for di in d])
    r, saturated = out[:, 0], out[:, 1].astype(bool)
    assert saturated[t < 1.0].sum() > 100
    np.testing.assert_array_equal(r[saturated], np.sign(ref[saturated]) * stroke)
    back = np.arange(len(t)) > np.nonzero(saturated)[0][-1]
    np.testing.assert_allclose(r[back], ref[back], rtol=0, atol=1e-15)


# ---- the feedback --------------------------------------------------------------

def test_the_feedback_never_pushes_the_predicted_tracking_error_past_the_interlock():
    """A rig that does not move at all (y stuck at 0) under a target that
    asks for 55 mm: the error keeps the PI pushing, but the tracking error
    the model predicts for the next sample, r_k - y_k+1 = (1 - b) r_k - a y_k,
    stays within 0.9 rig.safety.max_error (0.25 stroke: 62.5 mm), or within
    what the feedforward alone asks where that is more."""
    dt, tau, k = 1e-3, 0.025, 0.97
    a = np.exp(-dt / tau)
    b = k * (1 - a)
    par, state = make(CompensatorConfig(inverse="exact", feedback="pi", feedback_limit=0.02), dt, 0.25, "exact")
    ff_par, ff_state = make(CompensatorConfig(inverse="exact"), dt, 0.25, "exact")
    d = np.minimum(np.arange(1500) * dt, 1.0) * 0.055
    rows = []
    for di in d:
        r = compensate(par, state, di, 0.0, tau, k)[0]
        r_ff = compensate(ff_par, ff_state, di, 0.0, tau, k)[0]
        rows.append((r, r_ff, feedback_term(par, state)))
    r, r_ff, u = np.array(rows).T
    predicted, alone = (1 - b) * r, (1 - b) * r_ff
    assert u.max() > 0.01                                      # the feedback pushes
    assert np.all(predicted <= np.maximum(0.9 * 0.0625, alone) + 1e-12)
    assert predicted.max() == pytest.approx(max(0.9 * 0.0625, alone.max()), rel=1e-9)


def test_pi_gains_follow_the_estimates():
    assert pi_gains(0.025, 0.97, 1.0) == pytest.approx((1 / 0.97, 1 / (0.97 * 0.025)))
    assert pi_gains(0.05, 0.5, 2.0) == pytest.approx((4.0, 80.0))


def _valve_test(feedback_limit=0.005, max_rate=10.0, stroke=0.25):
    """The servo-hydraulic rig (Kp 800, its valve) asked for 0.08 m at 3 Hz,
    1.5 m/s, far beyond the valve: the compensator with the PI feedback and,
    fed the same targets, its twin without (the feedforward r_ff)."""
    dt = 1e-3
    rig = make_rig(RigConfig(kind="servo-hydraulic", kp=800.0), dt)
    cfg = CompensatorConfig(inverse="exact", feedback="pi", feedback_limit=feedback_limit)
    par, state = make(cfg, dt, stroke, "forward", None, max_rate)
    ff_par, ff_state = make(cfg.model_copy(update={"feedback": "none"}), dt, stroke, "forward", None, max_rate)
    t = np.arange(3000) * dt
    d = 0.08 * np.sin(2 * np.pi * 3.0 * t) * np.minimum(1.0, t / 0.2)
    rows = []
    for di in d:
        y, _ = rig.read()
        sat = rig.saturated()
        r, _ = compensate(par, state, di, y, 0.021, 0.98, sat)
        r_ff, _ = compensate(ff_par, ff_state, di, y, 0.021, 0.98, sat)
        rig.write(r)
        rows.append((r, r_ff, feedback_term(par, state), sat, state[S_I], y))
    return dt, np.array(rows)


def test_the_feedback_stays_within_its_bound_under_a_saturated_valve():
    dt, rows = _valve_test()
    r, r_ff, u, sat = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3].astype(bool)
    assert sat.mean() > 0.2                                    # the valve is at its limit much of the time
    assert np.abs(u).max() == pytest.approx(0.005, rel=1e-9)   # the bound is reached, never passed
    np.testing.assert_allclose(r - r_ff, u, rtol=0, atol=1e-15)  # the feedback is all that differs
    assert np.abs(np.diff(u)).max() <= 0.5 * 10.0 * dt + 1e-15  # half the command-rate budget a step
    # a saturated step does not integrate
    integral = rows[:, 4]
    k = np.nonzero(sat)[0]
    k = k[k > 0]
    np.testing.assert_array_equal(integral[k], integral[k - 1])


def test_the_feedback_does_not_wind_up_at_the_stroke():
    """The exact inverse with the PI on a first-order plant, the target beyond
    the stroke for 1 s: while the command is at the stroke and the error
    pushes the same way, the integral does not grow; back within the stroke,
    the error and the feedback die out as they would without a stroke."""
    dt, stroke, tau, k = 1e-3, 0.1, 0.025, 0.97
    a = np.exp(-dt / tau)
    t = np.arange(3000) * dt
    d = 0.15 * np.sin(2 * np.pi * 0.5 * t) * (t < 1.0) + 0.05 * np.sin(2 * np.pi * 2.0 * t) * (t >= 1.0)
    par, state = make(CompensatorConfig(inverse="exact", feedback="pi"), dt, stroke, "exact")
    y, rows = 0.0, []
    for di in d:
        before = state[S_I]
        r, saturated = compensate(par, state, di, y, tau, k)
        rows.append((saturated, np.sign(r), before, state[S_I], feedback_term(par, state), y))
        y = a * y + k * (1 - a) * r
    sat, sign, before, after, u, ys = (np.array(c) for c in zip(*rows))
    sat = sat.astype(bool)
    # the step after one at the stroke, where the error d_k - y_k has the command's sign
    error = np.concatenate(([0.0], d[:-1])) - ys
    pushing = np.concatenate(([False], sat[:-1])) & (np.sign(error) == np.concatenate(([0.0], sign[:-1])))
    assert pushing.sum() > 100
    np.testing.assert_array_equal(after[pushing], before[pushing])
    late = t > 1.5
    assert np.abs(u[late]).max() < 1e-6 and np.abs((ys - np.concatenate(([0.0], d[:-1])))[late]).max() < 1e-6


def test_the_feedback_never_takes_the_command_beyond_the_command_limit():
    """A small command limit (rig.safety.max_r 0.03 m): the feedback never
    pushes r past it, nor further past it than the feedforward alone."""
    dt = 1e-3
    cfg = CompensatorConfig(inverse="exact", feedback="pi", feedback_limit=0.01)
    par, state = make(cfg, dt, 0.25, "forward", 0.03, None)
    ff_par, ff_state = make(cfg.model_copy(update={"feedback": "none"}), dt, 0.25, "forward", 0.03, None)
    t = np.arange(2000) * dt
    d = 0.022 * np.sin(2 * np.pi * 1.0 * t)
    out = []
    for i, di in enumerate(d):
        y = 0.5 * di       # a rig that follows half way: the error keeps the feedback at its bound
        r = compensate(par, state, di, y, 0.025, 0.97)[0]
        r_ff = compensate(ff_par, ff_state, di, y, 0.025, 0.97)[0]
        out.append((r, r_ff))
    r, r_ff = np.array(out).T
    assert np.abs(r - r_ff).max() > 0.009                         # the feedback acts
    assert np.all(np.abs(r) <= np.maximum(0.03, np.abs(r_ff)) + 1e-15)
    assert np.abs(r).max() == pytest.approx(0.03)


def test_the_feedback_removes_what_the_first_order_model_misses():
    """On the servo-hydraulic rig (not first order) the exact inverse alone
    leaves a residual the PI takes down; on sim3's first-order rig it has
    nothing to add (the noise floor of 10 um on y is 0.028 % of the rms of d)."""
    _, alone = run("test-b", *EXACT_SETS, keep=False)
    _, pi = run("test-b", *PI_SETS, keep=False)
    assert pi["metrics"]["nrms_pct"] < 0.5 * alone["metrics"]["nrms_pct"]
    _, sim3 = run("sim3", *PI_SETS, keep=False)
    assert sim3["metrics"]["nrms_pct"] < 0.03


def test_the_feedback_shows_in_the_live_stability_margin():
    """The margin is measured from d and y, so the feedback's effect on the
    RTHS loop is in it: case1's effective delay, 2.2 ms with eq. (19) at
    alpha 10, is next to nothing with the exact inverse, and moves again with
    the feedback (to a lead: no delay-induced instability, margin inf)."""
    _, eq19 = run("case1", "duration=4", keep=False)
    _, alone = run("case1", "duration=4", *EXACT_SETS, keep=False)
    _, pi = run("case1", "duration=4", *PI_SETS, keep=False)
    e, a, b = eq19["stability"], alone["stability"], pi["stability"]
    assert e["effective_delay_ms"] > 1.0 and abs(a["effective_delay_ms"]) < 0.1
    assert a["margin"] > 50 * e["margin"]
    assert abs(b["effective_delay_ms"] - a["effective_delay_ms"]) > 0.05
    assert b["margin"] != a["margin"]


# ---- every rig and mode --------------------------------------------------------

def test_realtime_runs_the_same_inverse_as_fast_mode():
    """The same compiled step in both modes: a simulated rig gives the same y."""
    sets = ["duration=1.5", *PI_SETS]
    fast, _ = run("sim3", *sets)
    rt, status = run("sim3", *sets, "mode=realtime", "max_overrun_fraction=1", "max_consecutive_overruns=0")
    assert status["state"] == "completed", status["reason"]
    np.testing.assert_array_equal(rt.kept["y"], fast.kept["y"])
    np.testing.assert_array_equal(rt.kept["r"], fast.kept["r"])


@pytest.fixture(scope="module")
def first_order_emulator(tmp_path_factory):
    from support.emulators import started

    with started({"first-order": ["--preset", "sim3"]}, tmp_path_factory.mktemp("emu")) as emulators:
        yield emulators["first-order"]


@pytest.mark.slow
def test_the_exact_inverse_runs_over_the_network(first_order_emulator):
    """The network rig (OpenFresco's protocol) runs the same compiled step:
    sim3's first-order rig behind the emulator, compensated by the exact
    inverse with the PI, tracks to the noise floor, where eq. (19) leaves 2 %."""
    sets = ["rig.kind=openfresco-tcp", f"rig.port={first_order_emulator.port}", "duration=3",
            "metrics_start=1.5"]
    _, status = run("sim3", *sets, *PI_SETS, keep=False)
    assert status["state"] == "completed", status["reason"]
    assert status["metrics"]["nrms_pct"] < 0.05
    _, eq19 = run("sim3", *sets, keep=False)
    assert eq19["metrics"]["nrms_pct"] > 1.0


# ---- configuration ------------------------------------------------------------

def test_settings_of_the_eadc_are_refused_for_another_kind():
    with pytest.raises(ConfigError, match="compensator.inverse is an eadc field; this compensator is ats"):
        build_config("sim3", sets=["compensator.kind=ats", "compensator.inverse=exact"])
    with pytest.raises(ConfigError, match="compensator.feedback is an eadc field; this compensator is none"):
        build_config("sim3", sets=["compensator.kind=none", "compensator.feedback=pi"])


def test_a_feedback_bound_at_the_tracking_error_limit_is_refused():
    with pytest.raises(ConfigError, match="feedback_limit = 0.07 m must be below .*max_error = 0.0625 m"):
        build_config("sim3", sets=[*PI_SETS, "compensator.feedback_limit=0.07"])

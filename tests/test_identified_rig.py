"""The identified rig plays a continuous-time model exactly, at any dt."""
import math

import numpy as np
import pytest
from scipy import signal

from engine.config import ConfigError
from engine.presets import build_config
from engine.rigs import make_rig, sim_response


def _rig(model: dict, dt: float = 1e-3, **rig):
    cfg = build_config("sim3", {"dt": dt, "rig": {"kind": "identified", "noise_rms": 0.0, "model": model, **rig}})
    return make_rig(cfg.rig, cfg.dt)


def _drive(rig, r):
    return sim_response(rig.kind_code, rig.state, rig.par, rig.rng, np.ascontiguousarray(r))


def _command(n, dt):
    t = np.arange(n) * dt
    return 0.05 * np.sin(2 * np.pi * 2 * t) + 0.01 * np.random.default_rng(1).standard_normal(n)


def test_first_order_model_is_the_first_order_rig_sample_for_sample():
    r = _command(3000, 1e-3)
    plant = build_config("sim3", {"rig": {"noise_rms": 0.0}})
    ref = make_rig(plant.rig, plant.dt)
    y_ref, _ = _drive(ref, r)
    y, F = _drive(_rig({"num": [0.97], "den": [0.025, 1.0]}), r)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-15)
    assert not np.any(F)  # no specimen


def test_fractional_delay_and_second_order_match_scipy_lsim_on_a_fine_grid():
    dt, n, fine = 1e-3, 2000, 100
    num, den, delay = [1.0], [1e-4, 0.014, 1.0], 2.5e-3
    k_s, c_s = 1e5, 1e3
    r = _command(n, dt)
    y, F = _drive(_rig({"num": num, "den": den, "delay": delay,
                        "specimen_stiffness": k_s, "specimen_damping": c_s}), r)
    # reference: the held command, delayed, on a grid 100 times finer
    t = np.arange(n * fine) * dt / fine
    u = np.repeat(r, fine)
    shift = int(round(delay / dt * fine))
    u = np.concatenate((np.zeros(shift), u[:-shift]))
    _, y_fine, _ = signal.lsim((num, den), u, t, interp=False)
    np.testing.assert_allclose(y, y_fine[::fine], rtol=0, atol=1e-12)
    v = np.gradient(y_fine, dt / fine)[::fine]
    np.testing.assert_allclose(F, k_s * y + c_s * v, rtol=0, atol=1e-3 * np.max(np.abs(F)))


def test_same_model_at_two_dt_gives_the_same_response():
    """The model is continuous in time: a test at 0.1 ms sees the rig a 1 ms recording measured."""
    model = {"num": [0.98], "den": [2e-5, 0.024, 1.0], "delay": 1.3e-3}
    r_coarse = _command(500, 1e-3)
    y_coarse, _ = _drive(_rig(model, 1e-3), r_coarse)
    y_fine, _ = _drive(_rig(model, 1e-4), np.repeat(r_coarse, 10))
    np.testing.assert_allclose(y_fine[::10], y_coarse, rtol=0, atol=1e-12)


def test_truth_is_the_equivalent_first_order_lag():
    rig = _rig({"num": [0.9], "den": [0.03, 1.0]})
    rig.set_reference_frequency(2.0)
    tau, k = rig.truth()
    assert tau == pytest.approx(0.03) and k == pytest.approx(0.9)
    rig = _rig({"num": [1.0], "den": [0.02, 1.0], "delay": 0.005})
    rig.set_reference_frequency(1.0)
    tau, _ = rig.truth()
    w = 2 * math.pi
    assert tau == pytest.approx(math.tan(math.atan(w * 0.02) + w * 0.005) / w)


def test_a_bad_model_is_refused_with_the_key():
    with pytest.raises(ConfigError, match="rig.model"):
        build_config("sim3", {"rig": {"kind": "identified"}})
    with pytest.raises(ConfigError, match="unstable poles"):
        build_config("sim3", {"rig": {"kind": "identified", "model": {"num": [1.0], "den": [-0.02, 1.0]}}})
    with pytest.raises(ConfigError, match="strictly proper"):
        build_config("sim3", {"rig": {"kind": "identified", "model": {"num": [1.0, 1.0], "den": [0.02, 1.0]}}})
    with pytest.raises(ConfigError, match="non-zero first"):
        build_config("sim3", {"rig": {"kind": "identified", "model": {"num": [1.0], "den": [0.0, 1.0]}}})
    for den in ([1.0], [float("nan"), 1.0], [1.0] * 10):      # the fields' own rules
        with pytest.raises(ConfigError, match="rig.model.den"):
            build_config("sim3", {"rig": {"kind": "identified", "model": {"num": [1.0], "den": den}}})
    with pytest.raises(ConfigError, match="keeps"):
        _rig({"num": [1.0], "den": [0.02, 1.0], "delay": 0.1}, dt=1e-5)

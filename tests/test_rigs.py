"""The simulated rigs: the first-order plant of eq. (1) and the servo-hydraulic
shear-test machine of Sect. 3, through the compiled kernels and ``SimulatedRig``."""
import math

import numpy as np
import pytest
from scipy.signal import cont2discrete

from engine.config import ConfigError, RigConfig
from engine.rigs import (
    BENCHMARK,
    FIRST_ORDER,
    SERVO_HYDRAULIC,
    Rig,
    SimulatedRig,
    equivalent_first_order,
    make_rig,
    sim_read,
    sim_response,
    sim_truth,
    sim_write,
)
from engine.rigs import first_order, servo_hydraulic, simulated


def first_order_rig(dt=1e-3, **fields) -> SimulatedRig:
    return make_rig(RigConfig(kind="first-order", **fields), dt)


def servo_rig(dt=1e-3, **fields) -> SimulatedRig:
    return make_rig(RigConfig(kind="servo-hydraulic", **fields), dt)


def set_output(rig, y):
    rig.state[simulated.STATE_HEADER + first_order.Y] = y


def drive(rig, r):
    """Open-loop run in compiled code: y_k, F_k at t_k for the commands r_k."""
    return sim_response(rig.kind_code, rig.state, rig.par, rig.rng, np.asarray(r, dtype=float))


def sine(amplitude, frequency, dt, cycles):
    t = np.arange(int(round(cycles / frequency / dt))) * dt
    return t, amplitude * np.sin(2 * np.pi * frequency * t)


def first_order_fit(t, r, y, frequency, dt):
    """tau, k of the first-order lag with the measured gain and phase of y/r at
    one frequency (least squares on sin/cos), with the ZOH's half-step delay removed."""
    w = 2 * np.pi * frequency
    X = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    cy = np.linalg.lstsq(X, y, rcond=None)[0]
    cr = np.linalg.lstsq(X, r, rcond=None)[0]
    G = complex(cy[1], -cy[0]) / complex(cr[1], -cr[0])
    tau = math.tan(-np.angle(G)) / w
    return tau - dt / 2, abs(G) * math.sqrt(1 + (w * tau) ** 2)


# ---- first-order rig, eq. (1) ----------------------------------------------

def test_first_order_step_response_is_exact():
    tau, k, dt, r0 = 0.025, 0.97, 1e-3, 0.05
    rig = first_order_rig(dt, tau=tau, k=k)
    y, F = drive(rig, np.full(500, r0))
    n = np.arange(500)
    np.testing.assert_allclose(y, k * r0 * (1 - np.exp(-n * dt / tau)), rtol=0, atol=1e-12)
    assert np.all(F == 0.0)
    assert rig.t == pytest.approx(500 * dt, abs=1e-15)


@pytest.mark.parametrize("tau, k, dt", [(0.025, 0.97, 1e-3), (0.02, 0.2, 1e-4), (0.04, 0.15, 1e-5)])
def test_first_order_discretisation_is_zero_order_hold(tau, k, dt):
    numd, dend, _ = cont2discrete(([k], [tau, 1.0]), dt, method="zoh")
    rig = first_order_rig(dt, tau=tau, k=k)
    set_output(rig, 1.0)
    rig.write(0.0)
    a = rig.read()[0]
    set_output(rig, 0.0)
    rig.write(1.0)
    b = rig.read()[0]
    assert a == pytest.approx(-dend[1], rel=1e-13)
    assert b == pytest.approx(numd[0][1], rel=1e-12)


def test_read_does_not_advance_the_plant():
    rig = first_order_rig()
    rig.write(0.05)
    state = rig.state.copy()
    assert rig.read() == rig.read()
    np.testing.assert_array_equal(rig.state, state)


def test_measurement_noise_has_the_configured_rms_and_is_seeded():
    n = 20000
    rigs = [first_order_rig(noise_rms=1e-3, force_noise_rms=50.0, seed=s) for s in (3, 3, 4)]
    reads = [np.array([rig.read() for _ in range(n)]) for rig in rigs]
    y, F = reads[0].T
    assert np.std(y) == pytest.approx(1e-3, rel=0.03)
    assert abs(np.mean(y)) < 4e-3 / math.sqrt(n)
    assert np.std(F) == pytest.approx(50.0, rel=0.03)
    assert abs(np.corrcoef(y, F)[0, 1]) < 0.05
    np.testing.assert_array_equal(reads[0], reads[1])
    assert not np.array_equal(reads[0], reads[2])


def test_quantisation_step_is_16_bits_over_the_stroke():
    stroke = 0.25
    q = 2 * stroke / 65536
    rig = first_order_rig(stroke=stroke, quantise=True)
    true = np.linspace(-0.01, 0.01, 4001)
    measured = []
    for y in true:
        set_output(rig, y)
        measured.append(rig.read()[0])
    measured = np.array(measured)
    codes = measured / q
    np.testing.assert_allclose(codes, np.round(codes), atol=1e-9)
    assert np.max(np.abs(measured - true)) <= q / 2 * (1 + 1e-9)
    assert np.min(np.diff(np.unique(measured))) == pytest.approx(q, rel=1e-9)
    set_output(rig, 10.0)
    assert rig.read()[0] == pytest.approx(32767 * q)
    set_output(rig, -10.0)
    assert rig.read()[0] == pytest.approx(-stroke)


def test_schedule_changes_tau_and_k_at_the_right_step():
    dt, r0 = 1e-3, 0.05
    # given out of order on purpose: the rig sorts the steps by time
    rig = first_order_rig(dt, tau=0.025, k=0.97,
                          schedule=[{"t": 0.8, "k": 0.5}, {"t": 0.5, "tau": 0.05}])
    truths, ys = [], []
    for _ in range(1000):
        truths.append(rig.truth())
        ys.append(rig.read()[0])
        rig.write(r0)
    truths = np.array(truths)
    n = np.arange(1000)
    expected_tau = np.where(n < 500, 0.025, 0.05)
    expected_k = np.where(n < 800, 0.97, 0.5)
    np.testing.assert_array_equal(truths[:, 0], expected_tau)
    np.testing.assert_array_equal(truths[:, 1], expected_k)
    y, reference = 0.0, []
    for tau, k in zip(expected_tau, expected_k):
        reference.append(y)
        a = math.exp(-dt / tau)
        y = a * y + k * (1 - a) * r0
    np.testing.assert_allclose(ys, reference, rtol=0, atol=1e-15)


def test_time_constant_grows_with_amplitude():
    tau, k, dt, slope = 0.025, 0.97, 1e-3, 2.0
    rig = first_order_rig(dt, tau=tau, k=k, tau_amplitude_slope=slope)
    assert rig.truth() == (tau, k)
    set_output(rig, -0.1)
    assert rig.truth() == pytest.approx((tau * 1.2, k), rel=1e-15)
    rig.write(0.02)
    a = math.exp(-dt / (tau * 1.2))
    assert rig.read()[0] == pytest.approx(a * -0.1 + k * (1 - a) * 0.02, rel=1e-14)


def test_first_order_rig_has_no_reference_frequency_dependence():
    rig = first_order_rig()
    rig.set_reference_frequency(5.0)
    assert rig.truth() == (0.025, 0.97)
    with pytest.raises(ValueError, match="reference frequency"):
        rig.set_reference_frequency(0.0)


# ---- the Python wrapper and the factory -------------------------------------

@pytest.mark.parametrize("kind", ["first-order", "servo-hydraulic", "benchmark"])
def test_simulated_rig_matches_the_compiled_functions(kind):
    plant = {"tau_amplitude_slope": 1.0, "schedule": [{"t": 0.1, "tau": 0.03}]} if kind == "first-order" else {}
    cfg = RigConfig(kind=kind, noise_rms=1e-4, force_noise_rms=20.0, quantise=True, **plant)
    wrapped, bare = make_rig(cfg, 1e-3), make_rig(cfg, 1e-3)
    assert isinstance(wrapped, Rig)
    assert wrapped.kind_code == {"first-order": FIRST_ORDER, "servo-hydraulic": SERVO_HYDRAULIC,
                                 "benchmark": BENCHMARK}[kind]
    r = 0.05 * np.sin(np.linspace(0, 6, 300)) + 0.01 * np.random.default_rng(0).standard_normal(300)
    py = []
    for rk in r:
        py.append((*wrapped.read(), *wrapped.truth()))
        wrapped.write(rk)
    compiled = []
    for rk in r:
        y, F = sim_read(bare.kind_code, bare.state, bare.par, bare.rng)
        tau, k = sim_truth(bare.kind_code, bare.state, bare.par)
        compiled.append((y, F, tau, k))
        sim_write(bare.kind_code, bare.state, bare.par, bare.rng, rk)
    np.testing.assert_array_equal(np.array(py), np.array(compiled))
    np.testing.assert_array_equal(wrapped.state, bare.state)
    np.testing.assert_array_equal(wrapped.rng, bare.rng)
    again = make_rig(cfg, 1e-3)
    y, F = drive(again, r)
    np.testing.assert_array_equal(np.array(py)[:, :2], np.column_stack([y, F]))


def test_rig_description_is_one_line():
    for rig in (first_order_rig(noise_rms=1e-5), servo_rig(kp=400.0)):
        assert "\n" not in rig.description and len(rig.description) > 20
    assert "kp = 400 V/m" in servo_rig(kp=400.0).description


def test_network_rig_without_a_server_names_host_port_and_the_emulator():
    import socket

    with socket.socket() as s:  # a port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(OSError, match=f"127.0.0.1:{port}: connection refused.*eadc rig-emulator --port {port}"):
        make_rig(RigConfig(kind="openfresco-tcp", port=port, connect_timeout=2.0), 1e-3)


def test_unstable_controller_gain_is_refused():
    limit = servo_hydraulic.stability_limit(simulated.parameters(
        RigConfig(kind="servo-hydraulic"), 1e-3)[simulated.PAR_HEADER:])
    assert 1200 < limit < 5000
    with pytest.raises(ConfigError, match="rig.kp = 5000 V/m .* allowed below"):
        servo_rig(kp=5000.0)


# ---- servo-hydraulic rig, Sect. 3 --------------------------------------------

@pytest.fixture(scope="module")
def servo_y_at_half_second():
    """Table displacement at t = 0.5 s under the 0.5 Hz, 0.10 m sine, kp = 400, dt = 1e-5 s."""
    rig = servo_rig(1e-5, kp=400.0)
    _, r = sine(0.10, 0.5, 1e-5, cycles=0.25)
    y, _ = drive(rig, np.append(r, 0.0))
    return y[-1]


@pytest.mark.parametrize("dt", [1e-5, 1e-4, 1e-3])
def test_servo_hydraulic_is_stable_for_sine_and_step(dt, servo_y_at_half_second):
    rig = servo_rig(dt, kp=400.0)
    t, r = sine(0.10, 0.5, dt, cycles=1.0)
    n_step = int(round(1.0 / dt))
    r = np.concatenate([r, np.full(n_step, 0.05)])
    y, F = drive(rig, r)
    assert np.all(np.isfinite(y)) and np.all(np.isfinite(F)) and np.all(np.isfinite(rig.state))
    tracking = y[:t.size] - r[:t.size]
    assert np.max(np.abs(tracking)) < 0.02
    step = y[t.size:]
    assert np.max(step) < 0.05 * 1.02  # a lag, not an underdamped oil column
    assert step[-1] == pytest.approx(0.05, rel=0.06)
    # the same motion whatever the control period (the ZOH shifts it by dt/2 only)
    assert y[int(round(0.5 / dt))] == pytest.approx(servo_y_at_half_second, abs=5e-4)


def test_servo_hydraulic_survives_any_finite_command():
    rig = servo_rig(1e-3, kp=800.0)
    r = np.tile([1e6, -1e6], 1000)
    y, F = drive(rig, r)
    s = rig.state[simulated.STATE_HEADER:]
    assert np.all(np.isfinite(y)) and np.all(np.isfinite(F)) and np.all(np.isfinite(s))
    assert abs(s[servo_hydraulic.SPOOL]) < 1.1
    assert abs(s[servo_hydraulic.P_LOAD]) < 1.1 * servo_hydraulic.ACTUATOR["supply_pressure"]


def test_higher_kp_lowers_the_time_constant_as_in_tests_a_and_b():
    dt = 1e-3
    identified = {}
    for kp in (400.0, 800.0):
        cfg = RigConfig(kind="servo-hydraulic", kp=kp)
        tau_lin, k_lin = equivalent_first_order(cfg, dt, 0.5)
        rig = make_rig(cfg, dt)
        t, r = sine(0.10, 0.5, dt, cycles=3)
        y, _ = drive(rig, r)
        keep = t >= 2.0
        identified[kp] = first_order_fit(t[keep], r[keep], y[keep], 0.5, dt), (tau_lin, k_lin)
    (tau_a, k_a), (lin_tau_a, lin_k_a) = identified[400.0]
    (tau_b, k_b), (lin_tau_b, lin_k_b) = identified[800.0]
    assert 0.040 <= tau_a <= 0.050 and 0.040 <= lin_tau_a <= 0.050
    assert 0.020 <= tau_b <= 0.025 and 0.020 <= lin_tau_b <= 0.025
    assert tau_b < tau_a and lin_tau_b < lin_tau_a
    for k in (k_a, k_b, lin_k_a, lin_k_b):
        assert 0.95 <= k <= 1.0
    # the linearisation underestimates the lag a little (load on the sqrt flow law)
    assert lin_tau_a == pytest.approx(tau_a, rel=0.2)
    assert lin_tau_b == pytest.approx(tau_b, rel=0.2)


def test_small_signal_lag_matches_the_linearisation():
    dt = 1e-3
    for kp in (400.0, 800.0):
        cfg = RigConfig(kind="servo-hydraulic", kp=kp, specimen="spring")
        rig = make_rig(cfg, dt)
        t, r = sine(0.005, 1.0, dt, cycles=4)
        y, _ = drive(rig, r)
        keep = t >= 2.0
        tau, k = first_order_fit(t[keep], r[keep], y[keep], 1.0, dt)
        tau_lin, k_lin = equivalent_first_order(cfg, dt, 1.0)
        assert tau == pytest.approx(tau_lin, rel=0.05)
        assert k == pytest.approx(k_lin, rel=0.02)


def test_truth_is_the_equivalent_first_order_at_the_reference_frequency():
    cfg = RigConfig(kind="servo-hydraulic", kp=800.0)
    rig = make_rig(cfg, 1e-3)
    assert rig.truth() == pytest.approx(equivalent_first_order(cfg, 1e-3, 1.0), rel=1e-12)
    rig.set_reference_frequency(0.5)
    assert rig.truth() == pytest.approx(equivalent_first_order(cfg, 1e-3, 0.5), rel=1e-12)
    assert servo_hydraulic.oil_column_frequency(rig.par[simulated.PAR_HEADER:]) > 40.0


@pytest.mark.parametrize("amplitude", [0.05, 0.10])
def test_bouc_wen_isolator_has_the_papers_equivalent_stiffness(amplitude):
    dt, f = 1e-3, 0.5
    cfg = RigConfig(kind="servo-hydraulic", kp=800.0, specimen="bouc-wen")
    _, k_lin = equivalent_first_order(cfg, dt, f)
    rig = make_rig(cfg, dt)
    t, r = sine(amplitude / k_lin, f, dt, cycles=3)
    y, F = drive(rig, r)
    last = t >= 1.0 / f * 2
    y, F = y[last], F[last]
    assert np.max(np.abs(y)) == pytest.approx(amplitude, rel=0.03)
    k_secant = (F.max() - F.min()) / (y.max() - y.min())
    assert k_secant == pytest.approx(800e3, rel=0.15)
    assert 40e3 * amplitude / 0.05 * 0.8 < F.max() < 80e3 * amplitude / 0.05 * 1.1
    dissipated = np.sum(0.5 * (F[1:] + F[:-1]) * np.diff(y))  # loop area, J
    assert dissipated > 0
    damping_ratio = dissipated / (2 * np.pi * k_secant * (0.5 * (y.max() - y.min())) ** 2)
    assert 0.08 < damping_ratio < 0.18


def test_spring_specimen_force_is_stiffness_times_displacement():
    dt, k_s = 1e-3, 500e3
    rig = servo_rig(dt, kp=800.0, specimen="spring", spring_stiffness=k_s,
                    noise_rms=1e-5, force_noise_rms=10.0)
    t, r = sine(0.05, 0.1, dt, cycles=1)
    y, F = drive(rig, r)
    slope = np.dot(y, F) / np.dot(y, y)
    assert slope == pytest.approx(k_s, rel=2e-3)
    assert np.std(F - k_s * y) < 15.0  # force noise plus k_s times the y noise

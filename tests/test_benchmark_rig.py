"""The RTHS benchmark plant (Silva et al. 2020) as a simulated rig: its transfer
function against the benchmark's published checks, the exact ZOH rig
against the continuous plant and a scipy state-space reference, the
specimen force, the truth, bad parameters, and the preset in the loop."""
import math

import numpy as np
import pytest
from scipy import signal

from engine.config import ConfigError, RigConfig
from engine.presets import build_config
from engine.rigs import BENCHMARK, make_rig, sim_response
from engine.rigs import benchmark, simulated
from engine.run import Run

NOMINAL = dict(gain=1.0261, a1b0=2.1283e13, a2=4.2297e6, a3=3.3, b1=425.0, b2=9.9976e4,
               m_e=29.13, k_e=1.19e6, zeta_e=0.0097)


def transfer_function(gain, a1b0, a2, a3, b1, b2, m_e, k_e, zeta_e):
    """num, den of G(s) written out from DESIGN.md, independent of the rig's code."""
    c_e = 2 * zeta_e * math.sqrt(k_e * m_e)
    actuator = np.polyadd(np.polymul([1, a3], [m_e, c_e, k_e]), [a2, 0])
    return [gain * a1b0], np.polyadd(np.polymul([1, b1, b2], actuator), [a1b0])


def G(f, **perturbed):
    num, den = transfer_function(**{**NOMINAL, **perturbed})
    return signal.freqs(num, den, worN=[2 * np.pi * f])[1][0]


def phase_delay_ms(g, f):
    return -np.angle(g) / (2 * np.pi * f) * 1e3


def steady_response(rig, f, dt, settle=4.0, cycles=2):
    """Complex gain of the sampled y_k against the held command r_k = A sin(w t_k),
    from a least-squares fit over whole cycles after the transients died out."""
    w, amplitude = 2 * np.pi * f, 0.05
    t = np.arange(int(round((settle + cycles / f) / dt))) * dt
    y, F = sim_response(rig.kind_code, rig.state, rig.par, rig.rng, amplitude * np.sin(w * t))
    sel = t >= settle
    X = np.column_stack([np.sin(w * t), np.cos(w * t)])[sel]
    c = np.linalg.lstsq(X, y[sel], rcond=None)[0]
    return complex(c[0], c[1]) / amplitude


def test_transfer_function_has_the_benchmarks_dc_gain_and_delays():
    p = make_rig(RigConfig(kind="benchmark"), 1e-3).par[simulated.PAR_HEADER:]
    assert benchmark.response(p, 0.0).real == pytest.approx(1.0075, abs=5e-5)
    assert G(0.0).real == pytest.approx(1.0075, abs=5e-5)
    assert p[benchmark.C_E] == pytest.approx(114.2, abs=0.05)
    for f, delay in [(0.5, 25.05), (1.0, 24.96), (2.0, 24.63)]:
        g = benchmark.response(p, 2 * np.pi * f)
        assert g == pytest.approx(G(f), rel=1e-12)
        assert phase_delay_ms(g, f) == pytest.approx(delay, abs=0.005)


@pytest.mark.parametrize("dt", [1e-4, 1e-3, 2e-3])
@pytest.mark.parametrize("f", [0.5, 2.0])
def test_discrete_rig_is_the_exact_zero_order_hold_of_the_plant(dt, f):
    rig = make_rig(RigConfig(kind="benchmark"), dt)
    assert rig.kind_code == BENCHMARK
    H = steady_response(rig, f, dt)
    # reference: scipy's own realisation of the transfer function, held
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete(signal.tf2ss(*transfer_function(**NOMINAL)), dt, method="zoh")
    z = np.exp(2j * np.pi * f * dt)
    reference = (Cd @ np.linalg.solve(z * np.eye(Ad.shape[0]) - Ad, Bd) + Dd)[0, 0]
    assert H == pytest.approx(reference, rel=1e-8)
    # and the continuous plant, seen through the hold: half a step later
    assert abs(H) == pytest.approx(abs(G(f)), rel=1e-4)
    assert phase_delay_ms(H, f) == pytest.approx(phase_delay_ms(G(f), f) + dt / 2 * 1e3, abs=0.005)


def test_delay_at_1_hz_through_a_1_ms_hold_reads_25_46_ms():
    dt = 1e-3
    H = steady_response(make_rig(RigConfig(kind="benchmark"), dt), 1.0, dt)
    assert phase_delay_ms(H, 1.0) == pytest.approx(25.46, abs=0.01)


def test_specimen_force_is_stiffness_and_damping_of_the_displacement():
    dt, f = 1e-4, 2.0
    rig = make_rig(RigConfig(kind="benchmark"), dt)
    t = np.arange(int(3.0 / dt)) * dt
    y, F = sim_response(rig.kind_code, rig.state, rig.par, rig.rng, 0.05 * np.sin(2 * np.pi * f * t))
    sel = slice(int(2.0 / dt), -1)
    v = (np.roll(y, -1) - np.roll(y, 1)) / (2 * dt)  # central differences of the measured y
    (k_e, c_e), *_ = np.linalg.lstsq(np.column_stack([y[sel], v[sel]]), F[sel], rcond=None)
    assert k_e == pytest.approx(1.19e6, rel=1e-6)
    assert c_e == pytest.approx(2 * 0.0097 * math.sqrt(1.19e6 * 29.13), rel=1e-3)


@pytest.mark.parametrize("f_ref", [0.5, 2.0])
def test_truth_is_the_first_order_lag_the_simulated_response_shows(f_ref):
    dt = 1e-4
    rig = make_rig(RigConfig(kind="benchmark"), dt)
    rig.set_reference_frequency(f_ref)
    tau, k = rig.truth()
    H = steady_response(make_rig(RigConfig(kind="benchmark"), dt), f_ref, dt)
    w = 2 * np.pi * f_ref
    tau_sim = math.tan(-np.angle(H) - w * dt / 2) / w  # less the hold's half step
    assert tau == pytest.approx(tau_sim, abs=2e-6)
    assert k == pytest.approx(abs(H) * math.hypot(1, w * tau), rel=1e-4)
    assert 0.024 < tau < 0.027 and 1.0 < k < 1.03


def test_a_perturbed_plant_is_simulated_with_its_own_parameters():
    dt, f = 1e-3, 2.0
    perturbed = dict(a2=1.3 * NOMINAL["a2"], k_e=0.5 * NOMINAL["k_e"], zeta_e=0.05)
    H = steady_response(make_rig(RigConfig(kind="benchmark", benchmark=perturbed), dt), f, dt)
    assert abs(H) == pytest.approx(abs(G(f, **perturbed)), rel=1e-4)
    assert phase_delay_ms(H, f) == pytest.approx(phase_delay_ms(G(f, **perturbed), f) + 0.5, abs=0.005)
    assert abs(phase_delay_ms(H, f) - phase_delay_ms(G(f), f) - 0.5) > 1.0  # not the nominal plant


def test_an_unstable_parameter_set_is_refused_with_the_pole():
    with pytest.raises(ConfigError, match=r"rig.benchmark: .* unstable \(pole at [0-9.e+-]+ [+-] .*j rad/s\)"):
        make_rig(RigConfig(kind="benchmark", benchmark={"a1b0": 1e15}), 1e-3)


def test_an_out_of_range_parameter_names_its_key_and_range():
    with pytest.raises(ConfigError, match=r"rig.benchmark.m_e = -1.*0 < rig.benchmark.m_e <= 100000 "
                                          r"\(moving mass m_e, kg\)"):
        build_config("benchmark", sets=["rig.benchmark.m_e=-1"])
    with pytest.raises(ConfigError, match="unknown key: rig.benchmark takes gain, a1b0"):
        build_config("benchmark", sets=["rig.benchmark.mass=30"])


def test_noise_and_quantisation_apply_as_on_the_other_rigs():
    dt = 1e-3
    quiet = make_rig(RigConfig(kind="benchmark"), dt)
    noisy = make_rig(RigConfig(kind="benchmark", noise_rms=1e-4, force_noise_rms=5.0, seed=3), dt)
    r = 0.02 * np.sin(np.arange(3000) * dt * 2 * np.pi)
    y0, F0 = sim_response(quiet.kind_code, quiet.state, quiet.par, quiet.rng, r)
    y1, F1 = sim_response(noisy.kind_code, noisy.state, noisy.par, noisy.rng, r)
    assert np.std(y1 - y0) == pytest.approx(1e-4, rel=0.1)
    assert np.std(F1 - F0) == pytest.approx(5.0, rel=0.1)


def test_benchmark_preset_runs_and_eadc_tracks():
    # the default rig.seed (7); some seeds trip at the start-up (docs/benchmark-and-ats.md)
    run = Run(build_config("benchmark"), out_dir=None)
    status = run.execute()
    assert status["state"] == "completed", status
    m = run.metrics
    assert m["tau_true"] == pytest.approx(0.02545, abs=1e-5)  # equivalent lag at the test's 2 Hz
    assert m["nrms_pct"] < 4 and abs(m["delay_ms"]) < 3
    none = Run(build_config("benchmark", sets=["compensator.kind=none"]), out_dir=None)
    assert none.execute()["state"] == "completed"
    assert none.metrics["nrms_pct"] > 25 and 20 < none.metrics["delay_ms"] < 30

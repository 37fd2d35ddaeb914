"""The maRTHS benchmark's models (engine/marths/) against the benchmark's own
numbers (issue 21, item 8): the condensed frame, the coupler map, the control
plant, the numerical substructure and the evaluation criteria."""
import numpy as np
import pytest

from engine.marths import (
    criteria,
    frame,
    geometry,
    newmark,
    plant,
    reference,
    substructure,
    trial,
)

DT = 1 / 1024


# --- the physical frame ---------------------------------------------------

def test_frame_condensed_to_x_theta_has_the_benchmarks_K_and_M():
    f = frame.build()
    np.testing.assert_allclose(f.K, [[2.32412e6, 8.61232e5], [8.61232e5, 1.08595e6]], rtol=5e-6)
    np.testing.assert_allclose(f.M, np.diag([7.68545, 0.809495]), rtol=1e-6, atol=0)


def test_frame_frequencies_are_70_8_and_191_4_hz():
    np.testing.assert_allclose(frame.build().frequencies(), [70.8, 191.4], atol=0.05)


def test_frame_damping_is_5_percent_in_both_modes():
    f = frame.build()
    w2, phi = np.linalg.eig(np.linalg.solve(f.M, f.K))
    for i in range(2):
        p = phi[:, i].real
        zeta = (p @ f.C @ p) / (2 * np.sqrt(w2[i].real) * (p @ f.M @ p))
        assert zeta == pytest.approx(0.05, rel=1e-4)


def test_frame_static_restoring_force_is_the_condensed_stiffness():
    # at rest the condensed rotations carry no moment: F = K u on (X, theta_1), 0 on theta_2
    f = frame.build()
    u = np.array([2e-3, -1.5e-3])
    force = f.restoring_force(u, np.zeros(2), np.zeros(2))
    np.testing.assert_allclose(force[:2], f.K @ u, rtol=1e-9)
    assert abs(force[2]) < 1e-9 * np.abs(force[:2]).max()


# --- the coupler ----------------------------------------------------------

def test_coupler_map_is_x_plus_minus_0_127_theta():
    np.testing.assert_allclose(geometry.JACOBIAN, [[1, 0.127], [1, -0.127]], atol=1e-6)
    np.testing.assert_allclose(np.degrees(geometry.ALPHA), [-25.4633, 25.4633])


def test_coupler_map_and_its_inverse_compose_to_identity():
    rng = np.random.default_rng(1)
    q = rng.normal(scale=[5e-3, 5e-3], size=(50, 2)).T
    np.testing.assert_allclose(geometry.dofs(geometry.strokes(q)), q, atol=1e-15)
    np.testing.assert_allclose(geometry.strokes(geometry.dofs(q)), q, atol=1e-15)
    np.testing.assert_allclose(geometry.dofs_exact(geometry.strokes_exact(q)), q, atol=1e-15)


def test_exact_coupler_map_linearises_to_the_jacobian():
    h = 1e-7
    J = np.column_stack([(geometry.strokes_exact(h * e) - geometry.strokes_exact(-h * e)) / (2 * h)
                         for e in np.eye(2)])
    np.testing.assert_allclose(J, geometry.JACOBIAN, atol=1e-8)


def test_actuator_forces_map_to_x_force_and_theta_moment():
    F = 1000.0
    # pushing together: the X force of both, no moment
    np.testing.assert_allclose(geometry.dof_forces(np.array([F, F])), [2 * F, 0.0], atol=1e-9)
    # pushing against each other: a moment of 2 x 0.127 m x F
    np.testing.assert_allclose(geometry.dof_forces(np.array([F, -F])), [0.0, 2 * 0.127 * F], rtol=1e-5)
    # virtual work: f . dxa = (J^T f) . dq with the exact map's small displacement
    dq = np.array([1e-6, 2e-6])
    f = np.array([300.0, -700.0])
    assert f @ geometry.strokes_exact(dq) == pytest.approx(geometry.dof_forces(f) @ dq, rel=1e-5)


# --- the control plant ----------------------------------------------------

def test_plant_dc_gains_are_the_benchmarks():
    np.testing.assert_allclose(plant.dc_gains(plant.NOMINAL), [[0.864, 0.131], [0.140, 0.926]], atol=5e-4)


@pytest.mark.parametrize("entry", plant.ENTRIES)
def test_every_plant_entry_has_the_frame_poles(entry):
    _, poles, _ = plant.NOMINAL.entries()[entry]
    for p in ((-50 + 63j) * 2 * np.pi, (-50 - 63j) * 2 * np.pi):
        assert np.min(np.abs(poles - p)) < 1e-9


def test_realised_plant_has_the_nominal_poles_and_dc_gain():
    A, B, C, D = plant.continuous(plant.NOMINAL)
    hz = np.sort_complex(np.round(np.linalg.eigvals(A) / (2 * np.pi), 6))
    # four entries: H11, H21 (2.65, 40 Hz) and H12, H22 (3.5, 18.5 Hz), each with the frame pair
    expected = np.sort_complex(np.array(
        [-2.65, -40, -2.65, -40, -3.5, -18.5, -3.5, -18.5] + [-50 + 63j, -50 - 63j] * 4, dtype=complex))
    np.testing.assert_allclose(hz, expected, atol=1e-6)
    np.testing.assert_allclose(-C @ np.linalg.solve(A, B) + D, plant.dc_gains(plant.NOMINAL), rtol=1e-9)
    Ad, Bd, Cd, Dd = plant.discrete(plant.NOMINAL, DT)
    def rounded(z):
        return np.sort_complex(np.round(z, 9))
    np.testing.assert_allclose(rounded(np.linalg.eigvals(Ad)), rounded(np.exp(np.linalg.eigvals(A) * DT)), atol=1e-8)
    np.testing.assert_allclose(Cd @ np.linalg.solve(np.eye(Ad.shape[0]) - Ad, Bd) + Dd,
                               plant.dc_gains(plant.NOMINAL), rtol=1e-8)


def test_plant_draws_are_reproducible_by_seed_and_differ_across_seeds():
    assert plant.draw(3) == plant.draw(3)
    draws = [plant.draw(s) for s in range(1, 6)]
    assert len({d.h1_zeros for d in draws}) == 5
    assert all(d != plant.NOMINAL for d in draws)


@pytest.mark.parametrize("seed", range(1, 11))
def test_every_draw_keeps_the_nominal_dc_gain(seed):
    drawn = plant.draw(seed)
    np.testing.assert_allclose(plant.dc_gains(drawn), plant.dc_gains(plant.NOMINAL), rtol=1e-4)
    # while its poles did move
    assert drawn.frame_pole != plant.NOMINAL.frame_pole


def test_draws_spread_each_group_by_its_coefficient():
    n = 600
    draws = [plant.draw(s) for s in range(n)]
    nominal = plant.NOMINAL

    def spread(get):
        return np.std([get(d) / get(nominal) - 1 for d in draws])

    for get, c in [(lambda p: p.h1_zeros[0], 0.055), (lambda p: p.h1_zeros[1], 0.055),
                   (lambda p: p.h1_poles[0], 0.06), (lambda p: p.h1_poles[1], 0.06),
                   (lambda p: p.h12_zero, 0.03), (lambda p: p.h22_zero, 0.03),
                   (lambda p: p.h2_poles[0], 0.03), (lambda p: p.h2_poles[1], 0.03),
                   (lambda p: p.frame_pole.real, 0.05), (lambda p: p.frame_pole.imag, 0.05)]:
        assert spread(get) == pytest.approx(c, rel=0.12)


def test_plant_measurement_noise_quantisation_and_volts():
    rig = plant.Plant(seed=7)
    ys = np.array([rig.step(np.zeros(2))[0] for _ in range(4000)])
    # Band-Limited White Noise of power 1.5e-7 mm^2 s at dt: RMS sqrt(1.5e-7 / dt) mm
    np.testing.assert_allclose(ys.std(axis=0), np.sqrt(1.5e-7 * 1024) * 1e-3, rtol=0.05)
    q = 2.0 ** -18 * 1e-3
    np.testing.assert_allclose(ys / q, np.round(ys / q), atol=1e-6)
    lo, hi = plant.command_limits()
    np.testing.assert_allclose(plant.volts(hi), [3.8, 3.8])
    np.testing.assert_allclose(plant.volts(lo), [-3.8, -3.8])
    # 1 mm on actuator 1 is (1 / 1.053 - 0.0092) / 7.4921 V
    assert plant.volts(np.array([1e-3, 0.0]))[0] == pytest.approx((1 / 1.053 - 0.0092) / 7.4921)


def test_plant_steps_to_the_dc_gain_without_noise():
    rig = plant.Plant(seed=None, quantise=False)
    for _ in range(6 * 1024):
        y, _ = rig.step(np.array([1e-3, 0.0]))
    np.testing.assert_allclose(y, 1e-3 * plant.dc_gains(plant.NOMINAL)[:, 0], rtol=1e-4)


# --- Newmark, the substructure and the reference ---------------------------

def test_newmark_average_acceleration_keeps_amplitude_and_has_its_period_error():
    w = 2 * np.pi * 50.0
    nm = newmark.Newmark(np.array([[w * w]]), np.eye(1), np.zeros((1, 1)), np.ones(1), DT)
    nm.u[:] = 1.0
    nm.a[:] = -w * w
    u = np.array([nm.step(0.0)[0] for _ in range(2000)])
    # no numerical damping, and the discrete frequency 2 arctan(w dt / 2) / dt
    assert np.abs(u).max() == pytest.approx(1.0, rel=1e-3)
    wd = 2 * np.arctan(w * DT / 2)
    np.testing.assert_allclose(u, np.cos(wd * np.arange(1, 2001)), atol=1e-9)


def test_numerical_substructure_first_frequencies():
    f = substructure.Numerical(DT).frequencies()
    np.testing.assert_allclose(np.round(f[:3], 2), [2.23, 12.75, 26.28])


def test_numerical_substructure_is_the_reference_minus_the_partition_at_27_29_21():
    KR, MR, _ = reference.matrices()
    KN, MN, _, _ = substructure.matrices()
    KP, MP, _ = substructure.partition()
    at = np.array([27, 29, 21]) - 1
    changed = np.argwhere(KN != KR)
    assert {tuple(i) for i in changed} <= {(a, b) for a in at for b in at}
    np.testing.assert_allclose(KR[np.ix_(at, at)] - KN[np.ix_(at, at)], KP, rtol=1e-12)
    # the mass only at DOF 27, by the script's (785e3 kg/m^3) 902.5 kg
    diff = MR - MN
    assert np.count_nonzero(diff) == 1
    assert diff[26, 26] == pytest.approx(902.527, abs=1e-3) == MP[0, 0]


def test_reference_structure_rayleigh_damping_is_5_percent_at_its_two_frequencies():
    for w in reference.RAYLEIGH_W:
        K, M = np.array([[w * w]]), np.eye(1)
        C = reference.rayleigh(K, M, reference.RAYLEIGH_W, 0.05)
        assert C[0, 0] / (2 * w) == pytest.approx(0.05)


def test_physical_restoring_force_pushes_the_numerical_substructure_back():
    # from rest: a restoring force of the physical part along +X moves X back, a
    # restoring moment about +theta moves theta back (the FE rotation is -theta)
    x, _ = substructure.Numerical(DT).step(0.0, np.array([1e3, 0.0, 0.0]))
    _, theta = substructure.Numerical(DT).step(0.0, np.array([0.0, 1e3, 0.0]))
    assert x < 0 and theta < 0
    # the ground pushes the structure the other way
    x, _ = substructure.Numerical(DT).step(1.0, np.zeros(3))
    assert x < 0


# --- the criteria -----------------------------------------------------------

def _signal(n=4096, seed=0):
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    return np.sin(2 * np.pi * 1.3 * t) + 0.3 * np.sin(2 * np.pi * 4.1 * t) + 0.05 * rng.standard_normal(n)


def test_finddelay_finds_a_delay_of_3_samples_either_way():
    x = _signal()
    y = np.r_[np.zeros(3), x[:-3]]
    assert criteria.finddelay(x, y) == 3
    assert criteria.finddelay(y, x) == -3
    assert criteria.finddelay(x, x) == 0
    assert criteria.finddelay(x, np.zeros_like(x)) == 0


def test_criteria_on_signals_with_known_answers():
    n = 4096
    xt = np.vstack((_signal(n, 1), _signal(n, 2)))
    xm = np.vstack((np.r_[np.zeros(3), xt[0, :-3]], 1.1 * xt[1]))
    q = np.vstack((_signal(n, 3), 0.01 * _signal(n, 4)))
    t = criteria.Trial(fs=1024, xa_t=xt, xa_m=xm, q_hat=0.95 * q, q_num=q, volts=np.zeros((2, n)),
                       q_ref=q + 0.02 * np.max(np.abs(q), axis=1, keepdims=True),
                       storeys_num=np.vstack([q, q]), storeys_ref=np.vstack([q, q]) * 0.5)
    J = criteria.evaluate(t)
    assert J["J1"] == [3 / 1024, 0.0] == J["J4"]
    assert J["J2"][1] == pytest.approx(10.0)
    assert J["J3"][1] == pytest.approx(10.0)
    np.testing.assert_allclose(J["J5"], [5.0, 5.0])
    np.testing.assert_allclose(J["J6"], [5.0, 5.0])
    # a constant offset has no NRMS (std removes it) but a peak error
    np.testing.assert_allclose(J["J7"], 100 * np.std(0.95 * q - q, axis=1) / np.std(q + 1, axis=1), rtol=1e-9)
    assert all(j > 2.0 for j in J["J9"])
    np.testing.assert_allclose(J["J8"], [100.0] * 4)
    np.testing.assert_allclose(J["J10"], [100.0] * 4)


def test_a_target_at_rest_has_no_nrms_and_no_warning():
    """A record's quiet start (Kobe's first 2 s) gives a target that never
    moves: NaN, as the one-actuator metrics, not a division by zero."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(criteria.nrms_pct(np.full(8, 1e-6), np.zeros(8)))
        assert np.isnan(criteria.peak_pct(np.full(8, 1e-6), np.zeros(8)))
    assert criteria.nrms_pct(np.array([0.0, 2.0]), np.array([0.0, 1.0])) == pytest.approx(100.0)


def test_realizable_is_an_or_over_all_trials_and_actuators():
    ok = np.full((2, 10), 1.0)
    one_actuator = ok.copy()
    one_actuator[0, 5] = 3.9
    assert criteria.realizable([ok, ok])
    # the original's AND of both actuators, reset by a later clean trial, would pass these
    assert not criteria.realizable([one_actuator, ok])
    assert not criteria.realizable([ok, -one_actuator])


# --- one closed-loop trial -------------------------------------------------------

@pytest.mark.slow
def test_decentralised_eadc_tracks_el_centro_better_than_no_compensation():
    xg = trial.ground_motion("el-centro")[:12 * 1024]   # the benchmark's own, embedded: runs on every machine
    none = criteria.evaluate(trial.simulate(xg, "none", with_reference=False).trial)
    result = trial.simulate(xg, "eadc", seed=2, with_reference=False)
    eadc = criteria.evaluate(result.trial)
    for i in range(2):
        assert eadc["J2"][i] < none["J2"][i] / 3
        assert eadc["J1"][i] < none["J1"][i]
    assert criteria.realizable([result.trial.volts])
    assert np.all(np.isfinite(result.tau_hat[:, :-1])) and np.all(result.k_hat[:, :-1] > 0.5)


def test_with_perfect_actuators_the_tracking_criteria_are_zero(ground_motions):
    # the loop's plumbing: strokes -> DOFs -> forces -> substructure -> strokes
    # loses nothing; what is left against the reference is the models' difference
    xg = trial.el_centro(ground_motions / "I-ELC180.AT2")[:1024]
    J = criteria.evaluate(trial.simulate(xg, "none", ideal=True).trial)
    for name in ("J1", "J2", "J3", "J5", "J6"):
        np.testing.assert_allclose(J[name], 0.0, atol=1e-9)
    assert all(j > 0.1 for j in J["J7"])


# --- the coupled EADC (engine/marths/coupled.py) -----------------------------

TRUE_TAU = np.array([0.015, 0.030])
TRUE_K = np.array([[0.90, 0.15], [0.12, 0.85]])


def _commands(n, seed=0, hz=20.0):
    """Two independent band-limited (``hz``) random commands, m."""
    from scipy import signal as sps
    b, a = sps.butter(2, hz / 512)
    rng = np.random.default_rng(seed)
    return sps.lfilter(b, a, 5e-3 * rng.standard_normal((2, n)), axis=1)


def _coupled_plant(r, tau=TRUE_TAU, K=TRUE_K, noise=0.0, seed=1):
    """The known linear 2 x 2 lag plant y = K z, tau_j z_j' + z_j = r_j, by
    eq. (3)'s forward difference, written here apart from coupled.model."""
    n = r.shape[1]
    z = np.zeros(2)
    y = np.zeros((2, n))
    rng = np.random.default_rng(seed)
    for k in range(1, n):
        z = z + DT / tau * (r[:, k - 1] - z)
        y[:, k] = K @ z + noise * rng.standard_normal(2)
    return y


class _FilterpyCoupled:
    """The coupled EKF on filterpy's ExtendedKalmanFilter, its f, A, h and H
    written out here from the model in coupled's docstring."""

    def __init__(self, s, x0, P0):
        from filterpy.kalman import ExtendedKalmanFilter

        dt = s.dt

        class _EKF(ExtendedKalmanFilter):
            def predict_x(self, u=0):
                x = self.x[:, 0].copy()
                x[0] = x[0] + dt / x[2] * (u[0] - x[0])
                x[1] = x[1] + dt / x[3] * (u[1] - x[1])
                self.x = x.reshape(-1, 1)

        self.ekf = _EKF(dim_x=8, dim_z=2)
        self.ekf.x = x0.reshape(-1, 1).copy()
        self.ekf.P = P0.copy()
        qz, qt, qk = s.Q
        self.ekf.Q = np.diag([qz, qz, qt, qt, qk, qk, qk, qk])
        self.ekf.R = s.R * s.model_error * np.eye(2)   # the sensors' noise times the model's error
        self.dt = dt

    def step(self, r_prev, y):
        x = self.ekf.x[:, 0]
        F = np.eye(8)
        F[0, 0] = 1 - self.dt / x[2]
        F[1, 1] = 1 - self.dt / x[3]
        F[0, 2] = self.dt * (x[0] - r_prev[0]) / x[2] ** 2
        F[1, 3] = self.dt * (x[1] - r_prev[1]) / x[3] ** 2
        self.ekf.F = F

        def H(x):
            x = x[:, 0]
            return np.array([[x[4], x[5], 0, 0, x[0], x[1], 0, 0],
                             [x[6], x[7], 0, 0, 0, 0, x[0], x[1]]])

        def h(x):
            x = x[:, 0]
            return np.array([[x[4] * x[0] + x[5] * x[1]], [x[6] * x[0] + x[7] * x[1]]])

        self.ekf.predict(u=r_prev)
        self.ekf.update(y.reshape(-1, 1), HJacobian=H, Hx=h)
        return self.ekf.x[:, 0]


def test_coupled_ekf_matches_a_filterpy_reference_on_a_noisy_2x2_lag_plant():
    from engine.marths import coupled

    n = 2000
    r = _commands(n)
    y = _coupled_plant(r, noise=1e-5)
    s = coupled.Settings(dt=DT, R=1e-10, min_excitation=0.0)
    x, P = coupled.initial_state(0.01, np.eye(2))
    ref = _FilterpyCoupled(s, x, P)
    for k in range(1, n):
        flags = coupled.ekf_step(x, P, s, r[:, k - 1], y[:, k])
        x_ref = ref.step(r[:, k - 1], y[:, k])
        assert flags == 0
        np.testing.assert_allclose(x, x_ref, rtol=1e-10, atol=1e-13)


def test_coupled_ekf_converges_to_the_lags_and_the_gain_matrix_of_a_noise_free_plant():
    from engine.marths import coupled

    n = 8 * 1024
    r = _commands(n, seed=3)
    y = _coupled_plant(r)
    s = coupled.Settings(dt=DT, R=1e-12, min_excitation=0.0)
    x, P = coupled.initial_state(0.01, np.eye(2))
    for k in range(1, n):
        coupled.ekf_step(x, P, s, r[:, k - 1], y[:, k])
    np.testing.assert_allclose(x[coupled.TAU], TRUE_TAU, rtol=1e-3)
    np.testing.assert_allclose(x[coupled.K].reshape(2, 2), TRUE_K, atol=1e-3)


def test_coupled_compensator_inverts_K_and_falls_back_to_the_diagonal_when_near_singular():
    from engine.marths import coupled

    d = np.array([2e-3, 1e-3])
    w, used = coupled.lagged_targets(TRUE_K, d)
    assert used
    np.testing.assert_allclose(TRUE_K @ w, d, rtol=1e-12)
    # a near-singular estimate (cond ~ 4e3): its inverse would ask for 1000 x the stroke
    near = np.array([[0.5, 0.5], [0.5, 0.5001]])
    assert np.abs(np.linalg.solve(near, d)).max() > 5.0
    w, used = coupled.lagged_targets(near, d)
    assert not used
    np.testing.assert_allclose(w, d / np.diag(near))
    # and a diagonal at the floor is not inverted either
    w, used = coupled.lagged_targets(np.array([[0.005, 0.0], [0.0, 1.0]]), d)
    assert not used and np.abs(w).max() <= d.max() / 0.01


def test_coupled_eadc_tracks_the_coupled_plant_where_the_decentralised_one_cannot():
    # with the coupled plant's true K and tau (no estimation), K^-1 then eq. (19)
    # leaves a far smaller error than eq. (19) with each actuator's own K_ii
    from engine.compensator import compensate
    from engine.compensator import make as make_compensator
    from engine.config import EadcCompensator
    from engine.marths import coupled

    n = 4096
    d = _commands(n, seed=5, hz=3.0)
    errors = {}
    for mode in ("coupled", "decentralised"):
        leads = [make_compensator(EadcCompensator(), DT, 1.0) for _ in range(2)]
        z = np.zeros(2)
        y = np.zeros((2, n))
        for k in range(n - 1):
            if mode == "coupled":
                w, _ = coupled.lagged_targets(TRUE_K, d[:, k + 1])
            else:
                w = d[:, k + 1] / np.diag(TRUE_K)
            r = np.array([compensate(leads[j][0], leads[j][1], w[j], y[j, k], TRUE_TAU[j], 1.0, False)[0]
                          for j in range(2)])
            z = z + DT / TRUE_TAU * (r - z)
            y[:, k + 1] = TRUE_K @ z
        errors[mode] = [criteria.nrms_pct(y[i], d[i]) for i in range(2)]
    for i in range(2):
        assert errors["coupled"][i] < errors["decentralised"][i] / 3


# --- the RLS-FIR baseline (engine/marths/rls_fir.py) ------------------------------

def test_rls_with_lambda_1_is_least_squares_from_its_prior():
    from engine.marths import rls_fir

    rng = np.random.default_rng(2)
    Phi = rng.standard_normal((300, 4))
    u = Phi @ np.array([1.0, -0.5, 0.25, 2.0]) + 0.01 * rng.standard_normal(300)
    theta0 = np.array([0.5, 0.0, 0.0, 1.0])
    P0 = 10.0 * np.eye(4)
    theta, P = theta0.copy(), P0.copy()
    for phi, target in zip(Phi, u):
        rls_fir.rls_update(theta, P, phi, target)
    # the batch solution with theta0, P0 as the prior
    A = np.linalg.inv(P0) + Phi.T @ Phi
    np.testing.assert_allclose(theta, np.linalg.solve(A, np.linalg.solve(P0, theta0) + Phi.T @ u), rtol=1e-9)
    np.testing.assert_allclose(P, np.linalg.inv(A), rtol=1e-8, atol=1e-12)


def test_offline_calibration_recovers_a_known_fir_inverse():
    from engine.marths import rls_fir

    n = 2048
    y = _commands(n, seed=7)
    taps = np.array([[3.0, 1.0, -1.0, -2.0], [2.0, 0.5, -0.5, -1.0]])
    # targets that are exactly the FIR of the measured strokes
    xa_t = np.zeros((2, n))
    for i in range(2):
        xa_t[i, 3:] = rls_fir.regressors(y[i]) @ taps[i]
    t = criteria.Trial(fs=1024, xa_t=xa_t, xa_m=y, q_hat=y, q_num=y, volts=np.zeros((2, n)))
    cal = rls_fir.calibrate([t, t])
    np.testing.assert_allclose(cal.theta0, taps, rtol=1e-9)
    for i in range(2):
        Phi = rls_fir.regressors(y[i, 1:])
        np.testing.assert_allclose(cal.P0[i], np.linalg.inv(Phi.T @ Phi), rtol=1e-9)
    with pytest.raises(ValueError, match="compensator 'none'"):
        rls_fir.calibrate([])


def test_rls_fir_commands_the_fir_of_the_targets_and_filters_the_measurement_at_20_hz():
    from scipy import signal as sps

    from engine.marths import rls_fir

    theta0 = np.array([4.0, 1.0, -1.0, -3.0])
    act = rls_fir.Actuator(theta0, np.zeros((4, 4)), DT)   # P0 = 0: not adaptive
    d = _commands(50, seed=8)[0]
    r = [act.command(d[k], 0.0) for k in range(50)]
    hist = np.r_[np.full(3, d[0]), d]
    np.testing.assert_allclose(r, [theta0 @ hist[k + 3::-1][:4] for k in range(50)], rtol=1e-12)
    # the measurement's filter: 4th order (-80 dB/decade), -3 dB at 20 Hz
    b, a = act.filter_y.b, act.filter_y.a
    _, h = sps.freqz(b, a, worN=[20.0, 200.0], fs=1024)
    assert 20 * np.log10(abs(h[0])) == pytest.approx(-3.01, abs=0.02)
    assert len(a) == 5 and 20 * np.log10(abs(h[1])) < -75


def test_a_trial_names_what_rls_fir_needs_and_the_compensators_it_knows():
    with pytest.raises(ValueError, match="calibration"):
        trial.simulate(np.zeros(8), "rls-fir", with_reference=False)
    with pytest.raises(ValueError, match="none, eadc, coupled, rls-fir"):
        trial.simulate(np.zeros(8), "lqr", with_reference=False)


# --- synchronisation --------------------------------------------------------------

def test_sync_is_the_delay_between_the_actuators_tracking_and_shows_in_theta():
    n = 4096
    x = _signal(n, 1)
    xt = np.vstack((x, x))
    # both actuators 2 samples late: in sync; actuator 2 another 3 late: 3 samples out
    xm = np.vstack((np.r_[np.zeros(2), x[:-2]], np.r_[np.zeros(5), x[:-5]]))
    q_num = geometry.dofs(np.vstack((x, 0.5 * x)))
    in_sync = np.vstack((np.r_[np.zeros(2), x[:-2]], np.r_[np.zeros(2), x[:-2]]))
    for xa_m, sync in ((in_sync, 0.0), (xm, 3.0)):
        t = criteria.Trial(fs=1024, xa_t=xt, xa_m=xa_m, q_hat=geometry.dofs(xa_m), q_num=q_num,
                           volts=np.zeros((2, n)))
        J = criteria.evaluate(t)
        assert J["sync"] == [sync]
    assert J["dof_delay"][0] != J["dof_delay"][1]


# --- closed loops with every compensator ------------------------------------------

@pytest.mark.slow
def test_coupled_eadc_and_rls_fir_on_el_centro(ground_motions):
    from engine.marths import rls_fir

    xg = trial.el_centro(ground_motions / "I-ELC180.AT2")[:12 * 1024]
    eadc = criteria.evaluate(trial.simulate(xg, "eadc", seed=2, with_reference=False).trial)
    result = trial.simulate(xg, "coupled", seed=2, with_reference=False)
    coupled = criteria.evaluate(result.trial)
    for i in range(2):
        assert coupled["J2"][i] <= eadc["J2"][i] * 1.05
    assert criteria.realizable([result.trial.volts])
    # the EKF found the coupling: both off-diagonal gains positive, the diagonal near the plant's
    K = result.K_hat[:, :, -2]
    assert K[0, 1] > 0.05 and K[1, 0] > 0.05
    np.testing.assert_allclose(np.diag(K), np.diag(plant.dc_gains(plant.NOMINAL)), rtol=0.2)

    at_one = trial.ground_motion(ground_motions / "I-ELC180.AT2", scale=1.0)
    cal = rls_fir.calibrate(trial.calibration_trials([at_one], scales=(0.6,), seconds=6.0))
    none = criteria.evaluate(trial.simulate(xg, "none", seed=2, with_reference=False).trial)
    fir = trial.simulate(xg, "rls-fir", seed=2, with_reference=False, calibration=cal)
    J = criteria.evaluate(fir.trial)
    for i in range(2):
        assert J["J2"][i] < none["J2"][i] / 2
    assert criteria.realizable([fir.trial.volts])


@pytest.mark.parametrize("seed", [7, 10])
def test_coupled_eadc_keeps_K_through_el_centros_weak_start(ground_motions, seed):
    """The draws of the benchmark's ten on which the coupled EKF, told only the
    sensors' noise, lost K at 1.3-1.8 s (both strokes nearly alike, the record
    still weak) and its inverse asked 113 V and 17 V: with the model's error in
    R (coupled.MODEL_ERROR) the commands stay realizable and K near the plant's."""
    xg = trial.el_centro(ground_motions / "I-ELC180.AT2")[:4 * 1024]
    result = trial.simulate(xg, "coupled", seed=seed, noise_seed=123 + seed, with_reference=False)
    assert criteria.realizable([result.trial.volts]), np.abs(result.trial.volts).max()
    K = result.K_hat[:, :, -2]
    np.testing.assert_allclose(np.diag(K), np.diag(plant.dc_gains(plant.NOMINAL)), rtol=0.3)
    assert np.abs(result.trial.volts).max() < 1.0


@pytest.mark.slow
@pytest.mark.parametrize("compensator", ["eadc", "coupled"])
def test_actuator_1s_own_alpha_synchronises_the_actuators(ground_motions, compensator):
    """Eq. (19)'s alpha per actuator: actuator 1 (tau_hat about 55 ms, its lead's
    pole at alpha / tau_hat = 29 Hz with the paper's 10) lags actuator 2 by
    2-3 samples; with alpha 40 for actuator 1 alone the two are within a sample
    of each other and actuator 1's J2 is halved (El Centro's first 12 s)."""
    xg = trial.el_centro(ground_motions / "I-ELC180.AT2")[:12 * 1024]
    paper = criteria.evaluate(trial.simulate(xg, compensator, with_reference=False).trial)
    own = criteria.evaluate(trial.simulate(xg, compensator, alpha=(40.0, 10.0), with_reference=False).trial)
    assert abs(paper["sync"][0]) >= 2
    assert abs(own["sync"][0]) <= 1
    assert own["J2"][0] < paper["J2"][0] / 2 and own["J2"][1] <= paper["J2"][1]


@pytest.mark.slow
def test_alpha_chosen_offline_on_calibration_trials_leads_actuator_1_more(ground_motions):
    """``alpha.choose`` on calibration trials (El Centro's first 6 s at 0.6,
    not the test's 0.4): the paper's (10, 10) puts the actuators 2 or more
    samples apart; the chosen pair raises actuator 1's alpha (the slower
    actuator, its lead's pole at 29 Hz with 10), keeps them within a sample
    and cuts the mean J2 by a third or more, on the same trials."""
    from engine.marths import alpha

    xg = trial.el_centro(ground_motions / "I-ELC180.AT2", scale=1.0)
    records = alpha.calibration_records([xg], scales=(0.6,), seconds=6.0)
    choice = alpha.choose(records, "coupled", grid=(40.0, 10.0))     # any order: tried upwards
    assert list(choice.scores) == [(10.0, 10.0), (40.0, 10.0), (40.0, 40.0)]   # the coordinate search's order
    paper = choice.scores[(10.0, 10.0)]
    assert paper.out_of_sync == 1 and abs(paper.sync_worst) >= 2
    assert choice.alpha[0] == 40.0
    chosen = choice.scores[choice.alpha]
    assert chosen.out_of_sync == 0 and chosen.j2_mean < paper.j2_mean / 1.5
    assert all(chosen.key() <= s.key() for s in choice.scores.values())


def test_alpha_is_chosen_for_an_eadc_only():
    from engine.marths import alpha

    with pytest.raises(ValueError, match="compensator must be 'eadc' or 'coupled', not 'rls-fir'"):
        alpha.choose([np.zeros(8)], "rls-fir")

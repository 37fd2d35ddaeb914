"""The servo-hydraulic rig: the isolator shear-test machine of the paper's Sect. 3.

A richer plant than the estimator's first-order model (1), so the EKF faces
the mismatch a real test faces (Fig. 1, Fig. 11 with the feedback action only):

    controller  u = kp (r - y), clipped to +-U_MAX                  [V]
    servo-valve x_v'' = w_v^2 (u / U_MAX - x_v) - 2 zeta_v w_v x_v'  (spool, 1 = fully open)
    valve flow  Q = Q_RATED x (Ps - sgn(x) P_L)^(1/2) / Ps^(1/2),  x = clip(x_v, -1, 1)
    oil column  (V_t / 4 beta) P_L' = Q - A v - C_L P_L
    table       M v' = A P_L - F_s - B v - F_c tanh(v / v_c),       y' = v
    specimen    F_s = k_e y + k_3 y^3 + Q_d z                       (Bouc-Wen isolator)
                z'  = (v / y_yield) (1 - (gamma + beta sgn(v z)) |z|^n)
                F_s = k_s y                                          (linear spring)

``kp`` is in volts of servo-valve command per metre of tracking error: the
valve is fully open at U_MAX = 10 V, so kp = 400 V/m opens it fully at 25 mm
of error, and the small-signal loop gain is kp Q_RATED / (A U_MAX) = kp x
0.060 1/s.  That makes the paper's Kp = 400 and 800 (Test A and Test B) give
closed loops close to first-order lags: linearised at 1 Hz, tau = 41.8 ms,
k = 0.967 and tau = 21.2 ms, k = 0.983; simulated with the isolator, about
48 ms and 24 ms at the tests' 0.10 m, 0.5 Hz (the sqrt flow law loses gain
under the isolator's hysteretic load), k about 0.955 and 0.977.

The controller acts on the true table displacement (an analog inner loop);
measurement noise and quantisation are added to what ``read()`` returns only.
The oil column is modelled with the load pressure P_L of a symmetric cylinder
around mid-stroke (constant total volume V_t).  The cross-port leakage C_L is
the bypass that damps the oil-column mode; it also leaves the small static
error that puts the gain k a little below 1 with a stiff specimen.  The sqrt
flow law is regularised within 1 % of Ps of a zero pressure drop so a stalled
actuator (P_L near Ps) stays smooth; beyond Ps the flow reverses.  With the
command clipped and the flow bounded, no finite r makes the states blow up:
the table stalls where the specimen force reaches A Ps.

The state is integrated with classical RK4 at a fixed substep of at most
``MAX_SUBSTEP`` (1e-4 s: >= 200 substeps per oil-column period, >= 100 per
valve period), an integer number of substeps per control period dt.

Layout
------
The kernels here see only this model's blocks of the rig arrays (the common
header -- time, dt, noise, quantisation, reference frequency -- lives in
``engine.rigs.simulated``).

state block (float64, length ``STATE_SIZE``):

====  ===============  ================================================
 0    ``Y``            table displacement y, m
 1    ``V``            table velocity, m/s
 2    ``P_LOAD``       load pressure P_L across the piston, Pa
 3    ``SPOOL``        servo-valve spool position x_v, 1 = fully open
 4    ``SPOOL_RATE``   spool velocity, 1/s
 5    ``Z``            Bouc-Wen hysteretic variable z, -1..1
 6    ``SATURATED``    1: the controller's command or the spool was at its
                       limit during the last step (the valve could not
                       open further: the rig cannot follow), 0: not
====  ===============  ================================================

par block (float64, length ``PAR_SIZE``):

====  ====================  ====================================================
 0    ``KP``                controller proportional gain, V/m
 1    ``U_MAX``             servo-valve command at full opening (clip), V
 2    ``VALVE_OMEGA``       servo-valve natural frequency w_v, rad/s
 3    ``VALVE_ZETA``        servo-valve damping ratio
 4    ``FLOW_RATED``        no-load flow at full opening and drop Ps, m^3/s
 5    ``SUPPLY_PRESSURE``   supply pressure Ps, Pa
 6    ``BULK_MODULUS``      effective oil bulk modulus beta, Pa
 7    ``VOLUME``            total chamber volume V_t, m^3
 8    ``AREA``              piston area A, m^2
 9    ``MASS``              moving mass M (table, piston, rod), kg
 10   ``VISCOUS``           viscous friction B, N s/m
 11   ``COULOMB``           Coulomb friction F_c of the guides and seals, N
 12   ``COULOMB_VELOCITY``  velocity scale v_c of the smoothed Coulomb law, m/s
 13   ``LEAKAGE``           cross-port leakage C_L, m^3/(s Pa)
 14   ``K_ELASTIC``         specimen linear stiffness k_e (spring: k_s), N/m
 15   ``K_CUBIC``           specimen hardening k_3, N/m^3 (spring: 0)
 16   ``Q_D``               specimen characteristic strength Q_d, N (spring: 0)
 17   ``Y_YIELD``           Bouc-Wen yield displacement, m
 18   ``BW_BETA``           Bouc-Wen beta
 19   ``BW_GAMMA``          Bouc-Wen gamma
 20   ``BW_N``              Bouc-Wen exponent n
 21   ``K_LINEAR``          specimen's equivalent linear stiffness, N/m (linearisation)
 22   ``N_SUB``             RK4 substeps per control period
 23   ``TRUTH_FREQUENCY``   frequency the cached equivalent lag was computed at, Hz (0: none yet)
 24   ``TRUTH_TAU``         cached equivalent first-order tau, s
 25   ``TRUTH_K``           cached equivalent first-order k
 26   ``INV_U_MAX``         1 / U_MAX, and below the other divisions of the
 27   ``OIL_STIFFNESS``     rates (4 beta / V_t, 1 / M, 1 / yield displacement,
 28   ``INV_MASS``          1 / v_c, 1 / sqrt(Ps)), taken once: the rates are
 29   ``INV_Y_YIELD``       evaluated four times a substep, and a division costs
 30   ``INV_COULOMB_VELOCITY`` several multiplications
 31   ``INV_SQRT_PS``
====  ====================  ====================================================
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..config import ConfigError, RigConfig, ServoHydraulicRig

# ---- state block -----------------------------------------------------------
Y, V, P_LOAD, SPOOL, SPOOL_RATE, Z, SATURATED = range(7)
STATE_SIZE = 7

# ---- par block -------------------------------------------------------------
(KP, U_MAX, VALVE_OMEGA, VALVE_ZETA, FLOW_RATED, SUPPLY_PRESSURE, BULK_MODULUS,
 VOLUME, AREA, MASS, VISCOUS, COULOMB, COULOMB_VELOCITY, LEAKAGE, K_ELASTIC,
 K_CUBIC, Q_D, Y_YIELD, BW_BETA, BW_GAMMA, BW_N, K_LINEAR, N_SUB,
 TRUTH_FREQUENCY, TRUTH_TAU, TRUTH_K,
 INV_U_MAX, OIL_STIFFNESS, INV_MASS, INV_Y_YIELD, INV_COULOMB_VELOCITY, INV_SQRT_PS) = range(32)
PAR_SIZE = 32

MAX_SUBSTEP = 1e-4  # s

# ---- the machine (values for a 1.8 m x 1.59 m sliding table) ---------------
SERVO_VALVE = {
    "command_full_opening": 10.0,            # V
    "natural_frequency": 100.0,              # Hz
    "damping_ratio": 0.7,
    "rated_flow": 6.0e-3,                    # m^3/s at full opening, no load (360 l/min)
}
ACTUATOR = {
    "supply_pressure": 21e6,                 # Pa
    "bulk_modulus": 1.0e9,                   # Pa, effective (oil, hoses, entrained air)
    "chamber_volume": 5.5e-3,                # m^3, both chambers and lines
    "piston_area": 0.01,                     # m^2 (A Ps = 210 kN)
    "moving_mass": 800.0,                    # kg
    "viscous_friction": 2e4,                 # N s/m
    "coulomb_friction": 500.0,               # N
    "coulomb_velocity": 0.01,                # m/s
    "leakage": 1.2e-10,                      # m^3/(s Pa), cross-port bypass
}
# Elastomeric isolator (paper Fig. 10, Fig. 18): Bouc-Wen with hardening,
# secant stiffness about 800 kN/m at 0.05-0.10 m (819, 776, 809 kN/m at
# 0.05, 0.075, 0.10 m), equivalent damping 11-13 %, peak force 41-81 kN.
ISOLATOR = {
    "elastic_stiffness": 340e3,              # N/m
    "hardening": 2.4e7,                      # N/m^3
    "characteristic_strength": 23e3,         # N
    "yield_displacement": 0.03,              # m
    "beta": 0.5,
    "gamma": 0.5,
    "n": 1.0,
    "equivalent_stiffness": 800e3,           # N/m, K_h,eq used by the linearisation
}


def parameters(cfg: RigConfig, dt: float) -> np.ndarray:
    """The par block of a servo-hydraulic rig.

    Parameters
    ----------
    cfg : RigConfig
        Uses ``kp`` (V/m), ``specimen`` (spring or bouc-wen) and
        ``spring_stiffness`` (N/m); the machine's values are the module's
        ``SERVO_VALVE``, ``ACTUATOR`` and ``ISOLATOR``.
    dt : float
        Control period, s: sets the number of RK4 substeps.

    Returns
    -------
    numpy.ndarray
        float64 array laid out as in the module docstring.
    """
    p = np.zeros(PAR_SIZE)
    p[KP] = cfg.kp
    p[U_MAX] = SERVO_VALVE["command_full_opening"]
    p[VALVE_OMEGA] = 2.0 * math.pi * SERVO_VALVE["natural_frequency"]
    p[VALVE_ZETA] = SERVO_VALVE["damping_ratio"]
    p[FLOW_RATED] = SERVO_VALVE["rated_flow"]
    p[SUPPLY_PRESSURE] = ACTUATOR["supply_pressure"]
    p[BULK_MODULUS] = ACTUATOR["bulk_modulus"]
    p[VOLUME] = ACTUATOR["chamber_volume"]
    p[AREA] = ACTUATOR["piston_area"]
    p[MASS] = ACTUATOR["moving_mass"]
    p[VISCOUS] = ACTUATOR["viscous_friction"]
    p[COULOMB] = ACTUATOR["coulomb_friction"]
    p[COULOMB_VELOCITY] = ACTUATOR["coulomb_velocity"]
    p[LEAKAGE] = ACTUATOR["leakage"]
    p[Y_YIELD] = ISOLATOR["yield_displacement"]
    p[BW_BETA] = ISOLATOR["beta"]
    p[BW_GAMMA] = ISOLATOR["gamma"]
    p[BW_N] = ISOLATOR["n"]
    if cfg.specimen == "bouc-wen":
        p[K_ELASTIC] = ISOLATOR["elastic_stiffness"]
        p[K_CUBIC] = ISOLATOR["hardening"]
        p[Q_D] = ISOLATOR["characteristic_strength"]
        p[K_LINEAR] = ISOLATOR["equivalent_stiffness"]
    else:
        p[K_ELASTIC] = cfg.spring_stiffness
        p[K_LINEAR] = cfg.spring_stiffness
    p[N_SUB] = max(1, math.ceil(dt / MAX_SUBSTEP - 1e-9))
    p[INV_U_MAX] = 1.0 / p[U_MAX]
    p[OIL_STIFFNESS] = 4.0 * p[BULK_MODULUS] / p[VOLUME]
    p[INV_MASS] = 1.0 / p[MASS]
    p[INV_Y_YIELD] = 1.0 / p[Y_YIELD]
    p[INV_COULOMB_VELOCITY] = 1.0 / p[COULOMB_VELOCITY]
    p[INV_SQRT_PS] = 1.0 / math.sqrt(p[SUPPLY_PRESSURE])
    return p


def initial_state() -> np.ndarray:
    """The state block at rest: table at mid-stroke, valve closed, specimen unloaded."""
    return np.zeros(STATE_SIZE)


def oil_column_frequency(p: np.ndarray) -> float:
    """Natural frequency of the oil column on the moving mass and specimen, Hz."""
    k_h = 4.0 * p[BULK_MODULUS] * p[AREA] ** 2 / p[VOLUME]
    return math.sqrt((k_h + p[K_LINEAR]) / p[MASS]) / (2.0 * math.pi)


def closed_loop_poles(p: np.ndarray) -> np.ndarray:
    """Poles of the linearised closed loop y/r, rad/s (complex).

    Characteristic polynomial U_MAX V_d(s) D_p(s) + kp w_v^2 A Q_RATED with
    V_d the valve's denominator and D_p the plant's (see ``closed_loop_response``).
    """
    w, zeta = p[VALVE_OMEGA], p[VALVE_ZETA]
    c_s = p[VOLUME] / (4.0 * p[BULK_MODULUS])
    mech = [p[MASS], p[VISCOUS], p[K_LINEAR]]
    d_p = np.polyadd(np.polymul(mech, [c_s, p[LEAKAGE]]), [p[AREA] ** 2, 0.0])
    char = np.polyadd(p[U_MAX] * np.polymul([1.0, 2.0 * zeta * w, w * w], d_p),
                      [p[KP] * w * w * p[AREA] * p[FLOW_RATED]])
    return np.roots(char)


def stability_limit(p: np.ndarray) -> float:
    """Largest kp (V/m) for which the linearised closed loop is stable."""
    q = p.copy()
    lo, hi = 0.0, 1e6
    for _ in range(60):
        q[KP] = 0.5 * (lo + hi)
        if np.all(closed_loop_poles(q).real < 0):
            lo = q[KP]
        else:
            hi = q[KP]
    return lo


def check_stable(cfg: RigConfig, p: np.ndarray) -> None:
    """Refuse a kp that makes the linearised loop unstable, naming the limit."""
    if not np.all(closed_loop_poles(p).real < 0):
        raise ConfigError(
            f"rig.kp = {cfg.kp:g} V/m makes the simulated servo-hydraulic loop unstable "
            f"(oil-column mode at {oil_column_frequency(p):.0f} Hz): allowed below "
            f"{stability_limit(p):.0f} V/m; the paper's tests use 400 and 800", key="rig.kp", value=cfg.kp)


def describe(cfg: RigConfig, p: np.ndarray) -> str:
    """One line naming the machine, specimen and equivalent first-order lag at 1 Hz."""
    tau, k = equivalent_at(p, 1.0)
    if cfg.specimen == "bouc-wen":
        specimen = f"Bouc-Wen isolator (K_h,eq {ISOLATOR['equivalent_stiffness'] / 1e3:g} kN/m)"
    else:
        specimen = f"spring {cfg.spring_stiffness / 1e3:g} kN/m"
    return (f"servo-hydraulic: P controller kp = {cfg.kp:g} V/m, {specimen}, "
            f"valve {SERVO_VALVE['natural_frequency']:g} Hz, oil column {oil_column_frequency(p):.0f} Hz; "
            f"~ first-order at 1 Hz: tau = {tau * 1e3:.1f} ms, k = {k:.3f}")


def equivalent_first_order(cfg: RigConfig, dt: float, frequency: float) -> tuple[float, float]:
    """Equivalent first-order (tau, k) of the linearised closed loop at one frequency.

    The first-order lag k/(tau s + 1) with the same phase and magnitude as
    the rig's linearised y/r at ``frequency``: tau = tan(-phase)/omega,
    k = |G| sqrt(1 + (omega tau)^2).  The loop is linearised at rest (valve
    flow gain at zero load, no Coulomb friction) with the specimen's
    equivalent linear stiffness (the spring's, or K_h,eq of the isolator).
    It is the continuous-time plant, the one the ZOH ("exact") EKF model sees.

    Parameters
    ----------
    cfg : RigConfig
        Servo-hydraulic rig configuration (``kp`` in V/m, ``specimen``).
    dt : float
        Control period, s.
    frequency : float
        Reference frequency, Hz; meaningful while the phase lag is below 90 deg.

    Returns
    -------
    tau : float
        Equivalent time constant, s.
    k : float
        Equivalent gain.
    """
    if not isinstance(cfg, ServoHydraulicRig):
        raise ValueError(f"equivalent_first_order needs rig.kind = servo-hydraulic, not {cfg.kind}")
    return equivalent_at(parameters(cfg, dt), frequency)


# ---- compiled kernels ------------------------------------------------------

@njit(cache=True, nogil=True)
def closed_loop_response(p, omega):
    """Linearised closed-loop y/r at s = j omega (omega in rad/s), complex.

    G = L / (1 + L), L = (kp / U_MAX) V(s) P(s), with the valve
    V = w_v^2 / (s^2 + 2 zeta_v w_v s + w_v^2) and the actuator on the specimen
    P = A Q_RATED / ((M s^2 + B s + K) (V_t s / (4 beta) + C_L) + A^2 s).
    """
    s = 1j * omega
    w = p[VALVE_OMEGA]
    valve = w * w / (s * s + 2.0 * p[VALVE_ZETA] * w * s + w * w)
    mech = p[MASS] * s * s + p[VISCOUS] * s + p[K_LINEAR]
    oil = p[VOLUME] / (4.0 * p[BULK_MODULUS]) * s + p[LEAKAGE]
    plant = p[AREA] * p[FLOW_RATED] / (mech * oil + p[AREA] * p[AREA] * s)
    loop = p[KP] / p[U_MAX] * valve * plant
    return loop / (1.0 + loop)


@njit(cache=True, nogil=True)
def first_order_equivalent(g, omega):
    """(tau in s, k) of the first-order lag k / (tau s + 1) with the phase and
    magnitude of the response ``g`` at ``omega`` rad/s (the paper's actuator
    model, eq. (1), fitted at one frequency)."""
    tau = math.tan(-math.atan2(g.imag, g.real)) / omega
    return tau, abs(g) * math.sqrt(1.0 + (omega * tau) ** 2)


@njit(cache=True, nogil=True)
def equivalent_at(p, frequency):
    """(tau in s, k) of the first-order lag matching ``closed_loop_response`` at ``frequency`` Hz."""
    omega = 2.0 * math.pi * frequency
    return first_order_equivalent(closed_loop_response(p, omega), omega)


@njit(cache=True, nogil=True)
def specimen_force(p, y, z):
    """Specimen force F_s, N, at displacement y (m) and hysteretic variable z."""
    return p[K_ELASTIC] * y + p[K_CUBIC] * y * y * y + p[Q_D] * z


@njit(cache=True, nogil=True)
def _rates(p, r, y, v, p_load, spool, spool_rate, z):
    """Time derivatives of the state block (see the module docstring's equations)."""
    u_max = p[U_MAX]
    u = min(max(p[KP] * (r - y), -u_max), u_max)
    w = p[VALVE_OMEGA]
    spool_acc = w * w * (u * p[INV_U_MAX] - spool) - 2.0 * p[VALVE_ZETA] * w * spool_rate
    x = min(max(spool, -1.0), 1.0)
    ps = p[SUPPLY_PRESSURE]
    drop = ps - p_load if x >= 0.0 else ps + p_load
    # Q = Q_rated x drop / sqrt(Ps |drop|), |drop| smoothed within 1 % of Ps
    flow = p[FLOW_RATED] * x * drop * p[INV_SQRT_PS] / math.sqrt(math.sqrt(drop * drop + (0.01 * ps) ** 2))
    area = p[AREA]
    p_rate = p[OIL_STIFFNESS] * (flow - area * v - p[LEAKAGE] * p_load)
    friction = p[VISCOUS] * v + p[COULOMB] * math.tanh(v * p[INV_COULOMB_VELOCITY])
    v_rate = (area * p_load - specimen_force(p, y, z) - friction) * p[INV_MASS]
    sgn = 1.0 if v * z > 0.0 else -1.0
    n = p[BW_N]
    z_n = abs(z) if n == 1.0 else abs(z) ** n  # pow() is the costliest call here; n = 1 is the usual case
    z_rate = v * p[INV_Y_YIELD] * (1.0 - (p[BW_GAMMA] + p[BW_BETA] * sgn) * z_n)
    return v, v_rate, p_rate, spool_rate, spool_acc, z_rate


@njit(cache=True, nogil=True)
def _rates_at(p, r, y, v, p_load, spool, spool_rate, z, d, c):
    """``_rates`` at the state shifted by c times the rates d (an RK4 stage)."""
    return _rates(p, r, y + c * d[0], v + c * d[1], p_load + c * d[2],
                  spool + c * d[3], spool_rate + c * d[4], z + c * d[5])


@njit(cache=True, nogil=True)
def output(s, p):
    """True table displacement y (m) and specimen force F (N), before measurement."""
    return s[Y], specimen_force(p, s[Y], s[Z])


@njit(cache=True, nogil=True)
def advance(s, p, r, t, dt):
    """Advance the machine from ``t`` to ``t + dt`` (s) holding the command ``r`` (m); RK4 substeps."""
    n = int(p[N_SUB])
    h = dt / n
    y, v, p_load, spool, spool_rate, z = s[Y], s[V], s[P_LOAD], s[SPOOL], s[SPOOL_RATE], s[Z]
    saturated = False
    for _ in range(n):
        # the valve at its limit: the controller's command clipped, or the spool fully open
        saturated |= abs(p[KP] * (r - y)) >= p[U_MAX] or abs(spool) >= 1.0
        a = _rates(p, r, y, v, p_load, spool, spool_rate, z)
        b = _rates_at(p, r, y, v, p_load, spool, spool_rate, z, a, 0.5 * h)
        c = _rates_at(p, r, y, v, p_load, spool, spool_rate, z, b, 0.5 * h)
        d = _rates_at(p, r, y, v, p_load, spool, spool_rate, z, c, h)
        w = h / 6.0
        y += w * (a[0] + 2.0 * b[0] + 2.0 * c[0] + d[0])
        v += w * (a[1] + 2.0 * b[1] + 2.0 * c[1] + d[1])
        p_load += w * (a[2] + 2.0 * b[2] + 2.0 * c[2] + d[2])
        spool += w * (a[3] + 2.0 * b[3] + 2.0 * c[3] + d[3])
        spool_rate += w * (a[4] + 2.0 * b[4] + 2.0 * c[4] + d[4])
        z += w * (a[5] + 2.0 * b[5] + 2.0 * c[5] + d[5])
    s[Y], s[V], s[P_LOAD], s[SPOOL], s[SPOOL_RATE], s[Z] = y, v, p_load, spool, spool_rate, z
    s[SATURATED] = 1.0 if saturated else 0.0


@njit(cache=True, nogil=True)
def truth(s, p, t, dt, f_ref):
    """Equivalent first-order (tau in s, k) of the linearised loop at ``f_ref`` Hz.

    It depends on the parameters only, so it is kept in ``p`` and recomputed
    only when the reference frequency changes (the loop asks every step)."""
    if p[TRUTH_FREQUENCY] != f_ref:
        p[TRUTH_TAU], p[TRUTH_K] = equivalent_at(p, f_ref)
        p[TRUTH_FREQUENCY] = f_ref
    return p[TRUTH_TAU], p[TRUTH_K]

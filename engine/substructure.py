"""The numerical substructure (NS): a linear MDOF model whose interface DOF
receives the measured specimen force F, integrated by central difference
(the paper's choice, Sect. 4).

Equation of motion, displacements x relative to the ground:

    M x'' + C x' + K x + e_j F = -M 1 xg_dd

with e_j the unit vector of the interface DOF j; d = x_j is the displacement
imposed on the physical substructure.  Central difference:

    (M/dt^2 + C/(2 dt)) x_{k+1} = -M 1 xg_dd_k - e_j F_k - K x_k
                                  + (2M/dt^2) x_k - (M/dt^2 - C/(2 dt)) x_{k-1}

``base_isolated`` builds the paper's two-DOF base-isolated building: DOF 0
the base slab on the isolator (the physical specimen), DOF 1 the
superstructure.  The total mass is set so that the rigid-body isolated period
with K_h,eq is the requested one, M_total = K_h,eq (T_iso / 2 pi)^2; the base
slab takes ``base_mass_fraction`` of it (default 20 %) and the superstructure
the rest; the superstructure spring gives the fixed-base period and its
dashpot the damping ratio.  The isolator's own stiffness and damping are not in
the NS: they come from the specimen through F.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .config import SubstructureConfig


@dataclass(frozen=True)
class Structure:
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    interface_dof: int
    description: str


def base_isolated(cfg: SubstructureConfig) -> Structure:
    m_total = cfg.isolator_stiffness * (cfg.isolated_period / (2 * np.pi)) ** 2
    m_b = cfg.base_mass_fraction * m_total
    m_s = m_total - m_b
    w_s = 2 * np.pi / cfg.fixed_base_period
    k_s = m_s * w_s ** 2
    c_s = 2 * cfg.damping_ratio * m_s * w_s
    M = np.diag([m_b, m_s])
    K = np.array([[k_s, -k_s], [-k_s, k_s]])
    C = np.array([[c_s, -c_s], [-c_s, c_s]])
    text = (f"2-DOF base-isolated building: m_base={m_b:.0f} kg, m_super={m_s:.0f} kg, "
            f"k_super={k_s:.4g} N/m, T_iso={cfg.isolated_period} s with K_h,eq={cfg.isolator_stiffness:.4g} N/m, "
            f"T_fixed={cfg.fixed_base_period} s, zeta={cfg.damping_ratio}")
    return Structure(M, C, K, 0, text)


def make_structure(cfg: SubstructureConfig) -> Structure | None:
    """The structure the loop integrates; None where there is none in the
    loop (no substructure, or OpenSees integrating it outside)."""
    return _STRUCTURES[cfg.kind](cfg)


def mdof(cfg: SubstructureConfig) -> Structure:
    M, C, K = (np.asarray(m, dtype=float) for m in (cfg.mass, cfg.damping, cfg.stiffness))
    return Structure(M, C, K, cfg.interface_dof, f"{len(M)}-DOF linear model, interface DOF {cfg.interface_dof}")


# substructure kind -> the structure the loop integrates (none and opensees: none in the loop;
# marths: the maRTHS run's own, engine.marths.run)
_STRUCTURES = {"none": lambda cfg: None, "base-isolated": base_isolated, "mdof": mdof, "opensees": lambda cfg: None,
               "marths": lambda cfg: None}


def stable_dt(structure: Structure) -> float:
    """Central difference is stable for dt < T_min / pi (undamped)."""
    w2 = np.linalg.eigvals(np.linalg.solve(structure.M, structure.K)).real
    w_max = np.sqrt(max(w2.max(), 1e-30))
    return 2.0 / w_max


def make(structure: Structure, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Parameter array and state for ``ns_step``.

    par layout: n, j, dt, then n*n blocks of inv(M/dt^2 + C/(2dt)), K - 2M/dt^2,
    M/dt^2 - C/(2dt), and M @ 1.  state: x_{k-1} (n), x_k (n), then 2n of
    scratch space, so the step allocates nothing."""
    n = structure.M.shape[0]
    M, C, K = structure.M, structure.C, structure.K
    lhs = np.linalg.inv(M / dt ** 2 + C / (2 * dt))
    b_now = K - 2 * M / dt ** 2
    b_prev = M / dt ** 2 - C / (2 * dt)
    par = np.concatenate([[n, structure.interface_dof, dt], lhs.ravel(), b_now.ravel(),
                          b_prev.ravel(), M @ np.ones(n)])
    return par, np.zeros(4 * n)


@njit(cache=True, nogil=True)
def ns_step(par, state, xg_dd, F):
    """Advance x_k -> x_{k+1} by central difference with xg_dd_k and F_k.

    Returns (d_{k+1}, a_abs_k, x_top_k): the next interface displacement, the
    absolute acceleration of the interface DOF at t_k and the displacement of
    the last DOF at t_k."""
    n = int(par[0])
    j = int(par[1])
    dt = par[2]
    o_lhs = 3
    o_now = o_lhs + n * n
    o_prev = o_now + n * n
    o_m1 = o_prev + n * n
    rhs = state[2 * n:3 * n]
    x_next = state[3 * n:4 * n]
    for i in range(n):
        v = -par[o_m1 + i] * xg_dd
        for c in range(n):
            v -= par[o_now + i * n + c] * state[n + c] + par[o_prev + i * n + c] * state[c]
        rhs[i] = v
    rhs[j] -= F
    for i in range(n):
        v = 0.0
        for c in range(n):
            v += par[o_lhs + i * n + c] * rhs[c]
        x_next[i] = v
    a_abs = (x_next[j] - 2.0 * state[n + j] + state[j]) / (dt * dt) + xg_dd
    x_top = state[2 * n - 1]
    for i in range(n):
        state[i] = state[n + i]
        state[n + i] = x_next[i]
    return x_next[j], a_abs, x_top

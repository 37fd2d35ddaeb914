"""The physical substructure of maRTHS: a one-storey, one-bay steel frame with
pinned bases, loaded at its top node 1 in translation X and rotation theta.

The model is that of the benchmark's ``physicalFrame_feedbackForce.m``: plane
beam-column elements without axial deformation, five DOFs

    X (nodes 1 and 2 together), theta_1, theta_2, theta_3, theta_4

(nodes 1, 2 at the top, 3, 4 at the pinned bases), statically condensed to
the loaded node's (X, theta_1): K = Ktt - Kto Koo^-1 Kot.  Masses are lumped
(the 5-DOF model's with the script's factor 1.1, the condensed one's
without); damping is 5 % in every mode, C = sum_i M (2 zeta w_i phi_i
phi_i^T / m_i) M, with the script's w_i rounded to 0.01 rad/s.

The restoring force the numerical substructure receives is that of the 5-DOF
model moved by (X, theta_1) and their rates, the other three rotations
recovered from the condensation (the benchmark's "Feedback Force
Computation" block): F5 = K5 u5 + C5 u5' + M5 u5'', u5 = [X, theta_1,
-Koo^-1 Kot (X, theta_1)].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import geometry

INCH = 0.0254
LB = 0.762
"""Beam length, m."""
LC = 0.64135
"""Column length, m."""
E = 200e9
"""Steel's modulus of elasticity, Pa."""
RHO = 7.85e3
"""Steel's density, kg/m^3."""
IC = 2.520 * INCH ** 4 * 0.7
"""Column's second moment of area, m^4 (2.520 in^4 with the script's tuning factor 0.7)."""
IB = 4.21372e-7
"""Beam's second moment of area, m^4."""
AC = 1.670 * INCH ** 2
"""Column's cross section, m^2."""
AB = 7.56e-4
"""Beam's cross section, m^2."""
ZETA = 0.05
"""Modal damping ratio of every mode."""
MASS_FACTOR_5DOF = 1.1
"""The script's factor on the 5-DOF model's lumped masses (the condensed model has none)."""


def element_stiffness(A: float, I: float, L: float, angle: float) -> np.ndarray:
    """Global 6 x 6 stiffness of a plane beam-column element (x, y, rz at each
    end) at ``angle`` rad from the global X axis, axial terms removed (the
    frame is modelled without axial deformation)."""
    k = np.array([
        [0, 0, 0, 0, 0, 0],
        [0, 12 * E * I / L ** 3, 6 * E * I / L ** 2, 0, -12 * E * I / L ** 3, 6 * E * I / L ** 2],
        [0, 6 * E * I / L ** 2, 4 * E * I / L, 0, -6 * E * I / L ** 2, 2 * E * I / L],
        [0, 0, 0, 0, 0, 0],
        [0, -12 * E * I / L ** 3, -6 * E * I / L ** 2, 0, 12 * E * I / L ** 3, -6 * E * I / L ** 2],
        [0, 6 * E * I / L ** 2, 2 * E * I / L, 0, -6 * E * I / L ** 2, 4 * E * I / L],
    ])
    c, s = np.cos(angle), np.sin(angle)
    r = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.zeros((6, 6))
    t[:3, :3] = r
    t[3:, 3:] = r
    return t.T @ k @ t


def stiffness_5dof() -> np.ndarray:
    """K of the five DOFs (X, theta_1..theta_4), N/m, N, N m/rad."""
    kc = element_stiffness(AC, IC, LC, np.pi / 2)   # columns, base (end 1) to top (end 2)
    kb = element_stiffness(AB, IB, LB, 0.0)         # beam, node 2 (end 1) to node 1 (end 2)
    # the columns' top sway and rotation are their end-2 x and rz (4, 6 in the
    # script's 1-based numbering), their base rotation end 1's rz (3)
    x, r_top, r_base = 3, 5, 2
    return np.array([
        [2 * kc[x, x], kc[x, r_top], kc[x, r_top], kc[x, r_base], kc[x, r_base]],
        [kc[r_top, x], kc[r_top, r_top] + kb[5, 5], kb[5, 2], 0.0, kc[r_top, r_base]],
        [kc[r_top, x], kb[2, 5], kc[r_top, r_top] + kb[2, 2], kc[r_top, r_base], 0.0],
        [kc[r_base, x], 0.0, kc[r_base, r_top], kc[r_base, r_base], 0.0],
        [kc[r_base, x], kc[r_base, r_top], 0.0, 0.0, kc[r_base, r_base]],
    ])


def lumped_masses(factor: float = 1.0) -> np.ndarray:
    """Diagonal of the lumped mass matrix of the five DOFs (kg, kg m^2):
    half the beam and both columns on X, a third of each member's
    half-mass times its length squared on each rotation."""
    mass_b = RHO * AB * LB
    mass_c = RHO * AC * LC
    m_x = (mass_b + 2 * mass_c) / 2
    m_top = (mass_b / 2 * LB ** 2 + mass_c / 2 * LC ** 2) / 3
    m_base = mass_c / 2 * LC ** 2 / 3
    return factor * np.array([m_x, m_top, m_top, m_base, m_base])


def modal_damping(K: np.ndarray, M: np.ndarray, zeta: float = ZETA) -> np.ndarray:
    """C with the damping ratio ``zeta`` in every mode of (K, M):
    C = sum_i M (2 zeta w_i phi_i phi_i^T / m_i) M, w_i rounded to 0.01
    rad/s as the benchmark's script does."""
    w2, phi = np.linalg.eig(np.linalg.solve(M, K))
    order = np.argsort(np.sqrt(w2.real))
    w = np.round(100 * np.sqrt(w2.real[order])) / 100
    phi = phi.real[:, order]
    C = np.zeros_like(K)
    for i in range(K.shape[0]):
        m_i = phi[:, i] @ M @ phi[:, i]
        C += M @ (2 * zeta * w[i] * np.outer(phi[:, i], phi[:, i]) / m_i) @ M
    return C


def frequencies(K: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Natural frequencies of (K, M), ascending, Hz."""
    w2 = np.linalg.eigvals(np.linalg.solve(M, K)).real
    return np.sort(np.sqrt(w2)) / (2 * np.pi)


@dataclass(frozen=True)
class Frame:
    """The physical frame: its condensed (X, theta) model and its 5-DOF model.

    Attributes
    ----------
    K, M, C : (2, 2) condensed stiffness, mass and damping of (X, theta_1)
    K5, M5, C5 : (5, 5) the five-DOF model the restoring force uses
    recover : (3, 2) -Koo^-1 Kot: theta_2, theta_3, theta_4 from (X, theta_1)
    """

    K: np.ndarray
    M: np.ndarray
    C: np.ndarray
    K5: np.ndarray
    M5: np.ndarray
    C5: np.ndarray
    recover: np.ndarray

    def frequencies(self) -> np.ndarray:
        """The condensed frame's two natural frequencies, Hz."""
        return frequencies(self.K, self.M)

    def restoring_force(self, u: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """F5[:3] = (K5 u5 + C5 v5 + M5 a5)[:3]: the X force (N) and the
        moments at theta_1 and theta_2 (N m) of the frame moved by (X, theta_1)
        ``u`` (m, rad), with rates ``v`` and ``a``, in the frame's own signs."""
        T = self._expand
        f = self.K5 @ (T @ u) + self.C5 @ (T @ v) + self.M5 @ (T @ a)
        return f[:3]

    @property
    def _expand(self) -> np.ndarray:
        return np.vstack((np.eye(2), self.recover))


class Feedback:
    """The frame's restoring force fed back each step, from the measured
    strokes only (as the benchmark's ``physicalFrame_feedbackForce``): (X,
    theta_1) by the coupler's inverse, their rates by backward differences
    (at rest before the first reading), ``Frame.restoring_force``; and each
    actuator's share of it, the force its load cell reads (J^T F = f at the
    node)."""

    def __init__(self, dt: float, frame: Frame | None = None):
        self.dt = dt
        self.frame = frame or build()
        self.q_prev = None
        self.v_prev = np.zeros(2)

    def __call__(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f, F): the restoring force (X force, theta_1 and theta_2
        moments) for the strokes ``y`` (m), and each actuator's force (N)."""
        q = geometry.dofs(y)
        q_prev = q if self.q_prev is None else self.q_prev
        v = (q - q_prev) / self.dt
        a = (v - self.v_prev) / self.dt
        self.q_prev, self.v_prev = q, v
        f = self.frame.restoring_force(q, v, a)
        return f, np.linalg.solve(geometry.JACOBIAN.T, f[:2])


def build() -> Frame:
    """The frame of ``physicalFrame_feedbackForce.m``, condensed to (X, theta_1)."""
    K5 = stiffness_5dof()
    M5 = np.diag(lumped_masses(MASS_FACTOR_5DOF))
    C5 = modal_damping(K5, M5)
    Koo, Kot = K5[2:, 2:], K5[2:, :2]
    recover = -np.linalg.solve(Koo, Kot)
    K = K5[:2, :2] + K5[:2, 2:] @ recover
    M = np.diag(lumped_masses()[:2])
    return Frame(K=K, M=M, C=modal_damping(K, M), K5=K5, M5=M5, C5=C5, recover=recover)

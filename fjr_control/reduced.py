"""The controller's variables and the model in the paper's coordinates (§2.1–2.2, eqs. 5–6).

:class:`Variables` holds the symbols of ``X = (q, q̇2, q_m, q̇_m, λ, e_λ)`` (docs/law.md §5)
and t, with the force measurement filter's states ζ appended when that option is on
(:func:`force_filter_rhs`), and the adapted link masses φ̂ when adaptation is on
(docs/adaptation.md). :class:`PaperFrame` builds every model quantity in the paper's
order ``q_p = P q`` (dependent joints first) from the nominal model (estimates φ0, nominal K,
J_m0): ``A = [A1 A2]``, Ω', J, T, Ṫ (§2.1, Facts 1–4), M, C, G, B, z1 and the reduced
dynamics (6). The equation listing and the nominal vector field f0 along which N0 and w0 are
Lie derivatives: docs/law.md §7.1. The departure in C_ of (6) is noted at
:meth:`PaperFrame.q2ddot_nominal`.
"""

from __future__ import annotations

import math

import casadi as cs

from fjr_plant.constraint import Partition
from fjr_plant.model import FlexibleJointRobot

__all__ = ["PaperFrame", "Variables", "FORCE_FILTER_ORDER", "force_filter_rhs"]

FORCE_FILTER_ORDER = 3


def force_filter_omega(th):
    """ω = 2π f_c of the force measurement filter from θ's force_measurement_filter_hz (0: off)."""
    return 2 * math.pi * th["force_measurement_filter_hz"]


def force_filter_rhs(omega, lam, zeta, m: int):
    """ζ̇ of the force measurement filter: a chain of FORCE_FILTER_ORDER first-order lags at ω,
    ζ̇1 = ω (λ − ζ1), ζ̇j = ω (ζ(j−1) − ζj) (critically damped, unit DC gain; step1.py)."""
    prev = lam
    out = []
    for j in range(FORCE_FILTER_ORDER):
        zj = zeta[j * m:(j + 1) * m]
        out.append(omega * (prev - zj))
        prev = zj
    return cs.vertcat(*out)


class Variables:
    """Symbols of X and t, with named parts (SX).

    ``q``, ``q_m``, ``q̇_m`` in ordinary joint order (as measured), ``q̇2`` the independent joint
    velocities, ``λ`` the measured constraint force, ``e_λ`` the force filter state.
    """

    def __init__(self, n: int, m: int, force_filter: bool = False, adaptation: bool = False):
        k = n - m
        self.n, self.m, self.k = n, m, k
        self.q = cs.SX.sym("q", n)
        self.q2dot = cs.SX.sym("q2dot", k)
        self.qm = cs.SX.sym("qm", n)
        self.qmdot = cs.SX.sym("qmdot", n)
        self.lam = cs.SX.sym("lam", m)
        self.e_lam = cs.SX.sym("e_lam", m)
        self.t = cs.SX.sym("t")
        parts = [self.q, self.q2dot, self.qm, self.qmdot, self.lam, self.e_lam]
        # the force measurement filter's states ζ = (ζ1, ζ2, ζ3), 3 m entries, appended to X only
        # when the option is on (force_measurement_filter_hz > 0; step1.py)
        self.zeta = cs.SX.sym("zeta", FORCE_FILTER_ORDER * m) if force_filter else None
        if force_filter:
            parts.append(self.zeta)
        # the adapted link masses φ̂ (option adaptation; docs/adaptation.md), n entries appended last:
        # in X, so that N0 = L_f0 z1d and w0 = L_f0 z2d carry φ̂'s rate exactly (step2.py, nominal_field)
        self.phi_hat = cs.SX.sym("phi_hat", n) if adaptation else None
        if adaptation:
            parts.append(self.phi_hat)
        self.X = cs.vertcat(*parts)

    def lam_used(self):
        """The force the law uses: the filter's output ζ3 when the filter is on, else λ measured."""
        if self.zeta is None:
            return self.lam
        m = self.m
        return self.zeta[(FORCE_FILTER_ORDER - 1) * m:]

    @property
    def size(self) -> int:
        return self.X.shape[0]


class PaperFrame:
    """Model quantities in the paper's order at the symbolic state, nominal parameters.

    ``A = [A1 A2]``, ``Ω' = −A1⁻¹A2``, ``J = [Ω'; I]``, T, Ṫ (§2.1, Facts 1–4); (5) is
    ``M̄ = T^T M T``, ``C̄ = T^T (M Ṫ + C T)``, ``Ḡ = T^T G``; (6) is in :meth:`q2ddot_nominal`.
    """

    def __init__(self, robot: FlexibleJointRobot, part: Partition, X: Variables, p0):
        n, m = robot.n, robot.m
        if X.phi_hat is not None:
            # adaptation (docs/adaptation.md): the nominal model is the model at the current estimate
            # φ̂ (a state in X), not at the fixed φ0 of p0; every quantity below then follows φ̂
            ms = robot.layout.masses
            p0 = cs.vertcat(p0[:ms.start], X.phi_hat, p0[ms.stop:])
        self.robot, self.part, self.X, self.p0 = robot, part, X, p0
        P = cs.DM(part.P)
        self.P = P
        self.perm = part.perm
        q = X.q
        # A in paper column order: A_ord q̇ = A_ord P^T q̇_p
        A = robot.A(q, p0) @ P.T
        A1, A2 = A[:, :m], A[:, m:]
        Omega_p = -cs.solve(A1, A2)
        J = cs.vertcat(Omega_p, cs.SX.eye(n - m))
        qdot_p = J @ X.q2dot                    # (1): q̇ = J q̇2
        self.qdot = P.T @ qdot_p                # ordinary order
        Adot = robot.Adot(q, self.qdot, p0) @ P.T
        self.Omega_p, self.J, self.T, self.Tdot = part.matrices(A, Adot)
        self.A = A
        self.qdot_p = qdot_p
        self.q_p = P @ q
        self.q2 = self.q_p[m:]
        self.Jdot = self.Tdot[:, m:]            # J̇ = Ṫ E2^T
        self.M = P @ robot.M(q, p0) @ P.T
        self.C = P @ robot.C(q, self.qdot, p0) @ P.T
        self.G = P @ robot.G(q, p0)
        prm = robot.unpack(p0)
        self.K = P @ prm["stiffness"]           # diag entries, paper order
        self.Jm0 = P @ prm["rotor_inertia"]
        self.z1 = self.K * (P @ X.qm)           # z1 = K q_m
        self.z1dot = self.K * (P @ X.qmdot)     # ż1 = K q̇_m (measured)
        self.B = self.K * self.q_p              # B = K q

    def regressor(self, v_p, a_p):
        """Y(q, q̇, v, a) in the paper's row order (columns: φ = link masses)."""
        return self.P @ self.robot.Y(self.X.q, self.qdot, self.P.T @ v_p, self.P.T @ a_p, self.p0)

    def q2ddot_nominal(self):
        """Reduced dynamics (6) solved for q̈2 with φ = φ0 (λ drops out: J^T A^T = 0):
        ``q̈2 = M_⁻¹ (J^T z1 − J^T B − C_ q̇2 − G_)``, the q̈2 of the nominal vector field f0.

        *Departure from the printed paper:* (6) prints ``C_ = J^T C J``; differentiating
        ``q̇ = J q̇2`` gives ``q̈ = J q̈2 + J̇ q̇2``, so ``C_`` carries ``J^T M J̇`` too
        (``J̇ = Ṫ E2^T``). We use the derived form.
        """
        J, M, C = self.J, self.M, self.C
        M_ = J.T @ M @ J                        # M_ = J^T M J
        C_ = J.T @ (M @ self.Jdot + C @ J)      # C_ = J^T (M J̇ + C J); printed J^T C J (departure, above)
        G_ = J.T @ self.G                       # G_ = J^T G
        return cs.solve(M_, J.T @ self.z1 - J.T @ self.B - C_ @ self.X.q2dot - G_)

    def Tinv_T(self):
        """(T^T)⁻¹ = [[I, 0], [−Ω'^T, I]] (T is unit block upper-triangular)."""
        n, m = self.robot.n, self.robot.m
        return cs.blockcat([[cs.SX.eye(m), cs.SX.zeros(m, n - m)], [-self.Omega_p.T, cs.SX.eye(n - m)]])

"""Model of a constrained planar robot with flexible joints (paper §2, eqs. 2–3).

Link side, joint coordinates ``q`` in ordinary serial order (joint 1 at the base)::

    M(q) q̈ + C(q, q̇) q̇ + G(q) = K (q_m − q) + A(q)^T λ          (2)
    J_m q̈_m + K (q_m − q)      = τ + τ_d                        (3)

:class:`PlanarArm` derives M, C, G and the Slotine–Li regressor Y symbolically (CasADi SX) from
the kinematics of a planar serial arm with point masses at the link tips, never by hand per
robot; :class:`FlexibleJointRobot` adds the Spong joints and a constraint
(:class:`fjr_plant.constraint.Constraint`) and solves (2)–(3) in KKT form;
:class:`ParamLayout` names the slices of the flat parameter vector ``p``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs
import numpy as np

from .constraint import Constraint

__all__ = ["PlanarArm", "FlexibleJointRobot", "ParamLayout"]


class PlanarArm:
    """Rigid planar serial arm with point masses at the link tips.

    All methods take and return CasADi SX (or anything CasADi accepts).
    ``lengths`` and ``masses`` are n-vectors, ``g`` a scalar. n links of lengths ``a_i`` and
    point masses ``m_i`` at the link tips (the paper's §4 arm: n = 2, m = a = 1, g = 9.8). Every
    expression is derived symbolically from the kinematics, never written by hand per robot.
    """

    def __init__(self, n: int):
        if not 1 <= n <= 8:
            raise ValueError(f"number of links must be in [1, 8], got {n}")
        self.n = n

    # -- kinematics -------------------------------------------------------------
    def tip_positions(self, q, lengths):
        """Positions (x_i, y_i) of every link tip, as a list of 2-vectors."""
        tips = []
        x = 0
        y = 0
        theta = 0
        for i in range(self.n):
            theta = theta + q[i]
            x = x + lengths[i] * cs.cos(theta)
            y = y + lengths[i] * cs.sin(theta)
            tips.append(cs.vertcat(x, y))
        return tips

    def end_effector(self, q, lengths):
        return self.tip_positions(q, lengths)[-1]

    # -- dynamics ----------------------------------------------------------------
    def inertia(self, q, lengths, masses):
        """M(q) = Σ m_i J_i^T J_i, J_i the Jacobian of tip i."""
        M = cs.SX.zeros(self.n, self.n)
        for i, tip in enumerate(self.tip_positions(q, lengths)):
            Ji = cs.jacobian(tip, q)
            M = M + masses[i] * (Ji.T @ Ji)
        return M

    def coriolis(self, q, qd, lengths, masses):
        """C(q, q̇) from the Christoffel symbols of the first kind of ``M``, so that ``Ṁ − 2C``
        is skew:

        C_kj = Σ_i ½ (∂M_kj/∂q_i + ∂M_ki/∂q_j − ∂M_ij/∂q_k) q̇_i
        """
        n = self.n
        M = self.inertia(q, lengths, masses)
        dM = [cs.jacobian(M[:, j], q) for j in range(n)]  # dM[j][k, i] = ∂M_kj/∂q_i
        C = cs.SX.zeros(n, n)
        for k in range(n):
            for j in range(n):
                c = 0
                for i in range(n):
                    c = c + 0.5 * (dM[j][k, i] + dM[i][k, j] - dM[j][i, k]) * qd[i]
                C[k, j] = c
        return C

    def potential(self, q, lengths, masses, g):
        """U = Σ m_i g y_i (gravity along −y)."""
        return sum(masses[i] * g * tip[1] for i, tip in enumerate(self.tip_positions(q, lengths)))

    def gravity(self, q, lengths, masses, g):
        """G = ∂U/∂q."""
        return cs.gradient(self.potential(q, lengths, masses, g), q)

    def regressor(self, q, qd, v, a, lengths, masses_sym, g):
        """Slotine–Li regressor Y with M(q) a + C(q, q̇) v + G(q) = Y φ (Property 5).

        ``Y(q, q̇, v, a) = ∂(M a + C v + G)/∂φ`` with ``φ = (m_1 … m_n)``: exact because the
        left side is linear in the masses. ``masses_sym`` must be a pure SX symbol vector (φ); Y
        does not depend on it.
        """
        lhs = (self.inertia(q, lengths, masses_sym) @ a
               + self.coriolis(q, qd, lengths, masses_sym) @ v
               + self.gravity(q, lengths, masses_sym, g))
        return cs.jacobian(lhs, masses_sym)


@dataclass(frozen=True)
class ParamLayout:
    """Slices of the flat parameter vector ``p`` = [a (n), g, m (n), k (n), j_m (n), c (n_c)].

    One flat vector, an input of every generated function, so a new YAML needs no
    regeneration; ``c`` holds the constraint's own parameters.
    """

    n: int
    n_c: int

    @property
    def lengths(self):
        return slice(0, self.n)

    @property
    def g(self):
        return self.n

    @property
    def masses(self):
        return slice(self.n + 1, 2 * self.n + 1)

    @property
    def stiffness(self):
        return slice(2 * self.n + 1, 3 * self.n + 1)

    @property
    def rotor_inertia(self):
        return slice(3 * self.n + 1, 4 * self.n + 1)

    @property
    def constraint(self):
        return slice(4 * self.n + 1, 4 * self.n + 1 + self.n_c)

    @property
    def size(self):
        return 4 * self.n + 1 + self.n_c

    def pack(self, lengths, g, masses, stiffness, rotor_inertia, constraint_params) -> np.ndarray:
        p = np.zeros(self.size)
        p[self.lengths] = lengths
        p[self.g] = g
        p[self.masses] = masses
        p[self.stiffness] = stiffness
        p[self.rotor_inertia] = rotor_inertia
        p[self.constraint] = constraint_params
        for name, sl in (("lengths", self.lengths), ("masses", self.masses),
                         ("stiffness", self.stiffness), ("rotor_inertia", self.rotor_inertia)):
            if np.any(p[sl] <= 0):
                raise ValueError(f"{name} must be positive, got {p[sl]}")
        return p


class FlexibleJointRobot:
    """Symbolic constrained flexible-joint robot: arm + Spong joints + constraint.

    Holds the SX symbols and builds the expressions both the simulator and the
    controller use. ``q, qd, qm, qmd`` are n-vectors, ``p`` the flat parameters.
    Spong joints: ``K = diag(k_i)``, ``J_m = diag(j_i)``, rotor angles ``q_m``. ``constraint``
    is any object with the small interface of :class:`fjr_plant.constraint.Constraint`.
    """

    def __init__(self, n: int, constraint: Constraint):
        self.n = n
        self.arm = PlanarArm(n)
        self.constraint = constraint
        self.m = constraint.m
        self.layout = ParamLayout(n, constraint.n_params)
        self.q = cs.SX.sym("q", n)
        self.qd = cs.SX.sym("qd", n)
        self.qm = cs.SX.sym("qm", n)
        self.qmd = cs.SX.sym("qmd", n)
        self.p = cs.SX.sym("p", self.layout.size)
        self._derive()

    # named slices of a (symbolic or numeric) parameter vector
    def unpack(self, p):
        L = self.layout
        return dict(lengths=p[L.lengths], g=p[L.g], masses=p[L.masses],
                    stiffness=p[L.stiffness], rotor_inertia=p[L.rotor_inertia],
                    constraint=p[L.constraint])

    # -- per-configuration quantities -------------------------------------------
    # Each is derived once from the model's own symbols into a cs.Function; the
    # methods evaluate it on any expression (inlined in SX graphs), so callers may
    # pass composite expressions (RK4 stages, the controller's variables).
    def _derive(self):
        n = self.n
        q, qd, qm, qmd, p = self.q, self.qd, self.qm, self.qmd, self.p
        P = self.unpack(p)
        arm = self.arm
        x_ee = arm.end_effector(q, P["lengths"])
        sig = self.constraint.sigma(x_ee, P["constraint"])
        A = cs.jacobian(sig, q)
        xs = cs.SX.sym("x_ee", 2)
        dsig_dx = cs.substitute(cs.jacobian(self.constraint.sigma(xs, P["constraint"]), xs), xs, x_ee)
        lam = cs.SX.sym("lam", self.m)
        d = qm - q
        U = arm.potential(q, P["lengths"], P["masses"], P["g"])
        Mq = arm.inertia(q, P["lengths"], P["masses"])
        energy = (0.5 * qd.T @ Mq @ qd + 0.5 * qmd.T @ (P["rotor_inertia"] * qmd)
                  + 0.5 * d.T @ (P["stiffness"] * d) + U)
        v = cs.SX.sym("v", n)
        a = cs.SX.sym("a", n)
        phi = cs.SX.sym("phi", n)
        Y = arm.regressor(q, qd, v, a, P["lengths"], phi, P["g"])
        F = cs.Function
        self._f = {
            "M": F("M", [q, p], [Mq]),
            "C": F("C", [q, qd, p], [arm.coriolis(q, qd, P["lengths"], P["masses"])]),
            "G": F("G", [q, p], [arm.gravity(q, P["lengths"], P["masses"], P["g"])]),
            "U": F("U", [q, p], [U]),
            "x_ee": F("x_ee", [q, p], [x_ee]),
            "tips": F("tips", [q, p], [cs.horzcat(*arm.tip_positions(q, P["lengths"]))]),
            "sigma": F("sigma", [q, p], [sig]),
            "A": F("A", [q, p], [A]),
            "Adot_qd": F("Adot_qd", [q, qd, p], [cs.jtimes(A @ qd, q, qd)]),
            "Adot": F("Adot", [q, qd, p], [cs.jtimes(A, q, qd)]),
            "force": F("force", [q, lam, p], [dsig_dx.T @ lam]),
            "energy": F("energy", [q, qd, qm, qmd, p], [energy]),
            "Y": F("Y", [q, qd, v, a, p], [Y]),
        }

    def M(self, q, p):
        """Inertia matrix M(q) (n×n)."""
        return self._f["M"](q, p)

    def C(self, q, qd, p):
        """Coriolis/centripetal matrix from Christoffel symbols (Ṁ − 2C skew)."""
        return self._f["C"](q, qd, p)

    def G(self, q, p):
        """Gravity torque ∂U/∂q."""
        return self._f["G"](q, p)

    def Y(self, q, qd, v, a, p):
        """Regressor: M(q) a + C(q, q̇) v + G(q) = Y φ, φ = link masses (n×n)."""
        return self._f["Y"](q, qd, v, a, p)

    def end_effector(self, q, p):
        return self._f["x_ee"](q, p)

    def tips(self, q, p):
        """2×n matrix of link-tip positions (for drawing)."""
        return self._f["tips"](q, p)

    def sigma(self, q, p):
        """σ(q) ∈ R^m; σ ≥ 0 on the robot's side, λ > 0 ⇔ pressing (constraint.py)."""
        return self._f["sigma"](q, p)

    def A(self, q, p):
        """A = ∂σ/∂q (m×n)."""
        return self._f["A"](q, p)

    def Adot(self, q, qd, p):
        """Ȧ = d/dt ∂σ/∂q along q̇ (m×n)."""
        return self._f["Adot"](q, qd, p)

    def Adot_qd(self, q, qd, p):
        """Ȧ q̇ (the velocity-product term of σ̈)."""
        return self._f["Adot_qd"](q, qd, p)

    def spring(self, q, qm, p):
        """Elastic torque K (q_m − q)."""
        return self.unpack(p)["stiffness"] * (qm - q)

    def contact_force_cartesian(self, q, lam, p):
        """Force the surface exerts on the end effector, base frame: (∂σ/∂x)^T λ."""
        return self._f["force"](q, lam, p)

    def energy(self, q, qd, qm, qmd, p):
        """Total energy: link and rotor kinetic, spring and gravity potential."""
        return self._f["energy"](q, qd, qm, qmd, p)

    def potential(self, q, p):
        return self._f["U"](q, p)

    # -- constrained dynamics (KKT, index 1) --------------------------------------
    def multipliers(self, q, qd, qm, p):
        """λ from the dynamics: A q̈ + Ȧ q̇ = 0 with M q̈ = f + A^T λ gives

        λ = −(A M⁻¹ A^T)⁻¹ (A M⁻¹ f + Ȧ q̇),  f = K(q_m − q) − C q̇ − G.
        """
        M = self.M(q, p)
        A = self.A(q, p)
        f = self.spring(q, qm, p) - self.C(q, qd, p) @ qd - self.G(q, p)
        Minv_AT = cs.solve(M, A.T)
        Minv_f = cs.solve(M, f)
        return -cs.solve(A @ Minv_AT, A @ Minv_f + self.Adot_qd(q, qd, p))

    def accelerations(self, q, qd, qm, tau_total, p):
        """(q̈, q̈_m, λ) of eqs. (2)–(3) with the constraint enforced at acceleration level."""
        P = self.unpack(p)
        lam = self.multipliers(q, qd, qm, p)
        M = self.M(q, p)
        f = self.spring(q, qm, p) - self.C(q, qd, p) @ qd - self.G(q, p)
        qdd = cs.solve(M, f + self.A(q, p).T @ lam)
        qmdd = (tau_total - self.spring(q, qm, p)) / P["rotor_inertia"]
        return qdd, qmdd, lam

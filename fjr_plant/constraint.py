"""Holonomic constraints σ(q) = 0 on the end effector, and the paper's partition.

Interface (what a new constraint shape implements): ``m`` rows, ``n_params``
parameters, ``param_names``, and ``sigma(x, c)`` — the residual as a function of the
end-effector position ``x ∈ R²`` (SX) and the parameters ``c``. Everything else —
``A = ∂σ/∂q``, ``Ȧ q̇``, ``Ω' = −A1⁻¹ A2``, ``J``, ``T``, ``Ṫ`` — is derived from it
by differentiation (:class:`Partition`, control_law.md §1).

**Sign convention.** ``σ > 0`` on the robot's side of the surface, ``σ = 0`` on it.
The force the surface exerts on the end effector is ``F = (∂σ/∂x)^T λ``; since
``∂σ/∂x`` points from the surface back toward the robot, ``λ > 0`` means the surface
pushes the end effector back: the end effector **presses** on the surface with
force ``λ`` (N for a unit-normal surface).

*Departure from the printed paper:* the paper writes the wall as
``cos(q2) + cos(q1 + q2) = 1``, i.e. ``σ = x − 1``, under which a pressing contact has
``λ < 0`` while its ``λ_d = 5 + sin(πt) > 0``. We use ``σ = 1 − x`` so that the
paper's positive ``λ_d`` is a pressing force.
"""

from __future__ import annotations

import casadi as cs
import numpy as np

__all__ = ["Constraint", "LineConstraint", "make_constraint", "Partition"]


class Constraint:
    """Base of end-effector constraints. Subclasses set m, param_names and sigma."""

    m: int = 1
    param_names: tuple[str, ...] = ()
    kind: str = ""

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def sigma(self, x, c):  # pragma: no cover - interface
        raise NotImplementedError

    def normal(self, c) -> np.ndarray:  # for drawing and wrench → λ; may depend on x in general
        raise NotImplementedError


class LineConstraint(Constraint):
    """Straight line ``n·x = d`` with unit normal ``n = (cos θ, sin θ)`` pointing
    from the robot's side into the surface.

    ``σ(x) = d − n·x`` (≥ 0 on the robot's side). Parameters ``c = (θ, d)``:
    ``normal_angle`` θ (rad) and ``offset`` d (m). The paper's wall ``x = 1`` is
    θ = 0, d = 1.
    """

    m = 1
    param_names = ("normal_angle", "offset")
    kind = "line"

    def sigma(self, x, c):
        theta, d = c[0], c[1]
        return d - (cs.cos(theta) * x[0] + cs.sin(theta) * x[1])

    @staticmethod
    def normal(c) -> np.ndarray:
        """Unit normal n (into the surface) for parameters c."""
        return np.array([np.cos(c[0]), np.sin(c[0])])

    @staticmethod
    def lambda_from_force(force_xy, c) -> float:
        """λ from the surface force on the end effector: F = −n λ ⇒ λ = −n·F."""
        return float(-LineConstraint.normal(c) @ np.asarray(force_xy))

    @staticmethod
    def surface_points(c, half_length: float = 2.5) -> np.ndarray:
        """Two points on the line, for drawing."""
        n = LineConstraint.normal(c)
        t = np.array([-n[1], n[0]])
        p0 = c[1] * n
        return np.stack([p0 - half_length * t, p0 + half_length * t])


_KINDS = {"line": LineConstraint}


def make_constraint(kind: str) -> Constraint:
    try:
        return _KINDS[kind]()
    except KeyError:
        raise ValueError(f"unknown constraint kind {kind!r}; known: {sorted(_KINDS)}") from None


class Partition:
    """The paper's partition q = (q1, q2): q1 ∈ R^m dependent, q2 ∈ R^{n−m} independent.

    The robot model stays in ordinary joint order; ``perm`` maps it to the paper's
    (dependent, independent) order: ``q_paper = q[perm]``. For the paper's two-link
    demo the dependent joint is the elbow (ordinary index 1) and the independent one
    the shoulder (index 0), so ``perm = [1, 0]`` (control_law.md §1).

    Quantities (control_law.md §1), all in the paper's order, built from ``A``:

        Ω' = −A1⁻¹ A2,   J = [Ω'; I],   T = [[I, Ω'], [0, I]],
        Ṫ = [[0, d(Ω')/dt], [0, 0]],   d(Ω')/dt = −A1⁻¹(Ȧ1 Ω' + Ȧ2)
    """

    def __init__(self, n: int, dependent: list[int]):
        m = len(dependent)
        if len(set(dependent)) != m or not all(0 <= i < n for i in dependent):
            raise ValueError(f"dependent joints {dependent} must be distinct indices in [0, {n})")
        if not 0 < m < n:
            raise ValueError(f"need 0 < m < n constraints, got m={m}, n={n}")
        self.n = n
        self.m = m
        self.dependent = list(dependent)
        self.independent = [i for i in range(n) if i not in dependent]
        self.perm = self.dependent + self.independent
        P = np.zeros((n, n))
        P[np.arange(n), self.perm] = 1.0
        self.P = P  # q_paper = P q

    def to_paper(self, v):
        return cs.DM(self.P) @ v if isinstance(v, (cs.SX, cs.MX, cs.DM)) else self.P @ v

    def to_ordinary(self, v):
        return cs.DM(self.P.T) @ v if isinstance(v, (cs.SX, cs.MX, cs.DM)) else self.P.T @ v

    def matrices(self, A_paper, Adot_paper):
        """Ω', J, T, Ṫ from A and Ȧ in the paper's column order (SX)."""
        m, n = self.m, self.n
        A1, A2 = A_paper[:, :m], A_paper[:, m:]
        A1d, A2d = Adot_paper[:, :m], Adot_paper[:, m:]
        Omega_p = -cs.solve(A1, A2)
        Omega_p_dot = -cs.solve(A1, A1d @ Omega_p + A2d)
        J = cs.vertcat(Omega_p, cs.SX.eye(n - m))
        T = cs.blockcat([[cs.SX.eye(m), Omega_p], [cs.SX.zeros(n - m, m), cs.SX.eye(n - m)]])
        Tdot = cs.blockcat([[cs.SX.zeros(m, m), Omega_p_dot], [cs.SX.zeros(n - m, n)]])
        return Omega_p, J, T, Tdot

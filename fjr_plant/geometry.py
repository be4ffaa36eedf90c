"""Numeric kinematics of the constrained arm, evaluated from the model's own expressions.

:class:`ArmGeometry` wraps one generated function of ``q`` built from
:class:`fjr_plant.model.FlexibleJointRobot`'s symbolic link tips, ``σ(q)`` and
``A = ∂σ/∂q`` (CasADi, codegen.py buffers: no per-call allocation inside), so there is
no second, hand-written forward kinematics: the drawing and the reference
configuration use exactly the plant's and the controller's geometry.

Joint angles are in ordinary serial order (joint 1 at the base), cumulative: link i
points along φ_i = q_1 + … + q_i. Sign conventions of σ and λ: constraint.py (σ ≥ 0 on
the robot's side). The reference configuration holds the independent joints q2 and
solves the dependent ones q1 = Ω(q2) by Newton, ``q1 ← q1 − A1⁻¹ σ``, as the plant
does for its initial state (Simulator.solve_dependent).
"""

from __future__ import annotations

import casadi as cs
import numpy as np

from .codegen import compile_function
from .constraint import Constraint
from .model import FlexibleJointRobot

__all__ = ["ArmGeometry"]


class ArmGeometry:
    """Forward kinematics, σ(q), A(q) and the reference configuration of one robot.

    Parameters
    ----------
    robot : FlexibleJointRobot
        The symbolic model; its tips, σ and A are what is evaluated.
    p : array_like
        Its flat parameter vector (model.ParamLayout); only the link lengths and the
        constraint parameters matter here.
    compiled : bool or None
        As :func:`fjr_plant.codegen.compile_function`.
    """

    def __init__(self, robot: FlexibleJointRobot, p, *, compiled: bool | None = None):
        self.robot = robot
        self.n = robot.n
        self.m = robot.m
        self.p = np.asarray(p, float).copy()
        if self.p.shape != (robot.layout.size,):
            raise ValueError(f"parameter vector must have {robot.layout.size} entries, got {self.p.shape}")
        q = cs.SX.sym("q", self.n)
        P = robot.p
        f = cs.Function(f"fjr_arm_geometry_{robot.constraint.kind}", [q, P],
                        [cs.densify(robot.tips(q, P)), cs.densify(robot.sigma(q, P)),
                         cs.densify(robot.A(q, P))])
        self._f = compile_function(f, compiled=compiled)
        self._f.inputs[1][:] = self.p

    @classmethod
    def from_lengths(cls, constraint: Constraint, link_lengths, constraint_params, *,
                     compiled: bool | None = None) -> "ArmGeometry":
        """For a robot known only by its link lengths and constraint (the recorder):
        the dynamic parameters, which the kinematics does not read, are set to 1 and
        gravity to 0."""
        lengths = np.asarray(link_lengths, float)
        n = lengths.size
        robot = FlexibleJointRobot(n, constraint)
        ones = np.ones(n)
        p = robot.layout.pack(lengths, 0.0, ones, ones, ones, np.asarray(constraint_params, float))
        return cls(robot, p, compiled=compiled)

    @property
    def constraint_params(self) -> np.ndarray:
        return self.p[self.robot.layout.constraint]

    def _eval(self, q):
        f = self._f
        f.inputs[0][:] = q
        return f.eval()

    def points(self, q) -> np.ndarray:
        """Base and link tips, ``(n + 1, 2)``: row 0 the base (origin), row n the end effector."""
        tips = self._eval(q)[0]
        out = np.zeros((self.n + 1, 2))
        out[1:] = tips.reshape(self.n, 2)        # tips is 2×n column-major: x1, y1, x2, y2, …
        return out

    def end_effector(self, q) -> np.ndarray:
        """x_ee(q), shape (2,)."""
        return self._eval(q)[0][-2:].copy()

    def sigma(self, q) -> np.ndarray:
        """σ(q), shape (m,); ≥ 0 on the robot's side."""
        return self._eval(q)[1].copy()

    def A(self, q) -> np.ndarray:
        """A = ∂σ/∂q, shape (m, n)."""
        return self._eval(q)[2].reshape(self.m, self.n, order="F").copy()

    def reference_configuration(self, q2, q_guess, dependent, *, tol: float = 1e-10, iters: int = 30,
                                accept: float = 1e-8) -> np.ndarray | None:
        """Joint angles with the independent joints exactly at ``q2`` and the end
        effector on the surface.

        Newton on the dependent joints from ``q_guess``: ``q1 ← q1 − A1⁻¹ σ`` with
        ``A1 = ∂σ/∂q1`` (the columns ``dependent`` of A), until max|σ| < ``tol``.

        Parameters
        ----------
        q2 : array_like
            Independent joint angles, in ordinary order of the independent joints.
        q_guess : array_like
            Full configuration (at least n entries; the first n are used); its
            dependent entries start Newton (they pick the branch).
        dependent : sequence of int
            Ordinary indices of the m dependent joints.
        tol, iters, accept : float, int, float
            Stop at max|σ| < tol; after ``iters`` steps, accept if max|σ| < accept.

        Returns
        -------
        numpy.ndarray or None
            ``q`` (n,), or None if A1 is singular or Newton does not converge.
        """
        dep = list(dependent)
        if len(dep) != self.m:
            raise ValueError(f"{self.m} constraint row(s) need {self.m} dependent joint(s), got {dep}")
        ind = [i for i in range(self.n) if i not in dep]
        q = np.array(q_guess, float)[: self.n].copy()
        q[ind] = np.asarray(q2, float)
        m, n = self.m, self.n
        for _ in range(iters):
            _, sig, A = self._eval(q)
            if np.max(np.abs(sig)) < tol:
                return q
            A1 = A.reshape(m, n, order="F")[:, dep]
            if m == 1:
                if not abs(A1[0, 0]) >= 1e-12:      # also catches NaN
                    return None
                q[dep[0]] -= sig[0] / A1[0, 0]
            else:
                try:
                    q[dep] -= np.linalg.solve(A1, sig)
                except np.linalg.LinAlgError:
                    return None
            if not np.all(np.isfinite(q)):
                return None
        sig = self._eval(q)[1]
        return q if np.max(np.abs(sig)) < accept else None

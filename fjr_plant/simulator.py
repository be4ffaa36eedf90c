"""Simulator of the constrained flexible-joint robot (eqs. 2–3), exact to round-off.

:class:`Simulator` advances the state ``x = (q, q̇, q_m, q̇_m)`` one control period at a time
with τ held: classical RK4 with fixed sub-steps (:func:`build_period`) on the index-1 KKT form
of (2)–(3) (:func:`build_ode`), each sub-step projected back onto the constraint manifold
(:func:`build_projection`), the whole period one generated C function; :func:`build_outputs`
gives what the plant measures (:class:`Outputs`). The scheme is ours (the paper gives none:
docs/law.md §6), each part described at its function. Deterministic: fixed steps, no
adaptivity, same inputs → same bits.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs
import numpy as np

from .codegen import compile_function
from .model import FlexibleJointRobot

__all__ = ["Simulator", "Outputs", "build_ode"]


def build_ode(robot: FlexibleJointRobot) -> cs.Function:
    """ẋ = f(x, t, τ, dist, p): eqs. (2)–(3) with λ eliminated (index 1).

    The index-1 KKT form: ``λ`` from ``A q̈ + Ȧ q̇ = 0`` (model.py), so ``λ`` is the multiplier
    of the dynamics at every state, not a fitted force. The disturbance
    ``τ_d(t) = d0 + d_amp ⊙ sin(d_omega t + d_phase)`` is evaluated at the given time (each RK4
    stage time).
    """
    n = robot.n
    x = cs.SX.sym("x", 4 * n)
    t = cs.SX.sym("t")
    tau = cs.SX.sym("tau", n)
    dist = cs.SX.sym("dist", 4 * n)
    q, qd, qm, qmd = (x[i * n:(i + 1) * n] for i in range(4))
    d0, d_amp, d_omega, d_phase = (dist[i * n:(i + 1) * n] for i in range(4))
    tau_d = d0 + d_amp * cs.sin(d_omega * t + d_phase)
    qdd, qmdd, lam = robot.accelerations(q, qd, qm, tau + tau_d, robot.p)
    return cs.Function("fjr_ode", [x, t, tau, dist, robot.p],
                       [cs.densify(cs.vertcat(qd, qdd, qmd, qmdd)), cs.densify(lam)],
                       ["x", "t", "tau", "dist", "p"], ["xdot", "lambda"])


def build_projection(robot: FlexibleJointRobot, gauss_newton_steps: int = 2) -> cs.Function:
    """Project a state back onto the constraint manifold (after every sub-step).

    Two Gauss–Newton steps ``q ← q − A^T (A A^T)⁻¹ σ(q)`` (quadratic convergence from an O(h⁵)
    drift: round-off), then the M-orthogonal velocity projection
    ``q̇ ← q̇ − M⁻¹A^T (A M⁻¹ A^T)⁻¹ A q̇`` (the smallest change of kinetic energy that makes
    ``A q̇ = 0``). Measured drift: see ``test/test_simulator.py`` and README.
    """
    n = robot.n
    x = cs.SX.sym("x", 4 * n)
    p = robot.p
    q, qd = x[:n], x[n:2 * n]
    for _ in range(gauss_newton_steps):
        sig, A = robot.sigma(q, p), robot.A(q, p)
        q = q - A.T @ cs.solve(A @ A.T, sig)
    A = robot.A(q, p)
    M = robot.M(q, p)
    Minv_AT = cs.solve(M, A.T)
    qd = qd - Minv_AT @ cs.solve(A @ Minv_AT, A @ qd)
    return cs.Function("fjr_project", [x, p], [cs.densify(cs.vertcat(q, qd, x[2 * n:]))])


def build_period(robot: FlexibleJointRobot, substeps: int) -> cs.Function:
    """One control period: ``substeps`` RK4 steps of size h, each followed by projection.

    Classical RK4 with fixed sub-steps, ``h = dt / substeps``; the torque ``τ`` is held over the
    period (zero-order hold). All sub-steps are one function (CasADi ``mapaccum`` → a C loop),
    so a period costs one call from Python and no allocation.
    """
    n = robot.n
    ode = build_ode(robot)
    proj = build_projection(robot)
    x = cs.SX.sym("x", 4 * n)
    t = cs.SX.sym("t")
    tau = cs.SX.sym("tau", n)
    dist = cs.SX.sym("dist", 4 * n)
    h = cs.SX.sym("h")
    p = robot.p

    def f(xx, tt):
        return ode(xx, tt, tau, dist, p)[0]

    k1 = f(x, t)
    k2 = f(x + 0.5 * h * k1, t + 0.5 * h)
    k3 = f(x + 0.5 * h * k2, t + 0.5 * h)
    k4 = f(x + h * k3, t + h)
    x_next = proj(x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4), p)
    sub = cs.Function("fjr_substep", [x, t, tau, dist, p, h], [x_next, t + h])
    acc = sub.mapaccum("fjr_substeps", substeps, 2)
    X0 = cs.MX.sym("x", 4 * n)
    T0 = cs.MX.sym("t")
    TAU = cs.MX.sym("tau", n)
    DIST = cs.MX.sym("dist", 4 * n)
    P = cs.MX.sym("p", robot.layout.size)
    DT = cs.MX.sym("dt")
    H = DT / substeps
    xs, _ = acc(X0, T0, cs.repmat(TAU, 1, substeps), cs.repmat(DIST, 1, substeps),
                cs.repmat(P, 1, substeps), cs.repmat(H, 1, substeps))
    return cs.Function("fjr_period", [X0, T0, TAU, DIST, P, DT], [xs[:, -1]],
                       ["x", "t", "tau", "dist", "p", "dt"], ["x_next"])


def build_outputs(robot: FlexibleJointRobot) -> cs.Function:
    """Measurements at a state: λ, σ, A q̇, end effector, contact force, energy."""
    n = robot.n
    x = cs.SX.sym("x", 4 * n)
    p = robot.p
    q, qd, qm, qmd = (x[i * n:(i + 1) * n] for i in range(4))
    lam = robot.multipliers(q, qd, qm, p)
    outs = [lam, robot.sigma(q, p), robot.A(q, p) @ qd, robot.end_effector(q, p),
            robot.contact_force_cartesian(q, lam, p), robot.energy(q, qd, qm, qmd, p)]
    return cs.Function("fjr_outputs", [x, p], [cs.densify(o) for o in outs],
                       ["x", "p"], ["lambda", "sigma", "sigma_dot", "x_ee", "force", "energy"])


@dataclass
class Outputs:
    """What the plant measures at a state (copies, safe to keep)."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    qm: np.ndarray
    qmd: np.ndarray
    lam: np.ndarray          # λ, constraint multipliers (> 0: pressing)
    sigma: np.ndarray        # σ(q), position residual
    sigma_dot: np.ndarray    # A q̇, velocity residual
    x_ee: np.ndarray         # end-effector position, base frame (m)
    force: np.ndarray        # force of the surface on the end effector, base frame (N)
    energy: float            # total energy (J)
    # The contact model's extras (fjr_plant/contact.py); the bilateral defaults below:
    tangential_force: np.ndarray | None = None  # F_t along the surface tangent t̂ (N); None: frictionless
    in_contact: bool = True  # the surface touches the end effector (bilateral: always)
    mode: str = "bilateral"  # contact mode: bilateral | free | slide | stick | compliant


class Simulator:
    """Fixed-step simulator of one robot with fixed parameters.

    ``step(tau)`` advances one control period ``dt`` with ``tau`` held constant. State
    ``x = (q, q̇, q_m, q̇_m)`` ∈ R^{4n} in ordinary joint order. Deterministic: fixed steps, no
    adaptivity, same inputs → same bits.
    """

    def __init__(self, robot: FlexibleJointRobot, p: np.ndarray, *, dt: float, substeps: int = 4,
                 disturbance: np.ndarray | None = None, compiled: bool | None = None):
        if dt <= 0 or substeps < 1:
            raise ValueError("dt must be > 0 and substeps >= 1")
        self.robot = robot
        self.n = robot.n
        self.p = np.asarray(p, dtype=float).copy()
        if self.p.shape != (robot.layout.size,):
            raise ValueError(f"parameter vector must have {robot.layout.size} entries")
        if not np.all(np.isfinite(self.p)):
            raise ValueError(f"parameter vector must be finite, got {self.p}")
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.dist = np.zeros(4 * self.n) if disturbance is None else np.asarray(disturbance, float).copy()
        if self.dist.shape != (4 * self.n,):
            raise ValueError(f"disturbance vector must have {4 * self.n} entries (d0, amp, omega, phase)")
        if not np.all(np.isfinite(self.dist)):
            raise ValueError(f"disturbance vector must be finite, got {self.dist}")
        self._period = compile_function(build_period(robot, self.substeps), compiled=compiled)
        self._outputs = compile_function(build_outputs(robot), compiled=compiled)
        q = cs.SX.sym("q", self.n)
        self._sig = compile_function(cs.Function("fjr_sigma_A", [q, robot.p],
                                                 [cs.densify(robot.sigma(q, robot.p)),
                                                  cs.densify(robot.A(q, robot.p))]), compiled=compiled)
        self._grav = compile_function(cs.Function("fjr_gravity", [q, robot.p],
                                                  [cs.densify(robot.G(q, robot.p))]), compiled=compiled)
        self._period.inputs[3][:] = self.dist
        self._period.inputs[4][:] = self.p
        self._period.inputs[5][0] = self.dt
        self._outputs.inputs[1][:] = self.p
        self.x = np.zeros(4 * self.n)
        self._t0 = 0.0
        self.t = 0.0
        self.steps = 0

    # -- initial state ------------------------------------------------------------
    def solve_dependent(self, q: np.ndarray, dependent: list[int], tol: float = 1e-14,
                        max_iter: int = 50) -> np.ndarray:
        """Newton on the dependent joints (independent held): q1 ← q1 − A1⁻¹ σ."""
        q = np.asarray(q, float).copy()
        m = len(dependent)
        for _ in range(max_iter):
            sig, A = self._sig(q, self.p)
            A = A.reshape(m, self.n, order="F")
            if np.max(np.abs(sig)) <= tol:
                return q
            q[dependent] -= np.linalg.solve(A[:, dependent], sig)
        sig, _ = self._sig(q, self.p)
        if np.max(np.abs(sig)) > 1e-10:
            raise ValueError(f"cannot place the end effector on the constraint from q={q} "
                             f"(residual {np.max(np.abs(sig)):.3g}); check the initial joint angles")
        return q

    def reset(self, q: np.ndarray, qd_independent: np.ndarray, qm: np.ndarray, qmd: np.ndarray,
              dependent: list[int], t0: float = 0.0) -> None:
        """Place the robot on the constraint: solve q1 = Ω(q2) from a guess, set
        q̇ = J q̇2 (q̇1 = −A1⁻¹A2 q̇2)."""
        n, m = self.n, len(dependent)
        q = self.solve_dependent(q, dependent)
        independent = [i for i in range(n) if i not in dependent]
        _, A = self._sig(q, self.p)
        A = A.reshape(m, n, order="F")
        qd = np.zeros(n)
        qd[independent] = qd_independent
        qd[dependent] = -np.linalg.solve(A[:, dependent], A[:, independent] @ np.asarray(qd_independent, float))
        self.x = np.concatenate([q, qd, np.asarray(qm, float), np.asarray(qmd, float)])
        self._t0 = float(t0)
        self.t = float(t0)
        self.steps = 0

    def static_rotor_angles(self, q: np.ndarray, lam0: np.ndarray) -> np.ndarray:
        """Rotor angles holding the arm at rest at ``q`` pressing with ``λ0``:
        K(q_m − q) = G(q) − A^T λ0  (eq. 2 with q̇ = q̈ = 0)."""
        m = self.robot.m
        (G,) = self._grav(q, self.p)
        _, A = self._sig(q, self.p)
        A = A.reshape(m, self.n, order="F")
        K = self.p[self.robot.layout.stiffness]
        return np.asarray(q) + (G - A.T @ np.asarray(lam0, float)) / K

    # -- stepping -------------------------------------------------------------------
    def step(self, tau: np.ndarray) -> np.ndarray:
        """Advance one control period with τ held; returns the new state (a view)."""
        f = self._period
        f.inputs[0][:] = self.x
        f.inputs[1][0] = self.t
        f.inputs[2][:] = tau
        (x_next,) = f.eval()
        self.x[:] = x_next
        self.steps += 1
        self.t = self._t0 + self.steps * self.dt  # no accumulated round-off in t
        return self.x

    def advance(self, tau: np.ndarray, h: float, *, completes_period: bool = False) -> np.ndarray:
        """Integrate ``h`` seconds (0 < h ≤ dt, a part of the current period: ``substeps``
        RK4 steps of h/substeps, projected) with τ held. With ``completes_period`` the
        period ends here: ``steps`` + 1 and t = t0 + steps·dt exactly; else t += h.

        For a plant on the wall clock that switches τ when a command arrives mid-period.
        """
        f = self._period
        f.inputs[0][:] = self.x
        f.inputs[1][0] = self.t
        f.inputs[2][:] = tau
        f.inputs[5][0] = h
        (x_next,) = f.eval()
        f.inputs[5][0] = self.dt
        self.x[:] = x_next
        if completes_period:
            self.steps += 1
            self.t = self._t0 + self.steps * self.dt
        else:
            self.t += h
        return self.x

    #: The contact flag of constraint_state: the bilateral constraint always holds.
    in_contact = True

    def measure(self) -> list[np.ndarray]:
        """λ, σ, A q̇, x_ee, force, energy at the state, in reused buffers (no copies; the
        order of :func:`build_outputs`): what a plant node publishes each period."""
        f = self._outputs
        f.inputs[0][:] = self.x
        return f.eval()

    def outputs(self) -> Outputs:
        f = self._outputs
        f.inputs[0][:] = self.x
        lam, sig, sigd, x_ee, force, energy = f.eval()
        n = self.n
        x = self.x
        return Outputs(self.t, x[:n].copy(), x[n:2 * n].copy(), x[2 * n:3 * n].copy(), x[3 * n:].copy(),
                       lam.copy(), sig.copy(), sigd.copy(), x_ee.copy(), force.copy(), float(energy[0]))

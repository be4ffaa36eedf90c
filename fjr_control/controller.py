"""The runtime controller: the compiled law, its limits, and the per-sample loop logic.

:class:`Controller` binds the generated three-step law (``law.py``) to one parameter set
(saturation, rate limit, safe command, start blend). :class:`SampledController` is the
one implementation of what happens per sample — the start, the exact force-filter
advance over the stamp difference, the previous-torque context of the rate limit, the
same-stamp replay, the non-finite check and the safe command. The controller node and
``fjr-sim --mode sampled`` both call it, so a lockstep ROS run reproduces the offline
loop by construction. ROS-free; stamps are integer nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fjr_common.params import ParameterError
from fjr_plant.constraint import Partition, make_constraint
from fjr_plant.model import FlexibleJointRobot

from .law import SmoothSlidingModeLaw
from .layout import LawLayout

__all__ = ["Controller", "SampledController", "build_controller", "check_force_orientation",
           "law_parameters", "nominal_parameters"]


@dataclass
class Controller:
    values: dict
    robot: FlexibleJointRobot
    partition: Partition
    law: SmoothSlidingModeLaw
    layout: LawLayout
    theta_base: dict          # θ fields except the start-dependent ones
    torque_limit: np.ndarray
    torque_rate_limit: np.ndarray

    def start(self, X0: np.ndarray, t0: float = 0.0) -> None:
        """Fix the start blend from the first measured state X0 (between steps only).

        Sets q2_0, q̇2_0, λ_0 (reference blend), then z̃1(0) and z̃2(0) (error blend,
        reference.py): two evaluations of the law at X0, each with the previous
        offsets in place. No-op effect when blend_time_s = 0 (b ≡ 0).
        """
        n, m = self.robot.n, self.robot.m
        k = n - m
        perm = self.partition.perm
        q, q2dot = X0[:n], X0[n:n + k]
        lam = X0[3 * n + k:3 * n + k + m]
        th = dict(self.theta_base, q2_0=q[self.partition.independent], q2dot_0=q2dot, lam_0=lam,
                  z1_off=np.zeros(n), z2_off=np.zeros(n))
        self.law.set_parameters(self.layout.pack(**th), self.law.p0)
        out = self.law.compute_X(X0, t0)
        th["z1_off"] = out["z1_tilde"][perm].copy()     # law outputs are in ordinary order
        self.law.set_parameters(self.layout.pack(**th), self.law.p0)
        out = self.law.compute_X(X0, t0)
        th["z2_off"] = out["z2_tilde"][perm].copy()
        self.law.set_parameters(self.layout.pack(**th), self.law.p0)

    def limit(self, tau_raw: np.ndarray, tau_prev: np.ndarray | None, dt: float, out: np.ndarray) -> np.ndarray:
        """Saturate, then rate-limit against the previous command (in place into ``out``).

        Allocation-free: the rate bound r·dt is clipped elementwise; joints with the
        rate limit off (r = 0) carry an infinite bound.
        """
        np.minimum(tau_raw, self.torque_limit, out=out)
        np.maximum(out, self._neg_limit, out=out)
        if tau_prev is not None and dt > 0 and self._rate_on:
            np.multiply(self._rate, dt, out=self._step)
            np.subtract(tau_prev, self._step, out=self._lo)
            np.add(tau_prev, self._step, out=self._hi)
            np.minimum(out, self._hi, out=out)
            np.maximum(out, self._lo, out=out)
        return out

    def __post_init__(self):
        r = np.asarray(self.torque_rate_limit, float)
        self._rate_on = bool(np.any(r > 0))
        self._neg_limit = -np.asarray(self.torque_limit, float)
        self._rate = np.where(r > 0, r, np.inf)
        self._step = np.zeros_like(r)
        self._lo = np.zeros_like(r)
        self._hi = np.zeros_like(r)

    def safe_command(self, q, qm, qmd) -> np.ndarray:
        K = np.asarray(self.values["joint_stiffness"])
        return K * (qm - q) - self.values["brake_damping"] * qmd


def law_parameters(v: dict, part: Partition) -> dict:
    perm = part.perm
    P = lambda name: np.asarray(v[name], float)[perm]  # noqa: E731  ordinary → paper order
    return dict(
        psi=P("psi"), beta1=P("beta1"), beta2=P("beta2"), Lambda=v["Lambda"],
        Lambda_lambda=v["Lambda_lambda"], alpha=v["alpha"],
        eta1=v["eta1"], eta2=P("eta2"), eta3=P("eta3"), eta4=P("eta4"),
        dphi_bar=v["dphi_bar"], dN_bar=P("dN_bar"), dw_bar=P("dw_bar"),
        u=v["u"], v_rho=v["v_rho"], rho_max=v["rho_max"],
        q2d_offset=v["reference.q2d.offset"], q2d_amp=v["reference.q2d.amplitude"],
        q2d_omega=v["reference.q2d.omega"], q2d_phase=v["reference.q2d.phase"],
        lamd_offset=v["reference.lambda_d.offset"], lamd_amp=v["reference.lambda_d.amplitude"],
        lamd_omega=v["reference.lambda_d.omega"], lamd_phase=v["reference.lambda_d.phase"],
        blend_T=v["start.blend_time_s"], delta_weighted=1.0 if v["delta_weighted"] else 0.0,
        nominal_reference=1.0 if v["nominal_acceleration"] == "reference" else 0.0,
    )


def nominal_parameters(v: dict, robot: FlexibleJointRobot) -> np.ndarray:
    return robot.layout.pack(v["link_lengths"], v["gravity"], v["link_mass_estimates"], v["joint_stiffness"],
                             v["rotor_inertia"], [v["constraint.normal_angle"], v["constraint.offset"]])


def build_controller(v: dict, *, compiled: bool | None = None) -> Controller:
    n = len(v["joint_names"])
    robot = FlexibleJointRobot(n, make_constraint(v["constraint.kind"]))
    part = Partition(n, v["constraint.dependent_joints"])
    layout = LawLayout(n, robot.m)
    base = law_parameters(v, part)
    theta0 = layout.pack(**base)
    law = SmoothSlidingModeLaw(robot, part, theta0, nominal_parameters(v, robot), compiled=compiled)
    return Controller(v, robot, part, law, layout, base, np.asarray(v["torque_limit"], float),
                      np.asarray(v["torque_rate_limit"], float))


def check_force_orientation(ctrl: Controller, q: np.ndarray) -> float:
    """Return A1 Λ_λ at q; with 'auto', flip Λ_λ so that it is negative (step1.py).

    Raises ParameterError naming 'Lambda_lambda' when 'as_given' and A1 Λ_λ > 0.
    """
    import casadi as cs  # local: only at start-up
    r, part = ctrl.robot, ctrl.partition
    A = np.array(cs.evalf(r.A(cs.DM(q), cs.DM(ctrl.law.p0)))).reshape(r.m, r.n)
    A1 = A[:, part.dependent]
    LL = np.asarray(ctrl.theta_base["Lambda_lambda"], float)
    prod = float(np.linalg.det(A1)) * float(np.prod(LL)) if r.m == 1 else float(np.linalg.det(A1 @ np.diag(LL)))
    if prod > 0:
        if ctrl.values["force_filter_orientation"] == "auto":
            ctrl.theta_base["Lambda_lambda"] = -LL
            ctrl.law.set_parameters(ctrl.layout.pack(**ctrl.theta_base), ctrl.law.p0)
            return -prod
        raise ParameterError(
            f"parameter 'Lambda_lambda': A1·Λ_λ = {prod:.3g} > 0 at the initial state q = {np.round(q, 4)}: "
            "the force filter would pull away from the surface and the z̃1 loop diverges (fjr_control/step1.py). "
            "Flip the sign of Lambda_lambda, use the other branch of the constraint, or set "
            "force_filter_orientation: auto")
    return prod


class SampledController:
    """The controller's answer to one sampled state, and everything it keeps between samples.

    The caller fills the measured part of the law's input ``X = (q, q̇2, q_m, q̇_m, λ, e_λ)``
    through the views ``q``, ``q2dot``, ``qm``, ``qmd``, ``lam`` (or ``X_measured`` at
    once), then calls :meth:`answer` with the state's stamp:

        first state:  check_force_orientation, Controller.start(X0), t0 = its stamp
        same stamp:   the same answer again (same e_λ, τ_prev and dt: a re-offered state)
        later stamp:  e_λ ← advance_filter(e_λ, λ̃_prev, dt),  dt = stamp difference
        then          τ_raw = law(X, t − t0);  τ = limit(τ_raw, τ_prev, dt)

    ``τ_prev`` is the last command handed out — an answer or a safe command — so the
    rate limit also smooths the way back from a safe command. A non-finite τ is not
    handed out: :meth:`answer` returns None with ``reason`` set, and the caller sends
    :meth:`safe`. Results are views into reused buffers.
    """

    def __init__(self, ctrl: Controller):
        self.ctrl = ctrl
        n, m = ctrl.robot.n, ctrl.robot.m
        k = n - m
        self.n, self.m, self.k = n, m, k
        X = self.X = np.zeros(3 * n + k + 2 * m)
        self.q, self.q2dot = X[:n], X[n:n + k]
        self.qm, self.qmd = X[n + k:2 * n + k], X[2 * n + k:3 * n + k]
        self.lam, self.e_lam_in = X[3 * n + k:3 * n + k + m], X[3 * n + k + m:]
        self.X_measured = X[:3 * n + k + m]
        self._X_valid = np.zeros_like(X)          # X of the last answered state (safe command)
        self.tau = np.zeros(n)                    # the last answer (after limits)
        self.tau_prev = np.zeros(n)               # the last command handed out
        self._tau_safe = np.zeros(n)
        self.out: dict = ctrl.law.out             # the law's outputs at the last answer
        self.reason = ""
        self.reset()

    def reset(self) -> None:
        """Forget the run: the next state starts it again (start blend, t0, filter)."""
        self.started = False
        self.t0_ns = 0
        self.last_ns: int | None = None
        self.e_lam = np.zeros(self.m)
        self._lam_tilde = np.zeros(self.m)
        self._have_prev = False
        self._ctx_tau_prev: np.ndarray | None = None
        self._ctx_dt = 0.0
        self.dt = 0.0                             # stamp difference to the previous answered state (0 at a replay)

    def t(self, ns: int) -> float:
        """Controller time of a stamp: seconds since the first answered state."""
        return (ns - self.t0_ns) / 1e9

    def answer(self, ns: int) -> np.ndarray | None:
        """τ for the state in ``X_measured`` at stamp ``ns``; None if non-finite (``reason``).

        Raises ParameterError at the first state if the force filter's orientation is
        unstable there (check_force_orientation with 'as_given').
        """
        ctrl, law = self.ctrl, self.ctrl.law
        if not self.started:
            check_force_orientation(ctrl, self.q.copy())
            self.e_lam_in[:] = 0.0
            ctrl.start(self.X.copy(), 0.0)
            self.started = True
            self.t0_ns = ns
            self.e_lam[:] = 0.0
            self._ctx_tau_prev, self._ctx_dt = None, 0.0
            self.dt = 0.0
        elif ns == self.last_ns:                  # the same state again: the same answer
            self.dt = 0.0
        else:
            dt = (ns - self.last_ns) / 1e9
            self.e_lam[:] = law.advance_filter(self.e_lam, self._lam_tilde, dt)
            self._ctx_tau_prev = self.tau_prev.copy() if self._have_prev else None
            self._ctx_dt = self.dt = dt
        self.last_ns = ns
        self.e_lam_in[:] = self.e_lam
        out = law.compute_X(self.X, (ns - self.t0_ns) / 1e9)
        tau = ctrl.limit(out["tau"], self._ctx_tau_prev, self._ctx_dt, self.tau)
        if not np.isfinite(tau).all():
            self.reason = f"law output non-finite: τ_raw = {out['tau'].tolist()}"
            return None
        self._lam_tilde[:] = out["lam_tilde"]
        self._X_valid[:] = self.X
        self.tau_prev[:] = tau
        self._have_prev = True
        return tau

    def saturated(self) -> bool:
        """Did the limits change the last answer?"""
        return not np.array_equal(self.tau, self.out["tau"])

    def safe(self) -> np.ndarray:
        """The safe command at the last answered state (zeros before one), handed out as a
        command (the next answer's rate limit starts from it). Always finite."""
        tau = self._tau_safe
        tau[:] = 0.0
        if self.started:
            n, k = self.n, self.k
            X = self._X_valid
            s = self.ctrl.safe_command(X[:n], X[n + k:2 * n + k], X[2 * n + k:3 * n + k])
            if np.isfinite(s).all():
                tau[:] = s
        self.tau_prev[:] = tau
        self._have_prev = True
        return tau

    def safe_preview(self) -> np.ndarray:
        """The safe command at the last answered state, without handing it out."""
        prev, have = self.tau_prev.copy(), self._have_prev
        tau = self.safe()
        self.tau_prev[:], self._have_prev = prev, have
        return tau

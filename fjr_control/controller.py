"""The runtime controller: the compiled law, its limits, and the per-sample loop logic.

:class:`Controller` binds the generated three-step law (``law.py``) to one parameter set
(saturation, rate limit, safe command, start blend). :class:`SampledController` is the
one implementation of what happens per sample — the start, the exact force-filter
advance over the stamp difference, the previous-torque context of the rate limit, the
same-stamp replay, the non-finite check and the safe command. The controller node and
``fjr-sim --mode sampled`` both call it, so a lockstep ROS run reproduces the offline
loop by construction. ROS-free; stamps are integer nanoseconds.

``build_controller`` dispatches on ``kind``: the smooth sliding-mode law, or a
baseline of ``baselines.py`` with the same signature and outputs; with
``force_measurement_filter_hz`` > 0 the law's X carries the force filter's states ζ
(step1.py), which :class:`SampledController` advances exactly; with ``angle_observer_hz``
> 0 it feeds the law observed angles (:meth:`SampledController._observe`).
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from fjr_common.params import ParameterError
from fjr_plant.constraint import Partition, make_constraint
from fjr_plant.model import FlexibleJointRobot

from .baselines import build_baseline_function
from .law import SmoothSlidingModeLaw
from .controller_config import CONTROLLER_SCHEMA
from .layout import LAW_INPUTS, LawLayout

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
    """θ's named values from validated parameters, each under its parameter's name
    (layout.LAW_INPUTS): 'joint' vectors permuted from joint order to the paper's, a bool
    as 0/1, a choice as its index (nominal_acceleration: model 0, reference 1)."""
    out = {}
    for name, space in LAW_INPUTS:
        value = v[name]
        if isinstance(value, bool):
            value = 1.0 if value else 0.0
        elif isinstance(value, str):
            value = float(CONTROLLER_SCHEMA.by_name[name].choices.index(value))
        elif space == "joint":
            value = np.asarray(value, float)[part.perm]
        out[name] = value
    return out


def nominal_parameters(v: dict, robot: FlexibleJointRobot) -> np.ndarray:
    """The controller's model parameters p0 (model.ParamLayout): the estimates, and the
    constraint's parameters as its kind packs them (``params_from_values``, as
    fjr_plant.plant_config.model_parameters: line (θ, d), circle (c_x, c_y, r, ±1))."""
    c = robot.constraint.params_from_values(v)
    return robot.layout.pack(v["link_lengths"], v["gravity"], v["link_mass_estimates"], v["joint_stiffness"],
                             v["rotor_inertia"], c)


def build_controller(v: dict, *, compiled: bool | None = None) -> Controller:
    n = len(v["joint_names"])
    robot = FlexibleJointRobot(n, make_constraint(v["constraint.kind"]))
    part = Partition(n, v["constraint.dependent_joints"])
    layout = LawLayout(n, robot.m)
    base = law_parameters(v, part)
    kind = v["kind"]
    function = None
    if kind != "smooth_sliding_mode":           # a baseline (baselines.py): same signature and outputs
        function = build_baseline_function(robot, part, kind)
        base["alpha"] = np.zeros(robot.m)         # the e_λ slot integrates λ̃ exactly (advance_filter)
        base["Lambda_lambda"] = np.ones(robot.m)
    theta0 = layout.pack(**base)
    force_filter = function is None and v["force_measurement_filter_hz"] > 0   # X gains ζ (step1.py)
    adaptation = function is None and v["adaptation"]      # X gains φ̂ (docs/adaptation.md)
    law = SmoothSlidingModeLaw(robot, part, theta0, nominal_parameters(v, robot), compiled=compiled,
                               function=function, force_filter=force_filter, adaptation=adaptation)
    return Controller(v, robot, part, law, layout, base, np.asarray(v["torque_limit"], float),
                      np.asarray(v["torque_rate_limit"], float))


def _link_velocity_function(ctrl: Controller):
    """Compiled q̇ = J(q) q̇2 in ordinary order (the angle observer of SampledController)."""
    import casadi as cs  # local: only at start-up
    from fjr_plant.codegen import compile_function
    from .reduced import PaperFrame, Variables
    X = Variables(ctrl.robot.n, ctrl.robot.m)
    p0 = cs.SX.sym("p0", ctrl.robot.layout.size)
    F = PaperFrame(ctrl.robot, ctrl.partition, X, p0)
    return compile_function(cs.Function("fjr_link_velocity", [X.q, X.q2dot, p0], [cs.densify(F.qdot)]))


def check_force_orientation(ctrl: Controller, q: np.ndarray) -> float:
    """Return A1 Λ_λ at q; with 'auto', flip Λ_λ so that it is negative (step1.py).

    Raises ParameterError naming 'Lambda_lambda' when 'as_given' and A1 Λ_λ > 0.
    A baseline kind (baselines.py) has no force filter: nothing is checked or flipped.
    """
    import casadi as cs  # local: only at start-up
    r, part = ctrl.robot, ctrl.partition
    if ctrl.values.get("kind", "smooth_sliding_mode") != "smooth_sliding_mode":
        return 0.0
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
                      (φ̂ = φ0 with adaptation on)
        same stamp:   the same answer again (same e_λ, τ_prev and dt: a re-offered state)
        later stamp:  e_λ ← advance_filter(e_λ, λ̃_prev, dt),  dt = stamp difference
                      (ζ ← advance_zeta(ζ, λ_prev, dt) with the force measurement filter;
                       φ̂ ← advance_phi_hat(φ̂, φ̂̇_prev, dt) with adaptation: ``phi_hat``)
        then          τ_raw = law(X, t − t0);  τ = limit(τ_raw, τ_prev, min dt so far)

    With the angle observer on, ``q`` and ``qm`` are replaced by the estimates q̂, q̂_m
    inside :meth:`answer` (the views then hold the estimates).

    The rate limit's interval is the stamp difference, at most the control period (``period_s``,
    the expected one; without it the median of the recent stamp differences): after a gap the
    command may move as far as in one period, not rate × gap.

    ``τ_prev`` is the last command handed out — an answer or a safe command — so the
    rate limit also smooths the way back from a safe command. A non-finite τ is not
    handed out: :meth:`answer` returns None with ``reason`` set, and the caller sends
    :meth:`safe`. Results are views into reused buffers.
    """

    def __init__(self, ctrl: Controller, period_s: float | None = None):
        self.ctrl = ctrl
        self.period_s = period_s                  # the expected control period (rate_hz); None: measured
        n, m = ctrl.robot.n, ctrl.robot.m
        k = n - m
        self.n, self.m, self.k = n, m, k
        nz = ctrl.law.n_zeta
        X = self.X = np.zeros(3 * n + k + 2 * m + nz + ctrl.law.n_phi)
        self.q, self.q2dot = X[:n], X[n:n + k]
        self.qm, self.qmd = X[n + k:2 * n + k], X[2 * n + k:3 * n + k]
        self.lam, self.e_lam_in = X[3 * n + k:3 * n + k + m], X[3 * n + k + m:3 * n + k + 2 * m]
        self.zeta_in = X[3 * n + k + 2 * m:3 * n + k + 2 * m + nz]   # force measurement filter (empty when off)
        self.phi_hat_in = X[3 * n + k + 2 * m + nz:]  # adapted link masses φ̂ (empty when off; docs/adaptation.md)
        self.X_measured = X[:3 * n + k + m]
        self._X_valid = np.zeros_like(X)          # X of the last answered state (safe command)
        self.tau = np.zeros(n)                    # the last answer (after limits)
        self.tau_prev = np.zeros(n)               # the last command handed out
        self._tau_safe = np.zeros(n)
        self.out: dict = ctrl.law.out             # the law's outputs at the last answer
        self.reason = ""
        # the angle observer (option angle_observer_hz > 0): see _observe
        self._obs_L = 2 * np.pi * float(ctrl.values.get("angle_observer_hz", 0.0))
        if self._obs_L > 0:
            self._qdot_f = _link_velocity_function(ctrl)
        self._q_hat = np.zeros(n)
        self._qm_hat = np.zeros(n)
        self._qdot_prev = np.zeros(n)
        self._qmd_prev = np.zeros(n)
        self._qdot_now = np.zeros(n)
        self.reset()

    def _observe(self, first: bool, dt: float) -> None:
        """Replace the measured q, q_m in X by the angle observer's estimates (option
        ``angle_observer_hz`` = f_o > 0; off: nothing happens).

        A complementary filter per angle: the estimate integrates the measured velocity
        (q̇ = J(q̂) q̇2 for the links, q̇_m for the rotors) by the trapezoid over the stamp
        difference, then moves toward the measured angle by 1 − e^{−L dt}, L = 2π f_o:
        ŷ ← ŷ + dt (ẏ_prev + ẏ)/2,  ŷ ← ŷ + (1 − e^{−L dt}) (y − ŷ). The law's nominal field
        f0 already says q̇ = J q̇2 and q̇_m (step2.py), which is the estimate's own motion; the
        correction L (y − ŷ) is what f0 leaves out (small: L times the angle noise). White
        angle noise reaches τ attenuated by ≈ √(L dt / 2) instead of through the law's
        high position gains (ψ Λ β1 β2 ≈ 7·10⁴ N·m/rad in the paper's gains)."""
        f = self._qdot_f
        f.inputs[0][:] = self._q_hat if not first else self.q
        f.inputs[1][:] = self.q2dot
        f.inputs[2][:] = self.ctrl.law.p0
        self._qdot_now[:] = f.eval()[0]
        if first:
            self._q_hat[:] = self.q
            self._qm_hat[:] = self.qm
        elif dt > 0:
            g = -np.expm1(-self._obs_L * dt)
            self._q_hat += 0.5 * dt * (self._qdot_prev + self._qdot_now)
            self._qm_hat += 0.5 * dt * (self._qmd_prev + self.qmd)
            self._q_hat += g * (self.q - self._q_hat)
            self._qm_hat += g * (self.qm - self._qm_hat)
        if dt > 0 or first:
            self._qdot_prev[:] = self._qdot_now
            self._qmd_prev[:] = self.qmd
        self.q[:] = self._q_hat
        self.qm[:] = self._qm_hat

    def reset(self) -> None:
        """Forget the run: the next state starts it again (start blend, t0, filter)."""
        self.started = False
        self.answers = 0                          # answers handed out since the (re)start
        self.t0_ns = 0
        self.last_ns: int | None = None
        self.e_lam = np.zeros(self.m)
        self._lam_tilde = np.zeros(self.m)
        self.zeta = np.zeros(self.ctrl.law.n_zeta)
        self._lam_prev = np.zeros(self.m)
        # the adapted masses (option adaptation): φ̂ at the last answer and its rate there (held over dt)
        self.phi_hat = np.zeros(self.ctrl.law.n_phi)
        self._phi_hat_dot = np.zeros(self.ctrl.law.n_phi)
        self._have_prev = False
        self._ctx_tau_prev: np.ndarray | None = None
        self._ctx_dt = 0.0
        self.dt = 0.0                             # stamp difference to the previous answered state (0 at a replay)
        self._recent_dt: collections.deque = collections.deque(maxlen=9)   # recent stamp differences

    def t(self, ns: int) -> float:
        """Controller time of a stamp: seconds since the first answered state."""
        return (ns - self.t0_ns) / 1e9

    def answer(self, ns: int) -> np.ndarray | None:
        """τ for the state in ``X_measured`` at stamp ``ns``; None if non-finite (``reason``).

        Raises ParameterError at the first state if the force filter's orientation is
        unstable there (check_force_orientation with 'as_given').
        """
        ctrl, law = self.ctrl, self.ctrl.law
        if self._obs_L > 0:
            if not self.started:
                self._observe(True, 0.0)
            elif ns != self.last_ns:
                self._observe(False, (ns - self.last_ns) / 1e9)
            else:                                 # a replay: the same estimates
                self.q[:] = self._q_hat
                self.qm[:] = self._qm_hat
        if not self.started:
            check_force_orientation(ctrl, self.q.copy())
            self.e_lam_in[:] = 0.0
            if self.zeta.size:                    # the force measurement filter starts at rest at λ(0)
                self.zeta[:] = np.tile(self.lam, self.zeta.size // self.m)
                self.zeta_in[:] = self.zeta
            if self.phi_hat.size:                 # adaptation starts at the estimates φ0
                self.phi_hat[:] = ctrl.robot.unpack(law.p0)["masses"]
                self._phi_hat_dot[:] = 0.0
                self.phi_hat_in[:] = self.phi_hat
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
            if self.zeta.size:                    # λ of the previous state held over dt
                self.zeta[:] = law.advance_zeta(self.zeta, self._lam_prev, dt)
            if self.phi_hat.size:                 # the previous rate held over dt, then projected
                self.phi_hat[:] = law.advance_phi_hat(self.phi_hat, self._phi_hat_dot, dt)
            self._ctx_tau_prev = self.tau_prev.copy() if self._have_prev else None
            self.dt = dt
            # the rate limit bounds the step between two commands: over a gap (a stalled plant, a
            # lost state) it allows what one control period allows, not rate × gap (ours); the
            # period is the expected one (rate_hz), else the median of the recent stamp differences
            recent = self._recent_dt
            recent.append(dt)
            period = self.period_s if self.period_s is not None else sorted(recent)[len(recent) // 2]
            self._ctx_dt = min(dt, period)
        self.last_ns = ns
        self.e_lam_in[:] = self.e_lam
        self.zeta_in[:] = self.zeta
        self.phi_hat_in[:] = self.phi_hat
        out = law.compute_X(self.X, (ns - self.t0_ns) / 1e9)
        tau = ctrl.limit(out["tau"], self._ctx_tau_prev, self._ctx_dt, self.tau)
        if not np.isfinite(tau).all():
            self.reason = f"law output non-finite: τ_raw = {out['tau'].tolist()}"
            return None
        self._lam_tilde[:] = out["lam_tilde"]
        self._lam_prev[:] = self.lam
        if self.phi_hat.size:
            self._phi_hat_dot[:] = out["phi_hat_dot"]
        self._X_valid[:] = self.X
        self.tau_prev[:] = tau
        self._have_prev = True
        self.answers += 1
        return tau

    def saturated(self) -> bool:
        """Did the limits change the last answer?"""
        return not np.array_equal(self.tau, self.out["tau"])

    def safe(self, *, current: bool = False) -> np.ndarray:
        """The safe command at the last answered state (zeros before one) — with ``current``, at
        the state now in ``X_measured`` (a supervisor's stop, after a gap) — saturated at
        torque_limit, handed out as a command (the next answer's rate limit starts from it).
        Always finite."""
        tau = self._tau_safe
        tau[:] = 0.0
        if self.started or current:
            n, k = self.n, self.k
            X = self.X if current else self._X_valid
            s = self.ctrl.safe_command(X[:n], X[n + k:2 * n + k], X[2 * n + k:3 * n + k])
            if np.isfinite(s).all():
                np.clip(s, -self.ctrl.torque_limit, self.ctrl.torque_limit, out=tau)   # within the limit too
        self.tau_prev[:] = tau
        self._have_prev = True
        return tau

    def safe_preview(self) -> np.ndarray:
        """The safe command at the last answered state, without handing it out."""
        prev, have = self.tau_prev.copy(), self._have_prev
        tau = self.safe()
        self.tau_prev[:], self._have_prev = prev, have
        return tau

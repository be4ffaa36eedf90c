"""Unilateral and compliant contact of the end effector with the surface, with optional friction.

The paper (and :class:`fjr_plant.simulator.Simulator`) holds the end effector on the surface
σ(q) = 0 with a multiplier λ of either sign: a **bilateral**, frictionless constraint. This
module adds the plant models for real tasks (docs/contact.md has the equations):

* ``unilateral`` — exact complementarity ``σ ≥ 0, λ ≥ 0, σ λ = 0`` as a hybrid system of modes
  (``free`` flight, ``slide`` on the surface, ``stick`` at a point), switched at events that are
  located to round-off by Brent's method (``scipy.optimize.brentq``) on the RK4 step itself
  (the event function evaluated after one RK4 step of length θ from the sub-step start, so the
  state at the event is the integrator's own). Events: impact (σ → 0⁻ in flight), release
  (λ → 0⁻ in contact), and with Coulomb friction slip → stick (v_t → 0) and stick → slip
  (|F_t| → μλ). An impact applies Newton's law with restitution e on the link side only.
* ``compliant`` — a penalty contact: λ = max(0, k δ + c δ̇) (Kelvin–Voigt) or
  λ = max(0, δ^p (k + c δ̇)) (Hunt–Crossley), δ = max(0, −σ) the penetration, in the ODE.

Friction (``unilateral`` and ``compliant``): Coulomb along the surface tangent, exact stick–slip
events (``coulomb``, unilateral only), or ``tanh``-smoothed, F_t = −μ λ tanh(v_t / v_ε).

The sub-step grid is the same fixed grid as the bilateral simulator's (h = dt/substeps); an event
inside a sub-step splits it (RK4 to the event, the transition, RK4 over the rest), so the run is
deterministic: same inputs → same bits. Only one constraint row (m = 1: one surface) is handled.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import casadi as cs
import numpy as np

from .codegen import compile_function
from .model import FlexibleJointRobot
from .simulator import Outputs, Simulator, build_projection

__all__ = ["ContactParams", "ContactEvent", "ContactSimulator", "MODELS", "FRICTIONS", "COMPLIANT_LAWS"]

MODELS = ("bilateral", "unilateral", "compliant")
FRICTIONS = ("none", "coulomb", "tanh")
COMPLIANT_LAWS = ("kelvin_voigt", "hunt_crossley")

# Indices of the contact parameter vector ``cp`` (an input of every generated contact function).
_MU, _S, _EPS, _K, _C, _P, _HC, _XS0, _XS1 = range(9)
_NCP = 9


@dataclass(frozen=True)
class ContactParams:
    """The contact model and its constants (checked here: a bad value is an error naming it).

    model          'bilateral' (the paper: λ of any sign, no friction; :class:`Simulator`),
                   'unilateral' (exact complementarity, impacts) or 'compliant' (penalty).
    restitution    e ∈ [0, 1]: Newton's impact law σ̇⁺ = −e σ̇⁻ (unilateral).
    zeno_velocity  impacts with |σ̇⁻| below this (m/s) are plastic (e = 0): ends a bounce
                   sequence after finitely many impacts (the Zeno guard, unilateral).
    friction       'none', 'coulomb' (stick–slip events; unilateral only) or 'tanh'.
    mu             Coulomb coefficient μ ≥ 0.
    friction_velocity  v_ε of the tanh friction (m/s).
    stiffness, damping, law, exponent   the compliant model: k (N/m), c (N·s/m),
                   'kelvin_voigt' | 'hunt_crossley', exponent p (Hunt–Crossley).
    """

    model: str = "bilateral"
    restitution: float = 0.0
    zeno_velocity: float = 1e-3
    friction: str = "none"
    mu: float = 0.0
    friction_velocity: float = 1e-3
    stiffness: float = 1e5
    damping: float = 100.0
    law: str = "kelvin_voigt"
    exponent: float = 1.5

    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"'contact.{name}': {why}")
        if self.model not in MODELS:
            bad("model", f"unknown model {self.model!r}; known: {list(MODELS)}")
        if self.friction not in FRICTIONS:
            bad("friction", f"unknown friction {self.friction!r}; known: {list(FRICTIONS)}")
        if self.law not in COMPLIANT_LAWS:
            bad("compliant_law", f"unknown law {self.law!r}; known: {list(COMPLIANT_LAWS)}")
        for name in ("restitution", "zeno_velocity", "mu", "friction_velocity", "stiffness", "damping",
                     "exponent"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                bad(name, f"must be a finite number, got {v!r}")
        if not 0.0 <= self.restitution <= 1.0:
            bad("restitution", f"must be in [0, 1], got {self.restitution}")
        if self.zeno_velocity < 0:
            bad("zeno_velocity", f"must be ≥ 0, got {self.zeno_velocity}")
        if self.mu < 0:
            bad("friction_coefficient", f"must be ≥ 0, got {self.mu}")
        if self.friction_velocity <= 0:
            bad("friction_velocity", f"must be > 0, got {self.friction_velocity}")
        if self.stiffness <= 0:
            bad("stiffness", f"must be > 0, got {self.stiffness}")
        if self.damping < 0:
            bad("damping", f"must be ≥ 0, got {self.damping}")
        if self.exponent < 1:
            bad("hunt_crossley_exponent", f"must be ≥ 1, got {self.exponent}")
        if self.model == "bilateral" and self.friction != "none":
            bad("friction", "the bilateral model is the paper's frictionless constraint; friction needs "
                "contact.model 'unilateral' or 'compliant'")
        if self.model == "compliant" and self.friction == "coulomb":
            bad("friction", "'coulomb' (exact stick–slip events) needs contact.model 'unilateral'; "
                "use 'tanh' with the compliant model")

    @property
    def has_friction(self) -> bool:
        return self.friction != "none" and self.mu > 0


@dataclass(frozen=True)
class ContactEvent:
    """One switch of the contact mode, at the located time ``t``.

    ``kind``: 'impact', 'release', 'stick', 'slip', 'graze'. For an impact: ``impulse`` Λ (N·s,
    > 0: the surface pushes), ``normal_velocity`` σ̇⁻ (m/s, < 0: approaching), ``restitution``
    the e applied (0 below the Zeno guard), ``kinetic_energy_change`` T⁺ − T⁻ (J, link side).
    ``state_before`` / ``state_after``: x = (q, q̇, q_m, q̇_m) at the event, before and after the
    switch (they differ only in q̇ at an impact, and by a round-off projection of q).
    """

    t: float
    kind: str
    before: str
    after: str
    impulse: float = 0.0
    normal_velocity: float = 0.0
    restitution: float = 0.0
    kinetic_energy_change: float = 0.0
    state_before: np.ndarray | None = None
    state_after: np.ndarray | None = None


def _terms(robot: FlexibleJointRobot):
    """SX expressions on the robot's own symbols: f = K(q_m − q) − C q̇ − G, M, A, Ȧq̇, the unit
    tangent Jacobian A_t = t̂ᵀ J (t̂ = (−g_y, g_x)/|g|, g = ∂σ/∂x), v_t = A_t q̇, J, J̇q̇, g, t̂."""
    q, qd, qm, p = robot.q, robot.qd, robot.qm, robot.p
    M = robot.M(q, p)
    f = robot.spring(q, qm, p) - robot.C(q, qd, p) @ qd - robot.G(q, p)
    A = robot.A(q, p)
    Adqd = robot.Adot_qd(q, qd, p)
    x_ee = robot.end_effector(q, p)
    J = cs.jacobian(x_ee, q)
    Jdqd = cs.jtimes(J @ qd, q, qd)
    xs = cs.SX.sym("xs", 2)
    c = p[robot.layout.constraint]
    g = cs.substitute(cs.jacobian(robot.constraint.sigma(xs, c), xs), xs, x_ee)   # 1×2, |g| = 1 on the surface
    gn = cs.sqrt(g[0] ** 2 + g[1] ** 2)
    tvec = cs.vertcat(-g[1], g[0]) / gn
    At = tvec.T @ J
    return dict(M=M, f=f, A=A, Adqd=Adqd, x_ee=x_ee, J=J, Jdqd=Jdqd, g=g, t=tvec, At=At, vt=At @ qd,
                sigma=robot.sigma(q, p))


def _dynamics(robot: FlexibleJointRobot, mode: str, T: dict, cp, tau_total):
    """(q̈, q̈_m, λ, F_t) in one mode. λ: normal multiplier (> 0 pressing); F_t: tangential force
    on the end effector along t̂."""
    q, qd, qm, p = robot.q, robot.qd, robot.qm, robot.p
    M, f, A, At = T["M"], T["f"], T["A"], T["At"]
    mu = cp[_MU]
    zero = cs.SX(0)
    if mode == "free":
        qdd = cs.solve(M, f)
        lam, Ft = zero, zero
    elif mode == "slide":
        # Sliding (or frictionless) contact: M q̈ = f + (Aᵀ − μ s A_tᵀ) λ, A q̈ + Ȧ q̇ = 0.
        # s = sign(v_t) held during a slide (an input: exact Coulomb), or tanh(v_t/v_ε) (smoothed)
        s = cs.if_else(cp[_EPS] > 0, cs.tanh(T["vt"] / cp[_EPS]), cp[_S])
        W = A.T - mu * s * At.T
        MiW = cs.solve(M, W)
        lam = -(A @ cs.solve(M, f) + T["Adqd"]) / (A @ MiW)
        qdd = cs.solve(M, f + W @ lam)
        Ft = -mu * s * lam
    elif mode == "stick":
        # Stuck end effector: x_ee fixed, J q̈ + J̇ q̇ = 0, M q̈ = f + Jᵀ F; F = gᵀ λ + t̂ F_t.
        J = T["J"]
        MiJt = cs.solve(M, J.T)
        F = -cs.solve(J @ MiJt, J @ cs.solve(M, f) + T["Jdqd"])
        qdd = cs.solve(M, f + J.T @ F)
        g = T["g"]
        lam = (g @ F) / (g @ g.T)
        Ft = T["t"].T @ F
    elif mode == "compliant":
        # Penalty contact (no constraint): δ = −σ > 0 the penetration, δ̇ = −A q̇.
        delta = -T["sigma"]
        ddot = -(A @ qd)
        kv = cp[_K] * delta + cp[_C] * ddot
        dp = cs.power(cs.fmax(delta, 0), cp[_P])
        hc = dp * (cp[_K] + cp[_C] * ddot)
        lam = cs.if_else(delta > 0, cs.fmax(cs.if_else(cp[_HC] > 0, hc, kv), 0), 0)
        Ft = -mu * lam * cs.tanh(T["vt"] / cp[_EPS])
        qdd = cs.solve(M, f + A.T @ lam + At.T @ Ft)
    else:  # pragma: no cover - internal
        raise ValueError(mode)
    P = robot.unpack(p)
    qmdd = (tau_total - robot.spring(q, qm, p)) / P["rotor_inertia"]
    return qdd, qmdd, lam, Ft


def _stick_projection(robot: FlexibleJointRobot, T: dict, steps: int = 2):
    """x ↦ x with x_ee(q) = x_s (Gauss–Newton q ← q − Jᵀ(JJᵀ)⁻¹(x_ee − x_s)) and J q̇ = 0
    (M-orthogonal: the smallest change of kinetic energy)."""
    n = robot.n
    x = cs.SX.sym("x", 4 * n)
    cp = cs.SX.sym("cp", _NCP)
    p = robot.p
    fx = cs.Function("xJ", [robot.q, p], [T["x_ee"], T["J"]])
    fM = cs.Function("M", [robot.q, p], [T["M"]])
    q, qd = x[:n], x[n:2 * n]
    xs = cs.vertcat(cp[_XS0], cp[_XS1])
    for _ in range(steps):
        xe, J = fx(q, p)
        q = q - J.T @ cs.solve(J @ J.T, xe - xs)
    _, J = fx(q, p)
    MiJt = cs.solve(fM(q, p), J.T)
    qd = qd - MiJt @ cs.solve(J @ MiJt, J @ qd)
    return cs.Function("fjr_stick_project", [x, p, cp], [cs.vertcat(q, qd, x[2 * n:])])


def build_contact_functions(robot: FlexibleJointRobot) -> dict[str, cs.Function]:
    """The generated functions of the contact simulator.

    ``step_<mode>(x, t, τ, dist, p, cp, h) → (x⁺, g(x⁺))``: one classical RK4 step of size h in
    a mode (slide: then the bilateral simulator's projection onto σ = 0, A q̇ = 0; stick: onto
    x_ee = x_s, J q̇ = 0; free and compliant: none) and the mode's event functions at x⁺.
    ``probe(x, p, cp)``: every event function
    and output at a state. ``impact(x, p, e)``: Newton's impact law on the link side.
    """
    n = robot.n
    T = _terms(robot)
    q, qd, qm, qmd, p = robot.q, robot.qd, robot.qm, robot.qmd, robot.p
    xsym = cs.vertcat(q, qd, qm, qmd)
    t = cs.SX.sym("t")
    tau = cs.SX.sym("tau", n)
    dist = cs.SX.sym("dist", 4 * n)
    cp = cs.SX.sym("cp", _NCP)
    d0, d_amp, d_omega, d_phase = (dist[i * n:(i + 1) * n] for i in range(4))
    tau_d = d0 + d_amp * cs.sin(d_omega * t + d_phase)
    out: dict[str, cs.Function] = {}
    dyn = {}
    for mode in ("free", "slide", "stick", "compliant"):
        qdd, qmdd, lam, Ft = _dynamics(robot, mode, T, cp, tau + tau_d)
        dyn[mode] = cs.Function(f"fjr_rhs_{mode}", [xsym, t, tau, dist, p, cp],
                                [cs.densify(cs.vertcat(qd, qdd, qmd, qmdd)), cs.densify(lam), cs.densify(Ft)])
    proj_slide = build_projection(robot)
    proj_stick = _stick_projection(robot, T)
    X = cs.SX.sym("x", 4 * n)
    H = cs.SX.sym("h")
    zt, zn, zd = cs.SX.zeros(1), cs.SX.zeros(n), cs.SX.zeros(4 * n)
    fvt = cs.Function("vt", [xsym, p], [T["vt"]])
    fsig = cs.Function("sig", [xsym, p], [T["sigma"]])
    for mode, rhs in dyn.items():
        def fx(xx, tt, rhs=rhs):
            return rhs(xx, tt, tau, dist, p, cp)[0]
        k1 = fx(X, t)
        k2 = fx(X + 0.5 * H * k1, t + 0.5 * H)
        k3 = fx(X + 0.5 * H * k2, t + 0.5 * H)
        k4 = fx(X + H * k3, t + H)
        xn = X + (H / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        if mode == "slide":
            xn = proj_slide(xn, p)
        elif mode == "stick":
            xn = proj_stick(xn, p, cp)
        # the mode's event functions at x⁺ (g ≥ 0 keeps the mode valid; ContactSimulator.GUARDS)
        lam_n, ft_n = rhs(xn, zt, zn, zd, p, cp)[1:]
        if mode == "free":
            guards = cs.vertcat(fsig(xn, p), 1.0)
        elif mode == "slide":
            guards = cs.vertcat(lam_n, cp[_S] * fvt(xn, p))
        elif mode == "stick":
            guards = cs.vertcat(lam_n, cp[_MU] * lam_n - cs.fabs(ft_n))
        else:
            guards = cs.vertcat(1.0, 1.0)
        out[f"step_{mode}"] = cs.Function(f"fjr_cstep_{mode}", [X, t, tau, dist, p, cp, H],
                                          [cs.densify(xn), cs.densify(guards)],
                                          ["x", "t", "tau", "dist", "p", "cp", "h"], ["x_next", "guards"])
    # probe: σ, σ̇ = A q̇, v_t, (λ, F_t) of slide / stick / compliant, x_ee, g, t̂, W = A M⁻¹ Aᵀ, energy
    lam_sl, ft_sl = dyn["slide"](xsym, zt, cs.SX.zeros(n), zd, p, cp)[1:]
    lam_st, ft_st = dyn["stick"](xsym, zt, cs.SX.zeros(n), zd, p, cp)[1:]
    lam_co, ft_co = dyn["compliant"](xsym, zt, cs.SX.zeros(n), zd, p, cp)[1:]
    A, M = T["A"], T["M"]
    W = A @ cs.solve(M, A.T)
    s_sl = cs.if_else(cp[_EPS] > 0, cs.tanh(T["vt"] / cp[_EPS]), cp[_S])
    W_slide = A @ cs.solve(M, A.T - cp[_MU] * s_sl * T["At"].T)     # > 0: the slide's λ is unique (no Painlevé)
    energy = robot.energy(q, qd, qm, qmd, p)
    kin = 0.5 * qd.T @ M @ qd
    outs = [T["sigma"], A @ qd, T["vt"], lam_sl, ft_sl, lam_st, ft_st, lam_co, ft_co, T["x_ee"], T["g"].T,
            T["t"], W, W_slide, energy, kin]
    names = ["sigma", "sigma_dot", "v_t", "lam_slide", "ft_slide", "lam_stick", "ft_stick", "lam_compliant",
             "ft_compliant", "x_ee", "g", "tangent", "W", "W_slide", "energy", "kinetic"]
    out["probe"] = cs.Function("fjr_contact_probe", [xsym, p, cp], [cs.densify(cs.reshape(o, -1, 1)) for o in outs],
                               ["x", "p", "cp"], names)
    # impact: q onto σ = 0 (Gauss–Newton, a round-off correction at a located event), then
    # q̇⁺ = q̇⁻ + M⁻¹Aᵀ Λ with Λ = −(1 + e) A q̇⁻ / (A M⁻¹ Aᵀ)  ⇒  A q̇⁺ = −e A q̇⁻.
    e = cs.SX.sym("e")
    qq = X[:n]
    for _ in range(2):
        qq = qq - robot.A(qq, p).T @ cs.solve(robot.A(qq, p) @ robot.A(qq, p).T, robot.sigma(qq, p))
    Aq = robot.A(qq, p)
    Mq = robot.M(qq, p)
    MiAt = cs.solve(Mq, Aq.T)
    vminus = Aq @ X[n:2 * n]
    Lam = -(1 + e) * vminus / (Aq @ MiAt)
    qdp = X[n:2 * n] + MiAt @ Lam
    out["impact"] = cs.Function("fjr_impact", [X, p, e], [cs.densify(cs.vertcat(qq, qdp, X[2 * n:])), Lam, vminus],
                                ["x", "p", "e"], ["x_plus", "impulse", "v_minus"])
    return out


def _period_function(step: cs.Function, robot: FlexibleJointRobot, substeps: int) -> cs.Function:
    """``substeps`` calls of a mode's step function chained (CasADi ``mapaccum``: a C loop):
    (x0, t_i, τ, dist, p, cp, h) → (the states after each sub-step, their guards), 4n×S and 2×S.
    The sub-step start times t_i are an input, as the sub-step by sub-step path computes them."""
    n = robot.n
    acc = step.mapaccum(f"{step.name()}_acc", substeps, 1)
    X0 = cs.MX.sym("x", 4 * n)
    TS = cs.MX.sym("ts", substeps)
    TAU = cs.MX.sym("tau", n)
    DIST = cs.MX.sym("dist", 4 * n)
    P = cs.MX.sym("p", robot.layout.size)
    CP = cs.MX.sym("cp", _NCP)
    H = cs.MX.sym("h")
    xs, gs = acc(X0, TS.T, cs.repmat(TAU, 1, substeps), cs.repmat(DIST, 1, substeps), cs.repmat(P, 1, substeps),
                 cs.repmat(CP, 1, substeps), cs.repmat(H, 1, substeps))
    return cs.Function(f"{step.name()}_period", [X0, TS, TAU, DIST, P, CP, H], [cs.vec(xs), cs.vec(gs)])


class ContactSimulator(Simulator):
    """:class:`Simulator` with a unilateral or compliant contact (same API: ``step``,
    ``advance``, ``outputs``, ``reset``), plus :meth:`reset_free` (a start off the surface),
    ``mode`` ('free' | 'slide' | 'stick' | 'compliant'), ``in_contact`` and ``events`` (the
    located mode switches, the latest ``max_events`` kept).

    ``contact`` is a :class:`ContactParams` with model 'unilateral' or 'compliant'.
    """

    #: Mode switches allowed inside one sub-step before the run is declared chattering.
    MAX_SWITCHES_PER_SUBSTEP = 200

    def __init__(self, robot: FlexibleJointRobot, p: np.ndarray, *, dt: float, substeps: int = 4,
                 disturbance: np.ndarray | None = None, compiled: bool | None = None,
                 contact: ContactParams = ContactParams("unilateral"), max_events: int = 10_000):
        if contact.model == "bilateral":
            raise ValueError("contact.model 'bilateral' is the plain Simulator; ContactSimulator needs "
                             "'unilateral' or 'compliant'")
        if robot.m != 1:
            raise ValueError(f"unilateral/compliant contact handles one surface (one constraint row), "
                             f"this constraint has {robot.m}")
        super().__init__(robot, p, dt=dt, substeps=substeps, disturbance=disturbance, compiled=compiled)
        self.contact = contact
        fns = build_contact_functions(robot)
        self._step_fn = {m: compile_function(fns[f"step_{m}"], compiled=compiled)
                         for m in (("compliant",) if contact.model == "compliant" else ("free", "slide", "stick"))}
        self._period_fn = {m: compile_function(_period_function(fns[f"step_{m}"], robot, substeps), compiled=compiled)
                           for m in self._step_fn}
        #: One generated call per period while no event occurs (False: sub-step by sub-step).
        self.fast_period = True
        self._probe = compile_function(fns["probe"], compiled=compiled)
        self._probe_names = tuple(fns["probe"].name_out())
        self._meas_buf = [np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(2), np.zeros(2), np.zeros(1)]
        self._impact = compile_function(fns["impact"], compiled=compiled)
        self.cp = np.zeros(_NCP)
        self.cp[_MU] = contact.mu if contact.friction != "none" else 0.0
        self.cp[_EPS] = contact.friction_velocity if contact.friction == "tanh" else 0.0
        if contact.model == "compliant":
            self.cp[_EPS] = contact.friction_velocity   # tanh friction (μ = 0 when 'none')
        self.cp[_K], self.cp[_C], self.cp[_P] = contact.stiffness, contact.damping, contact.exponent
        self.cp[_HC] = 1.0 if contact.law == "hunt_crossley" else 0.0
        self.cp[_S] = 1.0
        for f in (*self._step_fn.values(), *self._period_fn.values()):
            f.inputs[3][:] = self.dist
            f.inputs[4][:] = self.p
        self._probe.inputs[1][:] = self.p
        self._impact.inputs[1][:] = self.p
        self.mode = "compliant" if contact.model == "compliant" else "slide"
        self.events: collections.deque[ContactEvent] = collections.deque(maxlen=max_events)
        self.impacts = 0
        self._g_cache = None    # (mode, x, guards at x): the last accepted sub-step's end

    # -- initial state --------------------------------------------------------------
    def reset(self, q, qd_independent, qm, qmd, dependent, t0: float = 0.0) -> None:
        """On the surface (as :meth:`Simulator.reset`); the contact mode follows from the state
        (slide/stick if the surface must push, else free)."""
        super().reset(q, qd_independent, qm, qmd, dependent, t0)
        self.events.clear()
        self.impacts = 0
        if self.contact.model == "unilateral":
            self.mode = self._contact_mode(self.x, self.t)

    def reset_free(self, q, qd, qm, qmd, t0: float = 0.0) -> None:
        """Anywhere on the robot's side of the surface (σ(q) ≥ 0), all joint velocities given."""
        q = np.asarray(q, float)
        sig = self._probe_at(np.concatenate([q, np.zeros(3 * self.n)]))["sigma"][0]
        if sig < 0 and self.contact.model == "unilateral":
            raise ValueError(f"initial joint positions {q.tolist()} put the end effector {-sig:.3g} m "
                             "behind the surface (σ < 0); a unilateral contact needs σ ≥ 0")
        self.x = np.concatenate([q, np.asarray(qd, float), np.asarray(qm, float), np.asarray(qmd, float)])
        if self.x.shape != (4 * self.n,) or not np.all(np.isfinite(self.x)):
            raise ValueError(f"initial state must be 4 finite {self.n}-vectors, got {self.x}")
        self._t0 = self.t = float(t0)
        self.steps = 0
        self.events.clear()
        self.impacts = 0
        if self.contact.model == "unilateral":
            self.mode = "free" if sig > 0 else self._contact_mode(self.x, self.t)

    # -- stepping ---------------------------------------------------------------------
    def step(self, tau: np.ndarray) -> np.ndarray:
        self._integrate(tau, self.dt)
        self.steps += 1
        self.t = self._t0 + self.steps * self.dt
        return self.x

    def advance(self, tau: np.ndarray, h: float, *, completes_period: bool = False) -> np.ndarray:
        t_start = self.t
        self._integrate(tau, h)
        if completes_period:
            self.steps += 1
            self.t = self._t0 + self.steps * self.dt
        else:
            self.t = t_start + h
        return self.x

    def _integrate(self, tau, span: float) -> None:
        """``substeps`` sub-steps of span/substeps. Fast path: the whole span in the current mode
        as one generated call (every sub-step's state and guards); if no guard fails it is
        the result, else stepping resumes sub-step by sub-step from the last good one (the same
        operations either way: the same bits as :meth:`_substep` throughout)."""
        S = self.substeps
        h = span / S
        tau = np.asarray(tau, float)
        for f in self._step_fn.values():
            f.inputs[2][:] = tau
        x = self.x
        t0 = self.t
        start = 0
        if self.fast_period:
            mode = self.mode
            names = self._guard_names(mode)
            f = self._period_fn[mode]
            f.inputs[0][:] = x
            ts = f.inputs[1]
            for i in range(S):
                ts[i] = t0 + i * h
            f.inputs[2][:] = tau
            f.inputs[5][:] = self.cp
            f.inputs[6][0] = h
            xs, gs = f.eval()                      # flat: sub-step j's state / guards at [j·4n:], [2j:]
            rows = gs[0::2] if len(names) == 1 else gs
            if not names or rows.min() >= 0:
                start = S
            else:
                start = next(j for j in range(S) if min(gs[2 * j:2 * j + len(names)]) < 0)
            if start > 0:
                m4 = 4 * self.n
                x = xs[(start - 1) * m4:start * m4].copy()
                self._g_cache = (mode, x, gs[2 * (start - 1):2 * start].copy())
        for i in range(start, S):
            x = self._substep(x, t0 + i * h, h)
        self.x[:] = x

    def _rk(self, mode: str, x, t: float, h: float) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of size h in ``mode`` from (x, t): (x⁺, the mode's guards at x⁺)."""
        f = self._step_fn[mode]
        f.inputs[0][:] = x
        f.inputs[1][0] = t
        f.inputs[5][:] = self.cp
        f.inputs[6][0] = h
        x1, g1 = f.eval()
        return x1.copy(), g1.copy()

    def _probe_at(self, x) -> dict:
        f = self._probe
        f.inputs[0][:] = x
        f.inputs[2][:] = self.cp
        return dict(zip(self._probe_names, (o.copy() for o in f.eval())))

    #: The event functions of each mode, by the switch they cause when they cross zero from
    #: above (the rows of the ``guards`` output of the generated step functions).
    GUARDS = {"free": ("impact",), "slide": ("release", "stop"), "stick": ("release", "slip"), "compliant": ()}

    def _guard_names(self, mode: str) -> tuple[str, ...]:
        if mode == "slide" and not (self.contact.friction == "coulomb" and self.cp[_MU] > 0):
            return ("release",)
        return self.GUARDS[mode]

    def _substep(self, x, t: float, h: float) -> np.ndarray:
        """One sub-step of the fixed grid, split at every located event.

        An event: a guard g ≥ 0 of the mode is negative after the step. Its time θ is the root
        of θ ↦ g(RK4 step of length θ from the sub-step start) by Brent's method (to a few
        ulps of θ), then the switch, then the rest of the sub-step in the new mode. A guard
        already < 0 at the start (a tangency within round-off) switches at θ = 0.
        """
        remaining = h
        for _ in range(self.MAX_SWITCHES_PER_SUBSTEP):
            mode = self.mode
            x1, g1 = self._rk(mode, x, t, remaining)
            names = self._guard_names(mode)
            hits = [i for i in range(len(names)) if g1[i] < 0]
            if not hits:
                self._g_cache = (mode, x1, g1)
                return x1
            from scipy.optimize import brentq      # here: importing scipy costs a node ~1 s at start-up
            c = self._g_cache
            g0 = c[2] if c is not None and c[0] == mode and np.array_equal(c[1], x) else self._rk(mode, x, t, 0.0)[1]
            self._g_cache = None
            best_theta, best = remaining, None
            for i in hits:
                if g0[i] < 0 or (g0[i] == 0 and names[i] in ("release", "slip")):
                    theta = 0.0        # the guard already fails at the start (a tangency to round-off)
                else:
                    theta = brentq(lambda th, mode=mode, x=x, t=t, i=i: self._rk(mode, x, t, th)[1][i], 0.0, remaining,
                                   xtol=1e-15 * max(remaining, 1e-300), rtol=4 * np.finfo(float).eps, maxiter=200)
                if best is None or theta < best_theta:
                    best_theta, best = theta, names[i]
            xe = self._rk(mode, x, t, best_theta)[0] if best_theta > 0 else x.copy()
            te = t + best_theta
            x = self._switch(best, mode, xe, te, grazing=best_theta == 0.0)
            t = te
            remaining -= best_theta
            if remaining <= 0.0:
                return x
        raise RuntimeError(f"contact: more than {self.MAX_SWITCHES_PER_SUBSTEP} mode switches in one sub-step "
                           f"at t = {t:.9g} s (mode {self.mode}); the contact chatters — raise "
                           "contact.zeno_velocity or check the surface and the torques")

    # -- transitions --------------------------------------------------------------------
    def _record(self, **kw) -> None:
        self.events.append(ContactEvent(**kw))

    def _switch(self, name: str, mode: str, x, t: float, grazing: bool) -> np.ndarray:
        if name == "impact":
            return self._do_impact(x, t, grazing)
        if name == "release":
            self.mode = "free"
            self._record(t=t, kind="release", before=mode, after="free", state_before=x.copy(), state_after=x.copy())
            return x
        if name == "stop":       # slide → v_t = 0: stick if the cone holds the stick force, else reverse
            new = self._contact_mode(x, t, at_rest=True)
            self._record(t=t, kind="stick" if new == "stick" else "slip", before=mode, after=new,
                         state_before=x.copy(), state_after=x.copy())
            return x
        if name == "slip":       # stick → |F_t| = μλ: slide opposite to the stick force
            pr = self._probe_at(x)
            self.cp[_S] = -math.copysign(1.0, pr["ft_stick"][0])
            self.mode = "slide"
            self._record(t=t, kind="slip", before=mode, after="slide", state_before=x.copy(), state_after=x.copy())
            return x
        raise AssertionError(name)  # pragma: no cover

    def _do_impact(self, x, t: float, grazing: bool) -> np.ndarray:
        """Newton's impact law on the link side (rotor velocities and all positions continuous):
        q̇⁺ = q̇⁻ + M⁻¹Aᵀ Λ, Λ = −(1 + e) A q̇⁻ / (A M⁻¹ Aᵀ), so A q̇⁺ = −e A q̇⁻.

        Link-side kinetic energy, T = ½ q̇ᵀ M q̇ (M is continuous: q is): with v = A q̇⁻ and
        W = A M⁻¹ Aᵀ, T⁺ − T⁻ = Λ q̇⁻ᵀAᵀ + ½ Λ² A M⁻¹ Aᵀ = Λ v + ½ Λ² W, and with Λ above
        = −(1 + e) v²/W + ½ (1 + e)² v²/W = −(1 − e²)/2 · v² / W: no loss for e = 1, the kinetic
        energy of the normal relative velocity, −½ v²/W, for e = 0 — the standard result for a
        frictionless impulse (Kelvin's theorem; B. Brogliato, *Nonsmooth Mechanics*, Springer,
        3rd ed. 2016; F. Pfeiffer, C. Glocker, *Multibody Dynamics with Unilateral Contacts*,
        Wiley 1996).

        Zeno guard: |v| < ``zeno_velocity`` → e = 0 (plastic), so a bounce sequence (flight
        times ∝ v, v shrinking by e each impact) ends after finitely many impacts in contact.
        """
        pr = self._probe_at(x)
        v = float(pr["sigma_dot"][0])
        e = self.contact.restitution if abs(v) >= self.contact.zeno_velocity else 0.0
        f = self._impact
        f.inputs[0][:] = x
        f.inputs[2][0] = e
        xp, Lam, _ = (o.copy() for o in f.eval())
        T0 = float(pr["kinetic"][0])
        T1 = float(self._probe_at(xp)["kinetic"][0])
        self.impacts += 1
        before = self.mode
        if e > 0 and -e * v > 0:
            self.mode = "free"
        else:
            self.mode = self._contact_mode(xp, t)
        self._record(t=t, kind="graze" if grazing else "impact", before=before, after=self.mode,
                     impulse=float(Lam[0]), normal_velocity=v, restitution=e, kinetic_energy_change=T1 - T0,
                     state_before=np.array(x, float), state_after=xp.copy())
        return xp

    def _contact_mode(self, x, t: float, *, at_rest: bool = False) -> str:
        """The mode on the surface (σ = 0, A q̇ = 0) at state x: 'free' if the surface would pull
        (λ < 0), else slide (frictionless / tanh / Coulomb with v_t ≠ 0) or stick (Coulomb with
        v_t = 0 and the stick force inside the cone; else slide opposite to it). Sets ``mode``."""
        pr = self._probe_at(x)
        coulomb = self.contact.friction == "coulomb" and self.cp[_MU] > 0
        mode = "slide"
        if coulomb:
            vt = float(pr["v_t"][0])
            scale = 1e-12 * max(1.0, float(np.abs(x[self.n:2 * self.n]).max()))
            if at_rest or abs(vt) <= scale:
                lam, ft = float(pr["lam_stick"][0]), float(pr["ft_stick"][0])
                if lam < 0:
                    mode = "free"
                elif abs(ft) <= self.cp[_MU] * lam:
                    mode = "stick"
                    self.cp[_XS0], self.cp[_XS1] = pr["x_ee"]
                else:
                    self.cp[_S] = -math.copysign(1.0, ft)
            else:
                self.cp[_S] = math.copysign(1.0, vt)
            if mode == "slide":
                pr = self._probe_at(x)
        if mode == "slide" and pr["W_slide"][0] <= 0:
            raise RuntimeError(f"contact: Painlevé paradox at t = {t:.9g} s: sliding with μ = {self.cp[_MU]:g} "
                               f"makes A M⁻¹(Aᵀ − μ s A_tᵀ) = {pr['W_slide'][0]:.3g} ≤ 0, so the normal force "
                               "is not unique (Coulomb friction too large for this configuration); lower "
                               "contact.friction_coefficient")
        if mode == "slide" and pr["lam_slide"][0] < 0:
            mode = "free"
        self.mode = mode
        return mode

    # -- measurements ---------------------------------------------------------------------
    @property
    def in_contact(self) -> bool:
        """The contact flag of constraint_state: the surface touches the end effector (unilateral:
        mode slide or stick; compliant: penetration σ < 0)."""
        if self.contact.model == "compliant":
            return bool(self._probe_at(self.x)["sigma"][0] < 0)
        return self.mode != "free"

    def _forces(self, pr: dict) -> tuple[float, float]:
        if self.mode == "free":
            return 0.0, 0.0
        return float(pr[f"lam_{self.mode}"][0]), float(pr[f"ft_{self.mode}"][0])

    def contact_forces(self, x=None) -> tuple[float, float]:
        """(λ, F_t) in the current mode at x (default: the state): the normal multiplier (> 0:
        pressing; 0 in flight) and the tangential friction force along t̂ = (−g_y, g_x)/|g|."""
        return self._forces(self._probe_at(self.x if x is None else x))

    def measure(self) -> list[np.ndarray]:
        """λ, σ, A q̇, x_ee, force (normal + friction), energy of the contact model at the state,
        in reused buffers, in the order of :meth:`Simulator.measure` (a plant node's per-period
        call, for every model)."""
        f = self._probe
        f.inputs[0][:] = self.x
        f.inputs[2][:] = self.cp
        out = dict(zip(self._probe_names, f.eval()))
        lam, ft = self._forces(out)
        b = self._meas_buf
        b[0][0] = lam
        b[1][:] = out["sigma"]
        b[2][:] = out["sigma_dot"]
        b[3][:] = out["x_ee"]
        np.multiply(out["g"], lam, out=b[4])
        b[4] += out["tangent"] * ft
        b[5][0] = out["energy"][0]
        return b

    def outputs(self) -> Outputs:
        """As :meth:`Simulator.outputs`, with the contact model's λ (0 in flight), the full contact
        force ``force = gᵀλ + t̂ F_t`` (normal and tangential, base frame), ``tangential_force``
        F_t, ``in_contact`` and ``mode``."""
        pr = self._probe_at(self.x)
        lam, ft = self._forces(pr)
        force = pr["g"] * lam + pr["tangent"] * ft
        contact = bool(pr["sigma"][0] < 0) if self.mode == "compliant" else self.mode != "free"
        n, x = self.n, self.x
        return Outputs(self.t, x[:n].copy(), x[n:2 * n].copy(), x[2 * n:3 * n].copy(), x[3 * n:].copy(),
                       np.array([lam]), pr["sigma"], pr["sigma_dot"], pr["x_ee"], force,
                       float(pr["energy"][0]), tangential_force=np.array([ft]), in_contact=contact,
                       mode=self.mode)

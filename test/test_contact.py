"""Unilateral and compliant contact (fjr_plant/contact.py) against independent references.

* A hybrid reference written here in plain numpy (textbook two-link closed forms, point masses
  at the tips, the line n·x = d; every mode's dynamics a KKT block solve, not fjr's formulas),
  integrated by scipy's DOP853 (rtol = atol = 1e-12) with terminal events, its transitions
  (Newton's impact law, release, stick, slip) re-implemented here: impact, release and
  stick–slip times and states agree.
* At an impact: A q̇⁺ = −e A q̇⁻ and the link-side kinetic energy change
  ΔT = −(1 − e²)/2 · (A q̇⁻)² / (A M⁻¹ Aᵀ), with M from the closed form.
* Complementarity residuals along a run with flight, impacts, contact and release.
* A run that stays pressed equals the bilateral simulator; ``bilateral`` is the plain
  :class:`Simulator` (fjr-sim's run data bit-identical: docs/contact.md).
* The compliant model: with no damping, energy + contact potential − rotor work is conserved.

Run with ``pytest -s`` to see the measured errors.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from fjr_common.params import ParameterError
from fjr_plant.contact import ContactParams, ContactSimulator
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant
from fjr_plant.simulator import Simulator

# The paper's arm (the schema's defaults = config/tuned.yaml's plant: wall x = 1, elbow dependent).
ARM = {"initial.joint_positions": [0.5, -2.0]}


def elbow_for(x_target: float, q1: float = 0.5) -> float:
    """The elbow-down angle that puts the tip at x = x_target with the shoulder at q1."""
    return brentq(lambda q2: np.cos(q1) + np.cos(q1 + q2) - x_target, -2.6, -1.3)


def off_wall(gap: float, **over) -> dict:
    """The arm at rest ``gap`` m off the wall, rotors static (holding it against gravity)."""
    return PLANT_SCHEMA.validate({**ARM, "contact.model": "unilateral", "initial.placement": "free",
                                  "initial.joint_positions": [0.5, elbow_for(1.0 - gap)],
                                  "initial.contact_force": [0.0], **over})


class Ref:
    """The two-link flexible-joint arm and the line contact in plain numpy, all modes."""

    def __init__(self, v: dict):
        self.a1, self.a2 = v["link_lengths"]
        self.m1, self.m2 = v["link_masses"]
        self.g = v["gravity"]
        self.K = np.array(v["joint_stiffness"])
        self.Jm = np.array(v["rotor_inertia"])
        th = v["constraint.normal_angle"]
        self.nrm = np.array([np.cos(th), np.sin(th)])
        self.tan = np.array([self.nrm[1], -self.nrm[0]])   # t̂ = (−g_y, g_x), g = ∂σ/∂x = −n
        self.d = v["constraint.offset"]
        self.mu = v["contact.friction_coefficient"] if v["contact.friction"] != "none" else 0.0
        self.e = v["contact.restitution"]
        self.vz = v["contact.zeno_velocity"]

    def terms(self, q, qd):
        a1, a2, m1, m2, g = self.a1, self.a2, self.m1, self.m2, self.g
        c1, s1 = np.cos(q[0]), np.sin(q[0])
        c12, s12 = np.cos(q[0] + q[1]), np.sin(q[0] + q[1])
        c2, s2 = np.cos(q[1]), np.sin(q[1])
        M = np.array([[(m1 + m2) * a1 ** 2 + m2 * a2 ** 2 + 2 * m2 * a1 * a2 * c2, m2 * a2 ** 2 + m2 * a1 * a2 * c2],
                      [m2 * a2 ** 2 + m2 * a1 * a2 * c2, m2 * a2 ** 2]])
        h = -m2 * a1 * a2 * s2
        Cqd = np.array([h * qd[1] * qd[0] + h * (qd[0] + qd[1]) * qd[1], -h * qd[0] * qd[0]])
        G = np.array([(m1 + m2) * g * a1 * c1 + m2 * g * a2 * c12, m2 * g * a2 * c12])
        J = np.array([[-a1 * s1 - a2 * s12, -a2 * s12], [a1 * c1 + a2 * c12, a2 * c12]])
        w1, w12 = qd[0], qd[0] + qd[1]
        Jd_qd = np.array([-a1 * c1 * w1 ** 2 - a2 * c12 * w12 ** 2, -a1 * s1 * w1 ** 2 - a2 * s12 * w12 ** 2])
        x = np.array([a1 * c1 + a2 * c12, a1 * s1 + a2 * s12])
        return M, Cqd, G, J, Jd_qd, x

    def sigma(self, q):
        return self.d - self.nrm @ self.terms(q, np.zeros(2))[5]

    def accel(self, mode, x, s=0.0):
        """(q̈, λ, F_t) by a KKT block solve in each mode."""
        q, qd, qm = x[:2], x[2:4], x[4:6]
        M, Cqd, G, J, Jd_qd, _ = self.terms(q, qd)
        f = self.K * (qm - q) - Cqd - G
        A = -self.nrm @ J
        if mode == "free":
            return np.linalg.solve(M, f), 0.0, 0.0
        if mode == "slide":
            W = A - self.mu * s * (self.tan @ J)        # generalized direction of the contact force
            KKT = np.block([[M, -W[:, None]], [A[None, :], np.zeros((1, 1))]])
            sol = np.linalg.solve(KKT, np.concatenate([f, [self.nrm @ Jd_qd]]))
            return sol[:2], sol[2], -self.mu * s * sol[2]
        KKT = np.block([[M, -J.T], [J, np.zeros((2, 2))]])    # stick: the tip held, J q̈ = −J̇ q̇
        sol = np.linalg.solve(KKT, np.concatenate([f, -Jd_qd]))
        F = sol[2:]
        return sol[:2], -self.nrm @ F, self.tan @ F

    def rhs(self, mode, s, tau):
        def f(t, x):
            qdd = self.accel(mode, x, s)[0]
            return np.concatenate([x[2:4], qdd, x[6:], (tau - self.K * (x[4:6] - x[:2])) / self.Jm])
        return f

    def vt(self, x):
        return self.tan @ self.terms(x[:2], x[2:4])[3] @ x[2:4]

    def A(self, q):
        return -self.nrm @ self.terms(q, np.zeros(2))[3]

    def impact(self, x, e):
        M = self.terms(x[:2], x[2:4])[0]
        A = self.A(x[:2])
        MiA = np.linalg.solve(M, A)
        v = A @ x[2:4]
        Lam = -(1 + e) * v / (A @ MiA)
        xp = x.copy()
        xp[2:4] = x[2:4] + MiA * Lam
        return xp, Lam, v, A @ MiA

    def on_surface(self, x):
        """Mode and slide sign on the surface at x (the transitions of docs/contact.md)."""
        if self.mu > 0:
            vt = self.vt(x)
            if abs(vt) <= 1e-12:
                _, lam, ft = self.accel("stick", x)
                if lam < 0:
                    return "free", 0.0
                if abs(ft) <= self.mu * lam:
                    return "stick", 0.0
                s = -np.sign(ft)
            else:
                s = np.sign(vt)
        else:
            s = 0.0
        return ("slide", s) if self.accel("slide", x, s)[1] >= 0 else ("free", 0.0)

    def run(self, x0, mode, s, tau, t_end):
        """Hybrid DOP853 run with terminal events; returns (final state, [(t, kind, x)])."""
        t, x, events = 0.0, np.array(x0, float), []
        while t < t_end:
            if mode == "free":
                guards = [("impact", lambda tt, xx: self.sigma(xx[:2]))]
            elif mode == "slide":
                guards = [("release", lambda tt, xx: self.accel("slide", xx, s)[1])]
                if self.mu > 0:
                    guards.append(("stop", lambda tt, xx: s * self.vt(xx)))
            else:
                guards = [("release", lambda tt, xx: self.accel("stick", xx)[1]),
                          ("slip", lambda tt, xx: self.mu * self.accel("stick", xx)[1]
                           - abs(self.accel("stick", xx)[2]))]
            evs = []
            for _, g in guards:
                g.terminal, g.direction = True, -1
                evs.append(g)
            sol = solve_ivp(self.rhs(mode, s, tau), (t, t_end), x, method="DOP853", rtol=1e-12, atol=1e-12,
                            events=evs)
            if sol.status != 1:
                return sol.y[:, -1], events
            i = next(k for k, te in enumerate(sol.t_events) if len(te))
            t, x = sol.t_events[i][0], sol.y_events[i][0].copy()
            kind = guards[i][0]
            if kind == "impact":
                e = self.e if abs(self.A(x[:2]) @ x[2:4]) >= self.vz else 0.0
                x = self.impact(x, e)[0]
                mode, s = ("free", 0.0) if e > 0 else self.on_surface(x)
            elif kind == "release":
                mode, s = "free", 0.0
            elif kind == "stop":
                _, lam, ft = self.accel("stick", x)
                if abs(ft) <= self.mu * lam:
                    mode, s = "stick", 0.0
                else:
                    kind, s = "slip", -np.sign(ft)
                    kind = "slip"
            else:
                _, _, ft = self.accel("stick", x)
                mode, s = "slide", -np.sign(ft)
            events.append((t, "stick" if (kind == "stop" and mode == "stick") else kind, x.copy()))
        return x, events


def push_torque(pl, force_x: float, force_y: float = 0.0) -> np.ndarray:
    """Constant rotor torque: the static spring torque at the start plus Jᵀ (F_x, F_y)."""
    o = pl.sim.outputs()
    q = o.q
    J = np.array([[-np.sin(q[0]) - np.sin(q[0] + q[1]), -np.sin(q[0] + q[1])],
                  [np.cos(q[0]) + np.cos(q[0] + q[1]), np.cos(q[0] + q[1])]])
    K = np.asarray(pl.values["joint_stiffness"])
    return K * (o.qm - o.q) + J.T @ np.array([force_x, force_y])


def run(pl, tau, seconds):
    """Step ``seconds`` with τ held; per period (σ, λ, mode, outputs)."""
    rows = []
    for _ in range(int(round(seconds / pl.sim.dt))):
        pl.sim.step(tau)
        rows.append(pl.sim.outputs())
    return rows


# --------------------------------------------------------------------------- impacts


@pytest.mark.parametrize("e", [0.0, 0.6])
def test_impact_against_reference_and_energy_loss(e):
    """5 cm off the wall at rest, rotors driven toward it: the located impact (time, state) agrees
    with DOP853's event; the jump obeys Newton's law on the link side only, with the kinetic
    energy change of the restitution."""
    v = off_wall(0.05, **{"contact.restitution": e})
    pl = build_plant(v)
    tau = push_torque(pl, 5.0)
    x0 = pl.sim.x.copy()
    run(pl, tau, 0.4)
    ev = next(ev for ev in pl.sim.events if ev.kind == "impact")
    ref = Ref(v)
    _, ref_events = ref.run(x0, "free", 0.0, tau, 0.4)
    t_ref, _, x_ref_after = ref_events[0]
    print(f"\n[impact e={e}] t = {ev.t:.12f} s (DOP853 {t_ref:.12f}, Δ {abs(ev.t - t_ref):.2e}); "
          f"Λ = {ev.impulse:.6f} N·s; ΔT = {ev.kinetic_energy_change:.6e} J; "
          f"|x⁺ − x⁺_ref| = {np.abs(ev.state_after - x_ref_after).max():.2e}")
    assert ev.t == pytest.approx(t_ref, abs=1e-9)
    assert np.abs(ev.state_after - x_ref_after).max() <= 1e-8
    # the jump, checked on the simulator's own pre-impact state with the closed forms
    xm, xp = ev.state_before, ev.state_after
    assert abs(ref.sigma(xm[:2])) <= 1e-13
    assert np.array_equal(xp[4:], xm[4:])                       # rotors continuous
    assert np.abs(xp[:2] - xm[:2]).max() <= 1e-14               # positions continuous (round-off projection)
    A = ref.A(xp[:2])
    vm = A @ xm[2:4]
    assert vm < -0.1 and ev.normal_velocity == pytest.approx(vm, rel=1e-12)
    assert A @ xp[2:4] == pytest.approx(-e * vm, abs=1e-13)   # Newton: σ̇⁺ = −e σ̇⁻
    M = ref.terms(xp[:2], xp[2:4])[0]
    W = A @ np.linalg.solve(M, A)
    dT = 0.5 * xp[2:4] @ M @ xp[2:4] - 0.5 * xm[2:4] @ M @ xm[2:4]
    assert dT == pytest.approx(-(1 - e ** 2) / 2 * vm ** 2 / W, rel=1e-10)
    assert ev.kinetic_energy_change == pytest.approx(dT, rel=1e-10)
    assert ev.impulse == pytest.approx(-(1 + e) * vm / W, rel=1e-12)
    # the link velocity jump is along M⁻¹Aᵀ (the impulse acts normal to the surface only)
    jump = xp[2:4] - xm[2:4]
    dirn = np.linalg.solve(M, A)
    assert abs(jump[0] * dirn[1] - jump[1] * dirn[0]) <= 1e-12 * np.abs(jump).max()
    assert pl.sim.mode == ("free" if e > 0 else "slide") or len(pl.sim.events) > 1


def test_complementarity_along_flight_impact_contact_release():
    """Plastic impacts, contact, releases (the flexible joints rebound): σ ≥ 0, λ ≥ 0, σλ = 0 at
    every period and at every located event (λ = 0 at a release, σ = 0 at an impact, by the
    closed-form reference)."""
    v = off_wall(0.05)
    pl = build_plant(v)
    tau = push_torque(pl, 5.0)
    rows = run(pl, tau, 3.0)
    kinds = [ev.kind for ev in pl.sim.events]
    assert "impact" in kinds and "release" in kinds
    modes = {o.mode for o in rows}
    assert modes == {"free", "slide"}
    sig = np.array([o.sigma[0] for o in rows])
    lam = np.array([o.lam[0] for o in rows])
    print(f"\n[complementarity, 3 s] {len(kinds)} events {kinds[:6]}…; min σ {sig.min():.2e}, "
          f"min λ {lam.min():.2e}, max |σλ| {np.abs(sig * lam).max():.2e}")
    assert sig.min() >= -1e-12
    assert lam.min() >= 0.0
    assert np.abs(sig * lam).max() <= 1e-11
    for o in rows:
        assert o.in_contact == (o.mode != "free")
        if o.mode == "free":
            assert o.lam[0] == 0.0 and not np.any(o.force)
        else:
            assert abs(o.sigma[0]) <= 1e-12 and abs(o.sigma_dot[0]) <= 1e-10
            np.testing.assert_allclose(o.force, [-o.lam[0], 0.0], atol=1e-12)   # wall x = 1: F = −λ e_x
    ref = Ref(v)
    for ev in pl.sim.events:
        if ev.kind == "release":
            assert abs(ref.accel("slide", ev.state_before)[1]) <= 1e-9
        elif ev.kind == "impact":
            assert abs(ref.sigma(ev.state_before[:2])) <= 1e-13


def test_release_time_against_dop853():
    """Pressed on the wall (λ(0) = 5 N), then a constant pull: the contact is lost when λ
    reaches 0 — at the time DOP853's event finds on the closed-form DAE."""
    v = PLANT_SCHEMA.validate({**ARM, "contact.model": "unilateral"})
    pl = build_plant(v)
    assert pl.sim.mode == "slide"
    tau = push_torque(pl, -3.0)      # the static torque for 5 N, plus 3 N pulling away
    x0 = pl.sim.x.copy()
    run(pl, tau, 1.0)
    ev = next(ev for ev in pl.sim.events if ev.kind == "release")
    _, ref_events = Ref(v).run(x0, "slide", 0.0, tau, 1.0)
    t_ref, kind, x_ref = ref_events[0]
    print(f"\n[release] t = {ev.t:.12f} s, DOP853 {t_ref:.12f} s, Δ {abs(ev.t - t_ref):.2e} s; "
          f"|x − x_ref| {np.abs(ev.state_before - x_ref).max():.2e}")
    assert kind == "release"
    assert ev.t == pytest.approx(t_ref, abs=1e-9)
    assert np.abs(ev.state_before - x_ref).max() <= 1e-8


def test_bounces_end_by_the_zeno_guard():
    """e = 0.5: a bounce sequence whose impact velocities shrink; the first impact slower than
    contact.zeno_velocity is plastic and the arm stays on the wall; the flight times sum to a
    finite time (the accumulation point), reached after finitely many impacts."""
    v = off_wall(0.05, **{"contact.restitution": 0.5, "contact.zeno_velocity": 1e-3})
    pl = build_plant(v)
    run(pl, push_torque(pl, 5.0), 0.6)
    evs = list(pl.sim.events)
    first_release = next((i for i, ev in enumerate(evs) if ev.kind == "release"), len(evs))
    seq = [ev for ev in evs[:first_release] if ev.kind == "impact"]
    vel = np.array([ev.normal_velocity for ev in seq])
    print(f"\n[zeno] {len(seq)} impacts from {vel[0]:.3f} m/s, last {vel[-1]:.2e} m/s at t = {seq[-1].t:.6f} s")
    assert 5 <= len(seq) <= 40
    assert np.all(vel < 0) and np.all(np.diff(np.abs(vel)) < 0)
    assert all(ev.restitution == 0.5 for ev in seq[:-1]) and all(abs(ev.normal_velocity) >= 1e-3 for ev in seq[:-1])
    assert seq[-1].restitution == 0.0 and abs(seq[-1].normal_velocity) < 1e-3 and seq[-1].after == "slide"
    flights = np.diff([ev.t for ev in seq])
    assert np.all(flights > 0) and np.all(np.diff(flights) < 0)


# --------------------------------------------------------------------------- bilateral and contact agree


def test_bilateral_default_is_the_plain_simulator():
    """The default contact.model is 'bilateral', built as the plain Simulator: the same bits as an
    explicit 'bilateral'."""
    a = build_plant(PLANT_SCHEMA.validate(ARM))
    b = build_plant(PLANT_SCHEMA.validate({**ARM, "contact.model": "bilateral"}))
    assert type(a.sim) is Simulator and type(b.sim) is Simulator
    tau = push_torque(a, 2.0) + np.array([0.3, -0.2])
    for _ in range(200):
        a.sim.step(tau)
        b.sim.step(tau)
    assert np.array_equal(a.sim.x, b.sim.x)
    o = a.sim.outputs()
    assert o.mode == "bilateral" and o.in_contact and o.tangential_force is None


def test_unilateral_pressed_equals_bilateral():
    """While the surface pushes (λ > 0 throughout), the unilateral simulator moves as the bilateral
    one (same RK4 grid and projection; the multiplier in another but equivalent form)."""
    over = {**ARM, "initial.independent_velocities": [0.1], "initial.contact_force": [20.0]}
    bil = build_plant(PLANT_SCHEMA.validate(over))
    uni = build_plant(PLANT_SCHEMA.validate({**over, "contact.model": "unilateral"}))
    tau = push_torque(bil, 10.0)
    worst, lam_min = 0.0, np.inf
    for _ in range(1000):
        bil.sim.step(tau)
        uni.sim.step(tau)
        worst = max(worst, np.abs(bil.sim.x - uni.sim.x).max())
        lam_min = min(lam_min, uni.sim.outputs().lam[0])
    print(f"\n[pressed, 1 s] max |x_uni − x_bil| {worst:.2e}, min λ {lam_min:.3f} N")
    assert lam_min > 1.0 and not uni.sim.events
    assert worst <= 1e-11


# --------------------------------------------------------------------------- friction


def test_coulomb_stick_slip_against_reference():
    """Sliding on the wall with μ = 0.3 from a moving start, pushed along it: the slide stops and
    sticks, the stick breaks into a slip, the contact is lost — at the times and states of the
    DOP853 hybrid reference; the friction stays in the cone, opposes the slide, and the wrench
    is the full contact force."""
    v = PLANT_SCHEMA.validate({**ARM, "contact.model": "unilateral", "contact.friction": "coulomb",
                               "contact.friction_coefficient": 0.3, "initial.independent_velocities": [-0.3],
                               "initial.contact_force": [15.0]})
    pl = build_plant(v)
    sim = pl.sim
    assert sim.mode == "slide"
    tau = push_torque(pl, 10.0, 7.5)
    x0 = sim.x.copy()
    T = 1.5
    rows = run(pl, tau, T)
    ref = Ref(v)
    s0 = float(np.sign(ref.vt(x0)))
    x_ref, ref_events = ref.run(x0, "slide", s0, tau, T)
    got = [(ev.t, ev.kind) for ev in sim.events]
    print(f"\n[coulomb] events {[(round(t, 6), k) for t, k in got]}; reference "
          f"{[(round(float(t), 6), k) for t, k, _ in ref_events]}; |x(T) − x_ref(T)| {np.abs(sim.x - x_ref).max():.2e}")
    assert [k for _, k in got] == [k for _, k, _ in ref_events]
    assert [k for _, k in got][:3] == ["stick", "slip", "release"]
    for (t, _), (tr, _, _) in zip(got, ref_events):
        assert t == pytest.approx(tr, abs=1e-8)
    assert np.abs(sim.x - x_ref).max() <= 1e-7
    ref_t = ref.tan
    for o in rows:
        lam, ft = o.lam[0], o.tangential_force[0]
        assert lam >= 0 and abs(ft) <= 0.3 * lam * (1 + 1e-12) + 1e-12
        np.testing.assert_allclose(o.force, -ref.nrm * lam + ref_t * ft, atol=1e-12)
        if o.mode == "slide":
            assert ft == pytest.approx(-0.3 * lam * np.sign(ref.vt(np.concatenate([o.q, o.qd, o.qm, o.qmd]))),
                                       rel=1e-12)


def test_tanh_friction_against_dop853():
    """tanh-smoothed friction, pressed throughout: the trajectory agrees with DOP853 on the
    closed-form sliding DAE with s = tanh(v_t / v_ε)."""
    veps = 0.05
    v = PLANT_SCHEMA.validate({**ARM, "contact.model": "unilateral", "contact.friction": "tanh",
                               "contact.friction_coefficient": 0.4, "contact.friction_velocity": veps,
                               "initial.independent_velocities": [0.6], "initial.contact_force": [8.0]})
    pl = build_plant(v)
    tau = push_torque(pl, 0.0) + np.array([0.0, 0.4])
    x0 = pl.sim.x.copy()
    run(pl, tau, 1.0)
    ref = Ref(v)

    def rhs(t, x):
        qdd = ref.accel("slide", x, np.tanh(ref.vt(x) / veps))[0]
        return np.concatenate([x[2:4], qdd, x[6:], (tau - ref.K * (x[4:6] - x[:2])) / ref.Jm])

    sol = solve_ivp(rhs, (0.0, 1.0), x0, method="DOP853", rtol=1e-12, atol=1e-12)
    err = np.abs(pl.sim.x - sol.y[:, -1]).max()
    print(f"\n[tanh friction, 1 s] |x − x_ref| {err:.2e}; {len(pl.sim.events)} events")
    assert not pl.sim.events and err <= 1e-8
    assert abs(pl.sim.outputs().tangential_force[0]) > 0.1


# --------------------------------------------------------------------------- compliant


@pytest.mark.parametrize("law", ["kelvin_voigt", "hunt_crossley"])
def test_compliant_conserves_energy_without_damping(law):
    """No damping: the contact spring is conservative, so total energy + contact potential
    (k δ^(p+1)/(p+1), p = 1 for Kelvin–Voigt) − the work τ·(q_m − q_m0) of the constant torque is
    constant through the impact and rebound; with damping it is dissipated."""
    k, p = 2e4, (1.0 if law == "kelvin_voigt" else 1.5)
    over = {"contact.model": "compliant", "contact.stiffness": k, "contact.damping": 0.0,
            "contact.compliant_law": law, "contact.hunt_crossley_exponent": 1.5, "substeps": 20}
    v = off_wall(0.02, **over)
    pl = build_plant(v)
    tau = push_torque(pl, 5.0)
    qm0 = pl.sim.x[4:6].copy()

    def budget(o):
        delta = max(0.0, -o.sigma[0])
        return o.energy + k * delta ** (p + 1) / (p + 1) - tau @ (o.qm - qm0)

    rows = run(pl, tau, 1.0)
    b = np.array([budget(o) for o in rows])
    pen = max(-o.sigma[0] for o in rows)
    print(f"\n[compliant {law}] max penetration {pen * 1e3:.3f} mm, energy budget drift {np.ptp(b):.2e} J")
    assert pen > 1e-4 and any(o.in_contact for o in rows) and not all(o.in_contact for o in rows)
    assert np.ptp(b) <= 1e-5
    damped = build_plant(off_wall(0.02, **{**over, "contact.damping": 200.0 if law == "kelvin_voigt" else 2e4}))
    bd = np.array([budget(o) for o in run(damped, tau, 1.0)])
    assert bd[-1] < b[-1] - 1e-3


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("over, words", [
    ({"contact.model": "sticky"}, "contact.model"),
    ({"initial.placement": "free"}, "initial.placement"),
    ({"contact.model": "compliant", "contact.friction": "coulomb"}, "contact.friction"),
    ({"contact.friction": "tanh"}, "contact.friction"),
    ({"contact.restitution": 1.5}, "contact.restitution"),
    ({"contact.model": "unilateral", "initial.placement": "free", "initial.joint_velocities": [0.0]},
     "initial.joint_velocities"),
])
def test_bad_contact_parameters_are_named(over, words):
    with pytest.raises(ParameterError, match=words.replace(".", r"\.")):
        build_plant(PLANT_SCHEMA.validate({**ARM, **over}))


def test_start_behind_the_surface_is_refused():
    with pytest.raises(ParameterError, match="behind the surface"):
        build_plant(off_wall(-0.01))


def test_contact_simulator_refuses_bilateral():
    pl = build_plant(PLANT_SCHEMA.validate(ARM))
    with pytest.raises(ValueError, match="bilateral"):
        ContactSimulator(pl.robot, pl.sim.p, dt=1e-3, contact=ContactParams("bilateral"))


# --------------------------------------------------------------------------- API and generality


def test_advance_over_a_period_equals_step():
    """advance(τ, dt, completes_period=True) is step(τ): the same grid, the same events, the same bits,
    also with the one-call period off; half periods end on t0 + k·dt."""
    a = build_plant(off_wall(0.05, **{"contact.restitution": 0.3}))
    b = build_plant(off_wall(0.05, **{"contact.restitution": 0.3}))
    tau = push_torque(a, 5.0)
    for _ in range(400):
        a.sim.step(tau)
        b.sim.advance(tau, b.sim.dt, completes_period=True)
    assert np.array_equal(a.sim.x, b.sim.x) and a.sim.t == b.sim.t and a.sim.steps == b.sim.steps == 400
    assert [ev.t for ev in a.sim.events] == [ev.t for ev in b.sim.events] and len(a.sim.events) >= 1
    c = build_plant(off_wall(0.05, **{"contact.restitution": 0.3}))
    c.sim.fast_period = False                  # sub-step by sub-step throughout
    for _ in range(400):
        c.sim.step(tau)
    assert np.array_equal(a.sim.x, c.sim.x) and [ev.t for ev in a.sim.events] == [ev.t for ev in c.sim.events]
    b.sim.advance(tau, 0.4 * b.sim.dt)
    assert b.sim.t == pytest.approx(0.4004, abs=1e-15)
    b.sim.advance(tau, 0.6 * b.sim.dt, completes_period=True)
    assert b.sim.t == 401 * b.sim.dt and b.sim.steps == 401


def test_impact_law_three_links_on_a_circle():
    """Generality: three links, the end effector reaching a circle from outside; the impact obeys
    A q̇⁺ = −e A q̇⁻ and ΔT = −(1 − e²)/2 (A q̇⁻)²/(A M⁻¹ Aᵀ), with M and A by finite differences
    of the kinetic energy and of σ (the tip positions in closed form)."""
    e = 0.4
    a = np.array([0.8, 0.7, 0.6])
    m = np.array([1.0, 0.8, 0.5])
    v = PLANT_SCHEMA.validate({
        "joint_names": ["j1", "j2", "j3"], "rotor_joint_names": ["r1", "r2", "r3"],
        "link_lengths": a.tolist(), "link_masses": m.tolist(), "joint_stiffness": [30.0, 20.0, 15.0],
        "rotor_inertia": [0.4, 0.3, 0.2], "constraint.kind": "circle", "constraint.center": [1.6, 0.3],
        "constraint.radius": 0.4, "constraint.side": "outside", "constraint.dependent_joints": [2],
        "initial.placement": "free", "initial.joint_positions": [0.2, 0.3, -0.4],
        "initial.joint_velocities": [0.0, 0.0, 0.0], "initial.contact_force": [0.0],
        "initial.rotor_positions": [0.0] * 3, "initial.rotor_velocities": [0.0] * 3,
        "contact.model": "unilateral", "contact.restitution": e, "gravity": 0.0,
        "disturbance.offset": [0.0] * 3, "disturbance.amplitude": [0.0] * 3,
        "disturbance.frequency_hz": [0.0] * 3, "disturbance.phase": [0.0] * 3})

    def tip(q):
        th = np.cumsum(q)
        return np.array([a @ np.cos(th), a @ np.sin(th)])

    def tips(q):
        th = np.cumsum(q)
        return np.cumsum(a * np.cos(th)), np.cumsum(a * np.sin(th))

    def sigma(q):
        d = tip(q) - [1.6, 0.3]
        return -(0.4 ** 2 - d @ d) / (2 * 0.4)

    def jac(fun, q, hh=1e-6):
        return np.array([(fun(q + hh * ei) - fun(q - hh * ei)) / (2 * hh) for ei in np.eye(3)]).T

    pl = build_plant(v)
    assert pl.sim.outputs().sigma[0] > 0.05
    q0 = pl.sim.x[:3].copy()
    push = (np.array([1.6, 0.3]) - tip(q0)) / np.linalg.norm(np.array([1.6, 0.3]) - tip(q0))
    tau = np.array([jac(lambda qq: tips(qq)[0], q0)[2], jac(lambda qq: tips(qq)[1], q0)[2]]).T @ (3.0 * push)
    run(pl, tau, 1.0)
    ev = next(ev for ev in pl.sim.events if ev.kind == "impact")
    xm, xp = ev.state_before, ev.state_after
    q = xp[:3]
    Jx = [jac(lambda qq: tips(qq)[0], q), jac(lambda qq: tips(qq)[1], q)]
    M = sum(m[i] * (np.outer(Jx[0][i], Jx[0][i]) + np.outer(Jx[1][i], Jx[1][i])) for i in range(3))
    A = jac(sigma, q)
    vm = A @ xm[3:6]
    W = A @ np.linalg.solve(M, A)
    dT = 0.5 * xp[3:6] @ M @ xp[3:6] - 0.5 * xm[3:6] @ M @ xm[3:6]
    print(f"\n[3 links, circle] impact at {ev.t:.6f} s, σ̇⁻ {vm:.4f} m/s, ΔT {dT:.6e} J")
    assert abs(sigma(xm[:3])) <= 1e-12 and vm < -0.05
    assert A @ xp[3:6] == pytest.approx(-e * vm, rel=1e-7)
    assert dT == pytest.approx(-(1 - e ** 2) / 2 * vm ** 2 / W, rel=1e-7)
    assert np.array_equal(xp[6:], xm[6:])


def test_closed_loop_on_a_unilateral_plant(tmp_path, capsys):
    """fjr-sim's sampled loop runs on the unilateral plant (the tuned law keeps pressing: the
    contact holds, λ > 0); the continuous mode, which integrates the bilateral DAE, refuses it."""
    from fjr_control.sim import load_config, main, run_sampled
    cfg = Path(__file__).resolve().parents[1] / "config" / "tuned.yaml"
    pv, cv = load_config(cfg, {"plant": {"contact.model": "unilateral"}})
    rd, s = run_sampled(pv, cv, 1.0)
    assert np.min(rd["lam"]) > 0.5 and s["max_constraint_residual"] <= 1e-12
    rc = main([str(cfg), "--mode", "continuous", "--duration", "0.01", "--out", str(tmp_path),
               "--set", "plant.contact.model=unilateral"])
    assert rc == 2 and "contact.model" in capsys.readouterr().err


@pytest.mark.parametrize("model", ["bilateral", "unilateral", "compliant"])
def test_measure_is_outputs(model):
    """measure() (a plant node's per-period call: λ, σ, A q̇, x_ee, force, energy) gives the values
    of outputs(), for every model, in flight and in contact."""
    over = {"contact.model": model} if model == "bilateral" else {"contact.model": model,
                                                                   "contact.friction": "tanh"}
    v = PLANT_SCHEMA.validate({**ARM, **over}) if model == "bilateral" else off_wall(0.01, **over)
    pl = build_plant(v)
    tau = push_torque(pl, 5.0, 2.0)
    seen = set()
    for _ in range(300):
        pl.sim.step(tau)
        o = pl.sim.outputs()
        lam, sig, sigd, x_ee, force, energy = pl.sim.measure()
        for a, b in ((lam, o.lam), (sig, o.sigma), (sigd, o.sigma_dot), (x_ee, o.x_ee), (force, o.force)):
            assert np.array_equal(a, b)
        assert energy[0] == o.energy and pl.sim.in_contact == o.in_contact
        seen.add(o.in_contact)
    assert seen == ({True} if model == "bilateral" else {True, False})

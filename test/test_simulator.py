"""The simulator (fjr_plant/simulator.py) against independent references.

* Conservation: with τ = 0 and no disturbance, the total energy (links, rotors,
  springs, gravity) is a constant of the exact motion, and σ = 0, A q̇ = 0 hold.
* λ is the multiplier of the KKT system ``[[M, −Aᵀ], [A, 0]] [q̈; λ] =
  [K(q_m − q) − C q̇ − G; −Ȧ q̇]`` assembled and solved in numpy.
* Trajectories agree with scipy's DOP853 (rtol = atol = 1e-12) integrating, period by
  period under the same zero-order hold, a DAE reference written here in plain numpy
  from the textbook two-link closed forms (M, C, G, A, Ȧq̇; no CasADi).
* One period equals ``substeps`` classical RK4 steps with τ held, each followed by the
  documented projection, re-implemented here in numpy.

Run with ``pytest -s`` to see the measured drifts and errors (bench/README.md quotes them).
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from fjr_plant.plant_config import PLANT_SCHEMA, build_plant
from fjr_plant.simulator import Simulator, build_ode, build_projection

DT = 1e-3

# The paper's arm (PLANT_SCHEMA's defaults: wall x = 1, elbow dependent), its start
# pinned here (shoulder 0.5, elbow-down branch) so the figures do not follow the defaults.
START = {"initial.joint_positions": [0.5, -2.0]}

# A non-trivial initial state: moving shoulder, deflected and spinning rotors.
MOVING = {**START, "initial.independent_velocities": [1.5], "initial.rotor": "explicit",
          "initial.rotor_positions": [0.8, 0.6], "initial.rotor_velocities": [0.5, -1.0]}

DISTURBED = {"disturbance.offset": [0.05, -0.02], "disturbance.amplitude": [0.3, 0.2],
             "disturbance.frequency_hz": [1.5, 0.7], "disturbance.phase": [0.1, 0.4]}

THREE_LINK = {
    "joint_names": ["j1", "j2", "j3"], "rotor_joint_names": ["r1", "r2", "r3"],
    "link_lengths": [0.8, 0.7, 0.6], "link_masses": [1.0, 0.8, 0.5],
    "joint_stiffness": [30.0, 20.0, 15.0], "rotor_inertia": [0.4, 0.3, 0.2],
    "constraint.normal_angle": float(np.deg2rad(30.0)), "constraint.offset": 1.2,
    "constraint.dependent_joints": [2],
    "initial.joint_positions": [0.3, 0.5, 0.8], "initial.independent_velocities": [0.8, -0.5],
    "initial.rotor": "explicit", "initial.rotor_positions": [0.4, 0.4, 0.9],
    "initial.rotor_velocities": [0.0, 0.3, -0.2],
    "disturbance.offset": [0.0] * 3, "disturbance.amplitude": [0.0] * 3,
    "disturbance.frequency_hz": [0.0] * 3, "disturbance.phase": [0.0] * 3,
}


def plant(given=None, **kw):
    return build_plant(PLANT_SCHEMA.validate(dict(given or {})), **kw)


def f64(x):
    return np.array(x, dtype=float).ravel(order="F")


# --------------------------------------------------------------------------- numpy reference


class TwoLinkReference:
    """The constrained flexible-joint two-link arm in plain numpy (textbook closed
    forms, point masses at the tips, line n·x = d), independent of fjr_plant's model."""

    def __init__(self, v: dict):
        self.a1, self.a2 = v["link_lengths"]
        self.m1, self.m2 = v["link_masses"]
        self.g = v["gravity"]
        self.K = np.array(v["joint_stiffness"])
        self.Jm = np.array(v["rotor_inertia"])
        th = v["constraint.normal_angle"]
        self.nrm = np.array([np.cos(th), np.sin(th)])
        self.d = v["constraint.offset"]
        f = 2 * np.pi * np.array(v["disturbance.frequency_hz"])
        self.d0, self.damp, self.dom, self.dph = (np.array(v["disturbance.offset"]),
                                                  np.array(v["disturbance.amplitude"]), f,
                                                  np.array(v["disturbance.phase"]))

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
        Jee = np.array([[-a1 * s1 - a2 * s12, -a2 * s12], [a1 * c1 + a2 * c12, a2 * c12]])
        w1, w12 = qd[0], qd[0] + qd[1]
        Jd_qd = np.array([-a1 * c1 * w1 ** 2 - a2 * c12 * w12 ** 2, -a1 * s1 * w1 ** 2 - a2 * s12 * w12 ** 2])
        A = -(self.nrm @ Jee)[None, :]
        Ad_qd = np.array([-self.nrm @ Jd_qd])
        return M, Cqd, G, A, Ad_qd

    def sigma(self, q):
        x = np.array([self.a1 * np.cos(q[0]) + self.a2 * np.cos(q[0] + q[1]),
                      self.a1 * np.sin(q[0]) + self.a2 * np.sin(q[0] + q[1])])
        return np.array([self.d - self.nrm @ x])

    def kkt(self, x):
        q, qd, qm = x[:2], x[2:4], x[4:6]
        M, Cqd, G, A, Ad_qd = self.terms(q, qd)
        return solve_kkt(M, Cqd, G, A, Ad_qd, self.K * (qm - q))

    def rhs(self, t, x, tau):
        qdd, _ = self.kkt(x)
        q, qm, qmd = x[:2], x[4:6], x[6:]
        tau_d = self.d0 + self.damp * np.sin(self.dom * t + self.dph)
        return np.concatenate([x[2:4], qdd, qmd, (tau + tau_d - self.K * (qm - q)) / self.Jm])

    def project(self, x):
        """The simulator's documented projection: two Gauss–Newton steps on σ, then
        the M-orthogonal velocity projection."""
        q, qd = x[:2].copy(), x[2:4].copy()
        for _ in range(2):
            A = self.terms(q, qd)[3]
            q = q - A.T @ np.linalg.solve(A @ A.T, self.sigma(q))
        M, _, _, A, _ = self.terms(q, qd)
        MiAT = np.linalg.solve(M, A.T)
        qd = qd - MiAT @ np.linalg.solve(A @ MiAT, A @ qd)
        return np.concatenate([q, qd, x[4:]])


def solve_kkt(M, Cqd, G, A, Ad_qd, spring):
    n, m = M.shape[0], A.shape[0]
    KKT = np.block([[M, -A.T], [A, np.zeros((m, m))]])
    sol = np.linalg.solve(KKT, np.concatenate([spring - Cqd - G, -Ad_qd]))
    return sol[:n], sol[n:]


def torque_profile(tau_hold):
    """A few sines around the holding torque (sampled at the period start: ZOH)."""
    def tau(t):
        return tau_hold + np.array([3.0 * np.sin(2 * np.pi * t) + 1.0 * np.sin(7 * t + 0.3),
                                    2.0 * np.sin(3 * t) - 0.5 * np.cos(11 * t)])
    return tau


# --------------------------------------------------------------------------- conservation


def run_free(pl, seconds):
    """τ = 0 for ``seconds``; max |E − E0| / |E0|, max |σ|, max |A q̇| over every period."""
    sim, n = pl.sim, pl.n
    out = sim.outputs()
    E0 = out.energy
    dE = sig = sigd = 0.0
    zero = np.zeros(n)
    for _ in range(int(round(seconds / sim.dt))):
        sim.step(zero)
        out = sim.outputs()
        dE = max(dE, abs(out.energy - E0))
        sig = max(sig, float(np.abs(out.sigma).max()))
        sigd = max(sigd, float(np.abs(out.sigma_dot).max()))
    return dE / abs(E0), sig, sigd, out


def test_energy_and_constraint_two_link():
    """τ = 0, g = 0, no disturbance, 10 s at 1 ms, default substeps (4)."""
    pl = plant({**MOVING, "gravity": 0.0})
    assert pl.sim.substeps == 4 and pl.sim.dt == DT
    rel_dE, sig, sigd, out = run_free(pl, 10.0)
    print(f"\n[two-link, g=0, 10 s] max rel energy drift {rel_dE:.2e}, max |sigma| {sig:.2e}, "
          f"max |A qd| {sigd:.2e}")
    assert np.abs(out.qd).max() > 0.5, "the arm must actually move"
    assert rel_dE <= 1e-8
    assert sig <= 1e-10
    assert sigd <= 1e-9


def test_three_link_generality():
    """3 links on the line n·x = 1.2 at 30°, dependent joint 2, gravity on, τ = 0, 5 s."""
    pl = plant(THREE_LINK)
    assert pl.partition.dependent == [2]
    rel_dE, sig, sigd, out = run_free(pl, 5.0)
    print(f"\n[three-link, 30 deg, g=9.8, 5 s] max rel energy drift {rel_dE:.2e}, max |sigma| {sig:.2e}, "
          f"max |A qd| {sigd:.2e}")
    assert np.abs(out.qd).max() > 0.5
    assert rel_dE <= 1e-8
    assert sig <= 1e-10
    assert sigd <= 1e-9


# --------------------------------------------------------------------------- multiplier


def random_manifold_states(pl, rng, count):
    n, dep = pl.n, pl.partition.dependent
    ind = pl.partition.independent
    got = 0
    while got < count:
        guess = rng.uniform(-1.5, 1.5, n)
        try:
            pl.sim.reset(guess, rng.uniform(-2, 2, len(ind)), guess + rng.uniform(-0.3, 0.3, n),
                         rng.uniform(-2, 2, n), dep)
        except (ValueError, np.linalg.LinAlgError):
            continue
        got += 1
        yield pl.sim.x.copy()


@pytest.mark.parametrize("given", [{}, THREE_LINK], ids=["two-link", "three-link"])
def test_multiplier_is_the_kkt_solution(given):
    pl = plant({**given, **({} if given else {**START, **DISTURBED})})
    R, p, n = pl.robot, pl.sim.p, pl.n
    ode = build_ode(R)
    rng = np.random.default_rng(7)
    K = p[R.layout.stiffness]
    Jm = p[R.layout.rotor_inertia]
    for x in random_manifold_states(pl, rng, 10):
        q, qd, qm, _qmd = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
        assert_allclose(f64(R.sigma(q, p)), np.zeros(R.m), atol=1e-12)
        M = np.array(R.M(q, p))
        Cqd = np.array(R.C(q, qd, p)) @ qd
        A = np.array(R.A(q, p)).reshape(R.m, n)
        qdd_ref, lam_ref = solve_kkt(M, Cqd, f64(R.G(q, p)), A, f64(R.Adot_qd(q, qd, p)), K * (qm - q))
        assert_allclose(pl.sim.outputs().lam, lam_ref, rtol=1e-10, atol=1e-10)
        tau, t = rng.normal(size=n), rng.uniform(0, 5)
        xdot, lam = ode(x, t, tau, pl.sim.dist, p)
        xdot = f64(xdot)
        assert_allclose(f64(lam), lam_ref, rtol=1e-10, atol=1e-10)
        assert_allclose(xdot[:n], qd, rtol=0, atol=0)
        assert_allclose(xdot[n:2 * n], qdd_ref, rtol=1e-10, atol=1e-10)
        d0, amp, om, ph = (pl.sim.dist[i * n:(i + 1) * n] for i in range(4))
        qmdd_ref = (tau + d0 + amp * np.sin(om * t + ph) - K * (qm - q)) / Jm
        assert_allclose(xdot[3 * n:], qmdd_ref, rtol=1e-12, atol=1e-12)
        if not given:  # and the CasADi-free closed form agrees with the model's terms
            qdd2, lam2 = TwoLinkReference(pl.values).kkt(x)
            assert_allclose(lam2, lam_ref, rtol=1e-10, atol=1e-10)
            assert_allclose(qdd2, qdd_ref, rtol=1e-10, atol=1e-10)


# --------------------------------------------------------------------------- trajectories


def test_trajectory_matches_solve_ivp():
    """2 s of ZOH torque (holding torque + sines) and a sinusoidal disturbance against
    DOP853 at rtol = atol = 1e-12, integrating each 1 ms period separately."""
    given = {**START, **DISTURBED, "initial.independent_velocities": [1.0]}
    pl = plant(given)
    ref = TwoLinkReference(pl.values)
    sim = pl.sim
    x0 = sim.x.copy()
    tau = torque_profile(ref.K * (x0[4:6] - x0[:2]))
    xr = x0.copy()
    err = np.zeros(4)
    lam_err = 0.0
    for k in range(2000):
        tk = k * DT
        u = tau(tk)
        x = sim.step(u)
        sol = solve_ivp(ref.rhs, (tk, tk + DT), xr, method="DOP853", rtol=1e-12, atol=1e-12, args=(u,))
        assert sol.success
        xr = sol.y[:, -1]
        err = np.maximum(err, np.abs(x - xr).reshape(4, 2).max(axis=1))
        if k % 50 == 49:
            lam_err = max(lam_err, abs(float(sim.outputs().lam[0] - ref.kkt(xr)[1][0])))
    q_span = np.ptp(np.array([x0[:2], sim.x[:2]]), axis=0)
    print(f"\n[vs solve_ivp DOP853 1e-12, 2 s] max |dq| {err[0]:.2e}, |dqd| {err[1]:.2e}, "
          f"|dqm| {err[2]:.2e}, |dqmd| {err[3]:.2e}, |dlambda| {lam_err:.2e}")
    assert q_span.max() > 0.1, "the arm must actually move"
    assert err[0] <= 1e-9
    assert err[1] <= 1e-8
    assert err[2] <= 1e-9
    assert err[3] <= 1e-8
    assert lam_err <= 1e-7


def test_zero_order_hold_is_rk4_substeps_with_projection():
    """One 1 ms period with 4 substeps = 4 classical RK4 steps of 0.25 ms, τ held, the
    disturbance at each stage time, each followed by the projection (numpy)."""
    pl = plant({**DISTURBED, **MOVING})
    sim = pl.sim
    ref = TwoLinkReference(pl.values)
    rng = np.random.default_rng(3)
    for _k in range(137):  # start at t ≠ 0 so stage times matter
        sim.step(rng.normal(size=2))
    for _ in range(5):
        x, t = sim.x.copy(), sim.t
        u = rng.normal(size=2) * 3
        h = DT / 4
        y = x.copy()
        for i in range(4):
            ts = t + i * h
            k1 = ref.rhs(ts, y, u)
            k2 = ref.rhs(ts + h / 2, y + h / 2 * k1, u)
            k3 = ref.rhs(ts + h / 2, y + h / 2 * k2, u)
            k4 = ref.rhs(ts + h, y + h * k3, u)
            y = ref.project(y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
        got = sim.step(u).copy()
        assert sim.t == pytest.approx(t + DT, abs=1e-15)
        assert_allclose(got, y, rtol=1e-12, atol=1e-12)


def test_projection():
    """The projection after each substep: σ back to round-off from a 1e-5 drift (two
    Gauss–Newton steps), A q̇ = 0, and the velocity change is M-orthogonal to the
    tangent space (the smallest change of kinetic energy); equals the numpy version."""
    pl = plant(MOVING)
    ref = TwoLinkReference(pl.values)
    proj = build_projection(pl.robot)
    rng = np.random.default_rng(13)
    for x in random_manifold_states(pl, rng, 10):
        xb = x.copy()
        xb[:2] += rng.uniform(-1e-5, 1e-5, 2)
        xb[2:4] += rng.uniform(-1e-3, 1e-3, 2)
        y = f64(proj(xb, pl.sim.p))
        q, qd = y[:2], y[2:4]
        assert_allclose(y[4:], xb[4:], rtol=0, atol=0)
        assert np.abs(ref.sigma(q)).max() <= 1e-14
        M, _, _, A, _ = ref.terms(q, qd)
        assert np.abs(A @ qd).max() <= 1e-13
        w = np.array([-A[0, 1], A[0, 0]])  # spans the tangent space {A w = 0}
        assert abs((qd - xb[2:4]) @ M @ w) <= 1e-12 * np.linalg.norm(w)
        assert_allclose(y, ref.project(xb), rtol=1e-13, atol=1e-13)


def test_one_period_equals_substeps_single_steps():
    """dt = 1 ms with 4 substeps = four 0.25 ms periods with 1 substep, τ held."""
    given = {**DISTURBED, **MOVING}
    a = plant(given).sim
    b = plant({**given, "rate_hz": 4000.0, "substeps": 1}).sim
    assert_allclose(b.x, a.x, rtol=0, atol=0)
    rng = np.random.default_rng(5)
    for _ in range(200):
        u = rng.normal(size=2)
        a.step(u)
        for _ in range(4):
            b.step(u)
        assert_allclose(b.x, a.x, rtol=1e-13, atol=1e-13)


def test_determinism_and_compiled_vs_vm():
    given = {**DISTURBED, **MOVING}
    sims = [plant(given).sim, plant(given).sim, plant(given, compiled=False).sim]
    assert sims[0]._period.compiled and not sims[2]._period.compiled
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(2000):
        u = rng.normal(size=2) * 2
        xs = [s.step(u).copy() for s in sims]
        assert xs[0].tobytes() == xs[1].tobytes(), "same inputs must give the same bits"
        worst = max(worst, float(np.abs(xs[0] - xs[2]).max()))
    print(f"\n[compiled vs CasADi VM, 2 s] max |dx| {worst:.2e}")
    assert worst <= 1e-12
    o = [s.outputs() for s in sims]
    assert o[0].lam.tobytes() == o[1].lam.tobytes()
    assert_allclose(o[2].lam, o[0].lam, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- bad input


def test_construction_rejects_bad_vectors():
    pl = plant()
    R, p = pl.robot, pl.sim.p
    with pytest.raises(ValueError, match=f"parameter vector must have {p.size} entries"):
        Simulator(R, p[:-1], dt=DT)
    with pytest.raises(ValueError, match="parameter vector"):
        Simulator(R, np.concatenate([p, [1.0]]), dt=DT)
    with pytest.raises(ValueError, match="parameter vector"):
        Simulator(R, p[None, :], dt=DT)
    with pytest.raises(ValueError, match="disturbance vector must have 8 entries"):
        Simulator(R, p, dt=DT, disturbance=np.zeros(6))
    with pytest.raises(ValueError, match="dt must be > 0"):
        Simulator(R, p, dt=0.0)
    with pytest.raises(ValueError, match="substeps >= 1"):
        Simulator(R, p, dt=DT, substeps=0)
    for bad in (np.nan, np.inf):
        pb = p.copy()
        pb[R.layout.masses.start] = bad
        with pytest.raises(ValueError, match="finite"):
            Simulator(R, pb, dt=DT)
        with pytest.raises(ValueError, match="finite"):
            Simulator(R, p, dt=DT, disturbance=np.full(8, bad))

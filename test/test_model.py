"""Physics of the symbolic model (fjr_plant/model.py, constraint.py), against
independent references.

References used here, none of which re-runs the code under test:

* textbook closed forms of M and G for the two-link arm with point masses at the tips;
* a plain-numpy kinetic energy ``T = ½ Σ m_i |v_i|²`` written from the tip velocities
  (not from M), with M recovered from it exactly by polarisation (T is quadratic in q̇)
  and the Coriolis vector from the Lagrangian ``d/dt ∂T/∂q̇ − ∂T/∂q`` by numeric
  differentiation;
* a plain-numpy σ(q) = d − n·x_ee(q), differentiated numerically;
* for Ṁ: a central 5-point finite difference of the model's M along q̇ (not jtimes).

Finite differences are 5-point central stencils (error O(h⁴)), so tolerances of
1e-7 leave a wide margin over their ~1e-10 error and are still tiny next to any
modelling mistake (a wrong sign or factor of 2 shows up at O(1)).
"""

from __future__ import annotations

import functools

import casadi as cs
import numpy as np
import pytest
from numpy.testing import assert_allclose

from fjr_plant.constraint import LineConstraint, Partition
from fjr_plant.model import FlexibleJointRobot
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant

# --------------------------------------------------------------------------- helpers


@functools.lru_cache(maxsize=None)
def robot(n: int) -> FlexibleJointRobot:
    return FlexibleJointRobot(n, LineConstraint())


def ev(x) -> np.ndarray:
    """CasADi DM → numpy; column vectors become 1-D."""
    a = np.array(cs.DM(x), dtype=float)
    return a.ravel() if a.ndim == 2 and a.shape[1] == 1 else a


def random_params(rng, n, *, theta=None, d=None):
    """Random physical parameters and the flat p vector of model.ParamLayout."""
    a = rng.uniform(0.5, 1.5, n)
    m = rng.uniform(0.5, 2.0, n)
    g = rng.uniform(5.0, 15.0)
    k = rng.uniform(5.0, 50.0, n)
    jm = rng.uniform(0.1, 1.0, n)
    theta = rng.uniform(-np.pi, np.pi) if theta is None else theta
    d = rng.uniform(0.3, 1.5) if d is None else d
    p = robot(n).layout.pack(a, g, m, k, jm, [theta, d])
    return dict(a=a, m=m, g=g, k=k, jm=jm, theta=theta, d=d, p=p)


def d1(f, x0, h=1e-3):
    """5-point central first derivative of f (scalar argument) at x0."""
    return (f(x0 - 2 * h) - 8 * f(x0 - h) + 8 * f(x0 + h) - f(x0 + 2 * h)) / (12 * h)


def d2(f, x0, h=1e-3):
    """5-point central second derivative of f (scalar argument) at x0."""
    return (-f(x0 - 2 * h) + 16 * f(x0 - h) - 30 * f(x0) + 16 * f(x0 + h) - f(x0 + 2 * h)) / (12 * h * h)


def grad(f, x, h=1e-3):
    """Numeric gradient (or Jacobian, columns = d/dx_i) of f at vector x."""
    cols = []
    for i in range(len(x)):
        e = np.zeros(len(x))
        e[i] = 1.0
        cols.append(d1(lambda s: np.asarray(f(x + s * e)), 0.0, h))
    return np.stack(cols, axis=-1)


# Independent plain-numpy model of the planar arm with point masses at the tips.
def np_tips(q, a):
    th = np.cumsum(q)
    return np.cumsum(a * np.cos(th)), np.cumsum(a * np.sin(th))


def np_kinetic(q, qd, a, m):
    th, thd = np.cumsum(q), np.cumsum(qd)
    vx = np.cumsum(-a * np.sin(th) * thd)
    vy = np.cumsum(a * np.cos(th) * thd)
    return 0.5 * np.sum(m * (vx ** 2 + vy ** 2))


def np_inertia(q, a, m):
    """M from T by polarisation: exact, since T(q, ·) is a quadratic form."""
    n = len(q)
    E = np.eye(n)
    M = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            M[i, j] = (np_kinetic(q, E[i] + E[j], a, m) - np_kinetic(q, E[i], a, m)
                       - np_kinetic(q, E[j], a, m))
    return M


def np_gravity(q, a, m, g):
    """∂U/∂q_k with U = Σ m_i g y_i, y_i = Σ_{j≤i} a_j sin θ_j: G_k = g Σ_{i≥k} m_i Σ_{k≤j≤i} a_j cos θ_j."""
    n = len(q)
    c = a * np.cos(np.cumsum(q))
    return np.array([g * sum(m[i] * c[k:i + 1].sum() for i in range(k, n)) for k in range(n)])


def np_coriolis_vector(q, qd, a, m):
    """C(q, q̇) q̇ from the Lagrangian: d/dt(∂T/∂q̇) at q̈ = 0 minus ∂T/∂q, numerically."""
    ddt_p = d1(lambda s: np_inertia(q + s * qd, a, m) @ qd, 0.0)  # ∂T/∂q̇ = M q̇ (exact)
    dT_dq = grad(lambda qq: np_kinetic(qq, qd, a, m), q)
    return ddt_p - dT_dq


def np_coriolis_matrix(q, qd, a, m):
    """Christoffel C from numeric ∂M/∂q of the independent M (for C v with v ≠ q̇)."""
    dM = grad(lambda qq: np_inertia(qq, a, m), q)  # dM[k, j, i] = ∂M_kj/∂q_i
    return 0.5 * (np.einsum("kji,i->kj", dM, qd) + np.einsum("kij,i->kj", dM, qd)
                  - np.einsum("ijk,i->kj", dM, qd))


def np_sigma(q, a, theta, d):
    x, y = np_tips(q, a)
    return d - (np.cos(theta) * x[-1] + np.sin(theta) * y[-1])


def random_states(rng, n, count):
    for _ in range(count):
        yield rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n)


# --------------------------------------------------------------------------- M, C, G


def test_two_link_closed_form():
    """M and G of the n = 2 arm equal the textbook closed forms (q2 = elbow)."""
    rng = np.random.default_rng(1)
    R = robot(2)
    for _ in range(20):
        P = random_params(rng, 2)
        (a1, a2), (m1, m2), g = P["a"], P["m"], P["g"]
        q = rng.uniform(-np.pi, np.pi, 2)
        c2 = np.cos(q[1])
        M11 = (m1 + m2) * a1 ** 2 + m2 * a2 ** 2 + 2 * m2 * a1 * a2 * c2
        M12 = m2 * a2 ** 2 + m2 * a1 * a2 * c2
        M22 = m2 * a2 ** 2
        assert_allclose(ev(R.M(q, P["p"])), [[M11, M12], [M12, M22]], rtol=1e-13, atol=1e-13)
        c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
        G = [(m1 + m2) * g * a1 * c1 + m2 * g * a2 * c12, m2 * g * a2 * c12]
        assert_allclose(ev(R.G(q, P["p"])), G, rtol=1e-13, atol=1e-12)
        # Coriolis, textbook form with h = −m2 a1 a2 sin q2 (Spong, Hutchinson & Vidyasagar)
        qd = rng.uniform(-3, 3, 2)
        h = -m2 * a1 * a2 * np.sin(q[1])
        C = [[h * qd[1], h * (qd[0] + qd[1])], [-h * qd[0], 0.0]]
        assert_allclose(ev(R.C(q, qd, P["p"])), C, rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_inertia_spd_and_matches_kinetic_energy(n):
    rng = np.random.default_rng(10 + n)
    R = robot(n)
    P = random_params(rng, n)
    for q, qd in random_states(rng, n, 10):
        M = ev(R.M(q, P["p"]))
        assert_allclose(M, M.T, rtol=0, atol=1e-14)
        assert np.linalg.eigvalsh(M).min() > 0, "M must be positive definite"
        assert_allclose(M, np_inertia(q, P["a"], P["m"]), rtol=1e-12, atol=1e-12)
        assert_allclose(0.5 * qd @ M @ qd, np_kinetic(q, qd, P["a"], P["m"]), rtol=1e-12)
        assert_allclose(ev(R.G(q, P["p"])), np_gravity(q, P["a"], P["m"], P["g"]), rtol=1e-12, atol=1e-12)
        # G is also the gradient of the model's own potential (numerically)
        assert_allclose(ev(R.G(q, P["p"])), grad(lambda qq: float(R.potential(qq, P["p"])), q),
                        rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_mdot_minus_2c_is_skew(n):
    """Ṁ − 2C skew, Ṁ by a central 5-point finite difference of M along q̇."""
    rng = np.random.default_rng(20 + n)
    R = robot(n)
    P = random_params(rng, n)
    for q, qd in random_states(rng, n, 10):
        Mdot = d1(lambda s: ev(R.M(q + s * qd, P["p"])), 0.0)
        N = Mdot - 2 * ev(R.C(q, qd, P["p"]))
        scale = np.abs(Mdot).max()
        assert_allclose(N + N.T, np.zeros((n, n)), atol=1e-8 * scale)
        # and the non-trivial part: Ṁ = C + C^T (equivalent for a symmetric Ṁ)
        C = ev(R.C(q, qd, P["p"]))
        assert_allclose(C + C.T, Mdot, atol=1e-8 * scale)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_coriolis_vector_from_lagrangian(n):
    """C q̇ = d/dt ∂T/∂q̇ − ∂T/∂q (at q̈ = 0), T from tip velocities, numeric derivatives."""
    rng = np.random.default_rng(30 + n)
    R = robot(n)
    P = random_params(rng, n)
    for q, qd in random_states(rng, n, 10):
        ref = np_coriolis_vector(q, qd, P["a"], P["m"])
        got = ev(R.C(q, qd, P["p"])) @ qd
        assert_allclose(got, ref, rtol=1e-7, atol=1e-7 * (1 + np.abs(ref).max()))


@pytest.mark.parametrize("n", [2, 3, 4])
def test_regressor(n):
    """Y(q, q̇, v, a) φ = M a + C v + G for random φ, v, a (v ≠ q̇), against the
    independent numpy M, Christoffel C and G; Y does not depend on the masses in p."""
    rng = np.random.default_rng(40 + n)
    R = robot(n)
    P = random_params(rng, n)
    p_other = P["p"].copy()
    p_other[R.layout.masses] = rng.uniform(0.5, 2.0, n)  # Y must ignore these
    for q, qd in random_states(rng, n, 6):
        v, acc = rng.normal(size=n), rng.normal(size=n)
        phi = rng.uniform(0.2, 3.0, n)
        ref = (np_inertia(q, P["a"], phi) @ acc + np_coriolis_matrix(q, qd, P["a"], phi) @ v
               + np_gravity(q, P["a"], phi, P["g"]))
        Y = ev(R.Y(q, qd, v, acc, p_other))
        assert Y.shape == (n, n)
        assert_allclose(Y @ phi, ref, rtol=1e-7, atol=1e-7 * (1 + np.abs(ref).max()))
        # and against the model's own M, C, G evaluated with φ as the masses
        p_phi = P["p"].copy()
        p_phi[R.layout.masses] = phi
        lhs = ev(R.M(q, p_phi)) @ acc + ev(R.C(q, qd, p_phi)) @ v + ev(R.G(q, p_phi))
        assert_allclose(Y @ phi, lhs, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- constraint


@pytest.mark.parametrize("n", [2, 3, 4])
def test_constraint_jacobian_and_curvature(n):
    """σ against numpy; A = ∂σ/∂q by finite differences; along q(t) = q0 + q̇ t + ½ q̈ t²,
    σ̈(0) = A q̈ + Ȧ q̇ (numeric second derivative); Ȧ = d/dt A by finite differences."""
    rng = np.random.default_rng(50 + n)
    R = robot(n)
    P = random_params(rng, n, theta=0.7, d=1.3)  # non-zero angle and offset
    sig = lambda qq: float(R.sigma(qq, P["p"]))
    for q, qd in random_states(rng, n, 8):
        qdd = rng.normal(size=n)
        assert_allclose(sig(q), np_sigma(q, P["a"], P["theta"], P["d"]), rtol=1e-13, atol=1e-13)
        A = ev(R.A(q, P["p"])).reshape(1, n)
        assert_allclose(A[0], grad(lambda qq: np_sigma(qq, P["a"], P["theta"], P["d"]), q),
                        rtol=1e-8, atol=1e-9)
        Adqd = float(R.Adot_qd(q, qd, P["p"]))
        sigma_ddot = d2(lambda t: np_sigma(q + qd * t + 0.5 * qdd * t * t, P["a"], P["theta"], P["d"]), 0.0)
        assert_allclose(float(A[0] @ qdd) + Adqd, sigma_ddot, rtol=1e-6, atol=1e-6)
        # q(t) = q0 + q̇ t (q̈ = 0): σ̈ = Ȧ q̇ alone
        sigma_ddot0 = d2(lambda t: np_sigma(q + qd * t, P["a"], P["theta"], P["d"]), 0.0)
        assert_allclose(Adqd, sigma_ddot0, rtol=1e-6, atol=1e-6)
        Adot = ev(R.Adot(q, qd, P["p"])).reshape(1, n)
        assert_allclose(Adot, d1(lambda s: ev(R.A(q + s * qd, P["p"])).reshape(1, n), 0.0),
                        rtol=1e-8, atol=1e-8)
        assert_allclose(float(Adot[0] @ qd), Adqd, rtol=1e-12, atol=1e-12)


def test_line_constraint_geometry():
    """Line n·x = d at a non-zero angle and offset: normal, surface points, λ from force."""
    c = np.array([np.deg2rad(30.0), 1.2])
    n = LineConstraint.normal(c)
    assert_allclose(n, [np.sqrt(3) / 2, 0.5], rtol=1e-15)
    pts = LineConstraint.surface_points(c)
    for x in pts:
        assert_allclose(float(LineConstraint().sigma(cs.DM(x), cs.DM(c))), 0.0, atol=1e-14)
    # σ > 0 on the robot's side (the origin, for d > 0), < 0 beyond the line
    assert float(LineConstraint().sigma(cs.DM([0.0, 0.0]), cs.DM(c))) == pytest.approx(1.2)
    assert float(LineConstraint().sigma(cs.DM(2.0 * n), cs.DM(c))) < 0
    assert LineConstraint.lambda_from_force(-3.0 * n, c) == pytest.approx(3.0)


def partition_functions(n, dependent):
    """Ω', J, T, Ṫ of Partition.matrices as numeric functions of (q, q̇, p)."""
    R = robot(n)
    part = Partition(n, dependent)
    q, qd, p = R.q, R.qd, R.p
    PT = cs.DM(part.P.T)
    A_paper = R.A(q, p) @ PT  # columns in the paper's (dependent, independent) order
    Adot_paper = R.Adot(q, qd, p) @ PT
    Om, J, T, Td = part.matrices(A_paper, Adot_paper)
    F = cs.Function("partition", [q, qd, p], [A_paper, Om, J, T, Td])
    return part, lambda qq, qqd, pp: [np.array(o, dtype=float) for o in F(qq, qqd, pp)]


def newton_dependent(R, q, dependent, p):
    """Independent Newton for q1 = Ω(q2) (numpy, model σ and A)."""
    q = q.copy()
    for _ in range(50):
        s = ev(R.sigma(q, p))
        A = ev(R.A(q, p)).reshape(len(dependent), -1)
        q[dependent] -= np.linalg.solve(A[:, dependent], s)
        if np.abs(s).max() < 1e-15:
            break
    return q


@pytest.mark.parametrize("n,dependent", [(2, [1]), (2, [0]), (3, [2]), (3, [0]), (4, [1])])
def test_partition(n, dependent):
    rng = np.random.default_rng(60 + 7 * n + dependent[0])
    R = robot(n)
    m = len(dependent)
    P = random_params(rng, n, theta=0.4, d=0.8)
    part, F = partition_functions(n, dependent)
    assert part.perm == dependent + [i for i in range(n) if i not in dependent]
    E2 = np.hstack([np.zeros((n - m, m)), np.eye(n - m)])
    checked = 0
    for q, qd in random_states(rng, n, 20):
        A, Om, J, T, Td = F(q, qd, P["p"])
        if abs(np.linalg.det(A[:, :m])) < 0.05:  # A1 near singular: partition undefined
            continue
        checked += 1
        assert_allclose(A, ev(R.A(q, P["p"])).reshape(m, n)[:, part.perm], rtol=0, atol=0)
        assert_allclose(A @ J, np.zeros((m, n - m)), atol=1e-12)
        assert_allclose(J, T @ E2.T, rtol=0, atol=0)
        assert_allclose(A @ T, np.hstack([A[:, :m], np.zeros((m, n - m))]), atol=1e-12)
        assert_allclose(T[:m, :m], np.eye(m))
        assert_allclose(T[m:, :], E2, rtol=0, atol=0)
        Td_fd = d1(lambda s: F(q + s * qd, qd, P["p"])[3], 0.0, h=1e-4)
        assert_allclose(Td, Td_fd, rtol=1e-6, atol=1e-6 * (1 + np.abs(Td_fd).max()))
    assert checked >= 10
    # Ω' = ∂Ω/∂q2 on the manifold: re-solve q1 for perturbed q2 (paper order)
    for _ in range(5):
        q = newton_dependent(R, rng.uniform(-1.5, 1.5, n), dependent, P["p"])
        if abs(np.abs(ev(R.sigma(q, P["p"]))).max()) > 1e-12:
            continue
        A, Om, J, T, Td = F(q, np.zeros(n), P["p"])
        if abs(np.linalg.det(A[:, :m])) < 0.05:
            continue
        ind = part.independent

        def omega(q2):
            qq = q.copy()
            qq[ind] = q2
            return newton_dependent(R, qq, dependent, P["p"])[dependent]

        assert_allclose(Om, grad(omega, q[ind], h=1e-4).reshape(m, n - m), rtol=1e-6, atol=1e-7)


# --------------------------------------------------------------------------- sign convention


@pytest.mark.parametrize("given", [
    {},  # the paper's wall x = 1
    {"constraint.normal_angle": 0.35, "constraint.offset": 1.3},
])
def test_static_initial_state_presses_on_the_wall(given):
    """initial.contact_force [5] (static rotors): λ = 5 and the contact force points from
    the wall back to the robot (F·n < 0, in fact F = −5 n); the arm is in equilibrium."""
    v = PLANT_SCHEMA.validate({**given, "initial.contact_force": [5.0]})
    plant = build_plant(v)
    out = plant.sim.outputs()
    c = np.array([v["constraint.normal_angle"], v["constraint.offset"]])
    nrm = LineConstraint.normal(c)
    assert_allclose(out.lam, [5.0], rtol=1e-12)
    assert float(out.force @ nrm) < 0
    assert_allclose(out.force, -5.0 * nrm, rtol=1e-12, atol=1e-12)
    assert LineConstraint.lambda_from_force(out.force, c) == pytest.approx(5.0, rel=1e-12)
    assert_allclose(out.sigma, [0.0], atol=1e-14)
    assert_allclose(nrm @ out.x_ee, c[1], rtol=1e-14)
    # static: with the holding torque τ = K(q_m − q) every acceleration vanishes
    from fjr_plant.simulator import build_ode
    n = plant.n
    tau_hold = np.asarray(v["joint_stiffness"]) * (out.qm - out.q)
    xdot, lam = build_ode(plant.robot)(plant.sim.x, 0.0, tau_hold, np.zeros(4 * n), plant.sim.p)
    assert_allclose(ev(xdot), np.zeros(4 * n), atol=1e-12)
    assert_allclose(ev(lam), [5.0], rtol=1e-12)

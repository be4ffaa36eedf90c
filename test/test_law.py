"""The control law (fjr_control/law.py, step1–3.py) against independent references.

References used here, none of which re-runs the code under test:

* **N0 and w0 by finite differences along a simulated nominal trajectory.** The
  controller's nominal field f0 (``s2.f0``; along it λ and q̇_m are constant, q_m moves
  with q̇_m) is integrated with scipy's DOP853 (rtol = atol = 1e-13) from states of a
  real closed-loop run; an 8th-order central difference of t ↦ z1d(X(t), t) and
  t ↦ z2d(X(t), t) at t0, for several steps h (the best taken), must equal N0 and w0.
* **w0 term by term** (docs/law.md §4): ``[Ṅ0]_0 + T [ṡ]_0 + Ṫ s + ρ̇ (ΔN̄ + η2) P z̃1 +
  E (N0 − ż1)``, assembled in numpy from separately evaluated pieces, ρ̇ = v_ρ before
  the cap and 0 after it.
* **Each step restated in numpy** (eqs. 7, 14, 18–21) from the model's numeric M, C, G,
  Y, A, Ȧ: T, Ṫ, Ω', J, T⁻ᵀ, the references with their blend, s, q_r, q̇_r, z1d, z2d, τ.
* **Facts and properties** of §2: A J = 0, T^T A^T = [A1 0]^T, d/dt M̄ − 2 C̄ skew (d/dt M̄
  by finite difference along the motion), M̄ q̇_r + C̄ q_r + Ḡ = T^T Y φ, and the
  reduced dynamics (6) against the full KKT accelerations.
* **Parameters are inputs**: θ changed through ``set_parameters`` changes τ as the
  formula says, with the same generated code; generated C and CasADi's VM agree.

Run with ``pytest -s`` to see the measured agreements.
"""

from __future__ import annotations

import functools
from pathlib import Path
from types import SimpleNamespace

import casadi as cs
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from fjr_control import sim
from fjr_control.controller import build_controller, check_force_orientation, law_parameters
from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_control.law import OUTPUT_NAMES, SmoothSlidingModeLaw, build_law_function, law_graph
from fjr_control.layout import LawLayout
from fjr_control.step2 import lie_derivative
from fjr_plant.constraint import LineConstraint, Partition
from fjr_plant.model import FlexibleJointRobot
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant

REPO = Path(__file__).resolve().parents[1]
SANE_START = REPO / "config" / "paper_sane_start.yaml"

ROBOT = FlexibleJointRobot(2, LineConstraint())
PART = Partition(2, [1])          # the paper's demo: the elbow is dependent
PM = PART.P                       # q_paper = PM q
N, M_ROWS, K_IND = 2, 1, 1
LAYOUT = LawLayout(N, M_ROWS)
# optional field (f0's q̈2 from the reference instead of the model, step2.py); absent: model only
HAS_NOMREF = "nominal_acceleration" in LAYOUT.slices()
NOMREF = [0.0, 1.0] if HAS_NOMREF else [0.0]

# 8th-order central first-derivative stencil on t0 + h·(−4 … 4)
C8 = np.array([1 / 280, -4 / 105, 1 / 5, -4 / 5, 0.0, 4 / 5, -1 / 5, 4 / 105, -1 / 280])


def scenario() -> tuple[dict, dict]:
    """The paper scenario with a sane start: config/paper_sane_start.yaml if present,
    else the schemas' defaults (the paper's §4 values, elbow-down start) with a 1 s blend."""
    if SANE_START.exists():
        return sim.load_config(SANE_START)
    return PLANT_SCHEMA.validate({}), CONTROLLER_SCHEMA.validate({"start.blend_time_s": 1.0})


def col(x) -> np.ndarray:
    a = np.array(cs.DM(x), dtype=float)
    return a.ravel(order="F") if a.ndim == 2 and 1 in a.shape else a


def rel_err(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


# --------------------------------------------------------------------------- the graph


@functools.lru_cache(maxsize=None)
def graph() -> SimpleNamespace:
    X, theta, p0, F, s1, s2, s3 = law_graph(ROBOT, PART)
    return SimpleNamespace(X=X, theta=theta, p0=p0, F=F, s1=s1, s2=s2, s3=s3)


def fun(*exprs):
    """Numeric evaluator (X, t, θ, p0) → list of numpy arrays of the given SX expressions."""
    g = graph()
    f = cs.Function("f", [g.X.X, g.X.t, g.theta, g.p0], [cs.densify(cs.SX(e)) for e in exprs])

    def call(x, t, theta, p0):
        return [col(o) for o in f.call([x, t, theta, p0])]
    return call


@functools.lru_cache(maxsize=None)
def evaluators() -> SimpleNamespace:
    g = graph()
    F, s1, s2, s3 = g.F, g.s1, g.s2, g.s3
    q2d_ddot = cs.jacobian(s1.q2d_dot, g.X.t)
    Pdiag = 1 - cs.tanh(s1.rho * s2.z1_tilde) ** 2
    return SimpleNamespace(
        f0=fun(s2.f0),
        z1d_z2d=fun(s1.z1d, s2.z2d),
        N0_w0=fun(s2.N0, s3.w0),
        # pieces of the term-by-term w0 (paper order)
        w0_terms=fun(s3.w0, lie_derivative(s2.N0, F, s2.f0), s1.e_lam_dot, q2d_ddot, s1.q2d_dot,
                     g.X.q2dot, F.q2ddot_nominal(), F.T, F.Tdot, s1.s, s1.rho, s2.z1_tilde, s2.N0,
                     F.z1dot, Pdiag, s3.E),
        frame=fun(F.A, F.J, F.T, F.Tdot, F.Omega_p, F.Tinv_T(), F.M, F.C, F.G, F.qdot),
        reduced=fun(F.T.T @ F.M @ F.T, F.T.T @ (F.M @ F.Tdot + F.C @ F.T), F.T.T @ F.G, s1.q_r, s1.q_r_dot,
                    s1.Y, F.T),
        q2ddot=fun(F.q2ddot_nominal()),
    )


# --------------------------------------------------------------------------- states and θ


def elbow_down(q_shoulder: float, d: float = 1.0) -> float:
    """Elbow angle on the wall x = d (a1 = a2 = 1): cos q0 + cos(q0 + q1) = d, elbow-down."""
    return -np.arccos(d - np.cos(q_shoulder)) - q_shoulder


def random_X(rng) -> np.ndarray:
    q0 = rng.uniform(0.2, 1.2)
    q = np.array([q0, elbow_down(q0)])
    q2dot = rng.uniform(-2, 2, K_IND)
    qm = q + rng.uniform(-0.4, 0.4, N)
    qmdot = rng.uniform(-3, 3, N)
    lam = rng.uniform(2, 8, M_ROWS)
    e_lam = rng.uniform(-0.5, 0.5, M_ROWS)
    return np.concatenate([q, q2dot, qm, qmdot, lam, e_lam])


def split_X(x):
    return x[:2], x[2:3], x[3:5], x[5:7], x[7:8], x[8:9]


def random_theta(rng, *, rho_max=100.0, blend_T=1.0, delta_weighted=0.0, nominal_reference=0.0) -> np.ndarray:
    """The default gains, each scaled by a random factor in [0.5, 2] (so that no two
    entries coincide by accident), with random start-dependent fields (blend offsets)."""
    base = law_parameters(CONTROLLER_SCHEMA.validate({}), PART)
    scaled = {k: np.asarray(base[k], float) * rng.uniform(0.5, 2.0, np.size(base[k]))
              for k in ("psi", "beta1", "beta2", "Lambda", "alpha", "eta1", "eta2", "eta3", "eta4",
                        "dphi_bar", "dN_bar", "dw_bar", "u", "v_rho")}
    base.update(scaled)
    base["Lambda_lambda"] = -np.abs(base["Lambda_lambda"]) * rng.uniform(0.5, 2.0)
    base.update({"rho_max": rho_max, "start.blend_time_s": blend_T, "delta_weighted": delta_weighted})
    if HAS_NOMREF:
        base["nominal_acceleration"] = nominal_reference
    start = dict(q2_0=rng.uniform(0.3, 0.7, K_IND), q2dot_0=rng.uniform(-0.5, 0.5, K_IND),
                 lam_0=rng.uniform(3, 7, M_ROWS), z1_off=rng.uniform(-4, 4, N), z2_off=rng.uniform(-40, 40, N))
    return LAYOUT.pack(**base, **{k: v for k, v in start.items() if k in LAYOUT.slices()})


def nominal_p0(masses=(1.2, 1.2)) -> np.ndarray:
    return ROBOT.layout.pack([1.0, 1.0], 9.8, list(masses), [20.0, 20.0], [0.5, 0.5], [0.0, 1.0])


@functools.lru_cache(maxsize=None)
def closed_loop_samples():
    """θ, p0 and states X(t) of a real 1.5 s sampled closed-loop run (paper scenario)."""
    pv, cv = scenario()
    rd, _ = sim.run_sampled(pv, cv, 1.5)
    plant = build_plant(pv)
    ctrl = build_controller(cv)
    check_force_orientation(ctrl, plant.sim.x[:plant.n])        # as fjr-sim does
    ind = plant.partition.independent
    X0 = np.concatenate([rd["q"][0], rd["qd"][0][ind], rd["qm"][0], rd["qmd"][0], rd["lam"][0], rd["e_lam"][0]])
    ctrl.start(X0, float(rd["t"][0]))                             # as fjr-sim does
    samples = []
    T_b = float(cv["start.blend_time_s"])
    for k in (200, 500, 800, 1250):   # 0.2, 0.5, 0.8 s (blend on, with the 1 s blend), 1.25 s
        while abs(rd["t"][k] - T_b) < 0.01:
            k += 20                   # keep the stencil off the end of the blend
        x = np.concatenate([rd["q"][k], rd["q2dot"][k], rd["qm"][k], rd["qmd"][k], rd["lam"][k], rd["e_lam"][k]])
        samples.append((float(rd["t"][k]), x, float(rd["V3"][k])))
    return ctrl.law.theta.copy(), ctrl.law.p0.copy(), samples, T_b


# --------------------------------------------------------------------------- N0, w0 by FD


@pytest.mark.parametrize("nominal_reference", NOMREF)
def test_N0_w0_match_finite_differences_along_nominal_flow(nominal_reference):
    theta, p0, samples, blend_T = closed_loop_samples()
    theta = theta.copy()
    check_V3 = True
    if HAS_NOMREF and theta[LAYOUT.slices()["nominal_acceleration"]][0] != nominal_reference:
        theta[LAYOUT.slices()["nominal_acceleration"]] = nominal_reference
        check_V3 = False          # the run used the other f0; V3 depends on it through z̃2
    ev = evaluators()
    g = graph()
    V3f = fun(g.s3.V3)
    worst_N0 = worst_w0 = 0.0
    for t0, x0, v3_logged in samples:
        # θ reconstructed here is the run's θ: the logged V3 is reproduced
        if check_V3:
            assert_allclose(V3f(x0, t0, theta, p0)[0], v3_logged, rtol=1e-12)
        N0, w0 = ev.N0_w0(x0, t0, theta, p0)

        def rhs(t, x):
            return ev.f0(x, t, theta, p0)[0]

        def flow(t):
            if t == t0:
                return x0
            return solve_ivp(rhs, (t0, t), x0, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]

        best = None
        for h in (2e-3, 1e-3, 5e-4, 2.5e-4):
            ts = t0 + h * np.arange(-4, 5)
            # the stencil must not straddle the end of the blend (its 4th derivative jumps there)
            assert not (ts[0] < blend_T < ts[-1])
            xs = [flow(t) for t in ts]
            # along f0: λ and q̇_m constant, q_m moves with q̇_m
            assert_allclose(xs[-1][7:8], x0[7:8], rtol=0, atol=0)
            assert_allclose(xs[-1][5:7], x0[5:7], rtol=0, atol=0)
            assert_allclose(xs[-1][3:5], x0[3:5] + (ts[-1] - t0) * x0[5:7], rtol=1e-11)
            z = [ev.z1d_z2d(x, t, theta, p0) for x, t in zip(xs, ts)]
            dz1 = C8 @ np.array([zi[0] for zi in z]) / h
            dz2 = C8 @ np.array([zi[1] for zi in z]) / h
            e = (rel_err(dz1, N0), rel_err(dz2, w0), h)
            best = e if best is None or max(e[:2]) < max(best[:2]) else best
        print(f"\nt0 = {t0:.3f} s: N0 = {N0}, w0 = {w0}; best h = {best[2]:.1e}: "
              f"rel. err N0 {best[0]:.1e}, w0 {best[1]:.1e}")
        worst_N0, worst_w0 = max(worst_N0, best[0]), max(worst_w0, best[1])
        # N0 of order 10–10², w0 of order 10³: both non-trivial
        assert np.abs(N0).max() > 1 and np.abs(w0).max() > 10
    print(f"worst over the samples: N0 {worst_N0:.1e}, w0 {worst_w0:.1e} (relative, max-norm)")
    # measured: ≤ 4e-12 (N0), ≤ 7e-12 (w0)
    assert worst_N0 < 1e-9
    assert worst_w0 < 1e-9


# --------------------------------------------------------------------------- w0 term by term


@pytest.mark.parametrize("nominal_reference", NOMREF)
@pytest.mark.parametrize("capped", [False, True], ids=["before_rho_cap", "after_rho_cap"])
def test_w0_equals_term_by_term_formula(capped, nominal_reference):
    """With the start blend (ours) the formula gains −ḃ z̃2(0): z2d_b = z2d − b(t) z̃2(0)."""
    rng = np.random.default_rng((7 if capped else 8) + 10 * int(nominal_reference))
    ev = evaluators()
    p0 = nominal_p0()
    worst = 0.0
    seen = [0.0, 0.0, 0.0]
    for i in range(30):
        theta = random_theta(rng, rho_max=3.0 if capped else 1e6, nominal_reference=nominal_reference)
        th = LAYOUT.unpack(theta)
        # past the blend and near the (smooth) cap, u + v_ρ t > 3; or well below it (half in the blend)
        t = rng.uniform(6.0, 10.0) if capped else (rng.uniform(0.0, 0.99) if i % 2 else rng.uniform(1.0, 3.0))
        x = random_X(rng)
        (w0, LN0, e_lam_dot, q2d_ddot, q2d_dot, q2dot, q2dd_nom, T, Tdot, s, rho, z1t, N0, z1dot,
         Pdiag, E) = ev.w0_terms(x, t, theta, p0)
        T, Tdot = T.reshape(N, N, order="F"), Tdot.reshape(N, N, order="F")
        raw_rho = th["u"][0] + th["v_rho"][0] * t
        assert (raw_rho > th["rho_max"][0]) == capped
        # the smooth cap (step1.py): ρ = u + span tanh(v t / span), ρ̇ = v sech²(v t / span)
        span = max(th["rho_max"][0] - th["u"][0], 1e-12)
        rho_dot = th["v_rho"][0] / np.cosh(th["v_rho"][0] * t / span) ** 2
        assert_allclose(rho, th["u"][0] + span * np.tanh(th["v_rho"][0] * t / span), rtol=1e-14)
        w = nominal_reference
        q2dd_0 = (1 - w) * q2dd_nom + w * (q2d_ddot + th["Lambda"] * (q2d_dot - q2dot))   # f0's q̈2
        s_dot0 = np.concatenate([e_lam_dot, q2d_ddot + th["Lambda"] * (q2d_dot - q2dot) - q2dd_0])
        bnd = th["dN_bar"] + th["eta2"]
        P = np.diag(Pdiag)
        assert_allclose(Pdiag, 1 / np.cosh(np.clip(rho * z1t, -300, 300)) ** 2, rtol=1e-12, atol=1e-15)
        E_ref = rho * bnd * P + np.diag(th["beta1"])
        assert_allclose(E, np.diag(E_ref), rtol=1e-14)          # s3.E holds diag(E)
        b_dot = np_blend(t, th["start.blend_time_s"][0])[1]
        w0_ref = (LN0 + T @ s_dot0 + Tdot @ s + rho_dot * bnd * (P @ z1t) + E_ref @ (N0 - z1dot)
                  - b_dot * blend_offsets(th)[1])
        e = rel_err(w0, w0_ref)
        worst = max(worst, e)
        assert e < 1e-12, (e, w0, w0_ref)
        # the printed w0's three departures (docs/law.md §4) are far outside this
        # tolerance: −Ṫ s for +Ṫ s; no ρ̇ on (ΔN̄ + η2) P z̃1; (ρ + β1)(N0 − ż1) for E (N0 − ż1)
        tol = 1e-12 * np.abs(w0_ref).max()
        for j, d in enumerate((2 * Tdot @ s, (1 - rho_dot) * bnd * (P @ z1t),
                               (rho + th["beta1"]) * (N0 - z1dot) - E_ref @ (N0 - z1dot))):
            seen[j] = max(seen[j], np.abs(d).max() / tol)
    assert min(seen) > 1e4, seen
    print(f"\nw0 term by term ({'after' if capped else 'before'} the ρ cap, f0 q̈2 "
          f"{'reference' if nominal_reference else 'model'}): worst rel. diff {worst:.1e}; "
          f"largest departure of the printed variants / tolerance: {', '.join(f'{r:.0e}' for r in seen)}")

    # the law's output 'w0' is the same vector in ordinary joint order (q = PMᵀ q_paper)
    law_fn = build_law_function(ROBOT, PART)
    out = dict(zip(OUTPUT_NAMES, law_fn(x, t, theta, p0)))
    assert_allclose(col(out["w0"]), PM.T @ w0, rtol=1e-14)
    assert_allclose(col(out["N0"]), PM.T @ N0, rtol=1e-14)


# --------------------------------------------------------------------------- numpy restatement


def np_frame(q, q2dot, p0):
    """A, Ω', J, T, Ṫ, q̇ in the paper's order from the model's numeric A and Ȧ."""
    A = col(ROBOT.A(q, p0)).reshape(M_ROWS, N) @ PM.T
    A1, A2 = A[:, :M_ROWS], A[:, M_ROWS:]
    Om = -np.linalg.solve(A1, A2)
    J = np.vstack([Om, np.eye(K_IND)])
    qdot_p = J @ q2dot
    qdot = PM.T @ qdot_p
    Ad = col(ROBOT.Adot(q, qdot, p0)).reshape(M_ROWS, N) @ PM.T
    Omd = -np.linalg.solve(A1, Ad[:, :M_ROWS] @ Om + Ad[:, M_ROWS:])
    T = np.block([[np.eye(M_ROWS), Om], [np.zeros((K_IND, M_ROWS)), np.eye(K_IND)]])
    Td = np.block([[np.zeros((M_ROWS, M_ROWS)), Omd], [np.zeros((K_IND, N))]])
    return SimpleNamespace(A=A, A1=A1, Om=Om, J=J, T=T, Td=Td, qdot=qdot, qdot_p=qdot_p)


def np_T(q, p0):
    A = col(ROBOT.A(q, p0)).reshape(M_ROWS, N) @ PM.T
    Om = -np.linalg.solve(A[:, :M_ROWS], A[:, M_ROWS:])
    return np.block([[np.eye(M_ROWS), Om], [np.zeros((K_IND, M_ROWS)), np.eye(K_IND)]])


def np_blend(t, Tb):
    """b(t) = 1 − S(t/T), S(x) = 35x⁴ − 84x⁵ + 70x⁶ − 20x⁷ on [0, 1) (0 after, 0 if T = 0), b', b''."""
    if not (Tb > 0 and t < Tb):
        return 0.0, 0.0, 0.0
    S = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])  # C⁴ smoothstep (reference.py)
    x = max(t, 0.0) / Tb
    return 1 - S(x), -S.deriv(1)(x) / Tb, -S.deriv(2)(x) / Tb ** 2


def np_references(t, th):
    """q2d, q̇2d, q̈2d, λd with the C⁴ start blend, written out (reference.py's doc)."""
    o, a, w, ph = (th[f"reference.q2d.{f}"] for f in ("offset", "amplitude", "omega", "phase"))
    q2d = o + a * np.sin(w * t + ph)
    q2d1 = a * w * np.cos(w * t + ph)
    q2d2 = -a * w ** 2 * np.sin(w * t + ph)
    lamd = th["reference.lambda_d.offset"] + th["reference.lambda_d.amplitude"] * np.sin(
        th["reference.lambda_d.omega"] * t + th["reference.lambda_d.phase"])
    b, b1, b2 = np_blend(t, th["start.blend_time_s"][0])
    d0 = th["q2_0"] - (o + a * np.sin(ph))
    dv0 = th["q2dot_0"] - a * w * np.cos(ph)
    q2d, q2d1, q2d2 = (q2d + b * (d0 + dv0 * t), q2d1 + b1 * (d0 + dv0 * t) + b * dv0,
                       q2d2 + b2 * (d0 + dv0 * t) + 2 * b1 * dv0)
    lam_task0 = (th["reference.lambda_d.offset"]
                 + th["reference.lambda_d.amplitude"] * np.sin(th["reference.lambda_d.phase"]))
    lamd = lamd + b * (th["lam_0"] - lam_task0)
    return q2d, q2d1, q2d2, lamd


def blend_offsets(th):
    """z̃1(0), z̃2(0) of the error blend (zeros where the law has no such fields)."""
    return (th.get("z1_off", np.zeros(N)), th.get("z2_off", np.zeros(N)))


def np_law(x, t, theta, p0, N0, w0):
    """Steps 1–3 in numpy (paper order), with N0 and w0 given (they are checked by FD)."""
    th = LAYOUT.unpack(theta)
    prm = ROBOT.unpack(p0)
    q, q2dot, qm, qmdot, lam, e_lam = split_X(x)
    fr = np_frame(q, q2dot, p0)
    K, Jm0 = PM @ prm["stiffness"], PM @ prm["rotor_inertia"]
    M = PM @ col(ROBOT.M(q, p0)).reshape(N, N) @ PM.T
    C = PM @ col(ROBOT.C(q, fr.qdot, p0)).reshape(N, N) @ PM.T
    G = PM @ col(ROBOT.G(q, p0))
    q_p = PM @ q
    # step 1 (eq. 7)
    q2d, q2d1, q2d2, lamd = np_references(t, th)
    e_p, e_p_dot, lam_t = q2d - q_p[M_ROWS:], q2d1 - q2dot, lamd - lam
    e_lam_dot = -th["alpha"] * e_lam + th["Lambda_lambda"] * lam_t
    Lam = th["Lambda"]
    q_r = np.concatenate([e_lam, q2d1 + Lam * e_p])
    s = np.concatenate([e_lam, e_p_dot + Lam * e_p])
    q_r_dot = np.concatenate([e_lam_dot, q2d2 + Lam * e_p_dot])
    v = fr.T @ q_r
    a = fr.Td @ q_r + fr.T @ q_r_dot
    Y = PM @ col(ROBOT.Y(q, fr.qdot, PM.T @ v, PM.T @ a, p0)).reshape(N, N)
    span = max(th["rho_max"][0] - th["u"][0], 1e-12)
    rho = th["u"][0] + span * np.tanh(th["v_rho"][0] * t / span)     # smooth cap (step1.py)
    phi1 = (th["dphi_bar"] + th["eta1"]) * np.tanh(rho * (Y.T @ fr.T @ s))
    TinvT = np.linalg.inv(fr.T.T)
    B = K * q_p
    z1d = (M @ a + C @ v + G) + Y @ phi1 + B - fr.A.T @ lam + TinvT @ (th["psi"] * s)
    b = np_blend(t, th["start.blend_time_s"][0])[0]
    z1_off, z2_off = blend_offsets(th)
    z1d = z1d - b * z1_off                       # error blend (reference.py; ours)
    # step 2 (eq. 14)
    z1, z1dot = K * (PM @ qm), K * (PM @ qmdot)
    z1t = z1d - z1
    bN = th["dN_bar"] + th["eta2"]
    z2d = N0 + th["beta1"] * z1t + fr.T @ s + bN * np.tanh(rho * z1t) - b * z2_off
    # step 3 (eqs. 18–21)
    z2t = z2d - z1dot
    Pd = 1 / np.cosh(np.clip(rho * z1t, -300, 300)) ** 2     # sech² (clipped: no overflow)
    E = np.diag(rho * bN * Pd + th["beta1"])
    D = np.diag(Jm0 / K)
    arg = E.T @ (D @ z2t) if th["delta_weighted"][0] else E.T @ z2t
    delta = (th["dN_bar"] + th["eta4"]) * np.tanh(rho * arg)
    v_tau = w0 + (th["dw_bar"] + th["eta3"]) * np.tanh(rho * z2t) + E @ delta
    tau = z1 - B + th["beta2"] * z2t + z1t + D @ v_tau
    Mbar = fr.T.T @ M @ fr.T
    V3 = 0.5 * s @ Mbar @ s + 0.5 * z1t @ z1t + 0.5 * z2t @ D @ z2t
    return dict(e_p=e_p, e_p_dot=e_p_dot, lam_tilde=lam_t, e_lam_dot=e_lam_dot, s=s, q2d=q2d,
                q2d_dot=q2d1, lamd=lamd, rho=rho, phi1=phi1, z1d=z1d, z1_tilde=z1t, z2d=z2d,
                z2_tilde=z2t, delta=delta, tau=tau, V3=V3, TinvT=TinvT, frame=fr)


@pytest.mark.parametrize("delta_weighted", [0.0, 1.0])
def test_steps_match_numpy_restatement(delta_weighted):
    rng = np.random.default_rng(11 + int(delta_weighted))
    ev = evaluators()
    p0 = nominal_p0(masses=(1.2, 0.9))
    law = None
    worst = {}
    for i in range(40):
        theta = random_theta(rng, rho_max=rng.choice([4.0, 1e6]), delta_weighted=delta_weighted)
        if law is None:
            law = SmoothSlidingModeLaw(ROBOT, PART, theta, p0)
        law.set_parameters(theta, p0)
        t = rng.uniform(0.0, 0.99) if i % 2 else rng.uniform(1.0, 10.0)   # in and past the blend
        x = random_X(rng)
        out = {k: np.array(v) for k, v in law.compute_X(x, t).items()}
        N0p, w0p = PM @ out["N0"], PM @ out["w0"]
        ref = np_law(x, t, theta, p0, N0p, w0p)
        # T⁻ᵀ: the law's closed form [[I, 0], [−Ω'ᵀ, I]] is the inverse of Tᵀ
        fr_law = ev.frame(x, t, theta, p0)
        TinvT_law = fr_law[5].reshape(N, N, order="F")
        assert_allclose(TinvT_law @ ref["frame"].T.T, np.eye(N), atol=1e-14)
        assert_allclose(TinvT_law, ref["TinvT"], rtol=1e-13, atol=1e-14)
        # T and Ṫ from the model's A, Ȧ; Ṫ also as the time derivative of T(q) along q̇ (FD)
        assert_allclose(fr_law[2].reshape(N, N, order="F"), ref["frame"].T, rtol=1e-13, atol=1e-14)
        assert_allclose(fr_law[3].reshape(N, N, order="F"), ref["frame"].Td, rtol=1e-12, atol=1e-13)
        q, qd = x[:2], ref["frame"].qdot
        h = 1e-3
        Td_fd = sum(c * np_T(q + k * h * qd, p0) for c, k in zip(C8, range(-4, 5))) / h
        assert_allclose(Td_fd, ref["frame"].Td, rtol=1e-8, atol=1e-8 * np.abs(ref["frame"].Td).max())
        # step by step; the law's joint-space outputs are in ordinary order
        pairs = {
            "e_p": (out["e_p"], ref["e_p"]), "e_p_dot": (out["e_p_dot"], ref["e_p_dot"]),
            "lam_tilde": (out["lam_tilde"], ref["lam_tilde"]), "e_lam_dot": (out["e_lam_dot"], ref["e_lam_dot"]),
            "q2d": (out["q2d"], ref["q2d"]), "q2d_dot": (out["q2d_dot"], ref["q2d_dot"]),
            "lamd": (out["lamd"], ref["lamd"]), "rho": (out["rho"], [ref["rho"]]),
            "s": (out["s"], ref["s"]), "phi1": (out["phi1"], ref["phi1"]),
            "z1d": (out["z1d"], PM.T @ ref["z1d"]), "z1_tilde": (out["z1_tilde"], PM.T @ ref["z1_tilde"]),
            "z2d": (out["z2d"], PM.T @ ref["z2d"]), "z2_tilde": (out["z2_tilde"], PM.T @ ref["z2_tilde"]),
            "delta": (out["delta"], PM.T @ ref["delta"]), "tau": (out["tau"], PM.T @ ref["tau"]),
            "V3": (out["V3"], [ref["V3"]]),
        }
        for name, (got, want) in pairs.items():
            scale = max(np.abs(want).max(), 1.0)
            err = float(np.abs(np.asarray(got) - np.asarray(want)).max() / scale)
            worst[name] = max(worst.get(name, 0.0), err)
            assert err < 1e-11, (name, got, want)
    print("\nnumpy restatement, worst |law − numpy| / max(|numpy|, 1): "
          + ", ".join(f"{k} {v:.0e}" for k, v in worst.items()))


# --------------------------------------------------------------------------- §2 facts, properties


def test_facts_and_properties_of_the_reduced_model():
    rng = np.random.default_rng(3)
    ev = evaluators()
    p0 = nominal_p0(masses=(1.3, 0.7))
    phi0 = np.array([1.3, 0.7])
    for _ in range(20):
        theta = random_theta(rng)
        t = rng.uniform(0, 10)
        x = random_X(rng)
        A, J, T, Td, Om, _, Mp, Cp, Gp, qdot = ev.frame(x, t, theta, p0)
        A = A.reshape(M_ROWS, N, order="F")
        J = J.reshape(N, K_IND, order="F")
        T = T.reshape(N, N, order="F")
        # Fact 1: A J = 0
        assert_allclose(A @ J, 0.0, atol=1e-14)
        # Fact 3: Tᵀ Aᵀ = [A1 0]ᵀ
        assert_allclose(T.T @ A.T, np.vstack([A[:, :M_ROWS].T, np.zeros((K_IND, M_ROWS))]), atol=1e-14)
        # Property 4 for the reduced matrices: d/dt M̄ − 2 C̄ skew, d/dt M̄ by an 8th-order
        # central difference of M̄(q) along the motion q̇ = J q̇2 (M̄ depends on q only)
        Mbar, Cbar, Gbar, q_r, q_r_dot, Y, _ = ev.reduced(x, t, theta, p0)
        Mbar, Cbar, Y = (a.reshape(N, N, order="F") for a in (Mbar, Cbar, Y))
        h = 1e-3
        Mbar_at = lambda eps: ev.reduced(np.concatenate([x[:2] + eps * qdot, x[2:]]), t, theta, p0)[0]
        Mbar_dot = sum(c * Mbar_at(k * h) for c, k in zip(C8, range(-4, 5))).reshape(N, N, order="F") / h
        Nmat = Mbar_dot - 2 * Cbar
        scale = np.abs(Mbar_dot).max()
        assert_allclose(Nmat + Nmat.T, 0.0, atol=1e-9 * scale)
        assert_allclose(Cbar + Cbar.T, Mbar_dot, atol=1e-9 * scale)   # the non-trivial part
        assert scale > 1e-3                                          # the motion is not trivial
        # Property 5: M̄ q̇_r + C̄ q_r + Ḡ = Tᵀ Y φ (φ = the nominal masses)
        lhs = Mbar @ q_r_dot + Cbar @ q_r + Gbar
        assert_allclose(lhs, T.T @ Y @ phi0, rtol=1e-12, atol=1e-12 * np.abs(lhs).max())


def test_reduced_dynamics_equal_kkt_accelerations():
    """q̈2 of (6) with C_ = Jᵀ(M J̇ + C J) equals the independent part of the full
    constrained (KKT) accelerations of the model with the nominal parameters; the
    printed C_ = Jᵀ C J does not."""
    rng = np.random.default_rng(5)
    ev = evaluators()
    p0 = nominal_p0()
    ind = PART.independent
    printed_gap = 0.0
    for _ in range(20):
        theta = random_theta(rng)
        x = random_X(rng)
        q, q2dot, qm = x[:2], x[2:3], x[3:5]
        fr = np_frame(q, q2dot, p0)
        qdd, _, _ = ROBOT.accelerations(q, fr.qdot, qm, np.zeros(N), p0)
        want = col(qdd)[ind]
        got = ev.q2ddot(x, 1.0, theta, p0)[0]
        assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        # f0 keeps the contact: A q̇ = 0 along q̇ = J q̇2
        f0 = ev.f0(x, 1.0, theta, p0)[0]
        assert_allclose(fr.A @ (PM @ f0[:2]), 0.0, atol=1e-14)
        # with the printed C_ = Jᵀ C J the result differs (unless q̇2 = 0)
        Mp = PM @ col(ROBOT.M(q, p0)).reshape(N, N) @ PM.T
        Cp = PM @ col(ROBOT.C(q, fr.qdot, p0)).reshape(N, N) @ PM.T
        Gp = PM @ col(ROBOT.G(q, p0))
        prm = ROBOT.unpack(p0)
        K = PM @ prm["stiffness"]
        z1, B = K * (PM @ qm), K * (PM @ q)
        J = fr.J
        printed = np.linalg.solve(J.T @ Mp @ J, J.T @ (z1 - B) - J.T @ Cp @ J @ q2dot - J.T @ Gp)
        printed_gap = max(printed_gap, float(np.abs(printed - want).max()))
    # the dropped J^T M J̇ q̇2 is quadratic in q̇2; over these states it reaches O(1) rad/s²
    print(f"\nreduced dynamics: largest |q̈2(printed C_ = J^T C J) − q̈2(KKT)| = {printed_gap:.2f} rad/s²")
    assert printed_gap > 0.1


# --------------------------------------------------------------------------- parameters are inputs


def test_parameters_are_inputs_and_compiled_matches_vm():
    rng = np.random.default_rng(9)
    p0 = nominal_p0()
    theta = random_theta(rng)
    law = SmoothSlidingModeLaw(ROBOT, PART, theta, p0)
    vm = SmoothSlidingModeLaw(ROBOT, PART, theta, p0, compiled=False)
    assert law._f.compiled and not vm._f.compiled
    f_before, lib_before = law._f, law._f.lib_path
    sl = LAYOUT.slices()["beta2"]
    worst_vm = 0.0
    for _ in range(20):
        x = random_X(rng)
        t = rng.uniform(0, 10)
        law.set_parameters(theta, p0)
        tau0 = law.compute_X(x, t)["tau"].copy()
        z2t = law.out["z2_tilde"].copy()
        # β2 enters τ only through β2 z̃2 (z̃2 does not depend on β2): Δτ = Δβ2 ⊙ z̃2
        th2 = theta.copy()
        dbeta2 = rng.uniform(-3, 3, N)                 # paper order, as θ holds it
        th2[sl] += dbeta2
        law.set_parameters(th2, p0)
        tau1 = law.compute_X(x, t)["tau"].copy()
        assert_allclose(law.out["z2_tilde"], z2t, rtol=1e-15)
        assert_allclose(tau1 - tau0, (PM.T @ dbeta2) * z2t, rtol=1e-9, atol=1e-10 * np.abs(tau0).max())
        assert law._f is f_before and law._f.lib_path == lib_before   # no rebuild, same code
        # generated C and CasADi's VM: every output
        vm.set_parameters(th2, p0)
        ovm = vm.compute_X(x, t)
        for k in OUTPUT_NAMES:
            a, b = law.out[k], ovm[k]
            err = float(np.abs(a - b).max() / max(np.abs(b).max(), 1.0))
            worst_vm = max(worst_vm, err)
            assert err < 1e-12, (k, a, b)
    print(f"\ngenerated C vs CasADi VM: worst rel. diff {worst_vm:.1e}")
    with pytest.raises(ValueError):
        law.set_parameters(theta[:-1], p0)


def test_every_law_input_is_a_parameter_under_its_own_name():
    """θ's fields are the controller parameters tagged ``law`` (their own names, no renames)
    and the start's own fields; law_parameters maps each value by its space only."""
    from fjr_control.layout import LAW_INPUTS
    v = CONTROLLER_SCHEMA.validate({"delta_weighted": True, "nominal_acceleration": "reference",
                                    "psi": [11.0, 22.0], "eta1": [1.0, 2.0]})
    assert set(LAYOUT.slices()) == {name for name, _ in LAW_INPUTS} | set(LAYOUT.START_FIELDS)
    th = LAYOUT.unpack(LAYOUT.pack(**law_parameters(v, PART)))
    for name, space in LAW_INPUTS:
        p = CONTROLLER_SCHEMA.by_name[name]
        assert p.law == space
        want = v[name]
        if p.type == "bool":
            want = [1.0 if want else 0.0]
        elif p.type == "string":
            want = [float(p.choices.index(want))]
        elif space == "joint":
            want = np.asarray(want)[PART.perm]
        np.testing.assert_array_equal(th[name], np.atleast_1d(want), err_msg=name)
    assert list(th["psi"]) == [22.0, 11.0] and list(th["eta1"]) == [1.0, 2.0]   # paper order; link order
    assert th["nominal_acceleration"][0] == 1.0 and th["delta_weighted"][0] == 1.0

"""Constraint shapes and their one geometry (fjr_plant/constraint.py, geometry.py, and the
recorder's Geometry in fjr_control/rerun_log.py), against independent references.

References, none of which re-runs the code under test:

* the circle's closed forms ``σ = s (r² − |x − c|²)/(2r)``, ``∂σ/∂x = −s (x − c)ᵀ/r``,
  its normal ``s (x − c)/|x − c|`` and its signed distance ``s (r − |x − c|)``;
* a plain-numpy forward kinematics ``x = Σ a_i (cos φ_i, sin φ_i)`` and its Jacobian
  ``∂x/∂q_j = Σ_{i≥j} a_i (−sin φ_i, cos φ_i)``;
* the recorder's former numpy Geometry (its kinematics, σ, line points and Newton),
  copied here, for "the line's drawing is unchanged";
* physics: with τ = 0 and g = 0 the energy is a constant of the exact motion.

Sign convention under test (constraint.py): σ ≥ 0 on the robot's side, F = (∂σ/∂x)ᵀ λ,
λ > 0 = the end effector presses on the surface.
"""

from __future__ import annotations

import math

import casadi as cs
import numpy as np
import pytest
from numpy.testing import assert_allclose

from fjr_plant.constraint import CircleConstraint, LineConstraint, Surface, make_constraint
from fjr_plant.geometry import ArmGeometry
from fjr_plant.model import FlexibleJointRobot
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant

SIDES = {"inside": 1.0, "outside": -1.0}

# --------------------------------------------------------------------------- references


def fk(q, a):
    """Plain-numpy end effector and its Jacobian (2×n) for cumulative angles."""
    q, a = np.asarray(q, float), np.asarray(a, float)
    phi = np.cumsum(q)
    x = np.array([(a * np.cos(phi)).sum(), (a * np.sin(phi)).sum()])
    J = np.array([[-(a[j:] * np.sin(phi[j:])).sum() for j in range(q.size)],
                  [(a[j:] * np.cos(phi[j:])).sum() for j in range(q.size)]])
    return x, J


def tips(q, a):
    phi = np.cumsum(np.asarray(q, float))
    a = np.asarray(a, float)
    return np.vstack([[0.0, 0.0], np.stack([np.cumsum(a * np.cos(phi)), np.cumsum(a * np.sin(phi))], axis=1)])


def circle_sigma(x, c):
    cx, cy, r, s = c
    return s * (r * r - (x[0] - cx) ** 2 - (x[1] - cy) ** 2) / (2 * r)


def circle_grad(x, c):
    cx, cy, r, s = c
    return -s * np.array([x[0] - cx, x[1] - cy]) / r


def circle_normal(x, c):
    """Unit normal into the surface: outward for inside, inward for outside."""
    d = np.asarray(x, float)[:2] - c[:2]
    return c[3] * d / np.linalg.norm(d)


class OldGeometry:
    """The recorder's Geometry before the drawing was derived from the constraint (numpy kinematics, line
    only), verbatim."""

    def __init__(self, link_lengths, normal_angle, offset, dependent):
        self.a = np.asarray(link_lengths, float)
        self.n = self.a.size
        self.normal_angle, self.offset, self.dependent = normal_angle, offset, dependent
        self.normal = np.array([math.cos(normal_angle), math.sin(normal_angle)])
        self.reach = float(self.a.sum())

    def points(self, q):
        phi = np.cumsum(np.asarray(q, float)[: self.n])
        out = np.zeros((self.n + 1, 2))
        out[1:, 0] = np.cumsum(self.a * np.cos(phi))
        out[1:, 1] = np.cumsum(self.a * np.sin(phi))
        return out

    def sigma(self, q):
        return float(self.offset - self.normal @ self.points(q)[-1])

    def surface_points(self):
        n = self.normal
        t = np.array([-n[1], n[0]])
        half = 2.0 * self.reach + abs(self.offset)
        p0 = self.offset * n
        return np.stack([p0 - half * t, p0 + half * t])

    def reference_configuration(self, q2d, q_guess, tol=1e-10, iters=30):
        q = np.array(q_guess, float)[: self.n].copy()
        ind = [i for i in range(self.n) if i not in self.dependent]
        q[ind] = np.asarray(q2d, float)
        j = self.dependent[0]
        for _ in range(iters):
            sig = self.sigma(q)
            if abs(sig) < tol:
                return q
            phi = np.cumsum(q)
            dx = np.array([-(self.a[j:] * np.sin(phi[j:])).sum(), (self.a[j:] * np.cos(phi[j:])).sum()])
            q[j] -= sig / -float(self.normal @ dx)
        return q if abs(self.sigma(q)) < 1e-8 else None


# --------------------------------------------------------------------------- plants

TWO_LINK = {"gravity": 0.0, "initial.joint_positions": [0.5, -2.0], "initial.independent_velocities": [1.5],
            "initial.rotor": "explicit", "initial.rotor_positions": [0.8, -1.2],
            "initial.rotor_velocities": [0.5, -1.0]}
THREE_LINK = {
    "joint_names": ["j1", "j2", "j3"], "rotor_joint_names": ["r1", "r2", "r3"],
    "link_lengths": [0.8, 0.7, 0.6], "link_masses": [1.0, 0.8, 0.5],
    "joint_stiffness": [30.0, 20.0, 15.0], "rotor_inertia": [0.4, 0.3, 0.2], "gravity": 0.0,
    "constraint.dependent_joints": [2],
    "initial.joint_positions": [0.3, 0.5, 0.8], "initial.independent_velocities": [0.8, -0.5],
    "initial.rotor": "explicit", "initial.rotor_positions": [0.4, 0.4, 0.9],
    "initial.rotor_velocities": [0.0, 0.3, -0.2],
    "disturbance.offset": [0.0] * 3, "disturbance.amplitude": [0.0] * 3,
    "disturbance.frequency_hz": [0.0] * 3, "disturbance.phase": [0.0] * 3,
}
# Circles well inside each arm's workspace (no stretched or folded arm on the rim).
CIRCLES = {
    (2, "inside"): {**TWO_LINK, "constraint.center": [0.3, 0.2], "constraint.radius": 1.0},
    (2, "outside"): {**TWO_LINK, "constraint.center": [1.5, 0.3], "constraint.radius": 0.5},
    (3, "inside"): {**THREE_LINK, "constraint.center": [0.2, 0.3], "constraint.radius": 0.9},
    (3, "outside"): {**THREE_LINK, "constraint.center": [0.92, 1.18], "constraint.radius": 0.35},
}
CASES = sorted(CIRCLES)


def circle_values(n, side, **extra):
    return PLANT_SCHEMA.validate({**CIRCLES[(n, side)], "constraint.kind": "circle", "constraint.side": side,
                                  **extra})


def circle_params(v):
    return np.array([*v["constraint.center"], v["constraint.radius"], SIDES[v["constraint.side"]]])


# --------------------------------------------------------------------------- σ and ∂σ/∂x


@pytest.mark.parametrize("side", ["inside", "outside"])
def test_circle_sigma_and_gradient_closed_forms(side):
    """σ, ∂σ/∂x, the normal against the closed forms at random points; on the rim
    |∂σ/∂x| = 1 (λ in N) and σ agrees with the signed distance to second order."""
    rng = np.random.default_rng(8)
    con = CircleConstraint()
    surf = Surface(con)
    x_sym = cs.SX.sym("x", 2)
    for _ in range(20):
        c = np.array([*rng.uniform(-1.5, 1.5, 2), rng.uniform(0.2, 2.0), SIDES[side]])
        x = rng.uniform(-3.0, 3.0, 2)
        sig_sym = con.sigma(x_sym, cs.DM(c))
        assert float(cs.Function("s", [x_sym], [sig_sym])(x)) == pytest.approx(circle_sigma(x, c), abs=1e-13)
        G = np.array(cs.Function("g", [x_sym], [cs.jacobian(sig_sym, x_sym)])(x)).ravel()
        assert_allclose(G, circle_grad(x, c), atol=1e-13)
        assert_allclose(surf.sigma(x, c), [circle_sigma(x, c)], atol=1e-13)
        assert_allclose(surf.gradient(x, c), [circle_grad(x, c)], atol=1e-13)
        # on the rim
        u = rng.normal(size=2)
        u /= np.linalg.norm(u)
        xr = c[:2] + c[2] * u
        assert abs(surf.sigma(xr, c)[0]) < 1e-14
        assert np.linalg.norm(surf.gradient(xr, c)) == pytest.approx(1.0, abs=1e-14)
        assert_allclose(surf.normal(xr, c), circle_normal(xr, c), atol=1e-14)
        # robot's side: σ > 0 at a quarter radius toward it, < 0 across the rim
        toward_robot = -circle_normal(xr, c)
        assert surf.sigma(xr + 0.25 * c[2] * toward_robot, c)[0] > 0
        assert surf.sigma(xr - 0.25 * c[2] * toward_robot, c)[0] < 0
        # |σ − signed distance| ≤ d²/(2r)
        dist = c[3] * (c[2] - np.linalg.norm(x - c[:2]))
        assert abs(surf.sigma(x, c)[0] - dist) <= dist ** 2 / (2 * c[2]) + 1e-12
    assert make_constraint("circle").param_names == ("center_x", "center_y", "radius", "side")


@pytest.mark.parametrize("n, side", CASES)
def test_model_sigma_and_A_on_a_circle(n, side):
    """The model's σ(q) and A = ∂σ/∂q against the circle's closed form through the numpy
    forward kinematics and its Jacobian (A = ∂σ/∂x · ∂x/∂q)."""
    v = circle_values(n, side)
    a = np.asarray(v["link_lengths"])
    c = circle_params(v)
    robot = FlexibleJointRobot(n, CircleConstraint())
    p = robot.layout.pack(a, 0.0, np.ones(n), np.ones(n), np.ones(n), c)
    rng = np.random.default_rng(n)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, n)
        x, J = fk(q, a)
        assert float(robot.sigma(q, p)) == pytest.approx(circle_sigma(x, c), abs=1e-13)
        assert_allclose(np.array(robot.A(q, p)).ravel(), circle_grad(x, c) @ J, atol=1e-13)


def test_schema_packs_the_parameters_of_each_kind():
    """Line defaults and packing unchanged; circle (c_x, c_y, r, ±1)."""
    line = PLANT_SCHEMA.validate({})
    assert (line["constraint.kind"], line["constraint.normal_angle"], line["constraint.offset"]) == ("line", 0.0, 1.0)
    pl = build_plant(PLANT_SCHEMA.validate({"initial.joint_positions": [0.5, -2.0]}))
    assert_allclose(pl.sim.p[pl.robot.layout.constraint], [0.0, 1.0], rtol=0, atol=0)
    for side, s in SIDES.items():
        pl = build_plant(circle_values(2, side))
        assert pl.robot.constraint.kind == "circle"
        given = CIRCLES[(2, side)]
        assert_allclose(pl.sim.p[pl.robot.layout.constraint],
                        [*given["constraint.center"], given["constraint.radius"], s], rtol=0, atol=0)
    # the circle's defaults: the disc of radius 1 about (2, 0), robot outside, touching x = 1
    pl = build_plant(PLANT_SCHEMA.validate({"constraint.kind": "circle"}))
    assert_allclose(pl.sim.p[pl.robot.layout.constraint], [2.0, 0.0, 1.0, -1.0], rtol=0, atol=0)
    assert abs(np.linalg.norm(pl.sim.outputs().x_ee - [2.0, 0.0]) - 1.0) < 1e-12
    with pytest.raises(ValueError, match="side"):
        CircleConstraint.params([0.0, 0.0], 1.0, "above")
    with pytest.raises(ValueError, match="radius"):
        CircleConstraint.params([0.0, 0.0], 0.0, "inside")


# --------------------------------------------------------------------------- dynamics


@pytest.mark.parametrize("n, side", CASES)
def test_free_motion_on_a_circle_conserves_energy(n, side):
    """τ = 0, g = 0, no disturbance, 2 s at 1 ms: energy constant to 1e-9 (relative), the end
    effector on the circle |x − c| = r (closed form) and σ at round-off, while it moves."""
    pl = build_plant(circle_values(n, side))
    sim = pl.sim
    c = circle_params(pl.values)
    out = sim.outputs()
    E0 = out.energy
    dE = sig = rim = qd = 0.0
    angles = []
    zero = np.zeros(n)
    for _ in range(2000):
        sim.step(zero)
        out = sim.outputs()
        dE = max(dE, abs(out.energy - E0))
        sig = max(sig, float(np.abs(out.sigma).max()))
        rim = max(rim, abs(np.linalg.norm(out.x_ee - c[:2]) - c[2]))
        qd = max(qd, float(np.abs(out.qd).max()))
        angles.append(math.atan2(out.x_ee[1] - c[1], out.x_ee[0] - c[0]))
        assert_allclose(fk(out.q, pl.values["link_lengths"])[0], out.x_ee, atol=1e-13)
    print(f"\n[{n}-link circle {side}, g=0, 2 s] max rel energy drift {dE / abs(E0):.2e}, "
          f"max |sigma| {sig:.2e}, max ||x-c|-r| {rim:.2e}")
    assert dE / abs(E0) < 1e-9
    assert sig <= 1e-12
    assert rim <= 1e-12
    assert qd > 0.5, "the arm must actually move"
    assert np.ptp(np.unwrap(angles)) > 1.0, "the end effector must slide along the rim"


@pytest.mark.parametrize("kind", ["line", "circle-inside", "circle-outside"])
def test_lambda_from_force_is_the_simulators_lambda(kind):
    """λ recovered from the measured surface force at the measured end effector
    (Surface.lambda_from_force) is the simulator's multiplier, along a driven, disturbed
    motion; the force is −λ n with n the closed-form normal (pressing ⇔ λ > 0)."""
    dist = {"disturbance.offset": [0.3, -0.2], "disturbance.amplitude": [0.5, 0.4],
            "disturbance.frequency_hz": [1.5, 0.7], "disturbance.phase": [0.1, 0.4]}
    if kind == "line":
        v = PLANT_SCHEMA.validate({**TWO_LINK, **dist, "constraint.normal_angle": 0.35, "constraint.offset": 1.3})
        c = np.array([0.35, 1.3])
        normal = LineConstraint.normal(c)
    else:
        v = circle_values(2, kind.split("-")[1], **dist)
        c = circle_params(v)
    pl = build_plant(v)
    surf = Surface(pl.robot.constraint)
    lams = []
    for k in range(300):
        pl.sim.step(np.array([2.0 * math.sin(0.01 * k), -1.0]))
        out = pl.sim.outputs()
        lam = surf.lambda_from_force(out.x_ee, out.force, c)
        assert_allclose(lam, out.lam, rtol=1e-12, atol=1e-12)
        n_ref = normal if kind == "line" else circle_normal(out.x_ee, c)
        assert_allclose(out.force, -out.lam[0] * n_ref, atol=1e-12 * max(1.0, abs(out.lam[0])))
        if kind == "line":
            assert LineConstraint.lambda_from_force(out.force, c) == pytest.approx(out.lam[0], rel=1e-12, abs=1e-12)
        lams.append(out.lam[0])
    assert np.ptp(lams) > 1.0, "λ must vary along the run"


@pytest.mark.parametrize("side", ["inside", "outside"])
def test_static_start_presses_on_the_rim(side):
    """initial.contact_force [5] with static rotors on a circle: λ = 5, the force is −5 n
    (the surface pushes the end effector back to the robot's side)."""
    pl = build_plant(circle_values(2, side, **{"initial.rotor": "static", "initial.contact_force": [5.0],
                                               "initial.independent_velocities": [0.0], "gravity": 9.8}))
    out = pl.sim.outputs()
    c = circle_params(pl.values)
    assert_allclose(out.lam, [5.0], rtol=1e-12)
    assert_allclose(out.force, -5.0 * circle_normal(out.x_ee, c), atol=1e-12)
    assert_allclose(Surface(CircleConstraint()).lambda_from_force(out.x_ee, out.force, c), [5.0], rtol=1e-12)


# --------------------------------------------------------------------------- kinematics


@pytest.mark.parametrize("n, side", CASES + [(2, "line"), (3, "line")])
def test_reference_configuration_on_the_surface(n, side):
    """ArmGeometry (the model's expressions) and the recorder's Geometry: forward
    kinematics equals numpy's; the reference configuration has the independent joints
    exactly as given and the end effector on the surface (closed-form σ < 1e-10)."""
    from fjr_control.rerun_log import Geometry

    if side == "line":
        v = PLANT_SCHEMA.validate({**(TWO_LINK if n == 2 else THREE_LINK),
                                   "constraint.normal_angle": 0.3, "constraint.offset": 1.2})
        c = np.array([0.3, 1.2])
        con = LineConstraint()

        def sig_ref(x):
            return c[1] - np.cos(c[0]) * x[0] - np.sin(c[0]) * x[1]
    else:
        v = circle_values(n, side)
        c = circle_params(v)
        con = CircleConstraint()

        def sig_ref(x):
            return circle_sigma(x, c)
    a = np.asarray(v["link_lengths"])
    dep = v["constraint.dependent_joints"]
    ind = [i for i in range(n) if i not in dep]
    arm = ArmGeometry.from_lengths(con, a, c)
    geo = Geometry(joint_names=v["joint_names"], rotor_names=v["rotor_joint_names"], link_lengths=a,
                   dependent_joints=dep, constraint_kind=con.kind, constraint_params=c)
    q0 = np.asarray(build_plant(v).sim.x[:n])           # on the surface, from the plant
    rng = np.random.default_rng(3 * n)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, n)
        assert_allclose(arm.points(q), tips(q, a), atol=1e-14)
        assert_allclose(geo.points(q), tips(q, a), atol=1e-14)
        assert geo.sigma(q) == pytest.approx(sig_ref(fk(q, a)[0]), abs=1e-13)
        q2 = q0[ind] + rng.uniform(-0.05, 0.05, n - 1)
        for qr in (arm.reference_configuration(q2, q0, dep), geo.reference_configuration(q2, q0)):
            assert qr is not None
            assert np.array_equal(qr[ind], q2)
            assert abs(sig_ref(fk(qr, a)[0])) < 1e-10
    # unreachable: the independent joints put the surface out of reach → None
    if side == "inside":
        far = Geometry(link_lengths=(1.0, 1.0), constraint_kind="circle", constraint_params=(5.0, 5.0, 0.5, 1.0))
        assert far.reference_configuration([0.3], [0.3, -1.0]) is None


def test_line_geometry_is_unchanged():
    """The recorder's Geometry for the line equals its former numpy implementation to
    round-off: points, σ, the drawn line, the normal and the reference configuration."""
    from fjr_control.rerun_log import Geometry

    rng = np.random.default_rng(11)
    for a, theta, d, dep in [((1.0, 1.0), 0.0, 1.0, (1,)), ((0.8, 0.7, 0.6), 0.3, 1.2, (2,)),
                             ((1.1, 0.9), -2.0, 0.4, (0,))]:
        n = len(a)
        new = Geometry(joint_names=[f"j{i}" for i in range(n)], rotor_names=[f"r{i}" for i in range(n)],
                       link_lengths=a, normal_angle=theta, offset=d, dependent_joints=dep)
        old = OldGeometry(a, theta, d, list(dep))
        assert new.constraint_params == (theta, d) and new.constraint_kind == "line"
        assert_allclose(new.surface_points(), old.surface_points(), rtol=0, atol=1e-15)
        assert_allclose(new.normal, old.normal, rtol=0, atol=0)
        ind = [i for i in range(n) if i not in dep]
        solved = 0
        for _ in range(40):
            q = rng.uniform(-np.pi, np.pi, n)
            assert_allclose(new.points(q), old.points(q), rtol=0, atol=1e-15)
            assert new.sigma(q) == pytest.approx(old.sigma(q), abs=1e-15)
            ro, rn = old.reference_configuration(q[ind], q), new.reference_configuration(q[ind], q)
            assert (ro is None) == (rn is None)
            if ro is not None:
                solved += 1
                assert_allclose(rn, ro, atol=1e-9)
                assert np.array_equal(rn[ind], q[ind])
        assert solved >= 5
    # constraint_params given for a line sets the old keywords too
    g = Geometry(constraint_kind="line", constraint_params=(0.3, 1.2))
    assert (g.normal_angle, g.offset) == (0.3, 1.2)
    assert g == Geometry(normal_angle=0.3, offset=1.2)


# --------------------------------------------------------------------------- drawing


@pytest.mark.parametrize("side", ["inside", "outside"])
def test_generic_trace_agrees_with_the_circles_exact_points(side):
    """Surface.trace (σ alone: seeds projected by Gauss–Newton, then continuation) draws
    the circle: every point on the rim, the strip closed, as long as the rim, and within
    one step of every exact point (and the exact points of every traced one)."""
    c = np.array([0.4, -0.3, 0.9, SIDES[side]])
    surf = Surface(CircleConstraint())
    h = 0.02
    traced = surf.trace(c, half_length=2.0, step=h)
    exact = CircleConstraint.surface_points(c, count=512)
    assert_allclose(surf.surface_points(c, count=512), exact, rtol=0, atol=0)      # exact points are used
    assert_allclose(np.linalg.norm(traced - c[:2], axis=1), c[2], atol=1e-12)
    assert np.array_equal(traced[0], traced[-1]), "a closed curve ends where it starts"
    length = np.linalg.norm(np.diff(traced, axis=0), axis=1).sum()
    assert length == pytest.approx(2 * math.pi * c[2], rel=1e-3)
    dists = np.linalg.norm(traced[:, None, :] - exact[None, :, :], axis=2)
    assert dists.min(axis=0).max() < h            # every exact point near a traced one
    assert dists.min(axis=1).max() < 2 * math.pi * c[2] / 512
    # a rim that leaves the square: an open arc, ending on the square's edge
    arc = surf.trace(c, half_length=1.0, step=h)
    assert_allclose(np.linalg.norm(arc - c[:2], axis=1), c[2], atol=1e-12)
    assert np.linalg.norm(arc[0] - arc[-1]) > 0.5
    for end in (arc[0], arc[-1]):
        assert 1.0 < np.max(np.abs(end)) < 1.0 + h
    assert np.all(np.max(np.abs(arc[1:-1]), axis=1) <= 1.0)


def test_generic_trace_of_a_line_spans_the_view():
    """The fallback on the line: points on it, in order, from edge to edge of the square."""
    c = np.array([0.3, 1.2])
    surf = Surface(LineConstraint())
    pts = surf.trace(c, half_length=2.5, step=0.05)
    nrm = LineConstraint.normal(c)
    assert_allclose(pts @ nrm, c[1], atol=1e-14)
    t = np.array([-nrm[1], nrm[0]])
    s = pts @ t
    assert np.all(np.abs(np.diff(np.abs(np.diff(s)) - 0.05)) < 1e-12)      # uniform steps …
    assert np.all(np.sign(np.diff(s)) == np.sign(s[-1] - s[0]))           # … one way
    for end in (pts[0], pts[-1]):
        assert 2.5 < np.max(np.abs(end)) < 2.5 + 0.05
    exact = LineConstraint.surface_points(c)
    assert_allclose(exact @ nrm, c[1], atol=1e-14)


def test_recorder_draws_the_circle_with_the_arm(tmp_path):
    """Geometry for a circle (also from a run's meta): the recorder's static surface is the
    rim, the reference point on it and the desired force −λd n at it."""
    import rerun as rr
    from rerun.chunk import RrdReader

    from fjr_control.rerun_log import Geometry, RunLogger

    c = (0.3, 0.2, 1.0, 1.0)
    geo = Geometry(constraint_kind="circle", constraint_params=c)
    meta = {"constraint.kind": "circle", "constraint.center": [0.3, 0.2], "constraint.radius": 1.0,
            "constraint.side": "inside"}
    assert Geometry.from_description(meta) == geo
    with pytest.raises(ValueError, match="constraint.radius"):
        Geometry.from_description({"constraint.kind": "circle", "constraint.center": [0.0, 0.0]})
    with pytest.raises(ValueError, match="constraint_params"):
        Geometry(constraint_kind="circle")
    with pytest.raises(ValueError, match="normal_at"):
        geo.normal  # noqa: B018 - reading the property is what raises
    assert geo.surface_label == "|x − c| = r"

    path = tmp_path / "circle.rrd"
    rec = rr.RecordingStream("fjr_test_circle")
    rec.set_sinks(rr.FileSink(str(path)))
    log = RunLogger(rec, geo, force_arrow_scale=0.05)
    q = np.array([0.5, -1.9])
    log.arm(1_000_000, q, q, [1.0, 0.0], [0.6], [5.0])
    log.flush()
    rec.flush()
    rec.disconnect()
    got = {}
    for ch in RrdReader(str(path)).stream():
        b = ch.to_record_batch()
        for name in ("LineStrips2D:strips", "Points2D:positions", "Arrows2D:origins", "Arrows2D:vectors"):
            if name in b.schema.names:
                got[(ch.entity_path, name)] = np.array(b.column(name).to_pylist()[0], float)
    rim = got[("/arm/surface", "LineStrips2D:strips")][0]
    assert len(rim) > 100
    assert_allclose(np.linalg.norm(rim - c[:2], axis=1), c[2], atol=1e-6)       # stored as float32
    ref = got[("/arm/reference", "Points2D:positions")][0]
    assert abs(np.linalg.norm(ref - c[:2]) - c[2]) < 1e-6
    assert_allclose(got[("/arm/desired_force", "Arrows2D:origins")][0], ref, atol=0)
    assert_allclose(got[("/arm/desired_force", "Arrows2D:vectors")][0], -0.05 * 5.0 * circle_normal(ref, c),
                    atol=1e-6)
    links = got[("/arm/links", "LineStrips2D:strips")][0]
    assert_allclose(links, tips(q, [1.0, 1.0]), atol=1e-6)

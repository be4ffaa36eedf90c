"""The URDF path (fjr_plant/urdf.py) against Pinocchio, an independent rigid-body library.

* :func:`planar_arm_urdf`: Pinocchio's M (CRBA), C (``computeCoriolisMatrix``), C q̇
  (RNEA at q̈ = 0 minus G) and G on the generated URDF equal our symbolic M, C, G
  (fjr_plant/model.py) to round-off, for n = 2, 3, 4 and random seeded parameters and
  states; its link-tip frames equal our tips; ``upright=True`` with Pinocchio's
  default gravity direction (−z) gives the same G.
* :func:`read_planar_arm`: reads the generated URDFs back exactly, reads a URDF written
  the way users write them (tilted plane in a z-up world, joints about ±y, bent at
  q = 0, masses in fixed child links, mixed revolute/continuous) into a model whose M,
  C, G equal Pinocchio's on that URDF through the reported joint map, and refuses
  every robot outside our model with a message naming the failed check.

Tolerances: atol = 1e-12 × the quantity's scale (Σm (Σa)² for M, that × |q̇| for C q̇,
g Σm Σa for G), i.e. a few hundred ulps of the largest entry.
"""

from __future__ import annotations

import functools
import math

import casadi as cs
import numpy as np
import pytest
from numpy.testing import assert_allclose

pin = pytest.importorskip("pinocchio")

from fjr_plant.constraint import LineConstraint
from fjr_plant.model import FlexibleJointRobot
from fjr_plant.urdf import PlanarArmSpec, UnsupportedURDF, planar_arm_urdf, read_planar_arm

RTOL_ROUNDOFF = 1e-12


# --------------------------------------------------------------------------- helpers
@functools.lru_cache(maxsize=None)
def robot(n: int) -> FlexibleJointRobot:
    return FlexibleJointRobot(n, LineConstraint())


def ev(x) -> np.ndarray:
    """CasADi DM → numpy; column vectors become 1-D."""
    a = np.array(cs.DM(x), dtype=float)
    return a.ravel() if a.ndim == 2 and a.shape[1] == 1 else a


def ours(n, a, m, g, q, qd):
    """(M, C, G, tips 2×n) of our symbolic model."""
    rob = robot(n)
    p = rob.layout.pack(a, g, m, np.ones(n), np.ones(n), [0.0, 1.0])
    return ev(rob.M(q, p)), ev(rob.C(q, qd, p)), ev(rob.G(q, p)), ev(rob.tips(q, p))


def pin_model(urdf: str, gravity):
    model = pin.buildModelFromXML(urdf)
    model.gravity.linear = np.asarray(gravity, dtype=float)
    return model


def pin_config(model, angles):
    """Pinocchio's q for joint angles (continuous joints store (cos, sin))."""
    return pin.integrate(model, pin.neutral(model), np.asarray(angles, dtype=float))


def pin_dynamics(model, angles, qd):
    """(M, C, C q̇, G) from Pinocchio at the given joint angles and velocities."""
    data = model.createData()
    q = pin_config(model, angles)
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T          # CRBA guarantees the upper triangle
    C = pin.computeCoriolisMatrix(model, data, q, qd).copy()
    G = pin.computeGeneralizedGravity(model, data, q).copy()
    Cqd = pin.rnea(model, data, q, qd, np.zeros(model.nv)) - G
    return M, C, Cqd, G


def random_arm(rng, n):
    return rng.uniform(0.3, 1.5, n), rng.uniform(0.2, 3.0, n), rng.uniform(1.0, 15.0)


def scales(a, m, g, qd):
    s_M = m.sum() * a.sum() ** 2
    return s_M, s_M * max(1.0, float(np.abs(qd).max())), g * m.sum() * a.sum()


# --------------------------------------------------------------------------- generated URDF vs our model
@pytest.mark.parametrize("n", [2, 3, 4])
def test_pinocchio_on_generated_urdf_equals_model(n):
    """M, C, C q̇ and G from Pinocchio on planar_arm_urdf equal ours to round-off."""
    rng = np.random.default_rng(800 + n)
    for _ in range(4):
        a, m, g = random_arm(rng, n)
        model = pin_model(planar_arm_urdf(a, m), (0.0, -g, 0.0))
        assert model.nv == n
        s_M, s_C, s_G = scales(a, m, g, np.full(n, 3.0))
        for _ in range(5):
            q, qd = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3.0, 3.0, n)
            M, C, G, _ = ours(n, a, m, g, q, qd)
            Mp, Cp, Cqdp, Gp = pin_dynamics(model, q, qd)
            assert_allclose(Mp, M, rtol=0, atol=RTOL_ROUNDOFF * s_M)
            assert_allclose(Cp, C, rtol=0, atol=RTOL_ROUNDOFF * s_C)
            assert_allclose(Cqdp, C @ qd, rtol=0, atol=RTOL_ROUNDOFF * s_C)
            assert_allclose(Gp, G, rtol=0, atol=RTOL_ROUNDOFF * s_G)
            assert np.abs(G).max() > 1e-3 * s_G      # the comparison is not of zeros


@pytest.mark.parametrize("n", [2, 3, 4])
def test_generated_urdf_frames_are_our_tips(n):
    """Link-tip and ee_link frames of the URDF (Pinocchio FK) are our tips, in the x-y plane."""
    rng = np.random.default_rng(810 + n)
    a, m, g = random_arm(rng, n)
    names = [f"j{i}" for i in range(n)]
    model = pin_model(planar_arm_urdf(a, m, names), (0.0, -g, 0.0))
    assert list(model.names[1:]) == names
    data = model.createData()
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, n)
        pin.framesForwardKinematics(model, data, pin_config(model, q))
        tips = ours(n, a, m, g, q, np.zeros(n))[3]
        joints = np.array([data.oMi[i].translation for i in range(1, n + 1)])
        assert_allclose(joints[0], 0.0, atol=1e-15)
        assert_allclose(joints[1:, :2], tips[:, :-1].T, rtol=0, atol=1e-13)
        ee = data.oMf[model.getFrameId("ee_link")].translation
        assert_allclose(ee[:2], tips[:, -1], rtol=0, atol=1e-13)
        assert_allclose([joints[:, 2].max(), ee[2]], 0.0, atol=1e-15)


@pytest.mark.parametrize("n", [2, 3])
def test_upright_urdf_with_default_gravity_direction(n):
    """upright=True: base y is world z, so Pinocchio's default (0, 0, −g) is our −y."""
    rng = np.random.default_rng(820 + n)
    a, m, g = random_arm(rng, n)
    model = pin_model(planar_arm_urdf(a, m, upright=True), (0.0, 0.0, -g))
    data = model.createData()
    for _ in range(3):
        q, qd = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3.0, 3.0, n)
        M, C, G, tips = ours(n, a, m, g, q, qd)
        Mp, Cp, _, Gp = pin_dynamics(model, q, qd)
        s_M, s_C, s_G = scales(a, m, g, qd)
        assert_allclose(Mp, M, rtol=0, atol=RTOL_ROUNDOFF * s_M)
        assert_allclose(Gp, G, rtol=0, atol=RTOL_ROUNDOFF * s_G)
        pin.framesForwardKinematics(model, data, pin_config(model, q))
        ee = data.oMf[model.getFrameId("ee_link")].translation
        assert_allclose(ee, [tips[0, -1], 0.0, tips[1, -1]], rtol=0, atol=1e-13)


def test_planar_arm_urdf_refuses_bad_input():
    with pytest.raises(ValueError, match="positive"):
        planar_arm_urdf([1.0, -1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="as many masses"):
        planar_arm_urdf([1.0, 1.0], [1.0])
    with pytest.raises(ValueError, match="distinct joint names"):
        planar_arm_urdf([1.0, 1.0], [1.0, 1.0], names=["a", "a"])


# --------------------------------------------------------------------------- reading URDFs
@pytest.mark.parametrize("n", [2, 3, 4])
def test_read_back_generated_urdf(n):
    """read_planar_arm ∘ planar_arm_urdf is the identity (lengths, masses, g, frame)."""
    rng = np.random.default_rng(830 + n)
    a, m, g = random_arm(rng, n)
    names = tuple(f"q{i}" for i in range(n))
    spec = read_planar_arm(planar_arm_urdf(a, m, names), gravity=(0.0, -g, 0.0))
    assert spec.joint_names == names
    assert_allclose(spec.lengths, a, rtol=1e-15)
    assert_allclose(spec.masses, m, rtol=1e-15)
    assert spec.g == pytest.approx(g, rel=1e-15)
    assert_allclose(spec.joint_sign, 1.0)
    assert_allclose(spec.joint_offset, 0.0, atol=1e-15)
    assert_allclose(spec.rotation, np.eye(3), atol=1e-15)

    up = read_planar_arm(planar_arm_urdf(a, m, names, upright=True), gravity=(0.0, 0.0, -g))
    assert_allclose(up.lengths, a, rtol=1e-15)
    assert up.g == pytest.approx(g, rel=1e-15)
    assert_allclose(up.joint_offset, 0.0, atol=1e-15)
    assert_allclose(up.rotation, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)


def chain_urdf(joints, mount_rpy=(0.0, 0.0, 0.0), mount_xyz=(0.0, 0.0, 0.0)):
    """A URDF as users write it: world → fixed mount → base → one joint per entry.

    Each entry is a dict with ``type``, ``xyz``, ``rpy`` (joint origin in the parent
    link), ``axis``, and the link's mass given either as ``mass``/``com``/``inertia``
    (its own ``<inertial>``) or as ``tip_mass``/``tip_xyz`` (a fixed child link carrying
    a point mass, merged into the body by Pinocchio).
    """
    f = lambda v: " ".join(repr(float(x)) for x in v)
    out = ['<robot name="user_arm">', '<link name="world"/>', '<link name="base"/>',
           '<joint name="mount" type="fixed"><parent link="world"/><child link="base"/>'
           f'<origin xyz="{f(mount_xyz)}" rpy="{f(mount_rpy)}"/></joint>']
    parent = "base"
    for i, j in enumerate(joints):
        link = j.get("link", f"link{i}")
        limit = '<limit lower="-3.14" upper="3.14" effort="10" velocity="10"/>' \
            if j["type"] in ("revolute", "prismatic") else ""
        out.append(f'<joint name="j{i}" type="{j["type"]}"><parent link="{j.get("parent", parent)}"/>'
                   f'<child link="{link}"/><origin xyz="{f(j["xyz"])}" rpy="{f(j.get("rpy", (0, 0, 0)))}"/>'
                   f'<axis xyz="{f(j["axis"])}"/>{limit}</joint>')
        body = ['<visual><geometry><mesh filename="package://nowhere/arm.stl"/></geometry></visual>']
        if "mass" in j:
            I = np.asarray(j.get("inertia", np.zeros((3, 3))))
            tensor = " ".join(f'i{k}="{float(I[r, c])!r}"' for k, (r, c) in
                              zip(("xx", "xy", "xz", "yy", "yz", "zz"),
                                  ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))))
            body.append(f'<inertial><origin xyz="{f(j["com"])}"/><mass value="{float(j["mass"])!r}"/>'
                        f'<inertia {tensor}/></inertial>')
        out.append(f'<link name="{link}">{"".join(body)}</link>')
        if "tip_mass" in j:
            out.append(f'<joint name="{link}_mass_joint" type="fixed"><parent link="{link}"/>'
                       f'<child link="{link}_mass"/><origin xyz="{f(j["tip_xyz"])}"/></joint>'
                       f'<link name="{link}_mass"><inertial><mass value="{float(j["tip_mass"])!r}"/>'
                       '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>')
        parent = link
    out.append("</robot>")
    return "\n".join(out)


def user_style_arm(rng, n):
    """A random planar point-mass arm in a z-up world, written in user style.

    Returns (urdf, lengths, masses, in-plane unit normal).
    """
    a, m, _ = random_arm(rng, n)
    joints = []
    for i in range(n):
        sign = rng.choice([-1.0, 1.0])
        j = dict(type="continuous" if i % 2 else "revolute", axis=(0.0, sign, 0.0),
                 xyz=(0.0 if i == 0 else a[i - 1], 0.0, 0.0),
                 rpy=(0.0, rng.uniform(-1.0, 1.0), 0.0))          # bent at q = 0
        if i % 2:
            j.update(tip_mass=m[i], tip_xyz=(a[i], 0.0, 0.0))
        else:
            # own inertial; ixx (about the link) is not about the joint axis y: allowed
            I = np.diag([0.3 * m[i] * a[i] ** 2, 0.0, 0.0])
            j.update(mass=m[i], com=(a[i], 0.0, 0.0), inertia=I)
        joints.append(j)
    if n > 1:   # a little base-side offset of joint 1 inside the plane
        joints[0]["xyz"] = (0.1, 0.0, 0.2)
    mount_rpy = rng.uniform(-0.4, 0.4, 3)
    urdf = chain_urdf(joints, mount_rpy=mount_rpy, mount_xyz=rng.uniform(-1, 1, 3))
    normal = pin.rpy.rpyToMatrix(*mount_rpy) @ np.array([0.0, 1.0, 0.0])
    return urdf, a, m, normal


@pytest.mark.parametrize("n", [2, 3, 4])
def test_read_user_style_urdf_matches_pinocchio(n):
    """A user-style URDF read by read_planar_arm gives our model with Pinocchio's M, C, G.

    Through the reported map q = s ⊙ q_u + δ (so q̇ = s ⊙ q̇_u, τ = s ⊙ τ_u):
    M = S M_u S, C = S C_u S, G = S G_u with S = diag(s), and the end effector mapped
    into our base frame is our x_ee.
    """
    rng = np.random.default_rng(840 + n)
    g_world = 9.81
    for _ in range(3):
        urdf, a, m, normal = user_style_arm(rng, n)
        spec = read_planar_arm(urdf, gravity=(0.0, 0.0, -g_world))
        assert isinstance(spec, PlanarArmSpec) and spec.n == n
        assert_allclose(spec.lengths, a, rtol=1e-13)
        assert_allclose(spec.masses, m, rtol=1e-13)
        assert spec.g == pytest.approx(g_world * math.sqrt(1 - normal[2] ** 2), rel=1e-12)
        assert_allclose(spec.rotation.T @ spec.rotation, np.eye(3), atol=1e-14)
        model = pin_model(urdf, (0.0, 0.0, -g_world))
        data = model.createData()
        S = np.diag(spec.joint_sign)
        for _ in range(4):
            qu, qdu = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3.0, 3.0, n)
            q, qd = spec.q_from_urdf(qu), spec.joint_sign * qdu
            assert_allclose(spec.q_to_urdf(q), qu, atol=1e-14)
            M, C, G, tips = ours(n, spec.lengths, spec.masses, spec.g, q, qd)
            Mu, Cu, _, Gu = pin_dynamics(model, qu, qdu)
            s_M, s_C, s_G = scales(a, m, g_world, qd)
            assert_allclose(S @ Mu @ S, M, rtol=0, atol=RTOL_ROUNDOFF * s_M)
            assert_allclose(S @ Cu @ S, C, rtol=0, atol=RTOL_ROUNDOFF * s_C)
            assert_allclose(S @ Gu, G, rtol=0, atol=RTOL_ROUNDOFF * s_G)
            pin.forwardKinematics(model, data, pin_config(model, qu))
            last = data.oMi[n]
            com_last = last.act(model.inertias[n].lever)     # the last point mass = our x_ee
            assert_allclose(spec.point_from_urdf(com_last), tips[:, -1], rtol=0, atol=1e-12)


def two_link(**change):
    """A valid two-link arm about z (a = 1, 0.8) in chain_urdf form, with entries changed."""
    joints = [dict(type="revolute", xyz=(0, 0, 0), axis=(0, 0, 1), mass=1.0, com=(1.0, 0, 0)),
              dict(type="continuous", xyz=(1.0, 0, 0), axis=(0, 0, 1), mass=1.5, com=(0.8, 0, 0))]
    for key, value in change.items():
        k, field = key.split("_", 1)
        joints[int(k[1:])][field] = value
    return joints


def test_read_two_link_reference():
    """The unchanged reference of the refusal cases below is accepted."""
    spec = read_planar_arm(chain_urdf(two_link()), gravity=(0, -9.8, 0))
    assert_allclose(spec.lengths, [1.0, 0.8], rtol=1e-15)
    assert_allclose(spec.masses, [1.0, 1.5], rtol=1e-15)
    assert spec.g == pytest.approx(9.8, rel=1e-15)


ROD = np.diag([0.0, 1.0, 1.0]) / 12.0          # uniform 1 kg, 1 m rod along x, about its centre


@pytest.mark.parametrize("joints, match", [
    (two_link(j1_type="prismatic"), "only revolute and continuous"),
    (two_link(j1_axis=(1, 0, 0)), r"90° off .* not planar"),
    (two_link(j1_axis=(0, 0.1, 1)), "not planar"),
    (two_link(j1_xyz=(1.0, 0.0, 0.3), j0_com=(1.0, 0.0, 0.3)), "joint 'j1' is 0.3 m out of the plane"),
    (two_link(j1_com=(0.8, 0.0, 0.2)), "centre of mass moved by 'j1' is 0.2 m out of the plane"),
    (two_link(j0_com=(0.5, 0, 0)), "point mass at each link tip"),
    (two_link(j1_com=(0.0, 0, 0)), "zero length"),
    (two_link(j1_inertia=ROD), "rotational inertia"),
    (two_link(j0_mass=0.0), "positive point mass"),
    (two_link(j1_parent="base"), "not a serial chain"),
    (two_link() * 5, "1 to 8"),
    ([], "0 moving joints"),
], ids=["prismatic", "crossed-axes", "tilted-axis", "joint-off-plane", "com-off-plane",
        "mid-link-mass", "zero-length", "distributed-inertia", "massless", "tree", "too-many",
        "no-joint"])
def test_read_refuses_robots_outside_our_model(joints, match):
    if len(joints) == 10:       # give the ten copies distinct link names
        joints = [dict(j, link=f"l{i}") for i, j in enumerate(joints)]
    with pytest.raises(UnsupportedURDF, match=match):
        read_planar_arm(chain_urdf(joints), gravity=(0, -9.8, 0))


def test_read_tolerance_admits_rounded_numbers_only_when_told():
    """rpy = 1.5708 (π/2 to 4 decimals, 3.7e-6 rad off) passes the default rtol, not 1e-9."""
    joints = two_link(j1_xyz=(1.0, 0, 0), j1_rpy=(1.5708, 0, 0), j1_axis=(0, 1, 0))
    spec = read_planar_arm(chain_urdf(joints), gravity=(0, -9.8, 0))
    assert_allclose(spec.lengths, [1.0, 0.8], rtol=1e-5)
    with pytest.raises(UnsupportedURDF, match="not planar"):
        read_planar_arm(chain_urdf(joints), gravity=(0, -9.8, 0), rtol=1e-9)


def test_read_horizontal_arm_has_no_gravity_and_x_along_link_1():
    """Gravity along the axes: g = 0, and our x axis is link 1 at q = 0."""
    spec = read_planar_arm(chain_urdf(two_link(j0_rpy=(0, 0, 0.7))), gravity=(0, 0, -9.81))
    assert spec.g == 0.0
    assert_allclose(spec.rotation[:, 0], [math.cos(0.7), math.sin(0.7), 0.0], atol=1e-15)
    assert_allclose(spec.joint_offset, 0.0, atol=1e-15)


def test_read_rejects_invalid_xml():
    with pytest.raises(UnsupportedURDF, match="not a valid URDF"):
        read_planar_arm("<robot name='x'><joint name='j' type='revolute'/></robot>")

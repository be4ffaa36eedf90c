"""The planar arm as URDF, and a user's URDF read back into our planar model.

:func:`planar_arm_urdf` writes exactly the arm of :mod:`fjr_plant.model` — n links of
lengths ``a_i``, joints about z (continuous: no limits), angles cumulative from the base
x axis, a point mass ``m_i`` with zero rotational inertia at each link tip — for
robot_state_publisher / RViz or a rigid-body library. URDF carries no gravity: set it in
the library along −y of the base link, or use ``upright=True`` (base y along world z).

:func:`read_planar_arm` parses a user's URDF with Pinocchio (imported only there) and
returns the ``a``, ``m``, ``g`` our model needs plus the map ``q = s ⊙ q_urdf + δ``
between its joint angles and ours (:class:`PlanarArmSpec`), or raises
:class:`UnsupportedURDF` naming the first property our model cannot represent: a
non-revolute joint, a branch, non-parallel axes, a link out of the plane, a mass not at
the next joint, or a rotational inertia about the axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

__all__ = ["planar_arm_urdf", "read_planar_arm", "PlanarArmSpec", "UnsupportedURDF"]

# Pinocchio joint models that are one revolute degree of freedom (the RUB* are URDF's
# "continuous" joints: q is stored as (cos, sin), but there is one velocity).
_REVOLUTE = {
    "JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned",
    "JointModelRUBX", "JointModelRUBY", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned",
}


def _num(x: float) -> str:
    """Shortest decimal that reads back as the same double (URDF is text)."""
    return repr(float(x))


def planar_arm_urdf(link_lengths, link_masses, names=None, *, robot_name: str = "fjr_arm",
                    base_link: str = "base", upright: bool = False) -> str:
    """URDF text of the planar arm of :class:`fjr_plant.model.PlanarArm`.

    Joint ``i`` (``continuous``, axis +z) sits at the tip of link ``i − 1`` (at the
    base origin for i = 1) with no rotation at q = 0, so the angle of link i from the
    base x axis is ``q_1 + … + q_i`` and z-rotation is counter-clockwise from x to y,
    as in the model. Link ``i`` carries its mass at ``(a_i, 0, 0)`` of its own frame,
    the origin of joint ``i + 1``, with a zero inertia tensor: a point mass, which
    Pinocchio accepts and which reproduces ``M = Σ m_i J_i^T J_i`` to round-off
    (simulators such as Gazebo that need a positive-definite tensor are not the target).
    A fixed joint ``ee_joint`` puts the frame ``ee_link`` at the last tip. Thin visual
    cylinders and tip spheres are for display only; they do not enter the dynamics.

    Parameters
    ----------
    link_lengths : array_like, shape (n,)
        Link lengths ``a_i`` (m), positive.
    link_masses : array_like, shape (n,)
        Tip point masses ``m_i`` (kg), positive.
    names : sequence of str, optional
        Joint names, base to tip (the plant's ``joint_names``, so that its
        ``joint_states`` drive robot_state_publisher directly). Default
        ``joint_1 … joint_n``. Link ``i`` is named ``<name_i>_link``.
    robot_name : str
        The ``<robot name>``.
    base_link : str
        Name of the fixed base link, our base frame (the plant's default ``frame_id`` is
        ``base``).
    upright : bool
        If true, add a root link ``world`` and a fixed joint rotating the base by +π/2
        about x, so the base y axis is world z: with the usual world gravity
        ``(0, 0, −g)`` (REP 103, Pinocchio's default direction) gravity is along −y of
        the base, as in our model, and RViz shows the arm in a vertical plane.

    Returns
    -------
    str
        The URDF document.
    """
    a = np.asarray(link_lengths, dtype=float).ravel()
    m = np.asarray(link_masses, dtype=float).ravel()
    n = a.size
    if n < 1 or m.size != n:
        raise ValueError(f"need n ≥ 1 link lengths and as many masses, got {a.size} and {m.size}")
    if not (np.all(np.isfinite(a)) and np.all(a > 0) and np.all(np.isfinite(m)) and np.all(m > 0)):
        raise ValueError(f"link lengths and masses must be positive and finite, got {a} and {m}")
    names = [f"joint_{i + 1}" for i in range(n)] if names is None else [str(s) for s in names]
    if len(names) != n or len(set(names)) != n:
        raise ValueError(f"need {n} distinct joint names, got {names}")
    links = [f"{s}_link" for s in names]
    if len({base_link, "ee_link", *links, *(["world"] if upright else [])}) != n + 2 + upright:
        raise ValueError(f"link names collide: base {base_link!r}, links {links}")

    r_link = 0.02 * float(a.mean())        # display only
    q = quoteattr
    out = ['<?xml version="1.0"?>',
           f"<!-- fjr planar arm: {n} links, point masses at the tips, joints about z. "
           "URDF has no gravity: set it along -y of the base link. -->",
           f"<robot name={q(robot_name)}>"]
    if upright:
        out += ['  <link name="world"/>',
                '  <joint name="world_joint" type="fixed">',
                f'    <parent link="world"/><child link={q(base_link)}/>',
                f'    <origin xyz="0 0 0" rpy="{_num(math.pi / 2)} 0 0"/>',
                "  </joint>"]
    out.append(f"  <link name={q(base_link)}/>")
    parent, x = base_link, 0.0
    for i in range(n):
        out += [f"  <joint name={q(names[i])} type=\"continuous\">",
                f"    <parent link={q(parent)}/><child link={q(links[i])}/>",
                f'    <origin xyz="{_num(x)} 0 0" rpy="0 0 0"/>',
                '    <axis xyz="0 0 1"/>',
                "  </joint>",
                f"  <link name={q(links[i])}>",
                "    <inertial>",
                f'      <origin xyz="{_num(a[i])} 0 0" rpy="0 0 0"/>',
                f'      <mass value="{_num(m[i])}"/>',
                '      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>',
                "    </inertial>",
                "    <visual>",
                f'      <origin xyz="{_num(a[i] / 2)} 0 0" rpy="0 {_num(math.pi / 2)} 0"/>',
                f'      <geometry><cylinder radius="{_num(r_link)}" length="{_num(a[i])}"/></geometry>',
                "    </visual>",
                "    <visual>",
                f'      <origin xyz="{_num(a[i])} 0 0" rpy="0 0 0"/>',
                f'      <geometry><sphere radius="{_num(2.5 * r_link)}"/></geometry>',
                "    </visual>",
                "  </link>"]
        parent, x = links[i], a[i]
    out += ['  <joint name="ee_joint" type="fixed">',
            f'    <parent link={q(parent)}/><child link="ee_link"/>',
            f'    <origin xyz="{_num(x)} 0 0" rpy="0 0 0"/>',
            "  </joint>",
            '  <link name="ee_link"/>',
            "</robot>", ""]
    return "\n".join(out)


class UnsupportedURDF(ValueError):
    """The URDF describes a robot our planar point-mass model cannot represent."""


@dataclass(frozen=True)
class PlanarArmSpec:
    """What :func:`read_planar_arm` found: our model's parameters and the frame map.

    Our angles are ``q = s ⊙ q_urdf + δ`` (so ``q̇ = s ⊙ q̇_urdf``, ``τ = s ⊙ τ_urdf``);
    for a continuous joint ``q_urdf`` is its angle, not Pinocchio's (cos, sin) pair.
    Our base frame has its origin at joint 1 and axes ``rotation[:, 0..2]`` = (x, y, z)
    in the URDF world: z along joint 1's axis, y against the in-plane part of gravity
    (or, with no in-plane gravity, x along link 1 at q_urdf = 0).

    Attributes
    ----------
    lengths, masses : numpy.ndarray, shape (n,)
        ``a_i`` (m) and ``m_i`` (kg), for ``link_lengths`` / ``link_masses``.
    g : float
        In-plane gravity magnitude (m/s²), for ``gravity``.
    joint_names : tuple of str
        The URDF's joint names, base to tip, for ``joint_names``.
    joint_sign, joint_offset : numpy.ndarray, shape (n,)
        ``s_i ∈ {+1, −1}`` (axis along or against joint 1's) and ``δ_i`` (rad, in (−π, π]).
    origin : numpy.ndarray, shape (3,)
        Joint 1's position in the URDF world (m).
    rotation : numpy.ndarray, shape (3, 3)
        Columns: our base x, y, z axes in the URDF world.
    """

    lengths: np.ndarray
    masses: np.ndarray
    g: float
    joint_names: tuple
    joint_sign: np.ndarray
    joint_offset: np.ndarray
    origin: np.ndarray
    rotation: np.ndarray

    @property
    def n(self) -> int:
        return self.lengths.size

    def q_from_urdf(self, q_urdf) -> np.ndarray:
        """Our joint angles from the URDF's: ``q = s ⊙ q_urdf + δ``."""
        return self.joint_sign * np.asarray(q_urdf, dtype=float) + self.joint_offset

    def q_to_urdf(self, q) -> np.ndarray:
        """The URDF's joint angles from ours: ``q_urdf = s ⊙ (q − δ)``."""
        return self.joint_sign * (np.asarray(q, dtype=float) - self.joint_offset)

    def point_from_urdf(self, x_world) -> np.ndarray:
        """A point of the arm's plane, URDF world → our base (x, y) (e.g. a wall's points)."""
        return (self.rotation.T @ (np.asarray(x_world, dtype=float) - self.origin))[:2]


def _angle(u, x_axis, y_axis) -> float:
    return math.atan2(float(u @ y_axis), float(u @ x_axis))


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles to (−π, π]."""
    return -np.remainder(-np.asarray(a) + math.pi, 2 * math.pi) + math.pi


def read_planar_arm(urdf, gravity=(0.0, 0.0, -9.81), rtol: float = 1e-5) -> PlanarArmSpec:
    """Read a URDF with Pinocchio into our planar point-mass model, or refuse.

    Accepted: a fixed-base serial chain of 1–8 revolute or continuous joints (fixed
    joints are merged by Pinocchio) whose axes are parallel (either sense) and whose
    joints and centres of mass lie in one plane normal to them; the centre of mass of
    every moving body but the last at the next joint, the last one off its joint (that
    distance is ``a_n``); every mass positive; every rotational inertia about the joint
    axis direction, taken at the centre of mass, zero. Only that component enters the
    planar dynamics, so ``ixx``/``iyy``-type terms in the plane's frame are allowed.
    Gravity along the axes exerts no joint torque, so only its in-plane part counts.

    Parameters
    ----------
    urdf : str or os.PathLike
        URDF text (starting with ``<``) or a file path. Meshes are not loaded.
    gravity : array_like, shape (3,)
        Gravity in the URDF world frame (m/s²); URDF does not carry it.
    rtol : float
        Relative tolerance of every check: lengths against the arm's size, angles in
        rad, inertias against ``m_i a_i²``. The default admits URDFs written with
        rounded numbers (rpy = 1.5708) and changes M, C, G by about as much.

    Returns
    -------
    PlanarArmSpec

    Raises
    ------
    ImportError
        Pinocchio (PyPI package ``pin``) is not installed.
    UnsupportedURDF
        The robot is outside our model; the message says which check failed and by
        how much.
    """
    import pinocchio as pin

    text = urdf if isinstance(urdf, str) and urdf.lstrip().startswith("<") else None
    try:
        model = pin.buildModelFromXML(text) if text is not None else pin.buildModelFromUrdf(str(Path(urdf)))
    except ValueError as e:
        raise UnsupportedURDF(f"not a valid URDF: {e}") from e
    n = model.njoints - 1
    names = tuple(model.names[1:])
    if not 1 <= n <= 8:
        raise UnsupportedURDF(f"{n} moving joints: our planar model has 1 to 8")
    for i in range(1, n + 1):
        kind = model.joints[i].shortname()
        if kind not in _REVOLUTE:
            raise UnsupportedURDF(f"joint {names[i - 1]!r} is {kind}: only revolute and continuous "
                                  "joints are supported")
        if model.parents[i] != i - 1:
            raise UnsupportedURDF(f"joint {names[i - 1]!r} hangs on "
                                  f"{model.names[model.parents[i]]!r}, not on the previous joint: "
                                  "the robot is a tree, not a serial chain")

    data = model.createData()
    q0 = pin.neutral(model)
    pin.forwardKinematics(model, data, q0)
    J = pin.computeJointJacobians(model, data, q0)          # 6 × n, world frame, [v; ω]
    axes = [J[3:, model.joints[i].idx_v] for i in range(1, n + 1)]
    p = [np.array(data.oMi[i].translation) for i in range(1, n + 1)]
    R = [np.array(data.oMi[i].rotation) for i in range(1, n + 1)]
    inert = [model.inertias[i] for i in range(1, n + 1)]
    com = [R[k] @ np.array(inert[k].lever) + p[k] for k in range(n)]
    mass = np.array([float(I.mass) for I in inert])

    z = axes[0] / np.linalg.norm(axes[0])
    sign = np.ones(n)
    for k in range(1, n):
        u = axes[k] / np.linalg.norm(axes[k])
        if np.linalg.norm(np.cross(u, z)) > rtol:
            ang = math.degrees(math.acos(min(1.0, abs(float(u @ z)))))
            raise UnsupportedURDF(f"joint {names[k]!r}'s axis is {ang:.3g}° off joint "
                                  f"{names[0]!r}'s: the arm is not planar")
        sign[k] = 1.0 if u @ z > 0 else -1.0

    for k in range(n):
        if not mass[k] > 0:
            raise UnsupportedURDF(f"the body moved by joint {names[k]!r} has mass {mass[k]}: "
                                  "our model needs a positive point mass at every link tip")
    tips = p[1:] + [com[-1]]
    lengths = np.array([np.linalg.norm(tips[k] - p[k]) for k in range(n)])
    scale = max(float(lengths.sum()), float(np.linalg.norm(com[-1] - p[0])), 1e-300)
    for what, points in (("joint", p), ("centre of mass moved by", com)):
        for k in range(n):
            off = abs(float((points[k] - p[0]) @ z))
            if off > rtol * scale:
                raise UnsupportedURDF(f"the {what} {names[k]!r} is {off:.3g} m out of the plane "
                                      "of the arm: the arm is not planar")
    for k in range(n):
        if k < n - 1:
            gap = float(np.linalg.norm(com[k] - p[k + 1]))
            if gap > rtol * scale:
                raise UnsupportedURDF(f"the centre of mass of the body moved by {names[k]!r} is "
                                      f"{gap:.3g} m from joint {names[k + 1]!r}: our model has a point "
                                      "mass at each link tip (the next joint)")
        if lengths[k] <= rtol * scale:
            raise UnsupportedURDF(f"link {k + 1} (joint {names[k]!r}) has zero length: the "
                                  f"{'last centre of mass' if k == n - 1 else 'next joint'} is on its axis")
        zk = R[k].T @ z                      # the axis in the body's frame
        izz = float(zk @ np.array(inert[k].inertia) @ zk)
        if abs(izz) > rtol * mass[k] * lengths[k] ** 2:
            raise UnsupportedURDF(f"the body moved by {names[k]!r} has rotational inertia {izz:.3g} "
                                  f"kg·m² about its centre of mass and the joint axis "
                                  f"({izz / (mass[k] * lengths[k] ** 2):.3g} m a²): our model has point masses")

    gvec = np.asarray(gravity, dtype=float).ravel()
    g_plane = gvec - (gvec @ z) * z
    g = float(np.linalg.norm(g_plane))
    u1 = (tips[0] - p[0]) / lengths[0]
    if g > rtol * max(float(np.linalg.norm(gvec)), 1e-300):
        y_axis = -g_plane / g
        x_axis = np.cross(y_axis, z)
    else:
        g = 0.0
        x_axis = u1 - (u1 @ z) * z
        x_axis /= np.linalg.norm(x_axis)
        y_axis = np.cross(z, x_axis)
    beta = np.array([_angle(tips[k] - p[k], x_axis, y_axis) for k in range(n)])
    offset = _wrap(np.diff(beta, prepend=0.0))
    return PlanarArmSpec(lengths=lengths, masses=mass, g=g, joint_names=names, joint_sign=sign,
                         joint_offset=offset, origin=p[0], rotation=np.column_stack([x_axis, y_axis, z]))

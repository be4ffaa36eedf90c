"""The robot description: what every node must agree on about the arm and its surface.

Joint and rotor names, link lengths, gravity and the constraint (its shape, parameters
and partition, from ``constraint.py``). Plant, controller and recorder declare these
parameters from this one list and check them with this one function; a config file
gives them once, in its ``/**:`` section (rcl applies it to every node). What differs
between nodes stays in their own schemas: the plant's true masses, stiffness and rotor
inertia, the controller's estimates of them.
"""

from __future__ import annotations

from fjr_common.params import Param, ParameterError, check_dependent_joints, joint_vector

from .constraint import constraint_parameters, make_constraint

__all__ = ["ROBOT_DESCRIPTION", "ROBOT_DESCRIPTION_NAMES", "check_robot_description"]

ROBOT_DESCRIPTION: list[Param] = [
    Param("joint_names", "string[]", ["shoulder", "elbow"],
          "Link joint names, base to tip; their number n is the number of links (2–4 tested). The "
          "controller and recorder look them up by name in joint_states (any order).", min_length=2),
    Param("rotor_joint_names", "string[]", ["shoulder_rotor", "elbow_rotor"],
          "Rotor (motor-side) joint names, in the same order.", length="joint_names"),
    joint_vector("link_lengths", [1.0, 1.0], "Link lengths a_i (known exactly).", "m", 1e-3, 100.0),
    Param("gravity", "double", 9.8, "Gravity along −y of the base frame.", min=0.0, max=100.0, unit="m/s²"),
    *constraint_parameters(),
]

ROBOT_DESCRIPTION_NAMES = frozenset(p.name for p in ROBOT_DESCRIPTION)


def check_robot_description(v: dict) -> None:
    """Names distinct; one dependent joint per constraint row, distinct, fewer than all."""
    n = len(v["joint_names"])
    if len(set(v["joint_names"]) | set(v["rotor_joint_names"])) != 2 * n:
        raise ParameterError("parameter 'rotor_joint_names': joint and rotor names must all be distinct")
    check_dependent_joints(v)
    dep = v["constraint.dependent_joints"]
    m = make_constraint(v["constraint.kind"]).m
    if len(dep) != m:
        raise ParameterError(f"parameter 'constraint.dependent_joints': a '{v['constraint.kind']}' "
                             f"constraint has {m} row(s), so {m} dependent joint(s), got {len(dep)}")

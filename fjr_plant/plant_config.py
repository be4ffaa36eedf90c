"""The plant's parameter schema and the factory that builds a simulator from it.

The schema is the robot description (``description.py``, shared by every node) and the
plant's own: the true masses, stiffness and rotor inertia, the initial state, timing.

Used by the plant node (``ros2 run fjr plant``) and by the offline closed loop
(``fjr-sim``), so both read the same ``config/*.yaml`` with the same checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .constraint import LineConstraint, Partition, make_constraint
from .model import FlexibleJointRobot
from fjr_common.params import Param, ParameterError, Schema, joint_vector, loop_parameters
from .description import ROBOT_DESCRIPTION, check_robot_description
from .contact import COMPLIANT_LAWS, FRICTIONS, MODELS, ContactParams, ContactSimulator
from .simulator import Simulator

__all__ = ["PLANT_SCHEMA", "Plant", "build_plant", "contact_params", "SAFE_TORQUE_DOC"]

SAFE_TORQUE_DOC = (
    "Safe torque (applied before the first valid command, after a refused command until a "
    "valid one arrives, and on a lockstep timeout): 'brake' = K(q_m − q) − b q̇_m, which "
    "cancels the spring on the rotor and brakes it (J_m q̈_m = −b q̇_m), as a motor brake "
    "would; 'zero' = no torque (the arm goes limp)."
)


def _check_plant(v: dict) -> None:
    n = len(v["joint_names"])
    m = make_constraint(v["constraint.kind"]).m
    for name in ("initial.contact_force",):
        if len(v[name]) != m:
            raise ParameterError(f"parameter '{name}': needs {m} entries (one per constraint row)")
    if v["initial.placement"] == "free":
        if v["contact.model"] == "bilateral":
            raise ParameterError("parameter 'initial.placement': 'free' (a start off the surface) needs "
                                 "contact.model 'unilateral' or 'compliant'; the bilateral constraint holds "
                                 "the end effector on the surface")
        if len(v["initial.joint_velocities"]) != n:
            raise ParameterError(f"parameter 'initial.joint_velocities': needs {n} entries (one per joint)")
    if v["contact.model"] != "bilateral" and m != 1:
        raise ParameterError(f"parameter 'contact.model': '{v['contact.model']}' handles one surface "
                             f"(one constraint row), this constraint has {m}")
    try:
        contact_params(v)
    except ValueError as e:
        raise ParameterError(f"parameter {e}") from None
    if v["initial.placement"] == "surface" and len(v["initial.independent_velocities"]) != n - m:
        raise ParameterError(f"parameter 'initial.independent_velocities': needs {n - m} entries "
                             "(one per independent joint)")


_vec = joint_vector


PLANT_SCHEMA = Schema("plant", [
    *ROBOT_DESCRIPTION,
    _vec("link_masses", [1.0, 1.0], "True point masses m_i at the link tips (φ).", "kg", 1e-3, 1e4),
    _vec("joint_stiffness", [20.0, 20.0], "Joint stiffness K = diag(k_i).", "N·m/rad", 1e-3, 1e7),
    _vec("rotor_inertia", [0.5, 0.5], "Rotor inertia J_m = diag(j_i), reflected to the link side.", "kg·m²",
         1e-6, 1e4),
    _vec("initial.joint_positions", [0.5, -2.0],
         "Initial joint angles; the dependent entries are only the Newton guess for q1 = Ω(q2) "
         "(paper: shoulder 0.5; guess −2.0 picks the elbow-down solution −1.948, the branch on "
         "which the paper's law with Λ_λ > 0 is stable — fjr_control/step1.py).", "rad", -10.0, 10.0),
    Param("initial.independent_velocities", "double[]", [0.0], "Initial q̇2 (q̇1 follows: q̇ = J q̇2).",
          min=-100.0, max=100.0, unit="rad/s"),
    Param("initial.rotor", "string", "static",
          "Rotor initial state: 'static' = at rest, deflected so the arm is in equilibrium pressing "
          "with initial.contact_force; 'explicit' = initial.rotor_positions/velocities.",
          choices=("static", "explicit")),
    Param("initial.contact_force", "double[]", [5.0], "λ(0) for initial.rotor = static.", min=-1e4, max=1e4,
          unit="N"),
    _vec("initial.rotor_positions", [0.0, 0.0], "q_m(0) for initial.rotor = explicit.", "rad", -100.0, 100.0),
    _vec("initial.rotor_velocities", [0.0, 0.0], "q̇_m(0) for initial.rotor = explicit.", "rad/s", -1e3, 1e3),
    Param("initial.placement", "string", "surface",
          "'surface': the end effector on the constraint (initial.joint_positions' dependent entries are "
          "the Newton guess, q̇ from initial.independent_velocities); 'free': q = initial.joint_positions "
          "and q̇ = initial.joint_velocities as given, anywhere on the robot's side (σ ≥ 0; needs "
          "contact.model unilateral or compliant).", choices=("surface", "free")),
    Param("initial.joint_velocities", "double[]", [0.0, 0.0], "q̇(0) for initial.placement = free.",
          min=-100.0, max=100.0, unit="rad/s"),
    Param("contact.model", "string", "bilateral",
          "'bilateral': the paper's idealisation, the end effector held on the surface with λ of either sign, "
          "frictionless; 'unilateral': exact complementarity σ ≥ 0, λ ≥ 0, σλ = 0 — flight, impacts "
          "(Newton restitution), release, located events; 'compliant': a penalty contact (normal "
          "stiffness and damping). docs/contact.md.", choices=MODELS),
    Param("contact.restitution", "double", 0.0, "Unilateral: Newton's restitution e, σ̇⁺ = −e σ̇⁻ "
          "(0: plastic impact, the end effector stays on the surface).", min=0.0, max=1.0),
    Param("contact.zeno_velocity", "double", 1e-3,
          "Unilateral: impacts approaching slower than this are plastic (e = 0), so a bounce sequence "
          "ends after finitely many impacts (the Zeno guard).", min=0.0, max=100.0, unit="m/s"),
    Param("contact.friction", "string", "none",
          "Surface friction: 'none'; 'coulomb' (exact stick–slip events, unilateral only); 'tanh' "
          "(F_t = −μλ tanh(v_t / contact.friction_velocity)).", choices=FRICTIONS),
    Param("contact.friction_coefficient", "double", 0.3, "Coulomb μ: the friction force is at most μλ.",
          min=0.0, max=100.0),
    Param("contact.friction_velocity", "double", 1e-3, "tanh friction: the velocity scale v_ε.",
          min=1e-9, max=100.0, unit="m/s"),
    Param("contact.stiffness", "double", 1e5, "Compliant: normal stiffness k.", min=1e-3, max=1e12, unit="N/m"),
    Param("contact.damping", "double", 100.0,
          "Compliant: normal damping c (Kelvin–Voigt N·s/m; Hunt–Crossley: λ = δ^p (k + c δ̇), c in "
          "N·s/m^(p+1)).", min=0.0, max=1e12),
    Param("contact.compliant_law", "string", "kelvin_voigt",
          "Compliant: 'kelvin_voigt' λ = max(0, kδ + cδ̇) or 'hunt_crossley' λ = max(0, δ^p (k + c δ̇)), "
          "δ = max(0, −σ) the penetration.", choices=COMPLIANT_LAWS),
    Param("contact.hunt_crossley_exponent", "double", 1.5, "Compliant, Hunt–Crossley: the exponent p.",
          min=1.0, max=10.0),
    _vec("disturbance.offset", [0.0, 0.0], "τ_d constant part.", "N·m", -1e4, 1e4),
    _vec("disturbance.amplitude", [0.0, 0.0], "τ_d sinusoid amplitude.", "N·m", 0.0, 1e4),
    _vec("disturbance.frequency_hz", [0.0, 0.0], "τ_d sinusoid frequency.", "Hz", 0.0, 1e3),
    _vec("disturbance.phase", [0.0, 0.0], "τ_d sinusoid phase.", "rad", -10.0, 10.0),
    Param("rate_hz", "double", 1000.0, "State publish rate = control period of the zero-order hold.",
          min=1.0, max=10000.0, unit="Hz"),
    Param("substeps", "int", 4, "RK4 sub-steps per period.", min=1, max=10000),
    Param("timing_mode", "string", "realtime",
          "'realtime': sim time follows the wall clock (absolute deadlines t0 + k/rate_hz; a late tick "
          "integrates the elapsed periods and publishes one state), the latest valid command held. "
          "'lockstep': publish /clock, advance one period per answered state (bit-for-bit repeatable).",
          choices=("realtime", "lockstep")),
    Param("lockstep_timeout_s", "double", 0.5,
          "Lockstep: wall time to wait for the answer to a state before advancing on the safe torque.",
          min=1e-3, max=60.0, unit="s"),
    Param("start_after_subscribers", "int", 1,
          "Wait until joint_states and contact_wrench each have this many subscribers (the controller, "
          "a recorder) before publishing state 0 (both timing modes).", min=0, max=100),
    Param("start_after_observers", "int", 0,
          "Also wait until constraint_state has this many subscribers (a recorder: set 1 so that the "
          "recording holds the run from state 0).", min=0, max=100),
    Param("command_timeout_periods", "int", 3,
          "Realtime: after this many periods without a valid command the safe torque is applied (counted "
          "in constraint_state.command_timeouts) until the next valid command; 0 = hold the last command "
          "forever. 3: the loop answers within one period, and the tuned law tolerates two periods of "
          "command delay (bench/bench_delay.py), so a third missed period means the controller is gone.",
          min=0, max=1_000_000),
    Param("duration_s", "double", 0.0, "Stop (exit 0) after this much simulated time; 0 = run forever.",
          min=0.0, max=1e7, unit="s"),
    Param("safe_torque", "string", "brake", SAFE_TORQUE_DOC, choices=("brake", "zero")),
    Param("brake_damping", "double", 5.0, "b of the 'brake' safe torque.", min=0.0, max=1e6, unit="N·m·s/rad"),
    Param("frame_id", "string", "base", "Frame of the contact wrench and the joint states' header."),
    Param("max_abs_torque", "double", 1e6,
          "Commands with any |τ_i| above this are refused as implausible (not clipped).", min=0.0, unit="N·m"),
    *loop_parameters(),
], checks=[check_robot_description, _check_plant])


@dataclass
class Plant:
    """A built plant: symbolic robot, partition, simulator, and the values used."""

    values: dict
    robot: FlexibleJointRobot
    partition: Partition
    sim: Simulator

    @property
    def n(self) -> int:
        return self.robot.n

    def safe_torque(self) -> np.ndarray:
        n = self.n
        x = self.sim.x
        if self.values["safe_torque"] == "zero":
            return np.zeros(n)
        K = np.asarray(self.values["joint_stiffness"])
        return K * (x[2 * n:3 * n] - x[:n]) - self.values["brake_damping"] * x[3 * n:]


def contact_params(v: dict) -> ContactParams:
    """The contact model from schema values (ValueError naming the parameter if inconsistent)."""
    return ContactParams(model=v["contact.model"], restitution=float(v["contact.restitution"]),
                         zeno_velocity=float(v["contact.zeno_velocity"]), friction=v["contact.friction"],
                         mu=float(v["contact.friction_coefficient"]),
                         friction_velocity=float(v["contact.friction_velocity"]),
                         stiffness=float(v["contact.stiffness"]), damping=float(v["contact.damping"]),
                         law=v["contact.compliant_law"], exponent=float(v["contact.hunt_crossley_exponent"]))


def model_parameters(v: dict, robot: FlexibleJointRobot, *, masses=None, stiffness=None,
                     rotor_inertia=None) -> np.ndarray:
    """Flat p vector (model.ParamLayout) from schema values (overrides for estimates); the
    constraint's parameters as its kind packs them (constraint.py ``params_from_values``:
    line (θ, d), circle (c_x, c_y, r, ±1 for inside/outside))."""
    c = robot.constraint.params_from_values(v)
    return robot.layout.pack(v["link_lengths"], v["gravity"],
                             v["link_masses"] if masses is None else masses,
                             v["joint_stiffness"] if stiffness is None else stiffness,
                             v["rotor_inertia"] if rotor_inertia is None else rotor_inertia, c)


def build_plant(v: dict, *, compiled: bool | None = None) -> Plant:
    """Validated values (PLANT_SCHEMA.validate) → a simulator at its initial state."""
    n = len(v["joint_names"])
    constraint = make_constraint(v["constraint.kind"])
    robot = FlexibleJointRobot(n, constraint)
    part = Partition(n, v["constraint.dependent_joints"])
    p = model_parameters(v, robot)
    f = np.asarray(v["disturbance.frequency_hz"])
    dist = np.concatenate([v["disturbance.offset"], v["disturbance.amplitude"], 2 * math.pi * f,
                           v["disturbance.phase"]])
    contact = contact_params(v)
    if contact.model == "bilateral":
        sim = Simulator(robot, p, dt=1.0 / v["rate_hz"], substeps=v["substeps"], disturbance=dist,
                        compiled=compiled)
    else:
        sim = ContactSimulator(robot, p, dt=1.0 / v["rate_hz"], substeps=v["substeps"], disturbance=dist,
                               compiled=compiled, contact=contact)
    q0 = np.asarray(v["initial.joint_positions"], float)
    free = v["initial.placement"] == "free"
    if not free:
        try:
            q0 = sim.solve_dependent(q0, part.dependent)
        except ValueError as e:
            raise ParameterError(f"parameter 'initial.joint_positions': {e}") from None
    if v["initial.rotor"] == "static":
        qm0 = sim.static_rotor_angles(q0, v["initial.contact_force"])
        qmd0 = np.zeros(n)
    else:
        qm0 = np.asarray(v["initial.rotor_positions"], float)
        qmd0 = np.asarray(v["initial.rotor_velocities"], float)
    if free:
        try:
            sim.reset_free(q0, v["initial.joint_velocities"], qm0, qmd0)
        except ValueError as e:
            raise ParameterError(f"parameter 'initial.joint_positions': {e}") from None
    else:
        sim.reset(q0, v["initial.independent_velocities"], qm0, qmd0, part.dependent)
    return Plant(v, robot, part, sim)


def line_params(v: dict) -> np.ndarray:
    return np.array([v["constraint.normal_angle"], v["constraint.offset"]])


# keep LineConstraint importable from here for callers that map wrench → λ
__all__ += ["model_parameters", "line_params", "LineConstraint"]

"""The controller's parameter schema (CONTROLLER_SCHEMA): every parameter once, with its checks.

The robot description comes first (fjr_plant/description.py, shared with plant and
recorder), then the controller's estimates, gains, references, limits and node settings.
A parameter tagged ``law=`` is an input of the generated law under its own name (θ,
fjr_control/layout.py). Joint-space gains are given per joint in **ordinary** order
(matching ``joint_names``) and permuted to the paper's (dependent, independent) order on
the way in: the paper's ``β1 = diag(30, 35)`` (q1 = elbow, q2 = shoulder) is
``beta1: [35.0, 30.0]`` for joints [shoulder, elbow].
"""

from __future__ import annotations

import math

from fjr_plant.constraint import make_constraint
from fjr_common.params import Param, ParameterError, Schema, joint_vector, loop_parameters
from fjr_plant.description import ROBOT_DESCRIPTION, check_robot_description

__all__ = ["CONTROLLER_SCHEMA", "SAFE_COMMAND_DOC", "LIVE_PARAMETERS"]

SAFE_COMMAND_DOC = (
    "Safe command (published when the state is refused, stale, or before the first valid "
    "state): τ = K0 (q_m − q) − b q̇_m at the last valid state — the rotor holds the spring and "
    "brakes, as the plant's 'brake' safe torque — or zeros when no valid state was ever received."
)


_vec = joint_vector


def _check(v: dict) -> None:
    """The law inputs' lengths by their space (Param.law): k per independent joint, m per row
    (the joint-space ones are checked by their length="joint_names")."""
    n = len(v["joint_names"])
    m = make_constraint(v["constraint.kind"]).m
    size = {"independent": (n - m, "independent joint"), "row": (m, "constraint row")}
    for name in _LAW_SIZED:
        want, what = size[CONTROLLER_SCHEMA.by_name[name].law]
        if len(v[name]) != want:
            raise ParameterError(f"parameter '{name}': needs {want} entries (one per {what})")
    if v["wrench.sensor_frame"] and v["wrench.sensor_frame"] == v["wrench.base_frame"]:
        raise ParameterError(f"parameter 'wrench.sensor_frame': '{v['wrench.sensor_frame']}' is also "
                             "wrench.base_frame (a frame is either the base or the sensor)")
    if v["u"] > v["rho_max"]:
        raise ParameterError(f"parameter 'rho_max': {v['rho_max']} is below u = {v['u']}")
    lo, hi, est = v["link_mass_min"], v["link_mass_max"], v["link_mass_estimates"]
    for i, (a, b, e) in enumerate(zip(lo, hi, est)):
        if a > b:
            raise ParameterError(f"parameter 'link_mass_min': entry {i} ({a}) is above link_mass_max ({b})")
        if v["adaptation"] and not a <= e <= b:
            raise ParameterError(f"parameter 'link_mass_estimates': entry {i} ({e}) is outside the adaptation's "
                                 f"bounds [link_mass_min, link_mass_max] = [{a}, {b}]")


CONTROLLER_SCHEMA = Schema("controller", [
    *ROBOT_DESCRIPTION,
    # nominal model (what the controller believes; the robot description is known exactly)
    _vec("link_mass_estimates", [1.2, 1.2], "φ0: estimated link masses (paper: 1.2 against true 1).", "kg",
         1e-3, 1e4),
    _vec("joint_stiffness", [20.0, 20.0], "Nominal K (z1 = K q_m, B = K q).", "N·m/rad", 1e-3, 1e7),
    _vec("rotor_inertia", [0.5, 0.5], "Nominal J_m0.", "kg·m²", 1e-6, 1e4),
    # gains (paper §4 values as defaults, in ordinary joint order)
    _vec("psi", [20.0, 20.0], "ψ = diag, step 1 (paper 20 I).", "", 0.0, 1e6, law="joint"),
    _vec("beta1", [35.0, 30.0], "β1, step 2 (paper diag(30, 35) in its (elbow, shoulder) order).", "",
         0.0, 1e6, law="joint"),
    _vec("beta2", [5.0, 5.0], "β2, step 3 (paper 5 I).", "", 0.0, 1e6, law="joint"),
    Param("Lambda", "double[]", [20.0], "Λ per independent joint (paper 20).", min=0.0, max=1e6, law="independent"),
    Param("Lambda_lambda", "double[]", [2.0], "Λ_λ per constraint row (paper: open; study: 2 — larger "
          "makes the 1 kHz loop ring; the family's choices: config/*.yaml, bench/results/tuning.json).",
          min=-1e6, max=1e6, law="row"),
    Param("alpha", "double[]", [2.0], "α, force filter pole, per row (paper: open; study: 2).", min=0.0, max=1e6,
          unit="1/s", law="row"),
    Param("force_filter_orientation", "string", "as_given",
          "'as_given': Λ_λ as written; 'auto': sign of Λ_λ set at start so that A1 Λ_λ < 0 (the force "
          "filter pushes into the surface; see step1.py). With 'as_given' a wrong sign stops start-up.",
          choices=("as_given", "auto")),
    _vec("eta1", [1e-3, 1e-3], "η1 per link mass (paper 0.001).", "", 0.0, 1e6, law="link"),
    _vec("eta2", [1e-3, 1e-3], "η2 per joint.", "", 0.0, 1e6, law="joint"),
    _vec("eta3", [1e-3, 1e-3], "η3 per joint.", "", 0.0, 1e6, law="joint"),
    _vec("eta4", [1e-3, 1e-3], "η4 per joint.", "", 0.0, 1e6, law="joint"),
    _vec("dphi_bar", [0.3, 0.3], "Δφ̄ ≥ |Δφ| per link mass (paper: open).", "kg", 0.0, 1e6, law="link"),
    _vec("dN_bar", [1.0, 1.0], "ΔN̄ per joint (paper: open).", "", 0.0, 1e9, law="joint"),
    _vec("dw_bar", [1.0, 1.0], "Δw̄ per joint (paper: open).", "", 0.0, 1e9, law="joint"),
    # online mass adaptation (ours; docs/adaptation.md): off = the paper's law, bit-identical
    Param("adaptation", "bool", False, "Online link-mass adaptation (ours; docs/adaptation.md): the law's "
          "estimate φ̂ starts at link_mass_estimates and follows φ̂̇ = Proj Γ Yᵀ T s, projected onto "
          "[link_mass_min, link_mass_max]; φ̂ is part of X, so N0 and w0 include its rate exactly. "
          "false = the fixed φ0 of the paper."),
    _vec("adaptation_gain", [1.0, 1.0], "Γ, adaptation gain per link mass (diagonal; docs/adaptation.md).",
         "kg²/(N·m·rad)", 0.0, 1e6, law="link"),
    _vec("link_mass_min", [0.1, 0.1], "Lower bound of the projection of φ̂ (docs/adaptation.md).", "kg",
         1e-3, 1e4, law="link"),
    _vec("link_mass_max", [10.0, 10.0], "Upper bound of the projection of φ̂ (docs/adaptation.md).", "kg",
         1e-3, 1e4, law="link"),
    Param("u", "double", 1.0, "ρ(t) = u + (ρ_max − u) tanh(v_ρ t / (ρ_max − u)): u (paper: open).",
          min=0.0, max=1e6, law="scalar"),
    Param("v_rho", "double", 2.0, "v_ρ, the initial slope of ρ (paper: open; ours: 2 — a fast ramp (20) raises ρ "
          "during the start transient and diverged with estimates 0.8 or one period of delay).",
          min=0.0, max=1e6, unit="1/s", law="scalar"),
    Param("rho_max", "double", 5.0, "Smooth cap on ρ (ours; paper: uncapped; study: 5 — above ~20 the 1 kHz "
          "torque chatters or diverges).", min=0.0, max=1e12, law="scalar"),
    Param("nominal_acceleration", "string", "model",
          "q̈2 in the nominal vector field f0 of N0, w0: 'model' = reduced dynamics (6) with φ0 (paper); "
          "'reference' = q̈2d + Λ ė_p (ours; step2.py).", choices=("model", "reference"), law="scalar"),
    Param("force_measurement_filter_hz", "double", 0.0, "Force measurement filter (ours; step1.py): the law "
          "uses λ through three first-order lags at this cutoff, their dynamics exact in N0 and w0 (X gains "
          "3 states per row); 0 = off, the measured λ as the paper. For force-sensor noise.", min=0.0, max=1e4,
          unit="Hz", law="scalar"),
    Param("angle_observer_hz", "double", 0.0, "Angle observer (ours; SampledController._observe): the law gets "
          "q̂, q̂_m that integrate the measured velocities and follow the measured angles at this bandwidth; "
          "0 = off, the measured angles as the paper. For encoder noise; sampled loop only (the continuous "
          "mode has exact measurements).", min=0.0, max=1e4, unit="Hz"),
    Param("delta_weighted", "bool", False, "δ's tanh argument: false = E^T z̃2 (paper), true = "
          "E^T J_m0 K⁻¹ z̃2 (docs/law.md §4).", law="scalar"),
    # controller kind and the baselines' gains (fjr_control/baselines.py)
    Param("kind", "string", "smooth_sliding_mode",
          "Controller: 'smooth_sliding_mode' = the paper's three-step law (law.py; its robust terms off is "
          "parameter values: dphi_bar = eta1 = dN_bar = eta2 = dw_bar = eta3 = eta4 = 0); "
          "'rigid_computed_torque' = computed torque on the reduced rigid model with J_m0 added, applied "
          "through the rotors as if the joints were stiff (rigid_* gains); 'pd_pi' = cascaded PD position / "
          "PI force with a spring-torque loop and rotor-side damping (pdpi_* gains). The baselines keep "
          "∫λ̃ in the force filter's slot (α = 0, Λ_λ = 1 for them; alpha and Lambda_lambda are unused).",
          choices=("smooth_sliding_mode", "rigid_computed_torque", "pd_pi")),
    Param("rigid_kp", "double[]", [3.1], "rigid_computed_torque: q̈2 = q̈2d + kd ė_p + kp e_p, kp per "
          "independent joint.", min=0.0, max=1e6, unit="1/s²", law="independent"),
    Param("rigid_kd", "double[]", [3.29], "rigid_computed_torque: kd per independent joint.", min=0.0, max=1e6,
          unit="1/s", law="independent"),
    Param("rigid_force_kp", "double[]", [0.273], "rigid_computed_torque: λ_c = λd + kp λ̃ + ki ∫λ̃, kp per "
          "constraint row.", min=0.0, max=1e6, law="row"),
    Param("rigid_force_ki", "double[]", [0.214], "rigid_computed_torque: ki per constraint row.", min=0.0,
          max=1e6, unit="1/s", law="row"),
    _vec("rigid_deflection_damping", [5.5, 5.5], "rigid_computed_torque: −d (q̇_m − q̇), zero on stiff joints "
         "(0 = the pure rigid law).", "N·m·s/rad", 0.0, 1e6, law="joint"),
    Param("pdpi_kp", "double[]", [83.5], "pd_pi: J^T τ_link ∋ kp e_p + kd ė_p, kp per independent joint.",
          min=0.0, max=1e6, unit="N·m/rad", law="independent"),
    Param("pdpi_kd", "double[]", [6.57], "pd_pi: kd per independent joint.", min=0.0, max=1e6,
          unit="N·m·s/rad", law="independent"),
    Param("pdpi_force_kp", "double[]", [0.0863], "pd_pi: λ_c = λd + kp λ̃ + ki ∫λ̃, kp per constraint row.",
          min=0.0, max=1e6, law="row"),
    Param("pdpi_force_ki", "double[]", [1.61], "pd_pi: ki per constraint row.", min=0.0, max=1e6, unit="1/s",
          law="row"),
    _vec("pdpi_rotor_kp", [244.0, 244.0], "pd_pi: inner loop kr (θ_d − q_m), θ_d = q + K⁻¹ τ_link.", "N·m/rad",
         0.0, 1e6, law="joint"),
    _vec("pdpi_rotor_kd", [4.86, 4.86], "pd_pi: rotor-side damping −dr q̇_m.", "N·m·s/rad", 0.0, 1e6, law="joint"),
    # references
    Param("reference.q2d.offset", "double[]", [math.pi / 4], "q2d = offset + amplitude sin(omega t + phase).",
          min=-10.0, max=10.0, unit="rad", law="independent"),
    Param("reference.q2d.amplitude", "double[]", [math.pi / 24], "", min=-10.0, max=10.0, unit="rad",
          law="independent"),
    Param("reference.q2d.omega", "double[]", [math.pi], "", min=0.0, max=1e3, unit="rad/s", law="independent"),
    Param("reference.q2d.phase", "double[]", [0.0], "", min=-10.0, max=10.0, unit="rad", law="independent"),
    Param("reference.lambda_d.offset", "double[]", [5.0], "λd = offset + amplitude sin(omega t + phase).",
          min=-1e4, max=1e4, unit="N", law="row"),
    Param("reference.lambda_d.amplitude", "double[]", [1.0], "", min=-1e4, max=1e4, unit="N", law="row"),
    Param("reference.lambda_d.omega", "double[]", [math.pi], "", min=0.0, max=1e3, unit="rad/s", law="row"),
    Param("reference.lambda_d.phase", "double[]", [0.0], "", min=-10.0, max=10.0, unit="rad", law="row"),
    # sane start and limits (ours)
    Param("start.blend_time_s", "double", 0.0, "Start blend of the references from the measured state "
          "(reference.py); 0 = the paper's step.", min=0.0, max=100.0, unit="s", law="scalar"),
    _vec("torque_limit", [1e9, 1e9], "|τ_i| ≤ limit (saturation after the law).", "N·m", 0.0, 1e12),
    _vec("torque_rate_limit", [0.0, 0.0], "|τ̇_i| ≤ limit between samples; 0 = off.", "N·m/s", 0.0, 1e12),
    # node
    Param("state_timeout_s", "double", 0.1, "Watchdog: no valid state for this long (wall time) → status "
          "STALE, one ~/state message and a warning; no command is sent while stale (the plant or driver "
          "holds its own safe torque).", min=1e-3, max=60.0, unit="s"),
    Param("brake_damping", "double", 5.0, "b of the safe command.", min=0.0, max=1e6, unit="N·m·s/rad"),
    Param("rate_hz", "double", 1000.0, "The expected control rate: the driver's state rate (the plant's "
          "rate_hz). The measured period (median of recent stamp differences) is checked against it: more "
          "than 10 % apart → WARN on /diagnostics and in the stats. Supported: 250 Hz – 2 kHz "
          "(docs/interfaces.md); the gains do not change with it.", min=1.0, max=1e5, unit="Hz"),
    Param("joint_states_topic", "string", "joint_states", "Input: sensor_msgs/JointState."),
    Param("wrench_topic", "string", "contact_wrench", "Input: geometry_msgs/WrenchStamped (surface on EE)."),
    Param("command_topic", "string", "effort_controller/commands", "Output: std_msgs/Float64MultiArray."),
    # the contact wrench's frame, bias and tool (docs/interfaces.md "The contact wrench")
    Param("wrench.base_frame", "string", "base", "The wrench's header.frame_id when its force is in the base "
          "frame (the plant's frame_id). An empty frame_id is taken as the base frame."),
    Param("wrench.sensor_frame", "string", "", "The frame_id of a force sensor fixed to the last link (a wrist "
          "F/T sensor): its force is rotated into the base frame by the measured angles, "
          "Σq + wrench.sensor_angle. Empty = no sensor frame; a wrench in any other frame is refused."),
    Param("wrench.sensor_angle", "double", 0.0, "The sensor frame's x axis relative to the last link "
          "(counter-clockwise; 0 = along the link).", min=-10.0, max=10.0, unit="rad"),
    Param("wrench.tool_mass", "double", 0.0, "Mass of a tool between the sensor and the contact: its weight "
          "(0, −tool_mass·gravity) in the base frame is removed from the measured force.", min=0.0, max=1e3,
          unit="kg"),
    Param("wrench.tare", "bool", False, "Set true (at start or live) to tare the force sensor: the next "
          "wrench.tare_samples wrenches (each with its joint state, off contact) give the force bias, "
          "subtracted afterwards in the wrench's own frame. Meanwhile states are refused (the safe command); "
          "then the law re-starts from the next state and the node sets this back to false."),
    Param("wrench.tare_samples", "int", 100, "Wrenches averaged by a tare.", min=1, max=1_000_000),
    *loop_parameters(),
    Param("max_abs_joint_position", "double", 100.0, "Plausibility: a state with any |q_i| or |q_m,i| above "
          "this is refused (a finite but absurd value would poison the force filter and the rate limit).",
          min=0.0, unit="rad"),
    Param("max_abs_joint_velocity", "double", 1000.0, "Plausibility: |q̇2_i|, |q̇_m,i| above this: refused.",
          min=0.0, unit="rad/s"),
    Param("max_abs_force", "double", 1e4, "Plausibility: a wrench with |F_x| or |F_y| above this: the state "
          "it would answer is refused.", min=0.0, unit="N"),
    Param("restart_position_error", "double", 0.1, "Supervision: |e_p| above this (or |λ̃| above "
          "restart_force_error) for restart_after_s, after the start blend, re-starts the law from the measured "
          "state through the start blend (the law does not recover from such errors by itself). The family's "
          "defaults track to < 4e-3 rad.", min=0.0, unit="rad"),
    Param("restart_force_error", "double", 5.0, "Supervision: |λ̃| above this for restart_after_s: re-start.",
          min=0.0, unit="N"),
    Param("restart_after_s", "double", 0.2, "Supervision: how long tracking must be lost before a re-start.",
          min=1e-3, max=60.0, unit="s"),
    Param("max_saturated_s", "double", 0.1, "Supervision: a command held at torque_limit on any joint for "
          "this long re-starts the law (start blend from the measured state): the law has lost the arm. "
          "0 = off.", min=0.0, max=60.0, unit="s"),
    Param("max_input_gap_s", "double", 0.05, "Supervision: two accepted states more than this apart (stamp "
          "difference: the controller was stopped or starved, or states were lost) — the law is not "
          "integrated across the gap but re-started from the new state (start blend). Measured "
          "(bench/bench_gap.py, tuned.yaml, the plant braking after 3 periods): riding through a 50 ms gap "
          "peaks at 21 N·m as without a gap, a re-start at 36 N·m; through 100 ms 46, 200 ms 92, 500 ms "
          "200 N·m (saturated), a re-start 39–48 N·m.", min=1e-3, max=60.0, unit="s"),
    Param("supervisor_max_restarts", "int", 3, "Supervision: this many re-starts (any cause) within "
          "supervisor_window_s stop the controller: the safe command once, status STOPPED, ERROR on "
          "/diagnostics, no answer until it is re-activated (lifecycle deactivate → activate); the plant or "
          "driver brakes on its command watchdog.", min=1, max=1_000_000),
    Param("supervisor_window_s", "double", 1.0, "Supervision: the wall-time window of "
          "supervisor_max_restarts, and the stamp-time window of supervisor_max_missed_fraction; 0 = never "
          "give up.", min=0.0, max=3600.0, unit="s"),
    Param("supervisor_max_missed_fraction", "double", 0.5, "Supervision: more than this fraction of the "
          "control periods (rate_hz) of the last supervisor_window_s unanswered, in steps shorter than "
          "max_input_gap_s — the controller answers every few periods and the plant moves on: an overloaded "
          "host — stops the controller as repeated re-starts do. 0 = off.", min=0.0, max=1.0),
    Param("max_constraint_residual", "double", 0.01, "Plausibility: a state whose joint angles put the end "
          "effector more than this off the surface (|σ(q)|, the constraint known exactly: Assumption 2) is "
          "refused. The simulated plant holds it to 1e-15; a real arm on a real surface within its calibration.",
          min=0.0, unit="m"),
    Param("min_partition_condition", "double", 0.05, "A state where |det A1|/‖A‖^m (A1: the dependent "
          "columns of the constraint Jacobian A) is below this is refused with the safe command before the "
          "law divides by A1: near the configuration where the dependent joint cannot move the end effector "
          "along the normal (the paper's start: 0.90; at 0.014 the law asked for 2e20 N·m).", min=0.0, max=1.0),
    Param("max_stamp_step_s", "double", 1.0, "A state stamped more than this after the last accepted one is "
          "refused (a far-future stamp would make every later state 'older'). If states keep being refused "
          "for their stamps for state_timeout_s, the controller re-starts from the current state (new time "
          "base, start blend): a plant restarted, or sim time that jumped.", min=1e-3, max=1e6, unit="s"),
    Param("wrench_max_age_s", "double", 0.05, "A state is answered with the latest wrench no older than "
          "this (stamp difference); else it is refused as missing force.", min=0.0, max=10.0, unit="s"),
], checks=[check_robot_description, _check])


_LAW_SIZED = tuple(p.name for p in CONTROLLER_SCHEMA.params if p.law in ("independent", "row"))

#: Parameters that may be changed on a running controller (``ros2 param set``, rqt_reconfigure):
#: gains, bounds, estimates, references and limits — what the generated law takes as inputs θ
#: and p0, plus the node's own thresholds. Validated by this schema, applied between two
#: control steps (controller_node.py). Everything else is read-only and says so when set.
LIVE_PARAMETERS = frozenset(
    {"psi", "beta1", "beta2", "Lambda", "eta1", "eta2", "eta3", "eta4", "dphi_bar", "dN_bar", "dw_bar",
     "u", "v_rho", "rho_max", "link_mass_estimates", "torque_limit", "torque_rate_limit",
     "state_timeout_s", "wrench_max_age_s", "max_abs_joint_position", "max_abs_joint_velocity",
     "max_abs_force", "max_stamp_step_s", "min_partition_condition", "max_constraint_residual",
     "restart_position_error", "restart_force_error", "restart_after_s", "max_saturated_s", "max_input_gap_s",
     "supervisor_max_restarts", "supervisor_window_s", "supervisor_max_missed_fraction", "wrench.tare",
     "wrench.tool_mass"}
    | {n for n in CONTROLLER_SCHEMA.by_name if n.startswith("reference.")}
    | {n for n in CONTROLLER_SCHEMA.by_name if n.startswith(("rigid_", "pdpi_"))})
CONTROLLER_SCHEMA = CONTROLLER_SCHEMA.with_live(LIVE_PARAMETERS)


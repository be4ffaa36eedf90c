# fjr — a template for your own arm: copy it, fill in every value marked ADAPT, and run
#
#     ros2 run fjr controller --ros-args --params-file my_arm.yaml
#
# next to your driver (examples/standin_driver.py plays one). Conventions (docs/interfaces.md
# "Conventions"): joint angles relative, zero along +x of the base frame, counter-clockwise;
# gravity along −y; q_m, q̇_m and τ on the link side of the gear (divide motor angles by the
# ratio N, τ_motor = τ / N, J_m = N² J_motor); point masses at the link tips; λ > 0 presses.
# The values below are the paper's two-link arm on the wall x = 1 m with config/tuned.yaml's
# law: the file runs as it is against examples/standin_driver.py (test/test_examples.py
# checks that the loop converges); every number here is yours to replace.
#
# Section order matters: the controller's section first, the shared /** section last (rcl
# keeps -p overrides under /** and applies sections in file order).

/**/controller:
  ros__parameters:
    use_sim_time: false                  # ADAPT: true only against a simulator that publishes /clock
    rate_hz: 1000.0                      # ADAPT: your driver's state rate (250–2000 Hz supported); WARN if the
                                         #   measured stamp period is more than 10 % off
    # --- what the controller believes about the arm (link side)
    link_mass_estimates: [1.2, 1.2]      # ADAPT: kg, each link's mass lumped at its tip (incl. the tool, for the last)
    joint_stiffness: [20.0, 20.0]        # ADAPT: N·m/rad, the joint springs K (torque on the link = K (q_m − q))
    rotor_inertia: [0.5, 0.5]            # ADAPT: kg·m², link side: N² × the motor's rotor inertia
    # --- the law (config/tuned.yaml's choices; gains per joint in joint_names order)
    nominal_acceleration: reference
    force_filter_orientation: auto       # the force filter pushes into the surface on either elbow branch
    angle_observer_hz: 0.05              # encoder noise: q̂, q̂_m from the velocities, corrected at 0.05 Hz
    force_measurement_filter_hz: 8.0     # F/T noise: λ through three lags at 8 Hz (0 = the measured λ)
    delta_weighted: true
    Lambda_lambda: [1.42]
    alpha: [1.31]
    dphi_bar: [0.123, 0.123]             # kg, bound on |link mass − estimate|: raise it if your estimates are worse
    dN_bar: [0.147, 0.147]
    dw_bar: [11.5, 11.5]
    rho_max: 10.8
    v_rho: 3.66
    # --- the task: q2d for the independent joint(s), λd for the contact (N, > 0 presses)
    reference:
      q2d:
        offset: [0.7853981633974483]     # ADAPT: rad, π/4 (the shoulder, the paper's)
        amplitude: [0.1308996938995747]  # rad, π/24
        omega: [3.141592653589793]       # rad/s
        phase: [0.0]
      lambda_d:
        offset: [5.0]                    # ADAPT: N
        amplitude: [1.0]
        omega: [3.141592653589793]
        phase: [0.0]
    start:
      blend_time_s: 1.0                  # references blended in from the measured state
    # --- limits and checks
    torque_limit: [200.0, 200.0]         # ADAPT: N·m, link side, at or below what your drives deliver
    torque_rate_limit: [20000.0, 20000.0]  # ADAPT: N·m/s
    max_constraint_residual: 0.01        # m: states farther from the configured surface are refused —
                                         #   calibrate lengths, joint zeros and the surface to better than this
    max_abs_force: 200.0                 # ADAPT: N, beyond your sensor's range is not a measurement
    wrench_max_age_s: 0.05               # s, when the sensor runs at its own rate
    state_timeout_s: 0.1                 # s without an accepted state → STALE (your driver brakes on its own)
    # --- the contact wrench (docs/interfaces.md "The contact wrench")
    wrench:
      base_frame: base                   # frame_id of a force already in the base frame
      sensor_frame: ft_sensor            # ADAPT: your wrist sensor's frame_id ("" if it publishes in base)
      sensor_angle: 0.0                  # ADAPT: rad, the sensor's x axis from the last link, counter-clockwise
      tool_mass: 0.0                     # ADAPT: kg between the sensor and the contact (its weight is removed)
      tare: false                        # true: tare at start (keep the end effector off contact), or set it live
      tare_samples: 100
    # --- topics (relative: a namespace -r __ns:=/my_arm applies)
    joint_states_topic: joint_states
    wrench_topic: contact_wrench
    command_topic: effort_controller/commands
/**:
  ros__parameters:
    # --- the robot description, shared by every node (fjr_plant/description.py)
    joint_names: [shoulder, elbow]       # ADAPT: link joints in joint_states, base to tip
    rotor_joint_names: [shoulder_rotor, elbow_rotor]   # ADAPT: the rotor (motor-side) joints, same order
    link_lengths: [1.0, 1.0]             # ADAPT: m, joint axis to joint axis (the last: to the contact point)
    gravity: 9.8                         # m/s², along −y of the base frame (0 if the arm moves in a horizontal plane)
    constraint:
      kind: line                         # ADAPT: line or circle (the surface is known exactly)
      normal_angle: 0.0                  # ADAPT: rad, the unit normal n = (cos, sin) pointing into the surface
      offset: 1.0                        # ADAPT: m, the surface n·x = offset (the wall x = 1 m)
      dependent_joints: [1]              # the joint that keeps the end effector on the surface (0-based): the elbow

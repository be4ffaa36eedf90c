# Parameters of the paper's §4 simulation (smooth_sliding_mode_fjr_2005, §4 "Simulation
# results"): a two-link planar arm with flexible joints pressing on the wall x = 1.
#
#   ros2 run fjr plant --ros-args --params-file config/paper.yaml
#
# Keys: `/**/plant` matches a node named `plant` in any namespace (rcl's wildcard).
# Nested mappings are the dotted parameter names (`constraint.kind`, ...), as declared in
# fjr_plant/plant_config.py (PLANT_SCHEMA), which also gives units and ranges.
# fjr_common.params.load_yaml_section reads this same file for the offline tools.

# The plant: the true robot (masses, stiffness, rotor inertia), its start and its timing.
/**/plant:
  ros__parameters:
    link_masses: [1.0, 1.0]                               # paper §4: m1 = m2 = 1 (kg), the true masses
    joint_stiffness: [20.0, 20.0]                         # paper §4: K = diag(20, 20) (N·m/rad)
    rotor_inertia: [0.5, 0.5]                             # paper §4: J_m = diag(0.5, 0.5) (kg·m²)
    initial:
      joint_positions: [0.5, -2.0]                        # paper §4: q2(0) = 0.5 is the shoulder; -2.0 ours: Newton guess for the elbow → −1.948, elbow down, the branch where the paper's law is stable (fjr_control/step1.py)
      independent_velocities: [0.0]                       # paper §4: q̇2(0) = 0
      rotor: static                                       # ours: the paper gives no rotor state; start at rest in equilibrium
      contact_force: [5.0]                                # ours: λ(0) = 5 N = λd(0) = 5 + sin(0) of paper §4
    rate_hz: 1000.0                                       # ours: 1 ms control period (the paper gives none)
    substeps: 4                                           # ours: 4 RK4 sub-steps per period (drift at round-off, test_simulator.py)
    timing_mode: lockstep                                 # ours: repeatable runs, the plant waits for each command

# The controller (fjr_control/controller_node.py; CONTROLLER_SCHEMA in fjr_control/controller_config.py).
# Joint-space gains are per joint in ordinary order [shoulder, elbow]; the paper writes
# them in its (q1, q2) = (elbow, shoulder) order.
/**/controller:
  ros__parameters:
    use_sim_time: true                                    # ours: the lockstep plant publishes /clock and stamps with sim time
    # nominal model (what the controller believes)
    link_mass_estimates: [1.2, 1.2]                       # paper §4: φ0, estimated masses 1.2 against the true 1 (kg)
    joint_stiffness: [20.0, 20.0]                         # paper §4: K = diag(20, 20) (N·m/rad), nominal
    rotor_inertia: [0.5, 0.5]                             # paper §4: J_m0 = diag(0.5, 0.5) (kg·m²), nominal
    # gains
    psi: [20.0, 20.0]                                     # paper §4: ψ = 20 I
    beta1: [35.0, 30.0]                                   # paper §4: β1 = diag(30, 35) in its (elbow, shoulder) order
    beta2: [5.0, 5.0]                                     # paper §4: β2 = 5 I
    Lambda: [20.0]                                        # paper §4: Λ = 20
    eta1: [0.001, 0.001]                                  # paper §4: η = 0.001
    eta2: [0.001, 0.001]                                  # paper §4: η = 0.001
    eta3: [0.001, 0.001]                                  # paper §4: η = 0.001
    eta4: [0.001, 0.001]                                  # paper §4: η = 0.001
    Lambda_lambda: [2.0]                                  # ours (study, bench/results/study.json): 10 rings at 1 kHz (torque TV 29 N·m/s), 2 is smooth (6.9) with λ̃ 9.8e-3 N
    alpha: [2.0]                                          # ours (study): force filter pole; 10 and 30 raise the [5,10] s force error 3-7×
    dphi_bar: [0.3, 0.3]                                  # ours (study): covers |Δφ| = 0.2 kg; 0.1 does not (e_p ×4), 0.6 gains nothing
    dN_bar: [1.0, 1.0]                                    # ours (study): bounds that cover the measured |ΔN| (≈ 8–100) make the 1 kHz torque chatter (TV ≥ 2400 N·m/s)
    dw_bar: [1.0, 1.0]                                    # ours (study): 1 to 300 change the errors by < 2 %
    u: 1.0                                                # ours: ρ(0) = 1, gentle robust terms at the start
    v_rho: 2.0                                            # ours: ρ = 1 + 4 tanh(2t/4) (smooth cap, step1.py) is within 1 % of ρ_max by 5 s; the study's nominal-only optimum 20 diverged with estimates 0.8 or one period of delay (bench_delay.py)
    rho_max: 5.0                                          # ours (study): smooth cap on ρ; 20 and above chatter or diverge at 1 kHz
    nominal_acceleration: model                           # ours: the paper's law (q̈2 of f0 from the reduced dynamics (6) with φ0; step2.py)
    delta_weighted: false                                 # ours: the paper's law (δ's tanh of E^T z̃2)
    force_filter_orientation: as_given                    # ours: Λ_λ as written; a wrong sign stops start-up (step1.py)
    # references
    reference:
      q2d:
        offset: [0.7853981633974483]                      # paper §4: q2d = π/4 + (π/24) sin(πt)
        amplitude: [0.1308996938995747]                   # paper §4: π/24
        omega: [3.141592653589793]                        # paper §4: π (rad/s)
        phase: [0.0]                                      # paper §4: no phase
      lambda_d:
        offset: [5.0]                                     # paper §4: λd = 5 + sin(πt) (N)
        amplitude: [1.0]                                  # paper §4: 1 N
        omega: [3.141592653589793]                        # paper §4: π (rad/s)
        phase: [0.0]                                      # paper §4: no phase
    start:
      blend_time_s: 0.0                                   # paper §4: the raw start (a step of the references at t = 0)

# The robot description (fjr_plant/description.py): one section read by every node — plant,
# controller and recorder (`/**` matches any node name). The constraint is known exactly
# (the paper's Assumption 2), and so are the link lengths.
# Last on purpose: rcl keeps `-p name:=value` overrides under `/**` and applies the sections in
# file order, so a `/**` section above the node sections would let them override `-p`.
/**:
  ros__parameters:
    joint_names: [shoulder, elbow]                        # paper §4: two links (names ours)
    rotor_joint_names: [shoulder_rotor, elbow_rotor]      # ours: names of the two rotors
    link_lengths: [1.0, 1.0]                              # paper §4: a1 = a2 = 1 (m)
    gravity: 9.8                                          # paper §4: g = 9.8 m/s²
    constraint:
      kind: line                                          # paper §4: the constraint x = 1 is a line
      normal_angle: 0.0                                   # paper §4: normal along +x (the wall x = 1)
      offset: 1.0                                         # paper §4: x = 1 (m)
      dependent_joints: [1]                               # paper §4: q1 (dependent) is the elbow, q2 the shoulder (docs/law.md §1)

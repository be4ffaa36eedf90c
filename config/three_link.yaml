# fjr — a three-link flexible-joint arm on the paper's wall x = 1 (n = 3, m = 1: two motion
# coordinates, the shoulder and the wrist; the elbow is the dependent joint). Ours, not the
# paper's; test/test_scenarios.py checks it offline and over ROS (lockstep).
#
# Arm: links 0.8 / 0.6 / 0.4 m (reach 1.8 m against the wall at 1 m), point masses 1.0 / 0.8 /
# 0.5 kg at the tips (tapering, as a real arm), the paper's joint stiffness 20 N·m/rad and rotor
# inertia 0.5 kg·m² at every joint, estimates 1.2× the true masses (the paper's 20 % error).
#
# Partition: the elbow is dependent. ∂σ/∂q_i = y_ee − y_(i−1), so the elbow's column
# A1 = a2 sin φ2 + a3 sin φ3 (links 2 and 3 both pointing down) is the largest; along the
# references A1 stays in −0.95…−0.86 and |A2/A1| ≤ 0.6 (the wrist alone, a3 sin φ3, would
# give a smaller A1 and a worse-conditioned Ω'). A1 < 0 with Λ_λ > 0: the force filter's
# orientation A1 Λ_λ < 0 holds (check_force_orientation: −0.95 at the start), elbow down
# (−1.687 rad at the start).
#
# References: shoulder as the paper's (π/4 + π/24 sin πt), wrist 0 + π/24 sin(πt + π/2) (the
# same amplitude and frequency, a quarter period out of phase). Start: shoulder 0.5 (as the
# paper), wrist −0.2 (0.33 rad from its reference at t = 0), blended in over 1 s.
#
# Law: config/tuned.yaml's open parameters, start blend and limits, but the paper's nominal
# field (nominal_acceleration: model), which converges here as the paper's law does on the
# paper's arm (config/paper_sane_start.yaml: 3.4e-3 rad, 9.8e-3 N over [5,10] s).
# tuned.yaml's `reference` diverges on this arm within 0.2 s, sampled and continuous alike, and
# for every variant tried (link masses 1/1/1 or 1/1/2, lengths 0.7/0.7/0.6 or 0.6/0.6/0.6, the
# wrist dependent, Λ = 5, β1 = 100, β2 = 20, ψ = 5, Λ_λ = 0.2, a 3 s blend). It is local, not
# the start: started on the reference it diverges too, and the continuous closed loop linearized
# (frozen time) at states of the converged `model` run has a pair at ≈ +20 ± 100j /s with
# `reference`, none with `model` (ψ_wrist ≤ 2 removes that pair there, but the run from the
# start still diverges). `reference` leaves −(∂z1d/∂q̇2) ṡ2 in ΔN, which depends on the true
# acceleration; it fails on the paper's two-link arm too once the elbow link is light
# (tuned.yaml with an elbow mass of 0.3 kg instead of 1 diverges).
# Measured (fjr-sim sampled, 10 s): [5,10] s max|e_p| 5.2e-3 rad, max|λ̃| 1.9e-2 N, peak |τ|
# 21.5 N·m, TV 6.1 / 2.2 / 1.3 N·m/s (the 200 N·m limit engages in the first 45 ms only).
/**/plant:
  ros__parameters:
    timing_mode: lockstep                       # bit-for-bit repeatable closed loop
    link_masses: [1.0, 0.8, 0.5]                # kg, true point masses at the link tips
    joint_stiffness: [20.0, 20.0, 20.0]         # N·m/rad, the paper's K per joint
    rotor_inertia: [0.5, 0.5, 0.5]              # kg·m², the paper's J_m per joint
    initial:
      joint_positions: [0.5, -2.0, -0.2]        # shoulder, (elbow: Newton guess → −1.687, elbow down), wrist
      independent_velocities: [0.0, 0.0]
      rotor: static                             # at rest, pressing with λ(0) = λd(0) = 5 N
      contact_force: [5.0]
      rotor_positions: [0.0, 0.0, 0.0]          # unused with rotor: static (one per joint)
      rotor_velocities: [0.0, 0.0, 0.0]
    disturbance:                                # none (one entry per joint)
      offset: [0.0, 0.0, 0.0]
      amplitude: [0.0, 0.0, 0.0]
      frequency_hz: [0.0, 0.0, 0.0]
      phase: [0.0, 0.0, 0.0]
/**/controller:
  ros__parameters:
    use_sim_time: true
    # nominal model
    link_mass_estimates: [1.2, 0.96, 0.6]       # 1.2× the true masses
    joint_stiffness: [20.0, 20.0, 20.0]
    rotor_inertia: [0.5, 0.5, 0.5]
    # gains: the paper's per joint (β1: the paper's shoulder 35 and elbow 30, the wrist as the elbow)
    psi: [20.0, 20.0, 20.0]
    beta1: [35.0, 30.0, 30.0]
    beta2: [5.0, 5.0, 5.0]
    Lambda: [20.0, 20.0]                        # per independent joint (shoulder, wrist)
    eta1: [0.001, 0.001, 0.001]
    eta2: [0.001, 0.001, 0.001]
    eta3: [0.001, 0.001, 0.001]
    eta4: [0.001, 0.001, 0.001]
    nominal_acceleration: model                 # the paper's f0 (tuned.yaml's `reference` diverges here, see above)
    # open parameters: config/tuned.yaml's, per joint
    v_rho: 2.0
    rho_max: 4.3
    dphi_bar: [0.3, 0.3, 0.3]
    dN_bar: [0.3, 0.3, 0.3]
    dw_bar: [1.0, 1.0, 1.0]
    adaptation_gain: [1.0, 1.0, 1.0]     # online mass adaptation (off here): per-link entries for three links
    link_mass_min: [0.1, 0.1, 0.1]
    link_mass_max: [10.0, 10.0, 10.0]
    Lambda_lambda: [1.0]
    alpha: [1.0]
    reference:
      q2d:                                      # [shoulder, wrist]
        offset: [0.7853981633974483, 0.0]
        amplitude: [0.1308996938995747, 0.1308996938995747]
        omega: [3.141592653589793, 3.141592653589793]
        phase: [0.0, 1.5707963267948966]
    start:
      blend_time_s: 1.0
    torque_limit: [200.0, 200.0, 200.0]         # N·m
    torque_rate_limit: [20000.0, 20000.0, 20000.0]  # N·m/s
    # the baselines' gains (kind: smooth_sliding_mode here, so unused): schema defaults, sized for
    # three joints / two independent joints as the schema requires
    rigid_kp: [4.0, 4.0]
    rigid_kd: [4.0, 4.0]
    rigid_deflection_damping: [0.0, 0.0, 0.0]
    pdpi_kp: [50.0, 50.0]
    pdpi_kd: [10.0, 10.0]
    pdpi_rotor_kp: [20.0, 20.0, 20.0]
    pdpi_rotor_kd: [5.0, 5.0, 5.0]

# The robot description (fjr_plant/description.py), read by plant, controller and recorder.
# Last on purpose: rcl keeps `-p name:=value` overrides under `/**` and applies the sections in
# file order, so a `/**` section above the node sections would let them override `-p`.
/**:
  ros__parameters:
    joint_names: [shoulder, elbow, wrist]
    rotor_joint_names: [shoulder_rotor, elbow_rotor, wrist_rotor]
    link_lengths: [0.8, 0.6, 0.4]               # m
    gravity: 9.8
    constraint:
      kind: line
      normal_angle: 0.0                         # the paper's wall x = 1
      offset: 1.0
      dependent_joints: [1]                     # the elbow (see above)

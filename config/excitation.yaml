# fjr — an excitation trajectory for fjr-identify (docs/identification.md): config/tuned.yaml
# (the same robot, law and gains) with references that move the arm and the force enough
# for link masses, joint stiffness and rotor inertia to be told apart. Record it, then identify:
#
#   fjr-sim config/excitation.yaml --mode sampled --duration 60 --out out     # or the ROS loop
#   fjr-identify out/excitation_sampled.npz --out out/identified.yaml
#
# Condition number of the fit (fjr-identify: the largest over the smallest contribution of a
# parameter to the torques): 28 on 20 s of this file, 35 on 60 s, against 79 for the paper's task
# (config/tuned.yaml) and 5.6e3 for a constant reference; fjr-identify refuses above 100
# (bench/results/identify.json). Each reference is one sine (the parameterization of
# reference.py): the shoulder's and the force's at different frequencies were enough, so the
# reference parameterization was not extended to sums of sines.
/**/plant:
  ros__parameters:
    timing_mode: lockstep                # bit-for-bit repeatable closed loop
    initial:
      joint_positions: [0.5, -2.0]       # paper q2(0)=0.5 (shoulder); elbow-down branch (see fjr_control/step1.py)
      rotor: static                      # ours: at rest, pressing with λ(0) = λd(0) = 5 N
      contact_force: [5.0]
/**/controller:
  ros__parameters:
    use_sim_time: true
    link_mass_estimates: [1.2, 1.2]      # paper: estimates 1.2 against true 1.0
    # --- named departures from the printed law (each an option, paper value in brackets)
    nominal_acceleration: reference      # [model] f0 uses q̈2d + Λ ė_p instead of M_⁻¹(…) with φ0 (step2.py); kept by the family tuning
    force_filter_orientation: auto       # [as_given] the sign of Λ_λ that presses into the surface, so the default holds on both elbow branches and every wall of the family
    angle_observer_hz: 0.05              # [0] the law gets q̂, q̂_m integrated from the measured velocities, corrected at 0.05 Hz
                                         #   (controller.py): with 1e-4 rad angle noise the torque TV was ≈ 1e4 N·m/s without it
    force_measurement_filter_hz: 8.0     # [0] λ through three lags at 8 Hz, exact in N0, w0 (step1.py); 0.05 N + 1e-4 rad noise:
                                         #   TV 85 N·m/s (1.2e4 with both options off); 5 Hz: TV 21 but 4 tasks of the family lost
    delta_weighted: true                 # [false] δ's tanh of E^T J_m0 K⁻¹ z̃2 (step3.py)
    # --- open parameters and the options above: the family study (bench/study_tasks.py --tune --select 8,
    #     bench/results/tuning.json; the same budget as every controller): bounded on 41 of 42 tasks (no
    #     controller holds 0.4 rad at 1.5 Hz); the previous paper-task choice (ρ_max 4.3, ΔN̄ 0.3,
    #     Λ_λ = α = 1) lost references at 1–1.5 Hz, 0.4 rad at 0.5 Hz and the wall at 1.6 m (torque limit held).
    #     Paper task: max |e_p| 3.7e-3 rad (previously 1.07e-3), max |λ̃| 3.0e-2 N (2.8e-3)
    Lambda_lambda: [1.42]
    alpha: [1.31]
    dphi_bar: [0.123, 0.123]             # below |Δφ| = 0.2 kg: ρ_max·Δφ̄ = 1.33; 0.16 with ρ_max 8 is 1.9× more accurate on the paper
                                         #   task but lost λd = 20 + 8 sin 4πt and the fast combination; 0.3 diverged on 38 tasks
    dN_bar: [0.147, 0.147]
    dw_bar: [11.5, 11.5]
    rho_max: 10.8                        # [uncapped]
    v_rho: 3.66
    # --- sane start (ours): reference and backstepping errors blended from the measured state
    start:
      blend_time_s: 1.0
    torque_limit: [200.0, 200.0]         # N·m
    torque_rate_limit: [20000.0, 20000.0]  # N·m/s
    # --- the excitation (ours): shoulder 0.3 rad at 0.4 Hz (the paper's: π/24 at 0.5 Hz), force
    #     5 ± 2 N at 0.7 Hz (the paper's: ± 1 N at 0.5 Hz); both inside the task family's tested range
    #     (bench/tasks.py: up to 0.4 rad at 0.5 Hz, λd amplitude 40 % of the offset, up to 2 Hz)
    reference:
      q2d:
        offset: [0.7853981633974483]     # π/4
        amplitude: [0.3]
        omega: [2.5132741228718345]      # 2π · 0.4 Hz
        phase: [0.0]
      lambda_d:
        offset: [5.0]
        amplitude: [2.0]
        omega: [4.39822971502571]        # 2π · 0.7 Hz
        phase: [0.0]

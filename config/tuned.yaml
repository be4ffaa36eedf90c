# fjr — the paper's scenario with our named improvements over the printed law
# (measured against config/paper.yaml in README "Tracking"; study: bench/study.py).
# Plant: the paper's §4 robot (as config/paper.yaml).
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
    nominal_acceleration: reference      # [model] f0 uses q̈2d + Λ ė_p instead of M_⁻¹(…) with φ0 (step2.py)
    rho_max: 3.5                         # [uncapped] cap on ρ; the sweep's smooth optimum
    dN_bar: [0.3, 0.3]                   # [open] ΔN̄; larger bounds make the 1 kHz torque chatter
    dw_bar: [1.0, 1.0]                   # [open]
    # --- sane start (ours): reference and backstepping errors blended from the measured state
    start:
      blend_time_s: 1.0
    torque_limit: [200.0, 200.0]         # N·m
    torque_rate_limit: [20000.0, 20000.0]  # N·m/s

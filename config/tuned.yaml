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
    # --- open parameters, chosen by bench/study.py --base nominal_acceleration=reference --fine
    #     (bench/results/study_reference.json) and a last probe of ρ_max
    v_rho: 2.0                           # initial slope of the smoothly capped ρ (step1.py), within 1 % of ρ_max by 5 s; 20
                                         #   (the nominal-only optimum) diverged with estimates 0.8; 1–3 keep every robustness case
    rho_max: 4.3                         # [uncapped] below the chatter cliff at ρ·Δφ̄ ≈ 1.4–1.5 (ρ_max 4.6: 1.01e-3 rad but
                                         #   1 % from the cliff; 5.0: TV 110 N·m/s; Δφ̄ 0.45 at ρ 4.3 diverges)
    dphi_bar: [0.3, 0.3]                 # covers |Δφ| = 0.2 kg
    dN_bar: [0.3, 0.3]                   # larger bounds make the 1 kHz torque chatter
    dw_bar: [1.0, 1.0]
    Lambda_lambda: [1.0]                 # smaller force-filter gain: less λ̇ in ΔN, λ̃ 2.8e-3 N
    alpha: [1.0]
    # --- sane start (ours): reference and backstepping errors blended from the measured state
    start:
      blend_time_s: 1.0
    torque_limit: [200.0, 200.0]         # N·m
    torque_rate_limit: [20000.0, 20000.0]  # N·m/s

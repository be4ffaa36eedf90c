# fjr — config/tuned.yaml with online link-mass adaptation on (docs/adaptation.md). Everything else
# is tuned.yaml's; the robust bound Δφ̄ is sized to what adaptation leaves. Measured (fjr-sim sampled,
# paper task, [5, 10] s): see docs/adaptation.md §5.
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
    link_mass_estimates: [1.2, 1.2]      # paper: estimates 1.2 against true 1.0 — the start of φ̂
    # --- online mass adaptation (ours): φ̂̇ = Proj Γ Yᵀ T s in [link_mass_min, link_mass_max]
    adaptation: true
    adaptation_gain: [1.0, 1.0]          # Γ: 0.2 left φ̂ 5.7 % off at 10 s; 2 is as smooth
    link_mass_min: [0.5, 0.5]            # kg: the box the projection keeps φ̂ in
    link_mass_max: [2.0, 2.0]
    dphi_bar: [0.02, 0.02]               # what adaptation leaves (tuned.yaml 0.123 against |Δφ| = 0.2); with
                                         #   0.123 and Γ = 1 the 1 kHz torque chattered (TV 3.7e3 N·m/s)
    # --- as config/tuned.yaml
    nominal_acceleration: reference
    force_filter_orientation: auto
    angle_observer_hz: 0.05
    force_measurement_filter_hz: 8.0
    delta_weighted: true
    Lambda_lambda: [1.42]
    alpha: [1.31]
    dN_bar: [0.147, 0.147]
    dw_bar: [11.5, 11.5]
    rho_max: 10.8
    v_rho: 3.66
    start:
      blend_time_s: 1.0
    torque_limit: [200.0, 200.0]         # N·m
    torque_rate_limit: [20000.0, 20000.0]  # N·m/s

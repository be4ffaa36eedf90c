# fjr — the paper's two-link arm on a circle: the end effector presses on the outside of a
# drum of radius 0.5 m centred at (1.5, 0), whose rim passes through (1, 0), the point
# where it is tangent to the paper's wall x = 1 (README "Tracking"; test/test_scenarios.py).
#
# Why outside: a convex workpiece (a pipe, a drum) is the usual task for a tool pressing
# from outside, and along the paper's shoulder reference (π/4 ± π/24) the contact normal
# turns by about 48° (end effector from (1.27, −0.44) to (1.02, −0.12)): λ from the wrench
# really depends on the contact point (a fixed normal would be off by up to 1 − cos 48° ≈ 33 %).
# On the elbow-down branch A1 = ∂σ/∂q_elbow stays in −1.00…−0.77 (the wall's: −0.99…−0.92),
# so the force filter's orientation A1 Λ_λ < 0 holds with the tuned Λ_λ > 0 as given, and the
# partition q_elbow = Ω(q_shoulder) is well conditioned (|A2/A1| ≤ 1.71).
# Measured (fjr-sim sampled, 10 s; test/test_scenarios.py): [5,10] s max|e_p| 1.10e-3 rad,
# max|λ̃| 5.4e-3 N, peak |τ| 24.8 N·m, TV 8.4 / 3.6 N·m/s (tuned.yaml on the wall: 1.07e-3 rad,
# 2.8e-3 N, 21.4 N·m, 7.0 / 2.5 N·m/s).
#
# Everything else is config/tuned.yaml: the paper's §4 robot (schema defaults), the law's
# named improvements (start blend, limits, nominal_acceleration: reference) and its open
# parameters, unchanged — none needed retuning for the circle.

/**/plant:
  ros__parameters:
    timing_mode: lockstep                # bit-for-bit repeatable closed loop
    initial:
      joint_positions: [0.5, -2.0]       # paper q2(0) = 0.5 (shoulder); guess −2.0 → elbow −1.672, elbow down
      rotor: static                      # ours: at rest, pressing with λ(0) = λd(0) = 5 N
      contact_force: [5.0]
/**/controller:
  ros__parameters:
    use_sim_time: true
    link_mass_estimates: [1.2, 1.2]      # paper: estimates 1.2 against true 1.0
    # --- named departures from the printed law, as config/tuned.yaml
    nominal_acceleration: reference      # [model] f0 uses q̈2d + Λ ė_p (step2.py)
    # --- open parameters: config/tuned.yaml's
    v_rho: 2.0
    rho_max: 4.3
    dphi_bar: [0.3, 0.3]
    dN_bar: [0.3, 0.3]
    dw_bar: [1.0, 1.0]
    Lambda_lambda: [1.0]
    alpha: [1.0]
    start:
      blend_time_s: 1.0
    torque_limit: [200.0, 200.0]         # N·m
    torque_rate_limit: [20000.0, 20000.0]  # N·m/s

# The robot description (fjr_plant/description.py), read by plant, controller and recorder:
# the paper's arm (schema defaults) on the circle, known exactly (Assumption 2).
# Last on purpose: rcl keeps `-p name:=value` overrides under `/**` and applies the sections in
# file order, so a `/**` section above the node sections would let them override `-p`.
/**:
  ros__parameters:
    constraint:
      kind: circle                       # ours: σ = s (r² − |x − c|²)/(2r), constraint.py
      center: [1.5, 0.0]                 # m; the rim passes through the wall's (1, 0)
      radius: 0.5                        # m; curvature 2 /m
      side: outside                      # the robot outside the disc, pressing inward (see above)
      dependent_joints: [1]              # the elbow, as the paper's

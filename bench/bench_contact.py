"""Cost of the contact models, and the demo trajectory: the arm reaching the wall.

    python bench/bench_contact.py            # ~1 min; prints, writes bench/results/contact.json
    python bench/bench_contact.py --quick    # fewer periods (smoke test)

Plant: config/tuned.yaml's plant section (the paper's arm, wall x = 1, 1 kHz, 4 RK4
sub-steps), the contact model and start per case (docs/contact.md). Torque held constant:
τ = K(q_m(0) − q(0)) + Jᵀ(q(0)) F, the static spring torque at the start plus the joint torque
of a Cartesian force F on the tip (F = (5, 0) N pushes toward the wall).

* Cost: each ``step()`` timed alone (perf_counter_ns) over the run → median, p99 µs per
  period; and ``outputs()`` (what a plant node adds per period) the same way.
* Demo: the arm at rest 5 cm off the wall (σ = 0.05 m, rotors static holding it against
  gravity), pushed with F = (5, 0) N, unilateral, e = 0 and e = 0.5, 3 s: time to the first
  impact, its normal velocity and impulse, all events, and the energy balance
  E(T) − E(0) − ∫τ·q̇_m dt = Σ ΔT_impacts (frictionless: the impacts are the only loss;
  the rotor work of a constant τ is τ·(q_m(T) − q_m(0))).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # repo root: fjr_plant, bench

from bench.common import env_info, write_results
from fjr_common.params import load_yaml_section
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant

TUNED = Path(__file__).resolve().parent.parent / "config" / "tuned.yaml"


def plant_values(**over) -> dict:
    return PLANT_SCHEMA.validate({**load_yaml_section(TUNED, "plant"), **over})


def off_wall(gap: float, **over) -> dict:
    q1 = load_yaml_section(TUNED, "plant").get("initial.joint_positions", [0.5, -2.0])[0]
    q2 = brentq(lambda q2: np.cos(q1) + np.cos(q1 + q2) - (1.0 - gap), -2.6, -1.3)
    return plant_values(**{"contact.model": "unilateral", "initial.placement": "free",
                           "initial.joint_positions": [q1, q2], "initial.contact_force": [0.0], **over})


def torque(pl, force) -> np.ndarray:
    o = pl.sim.outputs()
    q = o.q
    J = np.array([[-np.sin(q[0]) - np.sin(q[0] + q[1]), -np.sin(q[0] + q[1])],
                  [np.cos(q[0]) + np.cos(q[0] + q[1]), np.cos(q[0] + q[1])]])
    return np.asarray(pl.values["joint_stiffness"]) * (o.qm - o.q) + J.T @ np.asarray(force, float)


CASES = {
    "bilateral, pressed": (lambda: plant_values(), (0.0, 0.0)),
    "unilateral, pressed (slide)": (lambda: plant_values(**{"contact.model": "unilateral"}), (0.0, 0.0)),
    "unilateral, flight": (lambda: off_wall(0.05), (0.0, 0.0)),
    "unilateral, demo (flight, impacts, contact)": (lambda: off_wall(0.05), (5.0, 0.0)),
    "unilateral + coulomb μ=0.3, stick–slip": (
        lambda: plant_values(**{"contact.model": "unilateral", "contact.friction": "coulomb",
                                "contact.friction_coefficient": 0.3, "initial.independent_velocities": [-0.3],
                                "initial.contact_force": [15.0]}), (10.0, 7.5)),
    "unilateral + tanh μ=0.3": (
        lambda: plant_values(**{"contact.model": "unilateral", "contact.friction": "tanh",
                                "contact.friction_coefficient": 0.3, "contact.friction_velocity": 0.01,
                                "initial.independent_velocities": [-0.3], "initial.contact_force": [15.0]}),
        (10.0, 7.5)),
    "compliant Kelvin–Voigt k=1e5, c=100": (lambda: off_wall(0.02, **{"contact.model": "compliant"}), (5.0, 0.0)),
    "compliant Hunt–Crossley": (lambda: off_wall(0.02, **{"contact.model": "compliant",
                                                          "contact.compliant_law": "hunt_crossley",
                                                          "contact.damping": 1e4}), (5.0, 0.0)),
}


def cost(values: dict, force, periods: int) -> dict:
    pl = build_plant(values)
    sim = pl.sim
    tau = torque(pl, force)
    step_ns = np.empty(periods)
    out_ns = np.empty(periods)
    modes = set()
    for k in range(periods):
        t0 = time.perf_counter_ns()
        sim.step(tau)
        t1 = time.perf_counter_ns()
        o = sim.outputs()
        t2 = time.perf_counter_ns()
        step_ns[k], out_ns[k] = t1 - t0, t2 - t1
        modes.add(o.mode)
    events = getattr(sim, "events", ())
    return {"periods": periods, "step_us_median": float(np.median(step_ns) / 1e3),
            "step_us_p99": float(np.percentile(step_ns, 99) / 1e3), "step_us_max": float(step_ns.max() / 1e3),
            "outputs_us_median": float(np.median(out_ns) / 1e3), "modes": sorted(modes),
            "events": len(events)}


def demo(e: float, seconds: float) -> dict:
    pl = build_plant(off_wall(0.05, **{"contact.restitution": e}))
    sim = pl.sim
    tau = torque(pl, (5.0, 0.0))
    o0 = sim.outputs()
    for _ in range(int(round(seconds / sim.dt))):
        sim.step(tau)
    o = sim.outputs()
    evs = list(sim.events)
    imp = [ev for ev in evs if ev.kind in ("impact", "graze")]
    first = imp[0]
    work = float(tau @ (o.qm - o0.qm))
    losses = float(sum(ev.kinetic_energy_change for ev in imp))
    balance = o.energy - o0.energy - work
    return {"restitution": e, "seconds": seconds, "time_to_first_impact_s": first.t,
            "first_impact_normal_velocity_m_s": first.normal_velocity, "first_impact_impulse_Ns": first.impulse,
            "peak_impulse_Ns": max(ev.impulse for ev in imp), "impacts": len(imp),
            "events": [(round(ev.t, 9), ev.kind) for ev in evs][:40],
            "energy_change_J": o.energy - o0.energy, "rotor_work_J": work, "impact_losses_J": losses,
            "energy_balance_residual_J": balance - losses, "final_mode": o.mode}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    periods = 500 if a.quick else 3000
    res = {"env": env_info(), "config": str(TUNED.name), "cost": {}, "demo": []}
    for name, (vals, force) in CASES.items():
        r = cost(vals(), force, periods)
        res["cost"][name] = r
        print(f"{name:<46} step {r['step_us_median']:7.1f} µs (p99 {r['step_us_p99']:7.1f}), "
              f"outputs {r['outputs_us_median']:5.1f} µs, modes {r['modes']}, {r['events']} events")
    for e in (0.0, 0.5):
        d = demo(e, 3.0)
        res["demo"].append(d)
        print(f"demo e={e}: first impact at {d['time_to_first_impact_s']:.6f} s, σ̇⁻ "
              f"{d['first_impact_normal_velocity_m_s']:.4f} m/s, Λ {d['first_impact_impulse_Ns']:.4f} N·s "
              f"(peak {d['peak_impulse_Ns']:.4f}); {d['impacts']} impacts in {d['seconds']} s; "
              f"ΔE {d['energy_change_J']:.6f} J = rotor work {d['rotor_work_J']:.6f} J + impact losses "
              f"{d['impact_losses_J']:.6f} J + residual {d['energy_balance_residual_J']:.2e} J; "
              f"final mode {d['final_mode']}")
        print("   events:", d["events"][:12])
    if not a.quick:
        print("wrote", write_results("contact", res))
    return 0


if __name__ == "__main__":
    sys.exit(main())

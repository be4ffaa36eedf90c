"""Robustness of both configs to model errors and a disturbance (issue #3 §5), rerunnable.

    python bench/bench_robustness.py     # ~1 min; writes bench/results/robustness_configs.json

The paper scenario at 1 kHz sampled (fjr_control.sim.run_sampled, 10 s), worst errors
over [5, 10] s, for the paper's law with a safe start and for config/tuned.yaml:
mass estimates 0.8 and 1.2, the stiffness model 10 % off either way, the rotor
inertia model 10 % off either way, a bounded sinusoidal τ_d. (test/test_closed_loop.py
asserts the paper-law cases and writes bench/results/robustness.json.)
"""

import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import env_info, write_results  # noqa: E402

from fjr_control.sim import load_config, run_sampled  # noqa: E402

CONFIGS = ("config/paper_sane_start.yaml", "config/tuned.yaml")
CASES = {
    "nominal (estimates 1.2)": ({}, {}),
    "estimates 0.8": ({}, {"link_mass_estimates": [0.8, 0.8]}),
    "stiffness model 22 (plant 20)": ({}, {"joint_stiffness": [22.0, 22.0]}),
    "stiffness plant 18 (model 20)": ({"joint_stiffness": [18.0, 18.0]}, {}),
    "rotor inertia model 0.55 (plant 0.5)": ({}, {"rotor_inertia": [0.55, 0.55]}),
    "rotor inertia model 0.45 (plant 0.5)": ({}, {"rotor_inertia": [0.45, 0.45]}),
    "τ_d 0.5 N·m at 1 Hz": ({"disturbance.amplitude": [0.5, 0.5], "disturbance.frequency_hz": [1.0, 1.0]}, {}),
}


def one(job):
    cfg, case = job
    po, co = CASES[case]
    pv, cv = load_config(cfg, {"plant": po, "controller": co})
    _, s = run_sampled(pv, cv, 10.0)
    w = s["[5,10]"]
    return {"config": cfg, "case": case, "max_abs_position_error_rad": w["max_abs_position_error_rad"],
            "max_abs_force_error_N": w["max_abs_force_error_N"],
            "torque_tv_max_Nm_per_s": max(w["torque_total_variation_Nm_per_s"]),
            "peak_abs_torque_Nm_0_10": s["[0,10]"]["peak_abs_torque_Nm"]}


def main():
    jobs = [(c, k) for c in CONFIGS for k in CASES]
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(one, jobs))
    print(f"{'case':<38} {'config':<28} {'max|e_p| rad':>12} {'max|λ̃| N':>10} {'TV N·m/s':>9} {'peak τ':>7}")
    for r in rows:
        print(f"{r['case']:<38} {r['config']:<28} {r['max_abs_position_error_rad']:>12.3e} "
              f"{r['max_abs_force_error_N']:>10.2e} {r['torque_tv_max_Nm_per_s']:>9.1f} {r['peak_abs_torque_Nm_0_10']:>7.0f}")
    write_results("robustness_configs", {"benchmark": "robustness_configs", "environment": env_info(),
                                         "window_s": [5.0, 10.0], "rows": rows})


if __name__ == "__main__":
    main()

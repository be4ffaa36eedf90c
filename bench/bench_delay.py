"""Tolerance of the closed loop to what a realtime loop adds: delay, skipped answers, rate.

    python bench/bench_delay.py     # ~1 min; writes bench/results/delay.json

Offline (fjr_control.sim.run_sampled, 10 s, paper scenario): the command computed at
sample k applied over period k + d (a realtime plant applies the answer to state k
one tick late: d = 1), answers to only every a-th state (an overloaded controller),
and a 500 Hz loop. Reports the [5, 10] s worst errors and the torque total variation.
"""

import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import env_info, write_results

from fjr_control.sim import load_config, run_sampled

CONFIGS = ("config/paper_sane_start.yaml", "config/tuned.yaml")
CASES = ((0, 1, 1000.0), (1, 1, 1000.0), (2, 1, 1000.0), (1, 2, 1000.0), (1, 1, 500.0))


def one(job):
    cfg, d, a, rate = job
    pv, cv = load_config(cfg, {"plant": {"rate_hz": rate}})
    row = {"config": cfg, "delay_periods": d, "answer_every": a, "rate_hz": rate}
    try:
        _, s = run_sampled(pv, cv, 10.0, delay_periods=d, answer_every=a)
    except FloatingPointError as e:
        return {**row, "diverged": True, "error": str(e)}
    w = s["[5,10]"]
    diverged = w["max_abs_position_error_rad"] > 0.1
    return {**row, "diverged": diverged, "max_abs_position_error_rad": w["max_abs_position_error_rad"],
            "max_abs_force_error_N": w["max_abs_force_error_N"],
            "torque_tv_max_Nm_per_s": max(w["torque_total_variation_Nm_per_s"])}


def main():
    jobs = [(c, d, a, r) for c in CONFIGS for (d, a, r) in CASES]
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(one, jobs))
    print(f"{'config':<28} {'delay':>5} {'every':>5} {'rate':>6} {'max|e_p| rad':>13} {'max|λ̃| N':>10} {'TV N·m/s':>9}")
    for r in rows:
        if r["diverged"]:
            print(f"{r['config']:<28} {r['delay_periods']:>5} {r['answer_every']:>5} {r['rate_hz']:>6.0f}   diverges")
        else:
            print(f"{r['config']:<28} {r['delay_periods']:>5} {r['answer_every']:>5} {r['rate_hz']:>6.0f} "
                  f"{r['max_abs_position_error_rad']:>13.3e} {r['max_abs_force_error_N']:>10.2e} "
                  f"{r['torque_tv_max_Nm_per_s']:>9.1f}")
    write_results("delay", {"benchmark": "delay", "environment": env_info(), "window_s": [5.0, 10.0], "rows": rows})


if __name__ == "__main__":
    main()

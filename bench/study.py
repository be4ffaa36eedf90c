"""Study of the parameters the paper leaves open (control_law.md §6), rerunnable.

    python bench/study.py [--quick] [--config config/paper_sane_start.yaml]

Sweeps, on the paper scenario at 1 kHz sampled control (fjr_control.sim.run_sampled,
10 s), the robust-term bounds ΔN̄, Δw̄ and Δφ̄, the gain schedule ρ = min(u + v_ρ t,
ρ_max), and the force filter Λ_λ, α; records for each the worst position and force
errors over [5, 10] s and the torque total variation (smoothness) there. Writes
``bench/results/study.json`` and prints the Pareto-best rows that meet the
smoothness budget (TV ≤ 10 N·m/s per joint).

Stages (each starts from the best of the previous one, so the study stays small):
  1. ρ schedule × ΔN̄ × Δw̄          2. Λ_λ × α          3. Δφ̄
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fjr_control.sim import load_config, run_sampled  # noqa: E402

TV_BUDGET = 10.0


def evaluate(args):
    config, overrides = args
    try:
        pv, cv = load_config(config, {"controller": overrides})
        _, s = run_sampled(pv, cv, 10.0)
        w = s["[5,10]"]
        return {**overrides, "max_e_p": w["max_abs_position_error_rad"], "max_e_lam": w["max_abs_force_error_N"],
                "tv_max": max(w["torque_total_variation_Nm_per_s"]), "peak_tau_5_10": w["peak_abs_torque_Nm"],
                "peak_tau_all": s["[0,10]"]["peak_abs_torque_Nm"], "ok": True}
    except Exception as e:  # a diverging combination is a result too
        return {**overrides, "ok": False, "error": f"{type(e).__name__}: {e}"[:200]}


def score(r):
    """Lower is better: errors relative to the targets (1e-3 rad, 1e-2 N); smoothness as a gate."""
    if not r["ok"] or not np.isfinite(r["max_e_p"]):
        return np.inf
    penalty = 0.0 if r["tv_max"] <= TV_BUDGET else 10.0 * r["tv_max"] / TV_BUDGET
    return max(r["max_e_p"] / 1e-3, r["max_e_lam"] / 1e-2) + penalty


def sweep(config, base, grid, pool):
    keys = list(grid)
    combos = [dict(base, **dict(zip(keys, vals))) for vals in itertools.product(*grid.values())]
    return list(pool.map(evaluate, [(config, c) for c in combos]))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="config/paper_sane_start.yaml")
    ap.add_argument("--quick", action="store_true", help="a smaller grid")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--base", action="append", default=[], metavar="PARAM=YAML",
                    help="controller override held through the study, e.g. nominal_acceleration=reference")
    ap.add_argument("--fine", action="store_true",
                    help="add a final stage refining ρ_max, ΔN̄, Λ_λ, α, Δφ̄ around the chosen point")
    ap.add_argument("--out", default="bench/results/study.json")
    a = ap.parse_args()
    t0 = time.time()
    import yaml
    results = []
    base: dict = {}
    for item in a.base:
        k, _, v = item.partition("=")
        base[k] = yaml.safe_load(v)
    with ProcessPoolExecutor(a.workers) as pool:
        if a.quick:
            g1 = {"v_rho": [1.0, 20.0], "rho_max": [10.0, 50.0], "dN_bar": [[1.0, 1.0], [20.0, 20.0]],
                  "dw_bar": [[1.0, 1.0], [50.0, 50.0]]}
        else:
            g1 = {"v_rho": [1.0, 20.0], "rho_max": [5.0, 20.0, 50.0, 100.0],
                  "dN_bar": [[1.0, 1.0], [5.0, 5.0], [20.0, 20.0], [100.0, 100.0]],
                  "dw_bar": [[1.0, 1.0], [10.0, 10.0], [100.0, 100.0]]}
        r1 = sweep(a.config, base, g1, pool)
        results += [dict(r, stage=1) for r in r1]
        base.update({k: min(r1, key=score)[k] for k in g1})
        g2 = {"Lambda_lambda": [[2.0], [5.0], [10.0], [20.0], [40.0]], "alpha": [[2.0], [10.0], [30.0]]}
        if a.quick:
            g2 = {"Lambda_lambda": [[5.0], [10.0], [20.0]], "alpha": [[10.0]]}
        r2 = sweep(a.config, base, g2, pool)
        results += [dict(r, stage=2) for r in r2]
        base.update({k: min(r2, key=score)[k] for k in g2})
        g3 = {"dphi_bar": [[0.1, 0.1], [0.3, 0.3], [0.6, 0.6]]}
        r3 = sweep(a.config, base, g3, pool)
        results += [dict(r, stage=3) for r in r3]
        base.update({k: min(r3, key=score)[k] for k in g3})
        if a.fine:
            rm = base["rho_max"]
            g4 = {"rho_max": sorted({rm * f for f in (0.6, 0.8, 1.0, 1.2, 1.4)}),
                  "dN_bar": [[x, x] for x in (0.1, 0.3, 1.0)],
                  "Lambda_lambda": [[x] for x in (1.0, 2.0, 3.0)], "alpha": [[x] for x in (1.0, 2.0, 4.0)],
                  "dphi_bar": [[x, x] for x in (0.2, 0.3, 0.5)]}
            r4 = sweep(a.config, base, g4, pool)
            results += [dict(r, stage=4) for r in r4]
            base.update({k: min(r4, key=score)[k] for k in g4})
    best = min(results, key=score)
    out = {"config": a.config, "tv_budget_Nm_per_s": TV_BUDGET, "targets": {"e_p_rad": 1e-3, "e_lam_N": 1e-2},
           "best": best, "chosen": base, "runs": results, "wall_time_s": time.time() - t0}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    ok = sorted([r for r in results if r["ok"]], key=score)[:12]
    print(f"{len(results)} runs in {out['wall_time_s']:.0f} s; best (score = max(e_p/1e-3, e_λ/1e-2), "
          f"TV budget {TV_BUDGET} N·m/s):")
    for r in ok:
        params = {k: v for k, v in r.items() if k not in ("max_e_p", "max_e_lam", "tv_max", "peak_tau_5_10",
                                                          "peak_tau_all", "ok", "stage")}
        print(f"  e_p {r['max_e_p']:.2e}  e_λ {r['max_e_lam']:.2e}  TV {r['tv_max']:7.2f}  {params}")
    print("chosen:", base)


if __name__ == "__main__":
    main()

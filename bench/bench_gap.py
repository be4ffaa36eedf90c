"""How long a gap in the controller's inputs the law rides through: the tolerance behind
``max_input_gap_s``.

The sampled closed loop (``fjr-sim``'s plant and SampledController) with the controller
silent for G ms at t = 5 s — the plant holds the last command for 3 periods, then brakes, as
the plant node's command watchdog does — then resumed either integrating across the gap (the
stamp difference) or re-started from the measured state through the start blend. Printed and
written to bench/results/gap.json: the peak |τ| after the gap, the saturated time, and the
tracking over [gap end + 2 s, 9 s].

    python bench/bench_gap.py [--config config/tuned.yaml]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from bench.common import write_results
from fjr_control.controller import SampledController
from fjr_control.sim import _prepare, load_config

GAPS_MS = (0, 5, 10, 20, 50, 100, 200, 500, 1000)
WATCHDOG_PERIODS = 3          # the plant's command_timeout_periods default


def run(pv: dict, cv: dict, gap_ms: float, restart: bool, *, t_gap: float = 5.0, T: float = 9.0) -> dict:
    plant, ctrl = _prepare(pv, cv)
    sim, sc = plant.sim, SampledController(ctrl)
    ind = plant.partition.independent
    dt = sim.dt
    kg, G = round(t_gap / dt), round(gap_ms * 1e-3 / dt)
    held = plant.safe_torque()
    e_max = l_max = tau_max = 0.0
    run_at_limit = longest_at_limit = 0
    for k in range(round(T / dt)):
        o = sim.outputs()
        if kg <= k < kg + G:
            sim.step(held if k - kg < WATCHDOG_PERIODS else plant.safe_torque())
            continue
        if k == kg + G and restart and G:
            sc.reset()
        sc.q[:], sc.q2dot[:], sc.qm[:], sc.qmd[:], sc.lam[:] = o.q, o.qd[ind], o.qm, o.qmd, o.lam
        tau = sc.answer(round(o.t * 1e9))
        if tau is None or not np.isfinite(o.q).all() or np.abs(o.q).max() > 50:
            return {"diverged": True}
        held = tau.copy()
        if k >= kg + G:
            tau_max = max(tau_max, float(np.abs(tau).max()))
            at = bool(np.any(np.abs(tau) >= ctrl.torque_limit))
            run_at_limit = run_at_limit + 1 if at else 0
            longest_at_limit = max(longest_at_limit, run_at_limit)
            if o.t >= t_gap + gap_ms * 1e-3 + 2.0:
                e_max = max(e_max, float(np.abs(sc.out["e_p"]).max()))
                l_max = max(l_max, float(np.abs(sc.out["lam_tilde"]).max()))
        sim.step(tau)
    return {"diverged": False, "peak_tau_after_gap": tau_max, "held_at_limit_s": longest_at_limit * dt,
            "max_abs_e_p": e_max, "max_abs_lambda_tilde": l_max}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(Path(__file__).resolve().parents[1] / "config" / "tuned.yaml"))
    args = ap.parse_args()
    pv, cv = load_config(args.config)
    rows = []
    print(f"{'gap ms':>7} | {'ride through: peak |τ|':>22} {'at limit s':>10} {'|e_p|':>9} | "
          f"{'re-start: peak |τ|':>18} {'at limit s':>10} {'|e_p|':>9}")
    for g in GAPS_MS:
        a, b = run(pv, cv, g, False), run(pv, cv, g, True)
        rows.append({"gap_ms": g, "ride_through": a, "restart": b})

        def cells(r):
            if r["diverged"]:
                return f"{'diverged':>22} {'':>10} {'':>9}"
            return f"{r['peak_tau_after_gap']:22.1f} {r['held_at_limit_s']:10.3f} {r['max_abs_e_p']:9.2e}"
        print(f"{g:7d} | {cells(a)} | {cells(b)}", flush=True)
    path = write_results("gap", {"config": args.config, "rows": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

"""Cost of the control law per step, next to baselines, and fjr-sim's wall time.

    python bench/bench_controller.py           # prints a summary, writes bench/results/controller.json
    python bench/bench_controller.py --quick   # fewer calls and one repeat (smoke test)

States: every sample of a real closed-loop trajectory — fjr-sim's sampled run of the
10 s paper scenario (config/paper_sane_start.yaml if present, else the schemas'
defaults with its sane-start keys): X = (q, q̇2, q_m, q̇_m, λ, e_λ) and t at 1 kHz,
10 001 states, cycled through for ≥ 10⁴ calls per variant. Measured, all in this one
process, each call timed on its own (perf_counter_ns):

* ``SmoothSlidingModeLaw.compute`` — the generated C of the whole three-step law
  (N0, w0 by AD included) through ctypes, inputs copied into fixed buffers;
* the same plus ``Controller.limit`` (saturation and rate limit), i.e. one control
  step as fjr-sim's sampled loop and the controller node do it;
* baseline (a): the same law through CasADi's own ``Function`` call (``law.function(X,
  t, θ, p0)`` with numpy arguments: CasADi's virtual machine, DM conversion);
* baseline (b): a trivial numpy PD law ``τ = Kp (q_ref − q_m) − Kd q̇_m`` on the same
  arrays — the floor of "a few numpy operations per step" from Python;
* fjr-sim itself: ``run_sampled`` and ``run_continuous`` on the 10 s scenario, wall
  time (median over repeats) and real-time factor; ``run_continuous`` evaluates the
  law in every RK4 stage (50 stages of 20 µs per 1 ms period, generated C), and its
  build (the closed loop's code generation, cached by hash after the first run) is
  reported separately from the loop.

Ratios are medians over medians. No BLAS in the hot path (one generated C function),
so thread-count variables do not matter; they are only recorded (env_info).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # repo root: fjr_control, bench

import numpy as np

from bench.common import fmt_ns, now_ns, summarize, time_calls, write_results
from fjr_control import sim
from fjr_control.controller import build_controller, check_force_orientation
from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant

REPO = Path(__file__).resolve().parent.parent
SANE_START = REPO / "config" / "paper_sane_start.yaml"
SANE_KEYS = {"start.blend_time_s": 1.0, "torque_limit": [200.0, 200.0], "torque_rate_limit": [2e4, 2e4]}
DURATION = 10.0


def scenario() -> tuple[dict, dict, str]:
    if SANE_START.exists():
        pv, cv = sim.load_config(SANE_START)
        return pv, cv, str(SANE_START.relative_to(REPO))
    return (PLANT_SCHEMA.validate({"initial.joint_positions": [0.5, -2.0]}), CONTROLLER_SCHEMA.validate(SANE_KEYS),
            "schema defaults + sane start keys")


def trajectory_states(pv, cv):
    """X rows and times of a real sampled closed-loop run, and a controller started as fjr-sim does."""
    rd, summ = sim.run_sampled(pv, cv, DURATION)
    plant = build_plant(pv)
    ctrl = build_controller(cv)
    check_force_orientation(ctrl, plant.sim.x[:plant.n])
    ind = plant.partition.independent
    X = np.concatenate([rd["q"], rd["qd"][:, ind], rd["qm"], rd["qmd"], rd["lam"], rd["e_lam"]], axis=1)
    ctrl.start(X[0].copy(), float(rd["t"][0]))
    return ctrl, X, rd["t"].copy(), rd, summ


def bench_steps(ctrl, X, t, calls: int, casadi_calls: int, dt: float) -> dict:
    law = ctrl.law
    n, m = law.n, law.m
    k = n - m
    # per-state argument arrays, sliced once (the loop then only passes them, as fjr-sim does)
    rows = [(x[:n].copy(), x[n:n + k].copy(), x[n + k:2 * n + k].copy(), x[2 * n + k:3 * n + k].copy(),
             x[3 * n + k:3 * n + k + m].copy(), x[3 * n + k + m:].copy(), float(tt)) for x, tt in zip(X, t)]
    N = len(rows)
    compute = law.compute

    def step_law(i):
        r = rows[i % N]
        compute(r[0], r[1], r[2], r[3], r[4], r[5], r[6])

    tau = np.zeros(n)
    prev = {"tau": None}

    def step_law_limit(i):
        r = rows[i % N]
        out = compute(r[0], r[1], r[2], r[3], r[4], r[5], r[6])
        ctrl.limit(out["tau"], prev["tau"], dt, tau)
        prev["tau"] = tau.copy()

    f, theta, p0 = law.function, law.theta.copy(), law.p0.copy()
    Xc = [x.copy() for x in X]

    def step_casadi(i):
        j = i % N
        f(Xc[j], t[j], theta, p0)

    Kp, Kd, q_ref = np.array([100.0, 80.0]), np.array([10.0, 8.0]), np.array([0.8, -1.9])
    out_pd = np.zeros(n)

    def step_pd(i):
        r = rows[i % N]
        np.multiply(Kp, q_ref - r[2], out=out_pd)
        np.subtract(out_pd, Kd * r[3], out=out_pd)

    # warm-up, and a check that the timed law is the law (same τ as CasADi's call)
    for i in range(200):
        step_law(i)
    j = N // 2
    out = law.compute(*rows[j])
    ref = np.asarray(f(Xc[j], t[j], theta, p0)[0]).ravel()
    assert np.allclose(out["tau"], ref, rtol=1e-12, atol=1e-12), (out["tau"], ref)

    res = {}
    for name, fn, count in (("law_compute", step_law, calls), ("law_compute_plus_limit", step_law_limit, calls),
                            ("casadi_function_call", step_casadi, casadi_calls), ("numpy_pd", step_pd, calls)):
        fn(0)
        res[name] = summarize(time_calls(fn, count))
    med = {k_: v["median_ns"] for k_, v in res.items()}
    res["ratios"] = {
        "casadi_function_call_over_law_compute": med["casadi_function_call"] / med["law_compute"],
        "law_compute_over_numpy_pd": med["law_compute"] / med["numpy_pd"],
        "law_compute_plus_limit_over_numpy_pd": med["law_compute_plus_limit"] / med["numpy_pd"],
        "limit_cost_ns": med["law_compute_plus_limit"] - med["law_compute"],
    }
    res["states"] = {"count": N, "source": "fjr-sim sampled run, every 1 ms sample", "duration_s": DURATION}
    res["compiled"] = law._f.compiled
    return res


def bench_sim(pv, cv, repeats: int) -> dict:
    out = {}
    for mode in ("sampled", "continuous"):
        totals, loops, summ = [], [], None
        for _ in range(repeats):
            t0 = now_ns()
            rd, summ = (sim.run_sampled if mode == "sampled" else sim.run_continuous)(pv, cv, DURATION)
            totals.append(now_ns() - t0)
            loops.append(summ["wall_time_s"] * 1e9)
        loop_med = float(np.median(loops))
        total_med = float(np.median(totals))
        entry = {"duration_s": DURATION, "repeats": repeats,
                 "loop_wall": summarize(loops), "call_wall": summarize(totals),
                 "build_ns_median": total_med - loop_med,
                 "real_time_factor_loop": DURATION / (loop_med * 1e-9),
                 "real_time_factor_call": DURATION / (total_med * 1e-9),
                 "max_abs_position_error_rad_5_10": summ["[5,10]"]["max_abs_position_error_rad"]}
        if mode == "sampled":
            ct = rd["compute_time_s"] * 1e9
            entry["in_loop_law_plus_limit"] = summarize(ct[np.isfinite(ct)])
        else:
            entry["rk4_stages_per_period"] = summ.get("continuous_substeps_per_period", 50) * 4
        out[mode] = entry
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer calls, one repeat; writes controller_quick.json")
    a = ap.parse_args(argv)
    calls = 10_000 if a.quick else 30_003
    casadi_calls = 2_000 if a.quick else 10_000
    repeats = 1 if a.quick else 5
    pv, cv, source = scenario()
    ctrl, X, t, rd, summ = trajectory_states(pv, cv)
    dt = 1.0 / pv["rate_hz"]
    steps = bench_steps(ctrl, X, t, calls, casadi_calls, dt)
    sims = bench_sim(pv, cv, repeats)
    name = "controller_quick" if a.quick else "controller"
    path = write_results(name, {"scenario": source, "control_rate_hz": pv["rate_hz"], "per_step": steps,
                                "fjr_sim": sims})
    print(f"controller benchmark ({source}, {steps['states']['count']} trajectory states, "
          f"generated C: {steps['compiled']})")
    print(f"  {'per step':<42} {'median':>10} {'p99':>10} {'n':>7}")
    for key, label in (("law_compute", "SmoothSlidingModeLaw.compute"),
                       ("law_compute_plus_limit", "compute + Controller.limit"),
                       ("casadi_function_call", "baseline: law.function(...) (CasADi call)"),
                       ("numpy_pd", "baseline: numpy PD τ = Kp e − Kd q̇_m")):
        s = steps[key]
        print(f"  {label:<42} {fmt_ns(s['median_ns']):>10} {fmt_ns(s['p99_ns']):>10} {s['n']:>7}")
    r = steps["ratios"]
    print(f"  ratios: CasADi call / compute = {r['casadi_function_call_over_law_compute']:.0f}×, "
          f"compute / numpy PD = {r['law_compute_over_numpy_pd']:.2f}×, "
          f"(compute + limit) / numpy PD = {r['law_compute_plus_limit_over_numpy_pd']:.2f}×")
    for mode, e in sims.items():
        extra = ""
        if mode == "sampled":
            extra = (f"; law + limit inside the loop: median {fmt_ns(e['in_loop_law_plus_limit']['median_ns'])}, "
                     f"p99 {fmt_ns(e['in_loop_law_plus_limit']['p99_ns'])}")
        print(f"  fjr-sim {mode:<10} 10 s: loop {e['loop_wall']['median_ns'] * 1e-9:.2f} s "
              f"({e['real_time_factor_loop']:.1f}× real time), with build {e['call_wall']['median_ns'] * 1e-9:.2f} s "
              f"({e['real_time_factor_call']:.1f}×){extra}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

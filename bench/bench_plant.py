"""Cost of the plant simulator, next to scipy's solve_ivp on the same problem.

    python bench/bench_plant.py            # prints a summary, writes bench/results/plant.json
    python bench/bench_plant.py --quick    # fewer repeats and a 1 s run (smoke test)

Problem: the paper's arm (build_plant with PLANT_SCHEMA's defaults: two links on the
wall x = 1, static initial state pressing with λ = 5), open loop for 10 s at the
default 1 kHz zero-order hold under τ(t_k) = τ_hold + 0.5 sin(2π t_k) on both joints,
τ_hold = K(q_m(0) − q(0)) the static holding torque.

Measured, all in this one process:

* build + compile of build_plant, cold (fresh FJR_CACHE_DIR: symbolic derivation,
  code generation, C compiler) and cached (library found by hash);
* our simulator, substeps 1, 4 (default) and 16: wall time of the whole 10 s run
  (median over repeats) → cost per simulated millisecond (= per period) and the
  real-time factor; single periods timed one by one (≥ 10⁴ of them) → median, p99;
  the cost of one ``outputs()`` call (what the plant node adds per period);
* the reference: scipy.integrate.solve_ivp, DOP853 at rtol = atol = 1e-10, restarted on
  every ZOH period, the index-1 KKT system assembled and solved in numpy each RHS call
  with M, C q̇, G, A, Ȧ q̇ from one compiled CasADi function (the same generated C as
  ours, so the comparison is between integration schemes, not model evaluation);
* agreement: the max position difference between each of our runs and the reference,
  so the speed comparison is between runs that agree.

No BLAS in the hot path (the period is one generated C function; the reference's
3×3 np.linalg.solve is LAPACK on a tiny matrix), so thread-count variables such as
OPENBLAS_NUM_THREADS do not matter; they are only recorded.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # repo root: fjr_plant, bench

import casadi as cs
import numpy as np
from scipy.integrate import solve_ivp

from bench.common import fmt_ns, now_ns, summarize, time_calls, write_results
from fjr_plant.codegen import compile_function
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant

SUBSTEPS = (1, 4, 16)


def values(substeps: int) -> dict:
    return PLANT_SCHEMA.validate({"substeps": substeps})


def time_build(substeps: int, cached_repeats: int) -> dict:
    """build_plant wall time with an empty cache (cold), then with it filled (cached)."""
    saved = os.environ.get("FJR_CACHE_DIR")
    with tempfile.TemporaryDirectory(prefix="fjr_bench_cache_") as d:
        os.environ["FJR_CACHE_DIR"] = d
        try:
            v = values(substeps)
            t0 = now_ns()
            build_plant(v)
            cold = now_ns() - t0
            cached = []
            for _ in range(cached_repeats):
                t0 = now_ns()
                build_plant(v)
                cached.append(now_ns() - t0)
        finally:
            if saved is None:
                os.environ.pop("FJR_CACHE_DIR", None)
            else:
                os.environ["FJR_CACHE_DIR"] = saved
    t0 = now_ns()
    build_plant(values(substeps), compiled=False)
    vm = now_ns() - t0
    return {"cold_ns": cold, "cached": summarize(cached), "vm_no_compile_ns": vm}


def torque_schedule(plant, periods: int) -> np.ndarray:
    n = plant.n
    x0 = plant.sim.x
    K = np.asarray(plant.values["joint_stiffness"])
    tau_hold = K * (x0[2 * n:3 * n] - x0[:n])
    t = np.arange(periods) * plant.sim.dt
    return tau_hold[None, :] + 0.5 * np.sin(2 * np.pi * t)[:, None]


def bench_simulator(substeps: int, seconds: float, repeats: int, min_single: int) -> tuple[dict, np.ndarray]:
    plant = build_plant(values(substeps))
    sim, n = plant.sim, plant.n
    periods = int(round(seconds / sim.dt))
    taus = torque_schedule(plant, periods)
    x0 = sim.x.copy()
    ind, dep = plant.partition.independent, plant.partition.dependent

    def restart():
        sim.reset(x0[:n], x0[n:2 * n][ind], x0[2 * n:3 * n], x0[3 * n:], dep)
        assert np.array_equal(sim.x, x0)

    traj = np.empty((periods + 1, n))

    def run_recorded():
        restart()
        traj[0] = sim.x[:n]
        for k in range(periods):
            traj[k + 1] = sim.step(taus[k])[:n]

    def run_bare():
        restart()
        step = sim.step
        t0 = now_ns()
        for k in range(periods):
            step(taus[k])
        return now_ns() - t0

    run_recorded()  # warm-up, and the trajectory for the agreement check
    whole = np.array([run_bare() for _ in range(repeats)], dtype=np.int64)
    # single periods, timed one by one, over at least min_single periods
    singles = []
    while sum(len(s) for s in singles) < min_single:
        restart()
        singles.append(time_calls(lambda k: sim.step(taus[k]), periods))
    singles = np.concatenate(singles)
    restart()
    outs = time_calls(lambda k: sim.outputs(), min(periods, 10_000))
    med = float(np.median(whole))
    res = {
        "substeps": substeps,
        "periods": periods,
        "simulated_s": periods * sim.dt,
        "run_wall_ns": summarize(whole),
        "per_simulated_ms_ns": med / (periods * sim.dt * 1e3),
        "real_time_factor": periods * sim.dt / (med * 1e-9),
        "single_period": summarize(singles),
        "outputs_call": summarize(outs),
        "compiled": sim._period.compiled,
    }
    return res, traj


def reference_rhs_factory(plant):
    """ẋ of eqs. (2)–(3) for solve_ivp: model terms from one compiled function, the
    KKT system [[M, −Aᵀ], [A, 0]] [q̈; λ] = [K(q_m − q) − C q̇ − G; −Ȧ q̇] in numpy."""
    R, p, n, m = plant.robot, plant.sim.p, plant.n, plant.robot.m
    q, qd = cs.SX.sym("q", n), cs.SX.sym("qd", n)
    terms = compile_function(cs.Function(
        "bench_kkt_terms", [q, qd, R.p],
        [cs.densify(R.M(q, R.p)), cs.densify(R.C(q, qd, R.p) @ qd), cs.densify(R.G(q, R.p)),
         cs.densify(R.A(q, R.p)), cs.densify(R.Adot_qd(q, qd, R.p))]))
    terms.inputs[2][:] = p
    K, Jm = p[R.layout.stiffness], p[R.layout.rotor_inertia]
    d0, amp, om, ph = (plant.sim.dist[i * n:(i + 1) * n] for i in range(4))
    kkt = np.zeros((n + m, n + m))
    b = np.zeros(n + m)

    def rhs(t, x, tau):
        terms.inputs[0][:] = x[:n]
        terms.inputs[1][:] = x[n:2 * n]
        M, Cqd, G, A, Adqd = terms.eval()
        A = A.reshape(m, n, order="F")
        kkt[:n, :n] = M.reshape(n, n, order="F")
        kkt[:n, n:] = -A.T
        kkt[n:, :n] = A
        spring = K * (x[2 * n:3 * n] - x[:n])
        b[:n] = spring - Cqd - G
        b[n:] = -Adqd
        qdd = np.linalg.solve(kkt, b)[:n]
        tau_d = d0 + amp * np.sin(om * t + ph)
        return np.concatenate([x[n:2 * n], qdd, x[3 * n:], (tau + tau_d - spring) / Jm])

    return rhs


def bench_reference(seconds: float, repeats: int, rtol: float) -> tuple[dict, np.ndarray]:
    plant = build_plant(values(4))
    n, dt = plant.n, plant.sim.dt
    periods = int(round(seconds / dt))
    taus = torque_schedule(plant, periods)
    rhs = reference_rhs_factory(plant)
    x0 = plant.sim.x.copy()
    traj = np.empty((periods + 1, n))
    walls, nfev = [], 0
    for _ in range(repeats):
        x = x0.copy()
        traj[0] = x[:n]
        nfev = 0
        t0 = now_ns()
        for k in range(periods):
            sol = solve_ivp(rhs, (k * dt, (k + 1) * dt), x, method="DOP853", rtol=rtol, atol=rtol,
                            args=(taus[k],))
            if not sol.success:
                raise RuntimeError(f"solve_ivp failed at period {k}: {sol.message}")
            nfev += sol.nfev
            x = sol.y[:, -1]
            traj[k + 1] = x[:n]
        walls.append(now_ns() - t0)
    med = float(np.median(walls))
    return {
        "method": "DOP853", "rtol": rtol, "atol": rtol, "restart": "every ZOH period",
        "kkt": "numpy (np.linalg.solve), model terms from one compiled CasADi function",
        "periods": periods, "simulated_s": periods * dt,
        "run_wall_ns": summarize(walls),
        "per_simulated_ms_ns": med / (periods * dt * 1e3),
        "real_time_factor": periods * dt / (med * 1e-9),
        "rhs_evaluations": nfev,
        "rhs_evaluations_per_period": nfev / periods,
    }, traj


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 s runs, few repeats (smoke test)")
    ap.add_argument("--out", type=Path, default=None, help="results folder (default bench/results)")
    args = ap.parse_args(argv)
    seconds = 1.0 if args.quick else 10.0
    repeats = 3 if args.quick else 9
    min_single = 1_000 if args.quick else 30_000
    ref_repeats = 1 if args.quick else 3

    print(f"fjr plant benchmark: paper's arm, {seconds:g} s open loop at 1 kHz ZOH")
    build = {}
    for s in SUBSTEPS:
        build[str(s)] = time_build(s, cached_repeats=3 if args.quick else 5)
        b = build[str(s)]
        print(f"  build_plant substeps={s:2d}: cold {fmt_ns(b['cold_ns'])}, cached "
              f"{fmt_ns(b['cached']['median_ns'])}, VM (no C) {fmt_ns(b['vm_no_compile_ns'])}")

    sims, trajs = {}, {}
    for s in SUBSTEPS:
        sims[str(s)], trajs[s] = bench_simulator(s, seconds, repeats, min_single)
    ref, traj_ref = bench_reference(seconds, ref_repeats, rtol=1e-10)
    for s in SUBSTEPS:
        r = sims[str(s)]
        r["max_abs_position_difference_vs_reference"] = float(np.abs(trajs[s] - traj_ref).max())
        r["speedup_vs_reference"] = ref["run_wall_ns"]["median_ns"] / r["run_wall_ns"]["median_ns"]
        print(f"  simulator substeps={s:2d}: {fmt_ns(r['per_simulated_ms_ns'])} per simulated ms "
              f"(single period median {fmt_ns(r['single_period']['median_ns'])}, "
              f"p99 {fmt_ns(r['single_period']['p99_ns'])}, n={r['single_period']['n']}), "
              f"RTF {r['real_time_factor']:.0f}, max |Δq| vs ref "
              f"{r['max_abs_position_difference_vs_reference']:.1e} rad, "
              f"{r['speedup_vs_reference']:.0f}× faster than the reference")
    print(f"  outputs() call: median {fmt_ns(sims['4']['outputs_call']['median_ns'])}, "
          f"p99 {fmt_ns(sims['4']['outputs_call']['p99_ns'])}")
    print(f"  solve_ivp DOP853 rtol 1e-10: {fmt_ns(ref['per_simulated_ms_ns'])} per simulated ms, "
          f"RTF {ref['real_time_factor']:.2f}, {ref['rhs_evaluations_per_period']:.1f} RHS calls per period")

    v = values(4)
    data = {
        "problem": {
            "plant": "build_plant(PLANT_SCHEMA.validate({'substeps': s})): the paper's arm, defaults",
            "torque": "tau(t_k) = K (q_m(0) - q(0)) + 0.5 sin(2 pi t_k), both joints, held over each period",
            "dt_s": 1.0 / v["rate_hz"], "simulated_s": seconds,
            "initial_state": {"rotor": v["initial.rotor"], "contact_force": v["initial.contact_force"],
                              "q": build_plant(v).sim.x[:2].tolist()},
        },
        "build": build,
        "simulator": sims,
        "reference": ref,
        "ratio_reference_over_simulator_default_substeps": sims["4"]["speedup_vs_reference"],
        "notes": ["single-period samples include one perf_counter_ns read and the Python call of step()",
                  "run_wall_ns is the bare loop of sim.step over precomputed torques",
                  "no BLAS in the hot path; OPENBLAS_* etc. are recorded, not relevant"],
    }
    name = "plant_quick" if args.quick else "plant"
    path = write_results(name, data, args.out)
    print(f"  wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

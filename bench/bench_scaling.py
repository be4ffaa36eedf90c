"""How the cost grows with the arm: the law per call and fjr-sim's real-time factor for n = 2, 3, 4.

    python bench/bench_scaling.py            # prints a table, writes bench/results/scaling.json
    python bench/bench_scaling.py --quick    # 10⁴ calls, one repeat; writes scaling_quick.json

Scenarios (each a converging closed loop, so the states are those of a real run):

* n = 2: config/tuned.yaml — the paper's arm on the wall x = 1 (the baseline of the ratios);
* n = 2, circle: config/circle.yaml — the same arm on a circle (the constraint's share);
* n = 3: config/three_link.yaml — shoulder, elbow (dependent), wrist on the wall;
* n = 4: generated here from config/three_link.yaml — four links of 0.5 m and 1 kg on the
  wall, elbow dependent, references for the shoulder and both wrist joints (with lighter
  distal links, 0.6/0.5/0.4/0.3 m and 1.0/0.8/0.6/0.4 kg, this loop diverges: see
  config/three_link.yaml on light distal links).

Per scenario, all in this one process: fjr-sim's sampled run of 10 s (``run_sampled``;
the loop's wall time, median over repeats, and its real-time factor), then on every state
of that run (10 001, cycled through) ``SmoothSlidingModeLaw.compute_X`` timed call by call
(perf_counter_ns, median and p99 over ≥ 10⁴ calls), and the controller node's λ from the
wrench (``controller_node.lambda_from_wrench_function``: x_ee(q), G = ∂σ/∂x, λ = G·F/|G|²;
needs rclpy, i.e. tools/env.sh). The size of the law's graph (CasADi instructions) is
recorded too. Ratios are against the n = 2 wall scenario measured in the same run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # repo root: fjr_control, bench

import numpy as np

from bench.common import fmt_ns, summarize, time_calls, write_results
from fjr_control import sim
from fjr_control.controller import build_controller, check_force_orientation
from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config"
DURATION = 10.0

FOUR_LINK = {
    "joint_names": ["shoulder", "elbow", "wrist1", "wrist2"],
    "link_lengths": [0.5, 0.5, 0.5, 0.5],
    "link_masses": [1.0, 1.0, 1.0, 1.0],
    "initial.joint_positions": [0.5, -2.0, 0.0, 0.0],
    "reference.q2d.offset": [0.7853981633974483, -0.1, 0.1],
    "reference.q2d.amplitude": [0.1308996938995747] * 3,
    "reference.q2d.omega": [np.pi] * 3,
    "reference.q2d.phase": [0.0, np.pi / 2, np.pi],
}


def _extend(values: dict, schema, n: int, k: int, given: dict) -> dict:
    """values of an (n−1)-link file for n links: per-joint vectors get their last entry again,
    per-independent-joint vectors (one entry by default, k − 1 in the file) likewise; then
    ``given`` (the schema's own names) on top, validated."""
    v = dict(values)
    for p in schema.params:
        val = v.get(p.name)
        if not isinstance(val, list) or p.name.startswith("constraint.") or not val:
            continue
        if p.length == "joint_names":
            v[p.name] = list(val) + [val[-1]] * (n - len(val))
        elif (isinstance(p.default, list) and len(p.default) == 1 and len(val) == k - 1 and k - 1 != 1):
            v[p.name] = list(val) + [val[-1]]
    v.update({key: val for key, val in given.items() if key in schema.by_name})
    return schema.validate(v)


def four_link() -> tuple[dict, dict]:
    """The 4-link scenario: config/three_link.yaml extended (plant and controller)."""
    pv3, cv3 = sim.load_config(CONFIG / "three_link.yaml")
    names = FOUR_LINK["joint_names"]
    common = dict(FOUR_LINK, rotor_joint_names=[j + "_rotor" for j in names])
    pv = _extend(pv3, PLANT_SCHEMA, 4, 3, {**common, "initial.independent_velocities": [0.0] * 3})
    cv = _extend(cv3, CONTROLLER_SCHEMA, 4, 3,
                 {**common, "link_mass_estimates": [1.2 * x for x in FOUR_LINK["link_masses"]]})
    return pv, cv


def scenarios() -> list[tuple[str, str, dict, dict]]:
    out = []
    for label, name in (("2 (wall)", "tuned.yaml"), ("2 (circle)", "circle.yaml"), ("3 (wall)", "three_link.yaml")):
        pv, cv = sim.load_config(CONFIG / name)
        out.append((label, f"config/{name}", pv, cv))
    pv, cv = four_link()
    out.append(("4 (wall)", "generated from config/three_link.yaml (bench_scaling.FOUR_LINK)", pv, cv))
    return out


def _lambda_function():
    try:
        from fjr_control.controller_node import lambda_from_wrench_function
    except ImportError as e:            # no rclpy / fjr.msg: not inside tools/env.sh after make build
        return None, f"not measured: {e}"
    return lambda_from_wrench_function, None


def bench_one(pv: dict, cv: dict, calls: int, repeats: int) -> dict:
    loops, rd, summ = [], None, None
    for _ in range(repeats):
        rd, summ = sim.run_sampled(pv, cv, DURATION)
        loops.append(summ["wall_time_s"] * 1e9)
    loop_med = float(np.median(loops))
    plant = build_plant(pv)
    ctrl = build_controller(cv)
    check_force_orientation(ctrl, plant.sim.x[:plant.n])
    ind = plant.partition.independent
    X = np.ascontiguousarray(np.concatenate([rd["q"], rd["qd"][:, ind], rd["qm"], rd["qmd"], rd["lam"],
                                             rd["e_lam"]], axis=1))
    t = rd["t"].copy()
    ctrl.start(X[0].copy(), float(t[0]))
    law = ctrl.law
    N = len(X)
    rows = [X[i] for i in range(N)]
    compute_X = law.compute_X

    def step(i):
        j = i % N
        compute_X(rows[j], t[j])

    for i in range(500):                  # warm-up
        step(i)
    # the timed law is the law: τ at a mid-run state equals CasADi's own call
    j = N // 2
    tau = law.compute_X(rows[j], t[j])["tau"].copy()
    ref = np.asarray(law.function(rows[j], t[j], law.theta, law.p0)[0]).ravel()
    assert np.allclose(tau, ref, rtol=1e-12, atol=1e-12), (tau, ref)
    entry = {"n": plant.n, "m": plant.robot.m, "constraint": pv["constraint.kind"],
             "law_compute_X": summarize(time_calls(step, calls)),
             "law_instructions": int(law.function.n_instructions()),
             "compiled": bool(law._f.compiled),
             "fjr_sim_sampled": {"duration_s": DURATION, "repeats": repeats, "loop_wall": summarize(loops),
                                 "real_time_factor": DURATION / (loop_med * 1e-9)},
             "run": {"max_abs_position_error_rad_5_10": summ["[5,10]"]["max_abs_position_error_rad"],
                     "max_abs_force_error_N_5_10": summ["[5,10]"]["max_abs_force_error_N"],
                     "max_constraint_residual": summ["max_constraint_residual"]}}
    make, why = _lambda_function()
    if make is None:
        entry["lambda_from_wrench"] = why
    else:
        f = make(ctrl.robot, law.p0, ctrl.partition.dependent)
        qs = np.ascontiguousarray(rd["q"])
        Fs = np.ascontiguousarray(rd["force"][:, :2])
        q_in, F_in, out = f.inputs[0], f.inputs[1], f.outputs[0]

        def lam_step(i):
            j = i % N
            q_in[:] = qs[j]
            F_in[:] = Fs[j]
            f.eval()
            return out[0]

        for i in range(500):
            lam_step(i)
        err = max(abs(lam_step(i) - rd["lam"][i % N, 0]) for i in range(N))
        entry["lambda_from_wrench"] = summarize(time_calls(lam_step, calls))
        entry["lambda_from_wrench"]["max_abs_error_vs_plant_N"] = float(err)
    return entry


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="10⁴ calls, one repeat; writes scaling_quick.json")
    a = ap.parse_args(argv)
    calls = 10_000 if a.quick else 30_003
    repeats = 1 if a.quick else 3
    results = {}
    for label, source, pv, cv in scenarios():
        e = bench_one(pv, cv, calls, repeats)
        e["scenario"] = source
        results[label] = e
    base = results["2 (wall)"]
    b_law = base["law_compute_X"]["median_ns"]
    b_rtf = base["fjr_sim_sampled"]["real_time_factor"]
    for e in results.values():
        e["ratios_to_n2_wall"] = {"law_compute_X_median": e["law_compute_X"]["median_ns"] / b_law,
                                  "law_instructions": e["law_instructions"] / base["law_instructions"],
                                  "fjr_sim_wall_time": b_rtf / e["fjr_sim_sampled"]["real_time_factor"]}
    path = write_results("scaling_quick" if a.quick else "scaling",
                         {"duration_s": DURATION, "calls_per_variant": calls, "scenarios": results})
    print(f"scaling benchmark: per call over ≥ {calls} calls on each run's 10 001 states; fjr-sim sampled "
          f"{DURATION:g} s, median of {repeats}")
    print(f"  {'n':<11} {'law median':>10} {'p99':>9} {'× n=2':>6} {'instr.':>7} {'× n=2':>6} "
          f"{'fjr-sim RTF':>11} {'wall × n=2':>10} {'λ(F) median':>11} {'p99':>8}  [5,10] e_p, λ̃")
    for label, e in results.items():
        L, r = e["law_compute_X"], e["ratios_to_n2_wall"]
        lw = e["lambda_from_wrench"]
        lam = (f"{fmt_ns(lw['median_ns']):>11} {fmt_ns(lw['p99_ns']):>8}" if isinstance(lw, dict)
               else f"{'—':>11} {'—':>8}")
        run = e["run"]
        print(f"  {label:<11} {fmt_ns(L['median_ns']):>10} {fmt_ns(L['p99_ns']):>9} {r['law_compute_X_median']:>5.2f}× "
              f"{e['law_instructions']:>7} {r['law_instructions']:>5.2f}× "
              f"{e['fjr_sim_sampled']['real_time_factor']:>10.1f}× "
              f"{r['fjr_sim_wall_time']:>9.2f}× {lam}  {run['max_abs_position_error_rad_5_10']:.2e} rad, "
              f"{run['max_abs_force_error_N_5_10']:.2e} N")
    if not isinstance(base["lambda_from_wrench"], dict):
        print(f"  λ from the wrench: {base['lambda_from_wrench']}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Every controller on every task of the family (bench/tasks.py), and the fair tuning of them.

    python bench/study_tasks.py                 # the table: every controller × every task (~5 min)
    python bench/study_tasks.py --tune --select 8   # the fair tuning (same budget for each), then the table
    python bench/study_tasks.py --tasks paper,delay_1 --controllers tuned,pd_pi --duration 4

Controllers (CONTROLLERS below; each a parameter file plus overrides, selectable in the
controller node and ``fjr-sim`` the same way through ``controller.kind`` and values):

* ``paper`` — the paper's law as printed, with the safe start (config/paper_sane_start.yaml);
* ``paper_family`` — the same law with the open parameters the family study selected for
  it (kept out of the file: 3.7× the file's position error on the paper task);
* ``paper_robust_off`` — the paper's law with its robust terms off (Δφ̄ = η1 = 0 → φ1 = 0;
  ΔN̄ = η2 = 0; Δw̄ = η3 = 0; ΔN̄ + η4 = 0 → δ = 0): what the robust terms buy;
* ``tuned`` — the law with our named improvements (config/tuned.yaml);
* ``rigid_ct`` — ``kind: rigid_computed_torque`` on config/tuned.yaml's loop settings;
* ``pd_pi`` — ``kind: pd_pi`` likewise.

Every task of ``bench/tasks.py`` overrides the controller's file (plant, controller and
loop options). Per run (``run_sampled``, 10 s): over the **second half** of the run,
max and RMS |e_p| (rad) and |λ̃| (N, against the true force), peak |τ|, torque total
variation per second (max over joints); and **bounded**: the run finished with finite
values, |e_p| < 0.1 rad and |λ̃| < 5 N over the last 0.5 s, and no joint held at its
torque limit for more than 0.1 s in a row anywhere in the run.

**Fair tuning** (``--tune``): every tunable parameter set gets the same budget —
``BUDGET`` candidates (the current values plus BUDGET − 1 log-uniform draws from the
controller's box ``SPACES``, numpy seed (9, the controller's index)), each evaluated on the same ``TUNING_TASKS``
(bench/tasks.py), scored by ``score`` (lower is better: per task log10(max e_p / 1e-3 rad) + log10(max λ̃ /
1e-2 N) + max(0, log10(TV / 50 N·m/s)), plus 100 for an unbounded task, 120 with no figures).
For the paper's law only the parameters the paper leaves open are searched (its printed
gains stay); for ``paper_robust_off`` only those still acting (Λ_λ, α); ``tuned`` the
same open parameters with our options. Second stage (``--select K``, the same K for
every controller): each controller's K best candidates run on the **whole** family, and
the one bounded on the most tasks (then the lowest family score) is selected. Both
stages are written to ``bench/results/tuning.json``; the defaults in the files and the
schema are set from the selection by hand (each with its reason). Budget per controller:
BUDGET × len(TUNING_TASKS) + K × len(TASKS) runs.

Writes ``bench/results/tasks.json`` (rows, environment) and prints the table and a
summary: per task the best controller and whether each is within 2× of its errors.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from tasks import TASKS, TUNING_TASKS, task_overrides

REPO = Path(__file__).resolve().parents[1]
ROBUST_OFF = {"dphi_bar": [0.0, 0.0], "eta1": [0.0, 0.0], "dN_bar": [0.0, 0.0], "eta2": [0.0, 0.0],
              "dw_bar": [0.0, 0.0], "eta3": [0.0, 0.0], "eta4": [0.0, 0.0]}
CONTROLLERS: dict[str, tuple[str, dict]] = {
    "paper": ("config/paper_sane_start.yaml", {}),
    # its own open parameters still acting (Λ_λ, α): the family selection (bench/results/tuning.json)
    "paper_robust_off": ("config/paper_sane_start.yaml", {**ROBUST_OFF, "Lambda_lambda": [1.64], "alpha": [0.412]}),
    "tuned": ("config/tuned.yaml", {}),
    "rigid_ct": ("config/tuned.yaml", {"kind": "rigid_computed_torque"}),
    "pd_pi": ("config/tuned.yaml", {"kind": "pd_pi"}),
    # the same law with the open parameters the family study selects for it (bench/results/tuning.json);
    # not the file's default: it costs 3.7× on the paper task (bench/README.md)
    "paper_family": ("config/paper_sane_start.yaml", {
        "Lambda_lambda": [0.764], "alpha": [0.55], "dphi_bar": [0.115, 0.115], "dN_bar": [2.3, 2.3],
        "dw_bar": [26.9, 26.9], "rho_max": 3.97, "v_rho": 2.62}),
}
BUDGET = 48
# (name, low, high, size) — log-uniform (size 0: a scalar; a low of 0 draws 0 in a quarter of the
# cases, else log-uniform on [high/100, high]); (name, choices) — uniform over the choices
_OPEN = [("Lambda_lambda", 0.3, 10.0, 1), ("alpha", 0.3, 10.0, 1), ("dphi_bar", 0.1, 0.6, 2),
         ("dN_bar", 0.1, 5.0, 2), ("dw_bar", 0.3, 30.0, 2), ("rho_max", 2.0, 20.0, 0), ("v_rho", 0.5, 5.0, 0)]
SPACES = {
    "paper": _OPEN,
    "paper_robust_off": [("Lambda_lambda", 0.3, 10.0, 1), ("alpha", 0.3, 10.0, 1)],
    "tuned": _OPEN + [("nominal_acceleration", ("model", "reference")), ("delta_weighted", (False, True)),
                      ("force_measurement_filter_hz", (0.0, 5.0, 8.0)), ("angle_observer_hz", (0.0, 0.05, 0.2))],
    "rigid_ct": [("rigid_kp", 0.3, 30.0, 1), ("rigid_kd", 0.5, 20.0, 1), ("rigid_force_kp", 0.0, 2.0, 1),
                 ("rigid_force_ki", 0.0, 10.0, 1), ("rigid_deflection_damping", 0.0, 20.0, 2)],
    "pd_pi": [("pdpi_kp", 5.0, 300.0, 1), ("pdpi_kd", 1.0, 50.0, 1), ("pdpi_force_kp", 0.0, 2.0, 1),
              ("pdpi_force_ki", 0.0, 20.0, 1), ("pdpi_rotor_kp", 0.0, 300.0, 2), ("pdpi_rotor_kd", 1.0, 30.0, 2)],
}
TV_REF = 50.0


def metrics(rd, torque_limit, *, tail_s: float = 0.5) -> dict:
    """The table's figures of one run (see the module docstring)."""
    t = rd["t"]
    T = t[-1]
    sel = t >= T / 2 - 1e-9
    e_p = np.abs(rd["q2d_task"] - rd["q2"]).max(axis=1)
    e_l = np.abs(rd["lamd_task"] - rd["lam"]).max(axis=1)
    tau = rd["tau"]
    span = max(t[sel][-1] - t[sel][0], 1e-12)
    tv = np.abs(np.diff(tau[sel], axis=0)).sum(axis=0) / span
    lim = np.asarray(torque_limit, float)
    at = (np.abs(tau) >= lim * (1 - 1e-9)).any(axis=1)
    longest, run = 0, 0
    for a in at:
        run = run + 1 if a else 0
        longest = max(longest, run)
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    tail = t >= T - tail_s - 1e-9
    finite = all(np.all(np.isfinite(rd[k])) for k in ("q", "qd", "qm", "qmd", "lam", "tau"))
    end_ep, end_el = float(e_p[tail].max()), float(e_l[tail].max())
    bounded = bool(finite and end_ep < 0.1 and end_el < 5.0 and longest * dt <= 0.1)
    return {"max_e_p": float(e_p[sel].max()), "rms_e_p": float(np.sqrt(np.mean(e_p[sel] ** 2))),
            "max_e_lam": float(e_l[sel].max()), "rms_e_lam": float(np.sqrt(np.mean(e_l[sel] ** 2))),
            "peak_tau": float(np.abs(tau[sel]).max()), "peak_tau_all": float(np.abs(tau).max()),
            "tv": float(tv.max()), "end_e_p": end_ep, "end_e_lam": end_el,
            "longest_at_limit_s": longest * dt, "bounded": bounded}


def run_one(job: dict) -> dict:
    """One controller on one task: ``job`` = controller, task, duration, extra (overrides)."""
    from fjr_control.sim import load_config, run_sampled
    cfg, c_over = CONTROLLERS[job["controller"]]
    plant, ctrl, loop = task_overrides(job["task"])
    row = {"controller": job["controller"], "task": job["task"], "duration_s": job["duration"]}
    try:
        pv, cv = load_config(REPO / cfg, {"plant": plant, "controller": {**c_over, **job.get("extra", {}), **ctrl}})
        rd, _ = run_sampled(pv, cv, job["duration"], delay_periods=loop["delay_periods"],
                            angle_noise=loop["angle_noise"], force_noise=loop["force_noise"], seed=loop["seed"])
        row.update(metrics(rd, cv["torque_limit"]))
    except Exception as e:  # noqa: BLE001  a diverging run (or a task the controller refuses) is a result
        row.update({"bounded": False, "error": f"{type(e).__name__}: {e}"[:200]})
    return row


def score(rows: list[dict]) -> float:
    s = 0.0
    for r in rows:
        if not r["bounded"]:
            s += 100.0
            if "max_e_p" not in r:                # raised: no figures to break a tie with
                s += 20.0
                continue
        s += math.log10(max(r["max_e_p"], 1e-9) / 1e-3) + math.log10(max(r["max_e_lam"], 1e-9) / 1e-2) \
            + max(0.0, math.log10(max(r["tv"], 1e-9) / TV_REF))
    return s


def candidates(controller: str, rng: np.random.Generator, budget: int) -> list[dict]:
    """The current values (``{}``) and budget − 1 draws from the controller's box."""
    out = [{}]
    for _ in range(budget - 1):
        c = {}
        for entry in SPACES[controller]:
            if len(entry) == 2:                   # a choice
                c[entry[0]] = entry[1][int(rng.integers(len(entry[1])))]
                continue
            name, lo, hi, size = entry
            if lo == 0.0:
                x = 0.0 if rng.random() < 0.25 else float(np.exp(rng.uniform(np.log(hi / 100), np.log(hi))))
            else:
                x = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
            x = float(f"{x:.3g}")
            c[name] = x if size == 0 else [x] * size
        if controller in ("paper", "tuned") and c["rho_max"] <= 1.0:
            c["rho_max"] = 1.5
        out.append(c)
    return out


def tune(pool, controllers, duration, budget) -> dict:
    result = {}
    for c in [c for c in controllers if c in SPACES]:    # paper_family is paper's selection, not tuned again
        # each controller's own stream (seed 9 and its index): independent of the order and the
        # other controllers' boxes
        rng = np.random.default_rng([9, list(CONTROLLERS).index(c)])
        cands = candidates(c, rng, budget)
        jobs = [{"controller": c, "task": t, "duration": duration, "extra": cand}
                for cand in cands for t in TUNING_TASKS]
        rows = list(pool.map(run_one, jobs))
        scored = []
        for i, cand in enumerate(cands):
            rs = rows[i * len(TUNING_TASKS):(i + 1) * len(TUNING_TASKS)]
            scored.append({"candidate": cand, "score": score(rs), "bounded": sum(r["bounded"] for r in rs),
                           "rows": rs})
        scored.sort(key=lambda x: x["score"])
        result[c] = {"best": scored[0]["candidate"], "best_score": scored[0]["score"],
                     "current_score": next(x["score"] for x in scored if x["candidate"] == {}),
                     "candidates": scored}
        print(f"tune {c:<18} best score {scored[0]['score']:8.2f} (current {result[c]['current_score']:8.2f}, "
              f"bounded {scored[0]['bounded']}/{len(TUNING_TASKS)}): {scored[0]['candidate']}", flush=True)
    return result


def select(pool, tuning: dict, controllers, tasks, duration, top: int) -> dict:
    """Second stage: the ``top`` best candidates of each controller's tuning on the whole family;
    the winner has the most bounded tasks, then the lowest family score."""
    out = {}
    for c in [c for c in controllers if c in tuning]:
        cands = [x["candidate"] for x in tuning[c]["candidates"][:top]]
        jobs = [{"controller": c, "task": t, "duration": duration, "extra": cand} for cand in cands for t in tasks]
        rows = list(pool.map(run_one, jobs))
        ranked = []
        for i, cand in enumerate(cands):
            rs = rows[i * len(tasks):(i + 1) * len(tasks)]
            ranked.append({"candidate": cand, "bounded": sum(r["bounded"] for r in rs), "family_score": score(rs),
                           "unbounded": [r["task"] for r in rs if not r["bounded"]]})
        ranked.sort(key=lambda x: (-x["bounded"], x["family_score"]))
        out[c] = {"selected": ranked[0]["candidate"], "ranked": ranked}
        print(f"select {c:<18} bounded {ranked[0]['bounded']}/{len(tasks)} (family score "
              f"{ranked[0]['family_score']:.1f}; unbounded {', '.join(ranked[0]['unbounded']) or '—'}): "
              f"{ranked[0]['candidate']}", flush=True)
    return out


def fmt_table(rows: list[dict], controllers: list[str], tasks: list[str]) -> str:
    by = {(r["task"], r["controller"]): r for r in rows}
    head = f"{'task':<26} {'controller':<17} {'max|e_p|':>9} {'rms e_p':>9} {'max|λ̃|':>9} {'rms λ̃':>9} " \
           f"{'peak τ':>7} {'TV/s':>9} {'bounded':>7}"
    out = [head, "-" * len(head)]
    for t in tasks:
        for c in controllers:
            r = by.get((t, c))
            if r is None:
                continue
            if "max_e_p" not in r:
                out.append(f"{t:<26} {c:<17} {'— ' + r.get('error', '')[:60]}")
                continue
            out.append(f"{t:<26} {c:<17} {r['max_e_p']:9.2e} {r['rms_e_p']:9.2e} {r['max_e_lam']:9.2e} "
                       f"{r['rms_e_lam']:9.2e} {r['peak_tau']:7.1f} {r['tv']:9.1f} "
                       f"{'yes' if r['bounded'] else 'NO':>7}")
    return "\n".join(out)


def summarize(rows: list[dict], controllers: list[str], tasks: list[str]) -> dict:
    """Per controller: bounded count, tasks where it is best, within 2× of the best (both errors)."""
    by = {(r["task"], r["controller"]): r for r in rows}
    summ = {c: {"bounded": 0, "best_on": [], "within_2x_of_best": 0, "not_within_2x": [], "unbounded": []}
            for c in controllers}
    for t in tasks:
        ok = [c for c in controllers if by.get((t, c), {}).get("bounded")]
        if not ok:
            for c in controllers:
                summ[c]["unbounded"].append(t)
            summ.setdefault("_no_controller_bounded", []).append(t)
            continue

        def key(c):
            r = by[(t, c)]  # noqa: B023 - key is called by min() below, within this iteration
            return max(r["max_e_p"] / 1e-3, r["max_e_lam"] / 1e-2)
        best = min(ok, key=key)
        bp, bl = by[(t, best)]["max_e_p"], by[(t, best)]["max_e_lam"]
        summ[best]["best_on"].append(t)
        for c in controllers:
            r = by.get((t, c), {})
            if not r.get("bounded"):
                summ[c]["unbounded"].append(t)
                continue
            summ[c]["bounded"] += 1
            if r["max_e_p"] <= 2 * bp and r["max_e_lam"] <= 2 * bl:
                summ[c]["within_2x_of_best"] += 1
            else:
                summ[c]["not_within_2x"].append(t)
    return summ


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default=None, help="comma-separated task names (default: all)")
    ap.add_argument("--controllers", default=None, help="comma-separated controller names (default: all)")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    ap.add_argument("--workers", type=int, default=2, help="processes (default 2, the machine's cores)")
    ap.add_argument("--tune", action="store_true", help="run the fair tuning first (bench/results/tuning.json)")
    ap.add_argument("--budget", type=int, default=BUDGET, help=f"candidates per controller (default {BUDGET})")
    ap.add_argument("--select", type=int, default=0, metavar="K",
                    help="after --tune (or on the --tuning-out file): run each controller's K best candidates on "
                         "the whole family and record the winner (most bounded, then lowest score)")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "tasks.json"))
    ap.add_argument("--tuning-out", default=str(REPO / "bench" / "results" / "tuning.json"))
    a = ap.parse_args(argv)
    tasks = a.tasks.split(",") if a.tasks else list(TASKS)
    controllers = a.controllers.split(",") if a.controllers else list(CONTROLLERS)
    for t in tasks:
        if t not in TASKS:
            ap.error(f"unknown task {t!r}")
    for c in controllers:
        if c not in CONTROLLERS:
            ap.error(f"unknown controller {c!r}")
    t0 = time.time()
    with ProcessPoolExecutor(max(1, min(a.workers, 2))) as pool:
        if a.tune:
            tuning = tune(pool, controllers, a.duration, a.budget)
            Path(a.tuning_out).parent.mkdir(parents=True, exist_ok=True)
            Path(a.tuning_out).write_text(json.dumps({"budget": a.budget, "tuning_tasks": list(TUNING_TASKS),
                                                      "duration_s": a.duration, "spaces": SPACES,
                                                      "results": tuning}, indent=1) + "\n")
        if a.select:
            doc = json.loads(Path(a.tuning_out).read_text())
            doc["selection"] = select(pool, doc["results"], controllers, tasks, a.duration, a.select)
            doc["selection_top"] = a.select
            Path(a.tuning_out).write_text(json.dumps(doc, indent=1) + "\n")
        jobs = [{"controller": c, "task": t, "duration": a.duration} for t in tasks for c in controllers]
        rows = list(pool.map(run_one, jobs))
    summ = summarize(rows, controllers, tasks)
    print(fmt_table(rows, controllers, tasks))
    print()
    for c, s in summ.items():
        if c.startswith("_"):
            print(f"no controller bounded on: {', '.join(s)}")
            continue
        print(f"{c:<17} bounded {s['bounded']}/{len(tasks)}, best on {len(s['best_on'])}, within 2× of the best "
              f"on {s['within_2x_of_best']}; unbounded: {', '.join(s['unbounded']) or '—'}")
    try:
        from common import env_info
        env = env_info()
    except Exception as e:  # noqa: BLE001  the environment record is informative only
        env = {"error": str(e)}
    out = {"benchmark": "tasks", "environment": env, "duration_s": a.duration, "controllers":
           {c: {"config": CONTROLLERS[c][0], "overrides": CONTROLLERS[c][1]} for c in controllers},
           "tasks": {t: TASKS[t] for t in tasks}, "rows": rows, "summary": summ, "wall_time_s": time.time() - t0,
           "bounded_definition": "finite; |e_p| < 0.1 rad and |λ̃| < 5 N over the last 0.5 s; "
                                 "no joint at its torque limit for more than 0.1 s in a row"}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"\n{len(rows)} runs in {time.time() - t0:.0f} s → {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

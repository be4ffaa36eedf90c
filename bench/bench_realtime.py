"""Realtime 1 kHz over ROS 2: plant + controller + recorder, runs in a row, against the targets.

    source tools/env.sh && python bench/bench_realtime.py [--runs 5] [--seconds 60]

Per run: the demo's runner (fjr_control/demo.py) in realtime mode on ``config/tuned.yaml``,
with and without SCHED_FIFO for plant and controller; in the same invocation the lockstep
run of the same config (the tracking reference) and a minimal **echo** node in the
controller's place — the same messages in and out, QoS and wait-set loop, no law — whose
state-stamp → command latency at the plant is the floor the controller is compared with.
Writes bench/results/realtime.json (the README table comes from it) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write_results

from fjr_control.demo import run_demo

ROOT = Path(__file__).resolve().parents[1]

ECHO = r'''
import sys, rclpy
from rclpy.node import Node
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from fjr_common.interfaces import command_stamp_label
from fjr_common.rt_loop import Loop, apply_realtime, freeze_gc

# The minimal answer to each state: the controller's messages, QoS (reliable, depth 1 in,
# 10000 out) and loop (wait set woken by the joint state, wrench taken with it), no law.
argv = sys.argv
prio = 0
for a, b in zip(argv, argv[1:]):
    if a == "-p" and b.startswith("realtime_priority:="):
        prio = int(b.split("=", 1)[1])
rclpy.init(args=argv)
node = Node("controller", allow_undeclared_parameters=True, automatically_declare_parameters_from_overrides=True)
loop = Loop(node, "waitset")
pub = node.create_publisher(Float64MultiArray, "effort_controller/commands", 10000)
from fjr.msg import ControllerState
state_pub = node.create_publisher(ControllerState, "~/state", 10000)   # matched by the recorder, never used
cmd = Float64MultiArray(data=[0.0, 0.0])
dim = MultiArrayDimension(label="", size=2, stride=2)
cmd.layout.dim = [dim]
wr = {"f": None}
def on_wrench(m):
    wr["f"] = m
def on_state(m):
    s = m.header.stamp
    dim.label = command_stamp_label(s.sec * 1_000_000_000 + s.nanosec)
    cmd.data = [m.effort[2], m.effort[3]]      # hold the rotors: τ = K (q_m − q), the plant's own effort
    pub.publish(cmd)
loop.subscribe(WrenchStamped, "contact_wrench", on_wrench, 1, wakes=False)
loop.subscribe(JointState, "joint_states", on_state, 1)
print("echo: " + apply_realtime(prio) + ", gc frozen after start-up", flush=True)
freeze_gc()
try:
    while loop.ok():
        loop.spin_once(0.01)
except (KeyboardInterrupt, Exception):
    pass
'''


def one(config: Path, mode: str, seconds: float, prio: int, work: Path, tag: str, echo: Path | None = None) -> dict:
    out = work / tag
    code = run_demo(config, out, mode, seconds, prio,
                    controller_cmd=[sys.executable, str(echo)] if echo is not None else None)
    s = json.loads((out / "summary.json").read_text())
    s["exit_code"] = code
    return s


def row(s: dict) -> dict:
    """What the table and the targets need from one run's summary."""
    w = next((v for k, v in s.items() if k.startswith("[5,") and k != "[5,10]" and v), None) or s.get("[5,10]") or {}
    rt = s.get("realtime", {})
    rec = (s.get("stats") or {}).get("recorder") or {}
    missed = {k: m["missed"] for k, m in rec.get("missed", {}).items()}
    procs = s.get("processes", {})
    ctrl = (s.get("stats") or {}).get("controller") or {}
    diverged = not (w.get("max_abs_position_error_rad") or 9) < 0.1
    stops = ctrl.get("supervisor_stops") or 0
    return {"ok": s.get("ok"), "problems": s.get("problems"),
            "outcome": "safe stop" if stops else ("diverged" if diverged else "held"),
            "supervisor_stops": stops, "restarts": ctrl.get("restarts"), "restart_causes": ctrl.get("restart_causes"),
            "max_abs_position_error_rad": w.get("max_abs_position_error_rad"),
            "max_abs_force_error_N": w.get("max_abs_force_error_N"),
            "torque_total_variation_Nm_per_s": w.get("torque_total_variation_Nm_per_s"),
            "on_time_fraction": rt.get("on_time_fraction"),
            "answered_in_time_fraction": rt.get("answered_in_time_fraction"),
            "late_ticks": rt.get("late_ticks"), "command_timeouts": rt.get("command_timeouts"),
            "command_latency_ms": rt.get("command_latency_ms"), "recorder_missed": missed,
            "processes": procs, "cpu_total_cores": sum(p["cpu_cores"] for p in procs.values()) if procs else None}


def soak(config: Path, seconds: float) -> int:
    """`make soak`: one long realtime run with SCHED_FIFO: memory slopes, constraint drift, late ticks, messages
    published vs recorded."""
    work = Path(tempfile.mkdtemp(prefix="fjr-soak-"))
    s = one(config, "realtime", seconds, 10, work, "soak")
    r = row(s)
    ps = (s.get("stats") or {}).get("plant") or {}
    rec = (s.get("stats") or {}).get("recorder") or {}
    procs = s.get("processes", {})
    out = {"config": str(config), "seconds": seconds, "ok": s.get("ok"), "problems": s.get("problems"),
           "rss_slope_mb_per_min": {n: p.get("rss_slope_mb_per_min") for n, p in procs.items()},
           "rss_growth_mb_after_warmup": {n: p.get("rss_growth_mb_after_warmup") for n, p in procs.items()},
           "rss_mb_series": {n: p.get("rss_mb_series") for n, p in procs.items()},
           "max_abs_sigma": s.get("max_constraint_residual"), "plant_max_abs_sigma": ps.get("max_abs_sigma"),
           "late_ticks": ps.get("late_ticks"), "skipped_states": ps.get("skipped_states"),
           "lateness_ms": ps.get("lateness"), "command_timeouts": ps.get("timeouts"),
           "published_vs_recorded": rec.get("missed"), "tracking": r}
    path = write_results("soak", out)
    print(f"\nsoak: {seconds:g} s realtime at 1 kHz, SCHED_FIFO 10, {config.name}: ok {out['ok']}")
    for n in procs:
        print(f"  {n:<11} RSS slope {out['rss_slope_mb_per_min'][n] or float('nan'):+.3f} MB/min, growth after "
              f"warm-up {out['rss_growth_mb_after_warmup'][n] or float('nan'):+.2f} MB")
    print(f"  max |σ| {out['max_abs_sigma']:.2e}; late ticks {out['late_ticks']} ({out['skipped_states']} states "
          f"skipped); command timeouts {out['command_timeouts']}")
    for k, m in (out["published_vs_recorded"] or {}).items():
        print(f"  {k:<17} published {m['published']:>8}  recorded {m['received']:>8}  missed {m['missed']}")
    print(f"wrote {path}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "config" / "tuned.yaml"))
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--priorities", default="10,0", help="SCHED_FIFO priorities to run (0 = none)")
    ap.add_argument("--cpus", default="", help="confine every process to these CPUs, e.g. '0' (taskset -c 0: "
                    "the emulation of a host twice as slow); default: all")
    ap.add_argument("--name", default="realtime", help="results file name (bench/results/<name>.json)")
    ap.add_argument("--soak", action="store_true", help="one long run (--seconds, SCHED_FIFO 10): memory slope, "
                    "constraint drift, late-tick bursts, published vs recorded; writes bench/results/soak.json")
    a = ap.parse_args(argv)
    if a.soak:
        return soak(Path(a.config), a.seconds)
    config = Path(a.config)
    if a.cpus:                                    # inherited by every process the runs start, as taskset does
        os.sched_setaffinity(0, {int(c) for c in a.cpus.split(",")})
    from fjr_common.params import load_yaml_section
    from fjr_plant.plant_config import PLANT_SCHEMA

    work = Path(tempfile.mkdtemp(prefix="fjr-bench-rt-"))
    t0 = time.time()
    result: dict = {"config": str(config), "seconds": a.seconds, "runs": a.runs,
                    "cpus": sorted(os.sched_getaffinity(0)), "rate_hz":
                    PLANT_SCHEMA.validate(load_yaml_section(config, "plant"))["rate_hz"]}
    lock = one(config, "lockstep", a.seconds, 0, work, "lockstep")
    result["lockstep"] = row(lock)
    echo = work / "echo.py"
    echo.write_text(ECHO)
    result["echo"] = {}
    result["realtime"] = {}
    for prio in [int(p) for p in a.priorities.split(",")]:
        key = f"sched_fifo_{prio}" if prio else "normal"
        result["echo"][key] = row(one(config, "realtime", min(a.seconds, 30.0), prio, work, f"echo_{key}", echo))
        result["realtime"][key] = [row(one(config, "realtime", a.seconds, prio, work, f"rt_{key}_{i}"))
                                   for i in range(a.runs)]
    result["wall_s"] = time.time() - t0
    # targets
    L = result["lockstep"]
    targets = {}
    for key, runs in result["realtime"].items():
        e99 = (result["echo"][key]["command_latency_ms"] or {}).get("p99_ms")
        t = {
            "divergences": sum(r["outcome"] == "diverged" for r in runs),
            "safe_stops": sum(r["outcome"] == "safe stop" for r in runs),
            "held": sum(r["outcome"] == "held" for r in runs),
            "tracking_ratio_e_p": max((r["max_abs_position_error_rad"] or np.inf) / L["max_abs_position_error_rad"]
                                      for r in runs),
            "tracking_ratio_lambda": max((r["max_abs_force_error_N"] or np.inf) / L["max_abs_force_error_N"]
                                         for r in runs),
            "tv_ratio": max(max(np.divide(r["torque_total_variation_Nm_per_s"] or [np.inf],
                                          L["torque_total_variation_Nm_per_s"])) for r in runs),
            "on_time_min": min((r["on_time_fraction"] or 0.0) for r in runs),
            "answered_in_time_min": min((r["answered_in_time_fraction"] or 0.0) for r in runs),
            "latency_p99_ms_max": max((r["command_latency_ms"] or {}).get("p99_ms", np.inf) for r in runs),
            "echo_latency_p99_ms": e99,
            "recorder_missed_total": sum(sum(r["recorder_missed"].values()) for r in runs),
            "cpu_total_cores_max": max((r["cpu_total_cores"] or np.inf) for r in runs),
        }
        t["latency_ratio_to_echo"] = t["latency_p99_ms_max"] / e99 if e99 else None
        one_core = len(result["cpus"]) == 1
        on_time_target, answered_target = (0.995, 0.99) if one_core else (0.999, 0.995)
        t["targets"] = {"on_time": on_time_target, "answered_in_time": answered_target, "cpu_total_cores": 0.6}
        t["met"] = {"divergences": t["divergences"] == 0, "tracking": t["tracking_ratio_e_p"] <= 1.2
                    and t["tracking_ratio_lambda"] <= 1.2, "tv": t["tv_ratio"] <= 2.0,
                    "on_time": t["on_time_min"] >= on_time_target,
                    "answered": t["answered_in_time_min"] >= answered_target,
                    "latency": t["latency_ratio_to_echo"] is not None and t["latency_ratio_to_echo"] <= 1.2,
                    "recorder": t["recorder_missed_total"] == 0, "cpu": t["cpu_total_cores_max"] <= 0.6}
        targets[key] = t
    result["targets"] = targets
    path = write_results(a.name, result)
    print(f"\nrealtime bench: {a.runs} × {a.seconds:g} s at {result['rate_hz']:g} Hz, {config.name}; "
          f"lockstep max|e_p| {L['max_abs_position_error_rad']:.3e} rad, max|λ̃| {L['max_abs_force_error_N']:.3e} N")
    hdr = (f"{'scheduling':<14} {'run':>3} {'max|e_p|':>10} {'max|λ̃|':>9} {'TV':>11} {'on time':>8} {'answered':>9} "
           f"{'lat p50/p99/max ms':>20} {'missed':>6} {'CPU cores (p/c/r)':>20} {'RSS MB end':>14} outcome")
    print(hdr)
    for key, runs in result["realtime"].items():
        for i, r in enumerate(runs):
            lat = r["command_latency_ms"] or {}
            pr = r["processes"]
            cpu = "/".join(f"{pr[n]['cpu_cores']:.2f}" for n in ("plant", "controller", "recorder") if n in pr)
            rss = "/".join(f"{pr[n]['rss_mb_at_end']:.0f}" for n in ("plant", "controller", "recorder") if n in pr)
            tv = "/".join(f"{x:.1f}" for x in r["torque_total_variation_Nm_per_s"] or [])
            print(f"{key:<14} {i:>3} {r['max_abs_position_error_rad'] or float('nan'):>10.3e} "
                  f"{r['max_abs_force_error_N'] or float('nan'):>9.2e} {tv:>11} "
                  f"{100 * (r['on_time_fraction'] or 0):>7.2f}% {100 * (r['answered_in_time_fraction'] or 0):>8.2f}% "
                  f"{lat.get('p50_ms', 0):>6.3f}/{lat.get('p99_ms', 0):.3f}/"
                  f"{lat.get('max_ms', 0):.2f} {sum(r['recorder_missed'].values()):>6} {cpu:>20} {rss:>14} "
                  f"{r['outcome']}")
        e = result["echo"][key]["command_latency_ms"] or {}
        print(f"{key:<14} echo latency p50/p99/max {e.get('p50_ms', 0):.3f}/{e.get('p99_ms', 0):.3f}/"
              f"{e.get('max_ms', 0):.2f} ms; "
              f"targets met: {targets[key]['met']}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

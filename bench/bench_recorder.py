"""Cost of the recorder at the closed loop's message rate, and what it writes.

    python bench/bench_recorder.py                 # 60 s per run, writes bench/results/recorder.json
    python bench/bench_recorder.py --seconds 10    # shorter

Run inside ``source tools/env.sh`` after ``make build`` (the recorder is started from the
colcon install, as ``ros2 run fjr recorder`` would start it).

The load is the closed loop's: one message on each of the five recorded topics per
1 ms (joint_states, contact_wrench, constraint_state, effort_controller/commands,
controller/state; the 2-link arm's message sizes), published by a separate process of
this script (``--publisher``) with the wall clock (``time.time_ns()``) as header stamp,
so the recorder's receive time minus the stamp is the delivery lag. Three runs, one
after the other, each in its own ROS domain (localhost only):

* **baseline**: the same publisher and a bare subscriber process (``--counter``: the
  same five reliable subscriptions in the recorder's loop style — raw takes of all that
  arrived every 10 ms — each message only counted): the cost of receiving the messages in
  rclpy at all, for the ratio;
* **recorder**, once per ``--loops`` entry (default ``waitset,executor``): the same
  publisher and ``recorder`` (sink=save, defaults otherwise) for ``--seconds``;
* **closed loop** (with ``--closed-loop``): the real plant and controller with the
  recorder (bench_realtime.py measures that loop in full).

Measured: CPU share of each process over the steady part of the run (psutil,
user+system CPU seconds / wall seconds, in % of one core); the recorder's receive lag
(p50/p99/max, from its ``stats_path`` JSON); messages sent vs recorded (dropped); the time
the recorder spent sending to Rerun; the .rrd size per simulated second. What a viewer
sees lags by at most one more flush period (0.1 s): rows are sent in batches.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # repo root: bench, fjr_control

TOPICS = ("joint_states", "contact_wrench", "constraint_state", "effort_controller/commands", "controller/state")
JOINTS = ["shoulder", "elbow"]
ROTORS = ["shoulder_rotor", "elbow_rotor"]


# --------------------------------------------------------------------------- child processes
def _node(name: str):
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    return rclpy.create_node(name)


def _stop_flag() -> list:
    flag: list = []
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: flag.append(1))
    return flag


def run_publisher(rate_hz: float, seconds: float, wait_subscribers: int, report: str) -> None:
    """Publish the five topics at rate_hz for seconds (after every topic has a subscriber)."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from fjr.msg import ConstraintState, ControllerState

    stop = _stop_flag()
    node = _node("bench_publisher")
    types = (JointState, WrenchStamped, ConstraintState, Float64MultiArray, ControllerState)
    pubs = [node.create_publisher(t, name, 1000) for t, name in zip(types, TOPICS)]
    while not stop and min(p.get_subscription_count() for p in pubs) < wait_subscribers:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)
    js = JointState(name=JOINTS + ROTORS, position=[0.5, 0.9, 0.55, 0.95], velocity=[0.0] * 4, effort=[0.0] * 4)
    w = WrenchStamped()
    cs = ConstraintState(multipliers=[5.0], residual=[0.0], velocity_residual=[0.0], applied_torque=[0.0, 0.0])
    cmd = Float64MultiArray(data=[0.0, 0.0])
    ctl = ControllerState(q2d=[0.785], e_p=[0.0], e_p_dot=[0.0], lambda_d=[5.0], lambda_measured=[5.0],
                          lambda_tilde=[0.0], e_lambda=[0.0], s=[0.0, 0.0], z1_tilde=[0.0, 0.0],
                          z2_tilde=[0.0, 0.0], tau_raw=[0.0, 0.0], tau=[0.0, 0.0])
    period = 1.0 / rate_hz
    count = int(round(seconds * rate_hz))
    sent = 0
    Path(report + ".started").touch()
    t_start = time.perf_counter()
    t_next = t_start
    for k in range(count):
        if stop:
            break
        now = time.time_ns()
        sec, nsec = divmod(now, 1_000_000_000)
        for m in (js, w, cs, ctl):
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        ctl.state_stamp = js.header.stamp
        x = 1e-3 * k
        js.position[0] = 0.5 + x
        w.wrench.force.x = -5.0 - x
        cs.multipliers[0] = 5.0 + x
        cmd.data[0] = x
        ctl.rho = x
        pubs[0].publish(js)
        pubs[1].publish(w)
        pubs[2].publish(cs)
        pubs[3].publish(cmd)
        pubs[4].publish(ctl)
        sent += 1
        t_next += period
        d = t_next - time.perf_counter()
        if d > 0:
            time.sleep(d)
    elapsed = time.perf_counter() - t_start
    Path(report).write_text(json.dumps({"sent_per_topic": sent, "elapsed_s": elapsed,
                                        "achieved_hz": sent / elapsed if elapsed else 0.0}))
    node.destroy_node()
    rclpy.try_shutdown()


def run_counter(report: str, loop: str) -> None:
    """Subscribe the five topics like the recorder (reliable, depth 10000, its loop: 'waitset' =
    fjr_common.rt_loop, raw, every 10 ms take all; 'executor' = SingleThreadedExecutor); only count."""
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from fjr.msg import ConstraintState, ControllerState
    from fjr_common.rt_loop import Loop

    stop = _stop_flag()
    node = _node("bench_counter")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE)
    counts = dict.fromkeys(TOPICS, 0)
    types = (JointState, WrenchStamped, ConstraintState, Float64MultiArray, ControllerState)
    lp = Loop(node, loop)
    for t, name in zip(types, TOPICS):
        lp.subscribe(t, name, lambda _m, n=name: counts.__setitem__(n, counts[n] + 1), qos, wakes=False, raw=True)
    while not stop:
        lp.spin_once(0.01 if loop == "waitset" else 0.1)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        lp.spin_once(0.01)
    Path(report).write_text(json.dumps({"counts": counts}))


# --------------------------------------------------------------------------- the runs
def _env(domain: int) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")
    return env


def _exe(name: str) -> str:
    from ament_index_python.packages import get_package_prefix

    return str(Path(get_package_prefix("fjr")) / "lib" / "fjr" / name)


class Proc:
    def __init__(self, cmd: list[str], env: dict, log: Path):
        self.log = log
        self.fh = open(log, "wb")
        self.p = subprocess.Popen(cmd, env=env, stdout=self.fh, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL, start_new_session=True)
        import psutil

        self.ps = psutil.Process(self.p.pid)
        self._cpu0 = None
        self._t0 = None

    def cpu(self) -> float:
        t = self.ps.cpu_times()
        return t.user + t.system

    def mark(self) -> None:
        self._cpu0, self._t0 = self.cpu(), time.monotonic()

    def share(self) -> float:
        """% of one core since mark()."""
        return 100.0 * (self.cpu() - self._cpu0) / (time.monotonic() - self._t0)

    def stop(self, sig=signal.SIGINT, timeout: float = 30.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self.fh.close()
        return self.p.returncode

    def text(self) -> str:
        return self.log.read_text(errors="replace")


def _publisher(env, work, tag, seconds, rate, subscribers=1) -> tuple[Proc, Path]:
    report = work / f"{tag}_publisher.json"
    p = Proc([sys.executable, __file__, "--publisher", "--rate", str(rate), "--seconds", str(seconds),
              "--subscribers", str(subscribers), "--report", str(report)], env, work / f"{tag}_publisher.log")
    return p, report


def _steady(procs: list[Proc], seconds: float, warmup: float) -> float:
    """Wait warmup, mark CPU, wait until 0.5 s before the end; returns the measured span."""
    time.sleep(warmup)
    for p in procs:
        p.mark()
    span = max(seconds - warmup - 0.5, 1.0)
    time.sleep(span)
    return span


def baseline_run(work: Path, domain: int, seconds: float, rate: float, loop: str) -> dict:
    env = _env(domain)
    rep = work / "counter.json"
    counter = Proc([sys.executable, __file__, "--counter", "--loop", loop, "--report", str(rep)], env,
                   work / "counter.log")
    pub, pub_rep = _publisher(env, work, "baseline", seconds, rate)
    _wait_started(pub_rep, pub, 60)
    _steady([counter, pub], seconds, warmup=1.0)
    cpu = {"counter": counter.share(), "publisher": pub.share()}
    pub.p.wait(seconds + 30)
    counter.stop()
    return {"loop": loop, "cpu_percent": cpu, "publisher": json.loads(pub_rep.read_text()),
            "counts": json.loads(rep.read_text())["counts"]}


def _wait_started(report: Path, pub: Proc, timeout: float) -> None:
    """Until the publisher has matched its subscriber and begun publishing."""
    started = Path(str(report) + ".started")
    end = time.monotonic() + timeout
    while not started.exists():
        if pub.p.poll() is not None or time.monotonic() > end:
            raise RuntimeError(f"the bench publisher did not start:\n{pub.text()}")
        time.sleep(0.05)


def recorder_run(work: Path, domain: int, seconds: float, rate: float, loop: str) -> dict:
    env = _env(domain)
    rrd, stats = work / "bench.rrd", work / "stats.json"
    rec = Proc([_exe("recorder"), "--ros-args", "-p", "sink:=save", "-p", f"path:={rrd}",
                "-p", f"stats_path:={stats}", "-p", f"loop:={loop}"], env, work / "recorder.log")
    pub, pub_rep = _publisher(env, work, "recorder", seconds, rate)
    _wait_started(pub_rep, pub, 60)
    _steady([rec, pub], seconds, warmup=1.0)
    cpu = {"recorder": rec.share(), "publisher": pub.share()}
    pub.p.wait(seconds + 30)
    time.sleep(0.5)
    t0 = time.monotonic()
    code = rec.stop(signal.SIGINT)
    stop_s = time.monotonic() - t0
    st = json.loads(stats.read_text())
    sent = json.loads(pub_rep.read_text())
    size = rrd.stat().st_size
    sim_s = sent["sent_per_topic"] / rate
    out = {"loop": loop, "cpu_percent": cpu, "publisher": sent, "recorder_exit_code": code,
           "stop_time_s": stop_s,
           "counts": st["counts"], "dropped": {k: sent["sent_per_topic"] - v for k, v in st["counts"].items()},
           "lag_receive_minus_stamp": st["lag_receive_minus_stamp"], "flushes": st["flushes"],
           "flush_total_s": st["flush_total_s"], "flush_max_ms": st["flush_max_ms"],
           "values_logged": st["values_logged"], "rrd_bytes": size, "simulated_s": sim_s,
           "rrd_MB_per_simulated_s": size / 1e6 / sim_s}
    rrd.unlink()
    return out


def loop_run(work: Path, domain: int, seconds: float) -> dict:
    env = _env(domain)
    repo = Path(__file__).resolve().parent.parent
    config = repo / "config" / "paper.yaml"
    rrd, stats = work / "loop.rrd", work / "loop_stats.json"
    rec = Proc([_exe("recorder"), "--ros-args", "-p", "sink:=save", "-p", f"path:={rrd}",
                "-p", f"stats_path:={stats}"], env, work / "loop_recorder.log")
    ctl = Proc([_exe("controller"), "--ros-args", "--params-file", str(config)], env, work / "loop_controller.log")
    time.sleep(3.0)   # recorder and controller up and discovered before the plant's state 0
    plant = Proc([_exe("plant"), "--ros-args", "--params-file", str(config), "-p", "timing_mode:=realtime",
                  "-p", f"duration_s:={seconds}"], env, work / "loop_plant.log")
    _steady([rec, ctl, plant], seconds, warmup=3.0)
    cpu = {"recorder": rec.share(), "controller": ctl.share(), "plant": plant.share()}
    try:
        plant.p.wait(seconds + 60)
    except subprocess.TimeoutExpired:
        plant.stop()
    time.sleep(1.0)
    ctl.stop()
    rec.stop(signal.SIGINT)
    plant.stop()
    st = json.loads(stats.read_text()) if stats.exists() else {}
    steps = None
    for line in plant.text().splitlines():
        if "duration reached:" in line:
            steps = int(line.split("duration reached:")[1].split("steps")[0])
    size = rrd.stat().st_size if rrd.exists() else 0
    # The realtime plant publishes from its start, before discovery has matched the recorder:
    # states before the first one recorded are "missed at start", the rest must all be there.
    first_last = st.get("first_last_stamp_ns", {}).get("joint_states")
    got = st["counts"]["joint_states"] if st else 0
    after_first = None if not first_last else (first_last[1] - first_last[0]) // 1_000_000 + 1
    out = {"cpu_percent": cpu, "plant_steps": steps, "plant_exit": plant.p.returncode,
           "counts": st.get("counts"), "lost_reported_by_dds": st.get("lost_reported_by_dds"), "rrd_bytes": size,
           "rrd_MB_per_simulated_s": size / 1e6 / seconds,
           "states_published": None if steps is None else steps + 1,
           "first_recorded_state_s": None if not first_last else first_last[0] * 1e-9,
           "states_published_from_first_recorded": after_first,
           "states_recorded": got,
           "states_recorded_vs_published": (None if steps is None or not st else
                                            f"{got} / {steps + 1} (from the first recorded, at t = "
                                            f"{first_last[0] * 1e-9:.3f} s: {got} / {after_first})"),
           "flush_total_s": st.get("flush_total_s")}
    out["missing_states"] = _gaps(rrd, "/joint_states/position/shoulder") if rrd.exists() else None
    if rrd.exists():
        rrd.unlink()
    return out


def _gaps(rrd: Path, entity: str, period_ns: int = 1_000_000) -> dict:
    """Where states are missing in a recorded series (1 ms stamps): count and first runs."""
    import numpy as np
    import pyarrow as pa
    from rerun.chunk import RrdReader

    t = []
    for ch in RrdReader(str(rrd)).stream():
        if ch.entity_path == entity and not ch.is_static:
            t += ch.to_record_batch().column("sim_time").cast(pa.int64()).to_pylist()
    t = np.unique(np.asarray(t, dtype=np.int64))
    if t.size < 2:
        return {"missing": None, "runs": []}
    d = np.diff(t) // period_ns - 1
    idx = np.nonzero(d > 0)[0]
    return {"missing": int(d[idx].sum()),
            "runs": [{"after_s": float(t[i] * 1e-9), "count": int(d[i])} for i in idx[:20]]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="length of each run (default 60)")
    ap.add_argument("--rate", type=float, default=1000.0, help="messages per topic per second (default 1000)")
    ap.add_argument("--closed-loop", action="store_true", help="also a closed-loop run (plant + controller + "
                    "recorder; bench_realtime.py measures that loop in full)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the bare-subscriber baseline")
    ap.add_argument("--loop-only", action="store_true", help="only the closed-loop run (results not written)")
    ap.add_argument("--loops", default="waitset,executor",
                    help="recorder runs, one per loop style (default waitset,executor; the first is also the "
                         "baseline's)")
    ap.add_argument("--loop", default="waitset", help=argparse.SUPPRESS)
    ap.add_argument("--publisher", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--counter", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--subscribers", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--report", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.publisher:
        run_publisher(a.rate, a.seconds, a.subscribers, a.report)
        return 0
    if a.counter:
        run_counter(a.report, a.loop)
        return 0

    from bench.common import write_results

    base_domain = 150 + os.getpid() % 60    # 150..209: apart from the tests' 1..101
    executors = [] if a.loop_only else [e for e in a.loops.split(",") if e]
    results: dict = {"seconds": a.seconds, "rate_hz": a.rate,
                     "load_average_1min_at_start": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(prefix="fjr_bench_recorder_") as tmp:
        work = Path(tmp)
        if not a.no_baseline and executors:
            print(f"baseline: bare subscriber ({executors[0]} loop), {a.seconds:g} s ...", flush=True)
            results["baseline"] = baseline_run(work, base_domain, a.seconds, a.rate, executors[0])
        for k, ex in enumerate(executors):
            print(f"recorder ({ex} loop): {a.seconds:g} s ...", flush=True)
            results["recorder" if k == 0 else f"recorder_{ex}"] = recorder_run(
                work, base_domain + 1 + k, a.seconds, a.rate, ex)
        if a.closed_loop or a.loop_only:
            print(f"closed loop: plant + controller + recorder, {a.seconds:g} s ...", flush=True)
            try:
                results["closed_loop"] = loop_run(work, base_domain + 9, a.seconds)
            except Exception as e:  # noqa: BLE001 - report, keep the other figures
                results["closed_loop"] = {"error": repr(e)}
    results["load_average_1min_at_end"] = os.getloadavg()[0]
    rows = []
    for key in [k for k in results if k.startswith("recorder")]:
        r = results[key]
        lag = r["lag_receive_minus_stamp"]["joint_states"]
        ex = r["loop"]
        rows += [(f"[{ex}] publisher achieved", f"{r['publisher']['achieved_hz']:.0f} Hz × 5 topics"),
                 (f"[{ex}] recorder CPU", f"{r['cpu_percent']['recorder']:.1f} % of one core"),
                 (f"[{ex}]   of which sending to Rerun", f"{100 * r['flush_total_s'] / a.seconds:.1f} % "
                                                          f"({r['flushes']} flushes, max {r['flush_max_ms']:.1f} ms)"),
                 (f"[{ex}] receive lag p50 / p99 / max", f"{lag['p50_ms']:.2f} / {lag['p99_ms']:.2f} / "
                                                         f"{lag['max_ms']:.1f} ms"),
                 (f"[{ex}] dropped (sent − recorded)", ", ".join(f"{k}={v}" for k, v in r["dropped"].items())),
                 (f"[{ex}] stop (SIGINT → exit)", f"{r['stop_time_s']:.2f} s"),
                 (f"[{ex}] .rrd size", f"{r['rrd_MB_per_simulated_s']:.2f} MB per simulated s")]
    if "baseline" in results and "recorder" in results:
        b = results["baseline"]["cpu_percent"]["counter"]
        rows.append((f"[{results['baseline']['loop']}] bare subscriber CPU (baseline)",
                     f"{b:.1f} % → recorder / baseline = {results['recorder']['cpu_percent']['recorder'] / b:.2f}"))
    c = results.get("closed_loop")
    if c and "error" not in c:
        rows += [("closed loop: recorder CPU", f"{c['cpu_percent']['recorder']:.1f} % (controller "
                                               f"{c['cpu_percent']['controller']:.1f} %, plant "
                                               f"{c['cpu_percent']['plant']:.1f} %)"),
                 ("closed loop: states recorded / published", str(c["states_recorded_vs_published"])),
                 ("closed loop: missing states (runs)", f"{c['missing_states']['missing']} "
                  + str([(round(r['after_s'], 3), r['count']) for r in c['missing_states']['runs'][:5]])
                  + f"; lost as reported by DDS: {c['lost_reported_by_dds']}"),
                 ("closed loop: .rrd size", f"{c['rrd_MB_per_simulated_s']:.2f} MB per simulated s")]
    elif c:
        rows.append(("closed loop", c["error"]))
    rows.append(("load average (1 min) start / end", f"{results['load_average_1min_at_start']:.1f} / "
                                                    f"{results['load_average_1min_at_end']:.1f} on "
                                                    f"{os.cpu_count()} CPUs"))
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    if a.loop_only:
        print(json.dumps(results.get("closed_loop"), indent=1))
        return 0
    path = write_results("recorder", results)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

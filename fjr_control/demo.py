"""``make demo``: the closed loop over ROS 2 — plant, controller and recorder as real processes.

    source tools/env.sh
    python -m fjr_control.demo --config config/tuned.yaml --out out [--mode realtime|lockstep] [--rt-priority 10]

Starts the installed executables (what ``ros2 run fjr <exe>`` starts) with the config file:
the controller, the recorder (``.rrd`` and a ROS 2 bag), then the plant, which waits for
both (``start_after_subscribers``/``start_after_observers``) so the recording holds the run
from state 0. The recorder is the one observer: the run data (``<run>.npz``), the summary
(``summary.json``) and the figures are built from its bag. The summary judges the run —
``ok`` is false and the exit status 1 when the loop diverged, lost a message, or (realtime)
missed the timing targets — with the reasons; 2 for a bad configuration.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["main", "run_demo"]

START_TIMEOUT_S = 30.0        # for a node to come up (imports, compiled code), or state 0 to arrive
STOP_TIMEOUT_S = 10.0         # after SIGINT, before SIGTERM; and after SIGTERM, before SIGKILL
DOMAIN_IDS = range(1, 102)
OBSERVER_NICE = 10            # the recorder yields the CPU to plant and controller


# --------------------------------------------------------------------------- processes
def pick_domain_id() -> tuple[int, object | None]:
    """ROS_DOMAIN_ID from the environment, else one no other fjr process holds (the lock
    files test/conftest.py uses), with localhost-only discovery."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if os.environ.get("ROS_DOMAIN_ID"):
        return int(os.environ["ROS_DOMAIN_ID"]), None
    start = os.getpid()
    for k in range(len(DOMAIN_IDS)):
        domain = DOMAIN_IDS[(start + k) % len(DOMAIN_IDS)]
        fh = open(Path(tempfile.gettempdir()) / f"fjr-ros-domain-{domain}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        return domain, fh
    raise RuntimeError("no free ROS_DOMAIN_ID in 1..101")


def executable(exe: str) -> Path:
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix("fjr")) / "lib" / "fjr" / exe


class Proc:
    """One node process, in its own session, output in <out>/logs/<name>.log."""

    def __init__(self, name: str, args: list[str], log_dir: Path, *, nice: int = 0, cmd: list[str] | None = None):
        self.name = name
        self.log = log_dir / f"{name}.log"
        self.cmd = [*(cmd or [str(executable(name))]), *args]
        env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")
        with open(self.log, "wb") as fh:
            self.p = subprocess.Popen(self.cmd, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                      stdin=subprocess.DEVNULL, start_new_session=True,
                                      preexec_fn=(lambda: os.nice(nice)) if nice else None)

    def running(self) -> bool:
        return self.p.poll() is None

    @property
    def returncode(self):
        return self.p.poll()

    def stop(self) -> int:
        """SIGINT, then SIGTERM, then SIGKILL, STOP_TIMEOUT_S apart. The exit code."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.p.poll() is not None:
                break
            self.p.send_signal(sig)
            try:
                self.p.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                continue
        return self.p.wait()

    def usage(self) -> tuple[float, float]:
        """(CPU seconds of the process so far, all threads; resident memory in MB)."""
        try:
            stat = Path(f"/proc/{self.p.pid}/stat").read_text().rsplit(")", 1)[1].split()
            rss = int(Path(f"/proc/{self.p.pid}/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, IndexError, ValueError):
            return math.nan, math.nan
        return (int(stat[11]) + int(stat[12])) / os.sysconf("SC_CLK_TCK"), rss / 1e6

    def logged(self, *texts: str) -> bool:
        """Has the process written every one of these texts to its log?"""
        try:
            log = self.log.read_text(errors="replace")
        except OSError:
            return False
        return all(t in log for t in texts)

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log.read_text(errors="replace").splitlines()
        except OSError:
            text = []
        return "\n".join(f"    {ln}" for ln in text[-lines:])


# --------------------------------------------------------------------------- the recording
class BagData:
    """The messages of a recorder's bag, by stamp, as the run-data builder wants them."""

    def __init__(self, path: Path):
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        self.js: dict[int, object] = {}
        self.wrench: dict[int, object] = {}
        self.cs: dict[int, object] = {}
        self.state: dict[int, object] = {}     # controller answers (OK / SATURATED) by state stamp
        self.state_other: list = []            # REFUSED / STALE messages
        self.state_last = None
        self.commands: list = []
        ok = (0, 4)                            # ControllerState.STATUS_OK, STATUS_SATURATED
        with open(path, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _schema, channel, _message, msg in reader.iter_decoded_messages(log_time_order=False):
                topic = (channel.topic.rsplit("/", 1)[-1] if channel.topic != "/effort_controller/commands"
                         else "commands")
                if topic == "commands":
                    self.commands.append(np.array(msg.data))
                    continue
                ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                if topic == "joint_states":
                    self.js[ns] = msg
                elif topic == "contact_wrench":
                    self.wrench[ns] = msg
                elif topic == "constraint_state":
                    self.cs[ns] = msg
                elif topic == "state":
                    self.state_last = msg
                    (self.state.__setitem__(ns, msg) if msg.status in ok else self.state_other.append(msg))


# --------------------------------------------------------------------------- run data
def build_run_data(mon: BagData, pv: dict, cv: dict, mode: str):
    """RunData from the recorded messages; (run data, notes dict)."""
    from fjr_plant.plant_config import build_plant

    from .controller import build_controller
    from .rundata import RunData
    from .sim import _meta, _Task

    plant = build_plant(pv)
    ctrl = build_controller(cv)
    n, m = plant.n, plant.robot.m
    ind = plant.partition.independent
    names = list(pv["joint_names"]) + list(pv["rotor_joint_names"])
    meta = _meta(plant, ctrl, mode)
    meta.update(transport="ros2", config_controller_start_blend_s=cv["start.blend_time_s"])
    stamps = sorted(mon.js)
    answered = sorted(mon.state)
    notes = {"states": len(stamps), "answered": len(answered)}
    if not answered:
        return RunData(n, m, 1, meta), notes
    t0 = answered[0]
    keep = [s for s in stamps if s >= t0]
    notes["controller_start_offset_s"] = t0 * 1e-9          # the plant starts at t = 0
    rd = RunData(n, m, len(keep), meta)
    task = _Task(cv)
    sim = plant.sim
    unanswered = missing_cs = 0
    tau_hold = np.full(n, np.nan)
    for s in keep:
        js = mon.js[s]
        pos = dict(zip(js.name, js.position))
        vel = dict(zip(js.name, js.velocity))
        x = np.array([pos[j] for j in names[:n]] + [vel[j] for j in names[:n]]
                     + [pos[j] for j in names[n:]] + [vel[j] for j in names[n:]])
        q, qd, qm, qmd = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
        sim.x[:] = x
        o = sim.outputs()                          # the plant model at the measured state: x_ee
        cs = mon.cs.get(s)
        if cs is None:
            missing_cs += 1
        w = mon.wrench.get(s)
        st = mon.state.get(s)
        t = (s - t0) * 1e-9
        q2d_t, q2d_dot_t, lamd_t = task(t)
        row = dict(t=t, q=q, qd=qd, qm=qm, qmd=qmd, q2=q[ind], q2dot=qd[ind], q2d_task=q2d_t,
                   q2d_dot_task=q2d_dot_t, lamd_task=lamd_t, x_ee=o.x_ee,
                   lam=np.array(cs.multipliers) if cs is not None else o.lam,
                   sigma=np.array(cs.residual) if cs is not None else o.sigma,
                   sigma_dot=np.array(cs.velocity_residual) if cs is not None else o.sigma_dot,
                   force=np.array([w.wrench.force.x, w.wrench.force.y]) if w is not None else o.force)
        if st is not None:
            tau_hold = np.array(st.tau)
            row.update(lamd=np.array(st.lambda_d), q2d=np.array(st.q2d),
                       q2d_dot=np.array(st.e_p_dot) + qd[ind],        # ė_p = q̇2d − q̇2
                       e_lam=np.array(st.e_lambda), s=np.array(st.s), z1_tilde=np.array(st.z1_tilde),
                       z2_tilde=np.array(st.z2_tilde), rho=st.rho, V3=st.v3, tau_raw=np.array(st.tau_raw),
                       tau=tau_hold, compute_time_s=st.compute_time_s)
        else:
            unanswered += 1
            row.update(tau=tau_hold)                 # held: what the plant kept applying
        rd.append(**row)
    notes.update(unanswered_states=unanswered, missing_constraint_states=missing_cs)
    return rd, notes


# --------------------------------------------------------------------------- the demo
# realtime targets of the 1 kHz loop over ROS 2: what a run must hold to be ok
TARGET_ON_TIME = 0.999        # plant states published ≤ 1 period late, of those due
TARGET_ANSWERED = 0.995       # states whose command arrived before the next state was due
BOUNDED_E_P_RAD = 0.1         # |e_p| and |λ̃| over the second half: beyond these the loop diverged
BOUNDED_LAMBDA_N = 5.0
JUDGE_AFTER_S = 2.0           # runs shorter than twice this are not judged for divergence (start transient)


def judge(s: dict, mode: str, plant_stats: dict | None, rec_stats: dict | None) -> list[str]:
    """The reasons a run is not ok (empty: ok)."""
    problems = []
    half = s.get("second_half")
    if half:
        if not (half["max_abs_position_error_rad"] < BOUNDED_E_P_RAD
                and half["max_abs_force_error_N"] < BOUNDED_LAMBDA_N):
            problems.append(f"diverged: max |e_p| {half['max_abs_position_error_rad']:.3g} rad, max |λ̃| "
                            f"{half['max_abs_force_error_N']:.3g} N over the second half (bounded: < "
                            f"{BOUNDED_E_P_RAD} rad, < {BOUNDED_LAMBDA_N} N)")
    if rec_stats is not None:
        missed = {k: m["missed"] for k, m in rec_stats.get("missed", {}).items() if m["missed"]}
        if missed:
            problems.append(f"the recorder missed messages (by the publishers' counts): {missed}")
        if not rec_stats.get("missed"):
            problems.append("the recorder got nothing to count against")
    if mode == "realtime" and plant_stats is not None:
        due = plant_stats["states_due"]
        on_time = plant_stats["states_on_time"] / due
        answered = plant_stats["commands_answered_in_time"] / due
        s["realtime"] = {"states_due": due, "on_time_fraction": on_time, "answered_in_time_fraction": answered,
                         "late_ticks": plant_stats["late_ticks"], "skipped_states": plant_stats["skipped_states"],
                         "command_timeouts": plant_stats["timeouts"],
                         "command_latency_ms": plant_stats["command_latency"], "lateness_ms": plant_stats["lateness"]}
        if on_time < TARGET_ON_TIME:
            problems.append(f"{100 * on_time:.2f} % of states on time (target ≥ {100 * TARGET_ON_TIME:.1f} %)")
        if answered < TARGET_ANSWERED:
            problems.append(f"{100 * answered:.2f} % of states answered before the next was due "
                            f"(target ≥ {100 * TARGET_ANSWERED:.1f} %)")
    return problems


USAGE_FROM_S = 10.0           # CPU and memory are measured from this wall time after the plant's start
RSS_EVERY_S = 5.0             # memory series: one sample this often
RSS_WARMUP_S = 60.0           # memory growth is judged after this (imports, caches, queues filled)


def run_demo(config: Path, out: Path, mode: str | None, duration: float, rt_priority: int = 0, *,
             controller_cmd: list[str] | None = None) -> int:
    """The demo (module docstring); ``controller_cmd`` replaces the controller executable (the
    realtime bench's echo baseline)."""
    from fjr_common.params import ParameterError

    from .rundata import summary
    from .sim import format_table, load_config

    try:
        pv, cv = load_config(config)
    except ParameterError as e:
        print(f"demo: {e}", file=sys.stderr)
        return 2
    mode = mode or pv["timing_mode"]
    domain, _lock = pick_domain_id()
    run = f"{config.stem}_{mode}"
    out.mkdir(parents=True, exist_ok=True)
    log_dir = out / "logs"
    log_dir.mkdir(exist_ok=True)
    rrd, bag = out / f"{run}.rrd", out / f"{run}.mcap"
    stats = {name: out / "logs" / f"{name}_stats.json" for name in ("plant", "controller", "recorder")}
    for f in (bag, *stats.values()):
        f.unlink(missing_ok=True)
    rate = pv["rate_hz"]
    print(f"demo: {config} in {mode} mode, {duration:g} s of sim time at {rate:g} Hz, "
          f"ROS_DOMAIN_ID={domain}" + (f", SCHED_FIFO {rt_priority} for plant and controller" if rt_priority else "")
          + f", output in {out}/")

    procs: dict[str, Proc] = {}
    problems: list[str] = []
    params = ["--ros-args", "--params-file", str(config)]
    loop = ["-p", f"realtime_priority:={rt_priority}"]
    t_start = time.monotonic()
    try:
        procs["controller"] = Proc("controller", params + loop + ["-p", f"stats_path:={stats['controller']}"]
                                   + (["-p", "use_sim_time:=false"] if mode == "realtime" else []), log_dir,
                                   cmd=controller_cmd)
        rec_prio = ["-p", f"realtime_priority:={max(rt_priority - 5, 1)}"] if rt_priority else []
        procs["recorder"] = Proc("recorder", params + rec_prio + ["-p", "sink:=save", "-p", f"path:={rrd}",
                                                       "-p", f"bag_path:={bag}",
                                                       "-p", f"stats_path:={stats['recorder']}"],
                                 log_dir, nice=0 if rt_priority else OBSERVER_NICE)
        # up, and the recorder matched to the controller's topics (the plant waits for its own)
        started = {"controller": ("gc frozen after start-up",),
                   "recorder": ("'/effort_controller/commands': publisher matched",
                                "'/controller/state': publisher matched")}
        end = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < end and not all(p.logged(*started[n]) for n, p in procs.items()):
            if any(not p.running() for p in procs.values()):
                break
            time.sleep(0.05)
        for name, p in procs.items():
            if not p.running() or not p.logged(*started[name]):
                print(f"demo: the {name} did not come up (exit {p.returncode}):\n{p.tail()}", file=sys.stderr)
                return 2 if p.returncode == 2 else 1
        procs["plant"] = plant = Proc("plant", params + loop + [
            "-p", f"duration_s:={duration!r}", "-p", f"timing_mode:={mode}", "-p", "start_after_subscribers:=2",
            "-p", "start_after_observers:=1", "-p", f"stats_path:={stats['plant']}"], log_dir)
        print("demo: nodes up (controller, recorder, plant); the loop runs ...", flush=True)
        timeout = START_TIMEOUT_S + 30.0 * duration       # generous: a loaded 2-core machine
        t_plant = time.monotonic()
        first = last = None                                # (wall, {name: (cpu s, rss MB)})
        series: list = []                                  # every RSS_EVERY_S: (t, {name: rss MB})
        while plant.running():
            now = time.monotonic()
            if now - t_plant > timeout:
                problems.append(f"the plant did not finish within {timeout:g} s")
                break
            if now - t_plant >= USAGE_FROM_S:
                sample = (now, {n: p.usage() for n, p in procs.items()})
                first = first or sample
                last = sample
                if not series or now - t_plant - series[-1][0] >= RSS_EVERY_S:
                    series.append((now - t_plant, {n: u[1] for n, u in sample[1].items()}))
            time.sleep(0.25)
        usage = {}
        if first is not None and last is not None and last[0] > first[0]:
            span = last[0] - first[0]
            for n in procs:
                usage[n] = {"cpu_cores": (last[1][n][0] - first[1][n][0]) / span,
                            "cpu_ms_per_period": (last[1][n][0] - first[1][n][0]) / span * 1e3 / rate,
                            f"rss_mb_at_{USAGE_FROM_S:g}s": first[1][n][1], "rss_mb_at_end": last[1][n][1],
                            "window_s": [first[0] - t_plant, last[0] - t_plant],
                            "rss_mb_series": [[round(t, 1), round(r[n], 3)] for t, r in series]}
                pts = [(t, r[n]) for t, r in series if t >= RSS_WARMUP_S]
                if len(pts) >= 3:
                    t_, r_ = np.array(pts).T
                    usage[n]["rss_slope_mb_per_min"] = float(np.polyfit(t_, r_, 1)[0] * 60)
                    usage[n]["rss_growth_mb_after_warmup"] = float(r_[-1] - r_[0])
        for name, p in procs.items():
            if name != "plant" and not p.running():
                problems.append(f"{name} exited early with {p.returncode}:\n{p.tail()}")
    except KeyboardInterrupt:
        problems.append("interrupted")
        usage = {}
    finally:
        # the recorder first: it drains what is queued while the controller's publishers still
        # exist to resend what it has not acknowledged (a starved recorder lags at the end)
        codes = {}
        for name in ("plant", "recorder", "controller"):
            if name in procs:
                codes[name] = procs[name].stop()
    wall = time.monotonic() - t_start
    for name in ("plant", "controller", "recorder"):
        if codes.get(name) != 0:
            problems.append(f"{name} exited with {codes.get(name)}:\n{procs[name].tail()}")
    loaded = {}
    for name, f in stats.items():
        try:
            loaded[name] = json.loads(f.read_text())
        except (OSError, ValueError):
            loaded[name] = None
            problems.append(f"{name}: no stats ({f})")
    if not bag.exists():
        problems.append(f"no bag was recorded ({bag})")
        print("demo: FAILED:\n  " + "\n  ".join(problems), file=sys.stderr)
        return 1
    data = BagData(bag)
    rd, notes = build_run_data(data, pv, cv, mode)
    if rd.size == 0:
        problems.append("no samples: the controller answered no state")
    elif mode == "lockstep":
        if notes.get("unanswered_states"):
            problems.append(f"lockstep: {notes['unanswered_states']} states without a controller answer")
        if min(data.state) != 0:
            problems.append(f"lockstep: the controller's first answer is to the state at {min(data.state) * 1e-9:g} s")
    last_cs = data.cs[max(data.cs)] if data.cs else None
    last_st = data.state_last
    plant_refused = int(last_cs.refused_commands) if last_cs is not None else 0
    ctrl_refused = int(last_st.refused_states) if last_st is not None else 0
    deadline = int(last_st.deadline_misses) if last_st is not None else 0
    ps = loaded["plant"]
    extra = {"wall_time_s": wall, "real_time_factor": (float(rd["t"][-1]) / wall) if rd.size else math.nan,
             "config": str(config), "run": run, "ros_domain_id": domain, "rt_priority": rt_priority,
             "plant_refused_commands": plant_refused, "controller_refused_states": ctrl_refused,
             "plant_command_timeouts": int(last_cs.command_timeouts) if last_cs is not None else 0,
             "controller_stale_events": int(last_st.stale_events) if last_st is not None else 0,
             "commands_recorded": len(data.commands),
             "commands_finite": bool(all(np.isfinite(c).all() for c in data.commands)),
             "exit_codes": codes, "stats": loaded, "processes": usage, **notes}
    if not extra["commands_finite"]:
        problems.append("a non-finite command was published")
    from .rundata import WINDOWS
    windows = WINDOWS + (((5.0, duration),) if duration > 10 else ())    # and [5, end] for long runs
    s = summary(rd, mode=mode, control_rate_hz=rate, refused_messages=plant_refused + ctrl_refused,
                deadline_misses=deadline, extra=extra, windows=windows) if rd.size else {"mode": mode, **extra}
    if rd.size and rd["t"][-1] >= 2 * JUDGE_AFTER_S:
        t = rd["t"]
        half = t >= t[-1] / 2                      # the second half, once past the start transient
        e_p = np.abs(rd["q2d_task"] - rd["q2"])[half]
        e_l = np.abs(rd["lamd_task"] - rd["lam"])[half]
        s["second_half"] = {"max_abs_position_error_rad": float(np.nanmax(e_p)) if np.isfinite(e_p).all() else math.inf,
                            "max_abs_force_error_N": float(np.nanmax(e_l)) if np.isfinite(e_l).all() else math.inf}
    problems += judge(s, mode, ps, loaded["recorder"])
    s["ok"] = not problems
    s["problems"] = problems
    npz = rd.save(out / f"{run}.npz")
    (out / "summary.json").write_text(json.dumps(s, indent=2, default=str) + "\n")

    if rd.size:
        print(format_table([s]))
        print(f"{mode}: {notes['states']} states recorded, {notes['answered']} answered, refused {plant_refused} "
              f"commands (plant) + {ctrl_refused} states (controller), {deadline} deadline misses, "
              f"{extra['plant_command_timeouts']} command timeouts")
    if "realtime" in s:
        r = s["realtime"]
        lat = r["command_latency_ms"] or {}
        print(f"realtime: {100 * r['on_time_fraction']:.2f} % of {r['states_due']} states on time, "
              f"{100 * r['answered_in_time_fraction']:.2f} % answered before the next was due, {r['late_ticks']} late "
              f"ticks ({r['skipped_states']} states integrated without being published); state stamp → command at "
              f"the plant p50 {lat.get('p50_ms', math.nan):.3f} / p99 {lat.get('p99_ms', math.nan):.3f} / max "
              f"{lat.get('max_ms', math.nan):.3f} ms")
    rs = loaded["recorder"]
    if rs is not None:
        print("recorder: " + ", ".join(f"{k} {m['received']}/{m['published']}" for k, m in rs.get("missed", {}).items())
              + " (received/published)")
    if usage:
        print("processes: "
              + ", ".join(f"{n} {u['cpu_cores']:.2f} cores, {u['rss_mb_at_end']:.0f} MB" for n, u in usage.items())
              + f" (total {sum(u['cpu_cores'] for u in usage.values()):.2f} cores)")
    print(f"wrote {out / 'summary.json'}, {npz}, {bag}" + (f", {rrd}" if rrd.exists() else ""))
    try:
        from .figures import make_figures
    except ImportError as e:
        print(f"figures: skipped ({e})")
    else:
        if rd.size > 1:
            try:
                paths = make_figures(npz, out / "figures")
                print(f"figures: {len(paths)} PNGs in {out / 'figures'}")
            except Exception as e:  # noqa: BLE001 - figures are optional: report and go on
                print(f"figures: failed ({type(e).__name__}: {e})")
    print(f"demo: ok: {s['ok']}")
    if problems:
        print("demo: FAILED:\n  " + "\n  ".join(problems), file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fjr_control.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="config/tuned.yaml", help="parameter file (plant + controller)")
    ap.add_argument("--out", default="out", help="output folder (default out/)")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                    help="the plant's timing_mode (default: the file's)")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="SCHED_FIFO priority for plant and controller (0 = normal scheduling; needs root)")
    a = ap.parse_args(argv)
    return run_demo(Path(a.config), Path(a.out), a.mode, a.duration, a.rt_priority)


if __name__ == "__main__":
    sys.exit(main())

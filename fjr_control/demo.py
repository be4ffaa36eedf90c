"""``make demo``: the closed loop over ROS 2 — plant, controller and recorder as real processes.

    source tools/env.sh
    python -m fjr_control.demo --config config/tuned.yaml --out out [--mode realtime|lockstep] [--rt-priority 10]

Starts the installed executables (what ``ros2 run fjr <exe>`` starts) with the config file:
the controller, the recorder (a ROS 2 bag), then the plant, which waits for both
(``start_after_subscribers``/``start_after_observers``) so the recording holds the run from
state 0. Realtime by default, under SCHED_FIFO where the user may set it. Then the report
of the bag, the code of ``fjr-report`` (fjr_control/report.py): the summary table,
``summary.json``, ``<run>.npz``, the figures and ``<run>.rrd``. Exit status 1 when the run is
not ok (it diverged, lost a message, stopped safe, or a process failed), 2 for a bad
configuration; a missed realtime timing target is a warning.
"""

from __future__ import annotations

import argparse
import fcntl
import math
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["main", "run_demo", "may_set_realtime", "Demo"]

START_TIMEOUT_S = 30.0        # for a node to come up (imports, compiled code), or state 0 to arrive
STOP_TIMEOUT_S = 10.0         # after SIGINT, before SIGTERM; and after SIGTERM, before SIGKILL
DOMAIN_IDS = range(1, 102)
OBSERVER_NICE = 10            # the recorder yields the CPU to plant and controller
THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}    # no BLAS thread pools in the nodes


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
        env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0", **THREAD_ENV)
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


# --------------------------------------------------------------------------- the demo
USAGE_FROM_S = 10.0           # CPU and memory are measured from this wall time after the plant's start
RSS_EVERY_S = 5.0             # memory series: one sample this often
RSS_WARMUP_S = 60.0           # memory growth is judged after this (imports, caches, queues filled)
DEFAULT_RT_PRIORITY = 10      # SCHED_FIFO of plant and controller in realtime, where the user may set it


def may_set_realtime(priority: int) -> tuple[bool, str]:
    """Can this user give a process SCHED_FIFO ``priority``? Tried on a child (root, CAP_SYS_NICE
    or RLIMIT_RTPRIO ≥ priority all allow it; a container may still refuse): (yes, why)."""
    import resource

    try:
        subprocess.run(["true"], check=True, preexec_fn=lambda: os.sched_setscheduler(
            0, os.SCHED_FIFO, os.sched_param(priority)))
        return True, f"SCHED_FIFO {priority} allowed"
    except (OSError, subprocess.SubprocessError):
        soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
        return False, (f"SCHED_FIFO {priority} not allowed for this user: RLIMIT_RTPRIO {soft}, and neither root "
                       "nor CAP_SYS_NICE")


class Demo:
    """One demo run: its files, processes and what went wrong on the way."""

    def __init__(self, config: Path, out: Path, mode: str, duration: float, rt_priority: int, pv: dict, cv: dict):
        self.config, self.out, self.mode, self.duration, self.rt_priority = config, out, mode, duration, rt_priority
        self.pv, self.cv = pv, cv
        self.domain, self._lock = pick_domain_id()
        self.name = f"{config.stem}_{mode}"
        self.logs = out / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.bag = out / f"{self.name}.mcap"
        self.live_rrd = self.logs / f"{self.name}.live.rrd"     # the recorder's own (live) .rrd
        self.stats = {name: self.logs / f"{name}_stats.json" for name in ("plant", "controller", "recorder")}
        for f in (self.bag, *self.stats.values()):
            f.unlink(missing_ok=True)
        self.procs: dict[str, Proc] = {}
        self.problems: list[str] = []
        self.usage: dict = {}
        self.codes: dict = {}
        self.t_start = time.monotonic()

    # -- start ------------------------------------------------------------------------------
    def start(self, controller_cmd: list[str] | None = None) -> int | None:
        """Controller and recorder, up and matched, then the plant; an exit status if one failed."""
        params = ["--ros-args", "--params-file", str(self.config)]
        prio = self.rt_priority
        loop = ["-p", f"realtime_priority:={prio}"]
        self.procs["controller"] = Proc(
            "controller", params + loop + ["-p", f"stats_path:={self.stats['controller']}"]
            + (["-p", "use_sim_time:=false"] if self.mode == "realtime" else []), self.logs, cmd=controller_cmd)
        rec_prio = ["-p", f"realtime_priority:={max(prio - 5, 1)}"] if prio else []
        self.procs["recorder"] = Proc(
            "recorder", params + rec_prio + ["-p", "sink:=save", "-p", f"path:={self.live_rrd}", "-p",
                                             f"bag_path:={self.bag}", "-p", f"stats_path:={self.stats['recorder']}"],
            self.logs, nice=0 if prio else OBSERVER_NICE)
        # up, and the recorder matched to the controller's topics (the plant waits for its own)
        started = {"controller": ("gc frozen after start-up",),
                   "recorder": ("'/effort_controller/commands': publisher matched",
                                "'/controller/state': publisher matched")}
        end = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < end and not all(p.logged(*started[n]) for n, p in self.procs.items()):
            if any(not p.running() for p in self.procs.values()):
                break
            time.sleep(0.05)
        for name, p in self.procs.items():
            if not p.running() or not p.logged(*started[name]):
                print(f"demo: the {name} did not come up (exit {p.returncode}):\n{p.tail()}", file=sys.stderr)
                return 2 if p.returncode == 2 else 1
        self.procs["plant"] = Proc("plant", params + loop + [
            "-p", f"duration_s:={self.duration!r}", "-p", f"timing_mode:={self.mode}", "-p",
            "start_after_subscribers:=2", "-p", "start_after_observers:=1", "-p",
            f"stats_path:={self.stats['plant']}"], self.logs)
        print("demo: nodes up (controller, recorder, plant); the loop runs ...", flush=True)
        return None

    # -- run --------------------------------------------------------------------------------
    def run(self) -> None:
        """Until the plant ends its run: CPU and memory of every process (self.usage)."""
        plant, rate = self.procs["plant"], self.pv["rate_hz"]
        timeout = START_TIMEOUT_S + 30.0 * self.duration       # generous: a loaded 2-core machine
        t_plant = time.monotonic()
        first = last = None                                     # (wall, {name: (cpu s, rss MB)})
        series: list = []                                       # every RSS_EVERY_S: (t, {name: rss MB})
        while plant.running():
            now = time.monotonic()
            if now - t_plant > timeout:
                self.problems.append(f"the plant did not finish within {timeout:g} s")
                break
            if now - t_plant >= USAGE_FROM_S:
                last = (now, {n: p.usage() for n, p in self.procs.items()})
                first = first or last
                if not series or now - t_plant - series[-1][0] >= RSS_EVERY_S:
                    series.append((now - t_plant, {n: u[1] for n, u in last[1].items()}))
            time.sleep(0.25)
        if first is not None and last is not None and last[0] > first[0]:
            span = last[0] - first[0]
            for n in self.procs:
                cpu = (last[1][n][0] - first[1][n][0]) / span
                u = self.usage[n] = {"cpu_cores": cpu, "cpu_ms_per_period": cpu * 1e3 / rate,
                                     f"rss_mb_at_{USAGE_FROM_S:g}s": first[1][n][1], "rss_mb_at_end": last[1][n][1],
                                     "window_s": [first[0] - t_plant, last[0] - t_plant],
                                     "rss_mb_series": [[round(t, 1), round(r[n], 3)] for t, r in series]}
                pts = [(t, r[n]) for t, r in series if t >= RSS_WARMUP_S]
                if len(pts) >= 3:
                    t_, r_ = np.array(pts).T
                    u["rss_slope_mb_per_min"] = float(np.polyfit(t_, r_, 1)[0] * 60)
                    u["rss_growth_mb_after_warmup"] = float(r_[-1] - r_[0])
        for name, p in self.procs.items():
            if name != "plant" and not p.running():
                self.problems.append(f"{name} exited early with {p.returncode}:\n{p.tail()}")

    # -- collect ----------------------------------------------------------------------------
    def collect(self) -> dict:
        """Stop every process (the recorder before the controller: it drains what is queued while
        the controller's publishers still exist to resend what it has not acknowledged); their
        exit codes into the problems; the stats files, loaded."""
        for name in ("plant", "recorder", "controller"):
            if name in self.procs:
                self.codes[name] = self.procs[name].stop()
        for name in ("plant", "controller", "recorder"):
            if name in self.procs and self.codes.get(name) != 0:
                self.problems.append(f"{name} exited with {self.codes.get(name)}:\n{self.procs[name].tail()}")
        loaded = {}
        for name, f in self.stats.items():
            try:
                loaded[name] = json.loads(f.read_text())
            except (OSError, ValueError):
                loaded[name] = None
                self.problems.append(f"{name}: no stats ({f})")
        return loaded

    def extra(self) -> dict:
        return {"wall_time_s": time.monotonic() - self.t_start, "run": self.name, "ros_domain_id": self.domain,
                "rt_priority": self.rt_priority, "exit_codes": self.codes, "processes": self.usage}


def run_demo(config: Path, out: Path, mode: str | None, duration: float, rt_priority: int | None = None, *,
             controller_cmd: list[str] | None = None) -> int:
    """The demo (module docstring): start → run → collect, then the report (judge, print, write:
    fjr_control.report, the code of fjr-report). ``rt_priority`` None: SCHED_FIFO
    DEFAULT_RT_PRIORITY in realtime where the user may set it, else none; ``controller_cmd``
    replaces the controller executable (the realtime bench's echo baseline)."""
    from fjr_common.params import ParameterError

    from .report import ReportError, report
    from .sim import load_config

    try:
        pv, cv = load_config(config)
    except ParameterError as e:
        print(f"demo: {e}", file=sys.stderr)
        return 2
    mode = mode or pv["timing_mode"]
    how = ""
    if rt_priority is None:
        allowed, how = may_set_realtime(DEFAULT_RT_PRIORITY) if mode == "realtime" else (False, "")
        rt_priority = DEFAULT_RT_PRIORITY if allowed else 0
    d = Demo(config, out, mode, duration, rt_priority, pv, cv)
    print(f"demo: {config} in {mode} mode, {duration:g} s of sim time at {pv['rate_hz']:g} Hz, "
          f"ROS_DOMAIN_ID={d.domain}, " + (f"SCHED_FIFO {rt_priority} for plant and controller" if rt_priority
                                          else "normal scheduling") + (f" ({how})" if how else "")
          + f", output in {out}/")
    try:
        code = d.start(controller_cmd)
        if code is not None:
            return code
        d.run()
    except KeyboardInterrupt:
        d.problems.append("interrupted")
    finally:
        stats = d.collect()
    if not d.bag.exists():
        d.problems.append(f"no bag was recorded ({d.bag})")
        print("demo: FAILED:\n  " + "\n  ".join(d.problems), file=sys.stderr)
        return 1
    try:
        _s, code = report(d.bag, out, config=config, pv_cv=(pv, cv), mode=mode, stats=stats, extra=d.extra(),
                          problems=d.problems, name=d.name, prog="demo")
    except ReportError as e:
        print(f"demo: {e}", file=sys.stderr)
        return 1
    return code


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fjr_control.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="config/tuned.yaml", help="parameter file (plant + controller)")
    ap.add_argument("--out", default="out", help="output folder (default out/)")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="realtime",
                    help="the plant's timing_mode (default realtime)")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    ap.add_argument("--rt-priority", type=int, default=None,
                    help=f"SCHED_FIFO priority for plant and controller (0 = normal scheduling; default: "
                         f"{DEFAULT_RT_PRIORITY} in realtime where this user may set it, else 0)")
    a = ap.parse_args(argv)
    return run_demo(Path(a.config), Path(a.out), a.mode, a.duration, a.rt_priority)


if __name__ == "__main__":
    sys.exit(main())

"""``make demo``: the closed loop over ROS 2 — plant, controller and recorder as real processes.

    source tools/env.sh
    python -m fjr_control.demo --config config/paper_sane_start.yaml --out out [--mode realtime]

Starts the installed executables (``<prefix of fjr>/lib/fjr/<exe>``, what ``ros2 run fjr
<exe>`` starts) with ``--ros-args --params-file <config>``:

* ``controller`` (fjr_control/controller_node.py); in realtime mode with ``use_sim_time:=false``
  (no /clock then);
* ``recorder`` (fjr_control/recorder_node.py) with ``sink:=save path:=<out>/<run>.rrd`` —
  optional: if it is missing or does not come up, the demo says so and goes on;
* ``plant`` (fjr_plant/plant_node.py) last, with ``duration_s``, ``timing_mode`` (the file's, or
  ``--mode``) and ``start_after_subscribers`` = controller + this monitor (+ recorder).

This process runs a monitor node that subscribes to ``joint_states``, ``contact_wrench``,
``constraint_state``, ``effort_controller/commands`` and ``controller/state`` (reliable,
queues deeper than the run, so nothing is lost however late it takes them). Its
``joint_states`` subscription is made last, once the others are connected: a lockstep
plant starts the loop only when all ``start_after_subscribers`` are there, so the
monitor sees state 0 on every topic. When the plant exits (``duration_s`` of sim time),
the monitor drains its queues, the others are stopped with SIGINT (then SIGTERM,
SIGKILL after timeouts), and the demo writes

    <out>/<run>.npz        RunData (fjr_control.rundata), one row per state
    <out>/summary.json     rundata.summary + mode, rates, refusals, deadline misses,
                           wall_time_s, real_time_factor, process exit codes
    <out>/<run>.rrd        the recorder's Rerun recording (if it ran)
    <out>/figures/*.png    fjr_control.figures (if matplotlib is there)
    <out>/logs/*.log       each node's stdout and stderr

and prints the same table as ``fjr-sim``. ``<run>`` is ``<config stem>_<mode>``.

The recorder and the monitor run at a lower CPU priority (nice +``OBSERVER_NICE``):
on a small machine four Python processes handling 1 kHz topics compete for the
cores, and in realtime mode nothing waits for the observers — their deep queues let
them catch up after the run, while a starved controller would answer late and the
loop would suffer. In lockstep the loop waits for the controller only.

Rows: one per joint state. ``tau`` is the controller's answer to that state (the
command computed from it, as in ``fjr-sim``'s sampled mode), ``lam``/``sigma`` the
plant's (constraint_state), ``force`` the measured wrench, ``x_ee`` the end effector
at the measured q (forward kinematics of the plant's model). Time ``t`` is the
controller's: the stamp minus the stamp of its first answered state (in lockstep
state 0, so t is sim time; in realtime the plant runs on its safe torque until the
controller's first answer, and the rows before it are dropped — the offset is printed
and stored as ``controller_start_offset_s``).

Realtime mode: the plant steps on its own wall-clock timer and applies the latest
command at its next tick, so the loop has (at least) one period of delay that the
lockstep loop and ``fjr-sim`` do not have; with Python nodes on a small machine the
controller also skips states (it answers the newest). Expect it to differ from the
lockstep run; how much depends on the gains and on the machine (the summary says how
many states went unanswered).

Exit status: 0 when every node behaved (plant exit 0, controller alive to the end and
exit 0 on SIGINT) and every state was recorded and answered; 1 otherwise (the
reason is printed); 2 for a bad configuration.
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
DRAIN_TIMEOUT_S = 20.0        # after the plant's exit, for the monitor to take what is queued
DOMAIN_IDS = range(1, 102)
OBSERVER_NICE = 10            # recorder and monitor yield the CPU to plant and controller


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

    def __init__(self, name: str, args: list[str], log_dir: Path, *, nice: int = 0):
        self.name = name
        self.log = log_dir / f"{name}.log"
        self.cmd = [str(executable(name)), *args]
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

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log.read_text(errors="replace").splitlines()
        except OSError:
            text = []
        return "\n".join(f"    {ln}" for ln in text[-lines:])


# --------------------------------------------------------------------------- the monitor
class Monitor:
    """An rclpy node in this process that keeps every message of the loop, by stamp."""

    def __init__(self, depth: int):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from fjr.msg import ConstraintState, ControllerState
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("demo_monitor", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.depth = depth
        self.js: dict[int, object] = {}
        self.js_first_wall = self.js_last_wall = None
        self.js_count = 0
        self.wrench: dict[int, object] = {}
        self.cs: dict[int, object] = {}
        self.state: dict[int, object] = {}     # controller answers (OK / SATURATED) by state stamp
        self.state_other: list = []            # REFUSED / STALE messages
        self.state_last = None
        self.commands: list = []
        self._JointState = JointState
        sub = self.node.create_subscription
        self.subs = {
            "contact_wrench": sub(WrenchStamped, "contact_wrench", self._keep(self.wrench), depth),
            "constraint_state": sub(ConstraintState, "constraint_state", self._keep(self.cs), depth),
            "effort_controller/commands": sub(Float64MultiArray, "effort_controller/commands",
                                              lambda m: self.commands.append(np.array(m.data)), depth),
            "controller/state": sub(ControllerState, "controller/state", self._on_state, depth),
        }
        self._ok = (ControllerState.STATUS_OK, ControllerState.STATUS_SATURATED)

    def subscribe_joint_states(self) -> None:
        """Last: a lockstep plant counts joint_states subscribers before it starts."""
        self.subs["joint_states"] = self.node.create_subscription(self._JointState, "joint_states",
                                                                  self._on_js, self.depth)

    def connected(self, topics) -> bool:
        return all(self.subs[t].get_publisher_count() >= 1 for t in topics)

    @staticmethod
    def _ns(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def _keep(self, store: dict):
        return lambda msg: store.__setitem__(self._ns(msg), msg)

    def _on_js(self, msg) -> None:
        now = time.monotonic()
        if self.js_first_wall is None:
            self.js_first_wall = now
        self.js_last_wall = now
        self.js_count += 1
        self.js[self._ns(msg)] = msg

    def _on_state(self, msg) -> None:
        self.state_last = msg
        if msg.status in self._ok:
            self.state[self._ns(msg)] = msg
        else:
            self.state_other.append(msg)

    def spin_until(self, predicate, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not predicate():
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(left, 0.05))
        return True

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


# --------------------------------------------------------------------------- run data
def build_run_data(mon: Monitor, pv: dict, cv: dict, mode: str):
    """RunData from the monitor's messages; (run data, notes dict)."""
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
def run_demo(config: Path, out: Path, mode: str | None, duration: float, record: bool = True) -> int:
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
    rrd = out / f"{run}.rrd"
    rate = pv["rate_hz"]
    expected = math.ceil(duration * rate - 1e-9) + 1
    print(f"demo: {config} in {mode} mode, {duration:g} s of sim time at {rate:g} Hz, "
          f"ROS_DOMAIN_ID={domain}, output in {out}/")

    mon = Monitor(depth=int(expected * 1.5) + 1000)
    procs: dict[str, Proc] = {}
    problems: list[str] = []
    notes: dict = {}
    try:
        params = ["--ros-args", "--params-file", str(config)]
        ctrl_args = params + (["-p", "use_sim_time:=false"] if mode == "realtime" else [])
        procs["controller"] = Proc("controller", ctrl_args, log_dir)
        recorder = None
        if not record:
            notes["recorder"] = "not run: --no-recorder"
        elif executable("recorder").exists() and os.access(executable("recorder"), os.X_OK):
            recorder = procs["recorder"] = Proc("recorder", params + ["-p", "sink:=save", "-p", f"path:={rrd}"],
                                                log_dir, nice=OBSERVER_NICE)
        else:
            notes["recorder"] = f"not run: {executable('recorder')} is not installed"
            print(f"demo: recorder {notes['recorder']}; going on without it")

        # the controller up and connected to the monitor
        need = ["effort_controller/commands", "controller/state"]
        if not mon.spin_until(lambda: mon.connected(need) or not procs["controller"].running(), START_TIMEOUT_S) \
                or not procs["controller"].running():
            print(f"demo: the controller did not come up (exit {procs['controller'].returncode}):\n"
                  + procs["controller"].tail(), file=sys.stderr)
            return 2 if procs["controller"].returncode == 2 else 1
        if recorder is not None:
            graph = lambda: "recorder" in mon.node.get_node_names()  # noqa: E731
            if not mon.spin_until(lambda: graph() or not recorder.running(), START_TIMEOUT_S) \
                    or not recorder.running():
                rc = recorder.stop()
                notes["recorder"] = f"not run: it did not come up (exit {rc}), see {recorder.log}"
                print(f"demo: recorder {notes['recorder']}; going on without it\n{recorder.tail(5)}")
                procs.pop("recorder")
                recorder = None
            else:
                notes["recorder"] = f"saving {rrd}"
        subscribers = 2 + (recorder is not None)
        procs["plant"] = plant = Proc("plant", params + ["-p", f"duration_s:={duration!r}",
                                                         "-p", f"timing_mode:={mode}",
                                                         "-p", f"start_after_subscribers:={subscribers}"],
                                      log_dir)
        plant_topics = ["contact_wrench", "constraint_state"]
        if not mon.spin_until(lambda: mon.connected(plant_topics) or not plant.running(), START_TIMEOUT_S):
            problems.append("the plant's topics did not appear")
        mon.subscribe_joint_states()
        os.nice(OBSERVER_NICE)        # the monitor too: plant and controller first (see module doc)
        t_start = time.monotonic()
        print(f"demo: nodes up ({', '.join(procs)}); the loop runs ...", flush=True)

        timeout = START_TIMEOUT_S + 30.0 * duration       # generous: a loaded 2-core machine
        if not mon.spin_until(lambda: not plant.running() or any(not p.running() for p in procs.values()),
                              timeout):
            problems.append(f"the plant did not finish within {timeout:g} s")
        for name, p in procs.items():
            if name != "plant" and not p.running():
                problems.append(f"{name} exited early with {p.returncode}:\n{p.tail()}")
        if plant.running() and not problems:
            mon.spin_until(lambda: not plant.running(), timeout)
        loop_wall = (mon.js_last_wall or time.monotonic()) - (mon.js_first_wall or t_start)

        # take what is still queued: every state answered and its messages in
        def complete():
            last = max(mon.js) if mon.js else -1
            return (len(mon.js) >= expected and last in mon.cs and last in mon.state
                    and len(mon.state) >= len(mon.js) - 1)
        mon.spin_until(complete, DRAIN_TIMEOUT_S)
        mon.spin_for(0.2)
    except KeyboardInterrupt:
        problems.append("interrupted")
        loop_wall = math.nan
    finally:
        codes = {}
        for name in ("plant", "controller", "recorder"):
            if name in procs:
                codes[name] = procs[name].stop()
        mon.spin_for(0.1)

    if codes.get("plant") != 0:
        problems.append(f"plant exited with {codes.get('plant')}:\n{procs['plant'].tail()}")
    if codes.get("controller") != 0:
        problems.append(f"controller exited with {codes.get('controller')}:\n{procs['controller'].tail()}")
    if "recorder" in procs and codes.get("recorder") != 0:
        notes["recorder"] = f"exited with {codes['recorder']} (see {procs['recorder'].log})"

    rd, rnotes = build_run_data(mon, pv, cv, mode)
    notes.update(rnotes)
    warnings: list[str] = []
    if rd.size == 0:
        problems.append("no samples: the controller answered no state")
    else:
        # every state from the controller's first answer to the plant's last one, answered, in order.
        # Lockstep guarantees it; a realtime loop on a busy machine may skip states (the controller
        # answers the newest) and an observer may miss some: reported, not a failure.
        first = min(mon.state)
        final = round((expected - 1) / rate * 1e9)
        want = round((final - first) * rate * 1e-9) + 1
        short = []
        if rd.size != want or max(mon.js) != final:
            short.append(f"{rd.size} states recorded from the controller's first answer on, expected {want}")
        if notes.get("unanswered_states"):
            short.append(f"{notes['unanswered_states']} states without a controller answer")
        if mode == "lockstep":
            problems += short
            if first != 0:
                problems.append(f"lockstep: the controller's first answer is to the state at {first * 1e-9:g} s")
        else:
            warnings += short

    last_cs = mon.cs[max(mon.cs)] if mon.cs else None
    last_st = mon.state_last
    plant_refused = int(last_cs.refused_commands) if last_cs is not None else 0
    ctrl_refused = int(last_st.refused_states) if last_st is not None else 0
    deadline = int(last_st.deadline_misses) if last_st is not None else 0
    sim_span = float(rd["t"][-1]) if rd.size else 0.0
    extra = {"wall_time_s": loop_wall, "real_time_factor": sim_span / loop_wall if loop_wall > 0 else math.nan,
             "config": str(config), "run": run, "ros_domain_id": domain,
             "plant_refused_commands": plant_refused, "controller_refused_states": ctrl_refused,
             "plant_command_timeouts": int(last_cs.command_timeouts) if last_cs is not None else 0,
             "controller_stale_events": int(last_st.stale_events) if last_st is not None else 0,
             "commands_received": len(mon.commands),
             "commands_finite": bool(all(np.isfinite(c).all() for c in mon.commands)),
             "exit_codes": codes, **notes}
    if not extra["commands_finite"]:
        problems.append("a non-finite command was published")
    s = summary(rd, mode=mode, control_rate_hz=rate, refused_messages=plant_refused + ctrl_refused,
                deadline_misses=deadline, extra=extra) if rd.size else {"mode": mode, **extra}
    s["ok"] = not problems
    s["problems"] = problems
    s["warnings"] = warnings
    npz = rd.save(out / f"{run}.npz")
    (out / "summary.json").write_text(json.dumps(s, indent=2, default=str) + "\n")
    mon.close()

    if rd.size:
        print(format_table([s]))
        print(f"{mode}: {notes['states']} states, {notes['answered']} answered, refused {plant_refused} "
              f"commands (plant) + {ctrl_refused} states (controller), {deadline} deadline misses, "
              f"{extra['plant_command_timeouts']} lockstep timeouts; controller started at plant t = "
              f"{notes.get('controller_start_offset_s', math.nan):.3f} s")
    print(f"wrote {out / 'summary.json'}, {npz}" + (f", {rrd}" if rrd.exists() else ""))
    print(f"recorder: {notes.get('recorder', 'not run')}")
    try:
        from .figures import make_figures
    except ImportError as e:
        print(f"figures: skipped ({e})")
    else:
        if rd.size > 1:
            try:
                paths = make_figures(npz, out / "figures")
                print(f"figures: {len(paths)} PNGs in {out / 'figures'}")
            except Exception as e:  # figures are optional: report and go on
                print(f"figures: failed ({type(e).__name__}: {e})")
    for w in warnings:
        print(f"demo: note: {w}")
    if problems:
        print("demo: FAILED:\n  " + "\n  ".join(problems), file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fjr_control.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="config/paper_sane_start.yaml", help="parameter file (plant + controller)")
    ap.add_argument("--out", default="out", help="output folder (default out/)")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                    help="the plant's timing_mode (default: the file's)")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    ap.add_argument("--no-recorder", action="store_true", help="run without the Rerun recorder")
    a = ap.parse_args(argv)
    return run_demo(Path(a.config), Path(a.out), a.mode, a.duration, record=not a.no_recorder)


if __name__ == "__main__":
    sys.exit(main())

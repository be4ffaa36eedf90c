"""The plant node: the simulated constrained flexible-joint robot on ROS 2 topics.

    ros2 run fjr plant --ros-args --params-file config/tuned.yaml

A thin binding of :class:`fjr_plant.plant_config.Plant` (model + simulator) to ROS 2: it
declares ``PLANT_SCHEMA``, publishes the contact wrench, the joint states and the
constraint state of each simulated state (in that order, one stamp), applies the rotor
torques of ``effort_controller/commands``, and keeps time — ``realtime`` (sim time follows
the wall clock: absolute deadlines, a late tick integrates the elapsed periods and
publishes one state) or ``lockstep`` (one period per answered state, ``/clock``). The
loop is ``fjr_common.rt_loop``. Topics, timing, refusals and the safe torque are
specified in docs/interfaces.md.
"""

from __future__ import annotations

import array
import math
import sys
import time

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from fjr.msg import ConstraintState
from fjr_common.ros_params import EXIT_BAD_PARAMETERS, run_node
from fjr_common import diagnostics as diag
from fjr_common import rt_loop
from fjr_common.threads import blas_threads
from fjr_common.managed import ManagedLoopNode, TransitionCallbackReturn
from fjr_common.cdr import CdrError, JointStateWriter, WrenchStampedWriter, parse_float64_multiarray
from fjr_common.interfaces import parse_stamp_label

from .hold import WallClockHold
from .plant_config import PLANT_SCHEMA, build_plant

__all__ = ["PlantNode", "main", "run", "PUBLISHER_DEPTH", "COMMAND_DEPTH", "EXIT_BAD_PARAMETERS"]

PUBLISHER_DEPTH = 10000       # state publishers (reliable); /clock too. Deep writer history (10 s at 1 kHz):
                              # a starved reliable reader (a recorder) lost samples with 10, and with 1000
COMMAND_DEPTH = 10            # effort_controller/commands subscription (reliable)
REFUSAL_LOG_PERIOD_S = 1.0    # at most one WARN per this many seconds about refused commands
SUBSCRIBER_POLL_S = 0.02      # how often to look for subscribers before state 0
WAIT_LOG_PERIOD_S = 5.0       # while waiting for them: say what for at once, then every this many seconds
REALTIME_OBSERVE_EVERY_N = 10   # observe_every_n 0 (auto) in realtime: constraint_state every 10th state
EVENT_LOG_PERIOD_S = 1.0      # at most one INFO/WARN per this many seconds about command outages
FINAL_ACK_TIMEOUT_S = 10.0    # at the end, wait at most this long for every state to be acked: a
                              # starved observer still takes from the writer's history (seen: 395 lost with 1 s)


def _float_array(n: int) -> array.array:
    return array.array("d", bytes(8 * n))


def _view(buf: array.array) -> np.ndarray:
    """Writable numpy view of a message's float64[] field: refill it with no allocation."""
    return np.frombuffer(buf, dtype=np.float64)


def _percentiles(a) -> dict | None:
    x = np.asarray(a, float) * 1e3
    if not x.size:
        return None
    return {"p50_ms": float(np.percentile(x, 50)), "p99_ms": float(np.percentile(x, 99)),
            "p99.9_ms": float(np.percentile(x, 99.9)), "max_ms": float(x.max()), "count": int(x.size)}


class PlantNode(ManagedLoopNode):
    """The simulated robot (node name ``plant``); see docs/interfaces.md."""

    def __init__(self, **kwargs):
        super().__init__("plant", PLANT_SCHEMA, **kwargs)
        self._next_wait_log = 0.0        # when to say again what state 0 waits for (_log_waiting)
        self._diag = diag.Diagnostics(self, "plant", self._health)
        self.start_unmanaged()

    # -- lifecycle (docs/interfaces.md): configure builds, activate runs the clock, deactivate pauses
    def on_activate(self, state) -> TransitionCallbackReturn:
        if self._started and not self.lockstep:  # resume: the clock re-based, sim time goes on from k·dt
            self.hold.resume(time.monotonic())
        self._active = True
        self.get_logger().info("active" + (" again: the simulation goes on" if self._started else ""))
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._active = False
        self.get_logger().info("inactive: the simulation is paused, nothing is published")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        return self._release((self._wrench_pub, self._js_pub, self._cs_pub, self._clock_pub),
                             "the simulation, publishers and subscription")

    def _configure(self) -> None:
        """Build the simulation from the parameters, its messages, publishers and subscription."""
        v = self.values
        self.plant = plant = build_plant(v)       # ParameterError if q(0) cannot be placed
        sim = plant.sim
        n = self.n = plant.n
        m = plant.robot.m
        self.lockstep = v["timing_mode"] == "lockstep"
        self.dt = sim.dt
        self._dt_ns = round(sim.dt * 1e9)
        self._max_abs_torque = v["max_abs_torque"]
        self._final_step = (math.ceil(v["duration_s"] * v["rate_hz"] - 1e-9)
                            if v["duration_s"] > 0 else None)
        self._observe_every = v["observe_every_n"] or (1 if self.lockstep else REALTIME_OBSERVE_EVERY_N)
        self._cs_published = 0
        self._cs_events = (-1, -1, None, None)   # refused, timeouts, safe torque, contact at the last one
        self._outage_log = -math.inf         # the last command-outage log line (throttled)
        self._outages_unlogged = 0

        # Views of the simulator's state (sim.step writes sim.x in place).
        x = sim.x
        self._q, self._qd, self._qm, self._qmd = (x[i * n:(i + 1) * n] for i in range(4))
        self._K = np.asarray(v["joint_stiffness"], dtype=float)
        # The measurements (λ, σ, A q̇, x_ee, the full contact force, energy) of the simulator's own
        # evaluator for its contact model, in reused buffers: Simulator.measure / ContactSimulator.measure.

        # Torque bookkeeping.
        self._tau_cmd = np.zeros(n)      # latest valid command (realtime) / this step's answer
        # the torque in force, the wall clock (realtime), the command watchdog and their counters (hold.py)
        self.hold = WallClockHold(sim, plant.safe_torque, v["command_timeout_periods"], self._log_outage)
        self._finite = np.zeros(n, dtype=bool)
        self._abs = np.zeros(n)
        self._refused = 0
        self._ignored = 0                # commands with no state awaiting an answer / for another state
        self._nonfinite = 0              # torques caught non-finite at the simulator's door
        self._republished = 0            # lockstep: state 0 re-published before the first answer
        self._last_refusal_log = -math.inf
        self._refused_at_last_log = 0
        self._max_sigma = np.zeros(m)
        self._max_sigma_dot = np.zeros(m)
        self._tmp_m = np.zeros(m)

        # Accounting of the realtime clock (its state: self.hold).
        self._published = 0
        self._commands = 0
        self._stats = bool(v["stats_path"])
        self._lateness = array.array("d")       # publish wall time − (t0 + k·dt), per published state
        self._cmd_latency = array.array("d")    # command arrival − (t0 + stamp), per command
        self._period_s = array.array("d")       # wall time between consecutive published states
        self._last_pub: float | None = None

        # Messages, allocated once; the headers share one Time, refilled per state.
        self._stamp = Time()
        frame = v["frame_id"]
        # joint states and wrenches go out pre-serialized (fjr_common/cdr.py): their float fields are
        # views into the bytes, and a publish serializes nothing
        js = self._js = JointStateWriter(frame, list(v["joint_names"]) + list(v["rotor_joint_names"]))
        pos, vel, eff = js.position, js.velocity, js.effort
        self._pos_q, self._pos_qm = pos[:n], pos[n:]
        self._vel_qd, self._vel_qmd = vel[:n], vel[n:]
        self._eff_link, self._eff_rotor = eff[:n], eff[n:]
        self._wrench = WrenchStampedWriter(frame)
        self._force = self._wrench.force
        cs = self._cs = ConstraintState()
        cs.header.stamp, cs.header.frame_id = self._stamp, frame
        cs.multipliers, cs.residual, cs.velocity_residual = (_float_array(m) for _ in range(3))
        cs.applied_torque = _float_array(n)
        self._cs_lam, self._cs_sigma, self._cs_sigma_dot, self._cs_tau = (
            _view(cs.multipliers), _view(cs.residual), _view(cs.velocity_residual),
            _view(cs.applied_torque))
        self._clock_msg = ClockMsg()
        self._clock_msg.clock = self._stamp

        self._wrench_pub = self.create_publisher(WrenchStamped, "contact_wrench", PUBLISHER_DEPTH)
        self._js_pub = self.create_publisher(JointState, "joint_states", PUBLISHER_DEPTH)
        self._cs_pub = self.create_publisher(ConstraintState, "constraint_state", PUBLISHER_DEPTH)
        self._clock_pub = (self.create_publisher(ClockMsg, "/clock", PUBLISHER_DEPTH)
                           if self.lockstep else None)
        self.loop.subscribe(Float64MultiArray, "effort_controller/commands", self._on_command, COMMAND_DEPTH,
                            raw=True)

        self._diag_counts = (0, 0, 0, 0)         # published, refused, late ticks, timeouts at the last report
        self._finished = False
        self._started = False            # state 0 published
        self._awaiting = False           # lockstep: the latest published state awaits its answer
        self._awaiting_since = 0.0
        self._answered = False           # lockstep: some state was answered (the loop runs)
        self.get_logger().info(
            f"{n}-link plant, {v['constraint.kind']} constraint, {v['timing_mode']} at {v['rate_hz']:g} Hz"
            f" ({v['substeps']} RK4 sub-steps), λ(0) = {self._measure()[0].tolist()}, "
            f"safe torque '{v['safe_torque']}'"
            + (f", stops at t = {v['duration_s']:g} s" if self._final_step is not None else ""))
        self._configured = True

    # -- commands ------------------------------------------------------------------------
    def _accept(self, data) -> bool:
        """Copy a valid command into _tau_cmd; count and log a refused one."""
        n = self.n
        if len(data) != n:
            reason = f"it has {len(data)} entries, expected {n} (rotors {self.values['rotor_joint_names']})"
        else:
            tau = _view(data) if isinstance(data, array.array) else np.asarray(data, dtype=float)
            if not np.isfinite(tau, out=self._finite).all():
                i = int(np.argmin(self._finite))
                reason = f"entry {i} is {tau[i]}"
            elif np.abs(tau, out=self._abs).max() > self._max_abs_torque:
                i = int(np.argmax(self._abs))
                reason = f"|entry {i}| = {self._abs[i]:g} exceeds max_abs_torque {self._max_abs_torque:g}"
            else:
                self._tau_cmd[:] = tau
                return True
        self._refused += 1
        now = time.monotonic()
        if now - self._last_refusal_log >= REFUSAL_LOG_PERIOD_S:
            more = self._refused - self._refused_at_last_log - 1
            self.get_logger().warning(
                f"refused command #{self._refused}: {reason}; applying the safe torque "
                f"'{self.values['safe_torque']}' until a valid command arrives"
                + (f" ({more} more refused since the last warning)" if more > 0 else ""))
            self._last_refusal_log = now
            self._refused_at_last_log = self._refused
        return False

    def _on_command(self, raw: bytes) -> None:
        """A std_msgs/Float64MultiArray, serialized (taken raw; fjr_common/cdr.py)."""
        if self._finished or not self._started or not self._active:
            self._ignored += 1           # before state 0 nothing can be an answer
            return
        arrival = time.monotonic()
        self._commands += 1
        try:
            label, data = parse_float64_multiarray(raw)
        except CdrError as e:            # cannot come through a typed topic; counted as refused
            label, data = "", np.full(self.n + 1, np.nan)
            self.get_logger().error(f"malformed command bytes ({e})")
        ns = parse_stamp_label(label)
        hold = self.hold
        k_ans = hold.k if ns is None else round(ns / self._dt_ns)
        if self.lockstep:
            if not self._awaiting or k_ans != hold.k:
                self._ignored += 1       # no state awaits an answer, or it answers another state
                return
            self._answered = True
            self._advance(self._accept(data), 1)
            self._publish_state()
            return
        # realtime: in force from its arrival on (the period so far is integrated with the
        # torque that was in force), whatever state it answered
        hold.command(arrival, self._tau_cmd if self._accept(data) else None, k_ans)
        if self._stats:
            self._cmd_latency.append(arrival - hold.due(k_ans))

    # -- stepping and publishing ----------------------------------------------------------
    def _advance(self, use_command: bool, periods: int) -> None:
        """``periods`` control periods with the command (if use_command) or the safe torque, held."""
        hold = self.hold
        tau = self._tau_cmd if use_command else self.plant.safe_torque()
        hold.safe_active = not use_command
        if not np.isfinite(tau, out=self._finite).all():  # cannot happen: commands are checked
            self._nonfinite += 1
            self.get_logger().error(f"non-finite torque {tau.tolist()} at step {self.plant.sim.steps}; "
                                    "applying the safe torque instead")
            tau = self.plant.safe_torque()
            if not np.isfinite(tau).all():
                tau = np.zeros(self.n)
            hold.safe_active = True
        hold.tau[:] = tau
        sim = self.plant.sim
        for _ in range(periods):
            sim.step(hold.tau)
        hold.k = sim.steps

    def _measure(self) -> list[np.ndarray]:
        """λ, σ, A q̇, x_ee, force, energy at the current state (reused buffers)."""
        return self.plant.sim.measure()

    def _publish_state(self) -> None:
        sim = self.plant.sim
        lam, sigma, sigma_dot, _x_ee, force, _energy = self._measure()
        sec, nsec = divmod(sim.steps * self._dt_ns, 1_000_000_000)   # t = k·dt, exact in ns
        self._stamp.sec = sec
        self._stamp.nanosec = nsec
        self._pos_q[:] = self._q
        self._pos_qm[:] = self._qm
        self._vel_qd[:] = self._qd
        self._vel_qmd[:] = self._qmd
        np.subtract(self._qm, self._q, out=self._eff_link)
        np.multiply(self._eff_link, self._K, out=self._eff_link)
        self._eff_rotor[:] = self.hold.tau
        self._force[:2] = force
        ns = sim.steps * self._dt_ns
        self._js.set_stamp(ns)
        self._wrench.set_stamp(ns)
        np.maximum(self._max_sigma, np.abs(sigma, out=self._tmp_m), out=self._max_sigma)
        np.maximum(self._max_sigma_dot, np.abs(sigma_dot, out=self._tmp_m), out=self._max_sigma_dot)
        if self._clock_pub is not None:
            self._pub.publish(self._clock_pub, self._clock_msg)
        # the wrench first: a controller woken by the joint state finds its wrench already there
        self._pub.publish(self._wrench_pub, self._wrench.bytes())
        self._pub.publish(self._js_pub, self._js.bytes())
        self._published += 1
        final = self._final_step is not None and sim.steps >= self._final_step
        in_contact = bool(sim.in_contact)
        hold = self.hold
        events = (self._refused, hold.timeouts, hold.safe_active, in_contact)
        if final or events != self._cs_events or self._published % self._observe_every == 1 % self._observe_every:
            # observability after the hot path: every observe_every_n-th state, each change of the
            # command's fate (refused, timed out, safe torque on/off), and the last state
            self._cs_events = events
            self._cs_lam[:] = lam
            self._cs_sigma[:] = sigma
            self._cs_sigma_dot[:] = sigma_dot
            self._cs_tau[:] = hold.tau
            cs = self._cs
            cs.refused_commands = self._refused
            cs.command_timeouts = hold.timeouts
            cs.late_ticks = hold.late_ticks
            cs.skipped_states = hold.skipped
            cs.safe_torque_active = hold.safe_active
            cs.in_contact = in_contact
            cs.sequence = self._cs_published
            cs.states_published = self._published
            self._pub.publish(self._cs_pub, cs)
            self._cs_published += 1
        if self._stats and self._started:
            done_at = time.monotonic()
            self._lateness.append(done_at - hold.due(sim.steps))
            if self._last_pub is not None:
                self._period_s.append(done_at - self._last_pub)
            self._last_pub = done_at
        if final:
            self._finish()
        elif self.lockstep:
            self._awaiting = True
            self._awaiting_since = time.monotonic()

    # -- the loop ---------------------------------------------------------------------------
    def spin(self) -> None:
        """While active: wait for the subscribers, publish state 0, run the timing mode; while
        inactive (lifecycle) only the services are served. Until done or shutdown."""
        loop = self.loop
        while not self.done.done() and loop.ok():
            if not self._active:
                loop.spin_once(SUBSCRIBER_POLL_S)
                continue
            if not self._started:
                if not self._subscribers_ready():
                    self._log_waiting()
                    loop.spin_once(SUBSCRIBER_POLL_S)
                    continue
                self.get_logger().info(
                    f"{self._js_pub.get_subscription_count()} subscriber(s) on joint_states, "
                    f"{self._cs_pub.get_subscription_count()} on constraint_state: publishing state 0")
                self._started = True
                self.hold.start(time.monotonic())
                self._publish_state()
            elif self.lockstep and self._awaiting:
                self._publish_state()            # resumed: offer the current state again
            if self.lockstep:
                self._spin_lockstep()
            else:
                self._spin_realtime()

    def _log_waiting(self) -> None:
        """Say what state 0 waits for and on which domain: at once, then every WAIT_LOG_PERIOD_S (a plant
        started on a domain with no controller would otherwise print nothing until one appears)."""
        now = time.monotonic()
        if now < self._next_wait_log:
            return
        self._next_wait_log = now + WAIT_LOG_PERIOD_S
        v = self.values
        n, m = v["start_after_subscribers"], v["start_after_observers"]
        have = [(self._js_pub, n), (self._wrench_pub, n)] + ([(self._cs_pub, m)] if m else [])
        counts = ", ".join(f"{p.topic_name} {p.get_subscription_count()}/{k}" for p, k in have)
        self.get_logger().info(
            f"waiting for subscribers before state 0 ({counts}) on ROS_DOMAIN_ID={self.context.get_domain_id()}: "
            "start the controller with the same ROS_DOMAIN_ID, or set start_after_subscribers:=0")

    def _subscribers_ready(self) -> bool:
        v = self.values
        n = v["start_after_subscribers"]
        return (self._js_pub.get_subscription_count() >= n and self._wrench_pub.get_subscription_count() >= n
                and self._cs_pub.get_subscription_count() >= v["start_after_observers"])

    def _spin_realtime(self) -> None:
        """Absolute deadlines t0 + k·dt; sim time follows the wall clock. A command is in
        force from its arrival (_on_command integrates up to it). At a tick the current
        period is completed; a tick that finds more than one period elapsed (a late tick)
        integrates the missed whole periods too, under the torque in force, and publishes
        one state. After command_timeout_periods without a valid command the safe torque
        is in force until the next one."""
        loop, hold = self.loop, self.hold
        while not self.done.done() and loop.ok() and self._active:
            deadline = hold.deadline()           # re-based when the plant is activated again
            now = time.monotonic()
            while now < deadline and self._active:
                loop.spin_once(deadline - now)
                now = time.monotonic()
            if not self._active:                 # deactivated mid-period: integrate up to now, then pause
                hold.pause(now)
                break
            hold.tick(now, self._final_step)
            self._publish_state()                # reports the torque of the period that ended
            hold.after_publish()

    def _log_outage(self, text: str, warn: bool = True) -> None:
        """Command outages and their ends, logged at most once per EVENT_LOG_PERIOD_S (each log call
        costs the loop ≈ 0.1 ms: rclpy's logger looks up its caller), the others counted in the next line."""
        now = time.monotonic()
        if now - self._outage_log < EVENT_LOG_PERIOD_S:
            self._outages_unlogged += 1
            return
        more, self._outages_unlogged, self._outage_log = self._outages_unlogged, 0, now
        text += f" ({more} more outage event(s) since the last line)" if more else ""
        if warn:                             # two call sites: rclpy's logger keeps one severity per site
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    def _spin_lockstep(self) -> None:
        """One period per answered state (from the command callback); on a timeout of
        lockstep_timeout_s: before the first answer state 0 again, afterwards one period
        on the safe torque."""
        loop = self.loop
        limit = self.values["lockstep_timeout_s"]
        while not self.done.done() and loop.ok() and self._active:
            left = self._awaiting_since + limit - time.monotonic()
            if left > 0:
                loop.spin_once(min(left, 0.1))
                continue
            if self._finished or not self._awaiting:
                continue
            if not self._answered:
                self._republished += 1       # nobody answers yet: offer state 0 again
            else:
                self.hold.timeouts += 1
                self._advance(False, 1)
            self._publish_state()

    def _finish(self) -> None:
        self._finished = True
        self._awaiting = False
        self.get_logger().info("duration reached: " + self.summary())
        for pub in (self._wrench_pub, self._js_pub, self._cs_pub, self._clock_pub):
            if pub is not None:  # let reliable subscribers have the last state before we exit
                pub.wait_for_all_acked(Duration(seconds=FINAL_ACK_TIMEOUT_S))
        self.done.set_result(0)

    def _health(self):
        """/diagnostics: ERROR while the command watchdog holds the safe torque, WARN for late
        ticks, refused commands or the safe torque in the last second (or before the loop
        runs), else OK."""
        if not self._configured:
            return diag.WARN, "unconfigured (lifecycle)", {}
        c = (self._published, self._refused, self.hold.late_ticks, self.hold.timeouts)
        d = [a - b for a, b in zip(c, self._diag_counts)]
        self._diag_counts = c
        values = {"states_published": c[0], "refused_commands": c[1], "late_ticks": c[2], "command_timeouts": c[3],
                  "skipped_states": self.hold.skipped, "safe_torque_active": self.hold.safe_active,
                  "timing_mode": self.values["timing_mode"], "max_abs_sigma": float(self._max_sigma.max()),
                  "publish_failures": self._pub.failures}
        if not self._active:
            return diag.WARN, "inactive (lifecycle): paused", values
        if not self._started:
            return diag.WARN, "waiting for subscribers before state 0", values
        if self.hold.timed_out:
            return diag.ERROR, "no valid command: the safe torque is applied (command watchdog)", values
        problems = [f"{n} {what}" for n, what in ((d[1], "command(s) refused"), (d[2], "late tick(s)")) if n]
        if self.hold.safe_active:
            problems.append("safe torque applied")
        if rt_loop.realtime_dropped:
            problems.append("real-time priority dropped (SIGXCPU)")
        if problems:
            return diag.WARN, "in the last second: " + ", ".join(problems), values
        return diag.OK, f"running ({d[0]} states in the last second)", values

    # -- summary --------------------------------------------------------------------------
    def stats(self) -> dict:
        lat = np.asarray(self._lateness)
        due = self.hold.k + 1
        on_time = int((lat <= self.dt).sum()) if lat.size else None
        return {"timing_mode": self.values["timing_mode"], "loop": self.values["loop"],
                "rate_hz": self.values["rate_hz"], "states_published": self._published, "states_due": due,
                "constraint_states_published": self._cs_published, "observe_every_n": self._observe_every,
                "blas_threads": blas_threads(),
                "states_on_time": on_time, "late_ticks": self.hold.late_ticks, "skipped_states": self.hold.skipped,
                "commands_received": self._commands, "commands_answered_in_time": self.hold.in_time,
                "refused": self._refused, "timeouts": self.hold.timeouts, "ignored": self._ignored,
                "lateness": _percentiles(lat), "command_latency": _percentiles(self._cmd_latency),
                "period": _percentiles(self._period_s),
                "max_abs_sigma": float(self._max_sigma.max()),
                # realtime: state k was due at t0 + k/rate_hz on this machine's CLOCK_MONOTONIC
                # (time.monotonic() in any process here): plant time of a wall instant, for tests
                "t0_monotonic_s": None if math.isnan(self.hold.t0) else self.hold.t0,
                "wakeups": self.loop.wakeups, "taken": self.loop.taken}

    def summary(self) -> str:
        sim = self.plant.sim
        s = (f"{sim.steps} steps to t = {sim.t:.6g} s, {self._published} states published, {self._refused} refused, "
             f"{self.hold.timeouts} timeouts, max |σ| = {self._max_sigma.max():.3g}, "
             f"max |Aq̇| = {self._max_sigma_dot.max():.3g}")
        if self.lockstep:
            s += f", {self._ignored} ignored, state 0 re-published {self._republished} time(s)"
        else:
            s += (f", {self.hold.late_ticks} late ticks ({self.hold.skipped} states skipped), "
                  f"{self.hold.in_time} answered in time")
        if self._nonfinite:
            s += f", {self._nonfinite} NON-FINITE torques replaced"
        return s


def run(args: list[str] | None = None) -> int:
    """Run the plant node until done or shut down; the process exit code (ros_params.run_node)."""
    return run_node("plant", sys.argv if args is None else args, PlantNode)


def main(args: list[str] | None = None) -> None:
    sys.exit(run(args))


if __name__ == "__main__":
    main()

"""The controller node: the smooth sliding-mode motion/force law on ROS 2 topics.

    ros2 run fjr controller --ros-args --params-file config/paper.yaml

A thin binding of :class:`fjr_control.controller_config.Controller` (the compiled
three-step law of ``fjr_control.law``, saturation and rate limit, safe command) to
ROS 2. It declares the parameters of ``CONTROLLER_SCHEMA``, turns messages into the
law's input vector and back, and keeps time. All control is in the ROS-free core; per
sample the node does exactly what the offline sampled loop
(``fjr_control.sim.run_sampled``) does, so a lockstep run over ROS reproduces it.

Topics
------
Names are parameters (defaults below), relative, so namespaces (``-r __ns:=/robot7``)
and remapping apply. All are reliable (a lockstep plant must not lose a state; a
best-effort "sensor data" publisher does not match a reliable subscription: configure
the driver reliable). The two subscriptions keep only the newest message
(``STATE_DEPTH`` = 1): a controller that falls behind a realtime stream answers the
latest state, not a backlog of old ones (with depth 10, on a loaded 2-core machine at
1 kHz, it answered states ~10 periods old). A lockstep plant has one state in flight,
so nothing is lost there. Publishers: depth
``COMMAND_DEPTH``. An observer that must see every answer (a recorder, the demo's monitor)
needs a deep *subscription* queue: its middleware takes each sample into the queue as
it arrives, however late its Python callbacks run, and drops only when the queue is
full.

``joint_states`` (sensor_msgs/JointState), subscribed
    The joints are looked up **by name**: ``joint_names`` (links) and
    ``rotor_joint_names`` (rotors), in any order; other names in the message are
    ignored, provided every configured one is present exactly once. ``position`` and
    ``velocity`` must have one entry per name (``effort`` is not used). The index map
    is built on the first message and rebuilt only when the names list changes (a
    list comparison per message).
``contact_wrench`` (geometry_msgs/WrenchStamped), subscribed
    The force of the surface on the end effector (base frame). For the line
    constraint λ = −n·F with n = (cos θ, sin θ) (``LineConstraint.lambda_from_force``);
    λ > 0 presses on the surface.
``effort_controller/commands`` (std_msgs/Float64MultiArray), published
    One command per answered state: the n rotor torques τ (N·m) in
    ``rotor_joint_names`` order. Never NaN or infinite.
``~/state`` (fjr/ControllerState), published after each command (and once when the
    watchdog declares the input stale): the law's internals for a person tuning it.

The answer to a state
---------------------
Each joint state is answered from the subscription callback, at once if its force is
at hand (lowest latency):

    X = (q, q̇2 = q̇[independent], q_m, q̇_m, λ, e_λ),   t = stamp − stamp of the first
    accepted state;  τ_raw = law(X, t);  τ = limit(τ_raw, τ_prev, dt);  publish τ.

``dt`` is the stamp difference to the previous accepted state and ``τ_prev`` the
previous published command (the rate limit's reference). The force filter state e_λ
is advanced when the next state arrives, over the actual stamp difference with the
previous λ̃ held: ``e_λ(t_{k+1}) = advance_filter(e_λ(t_k), λ̃_k, t_{k+1} − t_k)`` —
the offline loop's order of operations. A state with the same stamp as the last
accepted one (a lockstep plant re-offering state 0) is answered again from the same
e_λ, τ_prev and dt, so the answer is the same. The first accepted state fixes the
start: ``check_force_orientation`` (a wrong sign of Lambda_lambda stops the node, exit
2) and ``Controller.start(X0)`` (the start blend). Stamps are the plant's: sim time
in lockstep (``use_sim_time`` only sets the node's clock; the law never reads it).

Which wrench answers a state: the latest one, if its stamp is not older than the
state's. If it is older, the state's own wrench may still be in flight (a plant or
driver publishes both with one stamp, but two topics are not delivered in order).
While the streams are **synchronized** (the previous state was answered with a
wrench of exactly its stamp — the plant, or any driver that stamps both from one
read; also before the first answer) the state waits for the next wrench and is
answered from the wrench callback. Otherwise (a force sensor at its own rate) it is
answered at once with the latest wrench if that is at most ``wrench_max_age_s`` older
(stamp difference). A waiting state is answered when a wrench not older than it
arrives, with no wall-clock limit: a lockstep plant waits for the answer, and a
fallback to the previous wrench after some wall time would make the run depend on the
machine's load (it did: a 50 ms fallback, hit once on a loaded machine, changed τ by
1 N·m). A waiting state that a newer joint state overtakes (a stream whose wrench
was lost, or a lockstep plant that timed out and moved on) is refused **without** a
command — the newer state is answered instead. Before the first accepted state, an
overtaken state (or one re-offered with its stamp) is simply replaced, not counted: at
start-up the two topics' connections are discovered separately, and a lockstep plant
re-offers state 0 until it is answered. A state waiting for more than a second is
logged (at INFO before the start, WARN after).

Refused states
--------------
A state is refused when a value it needs is NaN/Inf, a configured joint is missing
(or named twice), position/velocity lengths differ from the names, its stamp is older
than the last accepted one, or its force is missing, too old or non-finite (above).
A refusal is counted (``refused_states``), logged at WARN at most once per second with
the reason, and answered with the safe command (below) and a ``~/state`` with status
REFUSED, whose law fields are NaN (not computed). e_λ is not advanced for a refused
state: the next accepted one advances it over the whole gap. Should the law ever
return a non-finite torque, that state is refused likewise ("law output non-finite").

Safe command
------------
(``SAFE_COMMAND_DOC`` of ``fjr_control.controller_config``, appended here at import.)

Watchdog, status, deadline misses
---------------------------------
A wall-clock (steady) timer at 10/``state_timeout_s`` Hz: once a state has been
accepted, no accepted state for ``state_timeout_s`` → status STALE, ``stale_events``
+1 once per outage, a WARN and one ``~/state`` (its ``tau`` is the safe command at the
last state), then nothing until states come back. No command is sent while stale: the
plant or driver holds its own safe torque, and a lockstep plant would take a command
it did not ask for as the answer to its next state.
Status of ``~/state``: OK, SATURATED (the limits changed the law's torque), REFUSED,
STALE (WAITING is the message's "no state yet" and is not published).

A **deadline miss** is an answer whose latency — from the joint-state callback's entry
to the command's publication, including a wait for the wrench — exceeds the state
period (the stamp difference to the previous accepted state): the command for state
k was not out before state k+1 was due. In lockstep that measures whether the loop
could keep up in real time. ``compute_time_s`` is the law plus limits alone
(perf_counter).

Parameters: ``CONTROLLER_SCHEMA`` (fjr_control/controller_config.py; the README's
table). A bad parameter file or parameter prints one line ``fjr controller: ...`` on
stderr and exits 2; SIGINT/SIGTERM shut down cleanly with exit 0.
"""

from __future__ import annotations

import array
import math
import sys
import time

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from fjr.msg import ControllerState
from fjr_common.params import ParameterError
from fjr_common.ros_params import EXIT_BAD_PARAMETERS, declare_schema_parameters, run_node

from .controller_config import CONTROLLER_SCHEMA, SAFE_COMMAND_DOC, build_controller, check_force_orientation

__doc__ += "\n" + SAFE_COMMAND_DOC + "\n"

__all__ = ["ControllerNode", "main", "run", "STATE_DEPTH", "COMMAND_DEPTH"]

STATE_DEPTH = 1               # joint_states / contact_wrench subscriptions (reliable, newest only)
COMMAND_DEPTH = 1000  # publishers: deep writer history so a slow reliable observer loses nothing at 1 kHz
REFUSAL_LOG_PERIOD_S = 1.0    # at most one WARN per this many seconds about refused states
WATCHDOG_TICKS = 10           # watchdog checks per state_timeout_s

OK = ControllerState.STATUS_OK
REFUSED = ControllerState.STATUS_REFUSED
STALE = ControllerState.STATUS_STALE
SATURATED = ControllerState.STATUS_SATURATED


def _float_array(n: int) -> array.array:
    return array.array("d", bytes(8 * n))


def _view(buf: array.array) -> np.ndarray:
    """Writable numpy view of a message's float64[] field: refill it with no allocation."""
    return np.frombuffer(buf, dtype=np.float64)


class ControllerNode(Node):
    """The controller (node name ``controller``); see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__("controller", **kwargs)
        v = self.values = declare_schema_parameters(self, CONTROLLER_SCHEMA)
        self.ctrl = ctrl = build_controller(v)
        robot = ctrl.robot
        n, m = robot.n, robot.m
        k = n - m
        self.n, self.m = n, m
        if m != 1 or not hasattr(robot.constraint, "normal"):
            raise ParameterError("controller: parameter 'constraint.kind': the node reads λ from one "
                                 "contact force along the surface normal (m = 1)")
        nrm = robot.constraint.normal([v["constraint.normal_angle"], v["constraint.offset"]])
        self._n0, self._n1 = float(nrm[0]), float(nrm[1])
        self._ind = list(ctrl.partition.independent)

        # The law's input X = (q, q̇2, q_m, q̇_m, λ, e_λ) (reduced.py), filled in place.
        X = self._X = np.zeros(3 * n + k + 2 * m)
        self._Xq, self._Xq2dot = X[:n], X[n:n + k]
        self._Xqm, self._Xqmd = X[n + k:2 * n + k], X[2 * n + k:3 * n + k]
        self._Xlam, self._Xelam = X[3 * n + k:3 * n + k + m], X[3 * n + k + m:]
        self._Xmeas = X[:3 * n + k + m]          # everything measured (checked finite)
        self._finite = np.zeros(3 * n + k + m, dtype=bool)
        self._X_valid = np.zeros_like(X)         # X of the last accepted state (safe command)

        # Joint lookup by name (built on the first message, rebuilt when the names change).
        self._names: list | None = None
        self._idx_q = np.zeros(n, dtype=np.intp)
        self._idx_q2 = np.zeros(k, dtype=np.intp)
        self._idx_qm = np.zeros(n, dtype=np.intp)

        # Latest wrench: λ from it, its stamp, and why it is unusable (None = usable).
        self._w_lam = math.nan
        self._w_ns: int | None = None
        self._synced = True                      # expect a wrench with each state's stamp

        # Loop state (see "The answer to a state").
        self._started = False
        self._t0_ns = 0
        self._last_ns: int | None = None         # stamp of the last accepted state
        self._e_lam = np.zeros(m)                # e_λ at that stamp
        self._ctx_tau_prev: np.ndarray | None = None   # τ_prev and dt used at that stamp
        self._ctx_dt = 0.0
        self._lam_tilde = np.zeros(m)            # λ̃ at that stamp (held until the next)
        self._tau = np.zeros(n)                  # this answer (after limits)
        self._tau_prev = np.zeros(n)             # last published command
        self._have_prev = False
        self._tau_safe = np.zeros(n)
        self._pending: tuple[int, float] | None = None   # (stamp ns, callback entry) awaiting a wrench

        # Bookkeeping.
        self._refused = 0
        self._stale_events = 0
        self._deadline_misses = 0
        self._answered = 0
        self._saturated = 0
        self._waited = 0                         # states that waited for their wrench
        self._compute_sum = 0.0
        self._compute_max = 0.0
        self._latency_max = 0.0
        self._last_refusal_log = -math.inf
        self._refused_at_last_log = 0
        self._stale = False
        self._told_waiting: int | None = None    # stamp of the waiting state last logged
        self._last_valid_wall: float | None = None
        self.failure: Exception | None = None

        # Messages, allocated once.
        # Float64MultiArray.data is filled in place through a numpy view of the message's own
        # array('d') (the setter copies whatever it is given). Measured here per command:
        # in-place view 0.25 µs, assigning a list 0.40 µs, assigning array('d', τ) 0.98 µs.
        cmd = self._cmd = Float64MultiArray()
        cmd.data = _float_array(n)
        self._cmd_view = _view(cmd.data)
        st = self._st = ControllerState()
        self._st_stamp, self._st_state_stamp = st.header.stamp, st.state_stamp
        sizes = dict(q2d=k, e_p=k, e_p_dot=k, lambda_d=m, lambda_measured=m, lambda_tilde=m, e_lambda=m,
                     s=n, z1_tilde=n, z2_tilde=n, tau_raw=n, tau=n)
        for name, size in sizes.items():
            setattr(st, name, _float_array(size))
        self._sv = {name: _view(getattr(st, name)) for name in sizes}
        out = ctrl.law.out
        # (state field, law output) pairs copied after each answer
        self._copies = [(self._sv["q2d"], out["q2d"]), (self._sv["e_p"], out["e_p"]),
                        (self._sv["e_p_dot"], out["e_p_dot"]), (self._sv["lambda_d"], out["lamd"]),
                        (self._sv["lambda_tilde"], out["lam_tilde"]), (self._sv["s"], out["s"]),
                        (self._sv["z1_tilde"], out["z1_tilde"]), (self._sv["z2_tilde"], out["z2_tilde"]),
                        (self._sv["tau_raw"], out["tau"])]
        self._law_fields = [a for a, _ in self._copies] + [self._sv["e_lambda"]]

        self._cmd_pub = self.create_publisher(Float64MultiArray, v["command_topic"], COMMAND_DEPTH)
        self._state_pub = self.create_publisher(ControllerState, "~/state", COMMAND_DEPTH)
        # wrench first: when both are ready in one executor wake-up, the wrench is taken first
        self.create_subscription(WrenchStamped, v["wrench_topic"], self._on_wrench, STATE_DEPTH)
        self.create_subscription(JointState, v["joint_states_topic"], self._on_joint_state, STATE_DEPTH)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._watchdog = self.create_timer(v["state_timeout_s"] / WATCHDOG_TICKS, self._on_watchdog,
                                           clock=steady)

        #: Completed with the exit code when the node must stop (a start-up check failed).
        self.done = Future()
        self.get_logger().info(
            f"{n}-link controller, {v['constraint.kind']} constraint, joints {v['joint_names']} / "
            f"{v['rotor_joint_names']}, start blend {v['start.blend_time_s']:g} s; "
            f"{self.resolve_topic_name(v['joint_states_topic'])} + "
            f"{self.resolve_topic_name(v['wrench_topic'])} → {self.resolve_topic_name(v['command_topic'])}")

    # -- input ----------------------------------------------------------------------------
    def _index(self, names) -> str | None:
        """Build the index map for this names list; the reason if a configured joint is missing."""
        where: dict[str, int] = {}
        for i, name in enumerate(names):
            where.setdefault(name, -1 if name in where else i)
        idx = []
        for name in list(self.values["joint_names"]) + list(self.values["rotor_joint_names"]):
            i = where.get(name)
            if i is None:
                return f"joint '{name}' is missing (names {list(names)})"
            if i < 0:
                return f"joint '{name}' appears more than once (names {list(names)})"
            idx.append(i)
        n = self.n
        self._idx_q[:] = idx[:n]
        self._idx_qm[:] = idx[n:]
        self._idx_q2[:] = self._idx_q[self._ind]
        self._names = list(names)
        return None

    def _load(self, msg: JointState) -> str | None:
        """Fill X's measured joint part from a joint state; the reason if it is refused."""
        names = msg.name
        if names != self._names:
            reason = self._index(names)
            if reason is not None:
                self._names = None
                return reason
        count = len(names)
        pos, vel = msg.position, msg.velocity
        if len(pos) != count or len(vel) != count:
            return (f"array lengths differ: {count} names, {len(pos)} positions, {len(vel)} velocities")
        p = np.frombuffer(pos, dtype=np.float64) if isinstance(pos, array.array) else np.asarray(pos, float)
        w = np.frombuffer(vel, dtype=np.float64) if isinstance(vel, array.array) else np.asarray(vel, float)
        np.take(p, self._idx_q, out=self._Xq, mode="clip")   # indices checked: no bounds pass
        np.take(w, self._idx_q2, out=self._Xq2dot, mode="clip")
        np.take(p, self._idx_qm, out=self._Xqm, mode="clip")
        np.take(w, self._idx_qm, out=self._Xqmd, mode="clip")
        return None

    def _on_wrench(self, msg: WrenchStamped) -> None:
        f = msg.wrench.force
        self._w_lam = -(self._n0 * f.x + self._n1 * f.y)   # λ = −n·F (LineConstraint.lambda_from_force)
        s = msg.header.stamp
        self._w_ns = s.sec * 1_000_000_000 + s.nanosec
        if self._pending is not None and self._w_ns >= self._pending[0]:
            ns, entry = self._pending
            self._pending = None
            self._decide(ns, entry, wait=False)

    def _on_joint_state(self, msg: JointState) -> None:
        entry = time.perf_counter()
        s = msg.header.stamp
        ns = s.sec * 1_000_000_000 + s.nanosec
        if self._pending is not None:
            old = self._pending[0]
            self._pending = None
            if self._started and old != ns:
                self._count_refusal(f"state at {old * 1e-9:.6f} s: no wrench arrived for it before the next "
                                    "state (not answered; the newer state is)")
        reason = self._load(msg)
        if reason is None and self._last_ns is not None and ns < self._last_ns:
            reason = f"stamp {ns * 1e-9:.9f} s is older than the last accepted {self._last_ns * 1e-9:.9f} s"
        if reason is not None:
            self._refuse(ns, reason)
            return
        self._decide(ns, entry, wait=True)

    def _decide(self, ns: int, entry: float, *, wait: bool) -> None:
        """Answer the state in X with the latest wrench, wait for a newer one, or refuse."""
        w_ns = self._w_ns
        if w_ns is None or w_ns < ns:
            if wait and self._synced:
                self._pending = (ns, entry)      # answered from _on_wrench when its wrench arrives
                self._waited += 1
                return
            if w_ns is None:
                self._refuse(ns, "no contact wrench received yet")
                return
            if (ns - w_ns) * 1e-9 > self.values["wrench_max_age_s"]:
                self._refuse(ns, f"the latest wrench is {(ns - w_ns) * 1e-9:.4g} s older than the state "
                                 f"(wrench_max_age_s {self.values['wrench_max_age_s']:g})")
                return
        lam = self._w_lam
        if not math.isfinite(lam):
            self._refuse(ns, f"non-finite contact force (λ = {lam})")
            return
        self._Xlam[0] = lam
        if not np.isfinite(self._Xmeas, out=self._finite).all():
            i = int(np.argmin(self._finite))
            self._refuse(ns, f"non-finite entry {i} of the measured state X = (q, q̇2, q_m, q̇_m, λ): "
                             f"{self._Xmeas[i]}")
            return
        self._synced = w_ns == ns
        self._answer(ns, entry)

    # -- the law ----------------------------------------------------------------------------
    def _answer(self, ns: int, entry: float) -> None:
        ctrl, law = self.ctrl, self.ctrl.law
        if not self._started:
            try:
                check_force_orientation(ctrl, self._Xq.copy())
                self._Xelam[:] = 0.0
                ctrl.start(self._X.copy(), 0.0)
            except ParameterError as e:
                self._stop(e)
                return
            self._started = True
            self._t0_ns = ns
            self._e_lam[:] = 0.0
            self._ctx_tau_prev, self._ctx_dt = None, 0.0
            period = None
        elif ns == self._last_ns:                # the same state again: the same answer
            period = None
        else:
            dt = (ns - self._last_ns) / 1e9
            self._e_lam[:] = law.advance_filter(self._e_lam, self._lam_tilde, dt)
            self._ctx_tau_prev = self._tau_prev.copy() if self._have_prev else None
            self._ctx_dt = dt
            period = dt
        self._last_ns = ns
        self._Xelam[:] = self._e_lam
        t = (ns - self._t0_ns) / 1e9
        c0 = time.perf_counter()
        out = law.compute_X(self._X, t)
        tau = ctrl.limit(out["tau"], self._ctx_tau_prev, self._ctx_dt, self._tau)
        c1 = time.perf_counter()
        if not np.isfinite(tau).all():
            self._refuse(ns, f"law output non-finite: τ_raw = {out['tau'].tolist()}")
            return
        self._lam_tilde[:] = out["lam_tilde"]
        self._X_valid[:] = self._X
        self._publish_command(tau)
        latency = time.perf_counter() - entry
        if period is not None and latency > period:
            self._deadline_misses += 1
        compute = c1 - c0
        self._answered += 1
        self._compute_sum += compute
        self._compute_max = max(self._compute_max, compute)
        self._latency_max = max(self._latency_max, latency)
        self._last_valid_wall = time.monotonic()
        if self._stale:
            self._stale = False
            self.get_logger().info(f"joint states are back at {ns * 1e-9:.6f} s")
        saturated = not np.array_equal(tau, out["tau"])
        self._saturated += saturated
        for dst, src in self._copies:
            dst[:] = src
        self._sv["e_lambda"][:] = self._e_lam
        self._sv["lambda_measured"][:] = self._Xlam
        self._sv["tau"][:] = tau
        st = self._st
        st.rho = out["rho"].item(0)
        st.v3 = out["V3"].item(0)
        st.compute_time_s = compute
        self._publish_state(ns, SATURATED if saturated else OK)

    # -- output -----------------------------------------------------------------------------
    def _publish_command(self, tau: np.ndarray) -> None:
        self._cmd_view[:] = tau
        self._cmd_pub.publish(self._cmd)
        self._tau_prev[:] = tau
        self._have_prev = True

    def _publish_state(self, ns: int, status: int) -> None:
        st = self._st
        sec, nsec = divmod(ns, 1_000_000_000)
        self._st_stamp.sec = self._st_state_stamp.sec = sec
        self._st_stamp.nanosec = self._st_state_stamp.nanosec = nsec
        st.status = status
        st.refused_states = self._refused
        st.stale_events = self._stale_events
        st.deadline_misses = self._deadline_misses
        self._state_pub.publish(st)

    def safe_command(self) -> np.ndarray:
        """SAFE_COMMAND_DOC at the last accepted state (zeros before one); always finite."""
        if self._started:
            n, k = self.n, self.n - self.m
            X = self._X_valid
            tau = self.ctrl.safe_command(X[:n], X[n + k:2 * n + k], X[2 * n + k:3 * n + k])
            if np.isfinite(tau).all():
                self._tau_safe[:] = tau
                return self._tau_safe
        self._tau_safe[:] = 0.0
        return self._tau_safe

    def _count_refusal(self, reason: str) -> None:
        self._refused += 1
        now = time.monotonic()
        if now - self._last_refusal_log >= REFUSAL_LOG_PERIOD_S:
            more = self._refused - self._refused_at_last_log - 1
            self.get_logger().warning(
                f"refused state #{self._refused}: {reason}; answered with the safe command"
                + (f" ({more} more refused since the last warning)" if more > 0 else ""))
            self._last_refusal_log = now
            self._refused_at_last_log = self._refused

    def _refuse(self, ns: int, reason: str) -> None:
        """Count and log a refused state; answer it with the safe command, status REFUSED."""
        self._count_refusal(reason)
        self._publish_safe(ns, REFUSED)

    def _publish_safe(self, ns: int, status: int, *, command: bool = True) -> None:
        tau = self.safe_command()
        if command:
            self._publish_command(tau)
        for a in self._law_fields:
            a[:] = math.nan
        self._sv["lambda_measured"][:] = math.nan
        self._sv["tau_raw"][:] = math.nan
        self._sv["tau"][:] = tau
        st = self._st
        st.rho = st.v3 = math.nan
        st.compute_time_s = 0.0
        self._publish_state(max(ns, 0), status)

    # -- watchdog ---------------------------------------------------------------------------
    def _on_watchdog(self) -> None:
        v = self.values
        if self._pending is not None:            # waits for its wrench (no time limit: see docstring)
            waited = time.perf_counter() - self._pending[1]
            if waited > 1.0 and self._told_waiting != self._pending[0]:
                self._told_waiting = self._pending[0]
                log = self.get_logger().warning if self._started else self.get_logger().info
                log(f"the joint state at {self._pending[0] * 1e-9:.6f} s waits for the contact wrench of its "
                    f"stamp on {self.resolve_topic_name(v['wrench_topic'])} ({waited:.1f} s so far)")
        if self._last_valid_wall is None or self._stale:
            return
        quiet = time.monotonic() - self._last_valid_wall
        if quiet > v["state_timeout_s"]:
            self._stale = True
            self._stale_events += 1
            self.get_logger().warning(
                f"stale: no accepted joint state for {quiet:.3f} s (state_timeout_s {v['state_timeout_s']:g}); "
                "waiting for states (no command: the plant or driver holds its safe torque)")
            self._publish_safe(self._last_ns or 0, STALE, command=False)

    # -- start-up failure and summary -------------------------------------------------------
    def _stop(self, e: Exception) -> None:
        self.failure = e
        if not self.done.done():
            self.done.set_result(EXIT_BAD_PARAMETERS)

    def summary(self) -> str:
        mean = self._compute_sum / self._answered if self._answered else math.nan
        return (f"{self._answered} states answered, {self._refused} refused, {self._stale_events} stale events, "
                f"{self._deadline_misses} deadline misses, {self._saturated} limited, {self._waited} waited for "
                f"their wrench; compute mean "
                f"{mean * 1e6:.1f} µs, max {self._compute_max * 1e6:.1f} µs; answer latency max "
                f"{self._latency_max * 1e6:.1f} µs")


def run(args: list[str] | None = None) -> int:
    """Run the controller node until shut down; the process exit code (ros_params.run_node)."""
    return run_node("controller", sys.argv if args is None else args, ControllerNode)


def main(args: list[str] | None = None) -> None:
    sys.exit(run(args))


if __name__ == "__main__":
    main()

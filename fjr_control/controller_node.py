"""The controller node: the smooth sliding-mode motion/force law on ROS 2 topics.

    ros2 run fjr controller --ros-args --params-file config/tuned.yaml

A thin binding of :class:`fjr_control.controller.SampledController` (the compiled
three-step law, limits, start blend, safe command — the same object ``fjr-sim`` runs) to
ROS 2: joint states and the contact wrench in, one ``Float64MultiArray`` command and one
``~/state`` out per answered state, a watchdog. The loop that drives it is
``fjr_common.rt_loop`` (wait set or executor, parameter ``loop``). Topics, the pairing
of states and wrenches, refusals and the watchdog are specified in docs/interfaces.md;
the parameters are ``CONTROLLER_SCHEMA`` (README table).
"""

from __future__ import annotations

import array
import collections
import math
import statistics
import sys
import time

import casadi as cs
import numpy as np
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from fjr.msg import ControllerState
from fjr_common.cdr import CdrError, JointStateReader, encode_float64_multiarray, parse_wrench_stamped
from fjr_common.interfaces import command_stamp_label
from fjr_common import diagnostics as diag
from fjr_common import rt_loop
from fjr_common.threads import blas_threads
from fjr_common.managed import ManagedLoopNode, TransitionCallbackReturn
from fjr_common.params import ParameterError
from fjr_common.ros_params import EXIT_BAD_PARAMETERS, plain, run_node
from fjr_plant.codegen import CompiledFunction, compile_function
from fjr_plant.model import FlexibleJointRobot

from .controller import SampledController, build_controller, law_parameters, nominal_parameters
from .controller_config import CONTROLLER_SCHEMA
from .supervisor import GAP, REFERENCE, TIME_BASE, Supervisor

__all__ = ["ControllerNode", "main", "run", "STATE_DEPTH", "COMMAND_DEPTH", "lambda_from_wrench_function"]

STATE_DEPTH = 1               # joint_states / contact_wrench subscriptions (reliable, newest only)
COMMAND_DEPTH = 10000         # publishers: deep writer history (10 s at 1 kHz), a starved observer loses nothing
REFUSAL_LOG_PERIOD_S = 1.0    # at most one WARN per this many seconds about refused states
WATCHDOG_TICKS = 10           # watchdog checks per state_timeout_s
WAIT_LOG_S = 1.0              # a state waiting this long for its wrench is logged
RESTART_STAMPS = 10           # a new time base is adopted only after this many strictly increasing refused stamps
REALTIME_OBSERVE_EVERY_N = 10 # observe_every_n 0 (auto) without use_sim_time: ~/state every 10th answer
RESTART_LOG_PERIOD_S = 1.0    # at most one WARN per this many seconds about re-starts
RATE_TOLERANCE = 0.10         # measured period vs 1/rate_hz: more than this apart → WARN
PERIOD_SAMPLES = 101          # stamp differences the measured period is the median of
BASE, SENSOR, UNKNOWN = 0, 1, -1   # the wrench's frame

OK = ControllerState.STATUS_OK
REFUSED = ControllerState.STATUS_REFUSED
STALE = ControllerState.STATUS_STALE
SATURATED = ControllerState.STATUS_SATURATED
STOPPED = ControllerState.STATUS_STOPPED
WAITING = ControllerState.STATUS_WAITING

def _float_array(n: int) -> array.array:
    return array.array("d", bytes(8 * n))


def _view(buf: array.array) -> np.ndarray:
    """Writable numpy view of a message's float64[] field: refill it with no allocation."""
    return np.frombuffer(buf, dtype=np.float64)


def lambda_from_wrench_function(robot: FlexibleJointRobot, p, dependent, *,
                                compiled: bool | None = None) -> CompiledFunction:
    """λ from the measured contact force, for any constraint shape, and the partition's
    conditioning and residual: one generated function ``(q, F, p) → (λ, |det A1|/‖A‖^m, |σ(q)|∞)``
    (inputs 0, 1, 2; ``p`` filled here once).

    The surface's force on the end effector is ``F = Gᵀ λ`` with ``G = ∂σ/∂x`` at the contact
    point x_ee(q) (the model's own forward kinematics at the measured q; constraint.py signs:
    λ > 0 = pressing), so ``λ = (G Gᵀ)⁻¹ G F`` — for m = 1 the projection ``G·F / |G|²`` on the
    surface normal (:meth:`fjr_plant.constraint.Surface.lambda_from_force`). The line:
    ``λ = −n·F``, independent of q; the circle: along ``x_ee − c0``. Generated C with buffers
    allocated once (codegen.py): a call allocates nothing.
    """
    q = cs.SX.sym("q", robot.n)
    F = cs.SX.sym("F", 2)
    P = cs.SX.sym("p", robot.layout.size)
    xs = cs.SX.sym("x", 2)
    c = P[robot.layout.constraint]
    G = cs.substitute(cs.jacobian(robot.constraint.sigma(xs, c), xs), xs, robot.end_effector(q, P))
    lam = G @ F / (G @ G.T) if robot.m == 1 else cs.solve(G @ G.T, G @ F)
    # the partition's conditioning: |det A1| / ‖A‖^m (A1 the dependent columns of A = ∂σ/∂q),
    # 0 where Ω' = −A1⁻¹ A2 does not exist; 1 for A1 alone carrying A (the paper's start: 0.9)
    A = robot.A(q, P)
    A1 = A[:, dependent]
    cond = cs.fabs(cs.det(A1)) / cs.norm_fro(A) ** robot.m
    sigma = cs.norm_inf(robot.sigma(q, P))          # the measured angles on the surface? (Assumption 2)
    f = compile_function(cs.Function(f"fjr_lambda_from_wrench_{robot.constraint.kind}_{robot.n}_"
                                     + "_".join(map(str, dependent)) + "_s", [q, F, P],
                                     [cs.densify(lam), cs.densify(cond), cs.densify(sigma)]), compiled=compiled)
    f.inputs[2][:] = np.asarray(p, float)
    return f


class ControllerNode(ManagedLoopNode):
    """The controller (node name ``controller``); see docs/interfaces.md."""

    def __init__(self, **kwargs):
        super().__init__("controller", CONTROLLER_SCHEMA, **kwargs)
        self._answered = self._refused = self._stale_events = self._deadline_misses = 0
        self._stale = False
        self.sup: Supervisor | None = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag = diag.Diagnostics(self, "controller", self._health)
        self._diag_counts = (0, 0, 0)            # answered, refused, stale at the last report
        self._period_dts: collections.deque = collections.deque(maxlen=PERIOD_SAMPLES)
        self._tares = 0
        self.start_unmanaged()

    # -- lifecycle (docs/interfaces.md): configure builds, activate answers, deactivate falls silent
    def on_activate(self, state) -> TransitionCallbackReturn:
        self.sc.reset()                          # the next state starts the law: start blend from it
        if self.sup.stopped:
            self.get_logger().info(f"re-activated after the supervisor's stop ({self.sup.stopped})")
        self.sup.reset()
        self._stale = False
        self._last_valid_wall = None
        self._active = True
        self.get_logger().info("active: answering joint states (the next one starts the law)")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        if self.sc.started:                      # one safe command at the last state, then silence
            self._publish_safe(self.sc.last_ns or 0, STALE)
        self._active = False
        self._set_pending(None)
        self.get_logger().info("inactive: safe command sent; joint states are no longer answered")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        return self._release((self._cmd_pub, self._state_pub), "law, subscriptions and publishers")

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        if self._active and self.sc.started:
            self._publish_safe(self.sc.last_ns or 0, STALE)
        return super().on_shutdown(state)

    def _configure(self) -> None:
        """Build the law from the parameters, the messages, publishers and subscriptions."""
        v = self.values
        ctrl = self.ctrl = build_controller(v)
        self.sc = SampledController(ctrl, period_s=1.0 / v["rate_hz"])   # the rate limit's period: the expected one
        robot = ctrl.robot
        n, m = robot.n, robot.m
        k = n - m
        self.n, self.m = n, m
        # λ from the wrench at the measured q, through the surface normal at the contact point
        self._lam_f = lambda_from_wrench_function(robot, ctrl.law.p0, ctrl.partition.dependent)
        self._lam_q, self._lam_F = self._lam_f.inputs[0], self._lam_f.inputs[1]
        self._lam_out, self._cond_out, self._sigma_out = self._lam_f.outputs
        self._ind = list(ctrl.partition.independent)
        self._finite = np.zeros(3 * n + k + m, dtype=bool)
        self._meas_bound = np.zeros(3 * n + k + m)
        self._abs_meas = np.zeros(3 * n + k + m)
        self._set_bounds(v)
        self._stamp_refused_since: float | None = None
        self._refused_stamps: collections.deque = collections.deque(maxlen=RESTART_STAMPS)
        self.sup = Supervisor(v)
        self._stops = 0                          # times the supervisor gave up
        self._restart_log = -math.inf
        self._restarts_unlogged = 0
        use_sim_time = self.get_parameter("use_sim_time").value
        self._observe_every = v["observe_every_n"] or (1 if use_sim_time else REALTIME_OBSERVE_EVERY_N)
        self._commands_published = 0
        self._states_published = 0

        # Joint lookup by name (built on the first message, rebuilt when the names change).
        self._names: list | None = None
        self._idx_q = np.zeros(n, dtype=np.intp)
        self._idx_q2 = np.zeros(k, dtype=np.intp)
        self._idx_qm = np.zeros(n, dtype=np.intp)

        # Latest wrench: its force (F_x, F_y) in its own frame, the frame and its stamp; λ is computed
        # with the state it answers (a sensor frame is rotated by that state's q).
        self._w_fx = self._w_fy = math.nan
        self._w_ns: int | None = None
        self._w_frame = BASE
        self._w_frame_raw = b""
        self._frames = {v["wrench.base_frame"].encode(): BASE, b"": BASE}
        if v["wrench.sensor_frame"]:
            self._frames[v["wrench.sensor_frame"].encode()] = SENSOR
        self._bias = np.zeros((2, 2))            # force bias per frame (BASE, SENSOR), from a tare
        self._tare: list | None = None           # [frame, sum F_x, sum F_y, count] while taring
        self._tares = 0
        self._period_dts: collections.deque = collections.deque(maxlen=PERIOD_SAMPLES)
        self._synced = True                      # expect a wrench with each state's stamp
        self._pending: tuple[int, float] | None = None   # (stamp ns, arrival) awaiting its wrench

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
        self._latencies: list[float] = []        # answer latency per answered state (stats_path only)
        self._keep_latencies = bool(v["stats_path"])
        self._last_refusal_log = -math.inf
        self._refused_at_last_log = 0
        self._stale = False
        self._told_waiting: int | None = None
        self._last_valid_wall: float | None = None
        self._last_entry: float | None = None
        self._next_watchdog = 0.0

        # Messages, allocated once; float64[] fields are refilled in place through numpy views.
        st = self._st = ControllerState()
        self._st_stamp, self._st_state_stamp = st.header.stamp, st.state_stamp
        sizes = dict(q2d=k, q2d_dot=k, e_p=k, e_p_dot=k, lambda_d=m, lambda_measured=m, lambda_tilde=m,
                     e_lambda=m, s=n, z1_tilde=n, z2_tilde=n, tau_raw=n, tau=n,
                     phi_hat=self.sc.phi_hat.size)       # adapted link masses (empty: adaptation off)
        for name, size in sizes.items():
            setattr(st, name, _float_array(size))
        self._sv = {name: _view(getattr(st, name)) for name in sizes}
        out = ctrl.law.out
        # (state field, law output) pairs copied after each answer
        self._copies = [(self._sv["q2d"], out["q2d"]), (self._sv["q2d_dot"], out["q2d_dot"]),
                        (self._sv["e_p"], out["e_p"]),
                        (self._sv["e_p_dot"], out["e_p_dot"]), (self._sv["lambda_d"], out["lamd"]),
                        (self._sv["lambda_tilde"], out["lam_tilde"]), (self._sv["s"], out["s"]),
                        (self._sv["z1_tilde"], out["z1_tilde"]), (self._sv["z2_tilde"], out["z2_tilde"]),
                        (self._sv["tau_raw"], out["tau"])]
        self._law_fields = [a for a, _ in self._copies] + [self._sv["e_lambda"]]

        self._cmd_pub = self.create_publisher(Float64MultiArray, v["command_topic"], COMMAND_DEPTH)
        self._state_pub = self.create_publisher(ControllerState, "~/state", COMMAND_DEPTH)
        # The joint state wakes the loop; the wrench (published first by the plant) is taken with it,
        # first, and wakes the loop only while a state waits for it: one wake-up per period.
        self._wrench_sub = self.loop.subscribe(WrenchStamped, v["wrench_topic"], self._on_wrench, STATE_DEPTH,
                                               wakes=False, raw=True)
        self.loop.subscribe(JointState, v["joint_states_topic"], self._on_joint_state, STATE_DEPTH, raw=True)
        self._js_reader = JointStateReader()   # both are taken raw and parsed in place (fjr_common/cdr.py)
        self._configured = True
        if v["wrench.tare"]:
            self._start_tare()
        self.get_logger().info(
            f"{n}-link controller, {v['constraint.kind']} constraint, joints {v['joint_names']} / "
            f"{v['rotor_joint_names']}, start blend {v['start.blend_time_s']:g} s, loop '{v['loop']}'; "
            f"{self.resolve_topic_name(v['joint_states_topic'])} + "
            f"{self.resolve_topic_name(v['wrench_topic'])} → {self.resolve_topic_name(v['command_topic'])}; "
            f"rate {v['rate_hz']:g} Hz; wrench in '{v['wrench.base_frame']}'"
            + (f" or '{v['wrench.sensor_frame']}' (on the last link at {v['wrench.sensor_angle']:g} rad)"
               if v["wrench.sensor_frame"] else ""))

    # -- the loop ---------------------------------------------------------------------------
    def spin(self) -> None:
        """Answer states until ``done`` or shutdown; the watchdog between waits."""
        loop = self.loop
        while not self.done.done() and loop.ok():
            period = self.values["state_timeout_s"] / WATCHDOG_TICKS
            loop.spin_once(period)
            now = time.monotonic()
            if self._active and now >= self._next_watchdog:
                self._next_watchdog = now + period
                self._on_watchdog(now)

    # -- input ----------------------------------------------------------------------------
    def _index(self, names) -> str | None:
        """Build the index map for this names list; the reason if a configured joint is missing."""
        where: dict[str, int] = {}
        for i, name in enumerate(names):
            where[name] = -1 if name in where else i      # -1: named more than once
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

    def _load(self, names, pos, vel) -> str | None:
        """Fill the measured joint part of X from a joint state; the reason if it is refused."""
        if names != self._names:
            reason = self._index(names)
            if reason is not None:
                self._names = None
                return reason
        count = len(names)
        if len(pos) != count or len(vel) != count:
            return f"array lengths differ: {count} names, {len(pos)} positions, {len(vel)} velocities"
        p, w = pos, vel
        sc = self.sc
        np.take(p, self._idx_q, out=sc.q, mode="clip")   # indices checked: no bounds pass
        np.take(w, self._idx_q2, out=sc.q2dot, mode="clip")
        np.take(p, self._idx_qm, out=sc.qm, mode="clip")
        np.take(w, self._idx_qm, out=sc.qmd, mode="clip")
        return None

    def _on_wrench(self, raw: bytes) -> None:
        if not self._active or self.sup.stopped:
            return                               # inactive (lifecycle): taken, not used
        try:
            self._w_ns, frame, self._w_fx, self._w_fy, _ = parse_wrench_stamped(raw)
            self._w_frame = self._frames.get(frame, UNKNOWN)
            self._w_frame_raw = frame
        except CdrError as e:            # cannot come through a typed topic
            self.get_logger().error(f"malformed contact wrench bytes ({e}); ignored")
            return
        if self._pending is not None and self._w_ns >= self._pending[0]:
            ns, entry = self._pending
            self._set_pending(None)
            self._decide(ns, entry, wait=False)

    def _on_joint_state(self, raw: bytes) -> None:
        if not self._active or self.sup.stopped:
            return                               # inactive (lifecycle) or stopped by the supervisor: silence
        entry = time.perf_counter()
        try:
            ns, names, pos, vel, _ = self._js_reader.parse(raw)
        except CdrError as e:            # cannot come through a typed topic
            self.get_logger().error(f"malformed joint state bytes ({e}); ignored")
            return
        if self._pending is not None:
            old = self._pending[0]
            self._set_pending(None)
            if self.sc.started and old != ns:
                self._count_refusal(f"state at {old * 1e-9:.6f} s: no wrench arrived for it before the next "
                                    "state (not answered; the newer state is)")
        reason = self._load(names, pos, vel)
        last = self.sc.last_ns
        if reason is None and last is not None:
            stamp = None
            if ns < last:
                stamp = f"stamp {ns * 1e-9:.9f} s is older than the last accepted {last * 1e-9:.9f} s"
            elif ns - last > self._max_step_ns:
                stamp = (f"stamp {ns * 1e-9:.9f} s jumps {(ns - last) * 1e-9:.3g} s ahead of the last accepted "
                         f"(max_stamp_step_s {self.values['max_stamp_step_s']:g})")
            elif (self.sc.answers >= 2 and self.sup.gap(ns, last) is not None
                  and not self.sup.wall_gap(entry, self._last_entry)):
                stamp = (f"stamp {ns * 1e-9:.9f} s jumps {(ns - last) * 1e-9:.3g} s ahead of the last accepted "
                         f"while {entry - self._last_entry:.3g} s passed between their arrivals "
                         f"(max_input_gap_s {self.values['max_input_gap_s']:g}): not the next state")
            if stamp is None:
                self._stamp_refused_since = None
                self._refused_stamps.clear()
            else:
                now = time.monotonic()
                if self._stamp_refused_since is None:
                    self._stamp_refused_since = now
                refused = self._refused_stamps
                if refused and ns <= refused[-1]:
                    refused.clear()              # not a coherent new time base (e.g. garbage stamps)
                refused.append(ns)
                if (now - self._stamp_refused_since <= self.values["state_timeout_s"]
                        or len(refused) < RESTART_STAMPS):
                    reason = stamp
                else:                            # persistently: a new time base — start again from here
                    self._stamp_refused_since = None
                    if self._restart(f"{TIME_BASE}: {stamp} for more than state_timeout_s"):
                        return
        # the (re)start's own first answer is slow (the start blend's set-up, 10–30 ms): the state after
        # it may come late; gaps count from the second answer on, or a start would re-start itself
        if reason is None and self.sc.answers >= 2:
            gap = self.sup.gap(ns, self.sc.last_ns)
            if gap is not None and self._restart(f"{GAP} of {gap:.3g} s (max_input_gap_s "
                                                 f"{self.values['max_input_gap_s']:g})"):
                return
        if reason is not None:
            self._refuse(ns, reason)
            return
        self._decide(ns, entry, wait=True)

    def _set_pending(self, pending: tuple[int, float] | None) -> None:
        """A state waits for its wrench (the wrench then wakes the loop), or none does."""
        self._pending = pending
        self.loop.set_wakes(self._wrench_sub, pending is not None)

    def _decide(self, ns: int, entry: float, *, wait: bool) -> None:
        """Answer the state in X with the latest wrench, wait for a newer one, or refuse."""
        w_ns = self._w_ns
        if w_ns is None or w_ns < ns:
            if wait and self._synced:
                self._set_pending((ns, entry))   # answered from _on_wrench when its wrench arrives
                self._waited += 1
                return
            if w_ns is None:
                self._refuse(ns, "no contact wrench received yet")
                return
            if (ns - w_ns) * 1e-9 > self.values["wrench_max_age_s"]:
                self._refuse(ns, f"the latest wrench is {(ns - w_ns) * 1e-9:.4g} s older than the state "
                                 f"(wrench_max_age_s {self.values['wrench_max_age_s']:g})")
                return
        fx, fy = self._w_fx, self._w_fy
        frame = self._w_frame
        if frame == UNKNOWN:
            self._refuse(ns, self._frame_reason())
            return
        if not (abs(fx) <= self._max_force and abs(fy) <= self._max_force):   # also NaN
            self._refuse(ns, f"contact force F = ({fx}, {fy}) is non-finite or beyond max_abs_force "
                             f"{self._max_force:g} N")
            return
        sc = self.sc
        # the force in the base frame: a sensor on the last link is rotated by its absolute angle
        # φ = Σq + sensor_angle (relative joint angles, zero along +x, counter-clockwise); then the
        # tare's bias (in the wrench's own frame) and the tool's weight W = (0, −m g) come off:
        # F = R(φ) (F_measured − bias) − W
        if frame == SENSOR:
            phi = float(sc.q.sum()) + self._sensor_angle
            c, s = math.cos(phi), math.sin(phi)
        else:
            c, s = 1.0, 0.0
        if self._tare is not None:               # off contact: F_measured = R(φ)ᵀ W + bias
            tare = self._tare
            if tare[0] != frame:
                tare[0], tare[1], tare[2], tare[3] = frame, 0.0, 0.0, 0
            w = self._tool_weight                # bias = F_measured − Rᵀ W, Rᵀ (0, −w) = (−s w, −c w)
            tare[1] += fx + s * w
            tare[2] += fy + c * w
            tare[3] += 1
            self._refuse(ns, f"taring the force sensor ({tare[3]} of {self.values['wrench.tare_samples']} "
                             "wrenches; keep the end effector off contact)")
            if tare[3] >= self.values["wrench.tare_samples"]:
                self._finish_tare()
            return
        bx, by = self._bias[frame]
        fx, fy = fx - bx, fy - by
        fx, fy = c * fx - s * fy, s * fx + c * fy + self._tool_weight
        # λ = (G Gᵀ)⁻¹ G F with G = ∂σ/∂x at x_ee(q), q the state's (already in sc.q)
        self._lam_q[:] = sc.q
        F = self._lam_F
        F[0] = fx
        F[1] = fy
        self._lam_f.eval()
        sc.lam[:] = self._lam_out
        sigma = self._sigma_out.item(0)
        if not sigma <= self.values["max_constraint_residual"]:        # also NaN
            self._refuse(ns, f"the measured joint angles put the end effector {sigma:.3g} m off the surface "
                             f"(max_constraint_residual {self.values['max_constraint_residual']:g} m): not a state "
                             "of the constrained robot")
            return
        cond = self._cond_out.item(0)
        if not cond >= self.values["min_partition_condition"]:          # also NaN
            self._refuse(ns, f"near-singular partition: |det A1|/‖A‖ = {cond:.3g} < min_partition_condition "
                             f"{self.values['min_partition_condition']:g} at q = {np.round(sc.q, 4).tolist()} "
                             "(the dependent joint cannot hold the end effector on the surface; the law would "
                             "divide by A1)")
            return
        meas = sc.X_measured
        if not np.isfinite(meas, out=self._finite).all():
            i = int(np.argmin(self._finite))
            self._refuse(ns, f"non-finite entry {i} of the measured state X = (q, q̇2, q_m, q̇_m, λ): {meas[i]}")
            return
        np.abs(meas, out=self._abs_meas)
        if (self._abs_meas > self._meas_bound).any():
            i = int(np.argmax(self._abs_meas - self._meas_bound))
            self._refuse(ns, f"entry {i} of the measured state X = (q, q̇2, q_m, q̇_m, λ) is {meas[i]:g}, beyond "
                             f"its plausible bound {self._meas_bound[i]:g} (max_abs_joint_position/velocity)")
            return
        self._synced = w_ns == ns
        self._answer(ns, entry)

    # -- the law ----------------------------------------------------------------------------
    def _answer(self, ns: int, entry: float) -> None:
        sc = self.sc
        prev_ns = sc.last_ns if sc.answers else None
        c0 = time.perf_counter()
        try:
            tau = sc.answer(ns)
        except ParameterError as e:              # the first state's force-filter check
            self._stop(e)
            return
        c1 = time.perf_counter()
        if tau is None:
            self._refuse(ns, sc.reason)
            return
        self._publish_command(tau, ns)
        if self.sup.lateness(ns, prev_ns) is not None:     # chronic lateness: an overloaded host
            self._give_up()
            self.sc.reset()
            return
        self._supervise(ns, tau)
        latency = time.perf_counter() - entry
        if latency > self._period:               # later than one period after its state's arrival
            self._deadline_misses += 1
        if sc.dt > 0:
            self._period_dts.append(sc.dt)
        compute = c1 - c0
        self._answered += 1
        self._compute_sum += compute
        if compute > self._compute_max:
            self._compute_max = compute
        if latency > self._latency_max:
            self._latency_max = latency
        if self._keep_latencies:
            self._latencies.append(latency)
        self._last_valid_wall = time.monotonic()
        self._last_entry = entry                 # arrival (perf_counter) of the last answered state: gaps
        if self._stale:
            self._stale = False
            self.get_logger().info(f"joint states are back at {ns * 1e-9:.6f} s")
        saturated = sc.saturated()
        self._saturated += saturated
        for dst, src in self._copies:
            dst[:] = src
        self._sv["e_lambda"][:] = sc.e_lam
        self._sv["lambda_measured"][:] = sc.lam
        self._sv["tau"][:] = tau
        self._sv["phi_hat"][:] = sc.phi_hat
        out = sc.out
        st = self._st
        st.rho = out["rho"].item(0)
        st.v3 = out["V3"].item(0)
        st.compute_time_s = compute
        self._publish_state(ns, SATURATED if saturated else OK)

    def _frame_reason(self) -> str:
        v = self.values
        return (f"the contact wrench is in frame '{self._w_frame_raw.decode(errors='replace')}', neither the base "
                f"frame '{v['wrench.base_frame']}' (wrench.base_frame) nor "
                + (f"the sensor frame '{v['wrench.sensor_frame']}' (wrench.sensor_frame)" if v["wrench.sensor_frame"]
                   else "a sensor frame (wrench.sensor_frame is not set)"))

    def _start_tare(self) -> None:
        self._tare = [BASE, 0.0, 0.0, 0]
        self.get_logger().info(f"tare: averaging the next {self.values['wrench.tare_samples']} wrenches (each with "
                               "its joint state); states are refused meanwhile — keep the end effector off contact")

    def _finish_tare(self) -> None:
        frame, sx, sy, count = self._tare
        self._tare = None
        self._bias[frame] = (sx / count, sy / count)
        self._tares += 1
        self.sc.reset()                          # the law starts again from the next state (start blend)
        self.sup.reset()                         # and its supervision afresh, as at a re-activation
        name = self.values["wrench.sensor_frame" if frame == SENSOR else "wrench.base_frame"]
        self.get_logger().info(f"tare done: force bias ({self._bias[frame][0]:.6g}, {self._bias[frame][1]:.6g}) N "
                               f"in '{name}' over {count} wrenches, subtracted from now on; the law starts at the "
                               "next state")
        self.set_parameters([Parameter("wrench.tare", Parameter.Type.BOOL, False)])

    def measured_period_s(self) -> float | None:
        """The median of the recent stamp differences of answered states (None before two)."""
        return statistics.median(self._period_dts) if self._period_dts else None

    def _rate_check(self) -> str | None:
        """The measured period against 1/rate_hz: the disagreement, if more than RATE_TOLERANCE."""
        measured = self.measured_period_s()
        if measured is None or abs(measured - self._period) <= RATE_TOLERANCE * self._period:
            return None
        return (f"measured period {measured * 1e3:.4g} ms (median stamp difference) differs from 1/rate_hz = "
                f"{self._period * 1e3:.4g} ms by more than {RATE_TOLERANCE:.0%}: set rate_hz to the driver's rate")

    def _supervise(self, ns: int, tau: np.ndarray) -> None:
        """After an answer: tracking lost or the torque held at its limit re-starts the law from the
        next measured state (supervisor.py)."""
        sc = self.sc
        cause = self.sup.after_answer(sc.t(ns), sc.out["e_p"], sc.out["lam_tilde"], tau, sc.ctrl.torque_limit)
        if cause is not None:
            self._restart(cause)

    def _give_up(self) -> None:
        """The supervisor stopped (``sup.stopped``): the safe command at the state just measured, status
        STOPPED, then silence until re-activated."""
        self._stops += 1
        self._set_pending(None)
        self.get_logger().error(f"supervisor: {self.sup.stopped}. Stopped: the safe command sent, no more "
                                "answers until re-activated (lifecycle deactivate, then activate)")
        self._publish_safe(max(self.sc.last_ns or 0, 0), STOPPED, current=True)

    def _restart(self, cause: str) -> bool:
        """Re-start the law from the next state (start blend), counted; True if the supervisor gave up
        (then the safe command has gone out, status STOPPED, and nothing is answered until re-activated)."""
        stop = self.sup.restart(cause)
        now = time.monotonic()
        if stop:
            self._give_up()
        self.sc.reset()
        if stop:
            return True
        if now - self._restart_log >= RESTART_LOG_PERIOD_S:
            more, self._restarts_unlogged, self._restart_log = self._restarts_unlogged, 0, now
            self.get_logger().warning(f"{cause}: re-starting from the next state (start blend); restart "
                                      f"#{self.sup.restarts}" + (f" ({more} more since the last line)" if more else ""))
        else:
            self._restarts_unlogged += 1
        return False

    # -- output -----------------------------------------------------------------------------
    def _publish_command(self, tau: np.ndarray, ns: int) -> None:
        self._commands_published += 1
        self._pub.publish(self._cmd_pub, encode_float64_multiarray(tau, command_stamp_label(ns)))   # serialized here

    def _publish_state(self, ns: int, status: int) -> None:
        if status in (OK, SATURATED) and self._answered % self._observe_every != 1 % self._observe_every:
            return                               # observability thinned (observe_every_n); news always goes out
        st = self._st
        sec, nsec = divmod(ns, 1_000_000_000)
        self._st_stamp.sec = self._st_state_stamp.sec = sec
        self._st_stamp.nanosec = self._st_state_stamp.nanosec = nsec
        st.status = status
        st.sequence = self._states_published
        st.commands_published = self._commands_published
        self._states_published += 1
        st.answered_states = self._answered
        st.refused_states = self._refused
        st.stale_events = self._stale_events
        st.deadline_misses = self._deadline_misses
        st.restarts = self.sup.restarts
        self._pub.publish(self._state_pub, st)

    def safe_command(self) -> np.ndarray:
        """The safe command at the last accepted state (zeros before one), not sent."""
        return self.sc.safe_preview()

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

    def _publish_safe(self, ns: int, status: int, *, command: bool = True, current: bool = False) -> None:
        tau = self.sc.safe(current=current) if command else self.sc.safe_preview()
        if command:
            self._publish_command(tau, max(ns, 0))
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
    def _on_watchdog(self, now: float) -> None:
        v = self.values
        if self._pending is not None:            # waits for its wrench (no time limit: docs/interfaces.md)
            waited = time.perf_counter() - self._pending[1]
            if waited > WAIT_LOG_S and self._told_waiting != self._pending[0]:
                self._told_waiting = self._pending[0]
                text = (f"the joint state at {self._pending[0] * 1e-9:.6f} s waits for the contact wrench of its "
                        f"stamp on {self.resolve_topic_name(v['wrench_topic'])} ({waited:.1f} s so far)")
                if self.sc.started:              # two call sites: rclpy's logger keeps one severity per site
                    self.get_logger().warning(text)
                else:
                    self.get_logger().info(text)
        if self._last_valid_wall is None or self._stale or self.sup.stopped:
            return
        quiet = now - self._last_valid_wall
        if quiet > v["state_timeout_s"]:
            self._stale = True
            topic = self.resolve_topic_name(v["joint_states_topic"])
            if self.count_publishers(topic) == 0:    # the plant or driver ended (a clean end is not a fault)
                self.get_logger().info(f"no publisher on {topic} any more (the plant or driver ended): waiting "
                                       "for states")
                self._publish_safe(self.sc.last_ns or 0, WAITING, command=False)
                return
            self._stale_events += 1
            self.get_logger().warning(
                f"stale: no accepted joint state for {quiet:.3f} s (state_timeout_s {v['state_timeout_s']:g}); "
                "waiting for states (no command: the plant or driver holds its safe torque)")
            self._publish_safe(self.sc.last_ns or 0, STALE, command=False)

    # -- live parameters and health ----------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate a change by the schema; apply it at once (the loop runs this between two
        control steps). Read-only parameters are refused by rclpy before this is called."""
        new = dict(self.values)
        try:
            for p in params:
                spec = CONTROLLER_SCHEMA.by_name.get(p.name)
                if spec is None:
                    continue                     # rclpy's own (use_sim_time)
                new[p.name] = spec.check(plain(p.value), "controller")
            new = CONTROLLER_SCHEMA.validate(new)
        except ParameterError as e:
            self.get_logger().warning(f"parameter change refused: {e}")
            return SetParametersResult(successful=False, reason=str(e))
        changed = {k: new[k] for k in new if new[k] != self.values[k]}
        if changed and not self._configured:     # the law is built from them at configure
            self.values = new
        elif changed:
            restart = any(k.startswith("reference.") for k in changed) and self.sc.started
            self._apply(new, restart=restart)
            if changed.get("wrench.tare"):
                self._start_tare()
            self.get_logger().info("parameters set between two control steps: "
                                   + ", ".join(f"{k} = {v}" for k, v in changed.items())
                                   + ("; a new reference: the law re-starts from the measured state (start blend "
                                      f"{new['start.blend_time_s']:g} s)" if restart else ""))
        return SetParametersResult(successful=True)

    def _apply(self, v: dict, *, restart: bool) -> None:
        """New gains, references, estimates and limits into the running law (θ, p0) — the
        start-dependent fields of θ and the force filter's (possibly auto-oriented) ones kept.

        A new reference re-starts the law from the next measured state (the start blend, exact
        in N0 and w0): a step of the reference is a step of z1d, which the law does not survive
        (measured offline on tuned.yaml: +0.02 rad in reference.q2d.offset → 2.4 rad; with the
        re-start, +0.2 rad converges to 1.8e-3 rad within 3 s). Gains change in place."""
        ctrl = self.ctrl
        th = ctrl.layout.unpack(ctrl.law.theta)
        keep = {"Lambda_lambda", "alpha", "start.blend_time_s", *ctrl.layout.START_FIELDS}
        for key, value in law_parameters(v, ctrl.partition).items():
            if key not in keep:
                th[key] = value
                ctrl.theta_base[key] = value
        ctrl.law.set_parameters(ctrl.layout.pack(**th), nominal_parameters(v, ctrl.robot))
        self.sup.configure(v)
        if restart:
            self._restart(REFERENCE)
        ctrl.torque_limit = np.asarray(v["torque_limit"], float)
        ctrl.torque_rate_limit = np.asarray(v["torque_rate_limit"], float)
        ctrl.__post_init__()                     # the limit's precomputed bounds
        self.values = ctrl.values = v
        self._set_bounds(v)

    def _set_bounds(self, v: dict) -> None:
        """The plausibility bounds of X = (q, q̇2, q_m, q̇_m, λ) (λ: through max_abs_force) and of
        the stamp step, from the parameters (at configure, and when they are set live)."""
        P, V = v["max_abs_joint_position"], v["max_abs_joint_velocity"]
        n, k, m = self.n, self.n - self.m, self.m
        self._meas_bound[:] = [P] * n + [V] * k + [P] * n + [V] * n + [np.inf] * m
        self._max_force = v["max_abs_force"]
        self._max_step_ns = round(v["max_stamp_step_s"] * 1e9)
        self._period = 1.0 / v["rate_hz"]
        self._sensor_angle = v["wrench.sensor_angle"]
        self._tool_weight = v["wrench.tool_mass"] * v["gravity"]     # N, along −y of the base frame

    def _health(self):
        """/diagnostics: ERROR while stale or stopped by a check, WARN when states were refused
        in the last second, else OK."""
        answered, refused, stale = self._answered, self._refused, self._stale_events
        a0, r0, _ = self._diag_counts
        self._diag_counts = (answered, refused, stale)
        values = {"answered": answered, "refused": refused, "stale_events": stale,
                  "deadline_misses": self._deadline_misses, "restarts": self.sup.restarts if self.sup else 0,
                  "answered_last_s": answered - a0, "loop": self.values["loop"],
                  "publish_failures": self._pub.failures, "rate_hz": self.values["rate_hz"],
                  "measured_period_ms": (self.measured_period_s() or math.nan) * 1e3,
                  "tares": self._tares}
        if self.failure is not None:
            return diag.ERROR, f"stopped: {self.failure}", values
        if self.sup is not None and self.sup.stopped:
            return diag.ERROR, f"stopped by the supervisor: {self.sup.stopped}; re-activate to go on", values
        if not self._active:
            return diag.WARN, f"inactive (lifecycle: {'configured' if self._configured else 'unconfigured'})", values
        if self._stale:
            return diag.ERROR, f"stale: no accepted joint state for over {self.values['state_timeout_s']:g} s", values
        if not self.sc.started:
            return diag.WARN, "waiting for the first joint state and wrench", values
        if refused > r0:
            return diag.WARN, f"{refused - r0} state(s) refused in the last second", values
        rate = self._rate_check()
        if rate is not None:
            return diag.WARN, rate, values
        if rt_loop.realtime_dropped:
            return diag.WARN, "real-time priority dropped (SIGXCPU: the loop ran 0.5 s without blocking)", values
        return diag.OK, f"answering ({answered - a0} states in the last second)", values

    # -- start-up failure and summary -------------------------------------------------------
    def _stop(self, e: Exception) -> None:
        self.failure = e
        if not self.done.done():
            self.done.set_result(EXIT_BAD_PARAMETERS)

    def stats(self) -> dict:
        lat = np.asarray(self._latencies) * 1e3
        pct = ({f"p{p}_ms": float(np.percentile(lat, p)) for p in (50, 99, 99.9)} | {"max_ms": float(lat.max())}
               if lat.size else None)
        return {"answered": self._answered, "refused": self._refused, "stale_events": self._stale_events,
                "deadline_misses": self._deadline_misses, "saturated": self._saturated, "waited": self._waited,
                "commands_published": self._commands_published, "restarts": self.sup.restarts,
                "restart_causes": dict(self.sup.causes), "supervisor_stops": self._stops,
                "supervisor_stopped": self.sup.stopped, "states_published": self._states_published,
                "observe_every_n": self._observe_every, "blas_threads": blas_threads(),
                "compute_mean_us": self._compute_sum / self._answered * 1e6 if self._answered else None,
                "compute_max_us": self._compute_max * 1e6, "answer_latency": pct,
                "loop": self.values["loop"], "wakeups": self.loop.wakeups, "taken": self.loop.taken,
                "rate_hz": self.values["rate_hz"], "measured_period_s": self.measured_period_s(),
                "rate_warning": self._rate_check(), "tares": self._tares,
                "force_bias": {"base": self._bias[BASE].tolist(), "sensor": self._bias[SENSOR].tolist()}}

    def summary(self) -> str:
        mean = self._compute_sum / self._answered if self._answered else math.nan
        return (f"{self._answered} states answered, {self._refused} refused, {self._stale_events} stale events, "
                f"{self._deadline_misses} deadline misses, {self._saturated} limited, {self._waited} waited for "
                f"their wrench; compute mean {mean * 1e6:.1f} µs, max {self._compute_max * 1e6:.1f} µs; "
                f"answer latency max {self._latency_max * 1e6:.1f} µs")


def run(args: list[str] | None = None) -> int:
    """Run the controller node until shut down; the process exit code (ros_params.run_node)."""
    return run_node("controller", sys.argv if args is None else args, ControllerNode)


def main(args: list[str] | None = None) -> None:
    sys.exit(run(args))


if __name__ == "__main__":
    main()

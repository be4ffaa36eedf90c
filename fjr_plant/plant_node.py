"""The plant node: the simulated constrained flexible-joint robot on ROS 2 topics.

    ros2 run fjr plant --ros-args --params-file config/paper.yaml

A thin binding of :class:`fjr_plant.plant_config.Plant` (model + simulator) to ROS 2:
it declares the parameters of ``PLANT_SCHEMA``, turns messages into arrays and back,
and keeps time. All physics is in ``fjr_plant.model`` and ``fjr_plant.simulator``.

Topics
------
All names are relative, so namespaces (``-r __ns:=/robot1``) and remapping
(``-r joint_states:=js``) apply; ``/clock`` is absolute, as ROS convention has it.
Publishers and the subscription are reliable with depth ``PUBLISHER_DEPTH`` /
``COMMAND_DEPTH``. One message of each published topic per simulated state, all
with the same stamp.

``joint_states`` (sensor_msgs/JointState)
    ``name`` = joint_names then rotor_joint_names; ``position`` = (q, q_m) in rad;
    ``velocity`` = (q̇, q̇_m) in rad/s; ``effort`` (N·m): for a link joint the elastic
    torque K (q_m − q) transmitted through that joint, for a rotor joint the motor
    torque τ applied over the step that ended at this state (the command or the safe
    torque; the disturbance τ_d is not included). State 0 ends no step: its rotor
    effort is the safe torque at the initial state, the torque the plant would apply.
``contact_wrench`` (geometry_msgs/WrenchStamped)
    ``force`` = the force the surface exerts on the end effector, base frame, in N
    (z = 0: the arm is planar); ``torque`` = 0.
``constraint_state`` (fjr/ConstraintState)
    ``multipliers`` λ, ``residual`` σ(q), ``velocity_residual`` A(q) q̇,
    ``applied_torque`` (= the rotor effort above), ``refused_commands``,
    ``command_timeouts``, ``safe_torque_active`` (the applied torque was the safe torque).
``/clock`` (rosgraph_msgs/Clock), lockstep only: the stamp of each state.

Subscribed: ``effort_controller/commands`` (std_msgs/Float64MultiArray): the n rotor
torques τ in N·m, in rotor order (ros2_control's forward-command convention). A
command is **refused** — counted in ``refused_commands``, logged at WARN at most once
per second with the reason, and not applied — if its length is not n, an entry is NaN
or infinite, or an entry exceeds ``max_abs_torque`` in magnitude. After a refusal the
plant applies the safe torque until the next valid command. A torque is checked for
finiteness once more just before each step; should one ever be non-finite, the safe
torque (or zero) is applied instead and it is counted (logged at ERROR and in the
summary).

Sign of λ
---------
As in ``fjr_plant.constraint``: σ ≥ 0 on the robot's side of the surface, and the force
of the surface on the end effector is F = (∂σ/∂x)^T λ, so **λ > 0 means the end
effector presses on the surface** with force λ (N for a unit-normal line). For the
paper's wall x = 1 (σ = 1 − x), pressing with λ = 5 N gives F = (−5, 0) N: the wall
pushes back along −x.

Time and the two timing modes
-----------------------------
Sim time t starts at 0 and is t = k·dt after k steps (dt = 1/rate_hz, no accumulated
round-off); every stamp is ``builtin_interfaces/Time`` of t (rounded to the ns), the
same for all messages of a state.

``timing_mode: realtime``
    State 0 is published at start-up; then a wall-clock (steady) timer at rate_hz
    steps the simulator one period with the latest valid command held (zero-order
    hold) and publishes the new state. The stamps are *sim time* (k·dt), not wall
    time: they drift from the wall clock by however late the timer runs. Commands
    are applied at the next tick, whatever state they were computed from.
``timing_mode: lockstep``
    Bit-for-bit repeatable. The plant publishes ``/clock`` with each state. It waits
    (without publishing) until ``joint_states`` has ``start_after_subscribers``
    subscribers, then publishes state 0. Thereafter the first command received after
    the plant published state k answers state k: the plant advances exactly one period
    with it and publishes state k+1 at once, from within the subscription callback
    (a refused answer advances on the safe torque). A command that arrives while no
    state awaits an answer (before state 0) is ignored (counted, in the summary). If
    no answer arrives within ``lockstep_timeout_s`` of wall time: before the first
    answer ever, state 0 is re-published unchanged (same stamp, nothing counted);
    afterwards a ``command_timeout`` is counted and the plant advances one period on
    the safe torque. Float64MultiArray carries no stamp, so after a timeout a late
    answer to state k is taken for the answer to state k+1.

With ``duration_s`` > 0 the plant stops after ceil(duration_s·rate_hz) steps (t ≥
duration_s): it publishes the last state, logs a summary (steps, refused, timeouts,
max |σ|, max |A q̇|) and exits 0. It also exits 0 on SIGINT or SIGTERM (rclpy's own
handlers shut the context down). A bad parameter file or parameter (malformed YAML,
unknown name, wrong type, out of range, wrong length, an initial state that cannot be
put on the constraint) prints one line ``fjr plant: ...`` to stderr and exits 2.

Parameters: see ``PLANT_SCHEMA`` in ``fjr_plant.plant_config`` (and the README's table).

Safe torque
-----------
(``SAFE_TORQUE_DOC`` of ``fjr_plant.plant_config``, appended here at import.)
"""

from __future__ import annotations

import array
import math
import sys
import time

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from fjr.msg import ConstraintState

from .codegen import compile_function
from .plant_config import PLANT_SCHEMA, SAFE_TORQUE_DOC, build_plant
from fjr_common.ros_params import EXIT_BAD_PARAMETERS, declare_schema_parameters, run_node
from .simulator import build_outputs

__doc__ += SAFE_TORQUE_DOC + "\n"

__all__ = ["PlantNode", "main", "run", "PUBLISHER_DEPTH", "COMMAND_DEPTH", "EXIT_BAD_PARAMETERS"]

PUBLISHER_DEPTH = 1000        # state publishers (reliable); /clock too. Deep writer history: with
                              # keep-last 10 a slow reliable reader (a recorder) lost samples at 1 kHz
COMMAND_DEPTH = 10            # effort_controller/commands subscription (reliable)
REFUSAL_LOG_PERIOD_S = 1.0    # at most one WARN per this many seconds about refused commands
SUBSCRIBER_POLL_S = 0.02      # lockstep: how often to look for joint_states subscribers
FINAL_ACK_TIMEOUT_S = 1.0     # at the end, wait at most this long for the last state to be acked
def _float_array(n: int) -> array.array:
    return array.array("d", bytes(8 * n))


def _view(buf: array.array) -> np.ndarray:
    """Writable numpy view of a message's float64[] field: refill it with no allocation."""
    return np.frombuffer(buf, dtype=np.float64)


class PlantNode(Node):
    """The simulated robot (node name ``plant``); see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__("plant", **kwargs)
        v = self.values = self._declare_parameters()
        self.plant = plant = build_plant(v)       # ParameterError if q(0) cannot be placed
        sim = plant.sim
        n = self.n = plant.n
        m = plant.robot.m
        self.lockstep = v["timing_mode"] == "lockstep"
        self._max_abs_torque = v["max_abs_torque"]
        self._final_step = (math.ceil(v["duration_s"] * v["rate_hz"] - 1e-9)
                            if v["duration_s"] > 0 else None)

        # Views of the simulator's state (sim.step writes sim.x in place).
        x = sim.x
        self._q, self._qd, self._qm, self._qmd = (x[i * n:(i + 1) * n] for i in range(4))
        self._K = np.asarray(v["joint_stiffness"], dtype=float)
        # Our own evaluator of the measurements (same generated code as Simulator.outputs,
        # cached), with buffers reused every step instead of fresh copies.
        self._meas = compile_function(build_outputs(plant.robot))
        self._meas.inputs[1][:] = sim.p

        # Torque bookkeeping.
        self._tau_cmd = np.zeros(n)      # latest valid command (realtime) / this step's answer
        self._cmd_valid = False          # realtime: apply _tau_cmd (else the safe torque)
        self._tau = plant.safe_torque()  # applied over the step that ended at the current state
        self._safe_active = True
        self._finite = np.zeros(n, dtype=bool)
        self._abs = np.zeros(n)
        self._refused = 0
        self._timeouts = 0
        self._ignored = 0                # lockstep: commands with no state awaiting an answer
        self._nonfinite = 0              # torques caught non-finite at the simulator's door
        self._republished = 0            # lockstep: state 0 re-published before the first answer
        self._last_refusal_log = -math.inf
        self._refused_at_last_log = 0
        self._max_sigma = np.zeros(m)
        self._max_sigma_dot = np.zeros(m)
        self._tmp_m = np.zeros(m)

        # Messages, allocated once; the headers share one Time, refilled per state.
        self._stamp = Time()
        frame = v["frame_id"]
        js = self._js = JointState()
        js.header.stamp, js.header.frame_id = self._stamp, frame
        js.name = list(v["joint_names"]) + list(v["rotor_joint_names"])
        js.position, js.velocity, js.effort = (_float_array(2 * n) for _ in range(3))
        pos, vel, eff = _view(js.position), _view(js.velocity), _view(js.effort)
        self._pos_q, self._pos_qm = pos[:n], pos[n:]
        self._vel_qd, self._vel_qmd = vel[:n], vel[n:]
        self._eff_link, self._eff_rotor = eff[:n], eff[n:]
        wr = self._wrench = WrenchStamped()
        wr.header.stamp, wr.header.frame_id = self._stamp, frame
        self._force = wr.wrench.force
        cs = self._cs = ConstraintState()
        cs.header.stamp, cs.header.frame_id = self._stamp, frame
        cs.multipliers, cs.residual, cs.velocity_residual = (_float_array(m) for _ in range(3))
        cs.applied_torque = _float_array(n)
        self._cs_lam, self._cs_sigma, self._cs_sigma_dot, self._cs_tau = (
            _view(cs.multipliers), _view(cs.residual), _view(cs.velocity_residual),
            _view(cs.applied_torque))
        self._clock_msg = ClockMsg()
        self._clock_msg.clock = self._stamp

        self._js_pub = self.create_publisher(JointState, "joint_states", PUBLISHER_DEPTH)
        self._wrench_pub = self.create_publisher(WrenchStamped, "contact_wrench", PUBLISHER_DEPTH)
        self._cs_pub = self.create_publisher(ConstraintState, "constraint_state", PUBLISHER_DEPTH)
        self._clock_pub = (self.create_publisher(ClockMsg, "/clock", PUBLISHER_DEPTH)
                           if self.lockstep else None)
        self.create_subscription(Float64MultiArray, "effort_controller/commands", self._on_command,
                                 COMMAND_DEPTH)

        #: Completed (with exit code 0) when duration_s is reached.
        self.done = Future()
        self._finished = False
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._awaiting = False           # lockstep: the latest published state awaits its answer
        self._answered = False           # lockstep: some state was answered (the loop runs)
        if self.lockstep:
            self._timers = [self.create_timer(SUBSCRIBER_POLL_S, self._on_wait_subscribers, clock=steady),
                            self.create_timer(v["lockstep_timeout_s"], self._on_timeout, clock=steady)]
            self._wait_timer, self._timeout_timer = self._timers
            self._timeout_timer.cancel()
        else:
            self._timers = [self.create_timer(1.0 / v["rate_hz"], self._on_tick, clock=steady)]
        self.get_logger().info(
            f"{n}-link plant, {v['constraint.kind']} constraint, {v['timing_mode']} at {v['rate_hz']:g} Hz"
            f" ({v['substeps']} RK4 sub-steps), λ(0) = {self._measure()[0].tolist()}, "
            f"safe torque '{v['safe_torque']}'"
            + (f", stops at t = {v['duration_s']:g} s" if self._final_step is not None else ""))
        if not self.lockstep:
            self._publish_state()

    # -- parameters ----------------------------------------------------------------------
    def _declare_parameters(self) -> dict:
        """Declare every PLANT_SCHEMA parameter; return the validated values.

        The values from the parameter files / ``-p`` go through the schema's check first,
        so the node accepts exactly what the offline tools accept (an integer for a double
        too) and a bad value is reported in the schema's words.
        """
        return declare_schema_parameters(self, PLANT_SCHEMA)   # fjr_common/ros_params.py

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

    def _on_command(self, msg: Float64MultiArray) -> None:
        if self._finished:
            return
        if not self.lockstep:
            self._cmd_valid = self._accept(msg.data)   # applied at the next tick
            return
        if not self._awaiting:
            self._ignored += 1
            return
        self._answered = True
        self._advance(self._accept(msg.data))
        self._publish_state()

    # -- stepping and publishing ----------------------------------------------------------
    def _advance(self, use_command: bool) -> None:
        """One period with the command (if use_command) or the safe torque."""
        tau = self._tau_cmd if use_command else self.plant.safe_torque()
        self._safe_active = not use_command
        if not np.isfinite(tau, out=self._finite).all():  # cannot happen: commands are checked
            self._nonfinite += 1
            self.get_logger().error(f"non-finite torque {tau.tolist()} at step {self.plant.sim.steps}; "
                                    "applying the safe torque instead")
            tau = self.plant.safe_torque()
            if not np.isfinite(tau).all():
                tau = np.zeros(self.n)
            self._safe_active = True
        self._tau[:] = tau
        self.plant.sim.step(self._tau)

    def _measure(self) -> list[np.ndarray]:
        """λ, σ, A q̇, x_ee, force, energy at the current state (reused buffers)."""
        self._meas.inputs[0][:] = self.plant.sim.x
        return self._meas.eval()

    def _publish_state(self) -> None:
        sim = self.plant.sim
        lam, sigma, sigma_dot, _x_ee, force, _energy = self._measure()
        sec, nsec = divmod(round(sim.t * 1e9), 1_000_000_000)
        self._stamp.sec = sec
        self._stamp.nanosec = nsec
        self._pos_q[:] = self._q
        self._pos_qm[:] = self._qm
        self._vel_qd[:] = self._qd
        self._vel_qmd[:] = self._qmd
        np.subtract(self._qm, self._q, out=self._eff_link)
        np.multiply(self._eff_link, self._K, out=self._eff_link)
        self._eff_rotor[:] = self._tau
        f = self._force
        f.x = force.item(0)
        f.y = force.item(1)
        self._cs_lam[:] = lam
        self._cs_sigma[:] = sigma
        self._cs_sigma_dot[:] = sigma_dot
        self._cs_tau[:] = self._tau
        cs = self._cs
        cs.refused_commands = self._refused
        cs.command_timeouts = self._timeouts
        cs.safe_torque_active = self._safe_active
        np.maximum(self._max_sigma, np.abs(sigma, out=self._tmp_m), out=self._max_sigma)
        np.maximum(self._max_sigma_dot, np.abs(sigma_dot, out=self._tmp_m), out=self._max_sigma_dot)
        if self._clock_pub is not None:
            self._clock_pub.publish(self._clock_msg)
        self._js_pub.publish(self._js)
        self._wrench_pub.publish(self._wrench)
        self._cs_pub.publish(cs)
        if self._final_step is not None and sim.steps >= self._final_step:
            self._finish()
        elif self.lockstep:
            self._awaiting = True
            self._timeout_timer.reset()

    # -- timers ---------------------------------------------------------------------------
    def _on_tick(self) -> None:
        """Realtime: one period with the latest valid command, then publish."""
        if not self._finished:
            self._advance(self._cmd_valid)
            self._publish_state()

    def _on_wait_subscribers(self) -> None:
        """Lockstep: publish state 0 once joint_states has enough subscribers."""
        count = self._js_pub.get_subscription_count()
        if count >= self.values["start_after_subscribers"]:
            self._wait_timer.cancel()
            self.get_logger().info(f"joint_states has {count} subscriber(s): publishing state 0")
            self._publish_state()

    def _on_timeout(self) -> None:
        """Lockstep: no answer within lockstep_timeout_s of wall time."""
        if self._finished or not self._awaiting:
            return
        if not self._answered:
            self._republished += 1       # nobody answers yet: offer state 0 again
        else:
            self._timeouts += 1
            self._advance(False)
        self._publish_state()

    def _finish(self) -> None:
        self._finished = True
        self._awaiting = False
        for timer in self._timers:
            timer.cancel()
        self.get_logger().info("duration reached: " + self.summary())
        for pub in (self._js_pub, self._wrench_pub, self._cs_pub, self._clock_pub):
            if pub is not None:  # let reliable subscribers have the last state before we exit
                pub.wait_for_all_acked(Duration(seconds=FINAL_ACK_TIMEOUT_S))
        self.done.set_result(0)

    def summary(self) -> str:
        sim = self.plant.sim
        s = (f"{sim.steps} steps to t = {sim.t:.6g} s, {self._refused} refused, "
             f"{self._timeouts} timeouts, max |σ| = {self._max_sigma.max():.3g}, "
             f"max |Aq̇| = {self._max_sigma_dot.max():.3g}")
        if self.lockstep:
            s += f", {self._ignored} ignored, state 0 re-published {self._republished} time(s)"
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

#!/usr/bin/env python3
"""A stand-in robot driver for fjr's controller: copy it and replace the simulated arm by yours.

    source tools/env.sh
    ros2 run fjr controller --ros-args --params-file config/template.yaml &
    python examples/standin_driver.py --ros-args -p config:=config/template.yaml

What a driver does, with standard messages only (docs/interfaces.md):

* publishes ``joint_states`` (sensor_msgs/JointState): the link joints and the rotor joints
  by name, positions and velocities **link side** (a motor angle divided by the gear ratio);
* publishes ``contact_wrench`` (geometry_msgs/WrenchStamped) with the **same stamp**, here
  as a wrist force/torque sensor on the last link reports it: in its own frame
  (``header.frame_id`` = the controller's ``wrench.sensor_frame``), rotated by the link's
  absolute angle, with the weight of a tool and a constant bias;
* applies ``effort_controller/commands`` (std_msgs/Float64MultiArray): link-side rotor
  torques in rotor order (τ_motor = τ / gear ratio), and falls back to its own safe torque
  (the rotor holds the spring and brakes) when commands stop coming.

The arm here is fjr_plant's simulator (the description and the plant's values from the
same parameter file: its ``/**`` section and, if present, ``/**/plant``). Two timings:
``lockstep`` (default) advances one period per command received — repeatable on any
machine, as the plant's lockstep — and ``timer`` runs on the wall clock at ``rate_hz``,
applying the latest command (zero-order hold) as a real driver does. ``off_contact_periods``
first holds the arm still with no contact force for that many periods (what the
controller's tare, ``wrench.tare``, needs); ``steps`` > 0 ends the run after that many
periods (exit 0); ``start_after_subscribers`` (timer) waits for that many subscribers of
both topics before the first state. Every parameter is a ROS parameter of this node (``-p name:=value``).
"""

from __future__ import annotations

import math
import sys

import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from fjr_common.params import ParameterError, load_yaml_section
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant


class StandInDriver(Node):
    def __init__(self):
        super().__init__("standin_driver")
        p = {name: self.declare_parameter(name, default).value for name, default in (
            ("config", ""),                      # parameter file with the robot description
            ("timing", "lockstep"),              # 'lockstep' or 'timer'
            ("sensor_frame", "ft_sensor"),       # the wrench's frame_id ('' = base frame, no rotation)
            ("base_frame", "base"),
            ("sensor_angle", 0.0),               # rad, the sensor's x axis from the last link (CCW)
            ("tool_mass", 0.0),                  # kg between the sensor and the contact
            ("sensor_bias", [0.0, 0.0]),         # N, the sensor's offset in its own frame
            ("off_contact_periods", 0),          # periods held still, no contact force, at the start
            ("steps", 0),                        # periods to run (0 = until shut down)
            ("command_timeout_periods", 3),      # timer: periods without a command → safe torque
            ("brake_damping", 5.0),              # N·m·s/rad of the safe torque
            ("start_after_subscribers", 0),      # timer: start once joint_states and contact_wrench have this many
        )}
        if p["timing"] not in ("lockstep", "timer"):
            raise ParameterError(f"standin_driver: parameter 'timing': '{p['timing']}' is not 'lockstep' or 'timer'")
        if len(p["sensor_bias"]) != 2:
            raise ParameterError("standin_driver: parameter 'sensor_bias': needs 2 entries (x, y)")
        self.p = p
        values = load_yaml_section(p["config"], "plant") if p["config"] else {}
        self.v = v = PLANT_SCHEMA.validate({**values, "timing_mode": "lockstep"})
        self.plant = build_plant(v)
        self.sim = self.plant.sim
        self.n = self.plant.n
        self.names = list(v["joint_names"]) + list(v["rotor_joint_names"])
        self.K = np.asarray(v["joint_stiffness"], float)
        self.weight = np.array([0.0, -p["tool_mass"] * v["gravity"]])
        self.bias = np.asarray(p["sensor_bias"], float)
        self.dt_ns = round(self.sim.dt * 1e9)
        self.offset_ns = 0                       # stamps advance while the arm is held still
        self.held = p["off_contact_periods"]
        self.periods = 0
        self.tau = np.zeros(self.n)              # the latest valid command
        self.applied = np.zeros(self.n)          # the torque in force over the period that ended at the state
        self.quiet = 0                           # timer: periods since the last command
        self.js_pub = self.create_publisher(JointState, "joint_states", 10)
        self.wr_pub = self.create_publisher(WrenchStamped, "contact_wrench", 10)
        self.create_subscription(Float64MultiArray, "effort_controller/commands", self._on_command, 10)
        self.done = False
        self.started = False                     # timer: state 0 published
        self._reoffer = None
        if p["timing"] == "lockstep":            # re-offer the state until the controller answers
            self._reoffer = self.create_timer(0.5, self._publish)
        else:
            self.create_timer(self.sim.dt, self._on_tick)
        self.get_logger().info(f"{self.n}-link stand-in, {p['timing']} at {1.0 / self.sim.dt:g} Hz, wrench in "
                               f"'{p['sensor_frame'] or p['base_frame']}'")

    # -- what the sensors read ------------------------------------------------------
    def _publish(self) -> None:
        o = self.sim.outputs()
        ns = round(o.t * 1e9) + self.offset_ns
        sec, nsec = divmod(ns, 1_000_000_000)
        js = JointState()
        js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
        js.header.frame_id = self.p["base_frame"]
        js.name = self.names
        js.position = [float(x) for x in (*o.q, *o.qm)]
        js.velocity = [float(x) for x in (*o.qd, *o.qmd)]
        js.effort = [float(x) for x in (*(self.K * (o.qm - o.q)), *self.applied)]
        force = np.zeros(2) if self.held else np.asarray(o.force[:2], float)   # surface on the end effector
        wr = WrenchStamped()
        wr.header.stamp.sec, wr.header.stamp.nanosec = sec, nsec
        if self.p["sensor_frame"]:
            # a sensor on the last link: its axes at φ = Σq + sensor_angle from the base frame's;
            # it feels the contact force and the tool's weight, rotated into its frame, plus its bias
            phi = float(np.sum(o.q)) + self.p["sensor_angle"]
            c, s = math.cos(phi), math.sin(phi)
            f = force + self.weight
            force = np.array([c * f[0] + s * f[1], -s * f[0] + c * f[1]]) + self.bias
            wr.header.frame_id = self.p["sensor_frame"]
        else:
            force = force + self.weight + self.bias
            wr.header.frame_id = self.p["base_frame"]
        wr.wrench.force.x, wr.wrench.force.y = float(force[0]), float(force[1])
        self.wr_pub.publish(wr)                  # the wrench first: the controller finds it with the state
        self.js_pub.publish(js)

    # -- the arm moves ----------------------------------------------------------------
    def _advance(self, tau: np.ndarray) -> None:
        if self.held:                            # held still (the brakes on), off contact
            self.held -= 1
            self.offset_ns += self.dt_ns
        else:
            self.sim.step(tau)
        self.applied = np.array(tau, float)
        self.periods += 1
        if self.p["steps"] and self.periods >= self.p["steps"]:
            self.done = True
            return
        self._publish()

    def _safe_torque(self) -> np.ndarray:
        o = self.sim.outputs()
        return self.K * (o.qm - o.q) - self.p["brake_damping"] * o.qmd

    def _on_command(self, msg: Float64MultiArray) -> None:
        tau = np.asarray(msg.data, float)
        if tau.shape != (self.n,) or not np.isfinite(tau).all():
            self.get_logger().warning(f"command refused: {list(msg.data)} (needs {self.n} finite torques)")
            return
        self.tau, self.quiet = tau, 0
        if self.p["timing"] == "lockstep" and not self.done:
            if self._reoffer is not None:
                self.destroy_timer(self._reoffer)
                self._reoffer = None
            self._advance(tau)

    def _on_tick(self) -> None:
        want = self.p["start_after_subscribers"]
        if not self.started and (self.js_pub.get_subscription_count() < want
                                                      or self.wr_pub.get_subscription_count() < want):
            return                               # not started: nobody listens yet
        if not self.started:                     # the first tick publishes state 0, the next ones advance
            self.started = True
            self._publish()
            return
        self.quiet += 1
        tau = self.tau if self.quiet <= self.p["command_timeout_periods"] else self._safe_torque()
        if not self.done:
            self._advance(tau)


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=sys.argv if args is None else args)
    try:
        node = StandInDriver()
    except (ParameterError, OSError) as e:
        print(f"standin_driver: {e}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    if node.p["timing"] == "lockstep":
        node._publish()                          # state 0; the next ones answer commands
    try:
        while rclpy.ok() and not node.done:
            rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    o = node.sim.outputs()
    node.get_logger().info(f"{node.periods} periods, t = {o.t:.3f} s, q = {np.round(o.q, 4).tolist()}, "
                           f"λ = {np.round(o.lam, 3).tolist()} N")
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

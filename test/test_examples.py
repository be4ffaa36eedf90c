"""What a driver author copies: config/template.yaml (loads through the schemas, gives the robot
description once in its /** section, last, and every wrench and rate parameter) and
examples/standin_driver.py (a real process playing a robot whose wrist sensor reports in its
own frame, with a bias and a tool; against a real controller given the template: the tare
takes the bias out and the loop converges)."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from fjr_common.params import load_yaml_section
from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_plant.description import ROBOT_DESCRIPTION_NAMES
from fjr_plant.plant_config import PLANT_SCHEMA

from conftest import CONFIG

ROOT = Path(__file__).resolve().parents[1]
TEMPLATE = CONFIG / "template.yaml"
DRIVER = ROOT / "examples" / "standin_driver.py"


def test_the_template_loads_and_names_what_a_driver_author_sets():
    doc = yaml.safe_load(TEMPLATE.read_text())
    assert list(doc) == ["/**/controller", "/**"]          # the shared section last
    cv = CONTROLLER_SCHEMA.validate(load_yaml_section(TEMPLATE, "controller"))
    pv = PLANT_SCHEMA.validate(load_yaml_section(TEMPLATE, "plant"))   # the description fits the plant too
    assert {n: cv[n] for n in ROBOT_DESCRIPTION_NAMES} == {n: pv[n] for n in ROBOT_DESCRIPTION_NAMES}
    own = load_yaml_section(TEMPLATE, "controller")
    shared = set(load_yaml_section(TEMPLATE, "recorder"))
    assert shared <= ROBOT_DESCRIPTION_NAMES       # the /** section: the description only, and all of it but
    assert ROBOT_DESCRIPTION_NAMES - shared <= {n for n in ROBOT_DESCRIPTION_NAMES    # the other shapes' values
                                                 if n.startswith(("constraint.center", "constraint.radius",
                                                                  "constraint.side"))}
    wanted = {"rate_hz", "link_mass_estimates", "joint_stiffness", "rotor_inertia", "torque_limit",
              "torque_rate_limit", "max_constraint_residual", "max_abs_force", "use_sim_time"} | {
        p.name for p in CONTROLLER_SCHEMA.params if p.name.startswith("wrench.")}
    assert wanted - {"use_sim_time"} <= set(own) and "use_sim_time: false" in TEMPLATE.read_text()
    assert cv["wrench.sensor_frame"] == "ft_sensor" and cv["wrench.tare"] is False


rclpy = pytest.importorskip("rclpy")
from fjr.msg import ControllerState

from test_controller_node import START_TIMEOUT

TARE = 50
STEPS = 2500                   # periods of the driver (1 kHz): 50 held for the tare, then 2.45 s of the law


def _driver(ros_env, tmp_path, *params) -> tuple[subprocess.Popen, Path]:
    log = tmp_path / "standin_driver.log"
    args = [sys.executable, str(DRIVER), "--ros-args", "-p", f"config:={TEMPLATE}"]
    for p in params:
        args += ["-p", p]
    with open(log, "wb") as out:
        proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, env=ros_env, stdin=subprocess.DEVNULL,
                                start_new_session=True)
    return proc, log


def test_the_example_driver_closes_the_loop_with_the_template(launch_node, probe, ros_env, tmp_path):
    st = probe.subscribe(ControllerState, "controller/state", depth=5000)
    ctrl = launch_node("controller", "--ros-args", "--params-file", str(TEMPLATE), "-p", "wrench.tare:=true",
                       "-p", f"wrench.tare_samples:={TARE}", "-p", "wrench.sensor_angle:=0.4",
                       "-p", "wrench.tool_mass:=0.3", "-p", "observe_every_n:=1", name="controller")
    assert probe.spin_until(lambda: probe.node.count_publishers("/controller/state") >= 1, START_TIMEOUT), \
        ctrl.log_tail()
    drv, log = _driver(ros_env, tmp_path, "sensor_angle:=0.4", "tool_mass:=0.3", "sensor_bias:=[0.7, -1.1]",
                       f"off_contact_periods:={TARE}", f"steps:={STEPS}")
    try:
        assert probe.spin_until(lambda: drv.poll() is not None, 150.0), log.read_text()[-3000:] + ctrl.log_tail()
        assert drv.returncode == 0, log.read_text()[-3000:]
    finally:
        if drv.poll() is None:
            drv.send_signal(signal.SIGINT)
            drv.wait(10)
    assert probe.spin_until(lambda: len([m for m in st.msgs if m.status in (0, 3)]) >= STEPS - TARE - 1, 10.0)
    answered = [m for m in st.msgs if m.status in (ControllerState.STATUS_OK, ControllerState.STATUS_SATURATED)]
    assert ctrl.stop(signal.SIGINT) == 0, ctrl.log_tail()
    assert "tare done: force bias" in ctrl.stderr, ctrl.log_tail()
    assert answered[-1].refused_states == TARE, answered[-1].refused_states
    t0 = answered[0].state_stamp.sec + answered[0].state_stamp.nanosec * 1e-9
    t = np.array([m.state_stamp.sec + m.state_stamp.nanosec * 1e-9 for m in answered]) - t0
    e_p = np.abs(np.array([m.e_p[0] for m in answered]))
    lam_err = np.abs(np.array([m.lambda_tilde[0] for m in answered]))
    late = t >= t[-1] - 0.5
    err_0 = abs(math.pi / 4 - 0.5)              # the shoulder's start against its reference
    print(f"\nexample driver (sensor frame at Σq + 0.4, bias [0.7, -1.1] N tared over {TARE}, tool 0.3 kg) + "
          f"template: {len(answered)} answers; last 0.5 s max|e_p| {e_p[late].max():.3g} rad, "
          f"max|λ̃| {lam_err[late].max():.3g} N (start error {err_0:.3f} rad)")
    assert e_p[late].max() < 0.05 * err_0 and lam_err[late].max() < 0.5
    assert "periods, t =" in log.read_text()


def test_the_example_driver_on_its_timer_without_a_controller_brakes_and_reports_in_its_frame(probe, ros_env,
                                                                                               tmp_path):
    """timing:=timer, nobody answering: states on the driver's clock, every stamp k·dt, its safe torque
    after command_timeout_periods; each wrench has its state's stamp, the sensor's frame, and is
    Rᵀ(φ)(F + W) + bias of that state (φ = Σq + sensor_angle) — the controller's convention inverted."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    from fjr_plant.plant_config import build_plant

    js = probe.subscribe(JointState, "joint_states", depth=1000)
    wr = probe.subscribe(WrenchStamped, "contact_wrench", depth=1000)
    steps = 200
    drv, log = _driver(ros_env, tmp_path, "timing:=timer", "sensor_angle:=-0.3", "tool_mass:=0.5",
                       "sensor_bias:=[0.25, 0.5]", f"steps:={steps}", "off_contact_periods:=0",
                       "start_after_subscribers:=1")
    try:
        assert probe.spin_until(lambda: drv.poll() is not None, 120.0), log.read_text()[-3000:]
        assert drv.returncode == 0, log.read_text()[-3000:]
    finally:
        if drv.poll() is None:
            drv.send_signal(signal.SIGINT)
            drv.wait(10)
    assert probe.spin_until(lambda: len(js) > 0 and len(wr) >= len(js), 5.0)
    stamp = lambda m: m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
    states = {stamp(m): m for m in js.msgs}
    assert all(k % 1_000_000 == 0 for k in states) and len(states) == len(js.msgs)
    pv = PLANT_SCHEMA.validate(load_yaml_section(TEMPLATE, "plant"))
    plant, g = build_plant(pv), pv["gravity"]
    checked = 0
    for w in wr.msgs:
        s = states.get(stamp(w))
        if s is None:
            continue
        assert w.header.frame_id == "ft_sensor"
        q = np.array(s.position[:2])
        # the contact force of that state: the plant model's, from the published state
        x = np.concatenate([q, s.velocity[:2], s.position[2:], s.velocity[2:]])
        plant.sim.x[:] = x
        F = plant.sim.outputs().force[:2] + np.array([0.0, -0.5 * g])
        phi = q.sum() - 0.3
        c, si = math.cos(phi), math.sin(phi)
        want = np.array([c * F[0] + si * F[1], -si * F[0] + c * F[1]]) + [0.25, 0.5]
        np.testing.assert_allclose([w.wrench.force.x, w.wrench.force.y], want, rtol=0, atol=1e-9)
        checked += 1
    assert checked >= 0.9 * len(states) and len(states) >= 10, (checked, len(states))
    # no command ever: after command_timeout_periods (3) the rotors brake, τ = K (q_m − q) − b q̇_m of the
    # state the period started from (effort of a rotor joint: the torque over the period ending at the state)
    ks = sorted(states)
    K, b = np.asarray(pv["joint_stiffness"]), 5.0
    braked = 0
    for k0, k1 in zip(ks, ks[1:]):
        if k1 - k0 != 1_000_000 or k1 < 5_000_000:
            continue
        s0, s1 = states[k0], states[k1]
        brake = K * (np.array(s0.position[2:]) - np.array(s0.position[:2])) - b * np.array(s0.velocity[2:])
        np.testing.assert_allclose(s1.effort[2:], brake, rtol=0, atol=1e-12)
        braked += 1
    assert braked >= 10

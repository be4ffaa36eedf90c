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

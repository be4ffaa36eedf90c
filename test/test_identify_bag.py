"""fjr-identify on a recorder's bag: the ROS loop (plant, controller, recorder as real processes,
``python -m fjr_control.demo``, lockstep) runs config/excitation.yaml, and ``ros2 run fjr
fjr-identify`` (the installed executable) reads the bag with the parameter file.

The ROS-free checks of the method are in test/test_identify.py; this one checks the bag path and
the installed entry point.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIG

pytest.importorskip("rclpy")
pytest.importorskip("mcap_ros2")

EXCITATION = CONFIG / "excitation.yaml"


def test_identifies_the_plant_from_a_recorded_bag(ros_env, tmp_path):
    from fjr_control.demo import executable
    from fjr_control.sim import load_config

    out = tmp_path / "demo"
    p = subprocess.run([sys.executable, "-m", "fjr_control.demo", "--config", str(EXCITATION), "--out", str(out),
                        "--mode", "lockstep", "--duration", "3"], env=ros_env, capture_output=True, text=True,
                       timeout=600)
    # the demo's own verdict (exit 1) also counts a lockstep answer that came too late on a loaded
    # host; the plant then applied its safe torque for that period, which the bag records
    bag = out / "excitation_lockstep.mcap"
    assert p.returncode in (0, 1) and bag.exists(), p.stdout + p.stderr
    r = subprocess.run([str(executable("fjr-identify")), str(bag), "--config", str(EXCITATION),
                        "--json", str(tmp_path / "id.json"), "--out", str(tmp_path / "id.yaml")],
                       env=ros_env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    print("\n" + r.stdout)
    js = json.loads((tmp_path / "id.json").read_text())
    pv, _ = load_config(EXCITATION)
    np.testing.assert_allclose(js["link_mass_estimates"], pv["link_masses"], rtol=0.02)
    np.testing.assert_allclose(js["joint_stiffness"], pv["joint_stiffness"], rtol=0.05)
    np.testing.assert_allclose(js["rotor_inertia"], pv["rotor_inertia"], rtol=0.05)
    assert js["torque_delay_periods"] == 0                 # a lockstep plant applies τ_k over period k
    # the bag needs the parameter file: without it, a clear error
    r = subprocess.run([str(executable("fjr-identify")), str(bag)], env=ros_env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2 and "pass --config" in r.stderr

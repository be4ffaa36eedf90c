"""Build checks: generated messages, install layout, and type support over DDS.

Run inside tools/env.sh (``make test`` does): the messages come from the colcon install
(install/fjr), not from the source tree.
"""

from __future__ import annotations

import array
import math
import os
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXECUTABLES = ("plant", "controller", "recorder")

# rosidl's parser (imported by rclpy.serialization) uses lark, which imports sre_parse.
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")


def _prefix() -> Path:
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix("fjr"))


# --------------------------------------------------------------------------- messages


def test_messages_import_from_install():
    import fjr
    from fjr.msg import ConstraintState, ControllerState  # noqa: F401

    # The generated `fjr` package must be the installed one: a Python package named
    # `fjr` in the repo would shadow it (ros2/rosidl_python#141).
    assert Path(fjr.__file__).resolve().is_relative_to(_prefix().resolve())
    assert not (REPO / "fjr" / "__init__.py").exists()


def test_constraint_state_fields():
    from fjr.msg import ConstraintState

    assert ConstraintState.get_fields_and_field_types() == {
        "header": "std_msgs/Header",
        "sequence": "uint64",
        "multipliers": "sequence<double>",
        "residual": "sequence<double>",
        "velocity_residual": "sequence<double>",
        "applied_torque": "sequence<double>",
        "refused_commands": "uint64",
        "command_timeouts": "uint64",
        "late_ticks": "uint64",
        "skipped_states": "uint64",
        "safe_torque_active": "boolean",
    }


def test_controller_state_fields_and_constants():
    from fjr.msg import ControllerState

    fields = ControllerState.get_fields_and_field_types()
    arrays = ("q2d", "q2d_dot", "e_p", "e_p_dot", "lambda_d", "lambda_measured", "lambda_tilde",
              "e_lambda", "s", "z1_tilde", "z2_tilde", "tau_raw", "tau")
    for name in arrays:
        assert fields[name] == "sequence<double>", name
    for name in ("rho", "v3", "compute_time_s"):
        assert fields[name] == "double", name
    for name in ("sequence", "commands_published", "answered_states", "refused_states", "stale_events",
                 "deadline_misses"):
        assert fields[name] == "uint64", name
    assert fields["header"] == "std_msgs/Header"
    assert fields["state_stamp"] == "builtin_interfaces/Time"
    assert fields["status"] == "uint8"

    assert (ControllerState.STATUS_OK, ControllerState.STATUS_WAITING,
            ControllerState.STATUS_REFUSED, ControllerState.STATUS_STALE,
            ControllerState.STATUS_SATURATED) == (0, 1, 2, 3, 4)


def _filled_constraint_state():
    from fjr.msg import ConstraintState

    msg = ConstraintState()
    msg.header.stamp.sec = 12
    msg.header.stamp.nanosec = 345_678_901
    msg.header.frame_id = "world"
    msg.multipliers = [1.5, -2.25]
    msg.residual = [0.0, 1e-12]
    msg.velocity_residual = [-3.0e-6]
    msg.applied_torque = [0.1, 0.2, 0.3]
    msg.refused_commands = 2**64 - 1
    msg.command_timeouts = 7
    msg.safe_torque_active = True
    return msg


def test_constraint_state_serialization_round_trip():
    from rclpy.serialization import deserialize_message, serialize_message

    from fjr.msg import ConstraintState

    msg = _filled_constraint_state()
    back = deserialize_message(serialize_message(msg), ConstraintState)
    assert back == msg
    assert isinstance(back.multipliers, array.array) and back.multipliers.typecode == "d"
    assert list(back.multipliers) == [1.5, -2.25]
    assert list(back.residual) == [0.0, 1e-12]
    assert list(back.applied_torque) == [0.1, 0.2, 0.3]
    assert back.refused_commands == 2**64 - 1  # full uint64 range survives
    assert back.command_timeouts == 7
    assert back.safe_torque_active is True
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (12, 345_678_901)
    assert back.header.frame_id == "world"


def test_controller_state_serialization_round_trip():
    from rclpy.serialization import deserialize_message, serialize_message

    from fjr.msg import ControllerState

    msg = ControllerState()
    msg.status = ControllerState.STATUS_SATURATED
    msg.state_stamp.sec = 3
    msg.state_stamp.nanosec = 4
    msg.q2d = [0.5, -0.5]
    msg.e_p = [1e-3, -1e-3]
    msg.s = [math.pi, math.e, -1.0]
    msg.tau_raw = [100.0, -100.0]
    msg.tau = [10.0, -10.0]
    msg.rho = 2.5
    msg.v3 = 0.125
    msg.compute_time_s = 1.5e-4
    msg.refused_states = 1
    msg.stale_events = 2**63
    msg.deadline_misses = 3
    back = deserialize_message(serialize_message(msg), ControllerState)
    assert back == msg
    assert back.status == 4
    assert list(back.s) == [math.pi, math.e, -1.0]
    assert list(back.tau) == [10.0, -10.0]
    assert back.stale_events == 2**63
    assert (back.state_stamp.sec, back.state_stamp.nanosec) == (3, 4)


def test_uint64_counters_reject_out_of_range():
    from fjr.msg import ConstraintState

    # Field checks are opt-in in this rosidl (ROS_PYTHON_CHECK_FIELDS=1 or check_fields).
    msg = ConstraintState(check_fields=True)
    msg.refused_commands = 2**64 - 1
    for bad in (-1, 2**64, 1.0):
        with pytest.raises(AssertionError):
            msg.refused_commands = bad
    with pytest.raises(AssertionError):
        msg.multipliers = ["not a float"]


# ---------------------------------------------------------------------- install layout


@pytest.mark.parametrize("exe", EXECUTABLES)
def test_executable_installed_for_ros2_run(exe):
    # `ros2 run fjr <exe>` runs <prefix of fjr>/lib/fjr/<exe>.
    path = _prefix() / "lib" / "fjr" / exe
    assert path.is_file(), path
    assert os.access(path, os.X_OK), f"{path} is not executable"
    assert path.read_text().startswith("#!/usr/bin/env python3\n")


def test_config_installed():
    assert (_prefix() / "share" / "fjr" / "config").is_dir()


def test_package_registered_in_ament_index():
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory("fjr"))
    assert (share / "package.xml").is_file()
    assert (share / "msg" / "ConstraintState.msg").is_file()
    assert (share / "msg" / "ControllerState.msg").is_file()


# ------------------------------------------------------------------------ DDS transport


def _domain_id() -> int:
    # tools/env.sh sets one per shell; fall back to one of our own, never the default 0.
    value = os.environ.get("ROS_DOMAIN_ID", "")
    return int(value) if value.strip() else os.getpid() % 100 + 1


@pytest.mark.timeout(60)
def test_constraint_state_over_dds():
    """Publish a ConstraintState and receive it in the same process: proves the
    generated C type support and the Fast DDS type support load and work."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from fjr.msg import ConstraintState

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=_domain_id())
    executor = SingleThreadedExecutor(context=context)
    node = rclpy.create_node(f"fjr_test_build_{os.getpid()}", context=context)
    try:
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        topic = f"fjr_test_build_constraint_{os.getpid()}"
        received: list[ConstraintState] = []
        node.create_subscription(ConstraintState, topic, received.append, qos)
        pub = node.create_publisher(ConstraintState, topic, qos)
        executor.add_node(node)

        sent = _filled_constraint_state()
        deadline = time.monotonic() + 10.0
        next_publish = 0.0
        while not received and time.monotonic() < deadline:
            now = time.monotonic()
            if now >= next_publish:  # repeat until discovery has matched the endpoints
                pub.publish(sent)
                next_publish = now + 0.1
            executor.spin_once(timeout_sec=0.05)

        assert received, "no ConstraintState received within 10 s"
        got = received[0]
        assert got == sent
        assert list(got.multipliers) == [1.5, -2.25]
        assert got.refused_commands == 2**64 - 1
        assert got.safe_torque_active is True
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        context.try_shutdown()


def test_pip_install_gives_the_ros_free_core(tmp_path):
    """`pip install .` (setup.py) installs fjr_common, fjr_plant and fjr_control without their ROS
    modules, and the core imports and runs there with no ROS on the path."""
    import subprocess
    import sys

    import shutil

    repo = Path(__file__).resolve().parents[1]
    src, target = tmp_path / "src", tmp_path / "site"
    src.mkdir()
    shutil.copy(repo / "setup.py", src)               # a copy: pip builds in the source tree
    for pkg in ("fjr_common", "fjr_plant", "fjr_control"):
        shutil.copytree(repo / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--disable-pip-version-check", "--target", str(target), str(src)],
                   check=True, capture_output=True, text=True, cwd=tmp_path)
    sys.path.insert(0, str(repo))
    try:
        from setup import ROS_MODULES  # noqa: E402  (the list setup.py excludes)
    finally:
        sys.path.pop(0)
    installed = {str(p.relative_to(target).with_suffix("")).replace("/", ".")
                 for p in target.glob("fjr_*/*.py")}
    source = {str(p.relative_to(repo).with_suffix("")).replace("/", ".")
              for pkg in ("fjr_common", "fjr_plant", "fjr_control") for p in (repo / pkg).glob("*.py")}
    assert installed == source - ROS_MODULES, (installed ^ (source - ROS_MODULES))
    # the core with no ROS on the path: no rclpy, no install/ (only the venv's numpy, casadi, ...)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH")}
    env["PYTHONPATH"] = str(target)
    code = ("import sys, fjr_common.params, fjr_common.cdr, fjr_plant.simulator, fjr_control.controller, "
            "fjr_control.sim, fjr_control.report; assert 'rclpy' not in sys.modules, 'rclpy imported'; "
            "assert all(m.__file__.startswith(sys.argv[1]) for m in (fjr_plant.simulator, fjr_control.sim))")
    p = subprocess.run([sys.executable, "-c", code, str(target)], env=env, capture_output=True, text=True,
                       cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    p = subprocess.run([sys.executable, str(target / "bin" / "fjr-sim"), "--help"], env=env, capture_output=True,
                       text=True, cwd=tmp_path)
    assert p.returncode == 0 and "usage: fjr-sim" in p.stdout, p.stdout + p.stderr
    p = subprocess.run([sys.executable, str(target / "bin" / "fjr-report"), "--help"], env=env, capture_output=True,
                       text=True, cwd=tmp_path)
    assert p.returncode == 0 and "usage: fjr-report" in p.stdout, p.stdout + p.stderr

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
EXECUTABLES = ("plant", "controller", "recorder", "param", "lifecycle")

# rosidl's parser (imported by rclpy.serialization) uses lark, which imports sre_parse.
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")


def _prefix() -> Path:
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix("fjr"))


# --------------------------------------------------------------------------- messages


def test_messages_import_from_install():
    import fjr
    from fjr.msg import ConstraintState, ControllerState  # noqa: F401 - that they import is the test

    # The generated `fjr` package must be the installed one: a Python package named
    # `fjr` in the repo would shadow it (ros2/rosidl_python#141).
    assert Path(fjr.__file__).resolve().is_relative_to(_prefix().resolve())
    assert not (REPO / "fjr" / "__init__.py").exists()


def test_constraint_state_fields():
    from fjr.msg import ConstraintState

    assert ConstraintState.get_fields_and_field_types() == {
        "header": "std_msgs/Header",
        "sequence": "uint64",
        "states_published": "uint64",
        "multipliers": "sequence<double>",
        "residual": "sequence<double>",
        "velocity_residual": "sequence<double>",
        "applied_torque": "sequence<double>",
        "refused_commands": "uint64",
        "command_timeouts": "uint64",
        "late_ticks": "uint64",
        "skipped_states": "uint64",
        "safe_torque_active": "boolean",
        "in_contact": "boolean",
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
                 "deadline_misses", "restarts"):
        assert fields[name] == "uint64", name
    assert fields["header"] == "std_msgs/Header"
    assert fields["state_stamp"] == "builtin_interfaces/Time"
    assert fields["status"] == "uint8"

    assert (ControllerState.STATUS_OK, ControllerState.STATUS_WAITING,
            ControllerState.STATUS_REFUSED, ControllerState.STATUS_STALE,
            ControllerState.STATUS_SATURATED, ControllerState.STATUS_STOPPED) == (0, 1, 2, 3, 4, 5)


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


def test_one_version_in_package_xml_and_setup_py():
    """package.xml (colcon, ament index) and setup.py (pip) state the same version."""
    import subprocess
    import sys
    import xml.etree.ElementTree as ET

    xml_version = ET.parse(REPO / "package.xml").getroot().findtext("version")
    p = subprocess.run([sys.executable, "setup.py", "--version"], cwd=REPO, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert xml_version and p.stdout.strip().splitlines()[-1] == xml_version, (xml_version, p.stdout)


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


def _pip_install_core(repo: Path, tmp_path: Path) -> Path:
    """`pip install .` of a copy of the ROS-free core into ``tmp_path/site``; that folder."""
    import shutil
    import subprocess
    import sys

    src, target = tmp_path / "src", tmp_path / "site"
    src.mkdir()
    shutil.copy(repo / "setup.py", src)               # a copy: pip builds in the source tree
    for pkg in ("fjr_common", "fjr_plant", "fjr_control"):
        shutil.copytree(repo / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--disable-pip-version-check", "--target", str(target), str(src)],
                   check=True, capture_output=True, text=True, cwd=tmp_path)
    return target


def _python_with(dist_requirements: list[str], folder: Path) -> Path:
    """A fresh venv (no system site-packages, no pip) in ``folder`` holding exactly the distributions
    that ``dist_requirements`` (Requires-Dist lines) pull in, linked from this venv; its python.

    What `pip install .` (or `.[viz]`) would bring, without downloading anything: a module that
    only this venv has (matplotlib, rerun, rclpy, ...) is really missing there.
    """
    import subprocess
    import sys
    import sysconfig
    from importlib import metadata

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True)
    site = Path(subprocess.run([str(folder / "bin" / "python"), "-c", "import sysconfig; "
                                "print(sysconfig.get_paths()['purelib'])"], check=True, capture_output=True,
                               text=True).stdout.strip())
    here = Path(sysconfig.get_paths()["purelib"])
    todo = [(Requirement(r), ()) for r in dist_requirements]
    done: set[str] = set()
    while todo:
        req, extras = todo.pop()
        if req.marker is not None and not any(req.marker.evaluate({"extra": e}) for e in (extras or ("",))):
            continue
        name = canonicalize_name(req.name)
        if name in done:
            continue
        done.add(name)
        dist = metadata.distribution(req.name)
        tops = {Path(f).parts[0] for f in dist.files or () if not str(f).startswith("..")}
        for top in tops:
            if (here / top).exists() and not (site / top).exists():
                (site / top).symlink_to(here / top)
        todo += [(Requirement(r), tuple(req.extras)) for r in dist.requires or ()]
    return folder / "bin" / "python"


def test_pip_install_gives_the_ros_free_core(tmp_path):
    """`pip install .` (setup.py) installs fjr_common, fjr_plant and fjr_control without their ROS
    modules, and the core imports and runs there with no ROS on the path."""
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[1]
    target = _pip_install_core(repo, tmp_path)
    sys.path.insert(0, str(repo))
    try:
        from setup import ROS_MODULES  # the list setup.py excludes
    finally:
        sys.path.pop(0)
    installed = {str(p.relative_to(target).with_suffix("")).replace("/", ".")
                 for p in target.glob("fjr_*/*.py")}
    source = {str(p.relative_to(repo).with_suffix("")).replace("/", ".")
              for pkg in ("fjr_common", "fjr_plant", "fjr_control") for p in (repo / pkg).glob("*.py")}
    assert installed == source - ROS_MODULES, (installed ^ (source - ROS_MODULES))
    # the core in a python that has only what `pip install .` brings: no rclpy, no install/,
    # no matplotlib or rerun (install_requires, resolved in this venv and linked)
    bare = _python_with(_requires(target), tmp_path / "bare")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH")}
    env["PYTHONPATH"] = str(target)
    code = ("import sys, fjr_common.params, fjr_common.cdr, fjr_plant.simulator, fjr_control.controller, "
            "fjr_control.sim, fjr_control.figures, fjr_control.report; "
            "assert 'rclpy' not in sys.modules, 'rclpy imported'; "
            "assert all(m.__file__.startswith(sys.argv[1]) for m in (fjr_plant.simulator, fjr_control.sim)); "
            "import importlib.util as u; assert not any(u.find_spec(m) for m in ('rclpy', 'matplotlib', 'rerun'))")
    p = subprocess.run([str(bare), "-c", code, str(target)], env=env, capture_output=True, text=True,
                       cwd=tmp_path)
    assert p.returncode == 0, p.stderr

    # every console script of the installed metadata (not a hand-kept list) runs there: its help,
    # or the one line that names the extra to install (exit 2) — never a traceback
    scripts = _console_scripts(target)
    assert {"fjr-sim", "fjr-figures"} <= set(scripts), scripts
    for name in scripts:
        p = subprocess.run([str(bare), str(target / "bin" / name), "--help"], env=env, capture_output=True,
                           text=True, cwd=tmp_path)
        assert (p.returncode == 0 and f"usage: {name}" in p.stdout) or _names_the_extra(p), (name, p)

    # and for real: a short simulation works; --rrd and the figures say which extra, before any work
    sim = [str(bare), str(target / "bin" / "fjr-sim"), str(repo / "config" / "paper.yaml"), "--mode", "sampled",
           "--duration", "0.05"]
    p = subprocess.run([*sim, "--out", str(tmp_path / "run")], env=env, capture_output=True, text=True,
                       cwd=tmp_path)
    assert p.returncode == 0 and (tmp_path / "run" / "paper_sampled.npz").is_file(), p.stdout + p.stderr
    p = subprocess.run([*sim, "--rrd", "--out", str(tmp_path / "rrd")], env=env, capture_output=True,
                       text=True, cwd=tmp_path)
    assert _names_the_extra(p) and "rerun-sdk" in p.stderr and "--rrd" in p.stderr, p
    assert not (tmp_path / "rrd" / "paper_sampled.npz").exists()      # refused before the run
    p = subprocess.run([str(bare), str(target / "bin" / "fjr-figures"), str(tmp_path / "run" / "paper_sampled.npz")],
                       env=env, capture_output=True, text=True, cwd=tmp_path)
    assert _names_the_extra(p) and "matplotlib" in p.stderr, p


def test_pip_install_viz_extra_runs_the_rrd_and_figures(tmp_path):
    """`pip install '.[viz]'`: the extra brings what fjr-sim --rrd and fjr-figures import."""
    import subprocess

    repo = Path(__file__).resolve().parents[1]
    target = _pip_install_core(repo, tmp_path)
    viz = _python_with(_requires(target, extra="viz"), tmp_path / "viz")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH")}
    env["PYTHONPATH"] = str(target)
    out = tmp_path / "run"
    p = subprocess.run([str(viz), str(target / "bin" / "fjr-sim"), str(repo / "config" / "paper.yaml"),
                        "--mode", "sampled", "--duration", "0.05", "--rrd", "--out", str(out)],
                       env=env, capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    assert (out / "paper_sampled.rrd").stat().st_size > 0
    p = subprocess.run([str(viz), str(target / "bin" / "fjr-figures"), str(out / "paper_sampled.npz"),
                        "-o", str(out / "fig")], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    from fjr_control.figures import FIGURES

    assert sorted(Path(x).name for x in p.stdout.split()) == sorted(FIGURES)
    assert all((out / "fig" / f).stat().st_size > 0 for f in FIGURES)


def _requires(target: Path, extra: str | None = None) -> list[str]:
    """Requires-Dist of the installed fjr distribution (with ``extra``'s, markers evaluated for it)."""
    from importlib import metadata

    from packaging.requirements import Requirement

    (dist,) = [d for d in metadata.distributions(path=[str(target)]) if d.metadata["Name"] == "fjr"]
    out = []
    for r in dist.requires or ():
        req = Requirement(r)
        if req.marker is None or (extra is not None and req.marker.evaluate({"extra": extra})):
            req.marker = None
            out.append(str(req))
    return out


def _console_scripts(target: Path) -> list[str]:
    from importlib import metadata

    (dist,) = [d for d in metadata.distributions(path=[str(target)]) if d.metadata["Name"] == "fjr"]
    return sorted(ep.name for ep in dist.entry_points if ep.group == "console_scripts")


def _names_the_extra(p) -> bool:
    """Exit 2 with one line on stderr that says which extra to install, and no traceback."""
    lines = p.stderr.strip().splitlines()
    return p.returncode == 2 and len(lines) == 1 and "pip install '.[viz]'" in lines[0] and "Traceback" not in p.stderr

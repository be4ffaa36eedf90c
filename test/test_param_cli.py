"""fjr-param and fjr-lifecycle (the ``ros2 param`` / ``ros2 lifecycle`` stand-ins) on a running loop.

A managed lockstep plant and controller (``config/tuned.yaml``) are configured and
activated through ``fjr-lifecycle``; then, through the installed executables (as
``ros2 run fjr param|lifecycle`` runs them) and once through ``python -m``: a parameter
read, a valid ``psi`` set and read back, a wrong length, a negative value, an integer
list for a double array and the read-only ``kind`` refused with the node's reason and a
non-zero exit, the controller deactivated and activated again (its ``controller/state``
goes STALE and silent, then answers again), and ``dump`` written to a file that rclpy's
parameter-file parser reads and that a restarted controller starts from (``psi`` as set).
A node that is not there is a clear error naming it and the domain. Every wait is for an
event (a state, a message, a process exit); the tools' own ``--timeout`` only bounds it.
"""

from __future__ import annotations

import subprocess
import sys
import time

from conftest import CONFIG, executable
from fjr.msg import ControllerState

TUNED = CONFIG / "tuned.yaml"
T = 30.0                     # bound of every wait (the tools' --timeout, the loop's progress)


def tool(env, exe, *args, module: bool = False) -> subprocess.CompletedProcess:
    """Run ``lib/fjr/<exe>`` (or ``python -m fjr_common.<exe>_cli``) with ``args`` on the test's domain."""
    cmd = [sys.executable, "-m", f"fjr_common.{exe}_cli"] if module else [str(executable(exe))]
    return subprocess.run([*cmd, *map(str, args)], env=env, capture_output=True, text=True, timeout=3 * T)


def ok(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 0, (res.args, res.returncode, res.stdout, res.stderr)
    return res.stdout


def refused(res: subprocess.CompletedProcess, *words: str) -> str:
    """The tool exited 1 with one line on stderr that contains every one of ``words``."""
    assert res.returncode == 1, (res.args, res.returncode, res.stdout, res.stderr)
    for w in words:
        assert w in res.stderr, (w, res.stderr)
    assert "Traceback" not in res.stderr, res.stderr
    return res.stderr


def stamp(m):
    return m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec


def test_param_and_lifecycle_tools_on_a_running_loop(launch_node, probe, ros_env, tmp_path):
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import parameter_dict_from_yaml_file

    st = probe.subscribe(ControllerState, "controller/state", depth=100)
    ctrl = launch_node("controller", "--ros-args", "--params-file", str(TUNED), "-p", "managed:=true",
                       name="controller")
    plant = launch_node("plant", "--ros-args", "--params-file", str(TUNED), "-p", "managed:=true",
                        "-p", "lockstep_timeout_s:=0.1", name="plant")
    def lc(*a):
        return tool(ros_env, "lifecycle", *a, "--timeout", T)

    def param(*a):
        return tool(ros_env, "param", *a, "--timeout", T)

    # ---- lifecycle: both found unconfigured (the tool waits for each node), then brought up
    assert ok(lc("get", "/controller")).strip() == "unconfigured [1]"
    assert ok(lc("get", "plant")).strip() == "unconfigured [1]"          # relative names as ros2 takes them
    listed = ok(lc("list", "/controller"))
    assert "- configure [1]" in listed and "- shutdown [5]" in listed and "activate" not in listed
    refused(lc("set", "/controller", "activate"), "/controller is unconfigured [1]", "configure [1]")
    for node in ("/controller", "/plant"):
        assert ok(lc("set", node, "configure")).strip() == "Transitioning successful"
    assert ok(lc("set", "/controller", "3")).strip() == "Transitioning successful"    # activate, by id
    assert ok(lc("set", "/plant", "activate")).strip() == "Transitioning successful"
    assert ok(lc("get", "/controller")).strip() == "active [3]"
    assert probe.spin_until(lambda: len(st) and stamp(st.last) > 1.5, T), plant.log_tail() + ctrl.log_tail()

    # every managed node is listed (discovery of a fresh process: asked again until both show)
    end = time.monotonic() + T
    while set(nodes := ok(lc("nodes", "--spin-time", 1)).split()) != {"/controller", "/plant"}:
        assert time.monotonic() < end, nodes

    # ---- parameters: read, set and read back, through the executable and through python -m
    assert ok(param("get", "/controller", "psi")).strip() == "Double values are: [20.0, 20.0]"
    assert ok(param("get", "/controller", "kind", "--hide-type")).strip() == "smooth_sliding_mode"
    names = ok(param("list", "/controller")).splitlines()
    assert names[0] == "/controller:" and "  psi" in names and "  kind" in names
    assert ok(param("set", "/controller", "psi", "[25.0, 22.0]")).strip() == "Set parameter successful"
    assert ok(tool(ros_env, "param", "get", "/controller", "psi", "--hide-type", "--timeout", T,
                   module=True)).strip() == "[25.0, 22.0]"
    described = ok(param("describe", "/controller", "kind"))
    assert "Type: string" in described and "Read only: true" in described

    # refused, with the node's reason, and the value stays
    refused(param("set", "/controller", "psi", "[25.0]"), "psi", "needs 2 entries")
    refused(param("set", "/controller", "psi", "[-1.0, 22.0]"), "psi", "below the minimum")
    refused(param("set", "/controller", "psi", "[25, 22]"), "psi is a double array", "integer array",
            "[25.0, 22.0]")
    # several pairs in one call: each is set or refused on its own, exit 1 if any was refused
    res = param("set", "/controller", "psi", "[25.0, 22.0]", "kind", "pd_pi")
    assert res.stdout.strip() == "Set parameter psi successful"
    refused(res, "kind", "read-only")
    refused(param("get", "/controller", "pssi"), "no parameter 'pssi'", "did you mean 'psi'")
    assert ok(param("get", "/controller", "psi")).strip() == "Double values are: [25.0, 22.0]"
    assert ok(param("get", "/controller", "kind", "--hide-type")).strip() == "smooth_sliding_mode"

    # ---- lifecycle on the running loop: the controller deactivated goes STALE and silent, then answers again
    assert ok(lc("set", "/controller", "deactivate")).strip() == "Transitioning successful"
    assert ok(lc("get", "/controller")).strip() == "inactive [2]"
    assert probe.spin_until(lambda: st.last.status == ControllerState.STATUS_STALE, T)
    n_states, t_back = len(st), stamp(st.last)
    assert ok(lc("set", "/controller", "activate")).strip() == "Transitioning successful"
    assert ok(lc("get", "/controller")).strip() == "active [3]"
    assert probe.spin_until(lambda: len(st) > n_states and stamp(st.last) > t_back + 1.0
                            and st.last.status == ControllerState.STATUS_OK, T), ctrl.log_tail()

    # ---- dump: a parameter file rclpy reads, with every parameter as the node has it
    dump = tmp_path / "controller_dump.yaml"
    ok(param("dump", "/controller", "-o", dump))
    loaded = parameter_dict_from_yaml_file(str(dump), target_nodes=["/controller"])
    assert loaded["psi"].value.type == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert list(loaded["psi"].value.double_array_value) == [25.0, 22.0]
    assert loaded["kind"].value.string_value == "smooth_sliding_mode"
    assert {n.strip() for n in names[1:]} == set(loaded), set(loaded) ^ {n.strip() for n in names[1:]}
    assert ok(param("dump", "/controller")) == dump.read_text()           # stdout is the same file

    # ... and a controller starts from it: shut down (the process ends), started again with the dump
    for node in ("/plant", "/controller"):
        assert ok(lc("set", node, "shutdown")).strip() == "Transitioning successful"
    assert ctrl.wait(T) == 0 and plant.wait(T) == 0, ctrl.log_tail() + plant.log_tail()
    again = launch_node("controller", "--ros-args", "--params-file", str(dump), name="controller_again")
    assert ok(param("get", "/controller", "psi")).strip() == "Double values are: [25.0, 22.0]", again.log_tail()
    assert ok(lc("get", "/controller")).strip() == "unconfigured [1]"      # the dump keeps managed: true


def test_a_node_not_found_names_it_and_the_domain(ros_env, ros_domain):
    for exe, args in (("param", ("get", "/controller", "psi")), ("lifecycle", ("set", "/plant", "activate"))):
        res = tool(ros_env, exe, *args, "--timeout", 0.5)
        assert res.returncode == 3, (res.returncode, res.stderr)
        node = args[1]
        assert f"node {node} not found" in res.stderr and f"ROS_DOMAIN_ID={ros_domain}" in res.stderr, res.stderr
        assert "Traceback" not in res.stderr and res.stdout == ""
    # a forgotten export: no ROS_DOMAIN_ID at all is domain 0, and the message says it is the default
    env = {k: v for k, v in ros_env.items() if k != "ROS_DOMAIN_ID"}
    res = tool(env, "param", "get", "/fjr_test_nobody", "psi", "--timeout", 0.5)
    assert res.returncode == 3 and "ROS_DOMAIN_ID=0 (ROS_DOMAIN_ID not set" in res.stderr, res.stderr


def test_bad_command_lines_are_refused_before_any_ros(ros_env):
    res = tool(ros_env, "param", "set", "/controller", "psi")           # a name without a value
    assert res.returncode == 2 and "'psi' has no value" in res.stderr, res.stderr
    res = tool(ros_env, "param", "get", "controller//x", "psi")
    assert res.returncode == 2 and "'controller//x' is not a node name" in res.stderr, res.stderr
    res = tool(ros_env, "lifecycle", "get", "/controller", "--timeout", "-1")
    assert res.returncode == 2 and "--timeout must be > 0" in res.stderr, res.stderr
    res = tool(ros_env, "lifecycle", "frobnicate")
    assert res.returncode == 2 and "invalid choice" in res.stderr, res.stderr

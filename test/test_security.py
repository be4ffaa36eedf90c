"""Security and isolation (docs/security.md): what the ROS 2 wheels in .venv can and cannot do.

Measured here (see docs/security.md):

* The Fast DDS in the wheels (ros-fastdds 3.2.3, libfastdds.so.3.2.2) is built without
  DDS Security: ``HAVE_SECURITY 0`` in its ``fastdds/config.hpp``, and none of the
  builtin plugin names (``builtin.PKI-DH``, ``builtin.Access-Permissions``,
  ``builtin.AES-GCM-GMAC``) are in the library. rmw_fastrtps_shared_cpp is compiled
  against that, so any node given a security enclave fails to start with "This Fast DDS
  version doesn't have the security libraries". A secured (SROS2) loop therefore cannot
  be shown with these wheels; these tests pin what happens instead, so that a wheel
  update which brings security makes them fail and asks for the secured-loop test.
* What isolates DDS traffic is the domain id (plus LOCALHOST discovery): a node on
  another domain receives nothing, and any process on the same domain can publish
  ``effort_controller/commands`` without authenticating.

Every ROS process here is a small rclpy script written below, run with this
interpreter; none of the project's nodes is started. Each module gets its own domain
(``ros_domain``/``ros_env`` from conftest.py, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST);
the second domain comes from ``acquire_domain_id()``. Every process is stopped at the
end (SIGINT, then SIGKILL after a timeout).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from std_msgs.msg import Float64MultiArray

from conftest import RosProbe, acquire_domain_id

pytestmark = pytest.mark.timeout(90)

TOPIC = "effort_controller/commands"
ENCLAVE = "/fjr/plant"
NO_SECURITY_LIBS = "This Fast DDS version doesn't have the security libraries"

# Creates one node, says so on stdout, exits 0; or prints rcl's error and exits 3.
NODE_SCRIPT = r"""
import sys
import rclpy
from rclpy.signals import SignalHandlerOptions
try:
    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("security_probe")
except Exception as exc:  # rclpy raises RCLError from init or node creation
    print(f"FAILED {type(exc).__name__}: {exc}", flush=True)
    sys.exit(3)
print("NODE_CREATED", node.get_fully_qualified_name(), flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""

# Publishes Float64MultiArray [marker, i] on TOPIC at ~20 Hz until SIGINT.
TALKER_SCRIPT = r"""
import sys
import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import Float64MultiArray
marker = float(sys.argv[1])
rclpy.init(args=sys.argv)
node = rclpy.create_node("intruder_talker")
pub = node.create_publisher(Float64MultiArray, "effort_controller/commands", 10)
print("TALKER_READY", flush=True)
i = 0
try:
    while rclpy.ok():
        i += 1
        pub.publish(Float64MultiArray(data=[marker, float(i)]))
        rclpy.spin_once(node, timeout_sec=0.05)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    rclpy.try_shutdown()
"""


class ScriptProcess:
    """``python -c SCRIPT ARGS`` in its own session, stdout/stderr in files."""

    def __init__(self, name: str, script: str, args: list[str], env: dict, log_dir: Path):
        self.name = name
        self.out_path = log_dir / f"{name}.stdout.log"
        self.err_path = log_dir / f"{name}.stderr.log"
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.proc = subprocess.Popen([sys.executable, "-c", script, *args], env=env,
                                         stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                         start_new_session=True)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout=timeout)

    def stop(self, timeout: float = 5.0) -> int:
        """SIGINT, wait ``timeout`` s, then SIGKILL."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                return self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                return self.proc.wait(timeout=timeout)
        return self.proc.returncode

    @property
    def output(self) -> str:
        return (self.out_path.read_text(errors="replace")
                + self.err_path.read_text(errors="replace"))


@pytest.fixture
def run_script(ros_env, tmp_path):
    """``run_script(name, script, *args, env=None)`` → a started :class:`ScriptProcess`;
    all of them are stopped when the test ends."""
    procs: list[ScriptProcess] = []

    def start(name: str, script: str, *args: str, env: dict | None = None) -> ScriptProcess:
        p = ScriptProcess(name, script, list(args), env or ros_env, tmp_path)
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.stop()


# --------------------------------------------------------------------------- the library
def test_fastdds_in_the_wheels_is_built_without_dds_security():
    """Static evidence: compile-time switch off, no security plugin in libfastdds.so."""
    prefix = Path(sys.prefix)
    config = (prefix / "include" / "fastdds" / "config.hpp").read_text()
    assert re.search(r"#define HAVE_SECURITY 0\b", config), "Fast DDS now has security: " \
        "replace these tests by the secured loop (docs/security.md)"
    assert re.search(r"#define TLS_FOUND 1\b", config)   # OpenSSL is there, for TCP+TLS only

    libs = sorted(prefix.glob("lib/libfastdds.so.*"))
    assert libs, f"no libfastdds.so.* under {prefix / 'lib'}"
    blob = libs[0].read_bytes()
    assert b"libssl" in blob and b"libcrypto" in blob       # linked (NEEDED) against OpenSSL
    for name in (b"builtin.PKI-DH", b"builtin.Access-Permissions", b"builtin.AES-GCM-GMAC",
                 b"SecurityManager", b"PKCS7_verify"):
        assert name not in blob, f"{name!r} found in {libs[0]}"
    assert b"Received PID_IDENTITY_TOKEN but security is disabled" in blob


# --------------------------------------------------------------------------- rcl + rmw at run time
# (strategy, enclave folder made?, node starts?, text expected in its output)
CASES = {
    "enforce-keystore": ("Enforce", True, False, NO_SECURITY_LIBS),
    "permissive-keystore": ("Permissive", True, False, NO_SECURITY_LIBS),
    "enforce-no-enclave": ("Enforce", False, False, "SECURITY ERROR: directory '{enclave_dir}' "
                                                    "does not exist"),
    "permissive-no-enclave": ("Permissive", False, True, "NODE_CREATED /security_probe"),
}


def test_security_enabled_nodes_cannot_start_with_these_wheels(run_script, ros_env, tmp_path):
    """ROS_SECURITY_ENABLE=true with ``--enclave /fjr/plant``: rcl finds the enclave folder
    and the rmw then refuses to create the participant, whatever the strategy (the folder
    is left empty: the rmw fails before it reads any file). Only Permissive with no
    enclave folder at all starts, and then without any security (rcl's fallback)."""
    procs = {}
    for case, (strategy, make_enclave, _, _) in CASES.items():
        keystore = tmp_path / f"keystore-{case}"
        enclave_dir = keystore / "enclaves" / ENCLAVE.strip("/")
        (enclave_dir if make_enclave else keystore).mkdir(parents=True)
        env = dict(ros_env, ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY=strategy,
                   ROS_SECURITY_KEYSTORE=str(keystore))
        env.pop("ROS_SECURITY_ENCLAVE_OVERRIDE", None)
        procs[case] = (enclave_dir, run_script(case, NODE_SCRIPT, "--ros-args", "--enclave",
                                               ENCLAVE, env=env))
    for case, (enclave_dir, p) in procs.items():
        _, made_enclave, starts, text = CASES[case]
        code = p.wait(timeout=30)
        out = p.output
        assert text.format(enclave_dir=enclave_dir) in out, f"{case}:\n{out}"
        if starts:
            assert code == 0, f"{case}:\n{out}"
        else:
            assert code == 3 and "NODE_CREATED" not in out, f"{case}: exit {code}\n{out}"
        if made_enclave:
            assert f"Found security directory: {enclave_dir}" in out, f"{case}:\n{out}"


def test_security_enclave_override_hits_the_same_wall(run_script, ros_env, tmp_path):
    """ROS_SECURITY_ENCLAVE_OVERRIDE instead of ``--enclave``: same rmw error."""
    keystore = tmp_path / "keystore"
    (keystore / "enclaves" / "fjr" / "controller").mkdir(parents=True)
    env = dict(ros_env, ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY="Enforce",
               ROS_SECURITY_KEYSTORE=str(keystore),
               ROS_SECURITY_ENCLAVE_OVERRIDE="/fjr/controller")
    p = run_script("override", NODE_SCRIPT, env=env)
    assert p.wait(timeout=30) == 3, p.output
    assert NO_SECURITY_LIBS in p.output, p.output
    assert f"Found security directory: {keystore / 'enclaves/fjr/controller'}" in p.output, p.output


# --------------------------------------------------------------------------- what isolates instead
def test_domain_id_isolates_and_same_domain_needs_no_credentials(run_script, ros_domain):
    """An unsecured talker on this module's domain reaches a listener on the same domain
    (nothing authenticates it) and nothing reaches a listener on another domain."""
    other, lock = acquire_domain_id()
    same_probe = other_probe = None
    try:
        assert other != ros_domain
        same_probe = RosProbe(ros_domain, name="listener_same_domain")
        other_probe = RosProbe(other, name="listener_other_domain")
        same = same_probe.subscribe(Float64MultiArray, TOPIC)
        foreign = other_probe.subscribe(Float64MultiArray, TOPIC)

        talker = run_script("talker", TALKER_SCRIPT, "7")
        assert same_probe.spin_until(lambda: len(same) >= 5, timeout=20), talker.output
        assert all(m.data[0] == 7.0 for m in same.msgs)

        # Listen on both domains at once for 3 s while the talker keeps publishing.
        before = len(same)
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            same_probe.spin_for(0.05)
            other_probe.spin_for(0.05)
        assert len(same) - before >= 10, f"talker stalled: {len(same) - before} msgs in 3 s"
        assert len(foreign) == 0, f"domain {other} received {len(foreign)} msgs from {ros_domain}"
        assert talker.proc.poll() is None, talker.output
        assert talker.stop() == 0, f"talker did not exit cleanly on SIGINT:\n{talker.output}"
        assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    finally:
        for probe in (same_probe, other_probe):
            if probe is not None:
                probe.close()
        lock.close()

"""Shared fixtures and helpers for tests that run real ROS 2 nodes in real processes.

Run inside ``source tools/env.sh`` after ``make build``.

* ``ros_domain`` (module scope): a ROS_DOMAIN_ID in 1..101 that no other fjr test
  process on this host holds (a lock file per id), with
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; both are set in ``os.environ`` for the
  module. ``ros_env`` is the environment for node subprocesses.
* ``launch_node``: start an executable of the colcon install
  (``<prefix of fjr>/lib/fjr/<exe>``, as ``ros2 run fjr <exe>`` finds it) as a
  subprocess with its stdout/stderr in log files; every process still running at the
  end of the test is stopped (SIGINT, wait, SIGKILL). :class:`NodeProcess` is usable
  on its own too.
* ``probe``: a :class:`RosProbe`, an rclpy node in the test process with its own
  context and executor, to subscribe, publish, answer messages and wait for topics.
"""

from __future__ import annotations

import fcntl
import itertools
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import pytest

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
BAD_DIR = REPO / "test" / "configs" / "bad"     # one broken parameter file per start-up failure

DOMAIN_IDS = range(1, 102)           # 1..101
_domain_counter = itertools.count()


# --------------------------------------------------------------------------- domain ids
def acquire_domain_id() -> tuple[int, Any]:
    """A domain id no other fjr test process holds, and the open lock file that holds it.

    Candidates start at one derived from the pid and move on with a per-process
    counter, so consecutive modules and parallel runs start apart; an id is taken only
    if its lock file can be locked (flock, released when the file is closed or the
    process dies).
    """
    start = os.getpid() + next(_domain_counter) * 17
    for k in range(len(DOMAIN_IDS)):
        domain = DOMAIN_IDS[(start + k) % len(DOMAIN_IDS)]
        fh = open(Path(tempfile.gettempdir()) / f"fjr-ros-domain-{domain}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        return domain, fh
    raise RuntimeError("no free ROS_DOMAIN_ID in 1..101")


@pytest.fixture(scope="module")
def ros_domain():
    """A unique ROS_DOMAIN_ID for this test module (also set in os.environ), localhost only."""
    domain, lock = acquire_domain_id()
    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    try:
        yield domain
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        lock.close()


@pytest.fixture(scope="module")
def ros_env(ros_domain) -> dict:
    """Environment for node subprocesses: this one, on the module's domain, unbuffered,
    with faulthandler on (see :meth:`NodeProcess.stop`)."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(ros_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", PYTHONFAULTHANDLER="1", RCUTILS_COLORIZED_OUTPUT="0")
    return env


# --------------------------------------------------------------------------- node processes
def executable(exe: str, package: str = "fjr") -> Path:
    """``<prefix>/lib/<package>/<exe>`` of the installed package, as ``ros2 run`` finds it."""
    from ament_index_python.packages import get_package_prefix

    path = Path(get_package_prefix(package)) / "lib" / package / exe
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f"{path} is not an executable: run 'make build'")
    return path


class NodeProcess:
    """A node executable in its own process (and session), logs in files."""

    def __init__(self, exe: str, args: list[str] = (), *, env: dict, log_dir: Path,
                 name: str | None = None, package: str = "fjr"):
        self.name = name or exe
        log_dir.mkdir(parents=True, exist_ok=True)
        self.stdout_path = log_dir / f"{self.name}.stdout.log"
        self.stderr_path = log_dir / f"{self.name}.stderr.log"
        self.cmd = [str(executable(exe, package)), *map(str, args)]
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            # own session: a Ctrl-C in the terminal reaches pytest, not the node
            self.proc = subprocess.Popen(self.cmd, stdout=out, stderr=err, env=env,
                                         stdin=subprocess.DEVNULL, start_new_session=True)
        self.started = time.monotonic()

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    def running(self) -> bool:
        return self.proc.poll() is None

    def wait(self, timeout: float) -> int:
        """Exit code; raises subprocess.TimeoutExpired if still running after timeout."""
        return self.proc.wait(timeout=timeout)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 5.0) -> int:
        """Send ``sig``, wait up to ``timeout`` s, then SIGKILL. Returns the exit code
        (negative: killed by that signal).

        A process that does not stop in time first gets SIGABRT, on which Python's
        faulthandler (PYTHONFAULTHANDLER=1 in ``ros_env``) writes every thread's stack
        to its stderr log: where it hung.
        """
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
                return self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.dump_stack()
                self.proc.kill()
                return self.proc.wait(timeout=timeout)
        return self.proc.returncode

    def dump_stack(self, wait: float = 1.0) -> None:
        """SIGABRT: faulthandler writes the Python stacks to the stderr log (and the process dies)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGABRT)
            try:
                self.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                pass

    @property
    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def log_tail(self, lines: int = 30) -> str:
        text = (self.stdout + self.stderr).splitlines()
        return f"--- {self.name}: {' '.join(self.cmd)}\n" + "\n".join(text[-lines:])


@pytest.fixture
def launch_node(ros_env, tmp_path):
    """``launch_node(exe, *args, name=None, env=None)`` → a running :class:`NodeProcess`.

    All processes started through it are stopped when the test ends.
    """
    procs: list[NodeProcess] = []

    def launch(exe: str, *args, name: str | None = None, env: dict | None = None) -> NodeProcess:
        p = NodeProcess(exe, list(args), env=env or ros_env, log_dir=tmp_path,
                        name=name or f"{exe}{len(procs)}")
        procs.append(p)
        return p

    yield launch
    for p in procs:
        p.stop()


# --------------------------------------------------------------------------- the probe node
class Recorder:
    """Messages of one subscription with their wall receive times (time.monotonic)."""

    def __init__(self):
        self.msgs: list = []
        self.times: list[float] = []

    def __len__(self):
        return len(self.msgs)

    @property
    def last(self):
        return self.msgs[-1]

    def clear(self):
        self.msgs.clear()
        self.times.clear()


class RosProbe:
    """An rclpy node in the test process with its own context, on a given domain.

    Nothing runs in the background: callbacks run only inside :meth:`spin_for` /
    :meth:`spin_until`, in the test's thread.
    """

    def __init__(self, domain_id: int, name: str = "probe"):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def subscribe(self, msg_type, topic: str, callback: Callable | None = None,
                  depth: int = 1000) -> Recorder:
        """Record every message on ``topic`` (reliable); ``callback(msg)`` runs after recording."""
        rec = Recorder()

        def on_msg(msg):
            rec.times.append(time.monotonic())
            rec.msgs.append(msg)
            if callback is not None:
                callback(msg)

        self.node.create_subscription(msg_type, topic, on_msg, depth)
        return rec

    def call(self, srv_type, name: str, request, timeout: float = 10.0):
        """Call a service of a node under test; its response (asserts it is there in time)."""
        client = self.node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=timeout), name
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout), name
        return future.result()

    def publisher(self, msg_type, topic: str, depth: int = 10):
        return self.node.create_publisher(msg_type, topic, depth)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``predicate()`` holds (True) or ``timeout`` s pass (False)."""
        end = time.monotonic() + timeout
        while not predicate():
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(left, 0.05))
        return True

    def topics(self) -> dict[str, list[str]]:
        return dict(self.node.get_topic_names_and_types())

    def wait_for_subscribers(self, publisher, count: int = 1, timeout: float = 10.0) -> bool:
        return self.spin_until(lambda: publisher.get_subscription_count() >= count, timeout)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def probe(ros_domain):
    """A :class:`RosProbe` on the module's domain, closed after the test."""
    p = RosProbe(ros_domain)
    yield p
    p.close()


def pytest_configure(config):
    config.addinivalue_line("markers", "realtime_faults: realtime fault rows whose checks depend on the "
                            "machine's load and DDS discovery timing (make faults; make test leaves them out)")

"""The recorder node: every message of a closed-loop run into Rerun, and into a ROS 2 bag.

    ros2 run fjr recorder --ros-args -p sink:=save -p path:=out/run.rrd -p bag_path:=out/run.mcap

Subscribes to the plant's and the controller's five topics (relative names), takes all that
arrived every ``batch_period_s`` through the lean loop (fjr_common/rt_loop.py), raw: the
serialized message goes into the bag (fjr_control/bag.py) and, decoded, into Rerun through
``fjr_control.rerun_log`` (the same layout as offline runs). Sinks are checked before
anything is subscribed (exit 2 naming ``sink``, ``path``, ``url`` or ``bag_path``). On
SIGINT/SIGTERM it drains what is queued and still outstanding by the publishers' own
counts, closes the files, and logs per topic what it received and missed. Specification:
docs/interfaces.md ("The recordings", "Start-up order").
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import sys
import time
from array import array
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import rclpy
import rerun as rr
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, DurabilityPolicy
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from fjr.msg import ConstraintState, ControllerState
from fjr_common.cdr import CdrError, header_stamp_ns, parse_float64_multiarray
from fjr_common.interfaces import parse_stamp_label
from fjr_common.params import Param, ParameterError, Schema
from fjr_plant.description import ROBOT_DESCRIPTION, check_robot_description
from fjr_common.ros_params import (EXIT_BAD_PARAMETERS, check_yaml_syntax, declare_schema_parameters,
                                  exit_bad_start)

from .bag import CONFIG_ATTACHMENT, BagWriter
from .rerun_log import CONTROLLER_ARRAY_FIELDS, Geometry, RunLogger, make_blueprint, stamp_ns
from .viewer import spawn_viewer

__all__ = ["RECORDER_SCHEMA", "RecorderNode", "open_recording", "check_url", "check_path", "run", "main",
           "EXIT_BAD_PARAMETERS", "SINKS", "TOPICS"]

DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
SINKS = ("save", "connect", "connect+save", "save+connect", "spawn")
# counter key → subscribed topic (relative); the controller's comes from a parameter
TOPICS = {"joint_states": "joint_states", "contact_wrench": "contact_wrench",
          "constraint_state": "constraint_state", "commands": "effort_controller/commands",
          "controller_state": None}
DRAIN_IDLE_S = 0.2             # after a signal: take until nothing arrived for this long (at most DRAIN_MAX_S)
DRAIN_MAX_S = 5.0
WARN_PERIOD_S = 1.0


RECORDER_SCHEMA = Schema("recorder", [
    Param("sink", "string", "save", "Where the recording goes: 'save' (.rrd at path), 'connect' (viewer "
          "or gRPC server at url), 'connect+save' or 'save+connect' (both), 'spawn' (start a viewer).",
          choices=SINKS),
    Param("url", "string", DEFAULT_URL, "gRPC url of the viewer for 'connect' (rerun+http://host:port/proxy)."),
    Param("path", "string", "out/run.rrd", "The .rrd file for 'save' (folders are created)."),
    Param("rrd_footer", "bool", False, "'save': end the .rrd with Rerun's footer, a manifest of every chunk, "
          "which the file sink keeps in memory until the file is closed (≈ 1.3 kB a chunk, one chunk per entity "
          "per flush: ≈ 40 MB/min at 1 kHz with flush_period_s 0.1, measured). Off: that index is not kept; the "
          "file is still a valid .rrd (readers scan it whole) and `rerun rrd optimize` can add the footer afterwards."),
    Param("application_id", "string", "fjr", "Rerun application id."),
    Param("connect_timeout_s", "double", 1.0, "'connect': TCP reachability check of url's host:port.",
          min=0.01, max=60.0, unit="s"),
    *ROBOT_DESCRIPTION,           # what it draws: the arm, the surface, the joint names (description.py)
    Param("force_arrow_scale", "double", 0.05, "Length of the force arrows per newton.", min=0.0, max=100.0,
          unit="m/N"),
    Param("deflection_scale", "double", 1.0, "Rotor ticks: angle to their link = this × (q_m − q).",
          min=0.0, max=1000.0),
    Param("live_rate_hz", "double", 100.0, "Rerun is fed at most this many messages per second per topic "
          "(by stamp; commands by arrival), what a viewer needs; every message still goes into the bag, raw, and "
          "`fjr-report` makes the full-rate .rrd from it after the run. 0 = every message (≈ 0.4 cores at 1 kHz "
          "on this host kind, measured).", min=0.0, max=1e6, unit="Hz"),
    Param("arm_every_n", "int", 3, "Draw the arm every N joint states fed to Rerun (0: never): ≈ 33 Hz at "
          "live_rate_hz 100.", min=0, max=1_000_000),
    Param("flush_period_s", "double", 0.1, "Wall-clock period of sending buffered rows to Rerun.",
          min=0.005, max=10.0, unit="s"),
    Param("queue_depth", "int", 10000, "Depth of every (reliable, keep-last) subscription: 10 s at 1 kHz, "
          "so a stall of the recorder loses nothing.", min=1, max=1_000_000),
    Param("controller_state_topic", "string", "controller/state", "fjr/ControllerState topic."),
    Param("loop", "string", "waitset", "What drives it: 'waitset' (every batch_period_s, take all that "
          "arrived on every topic, raw, through one wait set; fjr_common/rt_loop.py) or 'executor' (rclpy's "
          "SingleThreadedExecutor, one message per callback; the fallback).", choices=("waitset", "executor")),
    Param("batch_period_s", "double", 0.01, "'waitset': wall time between two takes of everything queued.",
          min=0.0, max=1.0, unit="s"),
    Param("realtime_priority", "int", 0, "SCHED_FIFO priority of every thread after start-up (0 = normal "
          "scheduling). Its loop always blocks (a wait every batch_period_s), so it may: below the plant's and "
          "the controller's, it keeps up with them and their discovery instead of starving behind them.",
          min=0, max=99),
    Param("bag_path", "string", "", "If set: also write every message, as received (CDR), to this ROS 2 bag "
          "file (MCAP, rosbag2's storage format), readable by ros2 bag, Foxglove, PlotJuggler."),
    Param("stats_path", "string", "", "If set: JSON with message counts, receive lag and flush times, "
          "written at exit."),
], checks=[check_robot_description])

# --------------------------------------------------------------------------- sinks
def check_path(path: str) -> Path:
    """The .rrd path, its folder created and the file writable; ParameterError naming 'path'."""
    p = Path(path)
    if not path or p.is_dir():
        raise ParameterError(f"recorder: parameter 'path': {path!r} is not a file name")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        with open(p, "ab"):
            pass
    except OSError as e:
        raise ParameterError(f"recorder: parameter 'path': cannot write {path!r}: {e.strerror or e}") from None
    return p


def check_url(url: str, timeout: float) -> tuple[str, int]:
    """(host, port) of a rerun gRPC url, reachable by TCP; ParameterError naming 'url'."""
    u = urlsplit(url)
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname or u.path.rstrip("/") != "/proxy":
        raise ParameterError(f"recorder: parameter 'url': {url!r} is not a rerun gRPC url "
                             f"(expected e.g. {DEFAULT_URL})")
    try:
        port = u.port or (443 if u.scheme == "rerun+https" else 9876)
    except ValueError:
        raise ParameterError(f"recorder: parameter 'url': {url!r} has a bad port") from None
    try:
        with socket.create_connection((u.hostname, port), timeout=timeout):
            pass
    except OSError as e:
        raise ParameterError(f"recorder: parameter 'url': no Rerun viewer/server reachable at {url} "
                             f"({u.hostname}:{port}: {e.strerror or e}); start one (`rerun`) or use "
                             f"sink:=save") from None
    return u.hostname, port


def open_recording(v: dict, blueprint) -> rr.RecordingStream:
    """A RecordingStream with the sinks of ``v['sink']``; ParameterError naming the parameter."""
    kinds = v["sink"].split("+")
    if v["sink"] not in SINKS:
        raise ParameterError(f"recorder: parameter 'sink': {v['sink']!r} is not one of {list(SINKS)}")
    sinks = []
    if "save" in kinds:
        path = check_path(v["path"])
    if "connect" in kinds:
        check_url(v["url"], v["connect_timeout_s"])
    rec = rr.RecordingStream(v["application_id"])
    if kinds == ["spawn"]:
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ParameterError("recorder: parameter 'sink': 'spawn' opens a viewer window but there is no "
                                 "display (DISPLAY and WAYLAND_DISPLAY are unset); use sink:=save, or "
                                 "sink:=connect to a viewer running elsewhere")
        try:   # rr.spawn has no bind option and its viewer listens on 0.0.0.0:9876; this one on 127.0.0.1
            spawn_viewer(rec, default_blueprint=blueprint)          # waits (≤ 10 s) until it listens
        except Exception as e:  # noqa: BLE001 - any failure to start the viewer
            raise ParameterError(f"recorder: parameter 'sink': could not spawn a viewer: {e}") from None
        return rec
    for kind in kinds:
        if kind == "save":
            try:
                sinks.append(rr.FileSink(str(path), write_footer=v["rrd_footer"]))
            except Exception as e:  # noqa: BLE001
                raise ParameterError(f"recorder: parameter 'path': cannot write {str(path)!r}: {e}") from None
        else:
            sinks.append(rr.GrpcSink(v["url"]))
    try:
        rec.set_sinks(*sinks, default_blueprint=blueprint)
    except Exception as e:  # noqa: BLE001
        name = "path" if "save" in kinds and "connect" not in kinds else "sink"
        raise ParameterError(f"recorder: parameter '{name}': cannot open the sinks: {e}") from None
    if "save" in kinds and not v["rrd_footer"]:   # Rerun's own WARN about it came just before: say why
        print(f"[INFO] [recorder]: {path}: written without Rerun's footer (rrd_footer false: its chunk "
              "manifest would grow in memory for the whole run); the viewer reads the file all the same, and "
              "`rerun rrd optimize` adds one afterwards", file=sys.stderr,
              flush=True)
    return rec


# --------------------------------------------------------------------------- the node
class RecorderNode(Node):
    """Node ``recorder``: see the module docstring."""

    def __init__(self, *, config: bytes | None = None, **kwargs):
        """``config``: the parameter file the run was started with, attached to the bag (``fjr-report``
        then needs no ``--config``)."""
        super().__init__("recorder", **kwargs)
        v = self.values = declare_schema_parameters(self, RECORDER_SCHEMA)
        self.geo = Geometry.from_description(v)
        self.rec = open_recording(v, make_blueprint(self.geo))
        self.log = RunLogger(self.rec, self.geo, force_arrow_scale=v["force_arrow_scale"],
                             deflection_scale=v["deflection_scale"])
        self.counts = dict.fromkeys(TOPICS, 0)
        self.refused = dict.fromkeys(TOPICS, 0)
        self.lost = dict.fromkeys(TOPICS, 0)
        self._warned = -math.inf
        self._arm_every = v["arm_every_n"]
        self._arm_index: dict = {}
        self._force = None
        self._q2d = None
        self._lamd = None
        self._stats = bool(v["stats_path"])
        self._lag: dict[str, array] = {k: array("q") for k in TOPICS}   # 8 bytes a message (stats only)
        self._flush_s: list[float] = []
        self._stamps: dict[str, list[int]] = {}     # topic → [first, last] stamp (stats only)
        rate = v["live_rate_hz"]
        self._live_ns = round(1e9 / rate) if rate > 0 else 0     # Rerun: one message per this, per topic
        self._live_next = dict.fromkeys(TOPICS, -(2 ** 62))
        self.live_logged = dict.fromkeys(TOPICS, 0)
        self._closed = False

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=v["queue_depth"],
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        topics = dict(TOPICS, controller_state=v["controller_state_topic"])
        self.types = types = {"joint_states": JointState, "contact_wrench": WrenchStamped,
                              "constraint_state": ConstraintState, "commands": Float64MultiArray,
                              "controller_state": ControllerState}
        handlers = {"joint_states": self._on_joint_states, "contact_wrench": self._on_wrench,
                    "constraint_state": self._on_constraint, "commands": self._on_command,
                    "controller_state": self._on_controller_state}
        from fjr_common.rt_loop import Loop
        self.loop = Loop(self, v["loop"])
        self.subs = {}
        for key, topic in topics.items():
            events = SubscriptionEventCallbacks(
                incompatible_qos=lambda ev, t=topic: self.get_logger().error(
                    f"'{t}': a publisher's QoS is incompatible with this reliable subscription "
                    f"({ev.last_policy_kind}); its messages are not received"),
                message_lost=lambda ev, k=key: self._on_lost(k, ev.total_count_change))
            self.subs[key] = self.loop.subscribe(types[key], topic, self._raw(key, handlers[key]), qos,
                                                 wakes=False, raw=True, event_callbacks=events)
        self.bag = None
        if v["bag_path"]:
            type_names = {k: f"{t.__module__.split('.')[0]}/msg/{t.__name__}" for k, t in types.items()}
            try:
                self.bag = BagWriter(v["bag_path"], {self.subs[k].topic_name: type_names[k] for k in self.subs},
                                     attachments={CONFIG_ATTACHMENT: config} if config is not None else None)
            except OSError as e:
                raise ParameterError(f"recorder: parameter 'bag_path': cannot write {v['bag_path']!r}: "
                                     f"{e.strerror or e}") from None
        self._bag_topic = {k: self.subs[k].topic_name for k in self.subs}
        self._unmatched = list(self.subs)
        self._next_flush = 0.0
        # What the publishers say they sent, for the report of what was missed (see missed()).
        self._first: dict[str, tuple] = {}
        self._last: dict[str, tuple] = {}
        where = {"save": f"file {v['path']}", "connect": f"viewer at {v['url']}", "spawn": "a spawned viewer"}
        self.get_logger().info(
            "recording " + ", ".join(sorted(self.subs[k].topic_name for k in self.subs)) + " to "
            + " and ".join(where[k] for k in v["sink"].split("+"))
            + (f" and the bag {v['bag_path']}" if self.bag else "") + f" (loop '{v['loop']}')")

    def _raw(self, key: str, handler):
        """The subscription callback: the serialized message into the bag (every one), counted; decoded
        into Rerun when due (live_rate_hz). The plant's and the controller's own state messages are
        always decoded: their counters say what was published (missed())."""
        typ = self.types[key]
        stamped = key != "commands"              # a command's stamp is its layout label
        always = key in ("constraint_state", "controller_state")
        live = self._live_ns

        def on_message(data: bytes, info) -> None:
            if self.bag is not None:
                self.bag.write(self._bag_topic[key], data, info["received_timestamp"], info["source_timestamp"])
            try:   # the stamp without decoding: the header's, or a command's label (the state it answers)
                t = header_stamp_ns(data) if stamped else parse_stamp_label(parse_float64_multiarray(data)[0])
            except CdrError as e:
                return self._refuse(key, e)
            index = self.counts[key]
            x = t if t is not None else time.monotonic_ns()   # an unlabelled command: thinned by arrival
            t = self._received(key, t)
            nxt = self._live_next[key]
            due = not live or x >= nxt or x < nxt - live      # due, or the stamps went back (a restarted plant)
            if due:
                self._live_next[key] = x + live
                self.live_logged[key] += 1
            if due or always:
                handler(deserialize_message(data, typ), t, index, due)
        return on_message

    def spin_once(self, timeout: float) -> int:
        """Take everything queued (after waiting ``timeout``), and flush to Rerun when due."""
        got = self.loop.spin_once(timeout)
        now = time.monotonic()
        if now >= self._next_flush:
            self._next_flush = now + self.values["flush_period_s"]
            self.flush()
            self._log_matches()
        return got

    def _log_matches(self) -> None:
        """Log each topic once its first publisher is matched (the demo waits for these lines)."""
        for key in self._unmatched[:]:
            sub = self.subs[key]
            if sub.get_publisher_count() > 0:
                self._unmatched.remove(key)
                self.get_logger().info(f"'{sub.topic_name}': publisher matched")

    # -- callbacks -----------------------------------------------------------------------
    def _received(self, key: str, t: int | None) -> int:
        self.counts[key] += 1
        if t is None:
            return self.log.last_state_t_ns
        if self._stats:
            self._lag[key].append(time.time_ns() - t)
            self._stamps.setdefault(key, [t, t])[1] = t
        return t

    def _on_lost(self, key: str, count: int) -> None:
        """DDS reports samples that never reached this subscription (e.g. a publisher's
        keep-last history overwrote them before they were delivered)."""
        self.lost[key] += count
        now = time.monotonic()
        if now - self._warned >= WARN_PERIOD_S:
            self._warned = now
            self.get_logger().warning(f"'{key}': {self.lost[key]} message(s) lost before reaching the recorder "
                                      "(reported by DDS); the publisher's history may be too shallow")

    def _refuse(self, key: str, err: Exception) -> None:
        self.refused[key] += 1
        now = time.monotonic()
        if now - self._warned >= WARN_PERIOD_S:
            self._warned = now
            self.get_logger().warning(f"'{key}': message not logged ({err}); {self.refused[key]} so far")

    def _on_joint_states(self, msg: JointState, t: int, index: int, live: bool) -> None:
        try:
            self.log.joint_state(t, msg.position, msg.velocity, msg.effort, msg.name)
        except ValueError as e:
            return self._refuse("joint_states", e)
        if self._arm_every and (self.live_logged["joint_states"] - 1) % self._arm_every == 0:
            idx = self._arm_index.get(tuple(msg.name))
            if idx is None:
                names = list(msg.name)
                want = list(self.geo.joint_names) + list(self.geo.rotor_names)
                idx = self._arm_index[tuple(msg.name)] = (
                    [names.index(j) for j in want] if all(j in names for j in want) else [])
            if idx and len(msg.position) == len(msg.name):
                pos = np.asarray(msg.position, float)[idx]
                n = self.geo.n
                self.log.arm(t, pos[:n], pos[n:], self._force, self._q2d, self._lamd)

    def _on_wrench(self, msg: WrenchStamped, t: int, index: int, live: bool) -> None:
        self._force = (msg.wrench.force.x, msg.wrench.force.y)
        self.log.wrench(t, self._force)

    def _on_constraint(self, msg: ConstraintState, t: int, index: int, live: bool) -> None:
        self._first.setdefault("plant", (msg.sequence, msg.states_published))
        self._last["plant"] = (msg.sequence, msg.states_published)
        if live:
            self.log.constraint(t, msg.multipliers, msg.residual, msg.velocity_residual, msg.applied_torque,
                                {"refused_commands": msg.refused_commands, "command_timeouts": msg.command_timeouts,
                                 "safe_torque_active": float(msg.safe_torque_active)})

    def _on_command(self, msg: Float64MultiArray, t: int, index: int, live: bool) -> None:
        if len(msg.data) == 0:
            return self._refuse("commands", ValueError("empty command"))
        # t: the stamp of the state it answers (its label, docs/interfaces.md), else the latest state's
        self.log.command(t, index, msg.data)

    def _on_controller_state(self, msg: ControllerState, t: int, index: int, live: bool) -> None:
        self._last["controller"] = (msg.commands_published, msg.sequence + 1)
        if not live:
            return
        fields = {f: getattr(msg, f) for f in CONTROLLER_ARRAY_FIELDS}
        if not len(fields["q2d_dot"]):            # a ControllerState without it: derived (rerun_log)
            del fields["q2d_dot"]
        fields.update(rho=msg.rho, v3=msg.v3, compute_time_s=msg.compute_time_s, status=msg.status,
                      refused_states=msg.refused_states, stale_events=msg.stale_events,
                      deadline_misses=msg.deadline_misses)
        self.log.controller_state(t, fields, state_stamp_ns=stamp_ns(msg.state_stamp.sec, msg.state_stamp.nanosec))
        if len(msg.q2d):
            self._q2d = np.asarray(msg.q2d, float)
        if len(msg.lambda_d):
            self._lamd = np.asarray(msg.lambda_d, float)

    # -- flushing and shutdown ---------------------------------------------------------------
    def flush(self) -> None:
        t0 = time.perf_counter()
        self.log.flush()
        if self._stats:
            self._flush_s.append(time.perf_counter() - t0)

    def missed(self) -> dict:
        """Per topic, how many messages the publishers sent that this recorder did not get,
        from their own counters: ConstraintState.sequence (one state = one message on each
        plant topic), ControllerState.sequence and .commands_published. Counted from the
        publishers' start; a publisher restarted mid-run starts its counts again."""
        out = {}
        if "plant" in self._last:
            (cs_seq, states), (cs_first, states_first) = self._last["plant"], self._first["plant"]
            for k, span, first in (("joint_states", states, states_first - 1),
                                   ("contact_wrench", states, states_first - 1),
                                   ("constraint_state", cs_seq + 1, cs_first)):
                out[k] = {"published": span, "received": self.counts[k], "missed": span - self.counts[k],
                          "first_sequence": first}
        if "controller" in self._last:
            commands, states = self._last["controller"]
            out["commands"] = {"published": commands, "received": self.counts["commands"],
                               "missed": commands - self.counts["commands"]}
            out["controller_state"] = {"published": states, "received": self.counts["controller_state"],
                                       "missed": states - self.counts["controller_state"]}
        return out

    def outstanding(self) -> int:
        """Messages the publishers' counts say were sent and have not arrived (0 if unknown)."""
        return sum(max(m["missed"], 0) for m in self.missed().values())

    def total(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str:
        topics = dict(TOPICS, controller_state=self.values["controller_state_topic"])
        s = ", ".join(f"{topics[k]}={c}" for k, c in self.counts.items())
        bad = {k: c for k, c in self.refused.items() if c}
        lost = {k: c for k, c in self.lost.items() if c}
        missed = {k: m["missed"] for k, m in self.missed().items() if m["missed"]}
        return (f"messages received: {s}" + (f"; not logged: {bad}" if bad else "")
                + (f"; lost in DDS: {lost}" if lost else "")
                + (f"; MISSED (publishers' counts): {missed}" if missed else "; none missed (publishers' counts)"))

    def close(self) -> None:
        """Send what is buffered, flush and close the sinks (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.flush()
        try:
            self.rec.flush(timeout_sec=10.0)
        except Exception as e:  # noqa: BLE001 - a viewer that went away must not hide the file
            self.get_logger().error(f"flushing the recording failed: {e}")
        self.rec.disconnect()
        if self.bag is not None:
            self.bag.close()
        if self._stats:
            self.write_stats(self.values["stats_path"])

    def write_stats(self, path: str) -> None:
        def pct(a):
            if not a:
                return None
            x = np.asarray(a, float) * 1e-6
            return {"p50_ms": float(np.percentile(x, 50)), "p99_ms": float(np.percentile(x, 99)),
                    "max_ms": float(x.max()), "mean_ms": float(x.mean())}
        f = np.asarray(self._flush_s)
        out = {"counts": self.counts, "refused": self.refused, "lost_reported_by_dds": self.lost,
               "lag_receive_minus_stamp": {k: pct(v) for k, v in self._lag.items()},
               "flushes": int(f.size), "flush_total_s": float(f.sum()),
               "flush_max_ms": float(f.max() * 1e3) if f.size else None,
               "values_logged": self.log.values_logged, "missed": self.missed(),
               "live_logged": self.live_logged, "live_rate_hz": self.values["live_rate_hz"],
               "bag": {"path": self.values["bag_path"], "counts": self.bag.counts} if self.bag else None,
               "loop": self.values["loop"], "wakeups": self.loop.wakeups,
               "first_last_stamp_ns": self._stamps}
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(out, indent=2))


def _fail(e: Exception) -> int:
    """One line naming the problem, then exit 2 at once (ros_params.exit_bad_start)."""
    return exit_bad_start("recorder", e)


def run(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM; the process exit code."""
    signals = []

    def on_signal(signum, _frame):
        signals.append(signum)

    from fjr_common.threads import limit_numeric_threads
    limit_numeric_threads()
    argv = sys.argv if args is None else args
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        check_yaml_syntax(argv, "recorder")
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except ParameterError as e:
        return _fail(e)
    except Exception as e:  # noqa: BLE001 - rcl's argument parser
        return _fail(ParameterError(f"cannot parse the command line: {e}"))
    node = None
    try:
        try:
            files = [b for a, b in zip(argv, argv[1:]) if a == "--params-file"]   # the run's config (the last)
            node = RecorderNode(config=Path(files[-1]).read_bytes() if files else None)
        except ParameterError as e:
            return _fail(e)
        from fjr_common.rt_loop import apply_realtime, freeze_gc
        try:
            how = apply_realtime(node.values["realtime_priority"])
        except OSError as e:
            return _fail(ParameterError(f"recorder: parameter 'realtime_priority': cannot set it "
                                        f"({e.strerror or e}); real-time scheduling needs root or CAP_SYS_NICE"))
        freeze_gc()
        node.get_logger().info(f"{how}, gc frozen after start-up")
        batch = node.values["batch_period_s"] if node.values["loop"] == "waitset" else 0.05
        while not signals:
            node.spin_once(batch)
        # Take what is still queued: until no message arrives for DRAIN_IDLE_S (or a second signal).
        # Also while the publishers' own counts say something is still on its way (a starved
        # recorder can find its queues idle while the writers still hold samples for it).
        end = time.monotonic() + DRAIN_MAX_S
        last, idle_since = node.total(), time.monotonic()
        while len(signals) < 2 and time.monotonic() < end and (
                time.monotonic() - idle_since < DRAIN_IDLE_S or node.outstanding()):
            node.spin_once(0.01)
            if node.total() != last:
                last, idle_since = node.total(), time.monotonic()
        node.close()
        name = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM"}.get(signals[0], str(signals[0]))
        node.get_logger().info(f"stopped by {name}; {node.summary()}; "
                               + (f"saved {node.values['path']}" if "save" in node.values["sink"] else "closed"))
        return 0
    finally:
        from fjr_common.rt_loop import leave_realtime
        leave_realtime()
        if node is not None:
            node.close()
            node.loop.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)


def main(args: list[str] | None = None) -> None:
    sys.exit(run(args))


if __name__ == "__main__":
    main()

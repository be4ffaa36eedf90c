"""The recorder (fjr_control.recorder_node), its Rerun layout (fjr_control.rerun_log) and
the figures (fjr_control.figures): real processes, real .rrd files, no mocks.

Run inside ``source tools/env.sh`` after ``make build``. Every ROS test runs on its own
ROS_DOMAIN_ID with discovery limited to localhost (conftest.py). Recordings are read
back with ``rerun.chunk.RrdReader`` and compared with what was published.
"""

from __future__ import annotations

import math
import json
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import NodeProcess, RosProbe
from geometry_msgs.msg import WrenchStamped

pytestmark = [pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning"),
              pytest.mark.filterwarnings("ignore:RRD file has no footer")]

JOINTS = ["shoulder", "elbow"]
ROTORS = ["shoulder_rotor", "elbow_rotor"]
NAMES = JOINTS + ROTORS
N = 500                      # messages per topic in the synthetic run
RATE_HZ = 1000.0
T0_NS = 1_000_000_000        # first stamp: t = 1 s


# --------------------------------------------------------------------------- reading .rrd
def read_rrd(path: Path) -> dict:
    """entity path → {"t": [ns], "seq": [command_index], "v": [scalar], "rows": n, "static": bool}."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: dict = {}
    for ch in RrdReader(str(path)).stream():
        e = out.setdefault(ch.entity_path, {"t": [], "seq": [], "v": [], "rows": 0, "static": False})
        if ch.is_static:
            e["static"] = True
            continue
        b = ch.to_record_batch()
        names = b.schema.names
        e["rows"] += b.num_rows
        if "sim_time" in names:
            e["t"] += b.column("sim_time").cast(pa.int64()).to_pylist()
        if "command_index" in names:
            e["seq"] += b.column("command_index").to_pylist()
        if "Scalars:scalars" in names:
            e["v"] += [x[0] for x in b.column("Scalars:scalars").to_pylist()]
    return out


def by_time(e: dict) -> dict:
    assert len(e["t"]) == len(e["v"])
    return dict(zip(e["t"], e["v"]))


def temporal_paths(rrd: dict) -> set[str]:
    return {p for p, e in rrd.items() if e["rows"]}


# --------------------------------------------------------------------------- synthetic run
def sample(i: int) -> dict:
    """Distinct values for message i of every topic."""
    return {
        "t_ns": T0_NS + i * 1_000_000,
        "position": [0.70 + 1e-4 * i, 0.90 + 2e-4 * i, 0.75 + 1e-4 * i, 0.95 + 2e-4 * i],
        "velocity": [0.01 * i, 0.01 * i + 0.1, 0.01 * i + 0.2, 0.01 * i + 0.3],
        "effort": [1.0 + 1e-3 * i, 2.0 + 1e-3 * i, 3.0 + 1e-3 * i, 4.0 + 1e-3 * i],
        "force": [-5.0 - 1e-3 * i, 2e-3 * i],
        "multipliers": [5.0 + 1e-3 * i], "residual": [1e-6 * i], "velocity_residual": [-1e-6 * i],
        "applied_torque": [0.5 * i, -0.25 * i],
        "refused_commands": i, "command_timeouts": 2 * i, "safe_torque_active": bool(i % 2),
        "command": [i + 0.25, -i - 0.5],
        "ctl": {"q2d": [0.785 + 1e-5 * i], "q2d_dot": [0.5 + 1e-4 * i], "e_p": [1e-3 * i], "e_p_dot": [2e-3 * i],
                "lambda_d": [5.0 + 0.01 * i], "lambda_measured": [5.0 + 1e-3 * i], "lambda_tilde": [9e-3 * i],
                "e_lambda": [3e-3 * i], "s": [4e-3 * i, 5e-3 * i], "z1_tilde": [6e-3 * i, 7e-3 * i],
                "z2_tilde": [8e-3 * i, 9e-3 * i], "tau_raw": [0.3 * i, 0.4 * i], "tau": [0.2 * i, 0.1 * i],
                "rho": 1.0 + 0.01 * i, "v3": 0.5 * i, "compute_time_s": 1e-6 * i, "status": i % 5,
                "refused_states": i, "stale_events": 3 * i, "deadline_misses": 4 * i},
    }


def expected_series(s: dict) -> dict[str, float]:
    """Entity path → value for sample s, written out independently of rerun_log's code."""
    out = {}
    for f in ("position", "velocity", "effort"):
        for name, v in zip(NAMES, s[f]):
            out[f"/joint_states/{f}/{name}"] = v
    out["/contact_wrench/force/x"], out["/contact_wrench/force/y"] = s["force"]
    for f in ("multipliers", "residual", "velocity_residual"):
        out[f"/constraint_state/{f}/0"] = s[f][0]
    for r, v in zip(ROTORS, s["applied_torque"]):
        out[f"/constraint_state/applied_torque/{r}"] = v
    for f in ("refused_commands", "command_timeouts", "safe_torque_active"):
        out[f"/constraint_state/{f}"] = float(s[f])
    c = s["ctl"]
    for f in ("q2d", "e_p", "e_p_dot"):
        out[f"/controller/state/{f}/shoulder"] = c[f][0]
    for f in ("lambda_d", "lambda_measured", "lambda_tilde", "e_lambda"):
        out[f"/controller/state/{f}/0"] = c[f][0]
    out["/controller/state/s/0"], out["/controller/state/s/1"] = c["s"]
    for f in ("z1_tilde", "z2_tilde"):
        for j, v in zip(JOINTS, c[f]):
            out[f"/controller/state/{f}/{j}"] = v
    for f in ("tau_raw", "tau"):
        for r, v in zip(ROTORS, c[f]):
            out[f"/controller/state/{f}/{r}"] = v
    for f in ("rho", "v3", "compute_time_s", "status", "refused_states", "stale_events", "deadline_misses"):
        out[f"/controller/state/{f}"] = float(c[f])
    return out


def _stamp(msg_stamp, t_ns: int) -> None:
    msg_stamp.sec, msg_stamp.nanosec = divmod(t_ns, 1_000_000_000)


def make_messages(s: dict, state_stamp_ns: int):
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from fjr.msg import ConstraintState, ControllerState
    from fjr_common.interfaces import command_stamp_label

    js = JointState(name=NAMES, position=s["position"], velocity=s["velocity"], effort=s["effort"])
    _stamp(js.header.stamp, s["t_ns"])
    w = WrenchStamped()
    _stamp(w.header.stamp, s["t_ns"])
    w.wrench.force.x, w.wrench.force.y = s["force"]
    cs = ConstraintState(multipliers=s["multipliers"], residual=s["residual"],
                         velocity_residual=s["velocity_residual"], applied_torque=s["applied_torque"],
                         refused_commands=s["refused_commands"], command_timeouts=s["command_timeouts"],
                         safe_torque_active=s["safe_torque_active"])
    _stamp(cs.header.stamp, s["t_ns"])
    cmd = Float64MultiArray(data=s["command"])
    cmd.layout.dim = [MultiArrayDimension(label=command_stamp_label(s["t_ns"]), size=len(s["command"]),
                                          stride=len(s["command"]))]
    ctl = ControllerState(**s["ctl"])
    _stamp(ctl.header.stamp, s["t_ns"])
    _stamp(ctl.state_stamp, state_stamp_ns)
    return js, w, cs, cmd, ctl


class SyntheticPublisher:
    """Publishers of the five recorded topics in a RosProbe (reliable, depth 1000)."""

    def __init__(self, probe: RosProbe):
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from fjr.msg import ConstraintState, ControllerState

        self.probe = probe
        self.pubs = [probe.publisher(t, name, depth=1000) for t, name in (
            (JointState, "joint_states"), (WrenchStamped, "contact_wrench"), (ConstraintState, "constraint_state"),
            (Float64MultiArray, "effort_controller/commands"), (ControllerState, "controller/state"))]
        self.sent = 0

    def wait_matched(self, timeout: float = 20.0) -> None:
        for p in self.pubs:
            assert self.probe.wait_for_subscribers(p, 1, timeout), f"no subscriber on {p.topic_name}"

    def publish(self, count: int, rate_hz: float = RATE_HZ, stop: threading.Event | None = None) -> int:
        """Publish samples sent, sent+1, … paced at rate_hz (state_stamp = previous stamp)."""
        period = 1.0 / rate_hz
        t_next = time.perf_counter()
        for _ in range(count):
            if stop is not None and stop.is_set():
                break
            i = self.sent
            s = sample(i)
            for pub, msg in zip(self.pubs, make_messages(s, s["t_ns"] - 1_000_000)):
                pub.publish(msg)
            self.sent += 1
            t_next += period
            delay = t_next - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        return self.sent


def recorder_args(path: Path, *extra: str) -> list[str]:
    """Rerun fed every message (live_rate_hz 0), as these tests check it; the thinned live stream
    of the default is tested on its own (test_live_stream_is_thinned_and_the_bag_is_whole)."""
    return ["--ros-args", "-p", "sink:=save", "-p", f"path:={path}", "-p", "live_rate_hz:=0.0", *extra]


def received_counts(text: str) -> dict[str, int]:
    m = re.search(r"messages received: (.*?)(;|$)", text, re.M)
    assert m, f"no counts in the recorder's log:\n{text}"
    return {k: int(v) for k, v in (kv.split("=") for kv in m.group(1).split(", "))}


@pytest.fixture(scope="module")
def live_run(ros_domain, ros_env, tmp_path_factory):
    """Recorder (sink=save) + N messages of every topic at ~1 kHz, then SIGINT."""
    d = tmp_path_factory.mktemp("live")
    rrd = d / "out" / "run.rrd"
    bag = d / "out" / "run.mcap"
    rec = NodeProcess("recorder", recorder_args(rrd, "-p", f"bag_path:={bag}", "-p", f"stats_path:={d / 'stats.json'}"),
                      env=ros_env, log_dir=d, name="recorder")
    probe = RosProbe(ros_domain, "synthetic_publisher")
    try:
        pub = SyntheticPublisher(probe)
        pub.wait_matched()
        time.sleep(0.3)  # let every endpoint pair finish matching
        t0 = time.perf_counter()
        pub.publish(N)
        rate = N / (time.perf_counter() - t0)
        time.sleep(1.0)
        code = rec.stop(signal.SIGINT, timeout=15)
    finally:
        rec.stop(signal.SIGKILL)
        probe.close()
    return {"rrd": rrd, "bag": bag, "stats": d / "stats.json", "code": code, "log": rec.stdout + rec.stderr,
            "rate": rate, "proc": rec}


def test_bag_holds_every_message_read_by_an_independent_reader(live_run):
    """The ROS 2 bag (MCAP, rosbag2's profile), read back with mcap_ros2 — which decodes from the
    schemas stored in the file, not from our message classes: every message of every topic, in
    order, with its values."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(live_run["bag"], "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        decoded: dict[str, list] = {}
        # in write order (= per topic the order taken): equal receive stamps may tie in log-time order
        for _schema, channel, _message, msg in reader.iter_decoded_messages(log_time_order=False):
            decoded.setdefault(channel.topic, []).append(msg)
    assert schemas == {"/joint_states": "sensor_msgs/msg/JointState",
                       "/contact_wrench": "geometry_msgs/msg/WrenchStamped",
                       "/constraint_state": "fjr/msg/ConstraintState",
                       "/effort_controller/commands": "std_msgs/msg/Float64MultiArray",
                       "/controller/state": "fjr/msg/ControllerState"}
    assert {t: len(m) for t, m in decoded.items()} == {t: N for t in schemas}
    samples = [sample(i) for i in range(N)]
    for s, js, w, cs, cmd, ctl in zip(samples, *(decoded[t] for t in schemas)):
        assert js.header.stamp.sec * 1_000_000_000 + js.header.stamp.nanosec == s["t_ns"]
        assert list(js.position) == s["position"] and list(js.effort) == s["effort"]
        assert [w.wrench.force.x, w.wrench.force.y] == s["force"]
        assert list(cs.multipliers) == s["multipliers"] and cs.refused_commands == s["refused_commands"]
        assert list(cmd.data) == s["command"]
        assert list(ctl.q2d_dot) == s["ctl"]["q2d_dot"] and ctl.deadline_misses == s["ctl"]["deadline_misses"]
    stats = json.loads(live_run["stats"].read_text())
    assert stats["bag"]["counts"] == {t: N for t in schemas}


# --------------------------------------------------------------------------- live recording
def test_every_message_recorded_with_its_values(live_run):
    assert live_run["code"] == 0, live_run["proc"].log_tail()
    print(f"\nsynthetic publisher: {live_run['rate']:.0f} Hz")    # a figure of the host, not a check
    rrd = read_rrd(live_run["rrd"])
    samples = [sample(i) for i in range(N)]
    expected = [expected_series(s) for s in samples]
    stamps = [s["t_ns"] for s in samples]
    for path in expected[0]:
        assert path in rrd, f"{path} missing; have {sorted(rrd)}"
        e = rrd[path]
        assert e["rows"] == N, f"{path}: {e['rows']} rows, {N} published"
        got = by_time(e)
        assert sorted(got) == stamps, path
        np.testing.assert_array_equal([got[t] for t in stamps], [x[path] for x in expected], err_msg=path)
    # commands: command_index 0..N-1 with the published values, on the latest joint state's time
    for r, k in zip(ROTORS, range(2)):
        e = rrd[f"/effort_controller/commands/{r}"]
        assert e["rows"] == N
        order = np.argsort(e["seq"])
        assert [e["seq"][j] for j in order] == list(range(N))
        np.testing.assert_array_equal([e["v"][j] for j in order], [s["command"][k] for s in samples])
        t_cmd = np.array([e["t"][j] for j in order])
        assert np.all(np.diff(t_cmd) >= 0), "command sim_time must follow the joint states"
        assert list(t_cmd) == stamps               # each on its state's stamp (its label), on any host
    # q2d_dot: the ControllerState's own field, every message
    e = rrd["/controller/state/q2d_dot/shoulder"]
    assert e["rows"] == N
    for t, v in by_time(e).items():
        assert v == samples[(t - T0_NS) // 1_000_000]["ctl"]["q2d_dot"][0]
    # the arm: every 3rd joint state fed to Rerun (default arm_every_n)
    assert rrd["/arm/links"]["rows"] == -(-N // 3)
    assert rrd["/arm/surface"]["static"] and rrd["/arm"]["static"]
    # the recorder's own counts at exit agree
    counts = received_counts(live_run["log"])
    assert counts == {"joint_states": N, "contact_wrench": N, "constraint_state": N,
                      "effort_controller/commands": N, "controller/state": N}, counts


def test_live_stream_is_thinned_and_the_bag_is_whole(ros_domain, ros_env, tmp_path):
    """The default recorder feeds Rerun at live_rate_hz (100 Hz by stamp per topic; the plant's and the
    controller's state messages are decoded for their counters all the same) and writes every message to
    the bag: N messages at 1 ms stamps → one in ten logged, N in the bag, none missed."""
    rrd, bag, stats = tmp_path / "thin.rrd", tmp_path / "thin.mcap", tmp_path / "stats.json"
    rec = NodeProcess("recorder", ["--ros-args", "-p", "sink:=save", "-p", f"path:={rrd}", "-p", f"bag_path:={bag}",
                                   "-p", f"stats_path:={stats}"], env=ros_env, log_dir=tmp_path, name="recorder")
    probe = RosProbe(ros_domain, "thin_publisher")
    try:
        pub = SyntheticPublisher(probe)
        pub.wait_matched()
        time.sleep(0.3)  # let every endpoint pair finish matching
        pub.publish(N)
        from rclpy.duration import Duration
        assert all(p.wait_for_all_acked(Duration(seconds=60)) for p in pub.pubs)   # all in its reader's queue
        code = rec.stop(signal.SIGINT, timeout=15)
    finally:
        rec.stop(signal.SIGKILL)
        probe.close()
    assert code == 0, rec.log_tail()
    st = json.loads(stats.read_text())
    assert st["bag"]["counts"] == {t: N for t in st["bag"]["counts"]} and len(st["bag"]["counts"]) == 5
    assert st["counts"] == {k: N for k in st["counts"]}
    assert st["live_logged"] == {k: N // 10 for k in st["counts"]}    # stamps (commands: labels) 0, 10, 20, … ms
    got = read_rrd(rrd)
    assert got["/joint_states/position/shoulder"]["rows"] == N // 10
    assert got["/controller/state/v3"]["rows"] == N // 10
    assert got["/effort_controller/commands/elbow_rotor"]["rows"] == N // 10
    assert sorted(by_time(got["/joint_states/position/shoulder"])) == [sample(i)["t_ns"] for i in range(0, N, 10)]


def test_entity_layout_and_blueprint(live_run):
    from rerun.chunk import RrdReader

    rrd = read_rrd(live_run["rrd"])
    series = set(expected_series(sample(0))) | {f"/effort_controller/commands/{r}" for r in ROTORS} \
        | {"/controller/state/q2d_dot/shoulder"}
    arm = {f"/arm/{x}" for x in ("links", "joints", "rotors", "contact_force", "reference", "desired_force")}
    assert temporal_paths(rrd) == series | arm
    # every series has its static SeriesLines (name of the series)
    assert all(rrd[p]["static"] for p in series)
    reader = RrdReader(str(live_run["rrd"]))
    assert len(reader.blueprints()) == 1
    assert reader.recordings()[0].application_id == "fjr"


def test_offline_log_run_has_the_live_layout(live_run, tmp_path):
    from fjr_control.rerun_log import LIVE_ONLY, log_run
    from fjr_control.rundata import RunData

    rd = synthetic_rundata(50)
    out = log_run(rd, tmp_path / "offline.rrd")
    off = read_rrd(out)
    live = read_rrd(live_run["rrd"])
    assert set(off) == set(live) - set(LIVE_ONLY), (sorted(set(off) ^ (set(live) - set(LIVE_ONLY))))
    assert set(LIVE_ONLY) <= set(live)
    for p in temporal_paths(off):
        if not p.startswith("/arm/"):
            assert off[p]["rows"] == 50, p
    assert off["/arm/links"]["rows"] == 5
    np.testing.assert_array_equal(off["/joint_states/position/shoulder"]["v"], rd["q"][:, 0])
    np.testing.assert_array_equal(off["/joint_states/effort/elbow"]["v"],
                                  20.0 * (rd["qm"][:, 1] - rd["q"][:, 1]))
    np.testing.assert_array_equal(off["/effort_controller/commands/elbow_rotor"]["seq"], np.arange(50))
    assert isinstance(rd, RunData)


def synthetic_rundata(n_samples: int):
    from fjr_control.rerun_log import Geometry
    from fjr_control.rundata import RunData

    meta = {"joint_names": JOINTS, "rotor_joint_names": ROTORS, "link_lengths": [1.0, 1.0],
            "constraint.normal_angle": 0.0, "constraint.offset": 1.0, "constraint.dependent_joints": [1],
            "independent_joints": [0], "joint_stiffness": [20.0, 20.0]}
    geo = Geometry()
    rd = RunData(2, 1, n_samples, meta)
    for k in range(n_samples):
        t = k * 1e-3
        q2d = math.pi * (0.25 + math.sin(math.pi * t) / 24)
        q2 = 0.5 + 0.2 * t
        q = geo.reference_configuration([q2], [q2, -1.0])
        lamd = 5 + math.sin(math.pi * t)
        rd.append(t=t, q=q, qd=[0.2, -0.1], qm=q + 0.01 * k, qmd=[0.01, 0.02], lam=[5.0 + t], lamd=[lamd],
                  lamd_task=[lamd], q2=[q2], q2dot=[0.2], q2d=[q2d], q2d_dot=[0.1], q2d_task=[q2d],
                  q2d_dot_task=[0.1], e_lam=[0.1 * t], s=[t, 2 * t], z1_tilde=[t, -t], z2_tilde=[2 * t, -2 * t],
                  rho=1 + t, V3=1 + 10 * t, tau_raw=[10 + t, 5 - t], tau=[10 + t, 5 - t],
                  x_ee=geo.points(q)[-1], force=[-5.0 - t, 0.0], sigma=[0.0], sigma_dot=[0.0],
                  compute_time_s=1e-5)
    return rd


def test_geometry_forward_kinematics_and_reference_point():
    from fjr_control.rerun_log import Geometry

    geo = Geometry()
    np.testing.assert_allclose(geo.points([0.0, math.pi / 2]), [[0, 0], [1, 0], [1, 1]], atol=1e-12)
    q = geo.reference_configuration([math.pi / 4], [0.5, 1.0])
    assert q[0] == math.pi / 4
    assert geo.points(q)[-1][0] == pytest.approx(1.0, abs=1e-10)      # on the wall x = 1
    tilted = Geometry(normal_angle=0.3, offset=1.2)
    q = tilted.reference_configuration([0.4], [0.4, 0.8])
    assert tilted.normal @ tilted.points(q)[-1] == pytest.approx(1.2, abs=1e-10)


# --------------------------------------------------------------------------- with the real plant
def test_real_plant_lockstep_every_state_recorded(ros_domain, ros_env, tmp_path, launch_node):
    """Plant in lockstep for 0.3 s answered by the test (command + ControllerState)."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from fjr.msg import ControllerState

    rrd = tmp_path / "plant.rrd"
    rec = launch_node("recorder", *recorder_args(rrd), name="recorder")
    probe = RosProbe(ros_domain, "test_controller")
    try:
        assert probe.spin_until(lambda: all(probe.node.count_subscribers(t) >= 1 for t in (
            "/joint_states", "/contact_wrench", "/constraint_state")), 20), rec.log_tail()
        plant = launch_node("plant", "--ros-args", "-p", "timing_mode:=lockstep", "-p", "duration_s:=0.3",
                            "-p", "start_after_subscribers:=2", name="plant")
        assert probe.spin_until(lambda: probe.node.count_publishers("/constraint_state") >= 1, 20), plant.log_tail()
        probe.spin_for(0.5)   # the plant's writers match the recorder's readers meanwhile
        cmd_pub = probe.publisher(Float64MultiArray, "effort_controller/commands", depth=1000)
        ctl_pub = probe.publisher(ControllerState, "controller/state", depth=1000)
        assert probe.wait_for_subscribers(cmd_pub, 2, 20) and probe.wait_for_subscribers(ctl_pub, 1, 20)
        sent_cmd, sent_ctl = [], []

        def answer(js):
            k = len(sent_cmd)
            ctl = ControllerState(q2d=[0.78 + 1e-4 * k], e_p=[js.position[0]], tau=list(js.effort[:2]),
                                  rho=float(k), v3=0.5 * k)
            ctl.header.stamp = js.header.stamp
            ctl.state_stamp = js.header.stamp
            ctl_pub.publish(ctl)
            tau = list(js.effort[:2])        # K (q_m − q): holds the rotors where they are
            cmd_pub.publish(Float64MultiArray(data=tau))
            sent_cmd.append(tau)
            sent_ctl.append(ctl)

        probe.subscribe(WrenchStamped, "contact_wrench")   # the plant starts when both have their readers
        states = probe.subscribe(JointState, "joint_states", answer)
        assert probe.spin_until(lambda: plant.returncode is not None, 30), plant.log_tail()
        assert plant.returncode == 0, plant.log_tail()
        probe.spin_for(0.5)
        assert rec.stop(signal.SIGINT, timeout=15) == 0, rec.log_tail()
    finally:
        probe.close()

    got = read_rrd(rrd)
    # Published: states 0..300, and state 0 again each time nobody had answered it within
    # lockstep_timeout_s (e.g. while the test's subscription was still being matched).
    m = re.search(r"state 0 re-published (\d+) time", plant.stdout + plant.stderr)
    assert m, plant.log_tail()
    published = 301 + int(m.group(1))
    stamps = sorted({s.header.stamp.sec * 10**9 + s.header.stamp.nanosec for s in states.msgs})
    assert len(stamps) == 301, len(stamps)
    last = {s.header.stamp.sec * 10**9 + s.header.stamp.nanosec: s for s in states.msgs}
    for f in ("position", "velocity", "effort"):
        for j, name in enumerate(NAMES):
            e = got[f"/joint_states/{f}/{name}"]
            assert e["rows"] == published, (f, name, e["rows"], published)
            series = by_time(e)
            np.testing.assert_array_equal([series[t] for t in stamps],
                                          [getattr(last[t], f)[j] for t in stamps])
    for p in ("/contact_wrench/force/x", "/constraint_state/multipliers/0", "/constraint_state/residual/0"):
        assert got[p]["rows"] == published, p
    e = got["/effort_controller/commands/shoulder_rotor"]
    assert e["rows"] == len(sent_cmd)
    order = np.argsort(e["seq"])
    np.testing.assert_array_equal([e["v"][j] for j in order], [c[0] for c in sent_cmd])
    e = got["/controller/state/rho"]
    assert e["rows"] == len(sent_ctl)
    np.testing.assert_array_equal(sorted(e["v"]), [float(k) for k in range(len(sent_ctl))])
    counts = received_counts(rec.stdout + rec.stderr)
    assert counts["joint_states"] == published and counts["effort_controller/commands"] == len(sent_cmd)


# --------------------------------------------------------------------------- stopping mid-run
@pytest.mark.parametrize("sig, loop", [(signal.SIGINT, "waitset"), (signal.SIGTERM, "waitset"),
                                       (signal.SIGTERM, "executor")],
                         ids=["SIGINT", "SIGTERM", "SIGTERM-executor"])
def test_file_complete_after_signal_mid_run(sig, loop, ros_domain, tmp_path, launch_node):
    rrd = tmp_path / "mid.rrd"
    rec = launch_node("recorder", *recorder_args(rrd, "-p", f"loop:={loop}"), name="recorder")
    probe = RosProbe(ros_domain, "mid_publisher")
    stop = threading.Event()
    try:
        pub = SyntheticPublisher(probe)
        pub.wait_matched()
        th = threading.Thread(target=pub.publish, args=(5000,), kwargs={"stop": stop}, daemon=True)
        th.start()
        time.sleep(0.8)
        assert rec.running()
        code = rec.stop(sig, timeout=15)      # while messages keep coming
        stop.set()
        th.join(5)
    finally:
        stop.set()
        probe.close()
    assert code == 0, rec.log_tail()
    log = rec.stdout + rec.stderr
    assert ("SIGINT" if sig == signal.SIGINT else "SIGTERM") in log
    counts = received_counts(log)
    got = read_rrd(rrd)                     # readable to the end
    assert 100 < counts["joint_states"] <= pub.sent
    for f in ("position", "velocity", "effort"):
        for name in NAMES:
            assert got[f"/joint_states/{f}/{name}"]["rows"] == counts["joint_states"]
    assert got["/contact_wrench/force/x"]["rows"] == counts["contact_wrench"]
    assert got["/effort_controller/commands/elbow_rotor"]["rows"] == counts["effort_controller/commands"]
    assert got["/controller/state/v3"]["rows"] == counts["controller/state"]


# --------------------------------------------------------------------------- bad sinks
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_bad_sink_parameters_exit_2_and_the_plant_keeps_publishing(ros_domain, ros_env, tmp_path, launch_node):
    from sensor_msgs.msg import JointState

    port = _free_port()
    cases = [
        (["-p", "sink:=stream"], "sink"),
        (["-p", "sink:=connect", "-p", f"url:=rerun+http://127.0.0.1:{port}/proxy"], "url"),
        (["-p", "sink:=connect+save", "-p", "url:=http://127.0.0.1:9876", "-p", f"path:={tmp_path}/x.rrd"], "url"),
        (["-p", "sink:=save", "-p", "path:=/proc/x.rrd"], "path"),
        (["-p", "sink:=save+connect", "-p", "path:=/proc/no_such_dir/x.rrd"], "path"),
        (["-p", "sink:=save", "-p", f"path:={tmp_path}"], "path"),
        (["-p", "sinkk:=save"], "sinkk"),
        (["-p", "sink:=spawn"], "sink"),          # no display here (DISPLAY unset below)
    ]
    headless = {k: v for k, v in ros_env.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    plant = launch_node("plant", name="plant")          # realtime, runs until stopped
    probe = RosProbe(ros_domain, "watcher")
    try:
        probe.subscribe(WrenchStamped, "contact_wrench")
        states = probe.subscribe(JointState, "joint_states")
        assert probe.spin_until(lambda: len(states) > 50, 20), plant.log_tail()
        before, t0 = len(states), time.monotonic()
        bad = [launch_node("recorder", "--ros-args", *args, name=f"bad{k}", env=headless)
               for k, (args, _) in enumerate(cases)]
        assert probe.spin_until(lambda: all(b.returncode is not None for b in bad), 60), \
            [b.log_tail() for b in bad if b.returncode is None]
        for b, (args, param) in zip(bad, cases):
            assert b.returncode == 2, b.log_tail()
            assert re.search(rf"fjr recorder: .*parameter '{param}'", b.stderr), (args, b.stderr)
            assert len(b.stderr.strip().splitlines()) == 1, b.stderr
        probe.spin_for(0.3)
        # the plant published all along (realtime, 1 kHz; allow for a loaded machine)
        assert len(states) - before > 200 * (time.monotonic() - t0), "the plant stopped publishing"
        assert plant.running()
    finally:
        probe.close()


def _stop_group(proc: subprocess.Popen, wait_s: float = 3.0) -> None:
    """Stop a process started with start_new_session=True and everything in its group:
    the ``rerun`` script starts the viewer binary as a child, which outlives a signal to
    the script alone."""
    import os

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            proc.poll()                      # reap the script, so only live members remain
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.1)
    proc.poll()


def test_connect_and_save_both_get_every_message(ros_domain, tmp_path, launch_node):
    """sink=connect+save against a real Rerun gRPC server (``rerun --port P --save``)."""
    import shutil

    port = _free_port()
    server_rrd = tmp_path / "server.rrd"
    exe = shutil.which("rerun")
    assert exe, "the rerun CLI (rerun-sdk) is not on PATH"
    with open(tmp_path / "server.log", "wb") as log:
        server = subprocess.Popen([exe, "--port", str(port), "--save", str(server_rrd)], stdout=log,
                                  stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    probe = None
    try:
        end = time.monotonic() + 20
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                assert time.monotonic() < end and server.poll() is None, (tmp_path / "server.log").read_text()
                time.sleep(0.1)
        rec = launch_node("recorder", "--ros-args", "-p", "sink:=connect+save", "-p",
                          f"url:=rerun+http://127.0.0.1:{port}/proxy", "-p", f"path:={tmp_path}/own.rrd",
                          "-p", "live_rate_hz:=0.0", name="recorder")
        probe = RosProbe(ros_domain, "connect_publisher")
        pub = SyntheticPublisher(probe)
        pub.wait_matched()
        time.sleep(0.3)
        pub.publish(200)
        time.sleep(0.5)
        assert rec.stop(signal.SIGINT, timeout=20) == 0, rec.log_tail()
    finally:
        if probe is not None:
            probe.close()
        _stop_group(server)
    assert "unable to connect" not in rec.stdout + rec.stderr
    own, remote = read_rrd(tmp_path / "own.rrd"), read_rrd(server_rrd)
    for p in ("/joint_states/position/elbow", "/controller/state/v3", "/effort_controller/commands/shoulder_rotor"):
        assert own[p]["rows"] == remote[p]["rows"] == 200, p
        assert own[p]["v"] == remote[p]["v"], p


# --------------------------------------------------------------------------- figures
def test_figures_command_writes_five_pngs(tmp_path):
    from fjr_control.figures import FIGURES

    rd = synthetic_rundata(400)
    npz = rd.save(tmp_path / "run.npz")
    out = tmp_path / "fig"
    r = subprocess.run([sys.executable, "-m", "fjr_control.figures", str(npz), "-o", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert len(data) > 5000 and data[:8] == b"\x89PNG\r\n\x1a\n", name
    assert sorted(p.name for p in out.iterdir()) == sorted(FIGURES)

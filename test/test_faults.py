"""Faults (issue #10 §1): what the closed loop does when a part of it fails, on real processes.

Every test runs the installed executables (``install/fjr/lib/fjr/*``, what ``ros2 run fjr``
starts) on the module's own ROS_DOMAIN_ID, localhost only (conftest.py), with
``config/tuned.yaml``; a probe node in the test process observes (and, for 4a, feeds). The
faults are real: SIGKILL, SIGSTOP/SIGCONT, stamps that go back, a clock that nobody
drives. Each test prints what it measured (run ``pytest -s``): the README's fault table.

Here so far (the other rows of the issue's table are still to be written):

1. commands stop (realtime): the controller is SIGKILLed; the plant's command watchdog
   brakes within command_timeout_periods (+ the periods a late tick skipped), keeps
   publishing, and lets a restarted controller's commands back in (the run is recorded:
   the states, joint states and commands are read from the recorder's bag);
4a. stamps going back → refused, counted, answered with the safe command, never non-finite.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest

from fjr_common.interfaces import parse_command_stamp
from fjr_control.sim import load_config
from fjr_plant.plant_config import build_plant

from conftest import CONFIG, NodeProcess, RosProbe

rclpy = pytest.importorskip("rclpy")
from fjr.msg import ConstraintState, ControllerState  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

pytestmark = pytest.mark.timeout(90)

TUNED = CONFIG / "tuned.yaml"
PV, CV = load_config(TUNED)                 # validated plant / controller values of the file
DT_NS = round(1e9 / PV["rate_hz"])          # control period (1 ms)
TIMEOUT_PERIODS = PV["command_timeout_periods"]
K = np.asarray(PV["joint_stiffness"], float)
B = PV["brake_damping"]
RATE = np.asarray(CV["torque_rate_limit"], float)
START_TIMEOUT = 30.0                        # s, for a node to come up (imports, compiled code)
DEPTH = 20000                               # probe queues deeper than any run: nothing dropped
OK_STATUS = (ControllerState.STATUS_OK, ControllerState.STATUS_SATURATED)
STALE = ControllerState.STATUS_STALE
REFUSED = ControllerState.STATUS_REFUSED


# --------------------------------------------------------------------------- helpers
def ros_args(*, params=TUNED, **overrides) -> list[str]:
    args = ["--ros-args", "--params-file", str(params)]
    for k, v in overrides.items():
        args += ["-p", f"{k.replace('__', '.')}:={v}"]
    return args


def plant_args(**overrides) -> list[str]:
    return ros_args(timing_mode="realtime", **overrides)


def controller_args(**overrides) -> list[str]:
    """The controller against a realtime plant: stamps are wall-clock sim time, no /clock."""
    return ros_args(**{"use_sim_time": "false", **overrides})


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def label_ns(cmd) -> int:
    ns = parse_command_stamp(cmd.layout)
    assert ns is not None, cmd.layout
    return ns


def set_stamp(header, ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(int(ns), 1_000_000_000)


def brake(js) -> np.ndarray:
    """The plant's 'brake' safe torque K(q_m − q) − b q̇_m at a published joint state."""
    n = len(K)
    pos, vel = np.asarray(js.position, float), np.asarray(js.velocity, float)
    return K * (pos[n:2 * n] - pos[:n]) - B * vel[n:2 * n]


def window_max(t, x, lo, hi) -> float:
    sel = (t >= lo) & (t < hi)
    assert sel.any(), (lo, hi, t[:1], t[-1:])
    return float(np.abs(x[sel]).max())


def connected(probe, *topics: str) -> bool:
    subs = {s.topic_name: s for s in probe.node.subscriptions}
    return all(subs[t].get_publisher_count() >= 1 for t in topics)


def read_bag(path):
    """{topic: [(msg, log_time_ns, publish_time_ns)]} read with mcap_ros2 (the file's own schemas)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        for _schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((msg, message.log_time, message.publish_time))
    return schemas, out


# --------------------------------------------------------------------------- a recorded loop
class Bag:
    """A recorder's bag, read back: the plant's states by sequence, commands and controller
    states in publish order, each with its publish (source) wall time in seconds."""

    def __init__(self, path):
        self.schemas, raw = read_bag(path)
        cs = sorted(raw.get("/constraint_state", []), key=lambda e: e[0].sequence)
        self.cs = [m for m, _, _ in cs]
        self.cs_pub = np.array([p for _, _, p in cs]) * 1e-9
        self.stamps = np.array([stamp_ns(m) for m in self.cs], dtype=np.int64)
        self.applied = np.array([list(m.applied_torque) for m in self.cs])
        self.js = {stamp_ns(m): m for m, _, _ in raw.get("/joint_states", [])}
        self.wrench_stamps = sorted(stamp_ns(m) for m, _, _ in raw.get("/contact_wrench", []))
        cmds = sorted(raw.get("/effort_controller/commands", []), key=lambda e: e[2])
        self.cmds = [m for m, _, _ in cmds]
        self.cmd_pub = np.array([p for _, _, p in cmds]) * 1e-9
        self.labels = np.array([label_ns(m) for m in self.cmds], dtype=np.int64)
        self.tau = np.array([list(m.data) for m in self.cmds])
        st = sorted(raw.get("/controller/state", []), key=lambda e: e[2])
        self.st = [m for m, _, _ in st]
        self.st_pub = np.array([p for _, _, p in st]) * 1e-9


def start_recorded_loop(start, probe, d, *, plant=None, controller=None, name="controller"):
    """Controller + recorder (sink save, bag) up and seen in the graph, then the plant (which
    waits for both on joint_states and for the recorder and the probe's monitor on
    constraint_state). The probe's monitor is depth 1: it always holds a recent state and
    never falls behind (the record is the bag)."""
    mon = probe.subscribe(ConstraintState, "constraint_state", depth=1)
    ctrl = start("controller", controller_args(**(controller or {})), name)
    rec = start("recorder", ros_args(sink="save", path=d / "run.rrd", bag_path=d / "run.mcap",
                                     stats_path=d / "recorder.json"), "recorder")
    node = probe.node
    assert probe.spin_until(lambda: node.count_publishers("/effort_controller/commands") >= 1
                            and node.count_subscribers("/effort_controller/commands") >= 1
                            and node.count_subscribers("/controller/state") >= 1, START_TIMEOUT), \
        ctrl.log_tail() + rec.log_tail()
    probe.spin_for(0.5)                   # let the recorder match the controller's publishers
    pl = start("plant", plant_args(**{"start_after_subscribers": 2, "start_after_observers": 2,
                                      "stats_path": d / "plant.json", **(plant or {})}), "plant")
    assert probe.spin_until(lambda: len(mon) > 0, START_TIMEOUT), pl.log_tail() + ctrl.log_tail()
    return mon, ctrl, rec, pl


def sim_now(mon) -> float:
    return stamp_ns(mon.last) * 1e-9


# =========================================================================== rows 1 and 2: one run
KILL_AT_S = 2.0               # sim time at which controller A is killed
B_RUN_S = 3.2                 # sim time B runs after its commands are in force


@pytest.fixture(scope="module")
def restart_run(ros_domain, ros_env, tmp_path_factory):
    """Realtime plant + controller A + recorder; A SIGKILLed at 2 s of sim time; controller
    B (same file) started as soon as the plant reports the timeout; the plant stops itself
    B_RUN_S, then SIGINT to the plant (it writes states_published), B and the recorder."""
    import json

    d = tmp_path_factory.mktemp("restart")
    procs: list[NodeProcess] = []

    def start(exe, args, name):
        p = NodeProcess(exe, args, env=ros_env, log_dir=d, name=name)
        procs.append(p)
        return p

    probe = RosProbe(ros_domain, "fault_probe")
    logs = lambda: "\n".join(p.log_tail() for p in procs)  # noqa: E731
    try:
        mon, a, rec, plant = start_recorded_loop(start, probe, d, name="controller_a")
        assert probe.spin_until(lambda: sim_now(mon) >= KILL_AT_S, 10.0), logs()
        kill_wall = time.time()
        a.proc.send_signal(signal.SIGKILL)
        a.wait(5.0)
        k_kill = stamp_ns(mon.last)
        # the plant brakes: a recent state reports the safe torque
        assert probe.spin_until(lambda: mon.last.safe_torque_active and stamp_ns(mon.last) > k_kill, 2.0), logs()
        b_launch_wall = time.time()
        b = start("controller", controller_args(), "controller_b")
        # B's commands in force: a recent state without the safe torque
        assert probe.spin_until(lambda: not mon.last.safe_torque_active, START_TIMEOUT), logs()
        b_in_force_wall, t_back = time.time(), sim_now(mon)
        assert probe.spin_until(lambda: sim_now(mon) >= t_back + B_RUN_S, 2 * B_RUN_S + 5.0), logs()
        # SIGINT: the plant writes its stats (states_published); the recorder drains its queues
        plant_rc = plant.stop(signal.SIGINT)
        probe.spin_for(0.3)
        b_rc = b.stop(signal.SIGINT)
        rec_rc = rec.stop(signal.SIGINT, timeout=15.0)
        assert rec_rc == 0, logs()
        yield dict(kill_wall=kill_wall, b_launch_wall=b_launch_wall, b_in_force_wall=b_in_force_wall,
                   plant_rc=plant_rc, b_rc=b_rc, bag=Bag(d / "run.mcap"),
                   plant_stats=json.loads((d / "plant.json").read_text()), logs=logs)
    finally:
        for p in procs:
            p.stop(signal.SIGKILL)
        probe.close()


def restart_events(r):
    """Indices into the bag's states: arr (the state current when A's last applied command
    arrived), T (the first state reporting the watchdog's timeout), R (B's commands back)."""
    bag = r["bag"]
    a_cmds = np.flatnonzero(bag.cmd_pub < r["kill_wall"])
    for c in reversed(a_cmds):
        hit = np.flatnonzero(np.all(bag.applied == bag.tau[c], axis=1) & (bag.stamps > bag.labels[c]))
        if hit.size:
            i_arr = int(hit[0]) - 1
            break
    else:
        pytest.fail("no constraint_state reports any of controller A's commands as applied")
    cs = bag.cs
    iT = next(i for i in range(i_arr + 1, len(cs))
              if cs[i].safe_torque_active and cs[i].command_timeouts > cs[i_arr].command_timeouts)
    b_cmds = np.flatnonzero(bag.cmd_pub >= r["b_launch_wall"])
    b_taus = {tuple(bag.tau[c]) for c in b_cmds}
    iR = next(i for i in range(iT + 1, len(cs)) if not cs[i].safe_torque_active)
    return i_arr, iT, iR, b_cmds, b_taus


def test_commands_stop_plant_brakes_keeps_publishing_and_resumes(restart_run):
    r = restart_run
    assert r["plant_rc"] == 0 and r["b_rc"] == 0, r["logs"]()
    bag = r["bag"]
    cs, stamps, applied = bag.cs, bag.stamps, bag.applied
    assert [m.sequence for m in cs] == list(range(r["plant_stats"]["states_published"]))
    i_arr, iT, iR, b_cmds, b_taus = restart_events(r)
    arr, T, R = cs[i_arr], cs[iT], cs[iR]
    periods = int((stamps[iT] - stamps[i_arr]) // DT_NS)
    skipped = T.skipped_states - arr.skipped_states
    assert T.command_timeouts == arr.command_timeouts + 1
    # the watchdog fires at the tick command_timeout_periods + 1 periods after the arrival; the
    # state after that tick says so; a late tick postpones it by at most the periods it skipped
    assert TIMEOUT_PERIODS + 2 <= periods <= TIMEOUT_PERIODS + 2 + skipped, (periods, skipped)
    # braking until B's commands: one timeout, the safe torque on every state
    assert all(m.safe_torque_active and m.command_timeouts == T.command_timeouts for m in cs[iT:iR])
    assert R.command_timeouts == T.command_timeouts
    assert tuple(R.applied_torque) in b_taus, "the torque that ended the safe interval is not B's"
    # the brake: applied over the period ending at state k = K(q_m − q) − b q̇_m at state k − 1
    # (after a late tick the brake was re-evaluated at states that were not published: skipped)
    pairs = [i for i in range(iT, iR) if stamps[i] - stamps[i - 1] == DT_NS]
    worst = max(float(np.abs(applied[i] - brake(bag.js[int(stamps[i - 1])])).max()) for i in pairs)
    assert len(pairs) >= 0.3 * (iR - iT), (len(pairs), iR - iT)
    assert worst <= 1e-12, worst
    # it keeps publishing: states without a gap in sequence (checked above), sim time following
    # the plant's own publish wall clock
    sim_span = (stamps[iR] - stamps[iT]) * 1e-9
    wall_span = bag.cs_pub[iR] - bag.cs_pub[iT]
    assert sim_span > 0.3 and abs(sim_span - wall_span) < 0.02 * wall_span + 0.02, (sim_span, wall_span)
    bg = cs[int(np.searchsorted(bag.cs_pub, r["kill_wall"])) - 1].command_timeouts
    print(f"\n[1 commands stop] A SIGKILLed at t = {stamps[i_arr] * 1e-9:.3f} s; brake reported {periods} periods "
          f"after A's last command arrived (command_timeout_periods {TIMEOUT_PERIODS}; {skipped} periods skipped "
          f"by late ticks meanwhile), published {(bag.cs_pub[iT] - r['kill_wall']) * 1e3:.1f} ms after the SIGKILL; "
          f"command_timeouts {arr.command_timeouts} → {T.command_timeouts}; applied = K(q_m − q) − b q̇_m on "
          f"{len(pairs)} of {iR - iT} braking states (the others follow a late tick), max |Δ| {worst:.1e} N·m; "
          f"{iR - iT} states over {sim_span:.3f} s of sim / {wall_span:.3f} s of wall; B's commands in force "
          f"{(bag.cs_pub[iR] - r['b_launch_wall']):.2f} s after B's launch; background: {bg} timeouts in the "
          f"{stamps[i_arr] * 1e-9:.1f} s before the kill under this machine's load; "
          f"plant over the run: {r['plant_stats']['late_ticks']} late ticks, {r['plant_stats']['skipped_states']} "
          f"of {r['plant_stats']['states_due']} states skipped")


# =========================================================================== row 4a: stamps go back
def test_clock_jumping_back_states_refused_with_the_safe_command(launch_node, probe):
    """A probe feeds the controller joint states + wrenches (the plant's initial state, real
    messages) whose stamps run forward, jump back, then run forward again past the jump."""
    plant = build_plant(PV)
    x, force = plant.sim.x.copy(), plant.sim.outputs().force
    n = len(K)
    js_pub = probe.publisher(JointState, "joint_states")
    wr_pub = probe.publisher(WrenchStamped, "contact_wrench")
    cmds = probe.subscribe(Float64MultiArray, "effort_controller/commands")
    st = probe.subscribe(ControllerState, "controller/state")
    ctrl = launch_node("controller", *controller_args(state_timeout_s=10.0), name="controller_fed")
    assert probe.wait_for_subscribers(js_pub, 1, START_TIMEOUT), ctrl.log_tail()
    assert probe.wait_for_subscribers(wr_pub, 1, 5.0), ctrl.log_tail()
    assert probe.spin_until(lambda: connected(probe, "/effort_controller/commands", "/controller/state"), 10.0)
    probe.spin_for(0.3)

    def send(ns):
        js = JointState()
        set_stamp(js.header, ns)
        js.name = list(PV["joint_names"]) + list(PV["rotor_joint_names"])
        js.position = [*map(float, x[:n]), *map(float, x[2 * n:3 * n])]
        js.velocity = [*map(float, x[n:2 * n]), *map(float, x[3 * n:])]
        wr = WrenchStamped()
        set_stamp(wr.header, ns)
        wr.wrench.force.x, wr.wrench.force.y = float(force[0]), float(force[1])
        before = len(st)
        wr_pub.publish(wr)
        js_pub.publish(js)
        assert probe.spin_until(lambda: len(st) > before and len(cmds) > before, 5.0), ctrl.log_tail()
        return st.msgs[before], np.array(cmds.msgs[before].data), label_ns(cmds.msgs[before])

    ms = 1_000_000
    forward = [k * ms for k in range(10)]                   # 0 … 9 ms
    back = [5 * ms, 5 * ms + 1, 0, 8 * ms, 9 * ms - 1]      # older than the last accepted 9 ms
    again = [9 * ms, 10 * ms, 11 * ms]                      # the same stamp (a re-offer), then newer
    out = [(ns, *send(ns)) for ns in forward + back + again]
    safe = K * (x[2 * n:3 * n] - x[:n]) - CV["brake_damping"] * x[3 * n:]   # at the last accepted state
    for ns, s, tau, lab in out:
        assert lab == ns and np.isfinite(tau).all() and np.isfinite(s.tau).all()
    refused = [(ns, s, tau) for ns, s, tau, _ in out if s.status == REFUSED]
    assert [ns for ns, _, _ in refused] == back
    assert [s.refused_states for _, s, _ in refused] == list(range(1, len(back) + 1))
    for ns, s, tau in refused:
        np.testing.assert_allclose(tau, safe, rtol=0, atol=1e-9, err_msg=str(ns))
        assert math.isnan(s.tau_raw[0]) and list(s.tau) == list(tau)
    accepted = [(ns, s) for ns, s, _, _ in out if s.status in OK_STATUS]
    assert [ns for ns, _ in accepted] == forward + again
    assert accepted[-1][1].refused_states == len(back) and accepted[-1][1].answered_states == len(forward + again)
    # the controller keeps its own time: e_λ integrated over 0 … 11 ms, the jump back ignored
    print(f"\n[4a stamps back] {len(back)} states with older stamps refused (refused_states 1 … {len(back)}), "
          f"each answered with the safe command {np.round(safe, 4).tolist()} N·m (= K(q_m − q) − b q̇_m at the last "
          f"accepted state, max |Δ| {max(np.abs(t - safe).max() for _, _, t in refused):.1e}); the re-offered 9 ms and "
          f"the newer 10, 11 ms answered; {len(out)} commands, all finite")
    assert ctrl.stop(signal.SIGINT) == 0, ctrl.log_tail()

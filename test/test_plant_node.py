"""The plant node (fjr_plant/plant_node.py) as a real process, observed through its topics.

The plant runs from the colcon install (``install/fjr/lib/fjr/plant``, what
``ros2 run fjr plant`` starts) on the module's own ROS_DOMAIN_ID; a probe node in the
test process subscribes, answers and publishes (conftest.py). No middleware is mocked.

* realtime at 200 Hz: publish rate, message layout, the static initial contact force,
  residuals; commands applied, and bad ones refused with the safe torque;
* lockstep: a fixed torque sequence agrees with fjr_plant.Simulator run here; a
  state-dependent sequence (with refused answers) is bit-for-bit repeatable; the
  start-up re-publication of state 0 and the timeouts; exit 0 at duration_s;
* namespaces and remapping; parameters as the node's parameter services report them;
* every test/configs/bad file (and an initial state off the constraint) → exit 2 and one line
  on stderr naming the parameter.
"""

from __future__ import annotations

import math
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fjr_common.params import load_yaml_section
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant

from fjr.msg import ConstraintState
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.srv import DescribeParameters, GetParameters
from rclpy.parameter import parameter_value_to_python
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from conftest import BAD_DIR, CONFIG, NodeProcess, RosProbe

pytestmark = pytest.mark.timeout(60)

PAPER = CONFIG / "paper.yaml"
NAMES = ["shoulder", "elbow", "shoulder_rotor", "elbow_rotor"]
DT = 1e-3                      # paper.yaml: rate_hz 1000
START_TIMEOUT = 20.0           # s, for a plant to start publishing (imports, compiled code)


def plant_args(*, params=PAPER, ros_args=(), **overrides) -> list[str]:
    args = ["--ros-args", "--params-file", str(params)]
    for k, v in overrides.items():
        args += ["-p", f"{k.replace('__', '.')}:={v}"]
    return args + list(ros_args)


def reference_plant(**overrides):
    """The plant of paper.yaml built here, without ROS (the offline loader)."""
    values = {**load_yaml_section(PAPER, "plant"), **overrides}
    return build_plant(PLANT_SCHEMA.validate(values))


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def command(values) -> Float64MultiArray:
    return Float64MultiArray(data=[float(v) for v in values])


# =========================================================================== realtime
@pytest.fixture(scope="class")
def realtime_plant(ros_env, tmp_path_factory):
    """One realtime plant at 200 Hz for the realtime tests; stopped with SIGINT (→ exit 0)."""
    p = NodeProcess("plant", plant_args(timing_mode="realtime", rate_hz=200.0), env=ros_env,
                    log_dir=tmp_path_factory.mktemp("realtime"), name="plant_realtime")
    yield p
    rc = p.stop(signal.SIGINT)
    assert rc == 0, p.log_tail()


class TestRealtime:
    """One realtime plant at 200 Hz shared by these tests (class scope: gone before the next)."""

    def test_rate_and_messages(self, realtime_plant, probe):
        js = probe.subscribe(JointState, "joint_states")
        wr = probe.subscribe(WrenchStamped, "contact_wrench")
        cs = probe.subscribe(ConstraintState, "constraint_state")
        assert probe.spin_until(lambda: len(js) and len(wr) and len(cs), START_TIMEOUT), \
            realtime_plant.log_tail()
        t0 = time.monotonic()
        probe.spin_for(2.0)
        t1 = time.monotonic()
        n_in_window = sum(t0 <= t <= t1 for t in js.times)
        rate = n_in_window / (t1 - t0)
        # a figure, not a check (it depends on the host): the accounting below is exact on any host
        print(f"\nrealtime plant at 200 Hz: measured {rate:.1f} Hz over {t1 - t0:.2f} s")

        # in order, on the sim-time grid k·dt; a gap is a late tick that integrated the missed
        # periods, and the plant counts every such state in constraint_state.skipped_states
        stamps = np.array([stamp_ns(m) for m in js.msgs])
        gaps = np.diff(stamps)
        assert np.all(gaps > 0) and np.all(gaps % 5_000_000 == 0), np.unique(gaps)
        assert stamps[0] % 5_000_000 == 0
        # constraint_state: every 10th state in realtime (observe_every_n auto) and each change; it
        # accounts for every state: state index k = published − 1 + skipped, exactly
        for c in cs.msgs:
            assert stamp_ns(c) // 5_000_000 == c.states_published - 1 + c.skipped_states
        seqs = [c.sequence for c in cs.msgs]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        steps = np.diff([c.states_published for c in cs.msgs])
        assert steps.min() >= 1 and steps.max() <= 10, np.unique(steps)
        js_by_stamp = {stamp_ns(m): i for i, m in enumerate(js.msgs)}
        inside = [c for c in cs.msgs if stamp_ns(c) in js_by_stamp]
        if len(inside) >= 2:                      # published states between two constraint states
            a, b = inside[0], inside[-1]
            assert js_by_stamp[stamp_ns(b)] - js_by_stamp[stamp_ns(a)] == b.states_published - a.states_published
            assert b.skipped_states - a.skipped_states == int(
                (gaps[js_by_stamp[stamp_ns(a)]:js_by_stamp[stamp_ns(b)]] // 5_000_000 - 1).sum())
        print(f"late ticks in the window: {int((gaps > 5_000_000).sum())} of {len(gaps)}")
        for m in js.msgs:
            assert list(m.name) == NAMES
            assert len(m.position) == len(m.velocity) == len(m.effort) == 4
            assert m.header.frame_id == "base"
            q, qm = np.array(m.position[:2]), np.array(m.position[2:])
            assert_allclose(m.effort[:2], 20.0 * (qm - q), rtol=0, atol=1e-12)  # K (q_m − q)
        # the same stamps on the joint states and wrenches; constraint states at some of them
        common = set(stamps) & {stamp_ns(m) for m in wr.msgs}
        assert len(common) >= 0.9 * len(stamps)
        assert len(set(stamps) & {stamp_ns(m) for m in cs.msgs}) >= 0.9 * len(stamps) / 10

        # static start pressing 5 N on the wall x = 1: the wall pushes back along −x
        for w in wr.msgs[:5]:
            f, tq = w.wrench.force, w.wrench.torque
            assert f.x == pytest.approx(-5.0, abs=1e-9)
            assert f.y == pytest.approx(0.0, abs=1e-9) and f.z == 0.0
            assert (tq.x, tq.y, tq.z) == (0.0, 0.0, 0.0)
            assert w.header.frame_id == "base"
        for c in cs.msgs:
            assert np.max(np.abs(c.residual)) <= 1e-10
            assert np.max(np.abs(c.velocity_residual)) <= 1e-10
            assert len(c.multipliers) == 1 and len(c.applied_torque) == 2
        assert cs.msgs[0].multipliers[0] == pytest.approx(5.0, abs=1e-9)


    def test_applies_commands_and_refuses_bad_ones(self, realtime_plant, probe):
        ref = reference_plant()
        hold = ref.safe_torque()                       # K(q_m − q) at rest: holds the static state
        good = hold + np.array([0.3, -0.2])
        pub = probe.publisher(Float64MultiArray, "effort_controller/commands")
        js = probe.subscribe(JointState, "joint_states")
        probe.subscribe(WrenchStamped, "contact_wrench")
        cs = probe.subscribe(ConstraintState, "constraint_state")
        assert probe.wait_for_subscribers(pub, 1, START_TIMEOUT), realtime_plant.log_tail()
        assert probe.spin_until(lambda: len(cs) > 0, START_TIMEOUT)
        base = cs.last.refused_commands

        def applied(tau):
            return lambda: (len(cs) and not cs.last.safe_torque_active
                            and np.array_equal(cs.last.applied_torque, tau))

        pub.publish(command(good))
        assert probe.spin_until(applied(good), 5.0), cs.last
        assert probe.spin_until(lambda: len(js) and np.array_equal(js.last.effort[2:], good), 1.0)  # rotor effort = τ

        bad = [[math.nan, 0.0], [0.0, math.inf], [1.0, 2.0, 3.0], [2e6, 0.0]]  # max_abs_torque 1e6
        for b in bad:
            pub.publish(Float64MultiArray(data=b))
        assert probe.spin_until(lambda: cs.last.refused_commands >= base + len(bad), 5.0), cs.last
        k_refused = stamp_ns(cs.last)
        probe.spin_for(0.5)
        last = cs.last
        assert last.refused_commands == base + len(bad)       # exactly one count per bad command
        assert last.safe_torque_active
        assert stamp_ns(last) > k_refused + 50 * 5_000_000    # still publishing, ~100 states later
        assert np.all(np.isfinite(js.last.position)) and np.all(np.isfinite(js.last.velocity))
        # the safe torque is the brake K(q_m − q) − b q̇_m (b = 5), at the state the step began in
        before = {stamp_ns(m): m for m in js.msgs}[stamp_ns(last) - 5_000_000]
        q, qm, qmd = (np.array(before.position[:2]), np.array(before.position[2:]),
                      np.array(before.velocity[2:]))
        assert_allclose(last.applied_torque, 20.0 * (qm - q) - 5.0 * qmd, rtol=0, atol=1e-12)
        assert not np.allclose(last.applied_torque, good)

        good2 = hold + np.array([-0.1, 0.1])
        pub.publish(command(good2))
        assert probe.spin_until(applied(good2), 5.0), cs.last
        assert cs.last.refused_commands == base + len(bad)
        assert "refused command" in realtime_plant.stderr


# =========================================================================== lockstep
class Lockstep:
    """Answer every state of a lockstep plant with ``answer(k, joint_state) → τ``."""

    def __init__(self, probe: RosProbe, answer, ns: str = ""):
        self.probe = probe
        self.answer = answer
        self.states: dict[int, JointState] = {}
        self.received = 0
        self.pub = probe.publisher(Float64MultiArray, f"{ns}effort_controller/commands")
        self.cs = probe.subscribe(ConstraintState, f"{ns}constraint_state")
        self.clock = probe.subscribe(Clock, "/clock")
        self.wrench = probe.subscribe(WrenchStamped, f"{ns}contact_wrench")   # a controller reads both
        self.js = probe.subscribe(JointState, f"{ns}joint_states", self._on_state)

    def _on_state(self, msg):
        self.received += 1
        k = round(stamp_ns(msg) * 1e-9 / DT)
        self.states[k] = msg
        tau = self.answer(k, msg)
        if tau is not None:
            self.pub.publish(Float64MultiArray(data=list(tau)))

    def run(self, plant: NodeProcess, steps: int, timeout: float = 40.0) -> list[JointState]:
        ok = self.probe.spin_until(lambda: len(self.states) > steps and plant.returncode is not None,
                                   timeout)
        assert ok, f"{len(self.states)} states\n" + plant.log_tail()
        assert plant.returncode == 0, plant.log_tail()
        assert sorted(self.states) == list(range(steps + 1))
        return [self.states[k] for k in range(steps + 1)]


def test_lockstep_applies_commands_like_the_simulator(launch_node, probe):
    steps = 200
    ref = reference_plant()
    tau = ref.safe_torque() + np.array([1.0, 0.0])    # static holding torque + 1 N·m at the shoulder
    loop = Lockstep(probe, lambda k, msg: tau.tolist())
    plant = launch_node("plant", *plant_args(duration_s=steps * DT))
    states = loop.run(plant, steps)

    for k, msg in enumerate(states):
        assert stamp_ns(msg) == k * 1_000_000
        if k > 0:
            assert np.array_equal(msg.effort[2:], tau)          # rotor effort: τ of the step ending here
        x = ref.sim.x
        assert_allclose(msg.position, np.r_[x[0:2], x[4:6]], rtol=0, atol=1e-12, err_msg=f"k={k}")
        assert_allclose(msg.velocity, np.r_[x[2:4], x[6:8]], rtol=0, atol=1e-12, err_msg=f"k={k}")
        ref.sim.step(tau)
    assert abs(states[-1].velocity[2]) > 1e-3                  # the shoulder rotor spins up
    assert abs(states[-1].position[0] - states[0].position[0]) > 1e-6
    # /clock carries the stamps of the states (its subscription may match a little later)
    clock = [c.clock.sec * 10**9 + c.clock.nanosec for c in loop.clock.msgs]
    assert set(clock) <= {stamp_ns(m) for m in states}
    assert set(range(10 * 1_000_000, (steps + 1) * 1_000_000, 1_000_000)) <= set(clock)
    last = loop.cs.last
    assert stamp_ns(last) == steps * 1_000_000
    assert last.refused_commands == 0 and last.command_timeouts == 0 and not last.safe_torque_active
    assert re.search(rf"duration reached: {steps} steps .* 0 refused, 0 timeouts, max \|σ\| = ",
                     plant.stderr), plant.log_tail()


def pd_answer(hold, qm0):
    """A deterministic function of the received state, with a refused answer at k = 100, 150."""

    def answer(k, msg):
        if k == 100:
            return [math.nan, 0.0]
        if k == 150:
            return [0.0, 0.0, 0.0]
        pos, vel = np.asarray(msg.position), np.asarray(msg.velocity)
        target = qm0 + np.array([0.3 * math.sin(20.0 * k * DT), -0.2])
        return (hold + 40.0 * (target - pos[2:]) - 4.0 * vel[2:]).tolist()

    return answer


def test_lockstep_is_repeatable_bit_for_bit(launch_node, ros_domain):
    steps = 300
    ref = reference_plant()
    n = 2
    hold = ref.safe_torque()
    qm0 = ref.sim.x[2 * n:3 * n].copy()
    runs = []
    for i in range(2):
        probe = RosProbe(ros_domain, f"probe{i}")
        try:
            loop = Lockstep(probe, pd_answer(hold, qm0))
            plant = launch_node("plant", *plant_args(duration_s=steps * DT), name=f"plant_run{i}")
            states = loop.run(plant, steps)
            runs.append((states, list(loop.cs.msgs)))
        finally:
            probe.close()
    (a, cs_a), (b, _) = runs
    pa = np.array([m.position for m in a])
    pb = np.array([m.position for m in b])
    assert pa.tobytes() == pb.tobytes()
    assert np.array([m.velocity for m in a]).tobytes() == np.array([m.velocity for m in b]).tobytes()
    assert np.array([m.effort for m in a]).tobytes() == np.array([m.effort for m in b]).tobytes()
    assert np.ptp(pa[:, 0]) > 1e-3                              # the arm moved

    # and the same as the simulator with the same answers (refused → safe torque)
    answer = pd_answer(hold, qm0)
    for k in range(steps):
        x = ref.sim.x
        assert_allclose(pa[k], np.r_[x[0:2], x[4:6]], rtol=0, atol=1e-12, err_msg=f"k={k}")
        tau = answer(k, a[k])
        ref.sim.step(ref.safe_torque() if k in (100, 150) else np.array(tau))
    by_stamp = {stamp_ns(c): c for c in cs_a}
    for k in (101, 151):                                        # the states after a refused answer
        assert by_stamp[k * 1_000_000].safe_torque_active
    assert not by_stamp[299 * 1_000_000].safe_torque_active
    assert by_stamp[steps * 1_000_000].refused_commands == 2


def test_lockstep_waits_republishes_state0_then_times_out(launch_node, probe):
    answering = {"on": False, "until": 5}
    ref = reference_plant()
    hold = ref.safe_torque()

    def answer(k, msg):
        return hold.tolist() if answering["on"] and k < answering["until"] else None

    loop = Lockstep(probe, answer)
    plant = launch_node("plant", *plant_args(lockstep_timeout_s=0.1))
    assert probe.spin_until(lambda: loop.received >= 3, START_TIMEOUT), plant.log_tail()
    # nobody answered: state 0 again and again, same stamp, nothing counted
    assert set(loop.states) == {0}
    assert loop.cs.msgs and all(stamp_ns(c) == 0 and c.command_timeouts == 0 for c in loop.cs.msgs)

    answering["on"] = True           # answer states 0..4, then fall silent
    assert probe.spin_until(lambda: len(loop.states) >= 9 and stamp_ns(loop.cs.last) >= 8_000_000, 5.0), \
        plant.log_tail()
    t_states = sorted(loop.states)
    assert t_states[:9] == list(range(9))
    by_stamp = {stamp_ns(c): c for c in loop.cs.msgs}
    for k in range(1, 6):
        assert by_stamp[k * 1_000_000].command_timeouts == 0
        assert not by_stamp[k * 1_000_000].safe_torque_active
    for k in range(6, 9):            # states 6, 7, 8 came from timeouts on the safe torque
        c = by_stamp[k * 1_000_000]
        assert c.command_timeouts == k - 5
        assert c.safe_torque_active
        assert c.refused_commands == 0
    rc = plant.stop(signal.SIGTERM)
    assert rc == 0, plant.log_tail()


# =========================================================================== names, parameters

def test_namespace_remap_and_parameters(launch_node, probe):
    js = probe.subscribe(JointState, "/robot1/js")
    probe.subscribe(WrenchStamped, "/robot1/contact_wrench")   # the plant starts when both have a reader
    plant = launch_node("plant", *plant_args(ros_args=["-r", "__ns:=/robot1", "-r", "joint_states:=js"]))
    # lockstep: the plant counted the subscriber on the remapped topic and sent state 0
    assert probe.spin_until(lambda: len(js) > 0, START_TIMEOUT), plant.log_tail()
    expected = {"/robot1/js", "/robot1/contact_wrench", "/robot1/constraint_state",
                "/robot1/effort_controller/commands", "/clock"}
    assert probe.spin_until(lambda: expected <= set(probe.topics()), 5.0), probe.topics()
    topics = probe.topics()
    assert "/robot1/joint_states" not in topics and "/joint_states" not in topics
    assert topics["/robot1/js"] == ["sensor_msgs/msg/JointState"]
    assert topics["/robot1/constraint_state"] == ["fjr/msg/ConstraintState"]

    # rcl read the `/**/plant` section of paper.yaml exactly as the offline loader does
    names = [p.name for p in PLANT_SCHEMA.params]
    res = probe.call(GetParameters, "/robot1/plant/get_parameters", GetParameters.Request(names=names))
    got = {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}
    want = PLANT_SCHEMA.validate(load_yaml_section(PAPER, "plant"))
    assert {n: v if isinstance(v, (str, int, float, bool)) else list(v) for n, v in got.items()} == want
    assert want["timing_mode"] == "lockstep" and want["constraint.kind"] == "line"
    res = probe.call(DescribeParameters, "/robot1/plant/describe_parameters",
               DescribeParameters.Request(names=["rate_hz", "substeps", "link_masses"]))
    rate, substeps, masses = res.descriptors
    assert rate.read_only and rate.floating_point_range[0].from_value == 1.0
    assert rate.floating_point_range[0].to_value == 10000.0 and "Hz" in rate.description
    assert substeps.integer_range[0].from_value == 1 and substeps.integer_range[0].to_value == 10000
    assert not masses.floating_point_range and "length of joint_names" in masses.additional_constraints

    rc = plant.stop(signal.SIGTERM)
    assert rc == 0, plant.log_tail()
    assert "shut down" in plant.stderr


# =========================================================================== bad configuration
BAD = {
    "malformed": ([], "malformed YAML"),
    "unknown_param": ([], "unknown parameter 'rate_hertz'"),
    "out_of_range": ([], "parameter 'rate_hz': 0.0 is below the minimum 1.0"),
    "wrong_length": ([], "parameter 'link_masses'"),
    "wrong_type": ([], "parameter 'substeps'"),
}


@pytest.fixture(scope="module")
def bad_runs(ros_env, tmp_path_factory):
    """Every bad configuration started at once; (process, seconds to exit) by name."""
    log_dir = tmp_path_factory.mktemp("bad")
    procs = {name: NodeProcess("plant", plant_args(params=BAD_DIR / f"{name}.yaml"),
                               env=ros_env, log_dir=log_dir, name=name) for name in BAD}
    # the wall x = 3 is out of the arm's reach (a1 + a2 = 2): no initial state on it
    procs["off_constraint"] = NodeProcess("plant", plant_args(constraint__offset=3.0), env=ros_env,
                                          log_dir=log_dir, name="off_constraint")
    runs = {}
    for name, p in procs.items():
        try:
            p.wait(timeout=max(0.1, 30.0 - (time.monotonic() - p.started)))
        except subprocess.TimeoutExpired:
            p.dump_stack()                         # where it hangs, into its stderr log
        runs[name] = (p, time.monotonic() - p.started)
    yield runs
    for p, _ in runs.values():
        p.stop(signal.SIGKILL)


@pytest.mark.parametrize("name, needle", [(k, v[1]) for k, v in BAD.items()]
                         + [("off_constraint", "parameter 'initial.joint_positions': cannot place")])
def test_bad_configuration_exits_2_naming_the_parameter(bad_runs, name, needle):
    p, seconds = bad_runs[name]
    assert p.returncode == 2, p.log_tail()
    assert seconds < 15.0
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("fjr plant: "), p.stderr
    assert needle in lines[0], lines[0]
    if name != "off_constraint":
        first = (BAD_DIR / f"{name}.yaml").read_text().splitlines()[0]
        assert first.startswith("# Breaks:")


def test_paper_yaml_says_where_each_value_comes_from():
    values = load_yaml_section(PAPER, "plant")
    assert PLANT_SCHEMA.validate(values)["timing_mode"] == "lockstep"
    lines = PAPER.read_text().splitlines()
    params = []
    for section in ("/**:", "/**/plant:"):       # the robot description, then the plant's own
        start = lines.index(section) + 1
        end = next((i for i in range(start, len(lines)) if re.match(r"^[^\s#]", lines[i])), len(lines))
        params += [ln for ln in lines[start:end] if re.match(r"^\s+\w+:\s*[^\s#]", ln)]  # name: value
    assert len(params) == len(values) == 18
    for ln in params:
        assert re.search(r"#\s*(paper §4|ours)", ln), ln

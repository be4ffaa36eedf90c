"""The controller node (fjr_control/controller_node.py) as a real process, observed through its topics.

The controller (and, where used, the plant) runs from the colcon install
(``install/fjr/lib/fjr/controller``, what ``ros2 run fjr controller`` starts) on the
module's own ROS_DOMAIN_ID; a probe node in the test process subscribes and publishes
(conftest.py). No middleware is mocked.

* closed loop with the real plant in lockstep (config/paper_sane_start.yaml, 2 s):
  converges, and agrees sample by sample with the offline ``fjr_control.sim.run_sampled``;
* swap for hardware: a stand-in driver written here (fjr_plant's Simulator, standard
  messages only, joints in another order, a namespace) closes the loop with it;
* bad input (NaN, a missing joint, mismatched lengths, an old stamp, a bad wrench) →
  refused, counted, answered with the safe command; a valid state afterwards is answered;
* bad parameter files and an unstable force-filter orientation → exit 2 naming the
  parameter; the watchdog reports STALE; SIGTERM → exit 0;
* the demo runner (``make demo``), briefly.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_control.sim import load_config, run_sampled
from fjr_plant.constraint import LineConstraint
from fjr_common.params import load_yaml_section
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant

from conftest import BAD_DIR, CONFIG, NodeProcess

rclpy = pytest.importorskip("rclpy")
from fjr.msg import ControllerState
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

pytestmark = pytest.mark.timeout(90)

PAPER = CONFIG / "paper.yaml"
SANE = CONFIG / "paper_sane_start.yaml"
START_TIMEOUT = 20.0           # s, for a node to come up (imports, compiled code)
LINKS = ["shoulder", "elbow"]
ROTORS = ["shoulder_rotor", "elbow_rotor"]


def ros_args(*, params=SANE, ros=(), **overrides) -> list[str]:
    args = ["--ros-args", "--params-file", str(params)]
    for k, v in overrides.items():
        args += ["-p", f"{k.replace('__', '.')}:={v}"]
    return args + list(ros)


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def set_stamp(header, ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(int(ns), 1_000_000_000)


def connected(probe, *topics: str) -> bool:
    """Every probe subscription on these topics is matched with a publisher."""
    subs = {s.topic_name: s for s in probe.node.subscriptions}
    return all(subs[t].get_publisher_count() >= 1 for t in topics)


# =========================================================================== offline: the files
def test_sane_start_differs_from_paper_in_exactly_three_keys():
    assert load_yaml_section(SANE, "plant") == load_yaml_section(PAPER, "plant")
    a, b = load_yaml_section(PAPER, "controller"), load_yaml_section(SANE, "controller")
    differ = {k for k in set(a) | set(b) if a.get(k) != b.get(k)}
    assert differ == {"start.blend_time_s", "torque_limit", "torque_rate_limit"}
    assert a["start.blend_time_s"] == 0.0 and b["start.blend_time_s"] == 1.0
    for path in (PAPER, SANE):
        pv, cv = load_config(path)
        assert pv["timing_mode"] == "lockstep" and pv["initial.joint_positions"] == [0.5, -2.0]
        assert cv["psi"] == [20.0, 20.0] and cv["beta1"] == [35.0, 30.0] and cv["Lambda"] == [20.0]
        assert "use_sim_time: true" in path.read_text()   # for the node; the offline loader skips it


def test_wrench_to_lambda_is_the_constraints():
    """The node's inline λ = −(n0 Fx + n1 Fy) is LineConstraint.lambda_from_force."""
    for theta in (0.0, 0.3, -2.0):
        c = [theta, 1.0]
        n = LineConstraint.normal(c)
        for lam in (5.0, -1.5, 123.25):
            F = -n * lam
            assert -(n[0] * F[0] + n[1] * F[1]) == pytest.approx(LineConstraint.lambda_from_force(F, c),
                                                                 rel=1e-15)
    # the paper's wall θ = 0: exact, so the lockstep loop sees the plant's λ bit for bit
    assert -(1.0 * -5.000000000000003 + 0.0 * -0.0) == 5.000000000000003


# =========================================================================== closed loop with the plant
def sampled_loop_on_stamp_time(pv, cv, steps):
    """fjr_control.sim.run_sampled's per-sample computation, with t read as the node reads
    it: from the stamp, t = ns / 1e9 (the simulator's t = k·dt rounded to the ns and back
    differs from k·dt in the last bit for some k). Returns q per sample."""
    from fjr_control.sim import _prepare

    plant, ctrl = _prepare(pv, cv)
    sim, law = plant.sim, ctrl.law
    ind = plant.partition.independent
    o = sim.outputs()
    e_lam = np.zeros(plant.robot.m)
    ctrl.start(np.concatenate([o.q, o.qd[ind], o.qm, o.qmd, o.lam, e_lam]), o.t)
    tau, tau_prev, qs = np.zeros(plant.n), None, []
    for _k in range(steps + 1):
        o = sim.outputs()
        qs.append(o.q)
        out = law.compute(o.q, o.qd[ind], o.qm, o.qmd, o.lam, e_lam, round(o.t * 1e9) / 1e9)
        ctrl.limit(out["tau"], tau_prev, sim.dt, tau)
        e_lam = law.advance_filter(e_lam, out["lam_tilde"], sim.dt)
        tau_prev = tau.copy()
        sim.step(tau)
    return np.array(qs)


def test_lockstep_with_the_plant_matches_the_offline_loop(launch_node, probe):
    duration = 2.0
    # queues deeper than the run: the middleware keeps every sample however late we take it
    js = probe.subscribe(JointState, "joint_states", depth=5000)
    probe.subscribe(WrenchStamped, "contact_wrench", depth=5000)
    cmds = probe.subscribe(Float64MultiArray, "effort_controller/commands", depth=5000)
    st = probe.subscribe(ControllerState, "controller/state", depth=5000)
    t0 = time.monotonic()
    ctrl = launch_node("controller", *ros_args(), name="controller")
    # connected to the controller before the plant starts the loop (discovery takes a while under load)
    assert probe.spin_until(lambda: connected(probe, "/effort_controller/commands", "/controller/state"),
                            START_TIMEOUT), ctrl.log_tail()
    plant = launch_node("plant", *ros_args(duration_s=duration, start_after_subscribers=2), name="plant")
    assert probe.spin_until(lambda: plant.returncode is not None, 60.0), plant.log_tail() + ctrl.log_tail()
    wall = time.monotonic() - t0
    assert plant.returncode == 0, plant.log_tail()
    steps = int(round(duration * 1000))
    def missing():
        have = {stamp_ns(m) for m in js.msgs}
        return (len(js), len(st), len(cmds), sorted(set(range(0, (steps + 1) * 1_000_000, 1_000_000)) - have)[:5],
                [(stamp_ns(m), m.status) for m in st.msgs if m.status not in (0, 4)][:5])
    assert probe.spin_until(lambda: len(js) >= steps + 1 and len(st) >= steps + 1 and len(cmds) >= steps + 1,
                            10.0), missing()
    assert ctrl.running(), ctrl.log_tail()
    rc = ctrl.stop(signal.SIGINT)
    assert rc == 0, ctrl.log_tail()

    states = {stamp_ns(m): m for m in js.msgs}
    assert sorted(states) == [k * 1_000_000 for k in range(steps + 1)]
    answers = {stamp_ns(m): m for m in st.msgs if m.status in (ControllerState.STATUS_OK,
                                                              ControllerState.STATUS_SATURATED)}
    assert sorted(answers)[: steps + 1] == sorted(states)
    assert all(m.refused_states == 0 for m in st.msgs)
    tau = np.array([m.data for m in cmds.msgs])
    assert len(tau) >= steps + 1 and np.isfinite(tau).all()

    # offline: the same files, the same per-sample computation
    pv, cv = load_config(SANE)
    rd, _ = run_sampled(pv, cv, duration)
    q_ros = np.array([states[k * 1_000_000].position[:2] for k in range(steps + 1)])
    qm_ros = np.array([states[k * 1_000_000].position[2:] for k in range(steps + 1)])
    tau_ros = np.array([answers[k * 1_000_000].tau for k in range(steps + 1)])
    dq = np.abs(q_ros - rd["q"]).max()
    dqm = np.abs(qm_ros - rd["qm"]).max()
    dtau = np.abs(tau_ros - rd["tau"]).max()
    same = int(np.sum(np.all(q_ros == rd["q"], axis=1)))
    print(f"\nlockstep over ROS vs run_sampled, {steps + 1} samples: max|Δq| = {dq:.3g} rad, "
          f"max|Δq_m| = {dqm:.3g} rad, max|Δτ| = {dtau:.3g} N·m, {same} samples with q bit-identical; "
          f"{duration} s of sim time in {wall:.1f} s of wall time (incl. start-up)")
    assert dq < 1e-9 and dqm < 1e-9 and dtau < 1e-6
    # and bit for bit, once t is read from the stamp as the node reads it
    assert np.array_equal(q_ros, sampled_loop_on_stamp_time(pv, cv, steps))

    e_p = np.abs(np.array([m.e_p[0] for m in (answers[k * 1_000_000] for k in range(steps + 1))]))
    task = cv["reference.q2d.offset"][0] + cv["reference.q2d.amplitude"][0] * np.sin(np.pi * duration)
    err_end = abs(task - q_ros[-1, 0])
    err_0 = abs(cv["reference.q2d.offset"][0] - q_ros[0, 0])
    assert err_0 == pytest.approx(0.285, abs=1e-3)
    assert err_end < 0.05 * err_0, (err_0, err_end)
    assert e_p[0] < 1e-12        # the start blend: the law's error starts at zero
    assert "states answered" in ctrl.stderr


# =========================================================================== swap for hardware
class StandInDriver:
    """A "hardware driver" written here, not our plant: fjr_plant's Simulator behind
    standard messages only, joints in its own order, in a namespace, advancing one
    period per command received (its own lockstep)."""

    ORDER = ["elbow_rotor", "shoulder", "elbow", "shoulder_rotor"]

    def __init__(self, probe, ns: str, pv: dict):
        self.probe = probe
        self.plant = build_plant(pv)
        self.sim = self.plant.sim
        self.n = self.plant.n
        self.js_pub = probe.publisher(JointState, f"{ns}/joint_states")
        self.wr_pub = probe.publisher(WrenchStamped, f"{ns}/contact_wrench")
        self.sent: list[tuple[float, np.ndarray]] = []        # (t, q) of each published state
        self.commands: list[np.ndarray] = []
        probe.node.create_subscription(Float64MultiArray, f"{ns}/effort_controller/commands",
                                       self._on_command, 10)

    def publish(self) -> None:
        o = self.sim.outputs()
        ns = round(o.t * 1e9)
        by_name = {"shoulder": (o.q[0], o.qd[0]), "elbow": (o.q[1], o.qd[1]),
                   "shoulder_rotor": (o.qm[0], o.qmd[0]), "elbow_rotor": (o.qm[1], o.qmd[1])}
        js = JointState()
        set_stamp(js.header, ns)
        js.name = list(self.ORDER)
        js.position = [float(by_name[j][0]) for j in self.ORDER]
        js.velocity = [float(by_name[j][1]) for j in self.ORDER]
        wr = WrenchStamped()
        set_stamp(wr.header, ns)
        wr.wrench.force.x, wr.wrench.force.y = float(o.force[0]), float(o.force[1])
        self.sent.append((o.t, o.q.copy()))
        self.js_pub.publish(js)
        self.wr_pub.publish(wr)

    def _on_command(self, msg) -> None:
        tau = np.array(msg.data)
        self.commands.append(tau)
        self.sim.step(tau)
        self.publish()


def test_swap_for_a_hardware_driver_in_a_namespace(launch_node, probe):
    pv, cv = load_config(SANE)
    drv = StandInDriver(probe, "/robot7", pv)
    st = probe.subscribe(ControllerState, "/robot7/controller/state")
    ctrl = launch_node("controller", *ros_args(ros=["-r", "__ns:=/robot7"]), name="controller_robot7")
    assert probe.wait_for_subscribers(drv.js_pub, 1, START_TIMEOUT), ctrl.log_tail()
    assert probe.wait_for_subscribers(drv.wr_pub, 1, 5.0), ctrl.log_tail()
    probe.spin_for(0.3)                         # let the command publisher match our subscription
    steps = 1500
    drv.publish()
    for _ in range(20):                         # re-offer state 0 until the first answer (as the plant does)
        if probe.spin_until(lambda: len(drv.commands) > 0, 0.5):
            break
        drv.publish()
    ok = probe.spin_until(lambda: len(drv.commands) >= steps, 60.0)
    assert ok, f"{len(drv.commands)} commands\n" + ctrl.log_tail()
    tau = np.array(drv.commands)
    assert np.isfinite(tau).all() and np.abs(tau).max() <= 200.0
    t = np.array([s[0] for s in drv.sent])
    q2 = np.array([s[1][0] for s in drv.sent])
    task = cv["reference.q2d.offset"][0] + cv["reference.q2d.amplitude"][0] * np.sin(np.pi * t)
    err = np.abs(task - q2)
    window = lambda lo, hi: err[(t >= lo) & (t < hi)].max()
    print(f"\nstand-in driver: |e_p| 0 s {err[0]:.3f}, [0.5,1) {window(0.5, 1.0):.4f}, "
          f"[1,1.5] {window(1.0, 1.51):.4f} rad")
    assert window(1.0, 1.51) < window(0.5, 1.0) < err[0] + 0.1
    assert window(1.0, 1.51) < 0.05 * err[0]
    assert st.last.refused_states == 0
    assert ctrl.stop(signal.SIGINT) == 0, ctrl.log_tail()


# =========================================================================== bad input, watchdog
class Feeder:
    """Publishes hand-made joint states and wrenches to a controller; waits for each answer."""

    def __init__(self, probe, x_state, force):
        self.probe = probe
        self.js_pub = probe.publisher(JointState, "joint_states")
        self.wr_pub = probe.publisher(WrenchStamped, "contact_wrench")
        self.cmds = probe.subscribe(Float64MultiArray, "effort_controller/commands")
        self.st = probe.subscribe(ControllerState, "controller/state")
        self.x = np.array(x_state, float)
        self.force = np.array(force, float)

    def send(self, ns, *, names=None, position=None, velocity=None, force=None, wrench=True,
             wrench_delay=0.0, timeout=5.0, frame=""):
        n = 2
        x = self.x
        js = JointState()
        set_stamp(js.header, ns)
        js.name = list(names) if names is not None else LINKS + ROTORS
        js.position = list(position) if position is not None else [*x[:n], *x[2 * n:3 * n]]
        js.velocity = list(velocity) if velocity is not None else [*x[n:2 * n], *x[3 * n:]]
        before = len(self.st)
        wr = WrenchStamped()
        set_stamp(wr.header, ns)
        wr.header.frame_id = frame
        f = self.force if force is None else force
        wr.wrench.force.x, wr.wrench.force.y = float(f[0]), float(f[1])
        if wrench and not wrench_delay:
            self.wr_pub.publish(wr)
        self.js_pub.publish(js)
        if wrench and wrench_delay:
            self.probe.spin_for(wrench_delay)
            assert len(self.st) == before, "answered before its wrench"
            self.wr_pub.publish(wr)
        assert self.probe.spin_until(lambda: len(self.st) > before, timeout), "no answer"
        self.probe.spin_for(0.02)               # the command, published just before the state
        return self.st.last, np.array(self.cmds.last.data)


def fed_controller(launch_node, probe, **overrides):
    """A controller fed by hand from the paper's initial state (sim time off: no /clock)."""
    pv, _ = load_config(SANE)
    plant = build_plant(pv)
    o = plant.sim.outputs()
    feeder = Feeder(probe, plant.sim.x.copy(), o.force)
    overrides.setdefault("observe_every_n", 1)  # every answer's ~/state: each one is checked here
    ctrl = launch_node("controller", *ros_args(use_sim_time="false", **overrides), name="controller_fed")
    assert probe.wait_for_subscribers(feeder.js_pub, 1, START_TIMEOUT), ctrl.log_tail()
    assert probe.wait_for_subscribers(feeder.wr_pub, 1, 5.0), ctrl.log_tail()
    assert probe.spin_until(lambda: probe.node.count_publishers("/controller/state") >= 1, 5.0)
    probe.spin_for(0.3)                         # let its publishers match our subscriptions
    return feeder, ctrl


def test_bad_input_is_refused_with_the_safe_command(launch_node, probe):
    # a long watchdog timeout: refused states only, for longer than 0.1 s, are STALE too
    feeder, ctrl = fed_controller(launch_node, probe, state_timeout_s=10.0)
    OK = (ControllerState.STATUS_OK, ControllerState.STATUS_SATURATED)
    x = feeder.x
    st, tau = feeder.send(0)
    assert st.status in OK and st.refused_states == 0 and np.isfinite(tau).all()
    st, tau = feeder.send(1_000_000)
    assert st.status in OK and st.refused_states == 0
    # the streams are synchronized (same stamps): a state waits for the wrench of its stamp,
    # however late (here 0.3 s, longer than wrench_max_age_s), and is answered with it
    late_force = feeder.force * 1.01
    st, tau = feeder.send(1_500_000, force=late_force, wrench_delay=0.3)
    assert st.status in OK and st.refused_states == 0
    assert st.lambda_measured[0] == pytest.approx(-late_force[0], rel=1e-12)
    # the safe command at the last valid state: K (q_m − q) − b q̇_m (paper K = 20, b = 5)
    safe = 20.0 * (x[4:6] - x[0:2]) - 5.0 * x[6:8]
    nan_pos = [x[0], math.nan, x[4], x[5]]
    cases = [
        ("NaN position", dict(position=nan_pos)),
        ("missing joint", dict(names=["shoulder", "shoulder_rotor", "elbow_rotor", "wrist"])),
        ("mismatched lengths", dict(velocity=[0.0, 0.0, 0.0])),
        ("infinite velocity", dict(velocity=[0.0, 0.0, math.inf, 0.0])),
        ("non-finite wrench", dict(force=[math.nan, 0.0])),
    ]
    refused = 0
    ns = 2_000_000
    for what, kw in cases:
        st, tau = feeder.send(ns, **kw)
        refused += 1
        assert st.status == ControllerState.STATUS_REFUSED, what
        assert st.refused_states == refused, what
        assert np.isfinite(tau).all(), what
        np.testing.assert_allclose(tau, safe, rtol=0, atol=1e-9, err_msg=what)
        assert math.isnan(st.tau_raw[0]) and list(st.tau) == list(tau)
        ns += 1_000_000
    # an old stamp (older than the last accepted, 1 ms): refused too
    st, tau = feeder.send(500_000)
    refused += 1
    assert st.status == ControllerState.STATUS_REFUSED and st.refused_states == refused
    np.testing.assert_allclose(tau, safe, rtol=0, atol=1e-9)
    # unknown extra joints are fine when every configured one is there; any order
    st, tau = feeder.send(ns, names=["elbow", "wrist", "shoulder_rotor", "shoulder", "elbow_rotor"],
                          position=[x[1], 9.0, x[4], x[0], x[5]], velocity=[x[3], 0.0, x[6], x[2], x[7]])
    assert st.status in OK and st.refused_states == refused, st
    assert np.isfinite(tau).all() and not np.allclose(tau, safe)
    assert stamp_ns(st) == ns and st.e_lambda[0] != 0.0
    assert "refused state" in ctrl.stderr


def test_watchdog_reports_stale_then_sigterm_exits_0(launch_node, probe):
    feeder, ctrl = fed_controller(launch_node, probe)
    for k in range(5):
        last_sent = time.monotonic()
        feeder.send(k * 1_000_000)
    n_cmds = len(feeder.cmds)
    stale = lambda: any(m.status == ControllerState.STATUS_STALE for m in feeder.st.msgs)
    assert feeder.probe.spin_until(stale, 2.0), [m.status for m in feeder.st.msgs]
    seen = next(t for m, t in zip(feeder.st.msgs, feeder.st.times) if m.status == ControllerState.STATUS_STALE)
    timeout = CONTROLLER_SCHEMA.by_name["state_timeout_s"].default
    print(f"\nSTALE {seen - last_sent:.3f} s after the last state (state_timeout_s {timeout} s)")
    assert timeout <= seen - last_sent < 2 * timeout
    msg = next(m for m in feeder.st.msgs if m.status == ControllerState.STATUS_STALE)
    assert msg.stale_events == 1
    feeder.probe.spin_for(0.5)
    assert sum(m.status == ControllerState.STATUS_STALE for m in feeder.st.msgs) == 1
    assert len(feeder.cmds) == n_cmds           # no command while stale
    # states again: answered, and a second outage is a second event
    st, _ = feeder.send(10_000_000)
    assert st.status != ControllerState.STATUS_STALE and st.stale_events == 1
    assert feeder.probe.spin_until(lambda: feeder.st.last.stale_events == 2, 2.0)
    rc = ctrl.stop(signal.SIGTERM)
    assert rc == 0, ctrl.log_tail()
    assert "shut down" in ctrl.stderr and "stale" in ctrl.stderr


def test_unstable_force_filter_orientation_exits_2(launch_node, probe):
    """Λ_λ > 0 on the elbow-up branch: A1 Λ_λ > 0, the z̃1 loop would diverge (step1.py)."""
    pv, _ = load_config(SANE)
    plant = build_plant(PLANT_SCHEMA.validate({**pv, "initial.joint_positions": [0.5, 1.0]}))
    assert plant.sim.x[1] > 0                   # elbow up
    feeder = Feeder(probe, plant.sim.x.copy(), plant.sim.outputs().force)
    ctrl = launch_node("controller", *ros_args(), name="controller_unstable")
    assert probe.wait_for_subscribers(feeder.js_pub, 1, START_TIMEOUT), ctrl.log_tail()
    probe.spin_for(0.3)
    for _k in range(20):                        # until it has seen one and stopped
        if not ctrl.running():
            break
        feeder.js_pub.publish(_js(0, feeder.x))
        w = WrenchStamped()
        w.wrench.force.x, w.wrench.force.y = float(feeder.force[0]), float(feeder.force[1])
        feeder.wr_pub.publish(w)
        probe.spin_for(0.25)
    assert ctrl.wait(10.0) == 2, ctrl.log_tail()
    lines = [ln for ln in ctrl.stderr.splitlines() if ln.startswith("fjr controller")]
    assert len(lines) == 1 and "parameter 'Lambda_lambda'" in lines[0], ctrl.stderr


def _js(ns, x):
    js = JointState()
    set_stamp(js.header, ns)
    js.name = LINKS + ROTORS
    js.position = [*x[0:2], *x[4:6]]
    js.velocity = [*x[2:4], *x[6:8]]
    return js


# =========================================================================== bad parameter files
BAD = {
    "malformed": "malformed YAML",                           # test/configs/bad/malformed.yaml (shared)
    "controller_unknown_param": "unknown parameter 'Lambda_lamda' (did you mean 'Lambda_lambda'?)",
    "controller_out_of_range": "parameter 'state_timeout_s': 0.0 is below the minimum 0.001",
    "controller_wrong_length": "parameter 'psi'",
    "controller_wrong_type": "parameter 'u'",
    "controller_inconsistent": "parameter 'rho_max'",
}


@pytest.fixture(scope="module")
def bad_runs(ros_env, tmp_path_factory):
    """Every bad configuration started at once; the process by name."""
    log_dir = tmp_path_factory.mktemp("bad")
    procs = {name: NodeProcess("controller", ros_args(params=BAD_DIR / f"{name}.yaml"),
                               env=ros_env, log_dir=log_dir, name=name) for name in BAD}
    procs["unknown_on_command_line"] = NodeProcess("controller", ros_args(psy="[1.0, 1.0]"), env=ros_env,
                                                   log_dir=log_dir, name="unknown_on_command_line")
    for p in procs.values():
        try:
            p.wait(timeout=30.0)
        except subprocess.TimeoutExpired:
            pass
    yield procs
    for p in procs.values():
        p.stop(signal.SIGKILL)


@pytest.mark.parametrize("name, needle", list(BAD.items()) + [("unknown_on_command_line",
                                                                "unknown parameter 'psy' (did you mean 'psi'?)")])
def test_bad_parameters_exit_2_naming_the_parameter(bad_runs, name, needle):
    p = bad_runs[name]
    assert p.returncode == 2, p.log_tail()
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("fjr controller: "), p.stderr
    assert needle in lines[0], lines[0]
    if name in BAD:
        assert (BAD_DIR / f"{name}.yaml").read_text().startswith("# Breaks:")


# =========================================================================== the demo
def test_demo_runs_the_loop_and_writes_the_summary(ros_env, tmp_path):
    """``make demo``'s runner, short: nodes as processes, every state recorded, exit 0."""
    out = tmp_path / "demo"
    p = subprocess.run([sys.executable, "-m", "fjr_control.demo", "--config", str(SANE), "--out", str(out),
                        "--duration", "0.5", "--mode", "lockstep"], env=ros_env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "lockstep    [0,10]" in p.stdout and "real time" in p.stdout, p.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["ok"] and s["samples"] == 501 and s["answered"] == 501 and s["refused_messages"] == 0
    assert s["exit_codes"]["plant"] == 0 and s["exit_codes"]["controller"] == 0
    assert s["wall_time_s"] > 0 and s["real_time_factor"] > 0 and s["commands_finite"]
    from fjr_control.rundata import RunData

    rd = RunData.load(out / "paper_sane_start_lockstep.npz")
    ref, _ = run_sampled(*load_config(SANE), 0.5)
    assert np.abs(rd["q"] - ref["q"]).max() < 1e-12


def test_one_blas_thread_whatever_the_environment_asks(launch_node, ros_env, tmp_path):
    """OpenBLAS's pool spins between calls (a real-time thread that never blocks under SCHED_FIFO):
    every node limits it to one thread, even when the environment asks for more."""
    env = dict(ros_env, OPENBLAS_NUM_THREADS="4", OMP_NUM_THREADS="4")
    stats = tmp_path / "controller.json"
    ctrl = launch_node("controller", *ros_args(stats_path=stats), name="controller_blas", env=env)
    end = time.monotonic() + START_TIMEOUT
    while "gc frozen after start-up" not in ctrl.stderr and ctrl.running() and time.monotonic() < end:
        time.sleep(0.05)
    assert "1 BLAS thread(s)" in ctrl.stderr, ctrl.log_tail()
    assert ctrl.stop(signal.SIGINT) == 0, ctrl.log_tail()
    assert json.loads(stats.read_text())["blas_threads"] == 1

"""The contact wrench's frame, tare and tool weight (fjr_control/controller_node.py), with a real
controller process: a stand-in driver whose wrist sensor reports in its own frame (rotated
by the measured angles), with a bias and a tool's weight, closes the same lockstep loop, to
round-off, as the same driver reporting the bare contact force in the base frame; a wrench in
an unknown frame is refused naming the frame."""

from __future__ import annotations

import json
import math
import signal

import numpy as np
import pytest

from fjr_control.sim import load_config
from fjr_plant.plant_config import build_plant

from conftest import CONFIG

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from fjr.msg import ControllerState
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from test_controller_node import START_TIMEOUT, fed_controller, ros_args, set_stamp

pytestmark = pytest.mark.timeout(120)

SANE = CONFIG / "paper_sane_start.yaml"
STEPS = 400                    # lockstep periods compared after the tare
TARE = 25                      # wrench.tare_samples
ANGLE = 0.7                    # wrench.sensor_angle, rad
TOOL = 0.4                     # wrench.tool_mass, kg
BIAS = np.array([0.8, -1.3])   # the sensor's bias in its own frame, N


class FrameDriver:
    """fjr_plant's Simulator behind standard messages; advances one period per command.

    ``sensor``: the wrench is what a wrist sensor on the last link at ``ANGLE`` reads:
    Rᵀ(φ) (F + W) + bias, φ = Σq + ANGLE, W = (0, −m g) the tool's weight. The first
    ``tare`` commands are the tare: the arm holds still off contact (F = 0), the stamps go on."""

    def __init__(self, probe, ns: str, pv: dict, *, sensor: bool, tare: int = 0):
        self.plant = build_plant(pv)
        self.sim = self.plant.sim
        self.g = pv["gravity"]
        self.sensor, self.tare_left = sensor, tare
        self.offset_ns = 0
        self.js_pub = probe.publisher(JointState, f"{ns}/joint_states")
        self.wr_pub = probe.publisher(WrenchStamped, f"{ns}/contact_wrench")
        self.q: list[np.ndarray] = []          # q of each state after the tare
        self.commands: list[np.ndarray] = []
        probe.node.create_subscription(Float64MultiArray, f"{ns}/effort_controller/commands", self._on_command, 10)

    def publish(self) -> None:
        o = self.sim.outputs()
        ns = round(o.t * 1e9) + self.offset_ns
        js = JointState()
        set_stamp(js.header, ns)
        js.name = ["shoulder", "elbow", "shoulder_rotor", "elbow_rotor"]
        js.position = [float(v) for v in (*o.q, *o.qm)]
        js.velocity = [float(v) for v in (*o.qd, *o.qmd)]
        F = np.zeros(2) if self.tare_left else np.asarray(o.force[:2], float)
        wr = WrenchStamped()
        set_stamp(wr.header, ns)
        if self.sensor:
            phi = float(np.sum(o.q)) + ANGLE
            c, s = math.cos(phi), math.sin(phi)
            Fw = F + np.array([0.0, -TOOL * self.g])
            F = np.array([c * Fw[0] + s * Fw[1], -s * Fw[0] + c * Fw[1]]) + BIAS
            wr.header.frame_id = "ft_sensor"
        else:
            wr.header.frame_id = "base"
        wr.wrench.force.x, wr.wrench.force.y = float(F[0]), float(F[1])
        if not self.tare_left:
            self.q.append(o.q.copy())
        self.wr_pub.publish(wr)
        self.js_pub.publish(js)

    def _on_command(self, msg) -> None:
        self.commands.append(np.array(msg.data))
        if self.tare_left:                     # held still: the next state, one period later, same pose
            self.tare_left -= 1
            self.offset_ns += round(self.sim.dt * 1e9)
        else:
            self.sim.step(np.array(msg.data))
        self.publish()


def _run(launch_node, probe, ns: str, *, sensor: bool):
    pv, _ = load_config(SANE)
    extra = dict(wrench__sensor_frame="ft_sensor", wrench__sensor_angle=ANGLE, wrench__tool_mass=TOOL,
                 wrench__tare="true", wrench__tare_samples=TARE) if sensor else {}
    drv = FrameDriver(probe, ns, pv, sensor=sensor, tare=TARE if sensor else 0)
    st = probe.subscribe(ControllerState, f"{ns}/controller/state")
    ctrl = launch_node("controller", *ros_args(ros=["-r", f"__ns:={ns}"], observe_every_n=1, **extra),
                       name=f"controller_{ns.strip('/')}")
    assert probe.wait_for_subscribers(drv.js_pub, 1, START_TIMEOUT), ctrl.log_tail()
    assert probe.wait_for_subscribers(drv.wr_pub, 1, 5.0), ctrl.log_tail()
    assert probe.spin_until(lambda: probe.node.count_publishers(f"{ns}/effort_controller/commands") >= 1
                            and probe.node.count_publishers(f"{ns}/controller/state") >= 1, 5.0)
    drv.publish()                              # one state 0, every later state answers a command
    total = STEPS + (TARE if sensor else 0)
    assert probe.spin_until(lambda: len(drv.commands) >= total and len(st) >= total + 1, 60.0), (
        f"{len(drv.commands)} commands, {len(st)} states\n" + ctrl.log_tail())
    assert ctrl.stop(signal.SIGINT) == 0, ctrl.log_tail()
    live = [m for m in st.msgs if m.status != ControllerState.STATUS_STALE]   # a slow host's pause: not a state
    return np.array(drv.q[:STEPS]), live, ctrl


def test_sensor_frame_with_bias_and_tool_is_the_base_frame_loop(launch_node, probe):
    q_base, st_base, _ = _run(launch_node, probe, "/base_run", sensor=False)
    q_sensor, st_sensor, ctrl = _run(launch_node, probe, "/sensor_run", sensor=True)
    # the tare: TARE states refused (the safe command), then the law from the next one
    assert [m.status for m in st_sensor[:TARE]] == [ControllerState.STATUS_REFUSED] * TARE
    assert st_sensor[TARE].status in (ControllerState.STATUS_OK, ControllerState.STATUS_SATURATED)
    assert all(m.refused_states == TARE for m in st_sensor[TARE:STEPS])
    assert all(m.refused_states == 0 for m in st_base[:STEPS])
    assert "tare done" in ctrl.stderr
    lam_b = np.array([m.lambda_measured[0] for m in st_base[:STEPS]])
    lam_s = np.array([m.lambda_measured[0] for m in st_sensor[TARE:TARE + STEPS]])
    dq, dlam = np.abs(q_sensor - q_base).max(), np.abs(lam_s - lam_b).max()
    moved = np.abs(q_base[-1] - q_base[0]).max()
    print(f"\nsensor frame (φ = Σq + {ANGLE}, bias {BIAS.tolist()} N tared over {TARE}, tool {TOOL} kg) vs base "
          f"frame over {STEPS} periods: max|Δq| = {dq:.3g} rad, max|Δλ| = {dlam:.3g} N (q moved {moved:.3g} rad)")
    assert moved > 1e-2                        # the loop did something
    assert dlam < 1e-9 and dq < 1e-9
    # untared, the bias would be in λ (the wall's normal is x: λ = −F_x) — far above the round-off
    phi0 = float(np.sum(q_base[0])) + ANGLE
    assert abs(math.cos(phi0) * BIAS[0] - math.sin(phi0) * BIAS[1]) > 0.1
    assert "wrench.tare = False" in ctrl.stderr            # the node set its trigger back


def test_a_wrench_in_an_unknown_frame_is_refused_naming_it(launch_node, probe, tmp_path):
    """… and states at 1 kHz to a controller told rate_hz 500: WARN on /diagnostics, in the stats."""
    diags = probe.subscribe(DiagnosticArray, "/diagnostics", depth=50)
    stats = tmp_path / "stats.json"
    feeder, ctrl = fed_controller(launch_node, probe, wrench__sensor_frame="ft_sensor", state_timeout_s=10.0,
                                  rate_hz=500.0, stats_path=str(stats))
    st, _ = feeder.send(0)
    assert st.status in (ControllerState.STATUS_OK, ControllerState.STATUS_SATURATED) and st.refused_states == 0
    st, tau = feeder.send(1_000_000, frame="tool0")
    assert st.status == ControllerState.STATUS_REFUSED and st.refused_states == 1 and np.isfinite(tau).all()
    st, _ = feeder.send(2_000_000, frame="ft_sensor")     # the sensor frame: accepted (rotated)
    assert st.status in (ControllerState.STATUS_OK, ControllerState.STATUS_SATURATED) and st.refused_states == 1
    for k in range(3, 8):
        feeder.send(k * 1_000_000)
    def rate_warn():
        return [s for m in diags.msgs for s in m.status
                if s.name == "fjr: /controller" and s.level == DiagnosticStatus.WARN and "measured period" in s.message]
    assert probe.spin_until(lambda: rate_warn(), 10.0), [s.message for m in diags.msgs for s in m.status]
    warn = rate_warn()[-1]
    assert "1 ms" in warn.message and "1/rate_hz = 2 ms" in warn.message, warn.message
    assert float({kv.key: kv.value for kv in warn.values}["measured_period_ms"]) == pytest.approx(1.0, abs=1e-9)
    assert ctrl.stop(signal.SIGINT) == 0
    s = json.loads(stats.read_text())
    assert s["rate_hz"] == 500.0 and s["measured_period_s"] == pytest.approx(1e-3, abs=1e-12)
    assert "measured period" in s["rate_warning"]
    assert "frame 'tool0', neither the base frame 'base' (wrench.base_frame) nor the sensor frame 'ft_sensor'" \
        in ctrl.stderr, ctrl.log_tail()


def test_a_live_tare_removes_a_bias(launch_node, probe):
    """``wrench.tare`` set on a running controller: the next wrench.tare_samples states are refused
    while the bias is averaged (off contact: the wrench is the bias alone); afterwards λ is the
    contact force's again, to round-off, and the node has set its trigger back to false."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters

    n_tare = 5
    feeder, ctrl = fed_controller(launch_node, probe, wrench__tare_samples=n_tare, state_timeout_s=10.0)
    OK = (ControllerState.STATUS_OK, ControllerState.STATUS_SATURATED)
    st, _ = feeder.send(0)
    assert st.status in OK
    lam_true = st.lambda_measured[0]
    assert lam_true == pytest.approx(-feeder.force[0], rel=1e-12)      # the wall: λ = −F_x
    bias = np.array([0.7, -1.1])
    req = SetParameters.Request(parameters=[Parameter(name="wrench.tare", value=ParameterValue(
        type=ParameterType.PARAMETER_BOOL, bool_value=True))])
    res = probe.call(SetParameters, "/controller/set_parameters", req)
    assert res.results[0].successful, res.results[0].reason
    for k in range(1, n_tare + 1):
        st, tau = feeder.send(k * 1_000_000, force=bias)                # off contact: the bias alone
        assert st.status == ControllerState.STATUS_REFUSED and st.refused_states == k and np.isfinite(tau).all()
    st, _ = feeder.send((n_tare + 1) * 1_000_000, force=feeder.force + bias)
    assert st.status in OK and st.refused_states == n_tare
    assert st.lambda_measured[0] == pytest.approx(lam_true, abs=1e-12)
    got = probe.call(GetParameters, "/controller/get_parameters", GetParameters.Request(names=["wrench.tare"]))
    assert got.values[0].bool_value is False
    assert ctrl.stop(signal.SIGINT) == 0
    assert "tare done: force bias (0.7, -1.1) N in 'base' over 5 wrenches" in ctrl.stderr, ctrl.log_tail()

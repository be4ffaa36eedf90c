"""Other arms and other surfaces than the paper's: the scenario files
config/circle.yaml (the paper's two-link arm on the outside of a circle) and
config/three_link.yaml (a three-link arm on the paper's wall, two motion coordinates).

* offline (``fjr_control.sim.run_sampled``, 10 s): each converges — the [5,10] s errors,
  the peak torque and the torque's total variation below 1.5× the figures measured on
  this machine (in MEASURED; the same margin as test_closed_loop.py) — stays bounded
  (λ near λd, no torque limit after the start, joints within their start's neighbourhood)
  and keeps the end effector on the surface at round-off;
* the controller's law sees the plant's circle c (one robot description: test_description.py);
  a circle run's meta draws (Rerun geometry, figures);
* with ROS (after ``make build``, inside tools/env.sh): the controller node's λ from the
  wrench is the plant's λ along each run, and a lockstep closed loop of the plant and
  controller nodes (real processes) agrees sample by sample with ``run_sampled``.
"""

from __future__ import annotations

import functools
import signal
import time

import casadi as cs
import numpy as np
import pytest

from fjr_control.controller import build_controller, check_force_orientation
from fjr_control.sim import load_config, run_sampled
from fjr_plant.constraint import CircleConstraint
from fjr_plant.plant_config import build_plant

from conftest import CONFIG

SCENARIOS = {"circle": CONFIG / "circle.yaml", "three_link": CONFIG / "three_link.yaml"}
W510 = "[5,10]"
MARGIN = 1.5

# Measured on this machine (fjr-sim sampled, 10 s; the files' headers give the same figures):
# [5,10] s max|e_p| (rad), max|λ̃| (N), peak |τ| (N·m), TV τ per joint (N·m/s).
MEASURED = {
    "circle": dict(e_p=1.095e-3, lam=5.376e-3, peak=24.79, tv=[8.44, 3.56]),
    "three_link": dict(e_p=5.209e-3, lam=1.936e-2, peak=21.51, tv=[6.07, 2.25, 1.29]),
}


@functools.lru_cache(maxsize=None)
def _run(name: str, duration: float = 10.0):
    pv, cv = load_config(SCENARIOS[name])
    rd, summ = run_sampled(pv, cv, duration)
    return pv, cv, rd, summ


# =========================================================================== offline
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_scenario_converges_and_stays_bounded(name):
    pv, cv, rd, s = _run(name)
    n = len(pv["joint_names"])
    for key in ("q", "qd", "qm", "qmd", "lam", "tau"):
        assert np.all(np.isfinite(rd[key])), key
    w, ref = s[W510], MEASURED[name]
    print(f"\n[{name}] [5,10] s: max|e_p| {w['max_abs_position_error_rad']:.3e} rad, max|λ̃| "
          f"{w['max_abs_force_error_N']:.3e} N, peak|τ| {w['peak_abs_torque_Nm']:.4g} N·m, TV "
          f"{np.round(w['torque_total_variation_Nm_per_s'], 2).tolist()} N·m/s; max|σ| "
          f"{s['max_constraint_residual']:.2e}")
    assert w["max_abs_position_error_rad"] < MARGIN * ref["e_p"]
    assert w["max_abs_force_error_N"] < MARGIN * ref["lam"]
    assert w["peak_abs_torque_Nm"] < MARGIN * ref["peak"]
    assert np.all(np.asarray(w["torque_total_variation_Nm_per_s"]) < MARGIN * np.asarray(ref["tv"]))
    # converged from the start: the task error at t = 0 is ≥ 0.28 rad, over [5,10] s < 2 % of it
    # (measured: circle 0.4 %, three-link 1.6 %)
    e0 = np.abs(rd["q2d_task"][0] - rd["q2"][0]).max()
    assert e0 > 0.28 and w["max_abs_position_error_rad"] < 0.02 * e0
    # bounded: λ near λd ∈ [4, 6] N after the blend, no limit engaged after the first 0.1 s,
    # every joint within 0.5 rad of where it started
    after = rd["t"] >= 1.0
    assert 3.9 < rd["lam"][after].min() and rd["lam"][after].max() < 6.1
    late = rd["t"] >= 0.1
    assert np.abs(rd["tau"][late]).max() < 0.5 * min(cv["torque_limit"])
    assert np.array_equal(rd["tau"][late], rd["tau_raw"][late])
    assert np.abs(rd["q"] - rd["q"][0]).max() < 0.5
    assert rd["q"].shape[1] == n
    # the end effector on the surface, at round-off
    assert s["max_constraint_residual"] < 1e-13
    if pv["constraint.kind"] == "circle":
        c = np.asarray(pv["constraint.center"])
        assert np.abs(np.hypot(*(rd["x_ee"] - c).T) - pv["constraint.radius"]).max() < 1e-13
    else:
        assert np.abs(rd["x_ee"][:, 0] - pv["constraint.offset"]).max() < 1e-13


def test_circle_normal_turns_along_the_run():
    """The circle scenario exercises a contact normal that moves (config/circle.yaml: ≈ 48°)."""
    pv, _, rd, _ = _run("circle")
    d = rd["x_ee"] - np.asarray(pv["constraint.center"])
    angle = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    assert 40.0 < angle.max() - angle.min() < 60.0


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_partition_is_well_conditioned_and_the_force_filter_stable(name):
    """Along each run A1 (the dependent joint's column of A) stays away from 0 with the sign
    that makes A1 Λ_λ < 0 (step1.py), and |A2/A1| stays bounded (the files' headers)."""
    pv, cv, rd, _ = _run(name)
    plant = build_plant(pv)
    ctrl = build_controller(cv)
    assert check_force_orientation(ctrl, plant.sim.x[:plant.n]) < 0
    r, part = plant.robot, plant.partition
    A = cs.Function("A", [r.q], [r.A(r.q, cs.DM(plant.sim.p))]).map(len(rd["q"]))
    A = np.asarray(A(rd["q"].T)).reshape(len(rd["q"]), r.n)   # one row (1×n, m = 1) per sample
    A1 = A[:, part.dependent[0]]
    ratio = np.abs(A[:, part.independent] / A1[:, None]).max()
    assert A1.max() < -0.75 and ratio < {"circle": 1.8, "three_link": 0.65}[name], (A1.min(), A1.max(), ratio)


def test_the_law_sees_the_plants_circle():
    pv, cv = load_config(SCENARIOS["circle"])
    plant = build_plant(pv)
    ctrl = build_controller(cv)
    sl = ctrl.robot.layout.constraint
    np.testing.assert_array_equal(ctrl.law.p0[sl], plant.sim.p[sl])
    np.testing.assert_array_equal(ctrl.law.p0[sl], CircleConstraint.params([1.5, 0.0], 0.5, "outside"))


def test_a_circle_run_draws(tmp_path):
    """fjr-sim's meta of a circle run carries the circle: the Rerun geometry and the figures work."""
    from fjr_control.figures import make_figures
    from fjr_control.rerun_log import Geometry
    from fjr_control.rundata import RunData

    _, _, rd, _ = _run("circle")
    assert rd.meta["constraint.kind"] == "circle"
    assert (rd.meta["constraint.center"], rd.meta["constraint.radius"], rd.meta["constraint.side"]) == \
           ([1.5, 0.0], 0.5, "outside")
    path = tmp_path / "circle_sampled.npz"
    rd.save(path)
    geo = Geometry.from_description(RunData.load(path).meta)
    assert geo.constraint_kind == "circle" and tuple(geo.constraint_params) == (1.5, 0.0, 0.5, -1.0)
    rim = geo.surface_points()
    assert np.abs(np.hypot(rim[:, 0] - 1.5, rim[:, 1]) - 0.5).max() < 1e-12
    assert abs(geo.sigma(rd["q"][-1])) < 1e-13
    files = make_figures(RunData.load(path), tmp_path / "figures")
    assert len(files) >= 5 and all(f.stat().st_size > 10_000 for f in files)


# =========================================================================== with ROS
def _ros():
    pytest.importorskip("rclpy")
    try:
        import fjr.msg  # noqa: F401 - only whether the built messages import
    except ImportError:
        pytest.skip("fjr messages not built (make build, tools/env.sh)")


@pytest.mark.parametrize("name", sorted(SCENARIOS) + ["tuned"])
def test_lambda_from_the_wrench_is_the_plants(name):
    """The controller node's λ from (F_x, F_y) at the measured q (any shape) is the plant's λ
    along the run; on the paper's wall (θ = 0) bit for bit."""
    _ros()
    from fjr_control.controller_node import lambda_from_wrench_function

    if name == "tuned":
        pv, cv = load_config(CONFIG / "tuned.yaml")
        rd, _ = run_sampled(pv, cv, 2.0)
    else:
        pv, cv, rd, _ = _run(name)
    ctrl = build_controller(cv)
    f = lambda_from_wrench_function(ctrl.robot, ctrl.law.p0, ctrl.partition.dependent)
    assert f.compiled
    lam = np.empty(len(rd["q"]))
    outputs = f.outputs[0]
    for i, (q, F) in enumerate(zip(rd["q"], rd["force"])):
        f.inputs[0][:] = q
        f.inputs[1][:] = F[:2]
        f.eval()
        lam[i] = outputs[0]
    assert f.outputs[0] is outputs                     # the same buffer every call
    err = np.abs(lam - rd["lam"][:, 0]).max()
    print(f"\n[{name}] λ from the wrench vs the plant's λ: max|Δλ| = {err:.2e} N over {len(lam)} states")
    if pv["constraint.kind"] == "line" and pv["constraint.normal_angle"] == 0.0:
        assert np.array_equal(lam, rd["lam"][:, 0])
    else:
        assert err < 1e-13


LOCKSTEP_S = 1.5
START_TIMEOUT = 20.0


def _ros_args(path, **overrides) -> list[str]:
    args = ["--ros-args", "--params-file", str(path)]
    for k, v in overrides.items():
        args += ["-p", f"{k}:={v}"]
    return args


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_lockstep_with_the_plant_matches_the_offline_loop(name, launch_node, probe):
    """Plant and controller nodes (the colcon install, real processes) in lockstep on the
    scenario's file for 1.5 s of sim time: every state answered, and the ROS loop agrees with
    run_sampled sample by sample (the tolerance of test_controller_node.py's lockstep test)."""
    _ros()
    from fjr.msg import ControllerState
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    path = SCENARIOS[name]
    js = probe.subscribe(JointState, "joint_states", depth=5000)
    cmds = probe.subscribe(Float64MultiArray, "effort_controller/commands", depth=5000)
    st = probe.subscribe(ControllerState, "controller/state", depth=5000)
    # the plant starts once joint_states and contact_wrench both have 2 subscribers (controller, probe)
    probe.subscribe(WrenchStamped, "contact_wrench", depth=5000)
    t0 = time.monotonic()
    ctrl = launch_node("controller", *_ros_args(path), name="controller")
    subs = {s.topic_name: s for s in probe.node.subscriptions}
    assert probe.spin_until(lambda: all(subs[t].get_publisher_count() >= 1 for t in
                                        ("/effort_controller/commands", "/controller/state")), START_TIMEOUT), \
        ctrl.log_tail()
    plant = launch_node("plant", *_ros_args(path, duration_s=LOCKSTEP_S, start_after_subscribers=2), name="plant")
    assert probe.spin_until(lambda: plant.returncode is not None, 60.0), plant.log_tail() + ctrl.log_tail()
    wall = time.monotonic() - t0
    assert plant.returncode == 0, plant.log_tail()
    steps = int(round(LOCKSTEP_S * 1000))
    assert probe.spin_until(lambda: len(js) >= steps + 1 and len(st) >= steps + 1 and len(cmds) >= steps + 1,
                            10.0), (len(js), len(st), len(cmds), ctrl.log_tail())
    assert ctrl.running(), ctrl.log_tail()
    assert ctrl.stop(signal.SIGINT) == 0, ctrl.log_tail()

    states = {_stamp_ns(m): m for m in js.msgs}
    assert sorted(states) == [k * 1_000_000 for k in range(steps + 1)]
    answers = {_stamp_ns(m): m for m in st.msgs if m.status in (ControllerState.STATUS_OK,
                                                               ControllerState.STATUS_SATURATED)}
    assert sorted(answers)[: steps + 1] == sorted(states)
    assert all(m.refused_states == 0 for m in st.msgs)

    pv, cv = load_config(path)
    rd, _ = run_sampled(pv, cv, LOCKSTEP_S)
    n = len(pv["joint_names"])
    pos = np.array([states[k * 1_000_000].position for k in range(steps + 1)])
    q_ros, qm_ros = pos[:, :n], pos[:, n:2 * n]
    tau_ros = np.array([answers[k * 1_000_000].tau for k in range(steps + 1)])
    lam_ros = np.array([answers[k * 1_000_000].lambda_measured[0] for k in range(steps + 1)])
    dq = np.abs(q_ros - rd["q"]).max()
    dqm = np.abs(qm_ros - rd["qm"]).max()
    dtau = np.abs(tau_ros - rd["tau"]).max()
    dlam = np.abs(lam_ros - rd["lam"][:, 0]).max()
    same = int(np.sum(np.all(q_ros == rd["q"], axis=1)))
    print(f"\n[{name}] lockstep over ROS vs run_sampled, {steps + 1} samples: max|Δq| = {dq:.3g} rad, "
          f"max|Δq_m| = {dqm:.3g} rad, max|Δτ| = {dtau:.3g} N·m, max|Δλ| = {dlam:.3g} N, {same} samples with "
          f"q bit-identical; {LOCKSTEP_S} s of sim time in {wall:.1f} s of wall time (incl. start-up)")
    assert dq < 1e-9 and dqm < 1e-9 and dtau < 1e-6 and dlam < 1e-9
    # converging over ROS as offline: the law's error falls from the start's
    e_end = np.abs(np.array(answers[steps * 1_000_000].e_p)).max()
    e0 = np.abs(rd["q2d_task"][0] - rd["q2"][0]).max()
    assert e_end < 0.1 * e0, (e0, e_end)
    assert "states answered" in ctrl.stderr

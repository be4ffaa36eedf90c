"""Managed nodes: plant and controller driven through their lifecycle on a running loop.

Both start with ``managed:=true`` and wait unconfigured; the standard lifecycle services
(what ``ros2 lifecycle set`` and launch's lifecycle events call) configure, activate,
deactivate and shut them down, without restarting a process. Lockstep, so the checks do
not depend on the machine's load.
"""

from __future__ import annotations

from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState

from conftest import CONFIG
from fjr.msg import ConstraintState, ControllerState
from sensor_msgs.msg import JointState

TUNED = CONFIG / "tuned.yaml"
T = 30.0



def transition(probe, node, tid):
    res = probe.call(ChangeState, f"/{node}/change_state", ChangeState.Request(transition=Transition(id=tid)))
    assert res.success, (node, tid)


def state(probe, node):
    return probe.call(GetState, f"/{node}/get_state", GetState.Request()).current_state.id


def stamp(m):
    return m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec


def test_configure_activate_deactivate_on_a_running_loop(launch_node, probe):
    js = probe.subscribe(JointState, "joint_states", depth=1)
    cs = probe.subscribe(ConstraintState, "constraint_state", depth=1)
    st = probe.subscribe(ControllerState, "controller/state", depth=100)
    ctrl = launch_node("controller", "--ros-args", "--params-file", str(TUNED), "-p", "managed:=true",
                       name="controller")
    plant = launch_node("plant", "--ros-args", "--params-file", str(TUNED), "-p", "managed:=true",
                        "-p", "lockstep_timeout_s:=0.1", name="plant")
    assert state(probe, "plant") == state(probe, "controller") == State.PRIMARY_STATE_UNCONFIGURED
    for node in ("controller", "plant"):
        transition(probe, node, Transition.TRANSITION_CONFIGURE)
        assert state(probe, node) == State.PRIMARY_STATE_INACTIVE
    probe.spin_for(0.5)
    assert len(js) == 0 and len(st) == 0                      # configured, inactive: silent

    transition(probe, "controller", Transition.TRANSITION_ACTIVATE)
    transition(probe, "plant", Transition.TRANSITION_ACTIVATE)
    assert probe.spin_until(lambda: len(st) and stamp(st.last) > 1.5, T), plant.log_tail() + ctrl.log_tail()
    assert st.last.status in (ControllerState.STATUS_OK, ControllerState.STATUS_SATURATED)

    # the controller deactivated: one safe command (status STALE), then silence; the plant goes on
    # on its safe torque (lockstep timeouts)
    transition(probe, "controller", Transition.TRANSITION_DEACTIVATE)
    assert probe.spin_until(lambda: st.last.status == ControllerState.STATUS_STALE, 5.0)
    n_states = len(st)
    timeouts = cs.last.command_timeouts
    probe.spin_for(1.0)
    assert len(st) == n_states, "an inactive controller published"
    assert cs.last.command_timeouts > timeouts and cs.last.safe_torque_active

    # active again: it starts from the measured state (start blend) and answers again
    t_back = stamp(js.last)
    transition(probe, "controller", Transition.TRANSITION_ACTIVATE)
    assert probe.spin_until(lambda: len(st) > n_states and stamp(st.last) > t_back + 2.0
                            and st.last.status == ControllerState.STATUS_OK, T), ctrl.log_tail()
    assert abs(st.last.e_p[0]) < 5e-3 and abs(st.last.lambda_tilde[0]) < 5e-2, (st.last.e_p, st.last.lambda_tilde)

    # the plant paused and resumed: nothing published while inactive, sim time goes on from where it was
    transition(probe, "plant", Transition.TRANSITION_DEACTIVATE)
    probe.spin_for(0.3)
    paused_at = stamp(js.last)
    probe.spin_for(0.5)
    assert stamp(js.last) == paused_at
    transition(probe, "plant", Transition.TRANSITION_ACTIVATE)
    assert probe.spin_until(lambda: stamp(js.last) > paused_at + 0.1, T)
    assert stamp(js.last) < paused_at + 5.0                  # no jump of sim time

    for node in ("plant", "controller"):
        transition(probe, node, Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert probe.spin_until(lambda: plant.returncode is not None and ctrl.returncode is not None, 15.0)
    assert plant.returncode == 0 and ctrl.returncode == 0, plant.log_tail() + ctrl.log_tail()

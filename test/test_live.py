"""Parameters tuned on a running loop, and the nodes' health on /diagnostics (real processes).

A lockstep plant and the controller run ``config/tuned.yaml`` (lockstep: the figures do not
depend on the machine's load; the parameter path is the same in realtime). Through the standard
parameter services (what ``ros2 param set`` and rqt_reconfigure call): a reference and a
gain change take effect in ``controller/state``; a bad value is refused with the
schema's reason and the old value stays; a read-only parameter is refused as such.
"""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters

from conftest import CONFIG
from fjr.msg import ControllerState

TUNED = CONFIG / "tuned.yaml"
START_TIMEOUT = 30.0



def double_array(name, values):
    return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                                                     double_array_value=list(values)))


def set_params(probe, *params):
    return probe.call(SetParameters, "/controller/set_parameters", SetParameters.Request(parameters=list(params)))


def get_array(probe, name):
    res = probe.call(GetParameters, "/controller/get_parameters", GetParameters.Request(names=[name]))
    return list(res.values[0].double_array_value)


def test_live_parameters_and_diagnostics(launch_node, probe):
    states = probe.subscribe(ControllerState, "controller/state", depth=1)
    diags = probe.subscribe(DiagnosticArray, "/diagnostics", depth=50)
    launch_node("controller", "--ros-args", "--params-file", str(TUNED), name="controller")
    launch_node("plant", "--ros-args", "--params-file", str(TUNED), "-p", "start_after_subscribers:=1",
                name="plant")

    def sim_time():
        return states.last.header.stamp.sec + 1e-9 * states.last.header.stamp.nanosec if len(states) else -1.0
    assert probe.spin_until(lambda: sim_time() > 2.0, START_TIMEOUT + 30)   # past the 1 s start blend
    before = states.last
    t_before = before.header.stamp.sec + 1e-9 * before.header.stamp.nanosec
    q2d_offset = np.pi / 4                                # the file's offset

    # a reference: amplitude 0 and a new offset — then q2d is exactly the new offset
    res = set_params(probe, double_array("reference.q2d.amplitude", [0.0]),
                     double_array("reference.q2d.offset", [q2d_offset + 0.02]))
    assert all(r.successful for r in res.results), [r.reason for r in res.results]
    # and a gain, then the value read back
    res = set_params(probe, double_array("psi", [25.0, 22.0]))
    assert res.results[0].successful, res.results[0].reason
    assert get_array(probe, "psi") == [25.0, 22.0]

    def shifted():
        m = states.last
        t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        return t > t_before and abs(m.q2d[0] - (q2d_offset + 0.02)) < 1e-12
    assert probe.spin_until(shifted, 5.0), (states.last.q2d, states.last.header.stamp)

    # a bad value: refused with the schema's reason, the old value stays
    res = set_params(probe, double_array("psi", [-1.0, 20.0]))
    assert not res.results[0].successful
    assert "psi" in res.results[0].reason and "minimum" in res.results[0].reason, res.results[0].reason
    assert get_array(probe, "psi") == [25.0, 22.0]
    res = set_params(probe, double_array("reference.q2d.offset", [0.1, 0.2]))   # wrong length
    assert not res.results[0].successful and "reference.q2d.offset" in res.results[0].reason
    # read-only: the joint names, the constraint, the law's kind of start
    res = set_params(probe, double_array("link_lengths", [1.0, 2.0]))
    assert not res.results[0].successful and "read-only" in res.results[0].reason.lower(), res.results[0].reason

    # the loop kept running and converges on the new reference (the re-start's blend is 1 s)
    t_set = sim_time()
    assert probe.spin_until(lambda: sim_time() > t_set + 2.5, 60)
    last = states.last
    assert last.status in (0, 4) and abs(last.e_p[0]) < 5e-3, (last.status, list(last.e_p))

    # /diagnostics: one status per node, OK while the loop runs, with the counters
    assert probe.spin_until(lambda: {s.name for m in diags.msgs for s in m.status}
                            >= {"fjr: /plant", "fjr: /controller"}, 5.0)
    latest = {}
    for m in diags.msgs:
        for s in m.status:
            latest[s.name] = s
    ctl = latest["fjr: /controller"]
    assert ctl.level == DiagnosticStatus.OK, ctl.message
    assert int({kv.key: kv.value for kv in ctl.values}["answered"]) > 1000
    plant = latest["fjr: /plant"]
    assert plant.level == DiagnosticStatus.OK, plant.message
    assert int({kv.key: kv.value for kv in plant.values}["states_published"]) > 1000

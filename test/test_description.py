"""The robot description (fjr_plant/description.py) is declared once and read by every node.

* the plant's, the controller's and the recorder's schemas hold the same parameter
  entries for it (declared once, not copies that could drift), and the constraint's entries are the shapes'
  own (constraint.py ``parameters()``);
* every config file gives it once, in its ``/**`` section: no node section repeats a
  description parameter, and plant, controller and recorder read the same values from it;
* the recorder, a real process given ``config/circle.yaml``, draws the circle (before, it
  had no circle parameters and drew the default wall).
"""

from __future__ import annotations

import signal

import numpy as np
import pytest
import yaml

from fjr_common.params import ParameterError, flatten, load_yaml_section
from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_plant.constraint import KINDS, constraint_parameters
from fjr_plant.description import ROBOT_DESCRIPTION, ROBOT_DESCRIPTION_NAMES
from fjr_plant.plant_config import PLANT_SCHEMA

from conftest import CONFIG, RosProbe

CONFIGS = sorted(CONFIG.glob("*.yaml"))


def _recorder_schema():
    pytest.importorskip("rclpy")
    try:
        from fjr_control.recorder_node import RECORDER_SCHEMA
    except ImportError as e:   # fjr.msg not built
        pytest.skip(f"recorder not importable: {e}")
    return RECORDER_SCHEMA


def test_every_node_declares_the_same_description_entries():
    schemas = [PLANT_SCHEMA, CONTROLLER_SCHEMA, _recorder_schema()]
    for p in ROBOT_DESCRIPTION:
        for s in schemas:
            assert s.by_name[p.name] == p, (s.node, p.name)   # the same entry (the controller's via with_live)
    # the constraint's part is the shapes' own declarations, every shape's, once
    names = [p.name for p in constraint_parameters()]
    assert names[0] == "constraint.kind" and names[-1] == "constraint.dependent_joints"
    assert PLANT_SCHEMA.by_name["constraint.kind"].choices == tuple(KINDS)
    for cls in KINDS.values():
        assert set(cls.value_names()) <= ROBOT_DESCRIPTION_NAMES
        assert all(n.startswith("constraint.") for n in cls.value_names())
    assert len(names) == len(set(names))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_config_files_give_the_description_once(path):
    doc = yaml.safe_load(path.read_text())
    for key, section in doc.items():
        if str(key).strip("/") == "**":
            continue
        flat = flatten(section["ros__parameters"] or {})
        repeated = sorted(set(flat) & ROBOT_DESCRIPTION_NAMES)
        assert not repeated, f"{path.name}: section {key!r} repeats description parameters {repeated}"
    values = {}
    for node in ("plant", "controller", "recorder"):
        sec = load_yaml_section(path, node)
        values[node] = {k: v for k, v in sec.items() if k in ROBOT_DESCRIPTION_NAMES}
    assert values["plant"] == values["controller"] == values["recorder"]
    pv = PLANT_SCHEMA.validate(load_yaml_section(path, "plant"))
    cv = CONTROLLER_SCHEMA.validate(load_yaml_section(path, "controller"))
    assert {n: pv[n] for n in ROBOT_DESCRIPTION_NAMES} == {n: cv[n] for n in ROBOT_DESCRIPTION_NAMES}


def test_a_bad_description_value_is_named_by_every_node():
    bad = {"constraint.kind": "circle", "constraint.radius": -1.0}
    for schema in (PLANT_SCHEMA, CONTROLLER_SCHEMA):
        with pytest.raises(ParameterError, match=r"parameter 'constraint.radius': -1.0 is below the minimum"):
            schema.validate(bad)
    with pytest.raises(ParameterError, match="'constraint.dependent_joints'"):
        PLANT_SCHEMA.validate({"constraint.dependent_joints": [0, 1]})


def test_the_recorder_process_draws_the_circle_of_the_file(ros_domain, tmp_path, launch_node):
    """A recorder given config/circle.yaml (a real process, its static surface in the .rrd)."""
    _recorder_schema()
    from rerun.chunk import RrdReader

    rrd = tmp_path / "circle.rrd"
    rec = launch_node("recorder", "--ros-args", "--params-file", str(CONFIG / "circle.yaml"), "-p", "sink:=save",
                      "-p", f"path:={rrd}", name="recorder")
    probe = RosProbe(ros_domain, "test_description")
    try:
        assert probe.spin_until(lambda: probe.node.count_subscribers("/joint_states") >= 1, 30), rec.log_tail()
        assert rec.stop(signal.SIGINT, timeout=15) == 0, rec.log_tail()
    finally:
        probe.close()
    rims = [np.array(ch.to_record_batch().column("LineStrips2D:strips").to_pylist()[0][0], float)
            for ch in RrdReader(str(rrd)).stream()
            if ch.entity_path == "/arm/surface" and "LineStrips2D:strips" in ch.to_record_batch().schema.names]
    assert len(rims) == 1 and len(rims[0]) > 100, rims
    np.testing.assert_allclose(np.hypot(rims[0][:, 0] - 1.5, rims[0][:, 1]), 0.5, atol=1e-6)   # float32

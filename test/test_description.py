"""The robot description (fjr_plant/description.py) is declared once and read by every node.

* the plant's, the controller's and the recorder's schemas hold the same parameter
  entries for it (declared once, not copies that could drift), and the constraint's entries are the shapes'
  own (constraint.py ``parameters()``);
* every config file gives it once, in its ``/**`` section: no node section repeats a
  description parameter, and plant, controller and recorder read the same values from it;
* the recorder, a real process given ``config/circle.yaml``, draws the circle (before, it
  had no circle parameters and drew the default wall);
* a new surface is one class: an ellipse defined in a fresh interpreter and added to
  ``constraint.KINDS`` is a ``constraint.kind`` choice of both schemas, and the plant, the
  law and the drawing follow it (the closed loop converges on it, σ at round-off).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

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


NEW_SHAPE = r'''
"""A new surface through the whole stack: one class and one KINDS entry (run in a fresh interpreter)."""
import json, sys
import numpy as np
from fjr_common.params import Param
from fjr_plant import constraint as C


class EllipseConstraint(C.Constraint):
    """σ = s (a/2) (1 − u² − v²), u = (x − c_x)/a, v = (y − c_y)/b: |∂σ/∂x| = 1 at (c_x ∓ a, c_y)."""
    m = 1
    param_names = ("center_x", "center_y", "semi_x", "semi_y", "side")
    kind = "ellipse"

    def sigma(self, x, c):
        u, v = (x[0] - c[0]) / c[2], (x[1] - c[1]) / c[3]
        return c[4] * c[2] / 2 * (1 - u * u - v * v)

    @classmethod
    def parameters(cls):
        return [Param("constraint.ellipse_center", "double[]", [2.0, 0.0], "Ellipse: center.", length=2, unit="m"),
                Param("constraint.semi_axes", "double[]", [1.0, 1.5], "Ellipse: semi-axes (x, y).", min=1e-3,
                      length=2, unit="m")]

    @classmethod
    def params_from_values(cls, v):
        return np.array([*v["constraint.ellipse_center"], *v["constraint.semi_axes"], -1.0])   # outside


C.KINDS["ellipse"] = EllipseConstraint

# imported after the ellipse is in KINDS: the schemas take their constraint.kind choices from it when built
from fjr_common.params import load_yaml_section
from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_control.rerun_log import Geometry
from fjr_control.sim import run_sampled
from fjr_plant.plant_config import PLANT_SCHEMA

config = sys.argv[1]
shape = {"constraint.kind": "ellipse", "constraint.ellipse_center": [2.0, 0.0], "constraint.semi_axes": [1.0, 1.5]}
pv = PLANT_SCHEMA.validate({**load_yaml_section(config, "plant"), **shape})
cv = CONTROLLER_SCHEMA.validate({**load_yaml_section(config, "controller"), **shape})
rd, summ = run_sampled(pv, cv, float(sys.argv[2]))
geo = Geometry.from_description(rd.meta)
t = rd["t"]
late = t >= t[-1] / 2
print(json.dumps({"kinds": list(PLANT_SCHEMA.by_name["constraint.kind"].choices),
                  "e_p": float(np.abs(rd["q2d_task"] - rd["q2"])[late].max()),
                  "lam": float(np.abs(rd["lamd_task"] - rd["lam"])[late].max()),
                  "sigma": float(max(abs(geo.sigma(q)) for q in rd["q"][::50])),
                  "rim": geo.surface_points().tolist()[:3], "n_rim": len(geo.surface_points())}))
'''


def test_a_new_surface_is_one_class(tmp_path):
    path = tmp_path / "new_shape.py"
    path.write_text(NEW_SHAPE)
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, str(path), str(CONFIG / "tuned.yaml"), "4"], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["kinds"] == ["line", "circle", "ellipse"]
    # [2, 4] s of the tuned law on the ellipse: as on the wall (3.7e-3 rad, 3.0e-2 N over [5, 10] s)
    assert r["e_p"] < 1e-2 and r["lam"] < 0.1, r
    assert r["sigma"] < 1e-12, r
    rim = np.array(r["rim"])                              # traced from σ alone (Surface.trace)
    assert r["n_rim"] > 50 and np.allclose(((rim[:, 0] - 2.0) / 1.0) ** 2 + (rim[:, 1] / 1.5) ** 2, 1.0, atol=1e-9)


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_the_description_section_comes_last(path):
    """rcl keeps -p overrides under /** and applies sections in file order: a /** section
    above a node section would let that section override -p (found by test_plant_node's
    realtime tests, whose -p rate_hz was silently ignored)."""
    keys = [str(k).strip("/") for k in yaml.safe_load(path.read_text())]
    assert "**" not in keys[:-1], keys


def test_command_line_overrides_win_and_a_wildcard_first_is_warned(ros_domain, tmp_path, launch_node):
    _recorder_schema()
    # paper.yaml sets rate_hz and timing_mode in the plant's section: -p wins
    plant = launch_node("plant", "--ros-args", "--params-file", str(CONFIG / "paper.yaml"), "-p",
                        "timing_mode:=realtime", "-p", "rate_hz:=250.0", "-p", "start_after_subscribers:=0",
                        "-p", "duration_s:=0.02", name="plant")
    assert plant.wait(60) == 0, plant.log_tail()
    assert "realtime at 250 Hz" in plant.stderr + plant.stdout, plant.log_tail()
    assert "warning" not in plant.stderr, plant.log_tail()
    # the same file with /** first: the start warns, naming the fix
    text = (CONFIG / "paper.yaml").read_text()
    i = text.index("/**:\n")
    flipped = tmp_path / "flipped.yaml"
    flipped.write_text(text[i:] + "\n" + text[:i])
    bad = launch_node("plant", "--ros-args", "--params-file", str(flipped), "-p", "start_after_subscribers:=0",
                      "-p", "duration_s:=0.02", "-p", "timing_mode:=realtime", name="flipped")
    end = time.monotonic() + 60
    while time.monotonic() < end and " at 1000 Hz" not in bad.stderr + bad.stdout:
        time.sleep(0.1)
    # rcl's order: the file's lockstep won over -p timing_mode:=realtime (so it does not end by itself)
    assert "lockstep at 1000 Hz" in bad.stderr + bad.stdout, bad.log_tail()
    assert "its '/**' section comes before '/**/plant'" in bad.stderr and "put the '/**' section last" in bad.stderr
    assert bad.stop(signal.SIGINT) == 0, bad.log_tail()

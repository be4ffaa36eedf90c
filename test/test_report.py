"""fjr-report (fjr_control/report.py) on the bag of a real demo run, and on bags made from it.

The demo (lockstep, 2 s, real processes) writes a bag and its own summary; fjr-report, run
on that bag, must give the same numbers. A decimated bag — the controller and constraint
states every 10th period plus every non-OK controller state, with the message fields the
decimating nodes add (ConstraintState.states_published, ControllerState.restarts) — must give
the same tracking figures (they come from the full-rate topics) and the law's internals at
the lower rate. The .rrd is read back. A bag without a parameter file needs --config.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import CONFIG, executable

pytestmark = [pytest.mark.filterwarnings("ignore:RRD file has no footer")]

TUNED = CONFIG / "tuned.yaml"
DURATION_S = 2.0
EVERY = 10                     # decimation of the observability topics
TRACKING = ("[0,10]", "[2,10]", "max_constraint_residual", "samples", "duration_s", "refused_messages")


@pytest.fixture(scope="module")
def demo(ros_env, tmp_path_factory):
    """A short lockstep demo: its output folder and summary."""
    out = tmp_path_factory.mktemp("demo")
    p = subprocess.run([sys.executable, "-m", "fjr_control.demo", "--config", str(TUNED), "--out", str(out),
                        "--mode", "lockstep", "--duration", str(DURATION_S)], env=ros_env, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    return {"out": out, "bag": out / "tuned_lockstep.mcap", "summary": json.loads((out / "summary.json").read_text()),
            "stdout": p.stdout}


def write_bag(src: Path, dst: Path, *, every: int = 1, config: Path | None = None, drop_joint_state: int | None = None,
              stop_at: int | None = None) -> None:
    """A copy of bag ``src``: the constraint and controller states every ``every``-th (and every
    non-OK controller state), in the message layout of the decimating nodes — ConstraintState
    .sequence the index among constraint states, .states_published the joint states published
    so far; ControllerState.sequence the index among controller states, .restarts, STATUS_STOPPED
    — the other topics as they are (raw); ``config`` attached; the joint state ``drop_joint_state``
    left out; the controller state ``stop_at`` turned into a STOPPED one."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer
    from mcap_ros2._dynamic import serialize_dynamic
    from mcap_ros2.decoder import DecoderFactory

    from fjr_control.bag import CONFIG_ATTACHMENT

    extra = {"fjr/msg/ConstraintState": ("uint64 sequence\n", "uint64 sequence\nuint64 states_published\n"),
             "fjr/msg/ControllerState": ("uint8 STATUS_SATURATED = 4\n",
                                         "uint8 STATUS_SATURATED = 4\nuint8 STATUS_STOPPED = 5\n")}
    with open(src, "rb") as fh, open(dst, "wb") as out:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="test_report")
        if config is not None:
            w.add_attachment(create_time=0, log_time=0, name=CONFIG_ATTACHMENT, media_type="application/yaml",
                             data=config.read_bytes())
        channels, encoders, kept = {}, {}, {"cs": 0, "ctl": 0}
        seen = {"js": 0, "ctl": 0}
        for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=True):
            if channel.topic not in channels:
                text = schema.data.decode()
                if schema.name in extra:
                    old, new = extra[schema.name]
                    assert old in text
                    added = "states_published" if "Constraint" in schema.name else "STATUS_STOPPED"
                    if added not in text:             # a bag of the nodes before the decimating fields
                        text = text.replace(old, new, 1)
                    if schema.name == "fjr/msg/ControllerState" and "\nuint64 restarts\n" not in text:
                        head, sep, deps = text.partition("\n=====")
                        text = head.rstrip("\n") + "\nuint64 restarts\n" + sep + deps
                    encoders[channel.topic] = serialize_dynamic(schema.name, text)[schema.name]
                sid = w.register_schema(name=schema.name, encoding="ros2msg", data=text.encode())
                channels[channel.topic] = w.register_channel(topic=channel.topic, message_encoding="cdr",
                                                             schema_id=sid)
            data = message.data
            if schema.name == "sensor_msgs/msg/JointState":
                seen["js"] += 1
                if seen["js"] - 1 == drop_joint_state:
                    continue
            elif schema.name == "fjr/msg/ConstraintState":
                if msg.sequence % every:
                    continue
                fields = {f: getattr(msg, f) for f in msg.__slots__}
                fields.update(sequence=kept["cs"], states_published=getattr(msg, "states_published", msg.sequence + 1)
                              or msg.sequence + 1)
                kept["cs"] += 1
                data = encoders[channel.topic](fields)
            elif schema.name == "fjr/msg/ControllerState":
                i = seen["ctl"]
                seen["ctl"] += 1
                status = 5 if i == stop_at else msg.status
                if i % every and status in (0, 4):
                    continue
                fields = {f: getattr(msg, f) for f in msg.__slots__}
                fields.update(sequence=kept["ctl"], restarts=0, status=status)
                kept["ctl"] += 1
                data = encoders[channel.topic](fields)
            w.add_message(channels[channel.topic], log_time=message.log_time, publish_time=message.publish_time,
                          data=data)
        w.finish()


def run_report(*args) -> subprocess.CompletedProcess:
    """The installed fjr-report script (ROS-free: runs in any environment with the venv)."""
    return subprocess.run([sys.executable, str(executable("fjr-report")), *map(str, args)], capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def full_report(demo, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    p = run_report(demo["bag"], "-o", out, "--config", TUNED, "--stats", demo["out"] / "logs")
    assert p.returncode == 0, p.stdout + p.stderr
    return {"out": out, "summary": json.loads((out / "summary.json").read_text()), "stdout": p.stdout}


def test_report_of_a_demo_bag_reproduces_the_demos_summary(demo, full_report):
    """Every tracking figure, counter and the judgement, exactly; the table printed is the demo's."""
    d, r = demo["summary"], full_report["summary"]
    for key in TRACKING + ("ok", "problems", "states", "answered", "unanswered_states", "law_samples",
                           "plant_refused_commands", "controller_refused_states", "commands_recorded",
                           "controller_stopped_states", "messages_recorded"):
        assert r[key] == d[key], key
    assert r["samples"] == int(DURATION_S * 1000) + 1 and r["ok"]
    table = [ln for ln in demo["stdout"].splitlines() if ln.startswith("lockstep    [")]
    assert table and all(ln in full_report["stdout"] for ln in table)
    assert "reported in" in full_report["stdout"]
    # a lockstep summary carries only what lockstep means
    assert "deadline_misses" not in r and "realtime" not in r
    assert "states_on_time" not in r["stats"]["plant"] and "lateness" not in r["stats"]["plant"]
    assert "lag_receive_minus_stamp" not in r["stats"]["recorder"]


def test_the_run_data_is_the_plants_own(demo, full_report):
    """λ from the wrench through the surface equals the plant's multipliers, σ from the
    kinematics the plant's residual (both in the bag's constraint states)."""
    from fjr_control.bag import read_bag
    from fjr_control.rundata import RunData

    rd = RunData.load(full_report["out"] / "tuned_lockstep.npz")
    rec = read_bag(demo["bag"])
    first = rec.constraint_first
    assert np.allclose(rd["lam"][0], first.multipliers, rtol=1e-12, atol=1e-12)
    last = rec.constraint_last
    assert np.allclose(rd["lam"][-1], last.multipliers, rtol=1e-12, atol=1e-12)
    assert np.allclose(rd["sigma"][-1], last.residual, atol=1e-15)
    assert np.isfinite(rd["tau"]).all() and np.isfinite(rd["lam"]).all()


def test_rrd_holds_the_arm_and_every_series_at_full_rate(full_report):
    from test_recorder import read_rrd

    rrd = read_rrd(full_report["out"] / "tuned_lockstep.rrd")
    n = full_report["summary"]["samples"]
    for path in ("/joint_states/position/shoulder", "/joint_states/velocity/elbow_rotor",
                 "/contact_wrench/force/x", "/constraint_state/multipliers/0",
                 "/effort_controller/commands/shoulder_rotor"):
        assert path in rrd and rrd[path]["rows"] == n, path
    for path in ("/controller/state/s/0", "/controller/state/z1_tilde/shoulder", "/controller/state/v3",
                 "/controller/state/e_p/shoulder"):
        assert path in rrd and rrd[path]["rows"] == full_report["summary"]["law_samples"], path
    for path in ("/arm/links", "/arm/joints", "/arm/contact_force"):
        assert rrd[path]["rows"] > 0, path
    assert rrd["/arm/surface"]["static"]
    assert "/joint_states/position" in rrd and rrd["/joint_states/position"]["rows"] == n   # the bag's own
    t = rrd["/joint_states/position/shoulder"]["t"]
    assert t == sorted(t) and t[0] == 0 and t[-1] == int(DURATION_S * 1e9)


def test_decimated_bag_same_tracking_internals_at_the_lower_rate(demo, full_report, tmp_path):
    from fjr_control.bag import read_bag
    from fjr_control.report import main
    from fjr_control.rundata import RunData

    bag = tmp_path / "decimated.mcap"
    write_bag(demo["bag"], bag, every=EVERY, config=TUNED)
    assert main([str(bag), "-o", str(tmp_path / "out"), "--no-rrd", "--mode", "lockstep"]) == 0
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    full = full_report["summary"]
    for key in TRACKING:
        assert s[key] == full[key], key
    assert s["ok"] and s["config"].endswith("(config.yaml)")
    status = read_bag(demo["bag"]).controller.column("status")
    every_nth = np.arange(len(status)) % EVERY == 0
    answered = np.isin(status, (0, 4))
    assert s["messages_recorded"]["controller_state"] == (every_nth | ~answered).sum() < len(status) / 2
    a = RunData.load(full_report["out"] / "tuned_lockstep.npz")
    b = RunData.load(tmp_path / "out" / "decimated.npz")
    ta, sa = a.law("s")
    tb, sb = b.law("s")
    assert len(tb) == s["law_samples"] == (every_nth & answered).sum() and len(tb) < len(ta) / 5
    idx = np.searchsorted(ta, tb)
    assert np.array_equal(ta[idx], tb) and np.array_equal(sa[idx], sb)
    assert np.isfinite(b.law("V3")[1]).all() and np.isfinite(b.law("z2_tilde")[1]).all()
    assert np.array_equal(a["tau"], b["tau"]) and np.array_equal(a["lam"], b["lam"])


def test_a_safe_stop_and_a_lost_message_are_not_ok(demo, tmp_path, capsys):
    from fjr_control.report import main

    bag = tmp_path / "stopped.mcap"
    write_bag(demo["bag"], bag, every=EVERY, config=TUNED, drop_joint_state=700, stop_at=1500)
    assert main([str(bag), "-o", str(tmp_path / "out"), "--no-rrd", "--mode", "lockstep"]) == 1
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert not s["ok"] and s["controller_stopped_states"] == 1
    assert any(p.startswith("safe stop") for p in s["problems"]), s["problems"]
    assert any("missing from the bag" in p and "'joint_states': 1" in p for p in s["problems"]), s["problems"]


def test_the_recorders_bag_carries_its_config_and_one_without_needs_config(demo, tmp_path):
    from fjr_control.bag import CONFIG_ATTACHMENT, read_bag

    assert read_bag(demo["bag"]).attachment_text(CONFIG_ATTACHMENT)     # the recorder attached its file
    bare = tmp_path / "bare.mcap"
    write_bag(demo["bag"], bare)                                         # the same messages, no attachment
    assert read_bag(bare).attachment_text(CONFIG_ATTACHMENT) is None
    p = run_report(bare, "-o", demo["out"] / "no_config")
    assert p.returncode == 2, p.stdout + p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("fjr-report: ") and "--config" in lines[0], p.stderr
    assert not (demo["out"] / "no_config" / "summary.json").exists()


def test_not_a_bag_is_a_clear_error(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    p = run_report(junk, "--config", TUNED)
    assert p.returncode == 2 and "not a readable MCAP bag" in p.stderr, p.stderr


def test_controller_states_in_columns_are_mcap_ros2s_decoding(demo, tmp_path):
    """bag.MessageTable (offsets walked once per layout, read with numpy) against mcap_ros2's
    own decoder, message by message and field by field, on the demo's bag and on one whose
    ControllerState schema has a field more (the decimated bag)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from fjr_control.bag import read_bag

    bag = tmp_path / "decimated.mcap"
    write_bag(demo["bag"], bag, every=EVERY, config=TUNED, stop_at=3)
    for path in (demo["bag"], bag):
        table = read_bag(path).controller
        with open(path, "rb") as fh:
            msgs = [m for s, _c, _m, m in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                log_time_order=False) if s.name == "fjr/msg/ControllerState"]
        assert len(table) == len(msgs) > 100
        for name in ("status", "sequence", "rho", "v3", "deadline_misses", "header.stamp.sec", "state_stamp.nanosec"):
            np.testing.assert_array_equal(table.column(name), [eval("m." + name) for m in msgs], err_msg=name)
        for name in ("q2d", "s", "z1_tilde", "tau"):
            col, lengths = table.column(name), table.lengths(name)
            for i, m in enumerate(msgs):
                assert lengths[i] == len(getattr(m, name))
                np.testing.assert_array_equal(col[i, : lengths[i]], getattr(m, name), err_msg=name)
    assert table.has("restarts") and (table.column("restarts") == 0).all()

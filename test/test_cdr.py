"""fjr_common/cdr.py against rclpy's own serializer: bytes we write deserialize to the
message we meant, and what rclpy serializes parses to its fields."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from fjr_common.cdr import (CdrError, JointStateReader, JointStateWriter, WrenchStampedWriter,
                            encode_float64_multiarray, parse_float64_multiarray, parse_wrench_stamped)

RNG = np.random.default_rng(7)
FRAMES = ["", "b", "base", "base_link_x", "ü-frame"]
NAME_SETS = [[], ["a"], ["shoulder", "elbow", "shoulder_rotor", "elbow_rotor"], ["j1", "jj2", "jjj3", "j"]]


def _values(n):
    v = RNG.normal(size=n) * 10.0 ** RNG.integers(-300, 300, size=n)
    if n:
        v[RNG.integers(n)] = RNG.choice([math.nan, math.inf, -math.inf, 5e-324, -0.0])
    return v


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("names", NAME_SETS)
def test_joint_state_writer_deserializes_to_the_message(frame, names):
    w = JointStateWriter(frame, names)
    n = len(names)
    pos, vel, eff = _values(n), _values(n), _values(n)
    w.position[:], w.velocity[:], w.effort[:] = pos, vel, eff
    w.set_stamp(1_700_000_123_456_789_012)
    m = deserialize_message(w.bytes(), JointState)
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (1_700_000_123, 456_789_012)
    assert m.header.frame_id == frame and list(m.name) == names
    for got, want in ((m.position, pos), (m.velocity, vel), (m.effort, eff)):
        np.testing.assert_array_equal(np.asarray(got), want)


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("names", NAME_SETS)
def test_joint_state_reader_parses_rclpy_bytes(frame, names):
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = 42, 999_999_999
    m.header.frame_id = frame
    m.name = names
    n = len(names)
    # lengths may differ from the names (the controller refuses such states; the reader reports them)
    m.position, m.velocity, m.effort = list(_values(n)), list(_values(max(n - 1, 0))), []
    reader = JointStateReader()
    ns, got_names, pos, vel, eff = reader.parse(serialize_message(m))
    assert ns == 42 * 1_000_000_000 + 999_999_999 and got_names == names
    np.testing.assert_array_equal(pos, np.asarray(m.position))
    np.testing.assert_array_equal(vel, np.asarray(m.velocity))
    assert eff.size == 0
    same = reader.parse(serialize_message(m))[1]
    assert same is got_names                          # unchanged names: no decoding, the same list


def test_wrench_writer_and_parser():
    w = WrenchStampedWriter("base")
    w.force[:] = [-5.25, 1e-300, 0.0]
    w.torque[:] = [1.0, 2.0, 3.0]
    w.set_stamp(3_000_000_007)
    m = deserialize_message(w.bytes(), WrenchStamped)
    assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (3, 7, "base")
    assert (m.wrench.force.x, m.wrench.force.y, m.wrench.torque.z) == (-5.25, 1e-300, 3.0)
    for frame in FRAMES:
        m.header.frame_id = frame
        m.wrench.force.x = math.nan
        ns, got_frame, fx, fy, fz = parse_wrench_stamped(serialize_message(m))
        assert ns == 3_000_000_007 and math.isnan(fx) and fy == 1e-300 and fz == 0.0
        assert got_frame == frame.encode() and got_frame.decode() == frame


@pytest.mark.parametrize("label", ["", "answers 12.000000345", "x" * 37])
@pytest.mark.parametrize("n", [0, 1, 2, 7])
def test_float64_multiarray(label, n):
    v = _values(n)
    m = deserialize_message(encode_float64_multiarray(v, label), Float64MultiArray)
    assert len(m.layout.dim) == 1 and m.layout.dim[0].label == label
    assert m.layout.dim[0].size == m.layout.dim[0].stride == n and m.layout.data_offset == 0
    np.testing.assert_array_equal(np.asarray(m.data), v)
    # and rclpy's bytes, with no layout or several dimensions
    for dims in ([], [MultiArrayDimension(label=label, size=n, stride=n), MultiArrayDimension(label="b")]):
        msg = Float64MultiArray(data=list(v))
        msg.layout.dim = dims
        got_label, data = parse_float64_multiarray(serialize_message(msg))
        assert got_label == (label if dims else "")
        np.testing.assert_array_equal(data, v)


def test_truncated_bytes_are_refused():
    m = JointState(name=["a", "b"], position=[1.0, 2.0], velocity=[3.0, 4.0])
    raw = serialize_message(m)
    for cut in (3, 12, 20, len(raw) - 9):
        with pytest.raises(CdrError):
            JointStateReader().parse(raw[:cut])
    wr = serialize_message(WrenchStamped())
    for cut in (3, 12, len(wr) - 1):
        with pytest.raises(CdrError):
            parse_wrench_stamped(wr[:cut])
    with pytest.raises(CdrError):
        parse_float64_multiarray(encode_float64_multiarray(np.ones(3), "x")[:-8])

"""The loop's messages in their wire format (CDR), written in place and read without rclpy.

Fast DDS carries ROS 2 messages as XCDR1 little-endian: a 4-byte encapsulation header
(``00 01 00 00``), then the fields in order, each aligned to its size relative to the
payload (strings: uint32 length with the NUL, the bytes, NUL; sequences: uint32 count,
then the elements; float64 aligned to 8). The plant's and the controller's hot path
publishes pre-serialized bytes (``publish_raw`` of rclpy's ``Publisher.publish``) and
takes raw bytes, parsed here with numpy views — measured in docs/realtime_notes.md
as the cheapest receive path. Tested against rclpy's own (de)serializer (test/test_cdr.py).
"""

from __future__ import annotations

import struct

import numpy as np

__all__ = ["JointStateWriter", "WrenchStampedWriter", "encode_float64_multiarray", "JointStateReader",
           "parse_wrench_stamped", "parse_float64_multiarray", "CdrError"]

HEADER = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_XY = struct.Struct("<dd")


class CdrError(ValueError):
    """The bytes are not a well-formed message of the expected type."""


def _pad(out: bytearray, align: int) -> None:
    p = (len(out) - 4) % align
    if p:
        out += b"\x00" * (align - p)


def _string(out: bytearray, text: str) -> None:
    _pad(out, 4)
    raw = text.encode()
    out += _U32.pack(len(raw) + 1) + raw + b"\x00"


def _doubles(out: bytearray, count: int) -> int:
    """A float64 sequence of ``count`` zeros; its first element's byte offset."""
    _pad(out, 4)
    out += _U32.pack(count)
    _pad(out, 8)
    at = len(out)
    out += b"\x00" * (8 * count)
    return at


class _Writer:
    def __init__(self, buf: bytearray):
        self.buf = buf

    def set_stamp(self, ns: int) -> None:
        sec, nsec = divmod(ns, 1_000_000_000)
        _STAMP.pack_into(self.buf, 4, sec, nsec)

    def view(self, at: int, count: int) -> np.ndarray:
        return np.frombuffer(self.buf, dtype="<f8", count=count, offset=at)

    def bytes(self) -> bytes:
        return bytes(self.buf)


class JointStateWriter(_Writer):
    """sensor_msgs/JointState with fixed frame and names; ``position``, ``velocity``,
    ``effort`` are writable float64 views into the serialized bytes."""

    def __init__(self, frame_id: str, names: list[str]):
        b = bytearray(HEADER)
        b += _STAMP.pack(0, 0)
        _string(b, frame_id)
        _pad(b, 4)
        b += _U32.pack(len(names))
        for name in names:
            _string(b, name)
        n = len(names)
        at = [_doubles(b, n) for _ in range(3)]
        super().__init__(b)
        self.position, self.velocity, self.effort = (self.view(a, n) for a in at)


class WrenchStampedWriter(_Writer):
    """geometry_msgs/WrenchStamped with a fixed frame; ``force``, ``torque`` are float64[3] views."""

    def __init__(self, frame_id: str):
        b = bytearray(HEADER)
        b += _STAMP.pack(0, 0)
        _string(b, frame_id)
        _pad(b, 8)
        at = len(b)
        b += b"\x00" * 48
        super().__init__(b)
        self.force, self.torque = self.view(at, 3), self.view(at + 24, 3)


def encode_float64_multiarray(values: np.ndarray, label: str) -> bytes:
    """std_msgs/Float64MultiArray: one layout dimension (label, size = stride = len), the values."""
    b = bytearray(HEADER)
    n = len(values)
    b += _U32.pack(1)
    _string(b, label)
    _pad(b, 4)
    b += struct.pack("<II", n, n)
    b += _U32.pack(0)                                   # data_offset
    at = _doubles(b, n)
    b[at:at + 8 * n] = np.asarray(values, dtype="<f8").tobytes()
    return bytes(b)


class _Reader:
    __slots__ = ("data", "pos")

    def __init__(self, data: bytes):
        if len(data) < 4 or data[1] != 1:
            raise CdrError("not little-endian CDR")
        self.data = data
        self.pos = 4

    def align(self, a: int) -> None:
        p = (self.pos - 4) % a
        if p:
            self.pos += a - p

    def u32(self) -> int:
        self.align(4)
        if self.pos + 4 > len(self.data):
            raise CdrError("truncated")
        (v,) = _U32.unpack_from(self.data, self.pos)
        self.pos += 4
        return v

    def string_bytes(self) -> bytes:
        n = self.u32()
        end = self.pos + n
        if n == 0 or end > len(self.data):
            raise CdrError("bad string")
        s = self.data[self.pos:end - 1]
        self.pos = end
        return s

    def doubles(self) -> np.ndarray:
        n = self.u32()
        if n == 0:
            return np.zeros(0)
        self.align(8)                                   # no padding after an empty sequence
        end = self.pos + 8 * n
        if end > len(self.data):
            raise CdrError("truncated float64 sequence")
        a = np.frombuffer(self.data, dtype="<f8", count=n, offset=self.pos)
        self.pos = end
        return a

    def stamp_ns(self) -> int:
        sec, nsec = _STAMP.unpack_from(self.data, 4)
        self.pos = 12
        return sec * 1_000_000_000 + nsec


def header_stamp_ns(data: bytes) -> int:
    """The ``header.stamp`` of any message that starts with a std_msgs/Header, in ns, without
    decoding the rest (a recorder that logs a fraction of what it writes)."""
    if len(data) < 12 or data[1] != 1:
        raise CdrError("not little-endian CDR with a header")
    sec, nsec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


class JointStateReader:
    """Parse sensor_msgs/JointState bytes: (stamp ns, names, position, velocity, effort).

    The names are decoded only when their bytes differ from the previous message's (the
    same list object is returned otherwise, so a caller can compare it by identity); the
    arrays are read-only views into ``data``.
    """

    def __init__(self):
        self._names_raw = None
        self._names: list[str] = []

    def parse(self, data: bytes):
        r = _Reader(data)
        ns = r.stamp_ns()
        r.string_bytes()                                # frame_id
        count = r.u32()
        start = r.pos
        for _ in range(count):
            r.string_bytes()
        raw = data[start:r.pos]
        if raw != self._names_raw:
            r2 = _Reader(data)
            r2.pos = start
            self._names = [r2.string_bytes().decode(errors="replace") for _ in range(count)]
            self._names_raw = raw
        return ns, self._names, r.doubles(), r.doubles(), r.doubles()


def parse_wrench_stamped(data: bytes) -> tuple[int, bytes, float, float, float]:
    """(stamp ns, header.frame_id as UTF-8 bytes, F_x, F_y, F_z) of geometry_msgs/WrenchStamped bytes.

    The frame comes back undecoded (one small bytes object): a caller compares it with its
    frames' ``str.encode()`` and decodes it only to name an unknown one."""
    r = _Reader(data)
    ns = r.stamp_ns()
    frame = r.string_bytes()
    r.align(8)
    if r.pos + 48 > len(data):
        raise CdrError("truncated wrench")
    fx, fy = _XY.unpack_from(data, r.pos)
    (fz,) = struct.unpack_from("<d", data, r.pos + 16)
    return ns, frame, fx, fy, fz


def parse_float64_multiarray(data: bytes) -> tuple[str, np.ndarray]:
    """(first layout dimension's label or '', data) of std_msgs/Float64MultiArray bytes."""
    r = _Reader(data)
    dims = r.u32()
    label = ""
    for i in range(dims):
        s = r.string_bytes()
        if i == 0:
            label = s.decode(errors="replace")
        r.u32()
        r.u32()
    r.u32()                                             # data_offset
    return label, r.doubles()

"""A ROS 2 bag in MCAP, rosbag2's default storage: the messages as they were on the wire.

``BagWriter`` writes serialized (CDR) messages — what the recorder takes raw from its
subscriptions, no re-serialization — under the ``ros2`` MCAP profile, with each type's
``ros2msg`` schema (its .msg text and those of its dependencies, from the installed
packages' ``share/<pkg>/msg``), so ``ros2 bag info/play``, Foxglove and PlotJuggler read
it, and so does any MCAP reader. Attachments (e.g. the run's parameter file,
:data:`CONFIG_ATTACHMENT`) travel inside the file.

``read_bag`` is the one reader of a run's bag (the demo, ``fjr-report``, the tests): the
full-rate topics parsed straight from their bytes (fjr_common.cdr), the two fjr messages
decoded from the schema stored in the bag (``mcap_ros2``), so a field added to them later
is read by name or left out. ROS-free: writing locates the .msg files through the ament
index, reading needs only ``mcap`` and ``mcap-ros2-support``.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

__all__ = ["BagWriter", "message_definition", "read_bag", "Recording", "MessageTable", "CONFIG_ATTACHMENT",
           "BagError"]

#: Name of the attachment holding the run's ROS 2 parameter file (plant and controller sections).
CONFIG_ATTACHMENT = "config.yaml"

_BUILTIN = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
            "int64", "uint64", "string", "wstring"}
_SEPARATOR = "=" * 80 + "\n"


def _msg_file(pkg: str, name: str) -> Path:
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory(pkg)) / "msg" / f"{name}.msg"


def _field_types(text: str, pkg: str) -> list[str]:
    """'pkg/Type' of every non-builtin field of a .msg text (constants and comments skipped)."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        typ, _, rest = line.partition(" ")
        if "=" in rest:
            continue                                          # a constant: TYPE NAME = VALUE
        base = re.sub(r"(<=\d+)?(\[[^\]]*\])?$", "", typ)   # bounded strings, arrays
        if base in _BUILTIN:
            continue
        out.append(base if "/" in base else f"{pkg}/{base}")
    return out


def message_definition(type_name: str) -> str:
    """The ``ros2msg`` schema of ``type_name`` ('pkg/msg/Type' or 'pkg/Type'): its .msg text,
    then each dependency once as ``MSG: pkg/Type`` blocks (rosbag2's convention)."""
    pkg, *_, name = type_name.split("/")
    main = _msg_file(pkg, name).read_text()
    seen, blocks, todo = {f"{pkg}/{name}"}, [], _field_types(main, pkg)
    while todo:
        dep = todo.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        dpkg, dname = dep.split("/")
        text = _msg_file(dpkg, dname).read_text()
        blocks.append(f"{_SEPARATOR}MSG: {dep}\n{text}")
        todo += _field_types(text, dpkg)
    return main + "".join("\n" + b for b in blocks)


class BagWriter:
    """MCAP file of raw CDR messages on the given topics ({topic: 'pkg/msg/Type'})."""

    def __init__(self, path: str | Path, topics: dict[str, str], *, compression: str = "zstd",
                 attachments: dict[str, bytes] | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._w = Writer(self._fh, compression=comp)
        self._w.start(profile="ros2", library="fjr recorder")
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        schemas: dict[str, int] = {}
        for topic, type_name in topics.items():
            if type_name not in schemas:
                schemas[type_name] = self._w.register_schema(
                    name=type_name, encoding="ros2msg", data=message_definition(type_name).encode())
            self.channels[topic] = self._w.register_channel(topic=topic, message_encoding="cdr",
                                                            schema_id=schemas[type_name])
            self.counts[topic] = 0
        for name, data in (attachments or {}).items():       # e.g. {CONFIG_ATTACHMENT: the parameter file}
            self._w.add_attachment(create_time=0, log_time=0, name=name, media_type="application/octet-stream",
                                   data=bytes(data))
        self._closed = False

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        self._w.add_message(self.channels[topic], log_time=log_time_ns, data=data, publish_time=publish_time_ns)
        self.counts[topic] += 1

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._w.finish()
            self._fh.close()


# --------------------------------------------------------------------------- reading
class BagError(ValueError):
    """The file is not a bag of a run (not MCAP, or none of the loop's topics)."""


# message type → what read_bag calls it (the topic names may carry a namespace)
KINDS = {"sensor_msgs/msg/JointState": "joint_states", "geometry_msgs/msg/WrenchStamped": "contact_wrench",
         "fjr/msg/ConstraintState": "constraint_state", "std_msgs/msg/Float64MultiArray": "commands",
         "fjr/msg/ControllerState": "controller_state"}


@dataclass
class Recording:
    """A run's bag as arrays, in the order the messages were recorded.

    ``js_*``: every joint state (stamp ns, position and velocity by ``js_names``);
    ``wrench_*``: every contact wrench (stamp ns, F_x, F_y); ``cmd_*``: every command, the
    stamp of the state it answers (from its layout label, −1 without one) and its values
    (NaN-padded to the longest); ``controller``: every ControllerState, a MessageTable
    (columns by field name, whatever the bag's schema holds; empty list without any);
    ``constraint_first``/``constraint_last``: the first and last ConstraintState
    (decoded) — the counters live in the last. ``counts`` per kind, ``attachments`` by name.
    """

    path: Path
    counts: dict = field(default_factory=dict)
    attachments: dict = field(default_factory=dict)
    js_names: list = field(default_factory=list)
    js_t: np.ndarray = None
    js_position: np.ndarray = None
    js_velocity: np.ndarray = None
    js_effort: np.ndarray = None           # NaN where a joint state carries no effort for that joint
    wrench_t: np.ndarray = None
    wrench_force: np.ndarray = None
    cmd_answers: np.ndarray = None
    cmd_tau: np.ndarray = None
    controller: "MessageTable | list" = field(default_factory=list)
    constraint_first: object = None
    constraint_last: object = None
    log_time_ns: tuple = (0, 0)

    @property
    def wall_span_s(self) -> float:
        """Wall time from the first message recorded to the last (their receive times)."""
        return (self.log_time_ns[1] - self.log_time_ns[0]) * 1e-9

    def attachment_text(self, name: str) -> str | None:
        data = self.attachments.get(name)
        return None if data is None else data.decode()


_SIZES = {"bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2, "int32": 4, "uint32": 4,
          "float32": 4, "int64": 8, "uint64": 8, "float64": 8}
_DTYPES = {"bool": "u1", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
           "int32": "<i4", "uint32": "<u4", "float32": "<f4", "int64": "<i8", "uint64": "<u8", "float64": "<f8"}


class MessageTable:
    """Messages of one type, decoded into columns: ``column(name)`` is every message's field
    ``name`` (nested fields dotted: ``header.stamp.sec``), one row per message in recorded
    order — scalars as (n,), arrays as (n, width) NaN-padded with their lengths in
    ``lengths(name)``. ``message(i)`` decodes message i whole (mcap_ros2).

    Decoding: the messages are grouped by byte length; for each group the field offsets are
    walked once through the bag's schema on its first message, every message of the group is
    checked to have that layout (the same sequence and string lengths at the same places), and
    the fields are read for all at once with numpy; the first and last of each group are decoded
    by mcap_ros2 as well and must agree. A message that does not fit is decoded on its own."""

    def __init__(self, schema):
        from mcap_ros2._dynamic import TimeDefinition, _for_each_msgdef
        from mcap_ros2.decoder import DecoderFactory

        self.schema = schema
        self._decode = DecoderFactory().decoder_for("cdr", schema)
        defs = {"builtin_interfaces/Time": TimeDefinition, "builtin_interfaces/Duration": TimeDefinition}

        def keep(name, short, msgdef):
            defs[name] = defs[short] = msgdef
        _for_each_msgdef(schema.name, schema.data.decode(), keep)
        self._defs = defs
        self._root = defs[schema.name]
        self.data: list[bytes] = []
        self._cols: dict | None = None

    def append(self, data: bytes) -> None:
        self.data.append(data)
        self._cols = None

    def __len__(self) -> int:
        return len(self.data)

    def message(self, i: int):
        return self._decode(self.data[i])

    # -- layout of one message -------------------------------------------------------------
    def _walk(self, data: bytes):
        """{field: (offset, type, count or None)} and [(offset of a u32 length, its value)]."""
        fields, checks = {}, []
        pos = 4

        def align(p, a):
            r = (p - 4) % a
            return p + (a - r if r else 0)

        def u32(p):
            p = align(p, 4)
            (v,) = struct.unpack_from("<I", data, p)
            checks.append((p, v))
            return p + 4, v

        def walk(msgdef, p, prefix):
            for f in msgdef.fields:
                t, name = f.type, prefix + f.name
                fixed = t.array_size if t.is_array and t.is_fixed_size_array() else None
                if not t.is_primitive_type():
                    nested = self._defs[f"{t.pkg_name}/{t.type}"]
                    if t.is_array:
                        count = fixed
                        if count is None:
                            p, count = u32(p)
                        for k in range(count):
                            p = walk(nested, p, f"{name}.{k}.")
                    else:
                        p = walk(nested, p, name + ".")
                elif t.type in ("string", "wstring"):
                    count = fixed if t.is_array else 1
                    if t.is_array and fixed is None:
                        p, count = u32(p)
                    for _ in range(count):
                        p, n = u32(p)
                        p += n * (4 if t.type == "wstring" else 1)
                else:
                    size = _SIZES[t.type]
                    if t.is_array:
                        count = fixed
                        if count is None:
                            p, count = u32(p)
                        if count and size > 1:
                            p = align(p, size)
                        fields[name] = (p, t.type, count)
                        p += size * count
                    else:
                        p = align(p, size) if size > 1 else p
                        fields[name] = (p, t.type, None)
                        p += size
            return p
        end = walk(self._root, pos, "")
        if end > len(data):
            raise struct.error("message shorter than its layout")
        return fields, checks

    def _columns(self) -> dict:
        if self._cols is not None:
            return self._cols
        n = len(self.data)
        groups: dict[int, list[int]] = {}
        for i, d in enumerate(self.data):
            groups.setdefault(len(d), []).append(i)
        parts = []                                    # (row indices, {field: (values, count)})
        for length, rows in groups.items():
            rows = np.array(rows)
            try:
                fields, checks = self._walk(self.data[rows[0]])
            except (struct.error, KeyError, IndexError):
                fields = None
            if fields is not None:
                raw = np.frombuffer(b"".join(self.data[i] for i in rows), np.uint8).reshape(len(rows), length)
                fit = np.ones(len(rows), bool)
                for off, v in checks:
                    fit &= raw[:, off:off + 4].copy().view("<u4")[:, 0] == v
                cols = {}
                for name, (off, typ, count) in fields.items():
                    size = _SIZES[typ]
                    width = 1 if count is None else count
                    block = raw[fit, off:off + size * width].copy().view(_DTYPES[typ])
                    if count == 0:                    # an empty array field (e.g. φ̂ with adaptation off)
                        block = np.zeros((int(fit.sum()), 0), _DTYPES[typ])
                    cols[name] = (block.reshape(-1) if count is None else block.reshape(len(block), count), count)
                if fit.any() and self._agrees(cols, rows[fit]):
                    parts.append((rows[fit], cols))
                    rows = rows[~fit]
                else:
                    fields = None
            for i in rows:                            # one by one: a layout of its own
                fields, _ = self._walk(self.data[i])
                raw = np.frombuffer(self.data[i], np.uint8)[None, :]
                cols = {name: (raw[:, off:off + _SIZES[t] * (c or 1)].copy().view(_DTYPES[t]).reshape(
                    (1,) if c is None else (1, c)), c) for name, (off, t, c) in fields.items()}
                if not self._agrees(cols, np.array([i]), check_all=True):
                    raise BagError(f"a {self.schema.name} message cannot be read by its schema")
                parts.append((np.array([i]), cols))
        out = {}
        names = list(dict.fromkeys(k for _, cols in parts for k in cols))
        for name in names:
            arrays = [(r, cols[name]) for r, cols in parts if name in cols]
            if all(c is None for _, (_, c) in arrays):
                col = np.zeros(n, np.result_type(*[v.dtype for _, (v, _) in arrays]))
                for r, (v, _) in arrays:
                    col[r] = v
                out[name] = (col, None)
            else:
                width = max((v.shape[1] if v.ndim == 2 else 1) for _, (v, _) in arrays)
                col, lengths = np.full((n, width), np.nan), np.zeros(n, int)
                for r, (v, _) in arrays:
                    v = v.reshape(len(r), -1)
                    col[r, : v.shape[1]] = v
                    lengths[r] = v.shape[1]
                out[name] = (col, lengths)
        self._cols = out
        return out

    def _agrees(self, cols: dict, rows: np.ndarray, check_all: bool = False) -> bool:
        """Do the columns of these rows match mcap_ros2's decoding (first and last, or all)?"""
        picks = range(len(rows)) if check_all else sorted({0, len(rows) - 1})
        for k in picks:
            msg = self._decode(self.data[rows[k]])
            for name, (v, count) in cols.items():
                ref = msg
                for part in name.split("."):
                    ref = ref[int(part)] if part.isdigit() else getattr(ref, part)
                got = v[k] if count is None else list(v[k])
                if isinstance(ref, (bytes, bytearray)):
                    ref = list(ref)
                if count is None:
                    if not (got == ref or (isinstance(ref, float) and math.isnan(ref) and math.isnan(got))):
                        return False
                elif not np.array_equal(np.asarray(got, float), np.asarray(ref, float), equal_nan=True):
                    return False
        return True

    def column(self, name: str) -> np.ndarray:
        cols = self._columns()
        if name not in cols:
            return np.zeros((len(self), 0)) if len(self) else np.zeros(0)
        return cols[name][0]

    def has(self, name: str) -> bool:
        return name in self._columns()

    def lengths(self, name: str) -> np.ndarray:
        """Entries of an array field per message (0 where it was empty)."""
        col = self._columns().get(name)
        return np.zeros(len(self), int) if col is None or col[1] is None else col[1]


_RECORD = struct.Struct("<BQ")          # opcode, length
_MESSAGE = struct.Struct("<HIQQ")       # channel id, sequence, log time, publish time
_OP_MESSAGE = 0x05


def _messages(fh, reader):
    """(schema, channel, log time, data) of every message, chunk by chunk in file order: the chunks'
    records parsed here (struct over the decompressed bytes), ~10× cheaper per message than the
    mcap reader's record objects; that reader's own iteration where the file has no chunk index
    or the chunks do not hold every message the statistics count."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk

    summary = reader.get_summary()
    stats = summary.statistics if summary is not None else None
    if summary is None or not summary.chunk_indexes or stats is None:
        for schema, channel, m in reader.iter_messages(log_time_order=False):
            yield schema, channel, m.log_time, m.data
        return
    channels, schemas = summary.channels, summary.schemas
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        fh.seek(ci.chunk_start_offset + _RECORD.size)
        chunk = Chunk.read(ReadDataStream(fh))
        if chunk.compression == "zstd":
            import zstandard
            data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
        elif chunk.compression == "lz4":
            import lz4.frame
            data = lz4.frame.decompress(chunk.data)
        elif not chunk.compression:
            data = chunk.data
        else:
            raise BagError(f"chunk compression {chunk.compression!r} is not supported")
        pos, end = 0, len(data)
        while pos < end:
            op, length = _RECORD.unpack_from(data, pos)
            body = pos + _RECORD.size
            if op == _OP_MESSAGE:
                ch, _seq, log_time, _pub = _MESSAGE.unpack_from(data, body)
                c = channels[ch]
                out.append((schemas.get(c.schema_id), c, log_time, data[body + _MESSAGE.size: body + length]))
            pos = body + length
    if len(out) != stats.message_count:                 # messages outside the chunks: read it whole
        for schema, channel, m in reader.iter_messages(log_time_order=False):
            yield schema, channel, m.log_time, m.data
        return
    yield from out


def read_bag(path: str | Path) -> Recording:
    """Every message of a run's bag (see :class:`Recording`); BagError naming the file."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from fjr_common.cdr import CdrError, JointStateReader, parse_float64_multiarray, parse_wrench_stamped
    from fjr_common.interfaces import parse_stamp_label

    path = Path(path)
    rec = Recording(path=path)
    js = JointStateReader()
    js_t, js_pos, js_vel, js_eff, w_t, w_f, c_ans, c_tau = ([] for _ in range(8))
    order: dict[int, list | None] = {}           # id(names list) → indices into js_names (None: same order)
    decoders: dict[int, object] = {}
    last_cs = None
    table = None
    factory = DecoderFactory()
    counts = dict.fromkeys(KINDS.values(), 0)
    t_lo, t_hi = None, None
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            for att in reader.iter_attachments():
                rec.attachments[att.name] = bytes(att.data)
            for schema, channel, lt, data in _messages(fh, reader):
                kind = KINDS.get(schema.name) if schema is not None else None
                if kind is None:
                    continue
                counts[kind] += 1
                if t_lo is None or lt < t_lo:
                    t_lo = lt
                if t_hi is None or lt > t_hi:
                    t_hi = lt
                try:
                    if kind == "joint_states":
                        ns, names, pos, vel, eff = js.parse(data)
                        key = id(names)
                        if key not in order:
                            if not rec.js_names:
                                rec.js_names = list(names)
                            order[key] = (None if list(names) == rec.js_names else
                                          [names.index(j) if j in names else -1 for j in rec.js_names])
                        idx = order[key]
                        if idx is not None:       # another name order: into the first message's
                            pos = np.array([pos[i] if i >= 0 and i < len(pos) else np.nan for i in idx])
                            vel = np.array([vel[i] if i >= 0 and i < len(vel) else np.nan for i in idx])
                            eff = np.array([eff[i] if i >= 0 and i < len(eff) else np.nan for i in idx])
                        if len(pos) != len(rec.js_names) or len(vel) != len(rec.js_names):
                            raise CdrError(f"{len(pos)} positions, {len(vel)} velocities for "
                                           f"{len(rec.js_names)} names")
                        js_t.append(ns)
                        js_pos.append(pos)
                        js_vel.append(vel)
                        js_eff.append(eff if len(eff) == len(rec.js_names) else np.full(len(rec.js_names), np.nan))
                    elif kind == "contact_wrench":
                        ns, _frame, fx, fy, _fz = parse_wrench_stamped(data)
                        w_t.append(ns)
                        w_f.append((fx, fy))
                    elif kind == "commands":
                        label, values = parse_float64_multiarray(data)
                        stamp = parse_stamp_label(label)
                        c_ans.append(-1 if stamp is None else stamp)
                        c_tau.append(values)
                    else:
                        dec = decoders.get(schema.id)
                        if dec is None:
                            dec = decoders[schema.id] = factory.decoder_for("cdr", schema)
                        if kind == "controller_state":
                            if table is None:
                                table = MessageTable(schema)
                            table.append(data)
                        else:
                            if rec.constraint_first is None:
                                rec.constraint_first = dec(data)
                            last_cs = (dec, data)
                except (CdrError, ValueError, IndexError, struct.error) as e:
                    raise BagError(f"{path}: a {kind} message on {channel.topic} cannot be read: {e}") from None
    except (McapError, OSError) as e:
        raise BagError(f"{path}: not a readable MCAP bag ({e})") from None
    if not any(counts.values()):
        raise BagError(f"{path}: none of the loop's topics ({', '.join(sorted(set(KINDS.values())))}) is in it")
    if last_cs is not None:
        rec.constraint_last = last_cs[0](last_cs[1])
    rec.counts = counts
    rec.log_time_ns = (t_lo, t_hi)
    k = len(rec.js_names)
    rec.js_t = np.array(js_t, dtype=np.int64)
    rec.js_position = np.array(js_pos, float).reshape(-1, k)
    rec.js_velocity = np.array(js_vel, float).reshape(-1, k)
    rec.js_effort = np.array(js_eff, float).reshape(-1, k)
    rec.wrench_t = np.array(w_t, dtype=np.int64)
    rec.wrench_force = np.array(w_f, float).reshape(-1, 2)
    rec.cmd_answers = np.array(c_ans, dtype=np.int64)
    width = max((len(v) for v in c_tau), default=0)
    rec.cmd_tau = np.full((len(c_tau), width), np.nan)
    for i, v in enumerate(c_tau):
        rec.cmd_tau[i, : len(v)] = v
    if table is not None:
        rec.controller = table
    return rec

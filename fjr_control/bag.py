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

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

__all__ = ["BagWriter", "message_definition", "read_bag", "Recording", "CONFIG_ATTACHMENT", "BagError"]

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
    (NaN-padded to the longest); ``controller``: every ControllerState, decoded (fields
    by name, whatever the bag's schema holds) with its stamp in ``controller_t``;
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
    wrench_t: np.ndarray = None
    wrench_force: np.ndarray = None
    cmd_answers: np.ndarray = None
    cmd_tau: np.ndarray = None
    controller: list = field(default_factory=list)
    controller_t: np.ndarray = None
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


def _stamp(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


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
    js_t, js_pos, js_vel, w_t, w_f, c_ans, c_tau, ctl, ctl_t = ([] for _ in range(9))
    order: dict[int, list | None] = {}           # id(names list) → indices into js_names (None: same order)
    decoders: dict[int, object] = {}
    last_cs = None
    factory = DecoderFactory()
    counts = dict.fromkeys(KINDS.values(), 0)
    t_lo, t_hi = None, None
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            for att in reader.iter_attachments():
                rec.attachments[att.name] = bytes(att.data)
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                kind = KINDS.get(schema.name) if schema is not None else None
                if kind is None:
                    continue
                counts[kind] += 1
                data = message.data
                lt = message.log_time
                if t_lo is None or lt < t_lo:
                    t_lo = lt
                if t_hi is None or lt > t_hi:
                    t_hi = lt
                try:
                    if kind == "joint_states":
                        ns, names, pos, vel, _eff = js.parse(data)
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
                        if len(pos) != len(rec.js_names) or len(vel) != len(rec.js_names):
                            raise CdrError(f"{len(pos)} positions, {len(vel)} velocities for "
                                           f"{len(rec.js_names)} names")
                        js_t.append(ns)
                        js_pos.append(pos)
                        js_vel.append(vel)
                    elif kind == "contact_wrench":
                        ns, fx, fy, _fz = parse_wrench_stamped(data)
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
                            msg = dec(data)
                            ctl.append(msg)
                            ctl_t.append(_stamp(msg))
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
    rec.wrench_t = np.array(w_t, dtype=np.int64)
    rec.wrench_force = np.array(w_f, float).reshape(-1, 2)
    rec.cmd_answers = np.array(c_ans, dtype=np.int64)
    width = max((len(v) for v in c_tau), default=0)
    rec.cmd_tau = np.full((len(c_tau), width), np.nan)
    for i, v in enumerate(c_tau):
        rec.cmd_tau[i, : len(v)] = v
    rec.controller = ctl
    rec.controller_t = np.array(ctl_t, dtype=np.int64)
    return rec

"""A ROS 2 bag in MCAP, rosbag2's default storage: the messages as they were on the wire.

``BagWriter`` writes serialized (CDR) messages — what the recorder takes raw from its
subscriptions, no re-serialization — under the ``ros2`` MCAP profile, with each type's
``ros2msg`` schema (its .msg text and those of its dependencies, from the installed
packages' ``share/<pkg>/msg``), so ``ros2 bag info/play``, Foxglove and PlotJuggler read
it, and so does any MCAP reader (``mcap_ros2.reader``, which the demo and the tests use).
ROS-free apart from locating the .msg files through the ament index.
"""

from __future__ import annotations

import re
from pathlib import Path

from mcap.writer import CompressionType, Writer

__all__ = ["BagWriter", "message_definition"]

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

    def __init__(self, path: str | Path, topics: dict[str, str], *, compression: str = "zstd"):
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
        self._closed = False

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        self._w.add_message(self.channels[topic], log_time=log_time_ns, data=data, publish_time=publish_time_ns)
        self.counts[topic] += 1

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._w.finish()
            self._fh.close()

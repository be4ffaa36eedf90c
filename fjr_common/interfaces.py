"""Conventions shared by the nodes' messages (ROS-free; docs/interfaces.md).

A command (``std_msgs/Float64MultiArray``) from fjr's controller labels its one layout
dimension with the stamp of the joint state it answers, ``"answers <sec>.<nanosec>"``:
a plant or driver pairs commands with states by it, and a consumer that reads only
``data`` (ros2_control's forward command controllers) loses nothing.
"""

from __future__ import annotations

__all__ = ["command_stamp_label", "parse_command_stamp", "parse_stamp_label", "stamp_ns"]

_STAMP_PREFIX = "answers "


def stamp_ns(stamp) -> int:
    """A ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def command_stamp_label(ns: int) -> str:
    """The label of a command's layout dimension: the stamp (ns) of the state it answers."""
    sec, nsec = divmod(ns, 1_000_000_000)
    return f"{_STAMP_PREFIX}{sec}.{nsec:09d}"


def parse_command_stamp(layout) -> int | None:
    """The answered state's stamp (ns) from a command's ``layout``, or None (no, or a foreign, label)."""
    dims = layout.dim
    return parse_stamp_label(dims[0].label) if dims else None


def parse_stamp_label(label: str) -> int | None:
    """The stamp (ns) of a command's first layout dimension label, or None (not ours)."""
    if not label.startswith(_STAMP_PREFIX):
        return None
    sec, _, nsec = label[len(_STAMP_PREFIX):].partition(".")
    if not (0 < len(sec) <= 10 and len(nsec) == 9):
        return None                      # beyond builtin_interfaces/Time (int32 s, ns < 1e9): not ours
    try:
        return int(sec) * 1_000_000_000 + int(nsec)
    except ValueError:
        return None

#!/usr/bin/env python3
"""Point the ROS wheels' exported CMake targets at this interpreter (trap 2).

The ROS 2 message wheels on PyPI were built with the manylinux interpreter in
/opt/python/cp311-cp311, and their exported CMake targets (e.g.
``std_msgs::std_msgs__rosidl_generator_py``) name that interpreter's include dir and
numpy include dir. Those do not exist here, so CMake stops with "Imported target ...
includes non-existent path". This rewrites both paths in ``<venv>/share/**/*.cmake`` to
the running interpreter's include dir and ``numpy.get_include()``.

Run it with the venv's python (``make fix`` does). Idempotent: a second run finds
nothing to rewrite. Exit status 1 if a target path does not exist (the fix would not
help then).
"""

from __future__ import annotations

import sys
import sysconfig
from pathlib import Path

import numpy

BUILDER = "/opt/python/cp311-cp311"
OLD_PY_INCLUDE = f"{BUILDER}/include/python3.11"
OLD_NP_INCLUDE = f"{BUILDER}/lib/python3.11/site-packages/numpy/_core/include"


def main() -> int:
    prefix = Path(sys.prefix)
    if prefix == Path(sys.base_prefix):
        print("fix_ros_wheels: not running inside a venv; refusing to edit", prefix,
              file=sys.stderr)
        return 2
    py_include = sysconfig.get_paths()["include"]
    np_include = numpy.get_include()
    for path in (py_include, np_include):
        if not Path(path).is_dir():
            print(f"fix_ros_wheels: {path} does not exist", file=sys.stderr)
            return 1

    # Longest first, so no replacement can eat part of another.
    replacements = sorted(
        [(OLD_NP_INCLUDE, np_include), (OLD_PY_INCLUDE, py_include)],
        key=lambda pair: -len(pair[0]),
    )
    changed = 0
    for cmake_file in sorted((prefix / "share").rglob("*.cmake")):
        if not cmake_file.is_file():
            continue
        text = cmake_file.read_text(encoding="utf-8", errors="surrogateescape")
        if BUILDER not in text:
            continue
        new = text
        for old, repl in replacements:
            new = new.replace(old, repl)
        if new != text:
            cmake_file.write_text(new, encoding="utf-8", errors="surrogateescape")
            changed += 1

    left = []
    for cmake_file in sorted((prefix / "share").rglob("*.cmake")):
        if cmake_file.is_file():
            text = cmake_file.read_text(encoding="utf-8", errors="surrogateescape")
            if OLD_PY_INCLUDE in text or OLD_NP_INCLUDE in text:
                left.append(str(cmake_file.relative_to(prefix)))
    if left:
        print("fix_ros_wheels: paths left in", ", ".join(left), file=sys.stderr)
        return 1
    print(f"fix_ros_wheels: rewrote {changed} file(s) under {prefix}/share "
          f"(python include: {py_include}; numpy include: {np_include})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

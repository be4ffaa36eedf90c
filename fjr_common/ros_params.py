"""A :class:`fjr_common.params.Schema` on a ROS 2 node, and the start/stop every node shares.

:func:`declare_schema_parameters` declares a schema's parameters with their descriptors
(description and unit, read-only or live, scalar ranges), checks the overrides by the
schema (so a node accepts exactly what the offline tools accept, and an unknown name gets
"did you mean") and returns the validated values. :func:`run_node` starts a node, applies
its real-time scheduling, freezes the collector and runs its loop; a bad start is one line
``fjr <node>: ...`` on stderr and exit 2 (:func:`exit_bad_start`). ROS-only.
"""

from __future__ import annotations

import array
import difflib
import math
import os
import sys
import time

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from .params import Param, ParameterError, Schema

__all__ = ["parameter_descriptor", "plain", "declare_schema_parameters", "check_yaml_syntax", "first_line",
           "EXIT_BAD_PARAMETERS"]

EXIT_BAD_PARAMETERS = 2

_ROS_TYPES = {
    "double": ParameterType.PARAMETER_DOUBLE,
    "int": ParameterType.PARAMETER_INTEGER,
    "bool": ParameterType.PARAMETER_BOOL,
    "string": ParameterType.PARAMETER_STRING,
    "double[]": ParameterType.PARAMETER_DOUBLE_ARRAY,
    "int[]": ParameterType.PARAMETER_INTEGER_ARRAY,
    "string[]": ParameterType.PARAMETER_STRING_ARRAY,
}
_INT64 = (-(2 ** 63), 2 ** 63 - 1)


def parameter_descriptor(p: Param) -> ParameterDescriptor:
    """ROS descriptor of a schema parameter: type, description, read_only, scalar bounds."""
    desc = p.description + (f" [{p.unit}]" if p.unit else "")
    d = ParameterDescriptor(name=p.name, type=_ROS_TYPES[p.type], description=desc,
                            additional_constraints=p.doc_range(), read_only=p.read_only)
    if not p.is_array and (p.min is not None or p.max is not None):
        if p.type == "double":
            d.floating_point_range = [FloatingPointRange(
                from_value=-math.inf if p.min is None else float(p.min),
                to_value=math.inf if p.max is None else float(p.max), step=0.0)]
        elif p.type == "int":
            d.integer_range = [IntegerRange(
                from_value=_INT64[0] if p.min is None else int(p.min),
                to_value=_INT64[1] if p.max is None else int(p.max), step=1)]
    return d


def plain(value):
    """Parameter value as the schema checks it (arrays as lists)."""
    return list(value) if isinstance(value, (array.array, np.ndarray, tuple)) else value


def declare_schema_parameters(node, schema: Schema) -> dict:
    """Declare every parameter of ``schema`` on ``node``; return the validated values.

    Raises ParameterError (naming the parameter) for an unknown name in the node's
    parameter overrides, a bad value, or a failed cross-parameter check.
    """
    where = schema.node
    given = {name: plain(p.value) for name, p in node._parameter_overrides.items()
             if not node.has_parameter(name)}  # rclpy's own: use_sim_time, ...
    for name in given:
        if name not in schema.by_name:
            close = difflib.get_close_matches(name, schema.by_name, n=1)
            raise ParameterError(f"{where}: unknown parameter '{name}'"
                                 + (f" (did you mean '{close[0]}'?)" if close else ""))
    for p in schema.params:
        value = p.check(given[p.name], where) if p.name in given else p.default
        node.declare_parameter(p.name, value, parameter_descriptor(p), ignore_override=True)
    return schema.validate({p.name: plain(node.get_parameter(p.name).value) for p in schema.params})


def exit_bad_start(node: str, e: Exception):
    """Print one line ``fjr <node>: <problem>`` on stderr and end the process with
    EXIT_BAD_PARAMETERS at once.

    ``os._exit``, not a return to ``sys.exit``: releasing a half-built rclpy node (the
    exception's traceback holds it) or tearing the interpreter down can deadlock with
    the middleware's threads — seen: a recorder hung for over 60 s after printing its
    error line (faulthandler: in the ``except`` block releasing the exception). At a
    failed start nothing ran, so nothing is lost by skipping the teardown.
    """
    msg = first_line(e)
    if not msg.startswith(node + ": "):
        msg = f"{node}: {msg}"
    print(f"fjr {msg}", file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(EXIT_BAD_PARAMETERS)


def run_node(name: str, argv: list[str], make_node) -> int:
    """Start a node and run its loop (``node.spin()``) until ``done`` completes or a signal stops it.

    The start/stop handling shared by the plant and the controller (the recorder installs
    its own signal handlers to drain its queues):

    * a malformed parameter file or command line, a ``ParameterError`` from the node's
      constructor, or one it reports later as ``node.failure`` (set before completing
      ``done``) → one line naming the problem and exit 2 (``exit_bad_start``);
    * after start-up: the node's ``realtime_priority``/``cpu`` applied to every thread
      (fjr_common.rt_loop.apply_realtime; a failure is a bad start naming the parameter),
      then ``gc.freeze()``;
    * SIGINT/SIGTERM → exit 0 with the node's ``summary()`` logged (and ``stats_path``
      written). rclpy's handler shuts the context down: the loop then raises
      KeyboardInterrupt or ExternalShutdownException, returns with the context invalid,
      or — when the shutdown lands inside a wait — raises RCLError ("the given context is
      not valid"), all of which are a clean stop;
    * ``done`` completed by the node (e.g. the plant's ``duration_s``) → exit 0.
    """
    from rclpy.executors import ExternalShutdownException
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    from .rt_loop import apply_realtime, freeze_gc, leave_realtime
    from .threads import blas_threads, limit_numeric_threads

    limit_numeric_threads()      # a second line of defence: the executables do it before numpy loads
    try:
        check_yaml_syntax(argv, name)
        rclpy.init(args=argv)  # installs rclpy's SIGINT and SIGTERM handlers
    except ParameterError as e:
        return exit_bad_start(name, e)
    except _rclpy.RCLError as e:
        return exit_bad_start(name, ParameterError(f"cannot parse the command line: {e}"))
    node = None
    stopped = None
    try:
        node = make_node()
        v = node.values
        try:
            how = apply_realtime(v["realtime_priority"], [v["cpu"]] if v["cpu"] >= 0 else [])
        except OSError as e:
            which = "realtime_priority" if v["realtime_priority"] else "cpu"
            raise ParameterError(f"{name}: parameter '{which}': cannot set it ({e.strerror or e}); "
                                 "real-time scheduling needs root or CAP_SYS_NICE") from None
        freeze_gc()
        node.get_logger().info(f"loop '{v['loop']}', {how}, gc frozen after start-up, "
                               f"{blas_threads() or 'no'} BLAS thread(s)")
        node.spin()
        failure = getattr(node, "failure", None)
        if failure is not None:
            return exit_bad_start(name, failure)
        if not node.done.done():
            stopped = "signal"
    except ParameterError as e:
        return exit_bad_start(name, e)
    except (KeyboardInterrupt, ExternalShutdownException) as e:
        stopped = type(e).__name__
    except Exception as e:
        if rclpy.ok():
            raise
        stopped = f"{type(e).__name__} after shutdown"
    finally:
        leave_realtime()
        summary = node.summary() if node is not None else None
        if node is not None:
            try:
                node.write_stats()
            except OSError as e:
                print(f"fjr {name}: cannot write stats_path: {e}", file=sys.stderr)
            node.loop.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    if stopped is not None and summary is not None:
        # The context is gone, and with it /rosout: rclpy's logger would print "Failed to publish log
        # message to rosout" beside the line. The same line, in the console format, to stderr.
        print(f"[INFO] [{time.time():.9f}] [{name}]: shut down ({stopped}): {summary}", file=sys.stderr, flush=True)
    return 0


def first_line(text) -> str:
    return " ".join(str(text).split())


def check_yaml_syntax(argv: list[str], where: str) -> None:
    """Report a YAML syntax error in a --params-file before rcl does (with its position)."""
    import yaml  # pyyaml: already a dependency of fjr_common.params

    for flag, path in zip(argv, argv[1:]):
        if flag != "--params-file":
            continue
        try:
            with open(path, encoding="utf-8") as fh:
                doc = yaml.safe_load(fh)
        except OSError as e:
            raise ParameterError(f"{where}: cannot read parameter file '{path}': {e.strerror}") from None
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            pos = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
            problem = getattr(e, "problem", None) or first_line(e)
            raise ParameterError(f"{where}: malformed YAML in parameter file '{path}': {problem}{pos}") from None
        warn_wildcard_order(path, doc)


def warn_wildcard_order(path, doc) -> None:
    """Warn when a parameter file's ``/**`` section comes before a node section: rcl keeps the
    command line's ``-p`` overrides under ``/**`` too and applies sections in file order, so such
    a node section silently wins over ``-p`` (the robot description's ``/**`` goes last).
    ``doc`` is the file as parsed (not a mapping: nothing to say; rcl reports it)."""
    if not isinstance(doc, dict):
        return
    keys = [str(k) for k in doc]
    wild = [i for i, k in enumerate(keys) if k.strip("/") == "**"]
    if wild and any(k.strip("/") != "**" for k in keys[wild[0] + 1:]):
        print(f"fjr: warning: parameter file '{path}': its '/**' section comes before "
              f"'{keys[wild[0] + 1]}': rcl then lets that section override the command line's -p values "
              "for its parameters; put the '/**' section last", file=sys.stderr)

"""One parameter schema per node: type, default, bounds, description.

The YAML files (ROS ``ros__parameters`` format), the nodes' ``declare_parameter``
calls, validation and the parameter tables of docs/parameters.md all come from a
:class:`Schema`. This module is ROS-free so the offline tools read the very same
files with the very same checks.

Errors name the parameter: ``ParameterError("plant: parameter 'rate_hz': 0 is
below the minimum 1")``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import yaml

__all__ = ["Param", "Schema", "ParameterError", "load_yaml_section", "ROS_NODE_PARAMETERS", "joint_vector",
           "check_dependent_joints", "loop_parameters"]

# Parameters every rclpy node declares itself; a parameter file may set them for any node
# (``use_sim_time: true``), but they belong to no schema.
ROS_NODE_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


class ParameterError(ValueError):
    """A parameter is unknown, of the wrong type, out of range or inconsistent."""


_TYPES = {"double", "int", "bool", "string", "double[]", "int[]", "string[]"}


@dataclass(frozen=True)
class Param:
    name: str
    type: str                     # one of _TYPES
    default: Any
    description: str
    min: float | None = None      # bounds apply to every element of an array
    max: float | None = None
    choices: tuple | None = None  # allowed values (strings or ints)
    length: int | str | None = None  # fixed length, or the name of a param whose length it must match
    min_length: int | None = None
    unit: str = ""
    read_only: bool = True
    # An input θ of the controller's generated law (fjr_control/layout.py), and how it enters:
    # 'joint' (n entries, ordinary order, permuted to the paper's), 'link' (n, link order),
    # 'independent' (k = n − m), 'row' (m), 'scalar' (one number; a bool is 0/1, a string its
    # index in choices). None: not a law input.
    law: str | None = None

    def __post_init__(self):
        if self.type not in _TYPES:
            raise ValueError(f"bad type {self.type!r} for {self.name}")
        if self.law not in (None, "joint", "link", "independent", "row", "scalar"):
            raise ValueError(f"bad law space {self.law!r} for {self.name}")

    @property
    def is_array(self) -> bool:
        return self.type.endswith("[]")

    def check(self, value: Any, where: str) -> Any:
        """Return the value coerced to its type, or raise ParameterError naming it."""
        def fail(msg):
            raise ParameterError(f"{where}: parameter '{self.name}': {msg}")

        base = self.type.rstrip("[]")
        if self.is_array:
            if not isinstance(value, (list, tuple)):
                fail(f"expected a list of {base}, got {type(value).__name__} {value!r}")
            items = [self._check_scalar(v, base, fail) for v in value]
            if self.min_length is not None and len(items) < self.min_length:
                fail(f"needs at least {self.min_length} entries, got {len(items)}")
            if isinstance(self.length, int) and len(items) != self.length:
                fail(f"needs exactly {self.length} entries, got {len(items)}")
            return items
        return self._check_scalar(value, base, fail)

    def _check_scalar(self, v, base, fail):
        if base == "double":
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                fail(f"expected a number, got {type(v).__name__} {v!r}")
            v = float(v)
            if not math.isfinite(v):
                fail(f"must be finite, got {v}")
        elif base == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                fail(f"expected an integer, got {type(v).__name__} {v!r}")
        elif base == "bool":
            if not isinstance(v, bool):
                fail(f"expected true or false, got {type(v).__name__} {v!r}")
        elif base == "string":
            if not isinstance(v, str):
                fail(f"expected a string, got {type(v).__name__} {v!r}")
        if self.choices is not None and v not in self.choices:
            fail(f"{v!r} is not one of {list(self.choices)}")
        if self.min is not None and v < self.min:
            fail(f"{v} is below the minimum {self.min}")
        if self.max is not None and v > self.max:
            fail(f"{v} is above the maximum {self.max}")
        return v

    def doc_range(self) -> str:
        parts = []
        if self.choices is not None:
            parts.append(" | ".join(str(c) for c in self.choices))
        if self.min is not None or self.max is not None:
            lo = "−∞" if self.min is None else f"{self.min:g}"
            hi = "∞" if self.max is None else f"{self.max:g}"
            parts.append(f"[{lo}, {hi}]")
        if isinstance(self.length, int):
            parts.append(f"length {self.length}")
        elif isinstance(self.length, str):
            parts.append(f"length of {self.length}")
        return ", ".join(parts)


@dataclass
class Schema:
    """The parameters of one node, with cross-parameter checks."""

    node: str
    params: list[Param]
    checks: list[Callable[[dict], None]] = field(default_factory=list)

    def __post_init__(self):
        self.by_name = {p.name: p for p in self.params}
        if len(self.by_name) != len(self.params):
            raise ValueError(f"duplicate parameter names in schema {self.node}")

    def defaults(self) -> dict:
        return {p.name: p.default for p in self.params}

    def with_live(self, names) -> "Schema":
        """The same schema with ``names`` settable at run time (read_only False); every other
        parameter stays read-only. Unknown names are an error."""
        names = set(names)
        unknown = names - set(self.by_name)
        if unknown:
            raise ValueError(f"schema {self.node}: no parameters {sorted(unknown)}")
        return Schema(self.node, [replace(p, read_only=p.name not in names) for p in self.params], self.checks)

    def validate(self, given: dict, *, where: str | None = None) -> dict:
        """Defaults overlaid with ``given`` (flat dotted names), fully checked."""
        where = where or self.node
        unknown = sorted(set(given) - set(self.by_name))
        if unknown:
            raise ParameterError(f"{where}: unknown parameter '{unknown[0]}'"
                                 + (f" (and {len(unknown) - 1} more: {unknown[1:]})" if len(unknown) > 1 else "")
                                 + f"; known parameters: {sorted(self.by_name)}")
        values = {}
        for p in self.params:
            values[p.name] = p.check(given.get(p.name, p.default), where)
        for p in self.params:
            if isinstance(p.length, str):
                ref = values[p.length]
                if len(values[p.name]) != len(ref):
                    raise ParameterError(f"{where}: parameter '{p.name}': needs {len(ref)} entries "
                                         f"(one per entry of '{p.length}'), got {len(values[p.name])}")
        for check in self.checks:
            try:
                check(values)
            except ParameterError as e:
                raise ParameterError(f"{where}: {e}") from None
        return values

    def markdown_table(self, skip=frozenset()) -> str:
        """The table of docs/parameters.md (without the parameters named in ``skip``); a 'live'
        column when some parameters may be set at run time. A ``|`` inside a cell (a choice list,
        ``|τ_i|``) is escaped, so it does not end the cell."""
        params = [p for p in self.params if p.name not in skip]
        live = any(not p.read_only for p in params)
        rows = ["| parameter | type | default | range | unit |" + (" live |" if live else "") + " description |",
                "|---|---|---|---|---|" + ("---|" if live else "") + "---|"]
        for p in params:
            cells = [f"`{p.name}`", p.type, f"`{p.default!r}`", p.doc_range(), p.unit]
            cells += (["✓" if not p.read_only else ""] if live else []) + [p.description]
            rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
        return "\n".join(rows)


def joint_vector(name, default, desc, unit="", lo=None, hi=None, length="joint_names", law=None) -> Param:
    """A double[] parameter with one entry per joint (by default) and elementwise bounds."""
    return Param(name, "double[]", default, desc, min=lo, max=hi, length=length, unit=unit, law=law)


def flatten(d: dict, prefix: str = "") -> dict:
    """Nested YAML mapping → flat dotted names, as ROS 2 parameters are named."""
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, name + "."))
        else:
            out[name] = v
    return out


def load_yaml_section(path: str | Path, node: str) -> dict:
    """Flat parameters of ``node`` from a ROS 2 parameter file, without ROS.

    Accepts the keys rcl accepts for a node called ``node`` in any namespace:
    ``node``, ``/node``, ``/ns/node``, ``/**/node``, and the wildcard ``/**``
    (applied first, so a node's own section wins). rclpy's own node parameters
    (``ROS_NODE_PARAMETERS``, e.g. ``use_sim_time``) are left out.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ParameterError(f"{path}: malformed YAML: {e}") from None
    except OSError as e:
        raise ParameterError(f"{path}: cannot read parameter file: {e}") from None
    if not isinstance(doc, dict):
        raise ParameterError(f"{path}: a parameter file maps node names to 'ros__parameters'")
    merged: dict = {}
    for key in sorted(doc, key=lambda k: 0 if str(k) in ("/**", "**") else 1):
        skey = str(key).strip("/")
        if skey not in ("**",) and skey.split("/")[-1] != node:
            continue
        section = doc[key]
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ParameterError(f"{path}: section '{key}' has no 'ros__parameters'")
        params = section["ros__parameters"]
        if params is None:
            continue
        if not isinstance(params, dict):
            raise ParameterError(f"{path}: section '{key}': 'ros__parameters' must be a mapping")
        merged.update({k: v for k, v in flatten(params).items() if k not in ROS_NODE_PARAMETERS})
    return merged


def check_dependent_joints(v: dict) -> None:
    """'constraint.dependent_joints' names distinct joints, fewer than all (every schema with a partition)."""
    n = len(v["joint_names"])
    dep = v["constraint.dependent_joints"]
    if not 0 < len(dep) < n or len(set(dep)) != len(dep) or not all(0 <= i < n for i in dep):
        raise ParameterError(f"parameter 'constraint.dependent_joints': {dep} must be distinct joint "
                             f"indices in [0, {n}) and fewer than the {n} joints")


def loop_parameters() -> list[Param]:
    """The parameters of what drives a node's control loop (fjr_common/rt_loop.py), the same
    for the plant and the controller."""
    return [
        Param("loop", "string", "waitset", "What drives the loop: 'waitset' (one rcl wait set on the "
              "hot-path subscriptions, no executor in the hot path) or 'executor' (rclpy's "
              "SingleThreadedExecutor; the fallback).", choices=("waitset", "executor")),
        Param("realtime_priority", "int", 0, "SCHED_FIFO priority of every thread of the process after "
              "start-up (1–99; 0 = normal scheduling). Needs root or CAP_SYS_NICE: if it cannot be set, "
              "start-up stops naming this parameter.", min=0, max=99),
        Param("cpu", "int", -1, "Pin every thread of the process to this CPU after start-up (-1 = any).",
              min=-1, max=1023),
        Param("stats_path", "string", "", "If set: a JSON file with the loop's counts and timing, "
              "written at exit."),
        Param("observe_every_n", "int", 0, "Observability off the hot path: the node's own state topic "
              "(the plant's constraint_state, the controller's ~/state) carries every N-th period, and every "
              "period with news (the plant: a refused or timed-out command, the safe torque on or off, the "
              "last state; the controller: a refused, stale or stopped state); the hot path (joint "
              "states, wrench, command) is never thinned. 0 = auto: every period in lockstep (the plant's "
              "timing_mode; the controller's use_sim_time), every 10th in realtime, where each publish costs "
              "≈ 0.1 ms of a 1 ms period.", min=0, max=1_000_000),
        Param("managed", "bool", False, "Lifecycle: false = configure and activate at start-up; true = wait "
              "in 'unconfigured' for a lifecycle manager (configure, activate, deactivate, cleanup, shutdown)."),
    ]

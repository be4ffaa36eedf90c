"""Rerun logging of a closed-loop run: one code path for the live recorder and offline runs.

ROS-free. :class:`RunLogger` takes plain numbers and arrays (never ROS messages); the
recorder node converts messages and calls it, :func:`log_run` calls it on a whole
:class:`fjr_control.rundata.RunData`, so both write the same entity paths (they mirror the
topics and joint names; docs/interfaces.md lists them), timelines (``sim_time`` from the
stamps, ``command_index``) and blueprint (the paper's Figs. 2–5, the error signals, the 2D
arm drawn from the plant model's own kinematics and any constraint surface). Rows are
buffered per topic and sent as one Arrow record batch per entity at each :meth:`flush`
(``rr.log`` per value was too slow at 1 kHz; bench/README.md has the figures).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from fjr_plant.constraint import Surface, make_constraint
from fjr_plant.description import ROBOT_DESCRIPTION
from fjr_plant.geometry import ArmGeometry

__all__ = ["Geometry", "RunLogger", "log_run", "make_blueprint", "TIMELINE", "COMMAND_TIMELINE",
           "LIVE_ONLY", "CONTROLLER_ARRAY_FIELDS", "CONTROLLER_SCALAR_FIELDS", "stamp_ns"]

TIMELINE = "sim_time"
COMMAND_TIMELINE = "command_index"

# ControllerState arrays → how their entries are named: "independent" joint names,
# "joints" (all, ordinary order), "rotors", or "index" (0, 1, ...).
CONTROLLER_ARRAY_FIELDS = {
    "q2d": "independent", "q2d_dot": "independent", "e_p": "independent", "e_p_dot": "independent",
    "lambda_d": "index", "lambda_measured": "index", "lambda_tilde": "index", "e_lambda": "index",
    "s": "index", "z1_tilde": "joints", "z2_tilde": "joints", "tau_raw": "rotors", "tau": "rotors",
    "phi_hat": "joints",          # the adapted link masses (docs/adaptation.md), by the joint that carries the link
}
CONTROLLER_SCALAR_FIELDS = ("rho", "v3", "compute_time_s", "status", "refused_states", "stale_events",
                            "deadline_misses")
CONSTRAINT_COUNTERS = ("refused_commands", "command_timeouts", "safe_torque_active")

# Entities the live recorder writes and RunData has no column for.
LIVE_ONLY = tuple([f"/constraint_state/{c}" for c in CONSTRAINT_COUNTERS]
                  + [f"/controller/state/{c}" for c in ("status", "refused_states", "stale_events",
                                                         "deadline_misses")])

_BLUE, _RED, _GREEN, _GREY, _ORANGE = (31, 119, 180), (214, 39, 40), (44, 160, 44), (120, 120, 120), (255, 127, 14)
_PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75), (227, 119, 194)]


def stamp_ns(sec: int, nanosec: int) -> int:
    """A builtin_interfaces/Time as integer nanoseconds (exact)."""
    return int(sec) * 1_000_000_000 + int(nanosec)


# --------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class Geometry:
    """What the arm drawing and the entity names need to know about the robot.

    ``dependent_joints``: ordinary indices of the dependent joints q1 (the paper's demo:
    the elbow, ``(1,)``); the others are the independent q2, in ordinary order.

    The constraint: ``constraint_kind`` (``'line'`` or ``'circle'``, fjr_plant.constraint)
    and its parameter vector ``constraint_params`` in the order of the kind's
    ``param_names``: line ``(θ, d)`` of n·x = d, n = (cos θ, sin θ); circle
    ``(c_x, c_y, r, s)`` of |x − c| = r, s = +1 inside, −1 outside. For the line,
    ``normal_angle`` θ and ``offset`` d may be given instead; when ``constraint_params``
    is given, they are set from it. Sign conventions: constraint.py (σ ≥ 0 on the robot's
    side, the normal points into the surface).

    Kinematics, σ, A and the normal are evaluated from the model's own expressions
    (fjr_plant.geometry.ArmGeometry, fjr_plant.constraint.Surface), built on first use.
    """

    joint_names: tuple[str, ...] = ("shoulder", "elbow")
    rotor_names: tuple[str, ...] = ("shoulder_rotor", "elbow_rotor")
    link_lengths: tuple[float, ...] = (1.0, 1.0)
    normal_angle: float = 0.0
    offset: float = 1.0
    dependent_joints: tuple[int, ...] = (1,)
    constraint_kind: str = "line"
    constraint_params: tuple[float, ...] | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        n = len(self.joint_names)
        for name in ("joint_names", "rotor_names", "link_lengths", "dependent_joints"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if len(self.rotor_names) != n or len(self.link_lengths) != n:
            raise ValueError(f"geometry: {n} joints need {n} rotor names and {n} link lengths, got "
                             f"{len(self.rotor_names)} and {len(self.link_lengths)}")
        if not all(0 <= i < n for i in self.dependent_joints) or not 0 < len(self.dependent_joints) < n:
            raise ValueError(f"geometry: dependent joints {list(self.dependent_joints)} must be fewer "
                             f"than {n} indices in [0, {n})")
        kind = str(self.constraint_kind)
        constraint = make_constraint(kind)
        if self.constraint_params is None:
            if kind != "line":
                raise ValueError(f"geometry: a '{kind}' constraint needs constraint_params "
                                 f"{constraint.param_names}")
            params = (float(self.normal_angle), float(self.offset))
        else:
            params = tuple(float(v) for v in self.constraint_params)
            if len(params) != constraint.n_params:
                raise ValueError(f"geometry: a '{kind}' constraint has {constraint.n_params} parameters "
                                 f"{constraint.param_names}, got {len(params)}")
            if kind == "line":
                object.__setattr__(self, "normal_angle", params[0])
                object.__setattr__(self, "offset", params[1])
        object.__setattr__(self, "constraint_kind", kind)
        object.__setattr__(self, "constraint_params", params)
        self._cache["constraint"] = constraint

    @property
    def n(self) -> int:
        return len(self.joint_names)

    @property
    def m(self) -> int:
        return len(self.dependent_joints)

    @property
    def independent_joints(self) -> list[int]:
        return [i for i in range(self.n) if i not in self.dependent_joints]

    @property
    def independent_names(self) -> list[str]:
        return [self.joint_names[i] for i in self.independent_joints]

    @property
    def constraint(self):
        """The constraint shape (fjr_plant.constraint)."""
        return self._cache["constraint"]

    @property
    def _arm(self) -> ArmGeometry:
        arm = self._cache.get("arm")
        if arm is None:
            arm = self._cache["arm"] = ArmGeometry.from_lengths(self.constraint, self.link_lengths,
                                                                self.constraint_params)
        return arm

    @property
    def _surface(self) -> Surface:
        s = self._cache.get("surface")
        if s is None:
            s = self._cache["surface"] = Surface(self.constraint)
        return s

    @property
    def normal(self) -> np.ndarray:
        """Unit normal n = (cos θ, sin θ) of the line n·x = d, pointing into the surface.
        Only a line has one normal; for other shapes use :meth:`normal_at`."""
        if self.constraint_kind != "line":
            raise ValueError(f"geometry: a '{self.constraint_kind}' surface has no single normal; "
                             "use normal_at(x)")
        return np.array([math.cos(self.normal_angle), math.sin(self.normal_angle)])

    def normal_at(self, x) -> np.ndarray:
        """Unit normal at the surface point x, pointing from the robot's side into the
        surface (−∂σ/∂x normalised; the line: n = (cos θ, sin θ) everywhere)."""
        if self.constraint_kind == "line":
            return self.normal
        return self._surface.normal(np.asarray(x, float)[:2], self.constraint_params)

    @property
    def surface_label(self) -> str:
        """The surface's equation, as a label for the drawing."""
        return {"line": "n·x = d", "circle": "|x − c| = r"}.get(self.constraint_kind, "σ(x) = 0")

    @property
    def reach(self) -> float:
        return float(sum(self.link_lengths))

    @classmethod
    def from_description(cls, values: Mapping) -> "Geometry":
        """From the robot description's values (fjr_plant/description.py: a node's validated
        parameters, or a run's meta, which carries them under the same names). Missing
        names take the description's defaults, except the parameters of a constraint kind
        other than the default line, which must be given."""
        defaults = {p.name: p.default for p in ROBOT_DESCRIPTION}
        get = lambda name: values.get(name, defaults[name])
        kind = str(get("constraint.kind"))
        constraint = make_constraint(kind)
        names = constraint.value_names()
        if kind != defaults["constraint.kind"]:
            missing = [nm for nm in names if nm not in values]
            if missing:
                raise ValueError(f"geometry: no {missing[0]!r} for the '{kind}' constraint")
        c = constraint.params_from_values({nm: get(nm) for nm in names})
        return cls(joint_names=tuple(get("joint_names")), rotor_names=tuple(get("rotor_joint_names")),
                   link_lengths=tuple(float(a) for a in get("link_lengths")),
                   dependent_joints=tuple(int(i) for i in get("constraint.dependent_joints")),
                   constraint_kind=kind, constraint_params=tuple(c))

    def points(self, q) -> np.ndarray:
        """Base and link tips, (n+1, 2): forward kinematics, angles cumulative."""
        return self._arm.points(np.asarray(q, float)[: self.n])

    def sigma(self, q):
        """σ(q) (≥ 0 on the robot's side): a float for one constraint row, else an array
        (line: d − n·x_ee)."""
        sig = self._arm.sigma(np.asarray(q, float)[: self.n])
        return float(sig[0]) if sig.size == 1 else sig

    def surface_points(self) -> np.ndarray:
        """Points of the surface for drawing, in order: the line's two points
        ``2·reach + |d|`` either side of the foot d n, far enough apart to cross the whole
        view; the circle's closed rim; another shape traced from σ in the square of
        half-width ``2·reach + |σ(base)|`` about the base (Surface.surface_points)."""
        c = self.constraint_params
        half = 2.0 * self.reach + abs(float(self._surface.sigma((0.0, 0.0), c)[0]))
        return self._surface.surface_points(c, half_length=half, center=(0.0, 0.0))

    def reference_configuration(self, q2d, q_guess, *, tol: float = 1e-10, iters: int = 30):
        """Joint angles with the independent joints at ``q2d`` and the end effector on the
        surface (Newton on the dependent joints from ``q_guess``, ArmGeometry), or None
        (no solution found, or not one dependent joint per constraint row)."""
        if self.m != self.constraint.m:
            return None
        return self._arm.reference_configuration(q2d, q_guess, self.dependent_joints, tol=tol, iters=iters)


# --------------------------------------------------------------------------- paths
def _names(kind: str, geo: Geometry, length: int) -> list[str]:
    """Index names for a ControllerState array; indices if the length does not fit."""
    names = {"independent": geo.independent_names, "joints": list(geo.joint_names),
             "rotors": list(geo.rotor_names)}.get(kind)
    if names is None or len(names) != length:
        return [str(i) for i in range(length)]
    return names


def joint_state_paths(field_name: str, names: Sequence[str]) -> list[str]:
    return [f"joint_states/{field_name}/{nm}" for nm in names]


# --------------------------------------------------------------------------- buffers
_SCALARS = rr.Scalars.descriptor_scalars()
_TIME_FIELD = pa.field(TIMELINE, pa.duration("ns"))
_SEQ_FIELD = pa.field(COMMAND_TIMELINE, pa.int64())


def _scalar_field(i: int, path: str) -> pa.Field:
    """An Arrow column that Chunk.from_record_batch reads as rr.Scalars of entity ``path``."""
    return pa.field(f"c{i}", pa.list_(pa.float64()), metadata={
        "rerun:kind": "data", "rerun:entity_path": "/" + path.lstrip("/"),
        "rerun:archetype": _SCALARS.archetype, "rerun:component": _SCALARS.component,
        "rerun:component_type": _SCALARS.component_type})


class _Columns:
    """Rows of one group of scalar entities that share their time stamps (one topic).

    Sent as one Arrow record batch (``send_record_batch``: one chunk per entity), which
    costs ≈ 60 µs per entity against ≈ 150–190 µs for ``send_columns`` per entity.
    """

    __slots__ = ("paths", "t", "seq", "rows", "_schemas", "_data_fields")

    def __init__(self, paths: list[str]):
        self.paths = paths
        self.t: list = []      # ns, or None for rows without sim_time
        self.seq: list = []    # command_index, for command groups
        self.rows: list = []
        self._data_fields = [_scalar_field(i, p) for i, p in enumerate(paths)]
        self._schemas: dict = {}

    def send(self, rec: rr.RecordingStream) -> int:
        n = len(self.rows)
        if not n:
            return 0
        self.send_block(rec, self.t if self.t[0] is not None else None, self.rows, self.seq or None)
        self.t, self.seq, self.rows = [], [], []
        return n

    def send_block(self, rec: rr.RecordingStream, t_ns, rows, seq=None) -> None:
        """Send rows (n × len(paths)) at once: ``t_ns`` their sim_time (None: none), ``seq``
        their command_index (None: none). The buffered rows are left alone."""
        values = np.asarray(rows, dtype=np.float64).reshape(-1, len(self.paths))
        n = len(values)
        if not n:
            return
        has_t, has_seq = t_ns is not None, seq is not None
        schema = self._schemas.get((has_t, has_seq))
        if schema is None:
            schema = self._schemas[(has_t, has_seq)] = pa.schema(
                ([_TIME_FIELD] if has_t else []) + ([_SEQ_FIELD] if has_seq else []) + self._data_fields)
        cols, index = [], []
        if has_t:
            cols.append(pa.array(np.asarray(t_ns, dtype=np.int64), type=pa.duration("ns")))
            index.append(TIMELINE)
        if has_seq:
            cols.append(pa.array(np.asarray(seq, dtype=np.int64), type=pa.int64()))
            index.append(COMMAND_TIMELINE)
        offsets = pa.array(np.arange(n + 1, dtype=np.int32))
        cols += [pa.ListArray.from_arrays(offsets, pa.array(values[:, j])) for j in range(len(self.paths))]
        rec.send_record_batch(pa.RecordBatch.from_arrays(cols, schema=schema), index=index)


@dataclass
class _ArmBuffer:
    t: list = field(default_factory=list)
    links: list = field(default_factory=list)
    joints: list = field(default_factory=list)
    rotors: list = field(default_factory=list)
    force_t: list = field(default_factory=list)
    force_origin: list = field(default_factory=list)
    force_vec: list = field(default_factory=list)
    ref_t: list = field(default_factory=list)
    ref_point: list = field(default_factory=list)
    ref_force: list = field(default_factory=list)


# --------------------------------------------------------------------------- logger
class RunLogger:
    """Logs one run to a ``rr.RecordingStream`` (see the module docstring for the layout).

    Times ``t_ns`` are integer nanoseconds of sim time (a message's header stamp). Rows
    are buffered until :meth:`flush` (or until a group holds ``max_rows`` rows).
    """

    def __init__(self, recording: rr.RecordingStream, geometry: Geometry, *,
                 force_arrow_scale: float = 0.05, deflection_scale: float = 1.0, max_rows: int = 5000):
        self.rec = recording
        self.geo = geometry
        self.force_arrow_scale = float(force_arrow_scale)
        self.deflection_scale = float(deflection_scale)
        self.max_rows = int(max_rows)
        self._groups: dict = {}
        self._styled: set[str] = set()
        self._arm = _ArmBuffer()
        self._last_state_t: int | None = None
        # for q2d_dot = e_p_dot + q̇2(state_stamp): recent independent velocities by stamp
        self._q2dot_by_stamp: OrderedDict[int, list] = OrderedDict()
        self._ind_idx_by_names: dict = {}
        self._names_cache: dict = {}
        self.values_logged = 0
        self._last_group: _Columns | None = None
        self._log_static()

    # -- statics ------------------------------------------------------------------------
    def _log_static(self) -> None:
        rec = self.rec
        # 2D views draw y down (rerun-io/rerun#1387): mirror y once so the arm is drawn y-up.
        rec.log("arm", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        rec.log("arm/surface", rr.LineStrips2D([self.geo.surface_points()], colors=[_GREY], radii=0.01,
                                               labels=[self.geo.surface_label]), static=True)

    def _group(self, key, series: list[tuple[str, str, tuple]]) -> _Columns:
        """A new group of (path, label, color) series, their SeriesLines logged once."""
        g = self._groups[key] = _Columns([p for p, _, _ in series])
        for path, label, color in series:
            if path not in self._styled:
                self._styled.add(path)
                self.rec.log(path, rr.SeriesLines(names=label, colors=[color]), static=True)
        return g

    def _add(self, g: _Columns, t_ns, values, seq=None) -> None:
        g.t.append(t_ns)
        if seq is not None:
            g.seq.append(seq)
        g.rows.append(values)
        self.values_logged += len(values)
        self._last_group = g
        if len(g.rows) >= self.max_rows:
            g.send(self.rec)

    def block(self, log_first, t_ns, rows, seq=None) -> None:
        """Log a whole block of one topic's rows at once (offline: a recorded run).

        ``log_first()`` logs the block's first row through the per-row method (joint_state,
        constraint, ...), which fixes the group — entity paths, names, styles — exactly as live;
        then every row of ``rows`` (n × the values that method lays out per row, in its order)
        is sent in one batch in its place. ``t_ns``: the rows' sim_time (ns); ``seq``: their
        command_index (commands)."""
        rows = np.asarray(rows, dtype=np.float64)
        if not len(rows):
            return
        self._last_group = None
        log_first()
        g = self._last_group
        if g is None or not g.rows:               # sent already (max_rows reached): not a block
            raise ValueError("block: the first row was not buffered (max_rows too small for a block)")
        first = g.rows.pop()
        g.t.pop()
        if g.seq:
            g.seq.pop()
        if rows.reshape(len(rows), -1).shape[1] != len(first):
            raise ValueError(f"block: rows of {rows.reshape(len(rows), -1).shape[1]} values, the layout has "
                             f"{len(first)}")
        self.values_logged += rows.size - len(first)
        g.send_block(self.rec, t_ns, rows, seq)

    def _index_names(self, kind: str, length: int) -> list[str]:
        key = (kind, length)
        names = self._names_cache.get(key)
        if names is None:
            names = self._names_cache[key] = _names(kind, self.geo, length)
        return names

    # -- topics ---------------------------------------------------------------------------
    def joint_state(self, t_ns: int, positions, velocities, efforts, names: Sequence[str]) -> None:
        """sensor_msgs/JointState: each non-empty field of len(names) → one row per joint."""
        names = tuple(names)
        nn = len(names)
        fields = tuple(f for f, v in (("position", positions), ("velocity", velocities), ("effort", efforts))
                       if v is not None and len(v))
        key = ("js", names, fields)
        g = self._groups.get(key)
        if g is None:
            for f, v in (("position", positions), ("velocity", velocities), ("effort", efforts)):
                if f in fields and len(v) != nn:
                    raise ValueError(f"joint_states: {f} has {len(v)} entries for {nn} names")
            g = self._group(key, [(p, nm, _PALETTE[i % len(_PALETTE)]) for f in fields
                                  for i, (p, nm) in enumerate(zip(joint_state_paths(f, names), names))])
        row = []
        for f, v in (("position", positions), ("velocity", velocities), ("effort", efforts)):
            if f in fields:
                if len(v) != nn:
                    raise ValueError(f"joint_states: {f} has {len(v)} entries for {nn} names")
                row.extend(v)
        self._add(g, t_ns, row)
        self._last_state_t = t_ns
        if "velocity" in fields:
            idx = self._ind_idx_by_names.get(names)
            if idx is None:
                ind = self.geo.independent_names
                idx = self._ind_idx_by_names[names] = (
                    [names.index(j) for j in ind] if all(j in names for j in ind) else [])
            if idx:
                self._q2dot_by_stamp[t_ns] = [velocities[i] for i in idx]
                if len(self._q2dot_by_stamp) > 4000:
                    self._q2dot_by_stamp.popitem(last=False)

    def wrench(self, t_ns: int, force_xy) -> None:
        """geometry_msgs/WrenchStamped: the surface's force on the end effector (x, y)."""
        g = self._groups.get("wrench") or self._group(
            "wrench", [("contact_wrench/force/x", "F_x", _BLUE), ("contact_wrench/force/y", "F_y", _ORANGE)])
        self._add(g, t_ns, [float(force_xy[0]), float(force_xy[1])])

    def constraint(self, t_ns: int, multipliers, residual, velocity_residual, applied_torque=None,
                   counters: Mapping[str, float] | None = None) -> None:
        """fjr/ConstraintState. ``counters``: refused_commands, command_timeouts,
        safe_torque_active (live only)."""
        arrays = (("multipliers", multipliers), ("residual", residual), ("velocity_residual", velocity_residual),
                  ("applied_torque", applied_torque))
        shape = tuple((f, len(v)) for f, v in arrays if v is not None and len(v))
        key = ("cs", shape, bool(counters))
        g = self._groups.get(key)
        if g is None:
            sym = {"multipliers": "λ", "residual": "σ", "velocity_residual": "σ̇", "applied_torque": "τ applied"}
            series = []
            for f, n in shape:
                names = self._index_names("rotors", n) if f == "applied_torque" else [str(i) for i in range(n)]
                series += [(f"constraint_state/{f}/{nm}", f"{sym[f]} {nm}", _PALETTE[i % len(_PALETTE)])
                           for i, nm in enumerate(names)]
            if counters:
                series += [(f"constraint_state/{c}", c, _GREY) for c in CONSTRAINT_COUNTERS]
            g = self._group(key, series)
        row = []
        for _f, v in arrays:
            if v is not None and len(v):
                row.extend(v)
        if counters:
            row.extend(float(counters[c]) for c in CONSTRAINT_COUNTERS)
        self._add(g, t_ns, row)

    def command(self, t_ns: int | None, index: int, tau) -> None:
        """std_msgs/Float64MultiArray on effort_controller/commands (no stamp): ``t_ns`` is
        the latest joint state's stamp (None: none yet), ``index`` the arrival count."""
        key = ("cmd", t_ns is None, len(tau))
        g = self._groups.get(key)
        if g is None:
            names = self._index_names("rotors", len(tau))
            g = self._group(key, [(f"effort_controller/commands/{r}", f"τ {r}", _PALETTE[i % len(_PALETTE)])
                                  for i, r in enumerate(names)])
        self._add(g, t_ns, list(tau), seq=int(index))

    @property
    def last_state_t_ns(self) -> int | None:
        """Stamp of the latest joint state logged (the time line of the next command)."""
        return self._last_state_t

    def controller_state(self, t_ns: int, fields: Mapping, state_stamp_ns: int | None = None) -> None:
        """fjr/ControllerState as a dict of field name → array or number (missing and empty
        fields are skipped). Without a ``q2d_dot`` entry, q2d_dot = e_p_dot + q̇2 of the
        joint state with stamp ``state_stamp_ns``, if it was logged."""
        if "q2d_dot" not in fields and state_stamp_ns is not None and "e_p_dot" in fields:
            q2dot = self._q2dot_by_stamp.get(int(state_stamp_ns))
            e_p_dot = fields["e_p_dot"]
            if q2dot is not None and len(q2dot) == len(e_p_dot):
                fields = {**fields, "q2d_dot": [a + b for a, b in zip(e_p_dot, q2dot)]}
        shape, row = [], []
        for f in CONTROLLER_ARRAY_FIELDS:
            v = fields.get(f)
            if v is not None and len(v):
                shape.append((f, len(v)))
                row.extend(v)
        for f in CONTROLLER_SCALAR_FIELDS:
            v = fields.get(f)
            if v is not None:
                shape.append((f, 0))
                row.append(float(v))
        key = ("ctl", tuple(shape))
        g = self._groups.get(key)
        if g is None:
            series = []
            for f, n in shape:
                if n == 0:
                    series.append((f"controller/state/{f}", f, _GREY))
                    continue
                names = self._index_names(CONTROLLER_ARRAY_FIELDS[f], n)
                ref = f in ("q2d", "q2d_dot", "lambda_d")
                series += [(f"controller/state/{f}/{nm}", f"{f} {nm}", _RED if ref else _PALETTE[i % len(_PALETTE)])
                           for i, nm in enumerate(names)]
            g = self._group(key, series)
        self._add(g, t_ns, row)

    # -- the 2D arm ------------------------------------------------------------------------
    def arm(self, t_ns: int, q, qm, force_xy=None, q2d=None, lambda_d=None) -> None:
        """One frame of the 2D arm (buffered like the series). ``q``, ``qm``: link and rotor
        angles (ordinary order); ``force_xy``: surface force on the end effector;
        ``q2d``: independent joint reference; ``lambda_d``: desired multipliers."""
        geo, b = self.geo, self._arm
        q = np.asarray(q, float)[: geo.n]
        qm = np.asarray(qm, float)[: geo.n]
        pts = geo.points(q)
        b.t.append(t_ns)
        b.links.append(pts)
        b.joints.append(pts)
        phi_prev = np.concatenate([[0.0], np.cumsum(q)[:-1]])
        ang = phi_prev + q + self.deflection_scale * (qm - q)
        tick = 0.3 * np.asarray(geo.link_lengths)
        ends = pts[:-1] + tick[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        b.rotors.append([np.stack([pts[i], ends[i]]) for i in range(geo.n)])
        if force_xy is not None:
            b.force_t.append(t_ns)
            b.force_origin.append(pts[-1])
            b.force_vec.append(self.force_arrow_scale * np.asarray(force_xy, float)[:2])
        if q2d is not None:
            qr = geo.reference_configuration(q2d, q)
            if qr is not None:
                p = geo.points(qr)[-1]
                b.ref_t.append(t_ns)
                b.ref_point.append(p)
                lam = float(np.asarray(lambda_d, float)[0]) if lambda_d is not None and len(lambda_d) else math.nan
                b.ref_force.append(-self.force_arrow_scale * lam * geo.normal_at(p))
        if len(b.t) >= self.max_rows:
            self._send_arm()

    def _send_arm(self) -> None:
        b, rec, n = self._arm, self.rec, self.geo.n
        if b.t:
            T = [rr.TimeColumn(TIMELINE, duration=np.array(b.t, dtype="timedelta64[ns]"))]
            rows = len(b.t)
            rec.send_columns("arm/links", T, rr.LineStrips2D.columns(
                strips=b.links, colors=[_BLUE] * rows, radii=[0.02] * rows))
            rec.send_columns("arm/joints", T, rr.Points2D.columns(
                positions=np.concatenate(b.joints), radii=np.full(rows * (n + 1), 0.04)).partition([n + 1] * rows))
            rec.send_columns("arm/rotors", T, rr.LineStrips2D.columns(
                strips=[s for frame in b.rotors for s in frame],
                colors=[_ORANGE] * (rows * n)).partition([n] * rows))
        if b.force_t:
            T = [rr.TimeColumn(TIMELINE, duration=np.array(b.force_t, dtype="timedelta64[ns]"))]
            rec.send_columns("arm/contact_force", T, rr.Arrows2D.columns(
                origins=np.array(b.force_origin), vectors=np.array(b.force_vec),
                colors=[_GREEN] * len(b.force_t)))
        if b.ref_t:
            T = [rr.TimeColumn(TIMELINE, duration=np.array(b.ref_t, dtype="timedelta64[ns]"))]
            rec.send_columns("arm/reference", T, rr.Points2D.columns(
                positions=np.array(b.ref_point), colors=[_RED] * len(b.ref_t), radii=[0.05] * len(b.ref_t)))
            ok = [i for i, v in enumerate(b.ref_force) if np.all(np.isfinite(v))]
            if ok:
                T = [rr.TimeColumn(TIMELINE, duration=np.array([b.ref_t[i] for i in ok], dtype="timedelta64[ns]"))]
                rec.send_columns("arm/desired_force", T, rr.Arrows2D.columns(
                    origins=np.array([b.ref_point[i] for i in ok]), vectors=np.array([b.ref_force[i] for i in ok]),
                    colors=[_RED] * len(ok)))
        self._arm = _ArmBuffer()

    # -- flushing --------------------------------------------------------------------------
    def flush(self) -> None:
        """Send every buffered row."""
        for g in self._groups.values():
            g.send(self.rec)
        self._send_arm()


# --------------------------------------------------------------------------- blueprint
def make_blueprint(geo: Geometry) -> rrb.Blueprint:
    """The paper's figures (Figs. 2–5), the controller's error signals and the 2D arm."""
    ind = geo.independent_names
    rows = range(geo.m)

    def ts(name, contents):
        return rrb.TimeSeriesView(name=name, origin="/", contents=list(contents),
                                  plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightBottom))

    figs = rrb.Grid(
        ts("Fig. 2 — joint position vs reference",
           [f"/joint_states/position/{j}" for j in ind] + [f"/controller/state/q2d/{j}" for j in ind]),
        ts("Fig. 3 — joint velocity vs reference",
           [f"/joint_states/velocity/{j}" for j in ind] + [f"/controller/state/q2d_dot/{j}" for j in ind]),
        ts("Fig. 4 — constraint force λ vs λd",
           [f"/constraint_state/multipliers/{i}" for i in rows] + [f"/controller/state/lambda_d/{i}" for i in rows]),
        ts("Fig. 5 — joint torques", ["/effort_controller/commands/**"]),
        grid_columns=2, name="Paper figures")
    errors = rrb.Grid(
        ts("e_p = q2d − q2", ["/controller/state/e_p/**"]),
        ts("λ̃ = λd − λ", ["/controller/state/lambda_tilde/**"]),
        ts("s", ["/controller/state/s/**"]),
        ts("z̃1", ["/controller/state/z1_tilde/**"]),
        ts("z̃2", ["/controller/state/z2_tilde/**"]),
        ts("V3, ρ", ["/controller/state/v3", "/controller/state/rho"]),
        grid_columns=2, name="Controller errors")
    r = geo.reach + 0.3
    arm = rrb.Spatial2DView(name="Arm (2D)", origin="/", contents=["/arm/**"],
                            visual_bounds=rrb.VisualBounds2D(x_range=[-r, r], y_range=[-r, r]))
    return rrb.Blueprint(rrb.Horizontal(arm, rrb.Tabs(figs, errors), column_shares=[1, 2]),
                         collapse_panels=False)


# --------------------------------------------------------------------------- offline
def log_run(rundata, path_rrd: str | Path, *, application_id: str = "fjr", recording_id: str | None = None,
            arm_every_n: int = 10, force_arrow_scale: float = 0.05, deflection_scale: float = 1.0) -> Path:
    """Write a RunData (fjr_control.rundata) to an .rrd with the live recorder's layout.

    Meta keys used: ``joint_names``, ``rotor_joint_names``, ``link_lengths``,
    ``constraint.kind`` and its parameters (Geometry.from_description), ``constraint.dependent_joints`` (defaults: the
    paper's arm), and ``joint_stiffness`` (K, per joint) for the link-joint efforts
    K (q_m − q) of ``joint_states/effort/<joint>``: without it those entities are not
    written. Per sample i, as the plant and controller would publish it at t[i]:
    joint_states (q, q_m; q̇, q̇_m; K(q_m − q), τ), contact_wrench (force), constraint_state
    (λ, σ, σ̇, applied τ), the command τ (command_index i); controller/state (q2d, q2d_dot,
    e_p = q2d − q2, e_p_dot = q2d_dot − q̇2, lambda_d, lambda_measured, λ̃ = λd − λ, e_λ, s,
    z̃1, z̃2, ρ, V3, τ_raw, τ, compute time) at the law's own times (RunData.law); and the arm
    every ``arm_every_n`` samples. Each topic is sent as one block (RunLogger.block).
    """
    path = Path(path_rrd)
    path.parent.mkdir(parents=True, exist_ok=True)
    geo = Geometry.from_description(rundata.meta)
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.set_sinks(rr.FileSink(str(path)), default_blueprint=make_blueprint(geo))
    log = RunLogger(rec, geo, force_arrow_scale=force_arrow_scale, deflection_scale=deflection_scale,
                    max_rows=1 << 62)
    t = np.asarray(rundata["t"], float)
    t_ns = np.round(t * 1e9).astype(np.int64)
    N = len(t)
    A = {k: np.asarray(rundata[k], float).reshape(N, -1) for k in
         ("q", "qd", "qm", "qmd", "lam", "q2", "q2dot", "tau", "force", "sigma", "sigma_dot")}
    names = list(geo.joint_names) + list(geo.rotor_names)
    K = rundata.meta.get("joint_stiffness")
    effort = (np.hstack([np.asarray(K, float) * (A["qm"] - A["q"]), A["tau"]]) if K is not None else None)
    pos = np.hstack([A["q"], A["qm"]])
    vel = np.hstack([A["qd"], A["qmd"]])
    if N:
        log.block(lambda: log.joint_state(int(t_ns[0]), pos[0], vel[0], None if effort is None else effort[0], names),
                  t_ns, np.hstack([pos, vel] + ([] if effort is None else [effort])))
        log.block(lambda: log.wrench(int(t_ns[0]), A["force"][0]), t_ns, A["force"][:, :2])
        log.block(lambda: log.constraint(int(t_ns[0]), A["lam"][0], A["sigma"][0], A["sigma_dot"][0], A["tau"][0]),
                  t_ns, np.hstack([A["lam"], A["sigma"], A["sigma_dot"], A["tau"]]))
        log.block(lambda: log.command(int(t_ns[0]), 0, A["tau"][0]), t_ns, A["tau"], seq=np.arange(N))
    # the law's outputs: at their own times where the run has a law table (rows without NaN)
    law_t, _ = rundata.law("rho")
    if law_t.size:
        L = {k: rundata.law(k)[1].reshape(len(law_t), -1) for k in
             ("q2d", "q2d_dot", "lamd", "e_lam", "s", "z1_tilde", "z2_tilde", "tau_raw", "tau", "rho", "V3",
              "compute_time_s")}
        lt_ns = np.round(law_t * 1e9).astype(np.int64)
        # q2 and λ at the law's times, for e_p, λ̃ (the sample rows with those stamps)
        at = np.searchsorted(t_ns, lt_ns).clip(0, max(N - 1, 0))
        same = t_ns[at] == lt_ns
        q2 = np.where(same[:, None], A["q2"][at], np.nan)
        q2dot = np.where(same[:, None], A["q2dot"][at], np.nan)
        lam = np.where(same[:, None], A["lam"][at], np.nan)
        ctl = {"q2d": L["q2d"], "q2d_dot": L["q2d_dot"], "e_p": L["q2d"] - q2, "e_p_dot": L["q2d_dot"] - q2dot,
               "lambda_d": L["lamd"], "lambda_measured": lam, "lambda_tilde": L["lamd"] - lam,
               "e_lambda": L["e_lam"], "s": L["s"], "z1_tilde": L["z1_tilde"], "z2_tilde": L["z2_tilde"],
               "tau_raw": L["tau_raw"], "tau": L["tau"], "rho": L["rho"][:, 0], "v3": L["V3"][:, 0],
               "compute_time_s": L["compute_time_s"][:, 0]}
        order = [f for f in CONTROLLER_ARRAY_FIELDS if f in ctl] + [f for f in CONTROLLER_SCALAR_FIELDS if f in ctl]
        log.block(lambda: log.controller_state(int(lt_ns[0]), {k: v[0] for k, v in ctl.items()}), lt_ns,
                  np.hstack([np.asarray(ctl[f], float).reshape(len(lt_ns), -1) for f in order]))
    law_q2d = {int(k): i for i, k in enumerate(np.round(law_t * 1e9).astype(np.int64))} if law_t.size else {}
    q2d_l, lamd_l = (rundata.law("q2d")[1], rundata.law("lamd")[1]) if law_t.size else (None, None)
    for i in range(0, N, max(int(arm_every_n), 1) if arm_every_n else N + 1):
        ti = int(t_ns[i])
        j = law_q2d.get(ti)
        log.arm(ti, A["q"][i], A["qm"][i], A["force"][i], None if j is None else q2d_l[j],
                None if j is None else lamd_l[j])
    log.flush()
    rec.flush()
    rec.disconnect()
    return path

"""Holonomic constraints σ(q) = 0 on the end effector, and the paper's partition.

A shape (:class:`Constraint`; :class:`LineConstraint` ``"line"`` and :class:`CircleConstraint`
``"circle"``, by kind in :data:`KINDS`, made by :func:`make_constraint`) gives only its residual
``σ(x; c)`` at the end-effector position and its parameters; everything else — ``A = ∂σ/∂q``,
``Ȧ q̇``, Ω', J, T, Ṫ (:class:`Partition`, docs/law.md §1) and the numeric geometry of
:class:`Surface` — is derived from it by differentiation: the constraint is the one source of
geometry. Sign convention (on :class:`Constraint`): σ > 0 on the robot's side, λ > 0 means the
end effector presses on the surface. The paper's wall has the opposite sign (the departure is
noted at :class:`LineConstraint`).
"""

from __future__ import annotations

import math
from typing import Mapping

import casadi as cs
import numpy as np

from fjr_common.params import Param

from .codegen import compile_function

__all__ = ["Constraint", "LineConstraint", "CircleConstraint", "make_constraint", "Surface", "Partition",
           "KINDS", "constraint_parameters"]


class Constraint:
    """Base of end-effector constraints. Subclasses set m, param_names, kind, sigma
    and params_from_values; they may give exact points for drawing
    (:meth:`exact_surface_points`).

    Interface (what a new constraint shape implements): ``m`` rows, ``n_params``
    parameters, ``param_names``, ``sigma(x, c)`` — the residual as a function of the
    end-effector position ``x ∈ R²`` (SX) and the parameters ``c`` — and
    ``params_from_values`` (schema values → ``c``). Everything else is derived from σ by
    differentiation (:class:`Partition`, :class:`Surface`, ``FlexibleJointRobot``).

    **Sign convention.** ``σ > 0`` on the robot's side of the surface, ``σ = 0`` on it.
    The force the surface exerts on the end effector is ``F = (∂σ/∂x)^T λ``; since
    ``∂σ/∂x`` points from the surface back toward the robot, ``λ > 0`` means the surface
    pushes the end effector back: the end effector **presses** on the surface with
    force ``λ``. Every shape here has ``|∂σ/∂x| = 1`` on the surface, so ``λ`` is in N.
    The surface normal ``n`` points the other way, from the robot's side into the surface.
    """

    m: int = 1
    param_names: tuple[str, ...] = ()
    kind: str = ""

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def sigma(self, x, c):  # pragma: no cover - interface
        """σ(x; c) ∈ R^m for the end-effector position x ∈ R² (SX, DM or numbers)."""
        raise NotImplementedError

    @classmethod
    def parameters(cls) -> list[Param]:  # pragma: no cover - interface
        """The schema entries ``constraint.<name>`` this shape reads (the robot description,
        fjr_plant/description.py): declared here, once, for every node."""
        raise NotImplementedError

    @classmethod
    def value_names(cls) -> tuple[str, ...]:
        """The dotted names :meth:`params_from_values` reads."""
        return tuple(p.name for p in cls.parameters())

    @classmethod
    def params_from_values(cls, values: Mapping) -> np.ndarray:  # pragma: no cover - interface
        """The parameter vector c from flat dotted values (``constraint.*`` of the robot
        description, or a run's meta)."""
        raise NotImplementedError

    def exact_surface_points(self, c, half_length: float, center, count: int) -> np.ndarray | None:
        """Points of σ = 0 in closed form, for drawing, or None (then :meth:`Surface.trace`
        draws the shape from σ alone)."""
        return None


class LineConstraint(Constraint):
    """Straight line ``n·x = d`` with unit normal ``n = (cos θ, sin θ)`` pointing
    from the robot's side into the surface.

    ``σ(x) = d − n·x`` (≥ 0 on the robot's side), ``∂σ/∂x = −nᵀ``. Parameters
    ``c = (θ, d)``: ``normal_angle`` θ (rad) and ``offset`` d (m). The paper's wall
    ``x = 1`` is θ = 0, d = 1.

    *Departure from the printed paper:* the paper writes the wall as
    ``cos(q2) + cos(q1 + q2) = 1``, i.e. ``σ = x − 1``, under which a pressing contact has
    ``λ < 0`` while its ``λ_d = 5 + sin(πt) > 0``. We use ``σ = 1 − x`` so that the
    paper's positive ``λ_d`` is a pressing force.
    """

    m = 1
    param_names = ("normal_angle", "offset")
    kind = "line"

    def sigma(self, x, c):
        theta, d = c[0], c[1]
        # σ = d − n·x: for the paper's wall 1 − x, not the printed x − 1 (departure: see the class docstring)
        return d - (cs.cos(theta) * x[0] + cs.sin(theta) * x[1])

    @classmethod
    def parameters(cls) -> list[Param]:
        return [
            Param("constraint.normal_angle", "double", 0.0,
                  "Line: angle θ of the unit normal n = (cos θ, sin θ) pointing into the surface "
                  "(0 = the paper's wall x = offset).", min=-math.pi, max=math.pi, unit="rad"),
            Param("constraint.offset", "double", 1.0, "Line: offset d of n·x = d.", min=-100.0, max=100.0,
                  unit="m"),
        ]

    @classmethod
    def params_from_values(cls, values: Mapping) -> np.ndarray:
        """c = (θ, d) from ``constraint.normal_angle`` and ``constraint.offset``."""
        return np.array([float(values["constraint.normal_angle"]), float(values["constraint.offset"])])

    @staticmethod
    def normal(c) -> np.ndarray:
        """Unit normal n (into the surface) for parameters c."""
        return np.array([np.cos(c[0]), np.sin(c[0])])

    @staticmethod
    def lambda_from_force(force_xy, c) -> float:
        """λ from the surface force on the end effector: F = −n λ ⇒ λ = −n·F.

        The line's normal is the same everywhere, so no contact point is needed; this
        is :meth:`Surface.lambda_from_force` with ``G = −nᵀ`` (``G Gᵀ = 1``).
        """
        return float(-LineConstraint.normal(c) @ np.asarray(force_xy))

    @staticmethod
    def surface_points(c, half_length: float = 2.5, center=(0.0, 0.0)) -> np.ndarray:
        """Two points of the line, ``half_length`` either side of the foot of the
        perpendicular from ``center`` (the origin: ``d n``), for drawing."""
        n = LineConstraint.normal(c)
        t = np.array([-n[1], n[0]])
        center = np.asarray(center, float)
        p0 = center + (c[1] - n @ center) * n   # = d n (bit for bit) for the origin
        return np.stack([p0 - half_length * t, p0 + half_length * t])

    def exact_surface_points(self, c, half_length: float, center, count: int) -> np.ndarray:
        return self.surface_points(c, half_length, center)


class CircleConstraint(Constraint):
    """Circle of center ``c0 = (cx, cy)`` and radius ``r``, the end effector on its rim.

    ``side`` s = +1 (**inside**): the robot's side is the disc's interior and the end
    effector presses outward on the rim; s = −1 (**outside**): the robot's side is the
    exterior and it presses inward on the rim. The residual is the polynomial

        σ(x) = s (r² − |x − c0|²) / (2r),      ∂σ/∂x = −s (x − c0)ᵀ / r,

    not the distance ``s (r − |x − c0|)``: both have the same zero set and sign
    (σ ≥ 0 on the robot's side), and the same value and gradient on the rim to first
    order (|∂σ/∂x| = |x − c0|/r = 1 there, so λ is in N), but the polynomial has no
    square root — it is smooth everywhere, including the center where the distance's
    gradient is undefined, and its Hessian is the constant ``−s I/r`` (cheap Ȧ q̇ in
    the generated code). Off the rim it is the distance d times (1 − s d/(2r)); the
    simulator keeps |σ| at round-off, where the two agree.

    ``∂σ/∂x`` points toward the robot's side (inward for s = +1), so
    ``F = (∂σ/∂x)ᵀ λ`` with ``λ > 0`` pushes the end effector back: pressing. The
    normal into the surface is ``n = s (x − c0)/|x − c0|``.

    Parameters ``c = (cx, cy, r, s)``: ``center_x``, ``center_y`` (m), ``radius`` r > 0
    (m), ``side`` s ∈ {+1 inside, −1 outside} (a float: parameters are one numeric vector).
    """

    m = 1
    param_names = ("center_x", "center_y", "radius", "side")
    kind = "circle"
    SIDES = {"inside": 1.0, "outside": -1.0}

    def sigma(self, x, c):
        cx, cy, r, s = c[0], c[1], c[2], c[3]
        dx = x[0] - cx
        dy = x[1] - cy
        return s * (r * r - dx * dx - dy * dy) / (2 * r)

    @classmethod
    def params(cls, center, radius: float, side) -> np.ndarray:
        """c = (cx, cy, r, s) from a center, a radius > 0 and a side ('inside' | 'outside'
        or +1 | −1)."""
        s = cls.SIDES.get(side) if isinstance(side, str) else float(side)
        if s not in (1.0, -1.0):
            raise ValueError(f"circle: side must be 'inside' (+1) or 'outside' (−1), got {side!r}")
        center = np.asarray(center, float).ravel()
        if center.shape != (2,):
            raise ValueError(f"circle: center must have 2 entries, got {center.size}")
        if not radius > 0:
            raise ValueError(f"circle: radius must be positive, got {radius}")
        return np.array([center[0], center[1], float(radius), s])

    @classmethod
    def parameters(cls) -> list[Param]:
        return [
            Param("constraint.center", "double[]", [2.0, 0.0],
                  "Circle: center (c_x, c_y) of |x − c| = r (default: the disc of radius 1 touching the "
                  "paper's wall x = 1 at (1, 0)).", min=-100.0, max=100.0, length=2, unit="m"),
            Param("constraint.radius", "double", 1.0, "Circle: radius r.", min=1e-3, max=100.0, unit="m"),
            Param("constraint.side", "string", "outside",
                  "Circle: the robot's side, 'inside' (the disc's interior; the end effector presses "
                  "outward on the rim) or 'outside' (the exterior; it presses inward).",
                  choices=tuple(cls.SIDES)),
        ]

    @classmethod
    def params_from_values(cls, values: Mapping) -> np.ndarray:
        """c from ``constraint.center`` ([cx, cy]), ``constraint.radius`` and
        ``constraint.side``."""
        return cls.params(values["constraint.center"], float(values["constraint.radius"]),
                          values["constraint.side"])

    @staticmethod
    def surface_points(c, count: int = 256) -> np.ndarray:
        """``count`` points of the rim at equal angles, counterclockwise from angle 0,
        and the first again at the end (a closed strip, ``(count + 1, 2)``)."""
        phi = np.linspace(0.0, 2.0 * math.pi, count + 1)
        pts = np.stack([c[0] + c[2] * np.cos(phi), c[1] + c[2] * np.sin(phi)], axis=1)
        pts[-1] = pts[0]
        return pts

    def exact_surface_points(self, c, half_length: float, center, count: int) -> np.ndarray:
        return self.surface_points(c, count)


#: The shapes, by ``constraint.kind``. A new shape: its class (σ, parameters,
#: params_from_values) and one entry here; schemas, nodes and drawings follow.
KINDS = {"line": LineConstraint, "circle": CircleConstraint}


def make_constraint(kind: str) -> Constraint:
    try:
        return KINDS[kind]()
    except KeyError:
        raise ValueError(f"unknown constraint kind {kind!r}; known: {sorted(KINDS)}") from None


def constraint_parameters() -> list[Param]:
    """``constraint.kind``, every shape's parameters and ``constraint.dependent_joints``:
    the constraint's part of the robot description."""
    kinds = ", ".join(f"'{k}' ({', '.join(cls.value_names())})" for k, cls in KINDS.items())
    out = [Param("constraint.kind", "string", "line", f"Constraint shape (exactly known, Assumption 2): {kinds}.",
                 choices=tuple(KINDS))]
    for cls in KINDS.values():
        out += cls.parameters()
    out.append(Param("constraint.dependent_joints", "int[]", [1],
                     "Indices (0-based, ordinary order) of the dependent joints q1 = Ω(q2), one per "
                     "constraint row; the paper's demo: the elbow.", min=0, max=7))
    return out


class Surface:
    """Numeric geometry of one constraint shape in the plane, derived from its σ alone.

    One generated function evaluates ``σ(x; c)`` and ``G = ∂σ/∂x`` (m×2) at a point;
    its buffers are allocated once (codegen.py), so each evaluation allocates only the
    small arrays it returns. Sign conventions as in :class:`Constraint`: ``G`` points
    toward the robot's side, the force is ``F = Gᵀ λ`` (λ > 0: pressing), the normal
    ``n = −Gᵀ/|G|`` (m = 1) points into the surface.

    Parameters
    ----------
    constraint : Constraint
        The shape.
    compiled : bool or None
        As :func:`fjr_plant.codegen.compile_function` (None: C if a compiler exists).
    """

    def __init__(self, constraint: Constraint, *, compiled: bool | None = None):
        self.constraint = constraint
        self.m = constraint.m
        x = cs.SX.sym("x", 2)
        c = cs.SX.sym("c", constraint.n_params)
        sig = constraint.sigma(x, c)
        self._f = compile_function(cs.Function(f"fjr_surface_{constraint.kind}", [x, c],
                                               [cs.densify(sig), cs.densify(cs.jacobian(sig, x))]),
                                   compiled=compiled)

    def _eval(self, x, c):
        f = self._f
        f.inputs[0][:] = x
        f.inputs[1][:] = c
        return f.eval()

    def sigma(self, x, c) -> np.ndarray:
        """σ(x; c), shape (m,)."""
        return self._eval(x, c)[0].copy()

    def gradient(self, x, c) -> np.ndarray:
        """G = ∂σ/∂x at x, shape (m, 2); points toward the robot's side."""
        return self._eval(x, c)[1].reshape(self.m, 2, order="F").copy()

    def normal(self, x, c) -> np.ndarray:
        """Unit normal n = −Gᵀ/|G| at x, pointing from the robot's side into the surface
        (m = 1; the line: (cos θ, sin θ), the circle: s (x − c0)/|x − c0|)."""
        if self.m != 1:
            raise ValueError(f"a normal needs one constraint row, this one has {self.m}")
        g = self._eval(x, c)[1]
        return -g / math.hypot(g[0], g[1])

    def lambda_from_force(self, x_ee, force_xy, c) -> np.ndarray:
        """λ from the force of the surface on the end effector, shape (m,).

        With ``G = ∂σ/∂x`` at the contact point ``x_ee``, ``F = Gᵀ λ`` gives
        ``λ = (G Gᵀ)⁻¹ G F``: exact for m = 1 (the projection of F on the normal,
        ``λ = G·F/|G|²``), the least-squares λ for m > 1. Sign: λ > 0 = pressing.
        """
        F = np.asarray(force_xy, float)[:2]
        g = self._eval(x_ee, c)[1]
        if self.m == 1:
            return np.array([(g[0] * F[0] + g[1] * F[1]) / (g[0] * g[0] + g[1] * g[1])])
        G = g.reshape(self.m, 2, order="F")
        return np.linalg.solve(G @ G.T, G @ F)

    def project(self, x, c, *, tol: float = 1e-14, iters: int = 50):
        """Gauss–Newton onto σ = 0 from x: ``x ← x − Gᵀ (G Gᵀ)⁻¹ σ`` (the nearest point
        to first order). Returns the point, or None if it does not converge to
        max|σ| ≤ tol (a vanishing or rank-deficient G, e.g. the circle's center)."""
        x = np.array(x, float)
        for _ in range(iters):
            sig, g = self._eval(x, c)
            if np.max(np.abs(sig)) <= tol:
                return x
            G = g.reshape(self.m, 2, order="F")
            GGt = G @ G.T
            if not np.all(np.isfinite(GGt)) or abs(np.linalg.det(GGt)) < 1e-24:
                return None
            x -= G.T @ np.linalg.solve(GGt, sig)
            if not np.all(np.isfinite(x)):
                return None
        sig = self._eval(x, c)[0]
        return x if np.max(np.abs(sig)) <= tol else None

    def surface_points(self, c, half_length: float = 2.5, center=(0.0, 0.0), count: int = 256) -> np.ndarray:
        """Points of σ = 0 for drawing, in order along the curve, ``(k, 2)``.

        Exact where the shape gives them (line: two points ``half_length`` either side
        of the foot of the perpendicular from ``center``; circle: ``count`` points and
        the first again), else :meth:`trace` in the square of half-width
        ``half_length`` about ``center``, with steps of ``2 half_length / count``.
        """
        pts = self.constraint.exact_surface_points(c, half_length, center, count)
        if pts is not None:
            return pts
        return self.trace(c, half_length=half_length, center=center, step=2.0 * half_length / count)

    def trace(self, c, *, half_length: float = 2.5, center=(0.0, 0.0), step: float | None = None,
              max_points: int = 100_000) -> np.ndarray:
        """The generic drawing, from σ alone (m = 1): trace the curve σ = 0 by continuation.

        Seeds: a ring of 32 points at radius ``half_length/2`` about ``center``, each
        projected (:meth:`project`); the first that lands in the square
        ``|x − center|_∞ ≤ half_length`` starts the curve. From it, predictor
        ``x + h t`` along the unit tangent ``t = (−G_y, G_x)/|G|`` (G turned by +90°: the
        robot's side on the right), corrector :meth:`project`; until the curve leaves
        the square, or closes (back within h of the start after leaving it), or a step
        fails or jumps farther than 2h. An open curve is then traced backward from the
        seed too. Draws one connected component (the one the seeds reach first).

        Returns
        -------
        numpy.ndarray
            ``(k, 2)`` points in order along the curve; a closed curve ends with its
            first point again.
        """
        if self.m != 1:
            raise ValueError(f"tracing needs one constraint row (a curve), this one has {self.m}")
        center = np.asarray(center, float)
        h = half_length / 100.0 if step is None else float(step)
        phi = np.linspace(0.0, 2.0 * math.pi, 32, endpoint=False)
        ring = center + 0.5 * half_length * np.stack([np.cos(phi), np.sin(phi)], axis=1)

        def inside(x):
            return np.max(np.abs(x - center)) <= half_length

        x0 = next((x for x in (self.project(s, c) for s in ring) if x is not None and inside(x)), None)
        if x0 is None:
            raise ValueError(f"no point of the '{self.constraint.kind}' surface found within "
                             f"{half_length} m of {center.tolist()}")

        def walk(direction):
            pts = [x0]
            x = x0
            left = False
            for _ in range(max_points):
                g = self._eval(x, c)[1]
                t = direction * np.array([-g[1], g[0]]) / math.hypot(g[0], g[1])
                nxt = self.project(x + h * t, c)
                if nxt is None or np.linalg.norm(nxt - x) > 2.0 * h:
                    return pts, False
                d0 = np.linalg.norm(nxt - x0)
                left = left or d0 > 2.0 * h
                if left and d0 < h:
                    pts.append(x0.copy())
                    return pts, True
                pts.append(nxt)
                if not inside(nxt):
                    return pts, False
                x = nxt
            return pts, False

        fwd, closed = walk(1.0)
        if closed:
            return np.array(fwd)
        back, _ = walk(-1.0)
        return np.array(back[:0:-1] + fwd)


class Partition:
    """The paper's partition q = (q1, q2): q1 ∈ R^m dependent, q2 ∈ R^{n−m} independent.

    The robot model stays in ordinary joint order; ``perm`` maps it to the paper's
    (dependent, independent) order: ``q_paper = q[perm]``. For the paper's two-link
    demo the dependent joint is the elbow (ordinary index 1) and the independent one
    the shoulder (index 0), so ``perm = [1, 0]`` (docs/law.md §1).

    Quantities (docs/law.md §1), all in the paper's order, built from ``A``:

        Ω' = −A1⁻¹ A2,   J = [Ω'; I],   T = [[I, Ω'], [0, I]],
        Ṫ = [[0, d(Ω')/dt], [0, 0]],   d(Ω')/dt = −A1⁻¹(Ȧ1 Ω' + Ȧ2)
    """

    def __init__(self, n: int, dependent: list[int]):
        m = len(dependent)
        if len(set(dependent)) != m or not all(0 <= i < n for i in dependent):
            raise ValueError(f"dependent joints {dependent} must be distinct indices in [0, {n})")
        if not 0 < m < n:
            raise ValueError(f"need 0 < m < n constraints, got m={m}, n={n}")
        self.n = n
        self.m = m
        self.dependent = list(dependent)
        self.independent = [i for i in range(n) if i not in dependent]
        self.perm = self.dependent + self.independent
        P = np.zeros((n, n))
        P[np.arange(n), self.perm] = 1.0
        self.P = P  # q_paper = P q

    def to_paper(self, v):
        return cs.DM(self.P) @ v if isinstance(v, (cs.SX, cs.MX, cs.DM)) else self.P @ v

    def to_ordinary(self, v):
        return cs.DM(self.P.T) @ v if isinstance(v, (cs.SX, cs.MX, cs.DM)) else self.P.T @ v

    def matrices(self, A_paper, Adot_paper):
        """Ω', J, T, Ṫ from A and Ȧ in the paper's column order (SX)."""
        m, n = self.m, self.n
        A1, A2 = A_paper[:, :m], A_paper[:, m:]
        A1d, A2d = Adot_paper[:, :m], Adot_paper[:, m:]
        Omega_p = -cs.solve(A1, A2)
        Omega_p_dot = -cs.solve(A1, A1d @ Omega_p + A2d)
        J = cs.vertcat(Omega_p, cs.SX.eye(n - m))
        T = cs.blockcat([[cs.SX.eye(m), Omega_p], [cs.SX.zeros(n - m, m), cs.SX.eye(n - m)]])
        Tdot = cs.blockcat([[cs.SX.zeros(m, m), Omega_p_dot], [cs.SX.zeros(n - m, n)]])
        return Omega_p, J, T, Tdot

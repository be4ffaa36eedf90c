"""``fjr-identify``: the robot's link masses, joint stiffness and rotor inertia from a recording.

For a real arm nobody hands over the masses φ, the stiffness K and the rotor inertia J_m
the controller needs as estimates. Both equations of the model (paper §2) are linear in
them once the signals are known::

    M(q) q̈ + C(q, q̇) q̇ + G(q) − K (q_m − q) = A(q)^T λ         (2)
    J_m q̈_m + K (q_m − q) [+ B q̇_m]         = τ                 (3)

``M q̈ + C q̇ + G = Y(q, q̇, q̈) φ`` with Y the model's own regressor
(:meth:`fjr_plant.model.FlexibleJointRobot.Y`: CasADi's Jacobian of the symbolic
``M a + C v + G`` with respect to the tip masses, exact because the point masses make the
left side linear in them; nothing is derived by hand here). Stacking (2) and (3) for every
sample and joint gives ``Φ θ = y`` with ``θ = (m_1…m_n, k_1…k_n, j_1…j_n[, b_1…b_n])`` and
``y = (A^T λ, τ)``; K is shared by both blocks, the surface (A) and the link lengths and
gravity (the robot description) are known. ``B = diag(b_i)`` is an optional viscous rotor
friction (``--friction``; not in the paper's model (3), not in the simulated plant, and not a
controller parameter: reported only). A disturbance τ_d of (3) is not modelled.

**Derivatives and the zero-order hold.** The plant holds each torque over a control period:
τ_k, recorded with state k, acts over [t_k, t_{k+1}) — over [t_{k+D}, t_{k+D+1}) with a
command delay of D periods (``fjr-sim --delay-periods``); a realtime plant switches to a command
when it arrives, partway through the period, which a fractional D describes (the period's mean
torque mixes the two commands linearly). So (3) is used in its exact sampled form, integrated
over each period and divided by dt::

    J_m (q̇_m,k+1 − q̇_m,k)/dt + K mean_k(q_m − q) [+ B mean_k(q̇_m)] = τ_{k−D}      (3, per period)

exact but for the period means of the smooth q_m − q and q̇_m (trapezoid rule, O(dt²)). The
link equation (2) holds at the samples t_k, q̈ is continuous there (the links are driven by
the springs), and q̈ comes from the recorded q̇ by a Savitzky–Golay derivative. Both blocks'
sequences then go through the same Savitzky–Golay smoothing (``scipy.signal.savgol_filter``:
local cubic, ``polyorder`` 3, over ``window_s`` = 0.05 s, 51 samples at 1 kHz; its smoothing
gain is 0.9986 at 5 Hz and 0.979 at 10 Hz, its derivative 0.9992 and 0.988 of the exact one,
well above the paper arm's joint mode √(k/j) = 6.3 rad/s ≈ 1 Hz), which cuts sensor noise and
leaves a linear equation exact; half a window is dropped at each end. Measured on
config/three_link.yaml (20 s; its start saturates the torque at 200 N·m): the per-period form
gets every parameter to 3.5·10⁻⁶ relative; smoothing τ at the samples instead, with the best
half-sample shift for the hold (this module's first version), left 0.5 N·m of residual on the
shoulder's rotor and its J_m 15 % low.

**Alignment.** D is found by the residual of (3) over D = 0, 0.1, …, 3 (``torque_delay="auto"``,
the residuals reported): a lockstep run gives 0, a run with one period of command delay 1
(test/test_identify.py). λ is the multiplier at the recorded state itself (the plant computes
it from q, q̇, q_m at t_k), so it is used unshifted; a scan of λ delayed by −1…1 samples
(interpolated) is reported to confirm it (it picks 0 on clean recordings;
``lambda_shift="auto"`` uses its pick).

**Gaps.** A recording with missed or skipped states (a realtime plant's late ticks, a
recorder that lost messages) is cut at every step off the median period; each gap-free
piece of at least four filter windows is filtered on its own, and the fit uses the rows of
all of them (:func:`uniform_segments`).

**Fit.** Weighted linear least squares in two passes: ordinary least squares, then each
of the 2n equation groups (link i, rotor i) weighted by the inverse of its residual standard
deviation, and solved again (the two blocks have different units and noise). The
standard uncertainty is ``sqrt(diag(s² (Φ_wᵀ Φ_w)⁻¹))``, s² the weighted residual variance.
That formula treats the residuals as independent; the filter correlates them over about a
window, and it leaves out the bias of noisy regressors, so read it as a lower bound.

**Excitation.** The condition number is that of the columns of φ, K and J_m (both blocks
are torques, N·m, so unweighted) each multiplied by its estimate: what each parameter
contributes to the torques. It is unit-free and does not reward a parameter whose column
is merely uncorrelated with the others: a constant reference leaves J_m q̈_m a tiny fraction
of K (q_m − q) (condition ≈ 5·10³ on a clean recording, ≈ 160 with the task family's sensor
noise, which the controller answers and so moves the rotors a little). Above
``max_condition`` (default 100: a parameter contributing less than 1 % of the largest) the
fit is refused (:class:`PoorExcitation`), naming the parameters in the weak directions (the
right singular vectors of the singular values below 1/``max_condition`` of the largest). On
a simulated recording the weak parameters still come out right; what the limit guards
against is any torque the model lacks. Measured with an unmodelled disturbance τ_d =
0.2 sin(2πt) N·m on both joints (20 s, bench/bench_identify.py): config/excitation.yaml
(condition 28) keeps J_m within 0.9 %, a constant reference (condition 4.6·10³) gets it 23–43 %
off; with the task family's 2 N·m, 9 % against 300–1900 %. Masses and K stay within 3·10⁻⁵ in
every case ((2) does not contain τ_d). The paper's task (config/tuned.yaml) gives ≈ 79. The
viscous friction, when fitted, is left out of this figure (its true value may be zero); its
uncertainty says how well it is known.

Input: the run data of ``fjr-sim`` (``.npz``, :mod:`fjr_control.rundata`), whose metadata
hold the robot description, or a recorder's bag (MCAP) together with the parameter file it
ran with (``--config``), read through :func:`read_bag_run_data`. Output: a table on stdout,
and with ``--out`` a ROS 2 parameter file with the controller's ``link_mass_estimates``,
``joint_stiffness`` and ``rotor_inertia`` (give it after the main file:
``--params-file config/tuned.yaml --params-file identified.yaml``). Usage and method:
docs/identification.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as cs
import numpy as np
from scipy.signal import savgol_filter

from fjr_common.params import ParameterError, Schema
from fjr_plant.constraint import make_constraint
from fjr_plant.description import ROBOT_DESCRIPTION, check_robot_description
from fjr_plant.model import FlexibleJointRobot

from .rundata import RunData

__all__ = ["Recording", "Estimate", "PoorExcitation", "load_recording", "read_bag_run_data",
           "recording_from_run_data", "Regressor", "uniform_segments", "filter_signals", "identify",
           "predict_torque", "torque_prediction_error", "main", "DEFAULT_WINDOW_S", "DEFAULT_POLYORDER",
           "DEFAULT_MAX_CONDITION"]

DEFAULT_WINDOW_S = 0.05          # Savitzky–Golay window (s)
DEFAULT_POLYORDER = 3            # Savitzky–Golay polynomial order
DEFAULT_MAX_CONDITION = 100.0    # refuse fits where a parameter contributes < 1/100 of the largest (docstring)
TORQUE_DELAYS = tuple(round(0.1 * i, 1) for i in range(31))  # command delays scanned: 0, 0.1, …, 3 periods
LAMBDA_SHIFTS = (-1.0, -0.5, 0.0, 0.5, 1.0)           # samples, scanned to confirm λ's alignment
_DESCRIPTION = Schema("robot description", ROBOT_DESCRIPTION, [check_robot_description])
_DESCRIPTION_NAMES = tuple(p.name for p in ROBOT_DESCRIPTION)


class PoorExcitation(ValueError):
    """The recording does not excite some parameters: the fit's condition number is too large.

    ``estimate`` holds the (unreliable) fit, for the table."""

    def __init__(self, message: str, estimate: "Estimate"):
        super().__init__(message)
        self.estimate = estimate


# --------------------------------------------------------------------------- input
@dataclass
class Recording:
    """The signals identification needs, one row per sample (ordinary joint order)."""

    t: np.ndarray          # (N,) s
    q: np.ndarray          # (N, n) rad
    qd: np.ndarray         # (N, n) rad/s
    qm: np.ndarray         # (N, n) rad, rotor angles (link side)
    qmd: np.ndarray        # (N, n) rad/s
    lam: np.ndarray        # (N, m) N, constraint multipliers (λ > 0: pressing)
    tau: np.ndarray        # (N, n) N·m, the torque command recorded with each state
    description: dict      # validated robot description (fjr_plant/description.py)
    source: str = ""


def read_bag_run_data(path: str | Path, config: str | Path) -> RunData:
    """RunData from a recorder's bag (MCAP) and the parameter file the run used.

    The bag is read by the one bag reader (:func:`fjr_control.bag.read_bag`) and turned into run
    data as ``fjr-report`` does (:func:`fjr_control.report.build_run_data`: one row per joint state
    from the first answered one). Its ``tau`` is the controller's answer to each state; where every
    state's ``joint_states`` carries the rotor joints' ``effort`` (the torque in force at the end of
    the period that ended at that state: docs/interfaces.md), the torque of period k is taken from
    state k + 1 instead — what the plant applied, safe torques after a missed answer included —
    and the last state, whose period was not recorded, is dropped."""
    from .bag import BagError, read_bag
    from .report import ReportError, build_run_data
    from .sim import load_config

    pv, cv = load_config(config)
    try:
        rec = read_bag(path)
        rd, _notes = build_run_data(rec, pv, cv, "ros2")
    except (BagError, ReportError, OSError, ValueError, KeyError) as e:
        raise ParameterError(f"{path}: cannot read the bag: {e}") from None
    if rd.size < 2:
        raise ParameterError(f"{path}: the bag holds {rd.size} answered states")
    _stamps, first = np.unique(rec.js_t, return_index=True)
    rows = first[len(first) - rd.size:]                            # build_run_data's rows: the last rd.size
    rotors = [rec.js_names.index(r) for r in pv["rotor_joint_names"]]
    effort = rec.js_effort[rows][:, rotors]
    if len(rows) != rd.size or not np.isfinite(effort).all():
        rd.meta["torque"] = "commanded (joint_states carry no rotor effort)"
        return rd
    rd.size -= 1
    rd.arrays["tau"][:rd.size] = effort[1:]
    rd.meta["torque"] = "applied (rotor effort of the next state's joint_states)"
    return rd


def _description(meta: dict, config: str | Path | None, source: str) -> dict:
    """The robot description: from ``config`` (its plant section and ``/**``) when given, else
    from the run data's metadata, which must then hold every entry."""
    if config is not None:
        from fjr_common.params import load_yaml_section
        given = {k: v for k, v in load_yaml_section(config, "plant").items() if k in _DESCRIPTION_NAMES}
        return _DESCRIPTION.validate(given, where=str(config))
    missing = [k for k in _DESCRIPTION_NAMES if k not in meta and not k.startswith("constraint.")]
    if missing or "constraint.kind" not in meta:
        raise ParameterError(f"{source}: the run data's metadata lack the robot description "
                             f"({', '.join(missing or ['constraint.kind'])}); pass --config with the "
                             "parameter file the run used")
    kind = make_constraint(meta["constraint.kind"])
    names = set(_DESCRIPTION_NAMES) - {n for n in _DESCRIPTION_NAMES if n.startswith("constraint.")}
    names |= {"constraint.kind", "constraint.dependent_joints", *kind.value_names()}
    absent = sorted(n for n in names if n not in meta)
    if absent:
        raise ParameterError(f"{source}: the run data's metadata lack {absent}; pass --config")
    return _DESCRIPTION.validate({k: meta[k] for k in names}, where=source)


def recording_from_run_data(rd: RunData, description: dict, source: str = "") -> Recording:
    """The identification signals of a RunData; refuses missing or non-finite samples."""
    rec = Recording(t=np.asarray(rd["t"], float), q=rd["q"], qd=rd["qd"], qm=rd["qm"], qmd=rd["qmd"],
                    lam=rd["lam"], tau=rd["tau"], description=description, source=source)
    n = len(description["joint_names"])
    if rec.q.shape[1] != n:
        raise ParameterError(f"{source}: the recording has {rec.q.shape[1]} joints, the robot description {n}")
    for name in ("t", "q", "qd", "qm", "qmd", "lam", "tau"):
        a = getattr(rec, name)
        bad = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise ParameterError(f"{source}: signal '{name}' is missing or not finite in {int(bad.sum())} "
                                 f"samples (first at t = {rec.t[k] if np.isfinite(rec.t[k]) else k})")
    return rec


def load_recording(path: str | Path, config: str | Path | None = None) -> Recording:
    """A Recording from run data (``.npz``) or a recorder's bag (``.mcap``, needs ``config``)."""
    path = Path(path)
    if not path.exists():
        raise ParameterError(f"{path}: no such file")
    if path.is_dir():
        bags = sorted(path.glob("*.mcap"))
        if len(bags) != 1:
            raise ParameterError(f"{path}: a bag folder must hold exactly one .mcap file, found {len(bags)}")
        path = bags[0]
    if path.suffix == ".npz":
        try:
            rd = RunData.load(path)
        except (OSError, ValueError, KeyError) as e:
            raise ParameterError(f"{path}: not fjr run data (.npz from fjr-sim): {e}") from None
        return recording_from_run_data(rd, _description(rd.meta, config, str(path)), str(path))
    if path.suffix == ".mcap":
        if config is None:
            raise ParameterError(f"{path}: a bag holds no robot description or references: pass --config "
                                 "with the parameter file the run used")
        rd = read_bag_run_data(path, config)
        return recording_from_run_data(rd, _description({}, config, str(path)), str(path))
    raise ParameterError(f"{path}: unknown recording type '{path.suffix}' (expected .npz run data or an "
                         ".mcap bag)")


# --------------------------------------------------------------------------- filtering
@dataclass
class Filtered:
    """Filtered signals, edges dropped. Link block at the samples t_k: q, q̇, q̈ (Savitzky–Golay
    derivative of q̇), q_m, λ. Rotor block over the control periods [t_k, t_{k+1}) (index k, the
    first ``TORQUE_DELAYS[-1]`` periods dropped): the exact period means of q̈_m, (q_m − q) and
    q̇_m; :meth:`tau_delayed` the recorded torque delayed by D periods."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qm: np.ndarray
    lam: np.ndarray
    t_period: np.ndarray
    qmdd_period: np.ndarray
    deflection_period: np.ndarray
    qmd_period: np.ndarray
    tau_all: np.ndarray    # the filtered torque of every period
    first_period: int      # index in tau_all of the first period kept
    window: int            # samples
    polyorder: int
    dt: float

    def tau_delayed(self, D: float) -> np.ndarray:
        """τ_{k−D} at the kept periods; a fractional D mixes two periods linearly: the mean torque
        of a period in which the command changes a fraction D of the way in."""
        i, frac = int(np.floor(D)), D - np.floor(D)
        k = np.arange(self.first_period, self.first_period + len(self.t_period))
        out = self.tau_all[k - i]
        return out if frac == 0 else (1 - frac) * out + frac * self.tau_all[k - i - 1]


def _window_samples(window_s: float, dt: float, polyorder: int) -> int:
    w = int(round(window_s / dt)) | 1                   # odd
    if w < polyorder + 2:
        raise ParameterError(f"window {window_s} s is {w} samples at dt = {dt:g} s: needs at least "
                             f"polyorder + 2 = {polyorder + 2}")
    return w


def uniform_segments(rec: Recording, window_s: float = DEFAULT_WINDOW_S,
                     polyorder: int = DEFAULT_POLYORDER) -> list[Recording]:
    """The recording cut at its gaps (a sample step off the median period by more than 0.1 %:
    missed or skipped states), keeping the pieces long enough for the filter (4 windows).

    Each piece is filtered on its own and the fit uses the rows of all; a recording with no
    piece long enough is refused, naming its largest gap."""
    t = rec.t
    if len(t) < 3:
        raise ParameterError(f"{rec.source}: the recording has {len(t)} samples")
    dts = np.diff(t)
    dt = float(np.median(dts))
    if not dt > 0:
        raise ParameterError(f"{rec.source}: time does not increase (median step {dt:g} s)")
    w = _window_samples(window_s, dt, polyorder)
    cuts = np.flatnonzero(np.abs(dts - dt) > 1e-3 * dt) + 1
    names = ("t", "q", "qd", "qm", "qmd", "lam", "tau")
    pieces = [Recording(*(getattr(rec, k)[a:b] for k in names), description=rec.description, source=rec.source)
              for a, b in zip([0, *cuts], [*cuts, len(t)]) if b - a >= 4 * w]
    if not pieces:
        k = int(np.argmax(np.abs(dts - dt)))
        gap = (f"; largest step {dts[k]:.6g} s at t = {t[k]:.6g} s against the median {dt:.6g} s"
               if len(cuts) else "")
        raise ParameterError(f"{rec.source}: no gap-free piece of at least {4 * w} samples (4 filter "
                             f"windows of {w}) in {len(t)} samples{gap}")
    return pieces


def filter_signals(rec: Recording, window_s: float = DEFAULT_WINDOW_S,
                   polyorder: int = DEFAULT_POLYORDER) -> Filtered:
    """Every signal through the same Savitzky–Golay filter; q̈, q̈_m its derivative of q̇, q̇_m."""
    t = rec.t
    if len(t) < 3:
        raise ParameterError(f"{rec.source}: the recording has {len(t)} samples")
    dts = np.diff(t)
    dt = float(np.median(dts))
    if dt <= 0 or np.max(np.abs(dts - dt)) > 1e-3 * dt:
        k = int(np.argmax(np.abs(dts - dt)))
        raise ParameterError(f"{rec.source}: not uniformly sampled (a step of {dts[k]:.6g} s at t = {t[k]:.6g} s "
                             f"against the median {dt:.6g} s): the filter needs one sample per period")
    if polyorder < 2:
        raise ParameterError(f"polyorder {polyorder}: needs ≥ 2 (the filter differentiates once)")
    w = _window_samples(window_s, dt, polyorder)
    h = w // 2
    if len(t) < 4 * w:
        raise ParameterError(f"{rec.source}: {len(t)} samples is too short for a {w}-sample window "
                             f"(needs ≥ {4 * w})")

    samples = slice(h, len(t) - h)

    def sg(x, deriv=0, trim=samples):
        return savgol_filter(x, w, polyorder, deriv=deriv, delta=dt, axis=0)[trim]

    # rotor block, per control period k: (3) integrated over [t_k, t_{k+1}) and divided by dt is
    # exact under the zero-order hold: J_m (q̇_m,k+1 − q̇_m,k)/dt + K mean(q_m − q) [+ B mean(q̇_m)]
    # = τ_{k−D}; the means of the smooth q_m − q and q̇_m by the trapezoid rule (error O(dt²)).
    per = slice(h + math.ceil(TORQUE_DELAYS[-1]), len(t) - 1 - h)
    d = rec.qm - rec.q
    tau = sg(rec.tau[:-1], trim=slice(None))
    return Filtered(t=t[samples], q=sg(rec.q), qd=sg(rec.qd), qdd=sg(rec.qd, 1), qm=sg(rec.qm),
                    lam=sg(rec.lam), t_period=0.5 * (t[:-1] + t[1:])[per],
                    qmdd_period=sg(np.diff(rec.qmd, axis=0) / dt, trim=per),
                    deflection_period=sg(0.5 * (d[:-1] + d[1:]), trim=per),
                    qmd_period=sg(0.5 * (rec.qmd[:-1] + rec.qmd[1:]), trim=per),
                    tau_all=tau, first_period=per.start,
                    window=w, polyorder=polyorder, dt=dt)


def _shift(x: np.ndarray, s: float) -> np.ndarray:
    """x delayed by s samples (linear interpolation between samples; the ends held)."""
    if s == 0:
        return x
    k = np.arange(len(x), dtype=float)
    return np.column_stack([np.interp(k - s, k, x[:, j]) for j in range(x.shape[1])])


# --------------------------------------------------------------------------- regressor
class Regressor:
    """The model's parts of (2), from its own symbolic expressions.

    ``Y`` is :meth:`FlexibleJointRobot.Y` at ``v = q̇``; ``A`` the constraint Jacobian. Both
    depend only on the robot description (lengths, gravity, surface), never on the masses,
    stiffness or rotor inertia held in ``p``; those slots are filled with ones so that
    ``ParamLayout.pack`` accepts the vector."""

    def __init__(self, description: dict):
        v = description
        self.n = n = len(v["joint_names"])
        self.robot = robot = FlexibleJointRobot(n, make_constraint(v["constraint.kind"]))
        self.m = robot.m
        ones = np.ones(n)
        self.p = robot.layout.pack(v["link_lengths"], v["gravity"], ones, ones, ones,
                                   robot.constraint.params_from_values(v))
        q, qd, qdd = cs.SX.sym("q", n), cs.SX.sym("qd", n), cs.SX.sym("qdd", n)
        Y = robot.Y(q, qd, qd, qdd, self.p)                                   # n × n
        A = robot.A(q, self.p)                                                # m × n
        self._rows = cs.Function("fjr_identify_rows", [q, qd, qdd], [cs.vec(Y), cs.vec(A)])

    def rows(self, q, qd, qdd) -> tuple[np.ndarray, np.ndarray]:
        """Y (N, n, n) with Y[k] φ = M q̈ + C q̇ + G at sample k, and A (N, m, n)."""
        N, n = len(q), self.n
        Yv, Av = self._rows.map(N)(q.T, qd.T, qdd.T)
        Y = np.asarray(Yv).T.reshape(N, n, n).transpose(0, 2, 1)            # cs.vec is column-major
        A = np.asarray(Av).T.reshape(N, n, self.m).transpose(0, 2, 1)
        return Y, A


def parameter_names(n: int, friction: bool) -> list[str]:
    names = [f"m_{i + 1}" for i in range(n)] + [f"k_{i + 1}" for i in range(n)] + [f"J_m{i + 1}" for i in range(n)]
    return names + ([f"b_{i + 1}" for i in range(n)] if friction else [])


def _units(n: int, friction: bool) -> list[str]:
    return ["kg"] * n + ["N·m/rad"] * n + ["kg·m²"] * n + (["N·m·s/rad"] * n if friction else [])


def _link_system(Y: np.ndarray, A: np.ndarray, f: Filtered, lam: np.ndarray, P: int):
    """(Φ, y) of eq. (2) from Y, A at the samples: (N, n, P) and y = A^T λ (N, n)."""
    N, n = Y.shape[:2]
    Phi = np.zeros((N, n, P))
    Phi[:, :, :n] = Y
    d = f.qm - f.q
    for i in range(n):
        Phi[:, i, n + i] = -d[:, i]
    return Phi, np.einsum("kji,kj->ki", A, lam)


def _rotor_system(f: Filtered, delay: float, n: int, P: int, friction: bool):
    """(Φ, y) of eq. (3) per control period, the torque of ``delay`` periods before."""
    N = len(f.t_period)
    Phi = np.zeros((N, n, P))
    for i in range(n):
        Phi[:, i, n + i] = f.deflection_period[:, i]
        Phi[:, i, 2 * n + i] = f.qmdd_period[:, i]
        if friction:
            Phi[:, i, 3 * n + i] = f.qmd_period[:, i]
    return Phi, f.tau_delayed(delay)


def _scan(shifts, make_system) -> tuple[float, dict]:
    """RMS residual of the least-squares fit of y(s) on Φ for every shift s; (best s, residuals).

    Φ does not depend on s (only the shifted signal on the right does), so one QR serves all."""
    Phi, _ = make_system(shifts[0])
    A = Phi.reshape(-1, Phi.shape[-1])
    Q, _ = np.linalg.qr(A[:, np.any(A != 0, axis=0)])
    res = {}
    for s in shifts:
        b = make_system(s)[1].reshape(-1)
        res[float(s)] = float(np.sqrt(np.mean((b - Q @ (Q.T @ b)) ** 2)))
    return min(res, key=res.get), res


# --------------------------------------------------------------------------- fit
@dataclass
class Estimate:
    """The identified parameters and the fit's figures."""

    names: list[str]
    units: list[str]
    values: np.ndarray
    std: np.ndarray                       # standard uncertainty
    condition: float                      # largest over smallest parameter contribution (module docstring)
    max_condition: float
    weak: list[str]                       # parameters in the weak directions (empty when well conditioned)
    n: int
    friction: bool
    torque_delay: float                   # command delay, control periods
    lambda_shift: float                   # samples
    torque_delay_residuals: dict          # delay → RMS residual of (3) (N·m)
    lambda_shift_residuals: dict          # shift → RMS residual of (2) (N·m)
    residual_rms: dict                    # "link i" / "rotor i" → RMS residual (N·m)
    residual_relative: dict               # the same over the RMS of that equation's right side
    samples: int
    segments: int                         # uniformly sampled pieces of the recording used
    window: int                           # filter window, samples
    polyorder: int
    dt: float
    seconds: float                        # wall time of the identification
    cpu_seconds: float                    # its CPU time (the figure to read on a shared host)
    source: str = ""
    joint_names: list = field(default_factory=list)

    def _slice(self, k):
        return self.values[k * self.n:(k + 1) * self.n]

    @property
    def masses(self):
        return self._slice(0)

    @property
    def stiffness(self):
        return self._slice(1)

    @property
    def rotor_inertia(self):
        return self._slice(2)

    @property
    def friction_coefficients(self):
        return self._slice(3) if self.friction else None

    def table(self) -> str:
        rows = [f"{'parameter':<10} {'estimate':>12} {'std. unc.':>11} {'rel.':>8}  unit"]
        for name, v, s, u in zip(self.names, self.values, self.std, self.units):
            rel = f"{abs(s / v):8.2%}" if v != 0 else f"{'—':>8}"
            mark = "  ← weakly excited" if name in self.weak else ""
            rows.append(f"{name:<10} {v:>12.6g} {s:>11.3g} {rel}  {u}{mark}")
        pieces = f" in {self.segments} gap-free pieces" if self.segments > 1 else ""
        rows.append(f"condition number {self.condition:.3g} (limit {self.max_condition:.3g}); "
                    f"{self.samples} samples at {1 / self.dt:g} Hz{pieces}, Savitzky–Golay {self.window} samples "
                    f"order {self.polyorder}")
        res = self.torque_delay_residuals
        shown = {d: r for d, r in res.items() if d == int(d) or d == self.torque_delay}
        rows.append(f"command delay {self.torque_delay:g} periods (residual of (3) by delay: "
                    + ", ".join(f"{s:g}: {r:.3g}" for s, r in shown.items()) + " N·m)")
        rows.append(f"λ delay {self.lambda_shift:g} samples (residual of (2) by delay: "
                    + ", ".join(f"{s:g}: {r:.3g}" for s, r in self.lambda_shift_residuals.items()) + " N·m)")
        rows.append("RMS residual: " + ", ".join(f"{k} {v:.3g} N·m ({self.residual_relative[k]:.2g} of its side)"
                                                 for k, v in self.residual_rms.items())
                    + f"; identified in {self.seconds:.2f} s ({self.cpu_seconds:.2f} s CPU)")
        return "\n".join(rows)

    def to_dict(self) -> dict:
        return {"source": self.source, "parameters": {
            nm: {"value": float(v), "std": float(s), "unit": u}
            for nm, v, s, u in zip(self.names, self.values, self.std, self.units)},
            "link_mass_estimates": [float(x) for x in self.masses],
            "joint_stiffness": [float(x) for x in self.stiffness],
            "rotor_inertia": [float(x) for x in self.rotor_inertia],
            "rotor_viscous_friction": None if not self.friction else [float(x) for x in self.friction_coefficients],
            "condition_number": float(self.condition), "max_condition": float(self.max_condition),
            "weakly_excited": list(self.weak), "torque_delay_periods": self.torque_delay,
            "lambda_shift_samples": self.lambda_shift,
            "torque_delay_residuals_Nm": {str(k): v for k, v in self.torque_delay_residuals.items()},
            "lambda_shift_residuals_Nm": {str(k): v for k, v in self.lambda_shift_residuals.items()},
            "residual_rms_Nm": self.residual_rms, "residual_relative": self.residual_relative,
            "samples": self.samples, "segments": self.segments, "window_samples": self.window,
            "polyorder": self.polyorder, "sample_period_s": self.dt, "identify_time_s": self.seconds,
            "identify_cpu_s": self.cpu_seconds}

    def yaml(self) -> str:
        """A ROS 2 parameter file with the controller's estimates (give it after the main file)."""
        def vec(x):
            return "[" + ", ".join(f"{float(v):.6g}" for v in x) + "]"

        def unc(k):
            return ", ".join(f"{self.std[k * self.n + i]:.3g}" for i in range(self.n))

        lines = [f"# fjr-identify from {self.source or 'a recording'}: condition number {self.condition:.3g},",
                 f"# {self.samples} samples; standard uncertainties in the comments. Give this file after the",
                 "# main one: --params-file config/<robot>.yaml --params-file <this file>.",
                 "/**/controller:", "  ros__parameters:",
                 f"    link_mass_estimates: {vec(self.masses)}    # ± {unc(0)} kg",
                 f"    joint_stiffness: {vec(self.stiffness)}    # ± {unc(1)} N·m/rad",
                 f"    rotor_inertia: {vec(self.rotor_inertia)}    # ± {unc(2)} kg·m²"]
        if self.friction:
            lines.append(f"    # rotor viscous friction b (not a controller parameter): "
                         f"{vec(self.friction_coefficients)} ± {unc(3)} N·m·s/rad")
        return "\n".join(lines) + "\n"


def _solve(A: np.ndarray, b: np.ndarray):
    """Least squares with columns scaled to unit norm: (x, covariance/s², singular values, V)."""
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    As = A / scale
    U, S, Vt = np.linalg.svd(As, full_matrices=False)
    Sinv = np.where(S > S[0] * 1e-14, 1.0 / np.where(S > 0, S, 1.0), 0.0)
    xs = Vt.T @ (Sinv * (U.T @ b))
    cov_s = (Vt.T * Sinv**2) @ Vt
    return xs / scale, cov_s / np.outer(scale, scale), S, Vt


def identify(rec: Recording, *, window_s: float = DEFAULT_WINDOW_S, polyorder: int = DEFAULT_POLYORDER,
             friction: bool = False, torque_delay: int | str = "auto", lambda_shift: float | str = 0.0,
             max_condition: float = DEFAULT_MAX_CONDITION, skip_s: float = 0.0,
             check: bool = True) -> Estimate:
    """Identify φ, K, J_m (and B with ``friction``) from a recording (module docstring).

    ``skip_s`` drops the first seconds (a start transient the model does not hold, e.g. a
    safe torque). Raises :class:`PoorExcitation` when the condition number exceeds
    ``max_condition`` (unless ``check`` is false)."""
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    if skip_s > 0:
        keep = rec.t >= rec.t[0] + skip_s
        rec = Recording(*(getattr(rec, k)[keep] for k in ("t", "q", "qd", "qm", "qmd", "lam", "tau")),
                        description=rec.description, source=rec.source)
    fs = [filter_signals(seg, window_s, polyorder) for seg in uniform_segments(rec, window_s, polyorder)]
    reg = Regressor(rec.description)
    n = reg.n
    P = 4 * n if friction else 3 * n

    def rotor_system(D):
        parts = [_rotor_system(f, D, n, P, friction) for f in fs]
        return np.concatenate([a for a, _ in parts]), np.concatenate([y for _, y in parts])

    # alignment: the delay of the recorded torque (ZOH, command delay) and of λ, by residual
    best, tau_res = _scan(TORQUE_DELAYS, rotor_system)
    if torque_delay == "auto":
        torque_delay = best
    elif not 0 <= float(torque_delay) <= TORQUE_DELAYS[-1]:
        raise ParameterError(f"torque delay {torque_delay!r}: expected 'auto' or 0 … {TORQUE_DELAYS[-1]:g} periods")
    rows = [reg.rows(f.q, f.qd, f.qdd) for f in fs]

    def link_system(s):
        parts = [_link_system(Y, A_rows, f, _shift(f.lam, s), P) for (Y, A_rows), f in zip(rows, fs)]
        return np.concatenate([a for a, _ in parts]), np.concatenate([y for _, y in parts])

    best, lam_res = _scan(LAMBDA_SHIFTS, link_system)
    lambda_shift = best if lambda_shift == "auto" else float(lambda_shift)
    Phi_l, y_l = link_system(lambda_shift)
    Phi_r, y_r = rotor_system(torque_delay)
    # groups: link i (N rows each, the samples), rotor i (the periods): 2n; pass 1 unweighted,
    # pass 2 weighted by 1/σ_group
    blocks = [(Phi_l[:, i], y_l[:, i]) for i in range(n)] + [(Phi_r[:, i], y_r[:, i]) for i in range(n)]
    A = np.concatenate([a for a, _ in blocks])
    b = np.concatenate([y for _, y in blocks])
    ends = np.cumsum([0] + [len(y) for _, y in blocks])
    x, _, _, _ = _solve(A, b)
    r = b - A @ x
    sig = np.array([np.sqrt(np.mean(r[ends[g]:ends[g + 1]] ** 2)) for g in range(2 * n)])
    floor = 1e-12 * max(float(np.sqrt(np.mean(b**2))), 1e-300)
    w = np.repeat(1.0 / np.maximum(sig, floor), np.diff(ends))
    Aw = A * w[:, None]
    bw = b * w
    x, cov1, _, _ = _solve(Aw, bw)
    rw = bw - Aw @ x
    s2 = float(rw @ rw) / max(len(bw) - P, 1)
    std = np.sqrt(np.maximum(np.diag(cov1), 0.0) * s2)
    # excitation: the columns of φ, K, J_m (unweighted: both blocks are in N·m) times the estimates,
    # i.e. what each parameter contributes to the torques; its condition number, and the parameters
    # of the weak directions
    C = A[:, :3 * n] * np.abs(x[:3 * n])
    S, Vt = np.linalg.svd(C, full_matrices=False)[1:]
    cond = float(S[0] / S[-1]) if S[-1] > 0 else float("inf")
    names = parameter_names(n, friction)
    weak: list[str] = []
    if not cond <= max_condition:
        for sv, v in zip(S, Vt):
            if sv > 0 and S[0] / sv <= max_condition:
                continue
            big = np.abs(v) >= 0.5 * np.max(np.abs(v))
            weak += [nm for nm, bg in zip(names, big) if bg and nm not in weak]
        weak.sort(key=names.index)
    r = b - A @ x
    groups = [f"link {i + 1}" for i in range(n)] + [f"rotor {i + 1}" for i in range(n)]
    est = Estimate(names=names, units=_units(n, friction), values=x, std=std, condition=cond,
                   max_condition=float(max_condition), weak=weak, n=n, friction=friction,
                   torque_delay=float(torque_delay), lambda_shift=float(lambda_shift),
                   torque_delay_residuals=tau_res, lambda_shift_residuals=lam_res,
                   residual_rms={g: float(np.sqrt(np.mean(r[ends[j]:ends[j + 1]] ** 2)))
                                 for j, g in enumerate(groups)},
                   residual_relative={g: float(np.sqrt(np.mean(r[ends[j]:ends[j + 1]] ** 2)
                                                       / max(np.mean(b[ends[j]:ends[j + 1]] ** 2), 1e-300)))
                                      for j, g in enumerate(groups)},
                   samples=sum(len(f.t) for f in fs), segments=len(fs), window=fs[0].window,
                   polyorder=polyorder, dt=fs[0].dt,
                   seconds=time.perf_counter() - t_wall, cpu_seconds=time.process_time() - t_cpu, source=rec.source,
                   joint_names=list(rec.description["joint_names"]))
    if check and weak:
        raise PoorExcitation(
            f"{rec.source or 'recording'}: the recording does not excite {', '.join(weak)}: condition number "
            f"{cond:.3g} > {max_condition:.3g} (each parameter's contribution to the torques). Record a "
            "trajectory that moves every joint and varies the force (config/excitation.yaml), or raise "
            "--max-condition.", est)
    return est


# --------------------------------------------------------------------------- prediction
def predict_torque(rec: Recording, est: Estimate) -> tuple[np.ndarray, np.ndarray]:
    """(predicted, measured) torque of (3) on a recording, per control period, filtered as in the
    fit: τ̂ = J_m q̈_m + K (q_m − q) [+ B q̇_m] against the recorded τ of ``est.torque_delay``
    periods before (the gap-free pieces one after the other)."""
    hat, meas = [], []
    for seg in uniform_segments(rec, est.window * est.dt, est.polyorder):
        f = filter_signals(seg, est.window * est.dt, est.polyorder)
        if f.window != est.window:
            raise ParameterError(f"{rec.source}: sampled at {1 / f.dt:g} Hz, the estimate at {1 / est.dt:g} Hz")
        tau_hat = est.rotor_inertia * f.qmdd_period + est.stiffness * f.deflection_period
        if est.friction:
            tau_hat = tau_hat + est.friction_coefficients * f.qmd_period
        hat.append(tau_hat)
        meas.append(f.tau_delayed(est.torque_delay))
    return np.concatenate(hat), np.concatenate(meas)


def torque_prediction_error(rec: Recording, est: Estimate) -> np.ndarray:
    """Per joint: RMS(τ̂ − τ) / RMS(τ) on ``rec`` (a run the estimate was not fitted on)."""
    tau_hat, tau = predict_torque(rec, est)
    return np.sqrt(np.mean((tau_hat - tau) ** 2, axis=0)) / np.sqrt(np.mean(tau**2, axis=0))


# --------------------------------------------------------------------------- command line
def _delay_arg(s: str):
    if s == "auto":
        return s
    try:
        return float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or a number of periods, got {s!r}") from None


def _shift_arg(s: str):
    if s == "auto":
        return s
    try:
        return float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or a number of samples, got {s!r}") from None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="fjr-identify", description=__doc__.split("\n\n")[0].strip("`"))
    ap.add_argument("recording", help="run data (.npz from fjr-sim) or a recorder's bag (.mcap or its folder)")
    ap.add_argument("--config", help="the parameter file the run used (needed for a bag; for run data it "
                    "replaces the robot description of the file's metadata)")
    ap.add_argument("--out", help="write the controller's estimates to this ROS 2 parameter file")
    ap.add_argument("--json", help="write every figure of the fit to this JSON file")
    ap.add_argument("--window-s", type=float, default=DEFAULT_WINDOW_S,
                    help=f"Savitzky–Golay window in seconds (default {DEFAULT_WINDOW_S})")
    ap.add_argument("--polyorder", type=int, default=DEFAULT_POLYORDER,
                    help=f"Savitzky–Golay polynomial order (default {DEFAULT_POLYORDER})")
    ap.add_argument("--friction", action="store_true", help="also fit a viscous rotor friction b q̇_m in (3)")
    ap.add_argument("--torque-delay", type=_delay_arg, default="auto",
                    help="periods between a state and the period its recorded command was applied over "
                         "(0 lockstep, 1 a realtime plant), or 'auto' (default: the smallest residual of 0–3)")
    ap.add_argument("--lambda-shift", type=_shift_arg, default=0.0,
                    help="delay of the recorded λ in samples, or 'auto' (of −1 … 1); default 0: λ belongs "
                         "to its own state")
    ap.add_argument("--skip-s", type=float, default=0.0, help="drop the first seconds of the recording")
    ap.add_argument("--max-condition", type=float, default=DEFAULT_MAX_CONDITION,
                    help=f"refuse a fit whose condition number is above this (default {DEFAULT_MAX_CONDITION:g})")
    a = ap.parse_args(argv)
    if a.window_s <= 0 or a.skip_s < 0 or a.max_condition < 1:
        ap.error("--window-s must be > 0, --skip-s ≥ 0 and --max-condition ≥ 1")
    try:
        rec = load_recording(a.recording, a.config)
        est = identify(rec, window_s=a.window_s, polyorder=a.polyorder, friction=a.friction,
                       torque_delay=a.torque_delay, lambda_shift=a.lambda_shift,
                       max_condition=a.max_condition, skip_s=a.skip_s)
    except PoorExcitation as e:
        print(e.estimate.table())
        print(f"fjr-identify: {e}", file=sys.stderr)
        return 1
    except ParameterError as e:
        print(f"fjr-identify: {e}", file=sys.stderr)
        return 2
    print(est.table())
    for path, text in ((a.out, est.yaml()), (a.json, json.dumps(est.to_dict(), indent=2) + "\n")):
        if path:
            try:
                Path(path).parent.mkdir(parents=True, exist_ok=True)
                Path(path).write_text(text)
            except OSError as e:
                print(f"fjr-identify: {path}: cannot write: {e.strerror}", file=sys.stderr)
                return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

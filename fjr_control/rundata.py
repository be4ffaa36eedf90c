"""A closed-loop run's data: one format for offline runs, ROS runs and the figures.

``RunData`` holds preallocated arrays (one row per control sample) and metadata;
``save``/``load`` use ``.npz`` (arrays) — the metadata travels as a JSON string
inside it. ``summary`` computes the figures of ``summary.json``:

    mode, control_rate_hz, duration_s, and for the windows [0,10], [2,10], [5,10] s
    (clipped to the run): max_abs_position_error_rad, rms_position_error_rad,
    max_abs_force_error_N, rms_force_error_N, peak_abs_torque_Nm,
    torque_total_variation_Nm_per_s (per joint); plus max_constraint_residual,
    refused_messages, deadline_misses.

Errors are against the **task** references (the paper's q2d, λd), not the start
blend: e_p = q2d_task − q2, λ̃ = λd_task − λ; λ̃ over the rows whose force was recorded.

The law's internals may come at a lower rate than the samples (a ROS run's controller
state is decimated in realtime): :meth:`RunData.set_law` keeps them as a table of their
own (:data:`LAW_FIELDS`, its own times, no NaN), and :meth:`RunData.law` returns that
table's column — or, for a run without one (fjr-sim), the sample rows where it is finite.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["RunData", "FIELDS", "LAW_FIELDS", "summary", "WINDOWS"]

# name → columns: "n" joints, "k" independent joints, "m" constraint rows, or an int
FIELDS = {
    "t": 1,
    "q": "n", "qd": "n", "qm": "n", "qmd": "n",
    "lam": "m", "lamd": "m", "lamd_task": "m",
    "q2": "k", "q2dot": "k", "q2d": "k", "q2d_dot": "k", "q2d_task": "k", "q2d_dot_task": "k",
    "e_lam": "m", "s": "n", "z1_tilde": "n", "z2_tilde": "n", "rho": 1, "V3": 1,
    "tau_raw": "n", "tau": "n",
    "x_ee": 2, "force": 2, "sigma": "m", "sigma_dot": "m",
    "compute_time_s": 1,
    "phi_hat": "n",        # the adapted link masses (option adaptation; NaN when off)
}

# The law's own outputs, as the controller reports them (its state message)
LAW_FIELDS = ("t", "lamd", "q2d", "q2d_dot", "e_lam", "s", "z1_tilde", "z2_tilde", "rho", "V3", "tau_raw", "tau",
              "compute_time_s")
_SCALAR = ("t", "rho", "V3", "compute_time_s")

WINDOWS = ((0.0, 10.0), (2.0, 10.0), (5.0, 10.0))


class RunData:
    def __init__(self, n: int, m: int, capacity: int, meta: dict | None = None):
        self.n, self.m, self.k = n, m, n - m
        self.meta = dict(meta or {})
        self.size = 0
        dims = {"n": n, "m": m, "k": n - m}
        self.arrays = {name: np.full((capacity, dims.get(c, c) if isinstance(c, str) else c), np.nan)
                       for name, c in FIELDS.items()}
        self.law_arrays: dict[str, np.ndarray] = {}     # LAW_FIELDS at the law's own times (set_law)

    def append(self, **row) -> None:
        i = self.size
        if i >= len(self.arrays["t"]):
            for name, a in self.arrays.items():
                self.arrays[name] = np.concatenate([a, np.full_like(a, np.nan)])
        for name, value in row.items():
            self.arrays[name][i] = value
        self.size = i + 1

    def __getitem__(self, name: str) -> np.ndarray:
        a = self.arrays[name][: self.size]
        return a[:, 0] if a.shape[1] == 1 and name in _SCALAR else a

    def set_law(self, **arrays) -> None:
        """The law's outputs at their own times: every name of LAW_FIELDS, one row each, no NaN
        in ``t``; arrays of the same length."""
        missing = set(LAW_FIELDS) - set(arrays)
        if missing:
            raise ValueError(f"set_law: missing {sorted(missing)}")
        rows = {k: len(np.asarray(v)) for k, v in arrays.items()}
        if len(set(rows.values())) > 1:
            raise ValueError(f"set_law: columns of different lengths {rows}")
        self.law_arrays = {}
        for k in LAW_FIELDS:
            a = np.asarray(arrays[k], float)
            self.law_arrays[k] = a.reshape(rows[k], -1) if rows[k] else a.reshape(0, a.shape[-1] if a.ndim == 2 else 1)

    def law(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(times, values) of one of the law's outputs, rows without NaN: from the law's own
        table if the run has one, else from the sample rows where ``name`` is finite."""
        if self.law_arrays:
            t, a = self.law_arrays["t"][:, 0], self.law_arrays[name]
        else:
            t, a = self["t"], self.arrays[name][: self.size]
        ok = np.isfinite(t) & np.isfinite(a).all(axis=1)
        return t[ok], (a[ok, 0] if a.shape[1] == 1 and name in _SCALAR else a[ok])

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, __meta__=json.dumps(self.meta),
                            **{k: v[: self.size] for k, v in self.arrays.items()},
                            **{f"law.{k}": v for k, v in self.law_arrays.items()})
        return path

    @classmethod
    def load(cls, path: str | Path) -> "RunData":
        with np.load(path) as z:
            meta = json.loads(str(z["__meta__"]))
            arrays = {k: z[k] for k in z.files if k != "__meta__" and not k.startswith("law.")}
            law = {k[4:]: z[k] for k in z.files if k.startswith("law.")}
        n = arrays["q"].shape[1]
        m = arrays["lam"].shape[1]
        rd = cls(n, m, 1, meta)
        rd.arrays = arrays
        rd.law_arrays = law
        rd.size = len(arrays["t"])
        return rd


def summary(rd: RunData, *, mode: str, control_rate_hz: float, refused_messages: int = 0,
            deadline_misses: int = 0, extra: dict | None = None, windows=WINDOWS) -> dict:
    t = rd["t"]
    e_p = rd["q2d_task"] - rd["q2"]
    e_lam = rd["lamd_task"] - rd["lam"]
    tau = rd["tau"]
    measured = np.isfinite(rd["force"]).all(axis=1)     # rows whose force was recorded (a ROS run may lose one)
    out = {"mode": mode, "control_rate_hz": float(control_rate_hz),
           "duration_s": float(t[-1] - t[0]) if len(t) else 0.0, "samples": int(len(t))}
    for lo, hi in windows:
        sel = (t >= lo - 1e-9) & (t <= hi + 1e-9)
        key = f"[{lo:g},{hi:g}]"
        if not np.any(sel):
            out[key] = None
            continue
        ts = t[sel]
        fsel = sel & measured
        span = max(ts[-1] - ts[0], 1e-12)
        tv = np.abs(np.diff(tau[sel], axis=0)).sum(axis=0) / span if sel.sum() > 1 else np.zeros(rd.n)
        out[key] = {
            "max_abs_position_error_rad": float(np.max(np.abs(e_p[sel]))),
            "rms_position_error_rad": float(np.sqrt(np.mean(e_p[sel] ** 2))),
            "max_abs_force_error_N": float(np.max(np.abs(e_lam[fsel]))) if fsel.any() else None,
            "rms_force_error_N": float(np.sqrt(np.mean(e_lam[fsel] ** 2))) if fsel.any() else None,
            "peak_abs_torque_Nm": float(np.max(np.abs(tau[sel]))),
            "torque_total_variation_Nm_per_s": [float(x) for x in tv],
        }
    sig = rd["sigma"]
    out["max_constraint_residual"] = float(np.nanmax(np.abs(sig))) if sig.size else None
    out["refused_messages"] = int(refused_messages)
    out["deadline_misses"] = int(deadline_misses)
    if extra:
        out.update(extra)
    return out

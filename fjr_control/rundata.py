"""A closed-loop run's data: one format for offline runs, ROS runs and the figures.

``RunData`` holds preallocated arrays (one row per control sample) and metadata;
``save``/``load`` use ``.npz`` (arrays) — the metadata travels as a JSON string
inside it. ``summary`` computes the figures every run reports in ``summary.json``:

    mode, control_rate_hz, duration_s, and for the windows [0,10], [2,10], [5,10] s
    (clipped to the run): max_abs_position_error_rad, rms_position_error_rad,
    max_abs_force_error_N, rms_force_error_N, peak_abs_torque_Nm,
    torque_total_variation_Nm_per_s (per joint); plus max_constraint_residual,
    refused_messages, deadline_misses.

Errors are against the **task** references (the paper's q2d, λd), not the start
blend: e_p = q2d_task − q2, λ̃ = λd_task − λ.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["RunData", "FIELDS", "summary", "WINDOWS"]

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

WINDOWS = ((0.0, 10.0), (2.0, 10.0), (5.0, 10.0))


class RunData:
    def __init__(self, n: int, m: int, capacity: int, meta: dict | None = None):
        self.n, self.m, self.k = n, m, n - m
        self.meta = dict(meta or {})
        self.size = 0
        dims = {"n": n, "m": m, "k": n - m}
        self.arrays = {name: np.full((capacity, dims.get(c, c) if isinstance(c, str) else c), np.nan)
                       for name, c in FIELDS.items()}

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
        return a[:, 0] if a.shape[1] == 1 and name in ("t", "rho", "V3", "compute_time_s") else a

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, __meta__=json.dumps(self.meta),
                            **{k: v[: self.size] for k, v in self.arrays.items()})
        return path

    @classmethod
    def load(cls, path: str | Path) -> "RunData":
        with np.load(path) as z:
            meta = json.loads(str(z["__meta__"]))
            arrays = {k: z[k] for k in z.files if k != "__meta__"}
        n = arrays["q"].shape[1]
        m = arrays["lam"].shape[1]
        rd = cls(n, m, 1, meta)
        rd.arrays = arrays
        rd.size = len(arrays["t"])
        return rd


def summary(rd: RunData, *, mode: str, control_rate_hz: float, refused_messages: int = 0,
            deadline_misses: int = 0, extra: dict | None = None, windows=WINDOWS) -> dict:
    t = rd["t"]
    e_p = rd["q2d_task"] - rd["q2"]
    e_lam = rd["lamd_task"] - rd["lam"]
    tau = rd["tau"]
    out = {"mode": mode, "control_rate_hz": float(control_rate_hz),
           "duration_s": float(t[-1] - t[0]) if len(t) else 0.0, "samples": int(len(t))}
    for lo, hi in windows:
        sel = (t >= lo - 1e-9) & (t <= hi + 1e-9)
        key = f"[{lo:g},{hi:g}]"
        if not np.any(sel):
            out[key] = None
            continue
        ts = t[sel]
        span = max(ts[-1] - ts[0], 1e-12)
        tv = np.abs(np.diff(tau[sel], axis=0)).sum(axis=0) / span if sel.sum() > 1 else np.zeros(rd.n)
        out[key] = {
            "max_abs_position_error_rad": float(np.max(np.abs(e_p[sel]))),
            "rms_position_error_rad": float(np.sqrt(np.mean(e_p[sel] ** 2))),
            "max_abs_force_error_N": float(np.max(np.abs(e_lam[sel]))),
            "rms_force_error_N": float(np.sqrt(np.mean(e_lam[sel] ** 2))),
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

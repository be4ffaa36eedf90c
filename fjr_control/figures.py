"""``fjr-figures``: PNG figures of a run, analogous to the paper's Figs. 2–5.

    fjr-figures out/paper_sampled.npz -o out/figures

:func:`make_figures` writes the five PNGs named in :data:`FIGURES` from a
:class:`fjr_control.rundata.RunData` file (``.npz``), against the **task** references (not the
start blend); :func:`main` is the command line. Matplotlib's Agg backend: no display needed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from fjr_common.extras import EXIT_MISSING_EXTRA, MissingExtra, require

from .rundata import RunData

try:                                  # the 'viz' extra: `pip install .` alone has no matplotlib
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ModuleNotFoundError:           # make_figures() raises MissingExtra, main() says which extra
    plt = None

__all__ = ["make_figures", "main", "FIGURES"]

FIGURES = ("fig2_joint_position.png", "fig3_joint_velocity.png", "fig4_constraint_force.png",
           "fig5_joint_torques.png", "fig_errors.png")


def _names(rd: RunData):
    meta = rd.meta
    joints = list(meta.get("joint_names", [f"joint {i + 1}" for i in range(rd.n)]))
    rotors = list(meta.get("rotor_joint_names", [f"{j} rotor" for j in joints]))
    ind = meta.get("independent_joints")
    if ind is None:
        dep = meta.get("constraint.dependent_joints", list(range(rd.m)))
        ind = [i for i in range(rd.n) if i not in dep]
    return joints, rotors, [joints[i] for i in ind]


def _clip_start_transient(ax, t, y, t_from: float = 1.0, ratio: float = 3.0) -> None:
    """If the start transient (t < t_from) is more than ``ratio`` × larger than the rest,
    limit the y axis to the rest (+20 %) and say so on the plot, so the steady behaviour
    stays readable; the peak is written in the corner."""
    y = np.asarray(y, float).reshape(len(t), -1)
    late = t >= min(t_from, t[-1] / 2 if len(t) else 0.0)
    if not late.any() or not np.isfinite(y).any():
        return
    lo, hi = np.nanmin(y[late]), np.nanmax(y[late])
    peak = np.nanmax(np.abs(y))
    span = max(hi - lo, 1e-12)
    if peak <= ratio * max(abs(lo), abs(hi), span):
        return
    ax.set_ylim(lo - 0.2 * span, hi + 0.2 * span)
    k = np.unravel_index(np.nanargmax(np.abs(y)), y.shape)[0]
    ax.text(0.01, 0.97, f"clipped: peak {y.flat[np.nanargmax(np.abs(y))]:.3g} at t = {t[k]:.3g} s",
            transform=ax.transAxes, va="top", fontsize=7, color="0.3")


def _blend_differs(t, ref, t_law, law) -> bool:
    """Does the law's (blended) reference, at its own times, differ from the task's?"""
    if not len(t_law) or not len(t):
        return False
    at = np.interp(t_law, t, ref)
    return np.nanmax(np.abs(at - law), initial=0.0) > 1e-9


def _head(rd: RunData, t_max: float) -> RunData:
    """The rows up to t_max (and one past it), the law's too: what the time axis shows."""
    t = rd["t"]
    if not len(t) or t[-1] <= t_max:
        return rd
    head = RunData(rd.n, rd.m, 1, rd.meta)
    k = min(int(np.searchsorted(t, t_max, side="right")) + 1, rd.size)
    head.arrays = {name: a[:k] for name, a in rd.arrays.items()}
    head.size = k
    if rd.law_arrays:
        lt = rd.law_arrays["t"][:, 0]
        j = min(int(np.searchsorted(lt, t_max, side="right")) + 1, len(lt))
        head.law_arrays = {name: a[:j] for name, a in rd.law_arrays.items()}
    return head


def make_figures(run, out_dir: str | Path, *, t_max: float = 10.0, dpi: int = 120) -> list[Path]:
    """Write the five PNGs of ``run`` (a RunData or the path of its .npz) into ``out_dir``.

    =========================  ===================================================================
    fig2_joint_position.png    independent joint angle q2 (the shoulder) and the task reference q2d
    fig3_joint_velocity.png    its velocity q̇2 and q̇2d
    fig4_constraint_force.png  constraint force λ and the task reference λd
    fig5_joint_torques.png     the commanded rotor torques τ
    fig_errors.png             e_p = q2d − q2, λ̃ = λd − λ, z̃1, z̃2, and V3 (log scale)
    =========================  ===================================================================

    The law's outputs (its blended references, z̃1, z̃2, V3) are drawn at their own times
    (RunData.law: a ROS run's controller state may come at a lower rate than the samples).

    References and errors are the **task** references (the paper's q2d = π(1/4 + sin(πt)/24),
    λd = 5 + sin(πt)), not the start blend, as in ``rundata.summary``; where the law's
    (blended) reference differs it is drawn dotted. Time axis 0 – ``t_max`` (10 s as in the
    paper; ``--t-max``).
    """
    require("fjr-figures", "plotting", "viz", ["matplotlib"])
    rd = _head(run if isinstance(run, RunData) else RunData.load(run), t_max)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    joints, rotors, ind = _names(rd)
    t = rd["t"]
    paths = []

    def finish(fig, ax_list, name):
        for ax in ax_list:
            ax.set_xlim(0.0, t_max)
            ax.grid(True, alpha=0.3)
        ax_list[-1].set_xlabel("time (s)")
        p = out / name
        fig.savefig(p, dpi=dpi)
        plt.close(fig)
        paths.append(p)

    # Fig. 2 / Fig. 3: independent joint(s) against the task reference
    for name, meas, ref, (t_law, law_ref), ylabel in (
            (FIGURES[0], rd["q2"], rd["q2d_task"], rd.law("q2d"), "angle (rad)"),
            (FIGURES[1], rd["q2dot"], rd["q2d_dot_task"], rd.law("q2d_dot"), "velocity (rad/s)")):
        fig, ax = plt.subplots(figsize=(6.4, 3.6), layout="constrained")
        sym = "q" if name == FIGURES[0] else "q̇"
        for i, j in enumerate(ind):
            ax.plot(t, meas[:, i], label=f"{sym}2 ({j})")
            ax.plot(t, ref[:, i], "--", label=f"{sym}2d ({j}), task")
            if _blend_differs(t, ref[:, i], t_law, law_ref[:, i]):
                ax.plot(t_law, law_ref[:, i], ":", label=f"{sym}2d ({j}), law (start blend)")
        ax.set_ylabel(ylabel)
        ax.set_title(("Joint position" if name == FIGURES[0] else "Joint velocity") + " and reference")
        ax.legend(loc="best", fontsize=8)
        finish(fig, [ax], name)

    # Fig. 4: constraint force
    fig, ax = plt.subplots(figsize=(6.4, 3.6), layout="constrained")
    t_law, lamd = rd.law("lamd")
    for i in range(rd.m):
        ax.plot(t, rd["lam"][:, i], label=f"λ{'' if rd.m == 1 else i}")
        ax.plot(t, rd["lamd_task"][:, i], "--", label=f"λd{'' if rd.m == 1 else i}, task")
        if _blend_differs(t, rd["lamd_task"][:, i], t_law, lamd[:, i]):
            ax.plot(t_law, lamd[:, i], ":", label="λd, law (start blend)")
    ax.set_ylabel("force (N)")
    ax.set_title("Constraint force and reference")
    ax.legend(loc="best", fontsize=8)
    finish(fig, [ax], FIGURES[2])

    # Fig. 5: torques
    fig, ax = plt.subplots(figsize=(6.4, 3.6), layout="constrained")
    for i, r in enumerate(rotors):
        ax.plot(t, rd["tau"][:, i], label=f"τ{i + 1} ({r})")
    _clip_start_transient(ax, t, rd["tau"])
    ax.set_ylabel("torque (N·m)")
    ax.set_title("Joint (rotor) torques")
    ax.legend(loc="best", fontsize=8)
    finish(fig, [ax], FIGURES[3])

    # Errors
    fig, axes = plt.subplots(5, 1, figsize=(6.4, 9.0), sharex=True, layout="constrained")
    e_p = rd["q2d_task"] - rd["q2"]
    e_lam = rd["lamd_task"] - rd["lam"]
    for i, j in enumerate(ind):
        axes[0].plot(t, e_p[:, i], label=j)
    axes[0].set_ylabel("e_p (rad)")
    for i in range(rd.m):
        axes[1].plot(t, e_lam[:, i], label=f"row {i}")
    axes[1].set_ylabel("λ̃ (N)")
    _clip_start_transient(axes[0], t, e_p)
    _clip_start_transient(axes[1], t, e_lam)
    for k, key, lab in ((2, "z1_tilde", "z̃1"), (3, "z2_tilde", "z̃2")):
        t_law, z = rd.law(key)
        for i, j in enumerate(joints):
            axes[k].plot(t_law, z[:, i], label=j)
        axes[k].set_ylabel(lab)
        _clip_start_transient(axes[k], t_law, z)
    t_law, v3 = rd.law("V3")
    pos = np.where(v3 > 0, v3, np.nan)
    axes[4].semilogy(t_law, pos)
    axes[4].set_ylabel("V3")
    for ax in axes[:4]:
        ax.legend(loc="upper right", fontsize=7)
    axes[0].set_title("Errors against the task references")
    finish(fig, list(axes), FIGURES[4])
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="fjr-figures", description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="RunData file (.npz) written by fjr-sim or the ROS run")
    ap.add_argument("-o", "--out", default=None, help="output folder (default: the run's folder)")
    ap.add_argument("--t-max", type=float, default=10.0, help="end of the time axis, s (paper: 10)")
    a = ap.parse_args(argv)
    try:
        paths = make_figures(a.run, a.out or Path(a.run).parent, t_max=a.t_max)
    except MissingExtra as e:
        print(e, file=sys.stderr)
        return EXIT_MISSING_EXTRA
    except (OSError, KeyError, ValueError) as e:
        print(f"fjr-figures: {a.run}: {e}", file=sys.stderr)
        return 1
    for p in paths:
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())

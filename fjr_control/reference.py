"""Desired trajectories q2d(t), λd(t) (paper §4) and the start blend (ours, not in the paper).

Paper §4: ``q2d = π(1/4 + sin(πt)/24)``, ``λd = 5 + sin(πt)``. :func:`references` gives each
as ``offset + amp·sin(omega·t + phase)`` with the coefficients in θ, so any sinusoidal task is
a YAML change, and blends it from the measured start state with the weight
:func:`blend_weight` ``b(t) = 1 − S(t/T)``, S the C⁴ smoothstep :func:`smoothstep9`; step1.py
and step2.py blend z̃1 and z̃2 with the same weight. With ``blend_T = 0`` the reference is the
paper's exactly. The blend's derivation: docs/law.md §7.2.
"""

from __future__ import annotations

import casadi as cs

__all__ = ["references"]


def smoothstep9(x):
    """C⁴ smoothstep: S(0) = 0, S(1) = 1, derivatives 1–4 vanish at both ends.

    ``S(x) = x⁵ (126 − 420x + 540x² − 315x³ + 70x⁴)`` (degree 9). The law uses q̈2d in z1d, its
    third derivative in N0 and its fourth in w0, so a C⁴ blend is what keeps τ continuous where
    the blend ends (a C³ one left a visible torque step at t = T).
    """
    return x**5 * (126 - 420 * x + 540 * x**2 - 315 * x**3 + 70 * x**4)


def blend_weight(t, T):
    """b(t) = 1 − S(t/T) for 0 ≤ t < T, 0 after; 0 everywhere when T = 0.

    A known function of t, so its derivatives enter N0 and w0 exactly (AD); b'(0) = 0."""
    Tsafe = cs.fmax(T, 1e-12)
    x = t / Tsafe
    return cs.if_else(cs.logic_and(T > 0, x < 1), 1 - smoothstep9(cs.fmax(x, 0)), 0)


def references(t, th):
    """(q2d_b, λd_b) at time t from the law parameters th (dict of SX slices).

    *Ours, not in the paper — the start blend.* From the paper's initial state (q2(0) = 0.5
    against q2d(0) = π/4) the raw law demands a step (torques of order 10⁵–10⁶ N·m in the first
    milliseconds). With ``blend_T > 0`` the reference starts at the measured state:

        q2d_b(t) = q2d(t) + b(t) (Δ0 + Δ̇0 t),   Δ0 = q2(0) − q2d(0),  Δ̇0 = q̇2(0) − q̇2d(0)
        λd_b(t)  = λd(t)  + b(t) (λ(0) − λd(0))

    so e_p(0) = ė_p(0) = 0 and the law's convergence after t = T is the paper's.
    """
    def sine(ref, tt):      # reference.<ref>.{offset, amplitude, omega, phase}
        r = f"reference.{ref}."
        return th[r + "offset"] + th[r + "amplitude"] * cs.sin(th[r + "omega"] * tt + th[r + "phase"])
    q2d = sine("q2d", t)
    lamd = sine("lambda_d", t)
    # derivative of the task reference at t = 0, for the velocity part of the blend
    q2d_dot0 = th["reference.q2d.amplitude"] * th["reference.q2d.omega"] * cs.cos(th["reference.q2d.phase"])
    b = blend_weight(t, th["start.blend_time_s"])
    d0 = th["q2_0"] - sine("q2d", 0)
    dv0 = th["q2dot_0"] - q2d_dot0
    q2d_b = q2d + b * (d0 + dv0 * t)
    lamd_b = lamd + b * (th["lam_0"] - sine("lambda_d", 0))
    return q2d_b, lamd_b

"""Desired trajectories q2d(t), λd(t) (paper §4) and the start blend.

Paper §4: ``q2d = π(1/4 + sin(πt)/24)``, ``λd = 5 + sin(πt)``. Here each is
``offset + amp·sin(omega·t + phase)`` with the coefficients in θ, so any sinusoidal
task is a YAML change.

*Ours, not in the paper — the start blend.* With the paper's initial state
(q2(0) = 0.5 against q2d(0) = π/4) the raw law demands a step: torques of order
10⁵–10⁶ N·m in the first milliseconds. With ``blend_T > 0`` the reference used by
the law starts at the measured state and blends into the task:

    q2d_b(t) = q2d(t) + b(t) (Δ0 + Δ̇0 t),   Δ0 = q2(0) − q2d(0),  Δ̇0 = q̇2(0) − q̇2d(0)
    λd_b(t)  = λd(t)  + b(t) (λ(0) − λd(0))
    b(t) = 1 − S(t/T),  S(x) = x⁵ (126 − 420x + 540x² − 315x³ + 70x⁴) on [0, 1], S = 1 beyond

``S`` is the C⁴ smoothstep (degree 9): the law uses q̈2d in z1d, its third
derivative in N0 and its fourth in w0, so a C⁴ blend is what keeps τ continuous
where the blend ends (a C³ one left a visible torque step at t = T). So
e_p(0) = ė_p(0) = 0 and the law's convergence after t = T is the paper's.
The same weight blends the backstepping errors (step1.py, step2.py): the law uses
``z1d_b = z1d − b(t) z̃1(0)`` and ``z2d_b = z2d − b(t) z̃2(0)``, so z̃1(0) = z̃2(0) = 0
too. Without it a 20 % mass error alone leaves z̃1(0) ≈ 3.7 (G(φ0) ≠ G(φ) at the
static start) and the law asks for ≈ 1.9·10³ N·m at t = 0 even on a blended
reference. b is a known function of t, so its derivatives enter N0 and w0 exactly
(AD), and b'(0) = 0. With ``blend_T = 0`` the reference is the paper's exactly.
"""

from __future__ import annotations

import casadi as cs

__all__ = ["references"]


def smoothstep9(x):
    """C⁴ smoothstep: S(0) = 0, S(1) = 1, derivatives 1–4 vanish at both ends."""
    return x**5 * (126 - 420 * x + 540 * x**2 - 315 * x**3 + 70 * x**4)


def blend_weight(t, T):
    """b(t) = 1 − S(t/T) for 0 ≤ t < T, 0 after; 0 everywhere when T = 0."""
    Tsafe = cs.fmax(T, 1e-12)
    x = t / Tsafe
    return cs.if_else(cs.logic_and(T > 0, x < 1), 1 - smoothstep9(cs.fmax(x, 0)), 0)


def references(t, th):
    """(q2d_b, λd_b) at time t from the law parameters th (dict of SX slices)."""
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

"""Step 2 — the virtual control z2d for ż1 (paper §3.2, eq. 14; docs/law.md §3).

    z̃1 = z1d − z1,   z1 = K q_m,   ż1 = K q̇_m               (measured)
    N0  = [ż1d]_0 = L_f0 z1d = (∂z1d/∂X) f0 + ∂z1d/∂t          (docs/law.md §5)
    z2d = N0 + β1 z̃1 + T s + (ΔN̄ + η2) tanh(ρ z̃1)            (14)

N0 is the Lie derivative of z1d along the nominal vector field f0 (reduced.py),
computed exactly by CasADi's forward-mode AD (``jtimes``) on the SX graph of z1d —
no finite differences. The ``T s`` term cancels the cross term ``s^T T^T z̃1`` of
V̇1 (checked: it does).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs

from .reduced import PaperFrame, force_filter_omega, force_filter_rhs
from .reference import blend_weight
from .step1 import Step1

__all__ = ["Step2", "step2", "lie_derivative", "nominal_field", "adaptation_rate"]


def adaptation_rate(s1: Step1, phi_hat, th: dict):
    """φ̂̇ = Proj(Γ ξ), ξ = Yᵀ T s (option adaptation, ours; docs/adaptation.md).

    The error signal that multiplies the regressor is T s: in V̇1 the mass error appears as
    sᵀ Tᵀ Y Δφ = ξᵀ Δφ (Δφ = φ − φ̂), and ½ Δφᵀ Γ⁻¹ Δφ contributes −Δφᵀ Γ⁻¹ φ̂̇, so Γ ξ cancels it.
    Projection onto the box [link_mass_min, link_mass_max]: a component at or beyond a bound whose
    rate points outward is stopped (then −Δφᵀ Γ⁻¹ φ̂̇ ≥ −Δφᵀ ξ for any true φ in the box: V̇ only
    gains a non-positive term). It is the same ξ as in φ1's tanh (step1.py)."""
    rate = th["adaptation_gain"] * s1.xi
    out_hi = cs.logic_and(phi_hat >= th["link_mass_max"], rate > 0)
    out_lo = cs.logic_and(phi_hat <= th["link_mass_min"], rate < 0)
    return cs.if_else(cs.logic_or(out_hi, out_lo), 0, rate)


def nominal_field(F: PaperFrame, s1: Step1, th: dict):
    """f0(X, t) in the layout of X = (q, q̇2, q_m, q̇_m, λ, e_λ).

    The q̈2 component is, with ``nominal_reference`` = w ∈ {0, 1},
    ``(1 − w) q̈2_model + w q̈2_r``: w = 0 is the paper's reduced dynamics (6) with φ0;
    w = 1 (ours, an option) is the reference acceleration ``q̈2_r = q̈2d + Λ ė_p``
    (the second block of q̇_r). With w = 1 the part of ż1d left to ΔN is
    ``(∂z1d/∂q̇2)(q̈2 − q̈2_r) = −(∂z1d/∂q̇2) ṡ2``, which vanishes with the tracking
    error, instead of the mass error's bias through M_⁻¹ that dominates ΔN with
    w = 0 (docs/law.md §5: |ΔN| ≈ (8, 100)).
    """
    X = F.X
    n, m = X.n, X.m
    w = th["nominal_acceleration"]                 # the choice's index: 0 model, 1 reference
    q2ddot = (1 - w) * F.q2ddot_nominal() + w * s1.q_r_dot[m:]
    parts = [F.qdot,                               # q̇ = J q̇2 (ordinary order)
             q2ddot,                               # q̈2 (see above)
             X.qmdot,                              # q̇_m measured
             cs.SX.zeros(n),                       # q̈_m: unused (z2d does not depend on q̇_m)
             cs.SX.zeros(m),                       # λ̇ = 0: unknown, in ΔN / Δw
             s1.e_lam_dot]                         # force filter
    if X.zeta is not None:                         # force measurement filter (step1.py): exact
        parts.append(force_filter_rhs(force_filter_omega(th), X.lam, X.zeta, m))
    if X.phi_hat is not None:                      # adaptation (docs/adaptation.md): φ̂'s own law, exact
        parts.append(adaptation_rate(s1, X.phi_hat, th))
    return cs.vertcat(*parts)


def lie_derivative(expr, F: PaperFrame, f0):
    """L_f0 expr = (∂expr/∂X) f0 + ∂expr/∂t (forward-mode AD)."""
    return cs.jtimes(expr, F.X.X, f0) + cs.jtimes(expr, F.X.t, cs.DM.ones(1))


@dataclass
class Step2:
    f0: object
    z1_tilde: object
    N0: object
    z2d: object


def step2(F: PaperFrame, s1: Step1, th: dict) -> Step2:
    f0 = nominal_field(F, s1, th)
    z1_tilde = s1.z1d - F.z1
    N0 = lie_derivative(s1.z1d, F, f0)
    z2d = N0 + th["beta1"] * z1_tilde + F.T @ s1.s + (th["dN_bar"] + th["eta2"]) * cs.tanh(s1.rho * z1_tilde)
    z2d = z2d - blend_weight(F.X.t, th["start.blend_time_s"]) * th["z2_off"]  # start blend (reference.py; ours)
    return Step2(f0, z1_tilde, N0, z2d)

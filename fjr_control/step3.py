"""Step 3 — the torque τ (paper §3.2, eqs. 18–21; control_law.md §4).

    z̃2 = z2d − ż1                         (printed "z2d − z̃1": a typo)
    P  = diag(sech²(ρ z̃1))
    E  = ρ (ΔN̄ + η2) P + β1               (= ∂z2d/∂z̃1)
    w0 = L_f0 z2d                          (the known part of ż2d)
    δ_i = (ΔN̄_i + η4_i) tanh(ρ (E^T z̃2)_i)
    v_τ = w0 + (Δw̄ + η3) tanh(ρ z̃2) + E δ
    τ  = z1 − B + β2 z̃2 + z̃1 + J_m0 K⁻¹ v_τ

w0 is computed as the Lie derivative of z2d along f0 by AD. Expanded term by term
it is ``[Ṅ0]_0 + T [ṡ]_0 + Ṫ s + ρ̇ (ΔN̄ + η2) P z̃1 + E (N0 − ż1)``, which differs
from the printed w0 in three places (control_law.md §4: ``+Ṫ s``; the ρ̇ factor;
``E (N0 − ż1)``); ``test/test_law.py`` checks the AD result against that
term-by-term formula to round-off.

*Option (control_law.md §4):* with ``delta_weighted = 1`` the argument of δ's tanh
is ``E^T J_m0 K⁻¹ z̃2``, which dominates ``z̃2^T J_m0 K⁻¹ E ΔN`` for any diagonal
``J_m0 K⁻¹``; the paper's ``E^T z̃2`` (``delta_weighted = 0``) does so only when
``J_m0 K⁻¹`` is a multiple of the identity, as in its demo (0.5/20 for both joints).

Lyapunov function (control_law.md §6 weighting): ``V3 = ½ s^T M̄ s + ½ z̃1^T z̃1 +
½ z̃2^T J_m K⁻¹ z̃2`` with the nominal M̄ and J_m0.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs

from .reduced import PaperFrame
from .step1 import Step1
from .step2 import Step2, lie_derivative

__all__ = ["Step3", "step3"]


@dataclass
class Step3:
    z2_tilde: object
    E: object
    w0: object
    delta: object
    v_tau: object
    tau: object
    V3: object


def step3(F: PaperFrame, s1: Step1, s2: Step2, th: dict) -> Step3:
    rho = s1.rho
    z2_tilde = s2.z2d - F.z1dot
    Pdiag = 1 - cs.tanh(rho * s2.z1_tilde) ** 2                # sech²
    Ediag = rho * (th["dN_bar"] + th["eta2"]) * Pdiag + th["beta1"]  # E is diagonal
    w0 = lie_derivative(s2.z2d, F, s2.f0)
    D = F.Jm0 / F.K                                            # J_m0 K⁻¹ (diagonal)
    w = th["delta_weighted"]
    arg = Ediag * ((1 - w) * z2_tilde + w * D * z2_tilde)      # E^T (·), E diagonal
    delta = (th["dN_bar"] + th["eta4"]) * cs.tanh(rho * arg)
    v_tau = w0 + (th["dw_bar"] + th["eta3"]) * cs.tanh(rho * z2_tilde) + Ediag * delta
    tau = F.z1 - F.B + th["beta2"] * z2_tilde + s2.z1_tilde + D * v_tau
    Mbar = F.T.T @ F.M @ F.T
    V3 = 0.5 * s1.s.T @ Mbar @ s1.s + 0.5 * s2.z1_tilde.T @ s2.z1_tilde + 0.5 * z2_tilde.T @ (D * z2_tilde)
    return Step3(z2_tilde, Ediag, w0, delta, v_tau, tau, V3)

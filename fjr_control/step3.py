"""Step 3 — the torque τ (paper §3.2, eqs. 18–21; docs/law.md §4).

    z̃2 = z2d − ż1                         (printed "z2d − z̃1": a typo)
    v_τ = w0 + (Δw̄ + η3) tanh(ρ z̃2) + E δ
    τ  = z1 − B + β2 z̃2 + z̃1 + J_m0 K⁻¹ v_τ

:func:`step3` builds τ, w0 = L_f0 z2d (by AD, step2.lie_derivative), δ and the Lyapunov function
V3 (:class:`Step3`). The full listing, w0 term by term (it differs from the printed w0 in three
places), the ``delta_weighted`` option and V3's weighting are in docs/law.md §7.5; each
departure from the printed paper is noted at its line.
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
    """Step 3 at the symbolic state of ``F`` from steps 1 and 2: z̃2, E, w0, δ, v_τ, τ and V3
    (equation listing: docs/law.md §7.5)."""
    rho = s1.rho
    z2_tilde = s2.z2d - F.z1dot                                # z̃2 = z2d − ż1 (printed "z2d − z̃1": a typo)
    Pdiag = 1 - cs.tanh(rho * s2.z1_tilde) ** 2                # P = diag(sech²(ρ z̃1))
    Ediag = rho * (th["dN_bar"] + th["eta2"]) * Pdiag + th["beta1"]  # E = ∂z2d/∂z̃1, diagonal
    # w0 = L_f0 z2d (the known part of ż2d) by AD. Term by term it is [Ṅ0]_0 + T [ṡ]_0 + Ṫ s +
    # ρ̇ (ΔN̄ + η2) P z̃1 + E (N0 − ż1): departs from the printed w0 in three places (docs/law.md §4:
    # +Ṫ s; the ρ̇ factor; E (N0 − ż1)); test/test_law.py checks AD against that formula to round-off.
    w0 = lie_derivative(s2.z2d, F, s2.f0)
    D = F.Jm0 / F.K                                            # J_m0 K⁻¹ (diagonal)
    # Option (docs/law.md §4), delta_weighted = w: δ's tanh argument E^T J_m0 K⁻¹ z̃2 (w = 1)
    # dominates z̃2^T J_m0 K⁻¹ E ΔN for any diagonal J_m0 K⁻¹; the paper's E^T z̃2 (w = 0) does so
    # only when J_m0 K⁻¹ is a multiple of the identity, as in its demo (0.5/20 for both joints).
    w = th["delta_weighted"]
    arg = Ediag * ((1 - w) * z2_tilde + w * D * z2_tilde)      # E^T (·), E diagonal
    delta = (th["dN_bar"] + th["eta4"]) * cs.tanh(rho * arg)   # δ_i = (ΔN̄_i + η4_i) tanh(ρ (E^T z̃2)_i)
    v_tau = w0 + (th["dw_bar"] + th["eta3"]) * cs.tanh(rho * z2_tilde) + Ediag * delta
    tau = F.z1 - F.B + th["beta2"] * z2_tilde + s2.z1_tilde + D * v_tau
    # V3 = ½ s^T M̄ s + ½ z̃1^T z̃1 + ½ z̃2^T J_m K⁻¹ z̃2 with the nominal M̄ and J_m0: z̃2 weighted by
    # J_m K⁻¹ (docs/law.md §6 weighting; a departure from the printed V3)
    Mbar = F.T.T @ F.M @ F.T
    V3 = 0.5 * s1.s.T @ Mbar @ s1.s + 0.5 * s2.z1_tilde.T @ s2.z1_tilde + 0.5 * z2_tilde.T @ (D * z2_tilde)
    return Step3(z2_tilde, Ediag, w0, delta, v_tau, tau, V3)

"""Step 1 — the virtual control z1d (paper §3.1, eq. 7; docs/law.md §2).

    s = q_r − E2^T q̇2 = [e_λ; ė_p + Λ e_p],   ė_λ = −α e_λ + Λ_λ λ̃       (force filter)
    z1d = Y (φ0 + φ1) + B − A^T λ + (T^T)⁻¹ ψ s                          (7)

:func:`step1` builds z1d and its intermediates (:class:`Step1`) on the law's SX graph
(law.py); :func:`filtered_sine_shift` serves the force measurement filter option (ours).
The full equation listing, the stability condition ``A1 Λ_λ < 0`` found here (not in the
paper; checked by ``controller_config``) and the force measurement filter are derived in
docs/law.md §7.3. The departures from the printed paper (Λ_λ m×m; the smooth cap
ρ_max on ρ) are noted at their lines.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs

from .reduced import FORCE_FILTER_ORDER, PaperFrame, force_filter_omega
from .reference import blend_weight, references

__all__ = ["Step1", "step1"]


@dataclass
class Step1:
    q2d: object
    q2d_dot: object
    lamd: object
    e_p: object
    e_p_dot: object
    lam_tilde: object
    e_lam_dot: object
    q_r: object
    q_r_dot: object
    s: object
    rho: object
    Y: object
    xi: object        # Y^T T s, the argument of φ1's tanh
    phi1: object
    z1d: object


def filtered_sine_shift(t, th):
    """F(λd) − λd for the sine of λd, F the force measurement filter (steady state, closed form):
    F(jω) = (1 + jω/ω_f)^−r, so the sine's amplitude becomes |F| a and its phase φ + ∠F.

    λ̃ compares ζ3 with F(λd) so that the filtered loop tracks the true force; F(λd) is a known
    function of t, differentiated exactly like λd (the offset passes the filter unchanged)."""
    w = th["reference.lambda_d.omega"] / cs.fmax(force_filter_omega(th), 1e-12)
    gain = (1 + w ** 2) ** (-FORCE_FILTER_ORDER / 2)
    lag = -FORCE_FILTER_ORDER * cs.atan(w)
    arg = th["reference.lambda_d.omega"] * t + th["reference.lambda_d.phase"]
    return th["reference.lambda_d.amplitude"] * (gain * cs.sin(arg + lag) - cs.sin(arg))


def step1(F: PaperFrame, th: dict) -> Step1:
    """Step 1 at the symbolic state X of ``F``: e_p, λ̃, the force filter ė_λ, q_r, s, ρ, Y, φ1 and
    z1d (7), in the paper's order (equation listing: docs/law.md §7.3). With z1 = z1d,
    ``M̄ ṡ + C̄ s + ψ s = T^T Y Δφ − T^T Y φ1``."""
    X = F.X
    t = X.t
    q2d, lamd = references(t, th)
    q2d_dot = cs.jacobian(q2d, t)
    q2d_ddot = cs.jacobian(q2d_dot, t)
    Lam = th["Lambda"]
    e_p = q2d - F.q2
    e_p_dot = q2d_dot - X.q2dot
    lam = X.lam_used()                      # ζ3 with the force measurement filter on, else λ
    # with the filter on (ours), λ̃ = F(λd) − ζ3: against ζ3 → λd the true λ led λd by the filter's
    # phase (0.3 N at f_c = 5 Hz on the paper's λd)
    lamd_law = lamd if X.zeta is None else lamd + filtered_sine_shift(t, th)
    lam_tilde = lamd_law - lam                 # λ̃ = λd − λ
    # force filter ė_λ = −α e_λ + Λ_λ λ̃. Departure: Λ_λ is m×m (printed m×n: a typo). Its sign is
    # a stability condition not in the paper: A1 Λ_λ < 0, else the z̃1 loop diverges (z1d depends
    # on the measured λ here and in −A^T λ below; docs/law.md §7.3; checked in controller_config)
    e_lam_dot = -th["alpha"] * X.e_lam + th["Lambda_lambda"] * lam_tilde
    q_r = cs.vertcat(X.e_lam, q2d_dot + Lam * e_p)             # q_r = [e_λ; q̇2d + Λ e_p]
    s = cs.vertcat(X.e_lam, e_p_dot + Lam * e_p)               # s = q_r − E2^T q̇2
    q_r_dot = cs.vertcat(e_lam_dot, q2d_ddot + Lam * e_p_dot)  # q̇_r = [ė_λ; q̈2d + Λ ė_p]
    v = F.T @ q_r                              # regressor arguments v = T q_r,
    a = F.Tdot @ q_r + F.T @ q_r_dot           # a = Ṫ q_r + T q̇_r
    # Departure (docs/law.md §6): ρ = u + (ρ_max − u) tanh(v_ρ t / (ρ_max − u)), the paper's is
    # u + v_ρ t, uncapped, which under sampled control makes the robust terms chatter. The cap is
    # smooth: same value and slope as the paper's at t = 0, tending to ρ_max. A hard cap
    # min(u + v_ρ t, ρ_max) makes ρ̇ jump to 0, and w0 carries ρ̇ (ΔN̄ + η2) P z̃1, so the torque
    # jumped and rang where ρ met the cap (seen in the demo's Fig. 5 at t = 3.3 s). A large ρ_max
    # recovers the paper for t ≪ ρ_max/v_ρ.
    span = cs.fmax(th["rho_max"] - th["u"], 1e-12)
    rho = th["u"] + span * cs.tanh(th["v_rho"] * t / span)
    Y = F.regressor(v, a)
    xi = Y.T @ (F.T @ s)                       # (Y^T T s)_i = Σ_jk s_j (T^T)_jk Y_ki
    phi1 = (th["dphi_bar"] + th["eta1"]) * cs.tanh(rho * xi)     # φ1_i = (Δφ̄_i + η1_i) tanh(ρ (Y^T T s)_i)
    phi0 = F.robot.unpack(F.p0)["masses"]     # φ0; with the option adaptation the state φ̂ (reduced.PaperFrame)
    z1d = Y @ (phi0 + phi1) + F.B - F.A.T @ lam + F.Tinv_T() @ (th["psi"] * s)   # (7)
    # start blend (reference.py; ours) of z̃1: without it a 20 % mass error alone left z̃1(0) ≈ 3.7 and
    # ≈ 1.9·10³ N·m at t = 0 even on a blended reference
    z1d = z1d - blend_weight(t, th["start.blend_time_s"]) * th["z1_off"]
    return Step1(q2d, q2d_dot, lamd, e_p, e_p_dot, lam_tilde, e_lam_dot, q_r, q_r_dot, s, rho, Y, xi,
                 phi1, z1d)

"""Step 1 — the virtual control z1d (paper §3.1, eq. 7; control_law.md §2).

    e_p = q2d − q2,   λ̃ = λd − λ
    force filter:      ė_λ = −α e_λ + Λ_λ λ̃                  (Λ_λ m×m; printed m×n: typo)
    q_r = [e_λ; q̇2d + Λ e_p],   s = q_r − E2^T q̇2 = [e_λ; ė_p + Λ e_p]
    q̇_r = [ė_λ; q̈2d + Λ ė_p]
    v = T q_r,   a = Ṫ q_r + T q̇_r                            (regressor arguments)
    ρ(t) = u + (ρ_max − u) tanh(v_ρ t / (ρ_max − u))            (paper: u + vt, uncapped)
    φ1_i = (Δφ̄_i + η1_i) tanh(ρ (Y^T T s)_i)                   (Σ_jk s_j (T^T)_jk Y_ki)
    z1d = Y (φ0 + φ1) + B − A^T λ + (T^T)⁻¹ ψ s                (7)

With z1 = z1d: M̄ ṡ + C̄ s + ψ s = T^T Y Δφ − T^T Y φ1.

**Stability condition found here (not in the paper).** λ is an algebraic function
of z1 (KKT), and z1d depends on the measured λ (through ``−A^T λ`` and through
``ė_λ`` inside ``a``). So the true ``ż̃1 = N0 + ΔN − (I − G_λ) ż1`` with
``G_λ = (∂z1d/∂λ)(∂λ/∂z1)``, and ``I − G_λ`` has one eigenvalue
``≈ −1.2 Λ_λ A1 / (A M⁻¹ A^T)`` (sign included) in the constraint direction. With
``A1 Λ_λ > 0`` the z̃1 loop's gain changes sign there and the loop diverges in tens
of milliseconds at any sampling rate (measured: 10 kHz diverges like 1 kHz). The
force filter commands the dependent joint at "velocity" e_λ, which raises the
force only if it moves the end effector *into* the surface: with our σ (≥ 0 on
the robot's side) that is ``A1 Λ_λ < 0``. For the paper's wall this selects the
elbow-down branch (elbow −1.948 rad at q2 = 0.5); the elbow-up branch (0.948) needs
Λ_λ of the opposite sign. ``controller_config`` checks this at start-up and offers
``force_filter_orientation: auto``.

*Option (ours) — the force measurement filter* (``force_measurement_filter_hz`` = f_c > 0):
the law uses ζ3 in place of the measured λ (in ``−A^T λ`` and in λ̃), where
ζ̇1 = ω (λ − ζ1), ζ̇2 = ω (ζ1 − ζ2), ζ̇3 = ω (ζ2 − ζ3), ω = 2π f_c (reduced.py). ζ is
part of X and its dynamics are part of f0 (step2.py), so N0 and w0 stay exact Lie
derivatives; λ itself enters f0 only in ζ̇1. z1d depends on ζ3, N0 on ζ2, w0 on ζ1,
and τ on none of the measured λ directly: a white force noise reaches τ only through
three lags (measured: TV under 0.05 N noise from ≈ 10⁴ to the figures in bench/README.md).
So that the filtered loop tracks the true force, λ̃ compares ζ3 with the filtered
reference F(λd), the filter's steady-state response to λd's sine in closed form
(amplitude |F(jω)|, phase ∠F(jω); the offset passes unchanged): a known function of t,
differentiated exactly like λd. Without it ζ3 → λd leaves the true λ leading λd by the
filter's phase (measured: 0.3 N at f_c = 5 Hz on the paper's λd).
With f_c = 0 (default, the paper) X has no ζ and the law is the paper's.

*Departure:* the cap ρ_max on ρ (control_law.md §6): the paper's ρ grows without
bound, which under sampled control makes the robust terms chatter. The cap is
smooth: ρ starts as the paper's u + v_ρ t (same value and slope at t = 0) and tends
to ρ_max. A hard cap min(u + v_ρ t, ρ_max) makes ρ̇ jump to 0, and w0 carries
ρ̇ (ΔN̄ + η2) P z̃1, so the torque jumped and rang where ρ met the cap (seen in the
demo's Fig. 5 at t = 3.3 s). A large ρ_max recovers the paper for t ≪ ρ_max/v_ρ.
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
    F(jω) = (1 + jω/ω_f)^−r, so the sine's amplitude becomes |F| a and its phase φ + ∠F."""
    w = th["reference.lambda_d.omega"] / cs.fmax(force_filter_omega(th), 1e-12)
    gain = (1 + w ** 2) ** (-FORCE_FILTER_ORDER / 2)
    lag = -FORCE_FILTER_ORDER * cs.atan(w)
    arg = th["reference.lambda_d.omega"] * t + th["reference.lambda_d.phase"]
    return th["reference.lambda_d.amplitude"] * (gain * cs.sin(arg + lag) - cs.sin(arg))


def step1(F: PaperFrame, th: dict) -> Step1:
    X = F.X
    t = X.t
    q2d, lamd = references(t, th)
    q2d_dot = cs.jacobian(q2d, t)
    q2d_ddot = cs.jacobian(q2d_dot, t)
    Lam = th["Lambda"]
    e_p = q2d - F.q2
    e_p_dot = q2d_dot - X.q2dot
    lam = X.lam_used()                      # ζ3 with the force measurement filter on, else λ
    lamd_law = lamd if X.zeta is None else lamd + filtered_sine_shift(t, th)
    lam_tilde = lamd_law - lam
    e_lam_dot = -th["alpha"] * X.e_lam + th["Lambda_lambda"] * lam_tilde
    q_r = cs.vertcat(X.e_lam, q2d_dot + Lam * e_p)
    s = cs.vertcat(X.e_lam, e_p_dot + Lam * e_p)
    q_r_dot = cs.vertcat(e_lam_dot, q2d_ddot + Lam * e_p_dot)
    v = F.T @ q_r
    a = F.Tdot @ q_r + F.T @ q_r_dot
    span = cs.fmax(th["rho_max"] - th["u"], 1e-12)
    rho = th["u"] + span * cs.tanh(th["v_rho"] * t / span)
    Y = F.regressor(v, a)
    xi = Y.T @ (F.T @ s)
    phi1 = (th["dphi_bar"] + th["eta1"]) * cs.tanh(rho * xi)
    phi0 = F.robot.unpack(F.p0)["masses"]
    z1d = Y @ (phi0 + phi1) + F.B - F.A.T @ lam + F.Tinv_T() @ (th["psi"] * s)
    z1d = z1d - blend_weight(t, th["start.blend_time_s"]) * th["z1_off"]   # start blend (reference.py; ours)
    return Step1(q2d, q2d_dot, lamd, e_p, e_p_dot, lam_tilde, e_lam_dot, q_r, q_r_dot, s, rho, Y, xi,
                 phi1, z1d)

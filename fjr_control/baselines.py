"""Baseline controllers a user would pick instead of the paper's law, to compare it with.

:func:`build_baseline_function` builds one of :data:`BASELINE_KINDS` as one CasADi graph with
**exactly the law's signature and output names** (law.py), generated to C the same way, so
:class:`fjr_control.controller.SampledController`, the controller node, ``run_sampled`` and
``run_continuous`` run any of them unchanged:

* ``rigid_computed_torque`` — McClamroch–Wang computed torque on the reduced rigid model;
* ``pd_pi`` — a cascaded PD position / PI force controller with rotor-side damping.

Their equations are in :func:`build_baseline_function`'s docstring.
"""

from __future__ import annotations

import casadi as cs

from fjr_plant.constraint import Partition
from fjr_plant.model import FlexibleJointRobot

from .layout import LawLayout
from .reduced import PaperFrame, Variables
from .reference import references

__all__ = ["BASELINE_KINDS", "build_baseline_function"]

BASELINE_KINDS = ("rigid_computed_torque", "pd_pi")


def _common(F: PaperFrame, th: dict):
    X = F.X
    q2d, lamd = references(X.t, th)
    q2d_dot = cs.jacobian(q2d, X.t)
    q2d_ddot = cs.jacobian(q2d_dot, X.t)
    e_p = q2d - F.q2
    e_p_dot = q2d_dot - X.q2dot
    lam_tilde = lamd - X.lam
    return q2d, q2d_dot, q2d_ddot, lamd, e_p, e_p_dot, lam_tilde


def build_baseline_function(robot: FlexibleJointRobot, part: Partition, kind: str) -> cs.Function:
    """The baseline ``kind`` as a CasADi Function with the law's signature and outputs.

    Inputs X = (q, q̇2, q_m, q̇_m, λ, e_λ), t, θ, p0 and outputs OUTPUT_NAMES, as law.py. Outputs a
    baseline does not have (s, z̃1, z̃2, ρ, V3, z1d, N0, z2d, w0, φ1, δ) are zeros. Both kinds use
    the same references as the law (reference.py, with the start blend) and the nominal model p0
    (estimated masses, nominal K, J_m0). The e_λ slot is the **force-error integral** ∫λ̃ dt:
    ``e_lam_dot = λ̃``, and ``build_controller`` sets α = 0, Λ_λ = 1 for these kinds, so
    ``advance_filter`` integrates the held λ̃ exactly between samples.

    ``rigid_computed_torque`` — McClamroch–Wang computed torque on the reduced rigid model,
    applied through the rotors as if the joints were stiff (q_m = q, so the rotor inertia adds
    to the link inertia: M_r = M + J_m0), in the paper's order::

        v   = q̈2d + kd ė_p + kp e_p                         (position, on the surface)
        λ_c = λd + kfp λ̃ + kfi ∫λ̃                           (force, normal to it)
        τ   = M_r (J v + J̇ q̇2) + C J q̇2 + G − A^T λ_c − d (q̇_m − q̇)

    On a rigid plant this gives q̈2 = v and λ = λ_c exactly (J^T A^T = 0), and the last term
    vanishes (q̇_m = q̇): it is the one concession to the flexibility, a damping of the
    deflection rate (0 = off).

    ``pd_pi`` — a cascaded PD position / PI force controller with rotor-side damping: the outer
    loop asks for a link torque, the inner loop makes the spring deliver it::

        τ_link = G − A^T λ_c + J (J^T J)⁻¹ (kp e_p + kd ė_p),     λ_c as above
        θ_d    = q + K⁻¹ τ_link                                   (rotor setpoint)
        τ      = τ_link + kr (θ_d − q_m) − dr q̇_m

    τ_link is the static torque for the force λ_c plus the position PD mapped to the joints
    with the minimum norm; kr (θ_d − q_m) = kr K⁻¹ (τ_link − K(q_m − q)) is a spring-torque
    loop, and −dr q̇_m the rotor-side (collocated) damping.
    """
    from .law import OUTPUT_NAMES
    n, m = robot.n, robot.m
    layout = LawLayout(n, m)
    X = Variables(n, m)
    theta = cs.SX.sym("theta", layout.size)
    p0 = cs.SX.sym("p0", robot.layout.size)
    th = layout.unpack(theta)
    F = PaperFrame(robot, part, X, p0)
    q2d, q2d_dot, q2d_ddot, lamd, e_p, e_p_dot, lam_tilde = _common(F, th)
    e_int = X.e_lam                              # ∫λ̃ dt (α = 0, Λ_λ = 1 set by build_controller)
    if kind == "rigid_computed_torque":
        v = q2d_ddot + th["rigid_kd"] * e_p_dot + th["rigid_kp"] * e_p
        lam_c = lamd + th["rigid_force_kp"] * lam_tilde + th["rigid_force_ki"] * e_int
        Mr = F.M + cs.diag(F.Jm0)                # stiff joints: rotor inertia adds to the link's
        # − d (q̇_m − q̇): without it the spring mode in the constraint direction, which no link-side
        # feedback sees, is undamped, and the force loop diverged even with K = 2000 N·m/rad and exact masses
        tau_p = Mr @ (F.J @ v + F.Jdot @ X.q2dot) + F.C @ F.qdot_p + F.G - F.A.T @ lam_c \
            - th["rigid_deflection_damping"] * (F.P @ X.qmdot - F.qdot_p)
    elif kind == "pd_pi":
        lam_c = lamd + th["pdpi_force_kp"] * lam_tilde + th["pdpi_force_ki"] * e_int
        f2 = th["pdpi_kp"] * e_p + th["pdpi_kd"] * e_p_dot
        tau_link = F.G - F.A.T @ lam_c + F.J @ cs.solve(F.J.T @ F.J, f2)
        theta_d = F.q_p + tau_link / F.K
        qm_p, qmd_p = F.P @ X.qm, F.P @ X.qmdot
        tau_p = tau_link + th["pdpi_rotor_kp"] * (theta_d - qm_p) - th["pdpi_rotor_kd"] * qmd_p
    else:
        raise ValueError(f"unknown baseline kind {kind!r}")
    Pt = F.P.T
    z = cs.SX.zeros
    outs = {"tau": Pt @ tau_p, "e_lam_dot": lam_tilde, "q2d": q2d, "q2d_dot": q2d_dot, "lamd": lamd,
            "e_p": e_p, "e_p_dot": e_p_dot, "lam_tilde": lam_tilde, "s": z(n), "z1_tilde": z(n),
            "z2_tilde": z(n), "rho": z(1), "V3": z(1), "z1d": z(n), "N0": z(n), "z2d": z(n), "w0": z(n),
            "phi1": z(n), "delta": z(n)}
    return cs.Function(f"fjr_{kind}", [X.X, X.t, theta, p0], [cs.densify(outs[k]) for k in OUTPUT_NAMES],
                       ["X", "t", "theta", "p0"], list(OUTPUT_NAMES))

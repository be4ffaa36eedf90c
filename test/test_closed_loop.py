"""The closed loop offline (fjr_control.sim): Lyapunov analysis, tracking, start, robustness.

The scenario is config/paper_sane_start.yaml (the paper's §4 plant and law, with the
sane start: 1 s blend, |τ| ≤ 200 N·m, |τ̇| ≤ 2·10⁴ N·m/s); if that file is missing, the
schemas' defaults with those three keys. Figures asserted below were measured on it
(numbers in the comments; the assertions allow 1.5× the measured value, robustness
cases 5× the nominal case).

**The Lyapunov criterion, and why it is not "V3 → 0".** With exact parameters the
analysis of docs/law.md §2–§4 and §6 (V3 weighted by J_m K⁻¹) gives, along the
true closed loop and with nothing dropped,

    V̇3 = −W + Π,
    W  = sᵀψs + z̃1ᵀβ1z̃1 + z̃2ᵀβ2z̃2 + ξᵀφ1                      (≥ 0; ξ = YᵀTs)
    Π  = z̃1ᵀ(ΔN − (ΔN̄+η2) tanh ρz̃1) + z̃2ᵀJ_mK⁻¹(Δw − (Δw̄+η3) tanh ρz̃2 − Eδ)
         + b(t) (sᵀTᵀ z̃1(0) + z̃1ᵀ z̃2(0))                            (start blend, t < 1 s)

with ΔN = ż1d − N0 and Δw = ż2d − w0 the parts the nominal field f0 leaves out. The
paper assumes |ΔN| ≤ ΔN̄, |Δw| ≤ Δw̄, so that Π ≤ O(1/ρ) and V3 shrinks with ρ.
Measured here they are not: with exact masses f0 still sets λ̇ = 0, and λ̇ ≈ π N/s
(λd = 5 + sin πt) enters z1d through ė_λ with gain Λ_λ, so |ΔN| ≈ 35 and
|Δw| ≈ 2·10³ against bounds of 1. V3 therefore does not fall by orders of magnitude:
it is periodic with λ̇ and its peaks grow with ρ (3.4 at 3 s, 5.8 at 9 s), while e_p
stays ≈ 3·10⁻⁴ rad. What we check instead, and can defend:

1. the identity V̇3 = −W + Π along the logged run (V̇3, ż1d, ż2d by 4th-order central
   differences of a 10 kHz log) — every cancellation of the analysis (the T s term of
   z2d, the + z̃1 term of τ with the J_m K⁻¹ weighting) holds in the real loop; with the
   printed weighting ½ z̃2ᵀz̃2 it fails by exactly the uncancelled (1 − K J_m⁻¹) z̃1ᵀz̃2;
2. the comparison bound that follows from it, V3(t) ≤ V3(t0) e^{−c(t−t0)} +
   ∫ e^{−c(t−τ)} Π⁺(τ) dτ, c = 2 min(ψ/λ_max(M̄), β1, β2 K J_m⁻¹) (W ≥ c V3): V3 grows only
   as far as the measured excess Π⁺ of the unmodelled terms drives it.
"""

from __future__ import annotations

import functools
import math
import sys
from pathlib import Path

import casadi as cs
import numpy as np
import pytest

from fjr_control import sim
from fjr_control.controller import build_controller, check_force_orientation
from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_control.law import law_graph
from fjr_plant.plant_config import PLANT_SCHEMA, build_plant

REPO = Path(__file__).resolve().parents[1]
SANE_START = REPO / "config" / "paper_sane_start.yaml"
OUT = REPO / "out"
SANE_KEYS = {"start.blend_time_s": 1.0, "torque_limit": [200.0, 200.0], "torque_rate_limit": [2e4, 2e4]}
NO_LIMITS = {"torque_limit": [1e9, 1e9], "torque_rate_limit": [0.0, 0.0]}
W510 = "[5,10]"

if str(REPO) not in sys.path:          # bench/common.py (results files with machine info)
    sys.path.insert(0, str(REPO))


def scenario(plant: dict | None = None, controller: dict | None = None) -> tuple[dict, dict]:
    """(plant, controller) values of the paper scenario with the sane start, plus overrides."""
    plant, controller = dict(plant or {}), dict(controller or {})
    if SANE_START.exists():
        return sim.load_config(SANE_START, {"plant": plant, "controller": controller})
    return (PLANT_SCHEMA.validate({"initial.joint_positions": [0.5, -2.0], **plant}),
            CONTROLLER_SCHEMA.validate({**SANE_KEYS, **controller}))


def _freeze(d):
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in d.items()))


@functools.lru_cache(maxsize=None)
def _run(mode: str, plant: tuple, controller: tuple, duration: float = 10.0):
    pv, cv = scenario(dict(plant), {k: list(v) if isinstance(v, tuple) else v for k, v in controller})
    fn = sim.run_sampled if mode == "sampled" else sim.run_continuous
    return fn(pv, cv, duration)


def run(mode: str, plant: dict | None = None, controller: dict | None = None, duration: float = 10.0):
    """Cached closed-loop run → (RunData, summary)."""
    return _run(mode, _freeze(plant or {}), _freeze(controller or {}), duration)


def errors(summary: dict) -> tuple[float, float]:
    w = summary[W510]
    return w["max_abs_position_error_rad"], w["max_abs_force_error_N"]


def finite(rd) -> bool:
    return all(np.all(np.isfinite(rd[k])) for k in ("q", "qd", "qm", "qmd", "lam", "tau"))


def d4(y, h):
    """4th-order central first derivative on a uniform grid (interior points 2 … N−3)."""
    return (-y[4:] + 8 * y[3:-1] - 8 * y[1:-3] + y[:-4]) / (12 * h)


# --------------------------------------------------------------------------- Lyapunov


def along_run(rd, pv, cv):
    """The law's paper-order quantities at every logged state (θ rebuilt as fjr-sim does)."""
    plant = build_plant(pv)
    ctrl = build_controller(cv)
    check_force_orientation(ctrl, plant.sim.x[:plant.n])
    ind = plant.partition.independent
    Xs = np.concatenate([rd["q"], rd["qd"][:, ind], rd["qm"], rd["qmd"], rd["lam"], rd["e_lam"]], axis=1)
    ctrl.start(Xs[0], float(rd["t"][0]))
    law = ctrl.law
    X, theta, p0, F, s1, s2, s3 = law_graph(ctrl.robot, ctrl.partition)
    th = law.layout.unpack(theta)
    from fjr_control.reference import blend_weight
    names = ("z1d", "z2d", "N0", "w0", "xi", "phi1", "T", "s", "z1t", "z2t", "rho", "delta", "E", "Mbar", "V3", "b")
    exprs = (s1.z1d, s2.z2d, s2.N0, s3.w0, s1.xi, s1.phi1, cs.vec(F.T), s1.s, s2.z1_tilde, s3.z2_tilde,
             s1.rho, s3.delta, s3.E, cs.vec(F.T.T @ F.M @ F.T), s3.V3, blend_weight(X.t, th["start.blend_time_s"]))
    f = cs.Function("along", [X.X, X.t, theta, p0], [cs.densify(cs.SX(e)) for e in exprs])
    npts = len(rd["t"])
    outs = f.map(npts)(Xs.T, rd["t"][None, :], np.repeat(law.theta[:, None], npts, 1),
                       np.repeat(law.p0[:, None], npts, 1))
    R = {k: np.array(o).T for k, o in zip(names, outs)}
    n = ctrl.robot.n
    R["T"] = R["T"].reshape(npts, n, n, order="F")        # cs.vec is column-major
    R["Mbar"] = R["Mbar"].reshape(npts, n, n, order="F")
    R["th"] = law.layout.unpack(law.theta)
    R["D"] = ctrl.robot.unpack(law.p0)["rotor_inertia"][ctrl.partition.perm] / \
        ctrl.robot.unpack(law.p0)["stiffness"][ctrl.partition.perm]
    return R


def test_lyapunov_identity_and_bound():
    # exact parameters (estimates = truth), no disturbance, no saturation (it would add a
    # term the analysis does not have; the rate limit is not applied in continuous mode).
    # Logged at 10 kHz: the law still runs in every RK4 stage, 5 stages of 20 µs per sample
    # (as the default 50 per 1 ms), only the log is finer for the finite differences.
    pv, cv = scenario(plant={"rate_hz": 10000.0, "disturbance.offset": [0.0, 0.0],
                             "disturbance.amplitude": [0.0, 0.0]},
                      controller={"torque_limit": [1e9, 1e9]})
    cv = CONTROLLER_SCHEMA.validate({**cv, "link_mass_estimates": pv["link_masses"],
                                     "joint_stiffness": pv["joint_stiffness"], "rotor_inertia": pv["rotor_inertia"]})
    assert cv["start.blend_time_s"] > 0
    rd, summ = sim.run_continuous(pv, cv, 3.0, substeps=5)
    assert finite(rd)
    t = rd["t"]
    h = float(t[1] - t[0])
    R = along_run(rd, pv, cv)
    V = rd["V3"]
    np.testing.assert_allclose(R["V3"][:, 0], V, rtol=1e-10, atol=1e-14)  # θ rebuilt = the run's θ
    th, D = R["th"], R["D"]
    s, z1t, z2t, rho = R["s"], R["z1t"], R["z2t"], R["rho"][:, 0]
    I = slice(2, -2)
    dN = d4(R["z1d"], h) - R["N0"][I]
    dw = d4(R["z2d"], h) - R["w0"][I]
    Vd = d4(V, h)
    s_, z1_, z2_, rho_ = s[I], z1t[I], z2t[I], rho[I, None]
    bN = th["dN_bar"] + th["eta2"]
    bw = th["dw_bar"] + th["eta3"]
    W = ((th["psi"] * s_ ** 2).sum(1) + (th["beta1"] * z1_ ** 2).sum(1) + (th["beta2"] * z2_ ** 2).sum(1)
         + (R["xi"][I] * R["phi1"][I]).sum(1))
    Pi = ((z1_ * (dN - bN * np.tanh(rho_ * z1_))).sum(1)
          + (z2_ * D * (dw - bw * np.tanh(rho_ * z2_) - R["E"][I] * R["delta"][I])).sum(1)
          + R["b"][I, 0] * (np.einsum("ki,kji,j->k", s_, R["T"][I], th["z1_off"]) + z1_ @ th["z2_off"]))
    tI = t[I]
    # left out of the checks: the first 50 ms (z̃2 jumps by ~5 in a few ms, too fast for the
    # differences) and the stencils across the end of the blend (q2d's 4th derivative jumps there)
    ok = (tI >= 0.05) & (np.abs(tI - cv["start.blend_time_s"]) > 2.5 * h)
    resid = Vd - (-W + Pi)
    scale = W[ok].max()
    rel = np.abs(resid[ok]).max() / scale
    # printed weighting V3' = V2 + ½ z̃2ᵀz̃2: its derivative carries (1 − K J_m⁻¹) z̃1ᵀz̃2 uncancelled
    Vp = V - 0.5 * (D * z2t ** 2).sum(1) + 0.5 * (z2t ** 2).sum(1)
    Wp = W - (th["beta2"] * z2_ ** 2).sum(1) + (th["beta2"] / D * z2_ ** 2).sum(1)
    Pip = Pi - (z2_ * D * (dw - bw * np.tanh(rho_ * z2_) - R["E"][I] * R["delta"][I])).sum(1) \
        + (z2_ * (dw - bw * np.tanh(rho_ * z2_) - R["E"][I] * R["delta"][I])).sum(1)
    resid_p = d4(Vp, h) - (-Wp + Pip)
    cross = ((1 - 1 / D) * z1_ * z2_).sum(1)
    # comparison bound: W ≥ c V3 with c = 2 min(ψ/λ_max(M̄), β1, β2/D)
    lam_max = max(np.linalg.eigvalsh(M).max() for M in R["Mbar"])
    c = 2 * min(th["psi"].min() / lam_max, th["beta1"].min(), (th["beta2"] / D).min())
    assert np.all(W[ok] >= c * V[I][ok] * (1 - 1e-12))
    k0 = int(np.argmax(ok))
    Pplus = np.maximum(Pi, 0.0)
    env = np.empty(len(tI))
    env[:k0 + 1] = V[I][k0]
    a = math.exp(-c * h)
    for k in range(k0, len(tI) - 1):   # exact for Π⁺ held at its larger end value over each step
        env[k + 1] = a * env[k] + (1 - a) / c * max(Pplus[k], Pplus[k + 1])
    viol = (V[I] - env)[ok].max()
    after = t >= 1.0
    print(f"\nLyapunov (continuous, exact parameters, 3 s logged at {1 / h:.0f} Hz):"
          f"\n  V3: max over [1,3] s {V[after].max():.3g}, min over [1,3] s {V[after].min():.2e}, "
          f"at 3 s {V[-1]:.3g}; ρ(3 s) = {rho[-1]:.2f}"
          f"\n  unmodelled: max |ΔN| = {np.abs(dN[ok]).max(0).round(1)} vs ΔN̄ = {th['dN_bar']}, "
          f"max |Δw| = {np.abs(dw[ok]).max(0).round(0)} vs Δw̄ = {th['dw_bar']}"
          f"\n  identity V̇3 = −W + Π: max |residual| = {np.abs(resid[ok]).max():.2e} "
          f"({rel:.1e} of max W = {scale:.3g}); printed weighting: {np.abs(resid_p[ok]).max():.3g}, "
          f"minus (1 − K J_m⁻¹) z̃1ᵀz̃2: {np.abs((resid_p - cross)[ok]).max():.2e}"
          f"\n  bound: c = {c:.3f} 1/s (λ_max(M̄) = {lam_max:.3f}), max Π⁺ = {Pplus[ok].max():.3g}, "
          f"floor max Π⁺/c = {Pplus[ok].max() / c:.3g}; max (V3 − envelope) = {viol:.2e}")
    # measured: max |residual| 3.0e-6 = 3.8e-9 of max W = 793 (4th-order differences at 10 kHz)
    assert rel < 1e-6
    # the printed weighting breaks the identity by exactly the cross term (measured: 816, and
    # 1.3e-4 once the cross term is taken off)
    assert np.abs(resid_p[ok]).max() > 1e3 * np.abs(resid[ok]).max()
    np.testing.assert_allclose(resid_p[ok], cross[ok],
                               atol=1e-5 * np.abs(cross[ok]).max() + 2 * np.abs(resid[ok]).max())
    # the comparison bound holds (to the discretisation of Π⁺); measured c = 19.7 1/s,
    # max Π⁺ = 795, V3 − envelope ≤ 0 everywhere
    assert viol <= 1e-6 * V.max()
    # V3 stays bounded (measured: max 3.39 over [1, 3] s, periodic with λ̇, peaks growing with ρ)
    assert V[after].max() <= 1.5 * 3.39
    _plot_lyapunov(t, V, R, D, tI, env, ok, c)


def _plot_lyapunov(t, V, R, D, tI, env, ok, c):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "lyapunov_V3.png"
    s, z1t, z2t = R["s"], R["z1t"], R["z2t"]
    V1 = 0.5 * np.einsum("ki,kij,kj->k", s, R["Mbar"], s)
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].semilogy(t, np.maximum(V, 1e-12), "k", lw=1.2, label="V3")
    ax[0].semilogy(tI[ok], env[ok], "C3--", lw=1, label=f"bound V3(t0)e^(−ct) + ∫e^(−c(t−τ))Π⁺, c = {c:.2f}/s")
    ax[0].set_ylabel("V3")
    ax[0].set_ylim(1e-4, None)
    ax[0].legend(loc="lower right", fontsize=8)
    ax[0].set_title("Lyapunov function, continuous time, exact parameters (paper scenario, 1 s blend)")
    ax[1].semilogy(t, np.maximum(V1, 1e-14), label="½ sᵀM̄s")
    ax[1].semilogy(t, np.maximum(0.5 * (z1t ** 2).sum(1), 1e-14), label="½ |z̃1|²")
    ax[1].semilogy(t, np.maximum(0.5 * (D * z2t ** 2).sum(1), 1e-14), label="½ z̃2ᵀ J_m K⁻¹ z̃2")
    ax[1].set_ylim(1e-8, None)
    ax[1].set_xlabel("t (s)")
    ax[1].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    assert path.exists() and path.stat().st_size > 0


# --------------------------------------------------------------------------- tracking and start


@pytest.mark.parametrize("mode", ["sampled", "continuous"])
def test_tracking_paper_scenario(mode):
    rd, summ = run(mode)
    assert finite(rd)
    print("\n" + sim.format_table([summ]))
    e_p, e_lam = errors(summ)
    # measured (paper_sane_start.yaml, estimates 1.2): [5,10] s max |e_p| 3.244e-3 rad,
    # max |λ̃| 4.896e-2 N, in both modes; peak |τ| over [5,10] s 21.4 N·m
    assert e_p <= 1.5 * 3.244e-3
    assert e_lam <= 1.5 * 4.896e-2
    assert summ[W510]["peak_abs_torque_Nm"] <= 1.5 * 21.4
    assert summ["max_constraint_residual"] < 1e-12


def test_start_raw_vs_sane():
    raw_ctrl = {"start.blend_time_s": 0.0, **NO_LIMITS}
    sane_ctrl = dict(SANE_KEYS)
    rows = []
    for mode in ("sampled", "continuous"):
        rd_raw, raw = run(mode, controller=raw_ctrl)
        rd_sane, sane = run(mode, controller=sane_ctrl)
        assert finite(rd_raw) and finite(rd_sane)
        rows.append((mode, raw["[0,10]"]["peak_abs_torque_Nm"], sane["[0,10]"]["peak_abs_torque_Nm"],
                     errors(raw), errors(sane)))
        # measured: raw peak 1.53e5 N·m (sampled), 2.92e4 N·m (continuous); sane 200 N·m (the limit)
        assert raw["[0,10]"]["peak_abs_torque_Nm"] >= 1e4
        assert np.abs(rd_sane["tau"]).max() <= 200.0 + 1e-9
        if mode == "sampled":   # the rate limit is a sampled-loop device
            assert np.abs(np.diff(rd_sane["tau"], axis=0)).max() <= 2e4 * 1e-3 * (1 + 1e-12)
        # convergence kept: [5,10] s errors as small as from the raw start (measured: equal, 3.244e-3 rad)
        for e_sane, e_raw in zip(errors(sane), errors(raw)):
            assert e_sane <= 1.5 * e_raw
    print("\nstart: mode, peak |τ| raw (blend 0, no limits) / sane (blend 1 s, 200 N·m, 2e4 N·m/s), "
          "[5,10] s (max|e_p|, max|λ̃|) raw / sane")
    for mode, pr, ps, er, es in rows:
        print(f"  {mode:<10} {pr:10.3g} / {ps:6.3g}   ({er[0]:.3e}, {er[1]:.3e}) / ({es[0]:.3e}, {es[1]:.3e})")


def test_sampled_and_continuous_agree():
    _, smp = run("sampled")
    _, cnt = run("continuous")
    for a, b in zip(errors(smp), errors(cnt)):
        # measured: equal to 4 digits (the mass error dominates, not the sampling)
        assert 0.5 <= a / b <= 2.0


# --------------------------------------------------------------------------- robustness

ROBUSTNESS = [
    ("nominal (estimates 1.2)", {}, {}),
    ("estimates 0.8", {}, {"link_mass_estimates": [0.8, 0.8]}),
    ("stiffness model 22 (plant 20)", {}, {"joint_stiffness": [22.0, 22.0]}),
    ("stiffness plant 18 (model 20)", {"joint_stiffness": [18.0, 18.0]}, {}),
    ("rotor inertia model 0.55 (plant 0.5)", {}, {"rotor_inertia": [0.55, 0.55]}),
    ("rotor inertia model 0.45 (plant 0.5)", {}, {"rotor_inertia": [0.45, 0.45]}),
    ("tau_d 0.5 N·m at 1 Hz", {"disturbance.amplitude": [0.5, 0.5], "disturbance.frequency_hz": [1.0, 1.0]}, {}),
]


def test_robustness_cases_stay_bounded(tmp_path):
    from bench.common import write_results
    table = []
    nominal = {}
    for name, plant, ctrl in ROBUSTNESS:
        for mode in ("sampled", "continuous"):
            rd, summ = run(mode, plant, ctrl)
            assert finite(rd), (name, mode)
            w = summ[W510]
            e_p, e_lam = errors(summ)
            if not nominal.get(mode):
                nominal[mode] = (e_p, e_lam)
            table.append({"case": name, "mode": mode, "plant_overrides": plant, "controller_overrides": ctrl,
                          "max_abs_position_error_rad": e_p, "rms_position_error_rad": w["rms_position_error_rad"],
                          "max_abs_force_error_N": e_lam, "rms_force_error_N": w["rms_force_error_N"],
                          "peak_abs_torque_Nm": w["peak_abs_torque_Nm"],
                          "peak_abs_torque_Nm_0_10": summ["[0,10]"]["peak_abs_torque_Nm"],
                          "torque_total_variation_Nm_per_s": w["torque_total_variation_Nm_per_s"],
                          "position_error_vs_nominal": e_p / nominal[mode][0],
                          "force_error_vs_nominal": e_lam / nominal[mode][1]})
    print(f"\nrobustness, window {W510} s (scenario {SANE_START.name if SANE_START.exists() else 'defaults'}):")
    print(f"  {'case':<38} {'mode':<10} {'max|e_p| rad':>12} {'×nom':>5} {'max|λ̃| N':>10} {'×nom':>5} "
          f"{'peak|τ|':>8}")
    for r in table:
        print(f"  {r['case']:<38} {r['mode']:<10} {r['max_abs_position_error_rad']:12.3e} "
              f"{r['position_error_vs_nominal']:5.2f} {r['max_abs_force_error_N']:10.3e} "
              f"{r['force_error_vs_nominal']:5.2f} {r['peak_abs_torque_Nm']:8.3g}")
    write_results("robustness", directory=tmp_path, data={
        "description": "Max |e_p|, |λ̃| over [5,10] s of the paper scenario with a sane start under model "
                       "errors and a disturbance; written by test/test_closed_loop.py",
        "scenario": str(SANE_START.relative_to(REPO)) if SANE_START.exists() else "schema defaults + sane start",
        "window_s": [5.0, 10.0], "cases": table})          # to tmp_path: tests leave the tree clean
    # measured: worst ratio 2.65 (estimates 0.8, position), all others ≤ 1.45
    for r in table:
        assert r["position_error_vs_nominal"] <= 5.0, r
        assert r["force_error_vs_nominal"] <= 5.0, r

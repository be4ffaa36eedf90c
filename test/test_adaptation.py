"""Online link-mass adaptation (option ``adaptation``; docs/adaptation.md).

What is checked, each against an independent reference:

1. off = the paper's law as it was, bit for bit: a sampled run of config/tuned.yaml with
   ``adaptation: false`` gives the same arrays as the code of the last commit before the option
   (extracted from git, run in its own process) — np.array_equal, every array but wall-clock timing;
2. the Lyapunov identity of docs/adaptation.md along the real (continuous) closed loop, masses
   estimated 1.2 against a true 1.0: V_a = ½ sᵀM̄(φ)s + ½ z̃1ᵀz̃1 + ½ z̃2ᵀJ_mK⁻¹z̃2 + ½ φ̃ᵀΓ⁻¹φ̃
   (true M̄, φ̃ = φ − φ̂) satisfies V̇_a = −W + Π + φ̃ᵀ(ξ − Γ⁻¹φ̂̇) with V̇_a, ż1d, ż2d by 4th-order
   central differences of a 10 kHz log — the adaptation's cancellation of ξᵀφ̃ holds in the loop,
   and without the ½ φ̃ᵀΓ⁻¹φ̃ term the identity fails by exactly ξᵀφ̃;
3. φ̂ converges on the paper task (config/adaptive.yaml, sampled as fjr-sim does);
4. φ̂ never leaves its box under the task family's sensor noise, with a box tight enough that
   the projection acts.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as cs
import numpy as np
import pytest

from fjr_common.params import ParameterError
from fjr_control import sim
from fjr_control.controller import build_controller, check_force_orientation
from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_control.law import law_graph
from fjr_control.reference import blend_weight
from fjr_control.step2 import adaptation_rate
from fjr_plant.plant_config import build_plant

REPO = Path(__file__).resolve().parents[1]
TUNED = REPO / "config" / "tuned.yaml"
ADAPTIVE = REPO / "config" / "adaptive.yaml"
SANE_START = REPO / "config" / "paper_sane_start.yaml"
NO_LIMITS = {"torque_limit": [1e9, 1e9], "torque_rate_limit": [0.0, 0.0]}


def d4(y, h):
    """4th-order central first derivative on a uniform grid (interior points 2 … N−3)."""
    return (-y[4:] + 8 * y[3:-1] - 8 * y[1:-3] + y[:-4]) / (12 * h)


#: the last commit before the option existed (the paper's law as it was); git history, not a file
BEFORE_ADAPTATION = "0d51075"

_RUN_BEFORE = """
import sys, numpy as np
from fjr_control import sim
pv, cv = sim.load_config(sys.argv[1], {})
rd, _ = sim.run_sampled(pv, cv, float(sys.argv[3]))
rd.save(sys.argv[2])
"""


def test_off_is_bit_identical_to_the_law_before_adaptation(tmp_path):
    # the reference is the code itself before the option: the ROS-free packages of commit
    # BEFORE_ADAPTATION, extracted from git and run in a separate process on the same config
    if shutil.which("git") is None:
        pytest.skip("git not available")
    probe = subprocess.run(["git", "-C", str(REPO), "cat-file", "-e", BEFORE_ADAPTATION + "^{commit}"],
                           capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"commit {BEFORE_ADAPTATION} not in this clone's history (shallow clone?)")
    old = tmp_path / "before"
    old.mkdir()
    arch = subprocess.run(["git", "-C", str(REPO), "archive", BEFORE_ADAPTATION, "fjr_control", "fjr_plant",
                           "fjr_common"], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(old)], input=arch, check=True)
    env = dict(os.environ, PYTHONPATH=f"{old}:" + os.environ.get("PYTHONPATH", ""))
    ref = tmp_path / "before.npz"
    duration = 3.0
    subprocess.run([sys.executable, "-c", _RUN_BEFORE, str(TUNED), str(ref), str(duration)], env=env,
                   cwd=str(tmp_path), check=True, timeout=280)
    pv, cv = sim.load_config(TUNED, {})
    assert cv["adaptation"] is False
    rd, _ = sim.run_sampled(pv, cv, duration)
    before = np.load(ref)
    assert "phi_hat" not in before.files                 # it was the code before the option that ran
    compared = [k for k in before.files if k not in ("compute_time_s", "__meta__")]
    assert "tau" in compared and "V3" in compared
    for k in compared:
        assert np.array_equal(rd.arrays[k][:rd.size], before[k], equal_nan=True), k   # as saved
    assert np.isnan(rd["phi_hat"]).all()                # nothing adapted, nothing logged


def test_estimates_outside_the_box_are_refused():
    with pytest.raises(ParameterError, match="link_mass_estimates"):
        CONTROLLER_SCHEMA.validate({"adaptation": True, "link_mass_estimates": [1.2, 1.2],
                                    "link_mass_min": [0.5, 0.5], "link_mass_max": [1.1, 1.1]})
    with pytest.raises(ParameterError, match="link_mass_min"):
        CONTROLLER_SCHEMA.validate({"link_mass_min": [2.0, 0.5], "link_mass_max": [1.5, 1.5]})


def _along_run(rd, pv, cv):
    """The adaptive law's quantities at every logged state, and M̄ at the true masses."""
    plant = build_plant(pv)
    ctrl = build_controller(cv)
    check_force_orientation(ctrl, plant.sim.x[:plant.n])
    ind = plant.partition.independent
    Xs = np.concatenate([rd["q"], rd["qd"][:, ind], rd["qm"], rd["qmd"], rd["lam"], rd["e_lam"], rd["phi_hat"]],
                        axis=1)
    ctrl.start(Xs[0], float(rd["t"][0]))
    law = ctrl.law
    X, theta, p0, F, s1, s2, s3 = law_graph(ctrl.robot, ctrl.partition, adaptation=True)
    th = law.layout.unpack(theta)
    names = ("z1d", "z2d", "N0", "w0", "xi", "phi1", "T", "s", "z1t", "z2t", "rho", "delta", "E", "Mbar", "b",
             "phd")
    exprs = (s1.z1d, s2.z2d, s2.N0, s3.w0, s1.xi, s1.phi1, cs.vec(F.T), s1.s, s2.z1_tilde, s3.z2_tilde,
             s1.rho, s3.delta, s3.E, cs.vec(F.T.T @ F.M @ F.T), blend_weight(X.t, th["start.blend_time_s"]),
             adaptation_rate(s1, X.phi_hat, th))
    f = cs.Function("along", [X.X, X.t, theta, p0], [cs.densify(cs.SX(e)) for e in exprs])
    npts = len(rd["t"])
    args = (rd["t"][None, :], np.repeat(law.theta[:, None], npts, 1), np.repeat(law.p0[:, None], npts, 1))
    R = {k: np.array(o).T for k, o in zip(names, f.map(npts)(Xs.T, *args))}
    n = ctrl.robot.n
    Xt = Xs.copy()
    Xt[:, -n:] = pv["link_masses"]                    # M̄ at the truth: the φ̂ slot set to φ
    R["Mbar_true"] = np.array(f.map(npts)(Xt.T, *args)[names.index("Mbar")]).T.reshape(npts, n, n, order="F")
    R["T"] = R["T"].reshape(npts, n, n, order="F")
    R["th"] = law.layout.unpack(law.theta)
    R["D"] = ctrl.robot.unpack(law.p0)["rotor_inertia"][ctrl.partition.perm] / \
        ctrl.robot.unpack(law.p0)["stiffness"][ctrl.partition.perm]
    return R


def test_lyapunov_identity_with_adaptation_along_the_loop():
    # masses estimated 1.2 against a true 1.0, adapted; everything else exact (K, J_m), no
    # disturbance, no saturation: the only unknown the identity leaves is what f0 leaves (ΔN, Δw),
    # measured from the run itself. 10 kHz log, law in every RK4 stage (5 stages of 20 µs).
    pv, cv = sim.load_config(SANE_START, {
        "plant": {"rate_hz": 10000.0, "disturbance.offset": [0.0, 0.0], "disturbance.amplitude": [0.0, 0.0]},
        "controller": {**NO_LIMITS, "adaptation": True, "adaptation_gain": [1.0, 1.0],
                       "link_mass_min": [0.5, 0.5], "link_mass_max": [2.0, 2.0]}})
    cv = CONTROLLER_SCHEMA.validate({**cv, "joint_stiffness": pv["joint_stiffness"],
                                     "rotor_inertia": pv["rotor_inertia"]})
    assert cv["link_mass_estimates"] != pv["link_masses"]
    rd, _ = sim.run_continuous(pv, cv, 2.0, substeps=5)
    t = rd["t"]
    h = float(t[1] - t[0])
    R = _along_run(rd, pv, cv)
    th, D = R["th"], R["D"]
    Gam = th["adaptation_gain"]
    phi = np.asarray(pv["link_masses"], float)
    phi_t = phi - rd["phi_hat"]                        # φ̃ = φ − φ̂ (the link masses; φ order)
    s, z1t, z2t, rho = R["s"], R["z1t"], R["z2t"], R["rho"][:, 0]
    V3 = (0.5 * np.einsum("ki,kij,kj->k", s, R["Mbar_true"], s) + 0.5 * (z1t ** 2).sum(1)
          + 0.5 * (D * z2t ** 2).sum(1))
    Va = V3 + 0.5 * (phi_t ** 2 / Gam).sum(1)
    I = slice(2, -2)
    dN = d4(R["z1d"], h) - R["N0"][I]
    dw = d4(R["z2d"], h) - R["w0"][I]
    s_, z1_, z2_, rho_ = s[I], z1t[I], z2t[I], rho[I, None]
    bN = th["dN_bar"] + th["eta2"]
    bw = th["dw_bar"] + th["eta3"]
    W = ((th["psi"] * s_ ** 2).sum(1) + (th["beta1"] * z1_ ** 2).sum(1) + (th["beta2"] * z2_ ** 2).sum(1)
         + (R["xi"][I] * R["phi1"][I]).sum(1))
    Pi = ((z1_ * (dN - bN * np.tanh(rho_ * z1_))).sum(1)
          + (z2_ * D * (dw - bw * np.tanh(rho_ * z2_) - R["E"][I] * R["delta"][I])).sum(1)
          + R["b"][I, 0] * (np.einsum("ki,kji,j->k", s_, R["T"][I], th["z1_off"]) + z1_ @ th["z2_off"]))
    Pproj = (phi_t[I] * (R["xi"][I] - R["phd"][I] / Gam)).sum(1)     # 0 while the projection is idle
    tI = t[I]
    ok = (tI >= 0.05) & (np.abs(tI - cv["start.blend_time_s"]) > 2.5 * h)
    resid = d4(Va, h) - (-W + Pi + Pproj)
    rel = np.abs(resid[ok]).max() / W[ok].max()
    # without the ½ φ̃ᵀΓ⁻¹φ̃ term the mass error's ξᵀφ̃ is left uncancelled
    cross = (R["xi"][I] * phi_t[I]).sum(1)
    resid_v3 = d4(V3, h) - (-W + Pi)
    print(f"\nadaptive Lyapunov (continuous, 2 s at {1 / h:.0f} Hz): max |V̇_a + W − Π| = "
          f"{np.abs(resid[ok]).max():.2e} ({rel:.1e} of max W = {W[ok].max():.3g}); V3 alone: "
          f"{np.abs(resid_v3[ok]).max():.3g} (max |ξᵀφ̃| = {np.abs(cross[ok]).max():.3g}); "
          f"φ̂(2 s) = {rd['phi_hat'][-1].round(4)}; projection active at {np.count_nonzero(Pproj)} samples")
    assert np.all(rd["phi_hat"] > 0.5) and np.all(rd["phi_hat"] < 2.0)
    assert not np.any(Pproj)                           # the box is wide here: Proj idle, Γ ξ exactly
    # measured: max |residual| 8.6e-7 (1.8e-11 of max W = 4.8e4, 7.5e-6 of max |ξᵀφ̃| = 0.115)
    assert rel < 1e-6
    assert np.abs(resid[ok]).max() < 1e-4 * np.abs(cross[ok]).max()
    assert np.abs(resid_v3[ok]).max() > 1e3 * np.abs(resid[ok]).max()
    np.testing.assert_allclose(resid_v3[ok], cross[ok],
                               atol=1e-5 * np.abs(cross[ok]).max() + 2 * np.abs(resid[ok]).max())
    # φ̂ moved toward the truth
    assert np.all(np.abs(phi_t[-1]) < np.abs(phi_t[0]))


def test_phi_hat_converges_on_the_paper_task():
    pv, cv = sim.load_config(ADAPTIVE, {})
    assert cv["adaptation"]
    rd, summ = sim.run_sampled(pv, cv, 10.0)
    ph = rd["phi_hat"]
    phi = np.asarray(pv["link_masses"], float)
    w = summ["[5,10]"]
    print(f"\nadaptive sampled paper task: φ̂(10 s) = {ph[-1].round(4)}, max |e_p| [5,10] s = "
          f"{w['max_abs_position_error_rad']:.3g} rad, max |λ̃| = {w['max_abs_force_error_N']:.3g} N, "
          f"TV τ = {np.round(w['torque_total_variation_Nm_per_s'], 2)} N·m/s")
    assert np.all(np.abs(ph[-1] - phi) <= 0.05 * phi)       # within 5 % by 10 s
    assert np.all(ph >= cv["link_mass_min"]) and np.all(ph <= cv["link_mass_max"])
    # measured 7.2e-5 rad (fixed estimates 1.2: 3.66e-3), TV 6.9 / 2.5 N·m/s
    assert w["max_abs_position_error_rad"] <= 1.0e-3
    assert max(w["torque_total_variation_Nm_per_s"]) <= 10.0


def test_projection_keeps_phi_hat_in_its_box_under_noise():
    # the task family's noise (0.05 N, 1e-4 rad), a box that φ̂'s start transient reaches
    # (1.2 → the truth 1.0 passes below 1.05), a fast gain: the projection must stop it there
    lo, hi = [1.05, 1.05], [1.25, 1.25]
    pv, cv = sim.load_config(ADAPTIVE, {"controller": {"link_mass_min": lo, "link_mass_max": hi,
                                                        "adaptation_gain": [5.0, 5.0]}})
    rd, _ = sim.run_sampled(pv, cv, 4.0, angle_noise=1e-4, force_noise=0.05, seed=3)
    ph = rd["phi_hat"]
    assert np.isfinite(ph).all()
    assert np.all(ph >= lo) and np.all(ph <= hi)
    at_bound = np.isclose(ph, lo, rtol=0, atol=1e-12).any(1)
    print(f"\nprojection under noise: φ̂ in [{ph.min(0).round(4)}, {ph.max(0).round(4)}], "
          f"at the lower bound in {at_bound.mean():.0%} of samples")
    assert at_bound.any()                               # the projection acted

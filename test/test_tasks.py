"""The task family and the controller study (bench/tasks.py, bench/study_tasks.py), on a subset.

A few tasks × every controller, 4 s each, offline (run_sampled): the table is written (to
pytest's tmp_path), the smooth sliding-mode controllers stay bounded, and the paper's law
with its robust terms off measurably loses to the law as printed. The full family is a
benchmark (``make study-tasks``), not a test. Also: every baseline kind runs in both
loop modes with the law's signature, the boundedness rule, and the noise options of ours
(force measurement filter, angle observer) against the law without them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
if str(REPO / "bench") not in sys.path:
    sys.path.insert(0, str(REPO / "bench"))

import study_tasks
from tasks import TASKS, TEST_TASKS, command, elbow_angle, task_overrides

from fjr_control import sim
from fjr_control.law import OUTPUT_NAMES
from fjr_control.rundata import RunData

DURATION = 4.0


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "tasks.json"
    rc = study_tasks.main(["--tasks", ",".join(TEST_TASKS), "--duration", str(DURATION), "--out", str(out)])
    assert rc == 0
    return json.loads(out.read_text())


def test_table_is_written_for_every_pair(study):
    rows = {(r["task"], r["controller"]): r for r in study["rows"]}
    assert set(rows) == {(t, c) for t in TEST_TASKS for c in study_tasks.CONTROLLERS}
    for r in rows.values():
        assert isinstance(r["bounded"], bool)
        if "max_e_p" in r:
            for k in ("max_e_p", "rms_e_p", "max_e_lam", "rms_e_lam", "peak_tau", "tv"):
                assert np.isfinite(r[k]) and r[k] >= 0, (r["task"], r["controller"], k)
            assert r["rms_e_p"] <= r["max_e_p"] and r["rms_e_lam"] <= r["max_e_lam"]
    assert set(study["summary"]) == set(study_tasks.CONTROLLERS)


def test_sliding_mode_controllers_stay_bounded(study):
    for r in study["rows"]:
        if r["controller"] in ("paper", "paper_robust_off", "tuned"):
            assert r["bounded"], r
            assert r["peak_tau_all"] <= 200.0 + 1e-9


def test_robust_terms_off_loses_somewhere(study):
    """What the robust terms buy: the printed law's position error is several times smaller
    (measured on the full family: ≈ 5× on the paper task, 2–7× elsewhere; bench/results/tasks.json)."""
    rows = {(r["task"], r["controller"]): r for r in study["rows"]}
    ratios = [rows[(t, "paper_robust_off")]["max_e_p"] / rows[(t, "paper")]["max_e_p"] for t in TEST_TASKS]
    assert max(ratios) >= 2.0, ratios


def test_bounded_rule():
    n = 2
    t = np.arange(0, 2.0001, 1e-3)
    rd = RunData(n, 1, len(t))
    for tk in t:
        tau = [150.0, 0.0] if 0.5 <= tk < 0.65 else [10.0, 0.0]     # at the limit for 0.15 s
        rd.append(t=tk, q=[0, 0], qd=[0, 0], qm=[0, 0], qmd=[0, 0], lam=[5.0], lamd_task=[5.0], q2=[0.5],
                  q2d_task=[0.5 + 0.01], tau=tau)
    m = study_tasks.metrics(rd, [150.0, 150.0])
    assert not m["bounded"] and m["longest_at_limit_s"] == pytest.approx(0.15, abs=2e-3)
    assert m["max_e_p"] == pytest.approx(0.01)
    m = study_tasks.metrics(rd, [200.0, 200.0])
    assert m["bounded"] and m["longest_at_limit_s"] == 0.0


def test_tasks_are_well_formed():
    assert len(TASKS) >= 40
    for name in TASKS:
        plant, ctrl, loop = task_overrides(name)
        pv, cv = sim.load_config(REPO / "config" / "tuned.yaml", {"plant": plant, "controller": ctrl})
        assert pv["constraint.normal_angle"] == cv["constraint.normal_angle"]  # the wall is known exactly
        assert set(loop) == {"delay_periods", "angle_noise", "force_noise", "seed"}
        assert command(name).startswith("fjr-sim config/tuned.yaml --mode sampled")
    # elbow angles put the tip on the wall, both branches
    for branch in ("down", "up"):
        qe = elbow_angle(0.5, 0.0, 1.0, branch)
        assert np.cos(0.5) + np.cos(0.5 + qe) == pytest.approx(1.0)
    assert elbow_angle(0.5) == pytest.approx(-1.948, abs=1e-3)


@pytest.mark.parametrize("kind", ["rigid_computed_torque", "pd_pi"])
def test_baseline_kinds_run_in_both_modes(kind):
    pv, cv = sim.load_config(REPO / "config" / "tuned.yaml", {"controller": {"kind": kind}})
    rd_s, s_s = sim.run_sampled(pv, cv, 0.5)
    rd_c, s_c = sim.run_continuous(pv, cv, 0.5, substeps=5)
    for rd in (rd_s, rd_c):
        assert np.all(np.isfinite(rd["tau"])) and np.all(np.isfinite(rd["e_lam"]))
        # the e_λ slot is ∫λ̃ dt: it starts at 0 and moves with the force error
        assert rd["e_lam"][0, 0] == 0.0
    assert np.all(rd_s["s"] == 0.0)                      # outputs the baseline does not have
    # sampled and continuous agree over the first half second (no limit active)
    assert np.max(np.abs(rd_s["q2"] - rd_c["q2"])) < 1e-3


def test_baseline_signature_matches_the_law():
    from fjr_control.controller import build_controller
    for kind in ("smooth_sliding_mode", "rigid_computed_torque", "pd_pi"):
        _, cv = sim.load_config(REPO / "config" / "tuned.yaml", {"controller": {"kind": kind,
                                                                                 "force_measurement_filter_hz": 0.0}})
        f = build_controller(cv).law.function
        assert f.name_out() == list(OUTPUT_NAMES)
        assert f.name_in() == ["X", "t", "theta", "p0"]
        assert f.size1_in(0) == 9


def test_noise_options_cut_torque_variation():
    """Force filter at 5 Hz + angle observer at 0.05 Hz (ours) against the same law without
    them, 4 s, both noises (0.05 N, 1e-4 rad, seed 1): TV over [2, 4] s (measured over
    [5, 10] s of 10 s, bench/README.md: 1.2·10⁴ N·m/s without, 21 with)."""
    base = {"force_measurement_filter_hz": 0.0, "angle_observer_hz": 0.0}
    pv, cv0 = sim.load_config(REPO / "config" / "tuned.yaml", {"controller": base})
    _, cv1 = sim.load_config(REPO / "config" / "tuned.yaml",
                             {"controller": {"force_measurement_filter_hz": 5.0, "angle_observer_hz": 0.05}})
    tv = []
    for cv in (cv0, cv1):
        rd, s = sim.run_sampled(pv, cv, DURATION, angle_noise=1e-4, force_noise=0.05, seed=1)
        tv.append(max(s["[2,10]"]["torque_total_variation_Nm_per_s"]))
    assert tv[0] > 1e3
    assert tv[1] <= 50.0, tv


def test_force_filter_keeps_the_measured_force_out_of_tau():
    """With the force measurement filter on, λ enters f0 only in ζ̇1, so z1d depends on ζ3,
    N0 on ζ2, w0 on ζ1 and τ not on λ at all (step1.py): ∂τ/∂λ = 0, ∂τ/∂ζ1 ≠ 0."""
    import casadi as cs
    from fjr_control.controller import build_controller, law_parameters
    _, cv = sim.load_config(REPO / "config" / "tuned.yaml", {"controller": {"force_measurement_filter_hz": 5.0}})
    ctrl = build_controller(cv)
    f = ctrl.law.function
    X = cs.SX.sym("X", f.size1_in(0))
    t = cs.SX.sym("t")
    tau = f(X, t, ctrl.law.theta, ctrl.law.p0)[0]
    n, k, m = 2, 1, 1
    i_lam, i_z = 3 * n + k, 3 * n + k + 2 * m
    J = cs.Function("J", [X, t], [cs.jacobian(tau, X)])
    rng = np.random.default_rng(3)
    x = np.array([0.5, -1.948, 0.1, 0.6, -1.9, 0.2, -0.1, 5.0, 0.05, 5.1, 5.0, 4.9])
    for _ in range(3):
        Jx = np.array(J(x + rng.normal(0, 0.01, x.size), 2.3))
        assert np.all(Jx[:, i_lam] == 0.0)
        assert np.linalg.norm(Jx[:, i_z]) > 1e-3          # ζ1 (first block of ζ) does reach τ
    assert law_parameters(cv, ctrl.partition)["force_measurement_filter_hz"] == 5.0


def test_force_filter_advance_is_exact():
    from fjr_control.controller import build_controller
    _, cv = sim.load_config(REPO / "config" / "tuned.yaml", {"controller": {"force_measurement_filter_hz": 5.0}})
    law = build_controller(cv).law
    w = 2 * np.pi * 5.0
    z0 = np.array([4.0, 4.5, 5.0])
    lam = np.array([6.0])
    h = 1e-3
    z = law.advance_zeta(z0, lam, h)
    # reference: RK4 with 1000 substeps of the chain ζ̇1 = ω(λ − ζ1), ζ̇j = ω(ζj−1 − ζj)
    def f(y):
        return w * (np.array([lam[0], y[0], y[1]]) - y)
    y, dt = z0.copy(), h / 1000
    for _ in range(1000):
        k1 = f(y); k2 = f(y + dt / 2 * k1); k3 = f(y + dt / 2 * k2); k4 = f(y + dt * k3)  # noqa: E702 - RK4's stages on one line
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(z, y, rtol=0, atol=1e-12)

"""fjr-identify (fjr_control/identify.py), ROS-free: the regressor against the model's own M, C,
G; recovery of the simulated plant's masses, stiffness and rotor inertia from closed-loop runs of
config/excitation.yaml (clean, and with the task family's sensor noise); the torque predicted on
a held-out run; the refusal of a recording that does not excite the parameters; the command line.

The runs are fjr-sim's sampled loop (``run_sampled``, what ``fjr-sim --mode sampled`` runs), 20 s
each, the plant's truths those of config/*.yaml: masses 1 kg, K = 20 N·m/rad, J_m = 0.5 kg·m².
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fjr_common.params import ParameterError, load_yaml_section
from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_control.identify import (PoorExcitation, Regressor, filter_signals, identify, load_recording,
                                  predict_torque, recording_from_run_data, torque_prediction_error)
from fjr_control.sim import load_config, run_sampled

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
EXCITATION = CONFIG / "excitation.yaml"
sys.path.insert(0, str(ROOT / "bench"))
from tasks import TASKS

NOISE = TASKS["noise_both"]["loop"]          # angle_noise 1e-4 rad on q, q_m; force_noise 0.05 N on λ; seed
DURATION = 20.0
# a constant reference, started on it: shoulder at π/4 and λ(0) = λd
CONSTANT = {"plant": {"initial.joint_positions": [np.pi / 4, -2.0]},
            "controller": {"reference.q2d.amplitude": [0.0], "reference.lambda_d.amplitude": [0.0]}}


def simulate(config, duration=DURATION, overrides=None, **loop):
    """A recording of a sampled closed-loop run and the plant's truths (values of PLANT_SCHEMA)."""
    pv, cv = load_config(config, overrides)
    rd, _ = run_sampled(pv, cv, duration, **loop)
    return recording_from_run_data(rd, pv, str(config)), pv      # pv holds the robot description


def as_measured(rec, angle_noise, force_noise, seed, **_):
    """The recording as the controller measured it: run_sampled records the plant's true q, q_m,
    λ and adds noise only to what the controller reads, drawing per sample n values for q, n for
    q_m, m for λ from numpy's default_rng(seed). Replayed here in that order, so the recorded noise
    is the one the controller answered (if the order ever differs, it is independent noise of the
    same level, an easier case)."""
    g = np.random.default_rng(seed)
    q, qm, lam = rec.q.copy(), rec.qm.copy(), rec.lam.copy()
    n, m = q.shape[1], lam.shape[1]
    for k in range(len(q)):
        q[k] += g.normal(0.0, angle_noise, n)
        qm[k] += g.normal(0.0, angle_noise, n)
        lam[k] += g.normal(0.0, force_noise, m)
    return dataclasses.replace(rec, q=q, qm=qm, lam=lam)


def check_recovered(est, pv):
    np.testing.assert_allclose(est.masses, pv["link_masses"], rtol=0.02)
    np.testing.assert_allclose(est.stiffness, pv["joint_stiffness"], rtol=0.05)
    np.testing.assert_allclose(est.rotor_inertia, pv["rotor_inertia"], rtol=0.05)
    assert np.all(est.std > 0) and np.all(np.isfinite(est.std))


@pytest.fixture(scope="module")
def excitation():
    return simulate(EXCITATION)


@pytest.fixture(scope="module")
def excitation_noisy():
    loop = {k: NOISE[k] for k in ("angle_noise", "force_noise", "seed")}
    rec, pv = simulate(EXCITATION, **loop)
    return as_measured(rec, **loop), pv


# --------------------------------------------------------------------------- the regressor
@pytest.mark.parametrize("config", ["tuned.yaml", "three_link.yaml", "circle.yaml"])
def test_regressor_reproduces_the_models_M_C_G(config):
    """Y(q, q̇, q̈) φ = M(q) q̈ + C(q, q̇) q̇ + G(q) at random points and masses, against the model's
    own M, C, G (FlexibleJointRobot); A the model's constraint Jacobian."""
    pv, _ = load_config(CONFIG / config)
    reg = Regressor(pv)
    robot, n = reg.robot, reg.n
    rng = np.random.default_rng(7)
    N = 50
    q, qd, qdd = (rng.uniform(-3, 3, (N, n)) for _ in range(3))
    Y, A = reg.rows(q, qd, qdd)
    for k in range(N):
        phi = rng.uniform(0.2, 5.0, n)
        p = reg.p.copy()
        p[robot.layout.masses] = phi
        lhs = (np.asarray(robot.M(q[k], p)) @ qdd[k] + np.asarray(robot.C(q[k], qd[k], p)) @ qd[k]
               + np.asarray(robot.G(q[k], p)).ravel())
        np.testing.assert_allclose(Y[k] @ phi, lhs, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(A[k], np.asarray(robot.A(q[k], p)), rtol=1e-12, atol=1e-14)


# --------------------------------------------------------------------------- recovery
def test_recovers_the_plants_parameters(excitation):
    rec, pv = excitation
    est = identify(rec)
    print("\n" + est.table())
    check_recovered(est, pv)
    assert est.condition < 100
    assert est.torque_delay == 0             # lockstep: τ_k acts over [t_k, t_k+1)
    assert min(est.lambda_shift_residuals, key=est.lambda_shift_residuals.get) == 0.0


def test_recovers_the_parameters_with_the_task_familys_sensor_noise(excitation_noisy):
    rec, pv = excitation_noisy
    est = identify(rec)
    print("\n" + est.table())
    check_recovered(est, pv)


def test_a_fitted_viscous_friction_is_near_zero_on_a_plant_without_it(excitation):
    rec, pv = excitation
    est = identify(rec, friction=True)
    check_recovered(est, pv)
    # b q̇_m against the torque it would explain: |b| q̇_m,rms below 1e-3 of τ_rms
    assert np.all(np.abs(est.friction_coefficients) * np.sqrt(np.mean(rec.qmd**2, axis=0))
                  < 1e-3 * np.sqrt(np.mean(rec.tau**2, axis=0)))


def test_a_command_delay_of_one_period_is_found():
    rec, pv = simulate(EXCITATION, 10.0, delay_periods=1)
    est = identify(rec)
    assert est.torque_delay == 1
    check_recovered(est, pv)


def test_the_identified_model_predicts_the_torque_of_a_held_out_run(excitation_noisy):
    """Fitted on the excitation run (with noise), predicting τ = J_m q̈_m + K (q_m − q) on the
    paper's task (config/tuned.yaml), another reference, another noise realisation."""
    est = identify(excitation_noisy[0])
    loop = {"angle_noise": NOISE["angle_noise"], "force_noise": NOISE["force_noise"], "seed": 2}
    held, _ = simulate(CONFIG / "tuned.yaml", 10.0, **loop)
    held = as_measured(held, **loop)
    rel = torque_prediction_error(held, est)
    print(f"\nheld-out torque prediction: RMS error / RMS torque = {', '.join(f'{r:.2e}' for r in rel)}")
    tau_hat, tau = predict_torque(held, est)
    assert tau_hat.shape == tau.shape
    assert np.all(rel < 1e-3)


# --------------------------------------------------------------------------- poor excitation
@pytest.mark.parametrize("noisy", [False, True], ids=["clean", "noise"])
def test_a_constant_reference_is_refused_naming_the_rotor_inertias(noisy):
    loop = {k: NOISE[k] for k in ("angle_noise", "force_noise", "seed")} if noisy else {}
    rec, _ = simulate(CONFIG / "tuned.yaml", 10.0, CONSTANT, **loop)
    if noisy:
        rec = as_measured(rec, **loop)
    with pytest.raises(PoorExcitation) as e:
        identify(rec)
    msg = str(e.value)
    print("\n" + msg)
    assert "J_m1" in msg and "J_m2" in msg and "condition number" in msg
    assert f"{e.value.estimate.condition:.3g}" in msg and e.value.estimate.condition > 100
    assert "m_1" not in e.value.estimate.weak and "k_1" not in e.value.estimate.weak


# --------------------------------------------------------------------------- input checks
def _without(rec, rows):
    return dataclasses.replace(rec, **{k: np.delete(getattr(rec, k), rows, axis=0)
                                       for k in ("t", "q", "qd", "qm", "qmd", "lam", "tau")})


def test_a_recording_with_gaps_is_identified_from_its_gap_free_pieces(excitation):
    """States missed or skipped (a realtime plant's late ticks, a recorder that lost messages): the
    pieces between the gaps are filtered on their own; one too short for the filter is left out."""
    rec, pv = excitation
    holed = _without(rec, [5000, 5100, 12000])           # pieces of 5000, 99 (too short), 6899, 8000
    est = identify(holed)
    assert est.segments == 3 and est.torque_delay == 0
    check_recovered(est, pv)
    whole = identify(rec)
    assert est.samples < whole.samples


def test_bad_recordings_get_a_clear_error(excitation, tmp_path):
    rec, _ = excitation
    short = dataclasses.replace(rec, **{k: getattr(rec, k)[:150] for k in ("t", "q", "qd", "qm", "qmd", "lam", "tau")})
    with pytest.raises(ParameterError, match="no gap-free piece of at least 204 samples"):
        identify(short)
    with pytest.raises(ParameterError, match="largest step 0.002 s at t = "):
        identify(_without(rec, list(range(100, len(rec.t), 101))))
    with pytest.raises(ParameterError, match="not uniformly sampled"):
        filter_signals(_without(rec, [100]))
    with pytest.raises(ParameterError, match="no such file"):
        load_recording(tmp_path / "missing.npz")
    (tmp_path / "x.csv").write_text("1,2\n")
    with pytest.raises(ParameterError, match="unknown recording type"):
        load_recording(tmp_path / "x.csv")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ParameterError, match="not fjr run data"):
        load_recording(tmp_path / "other.npz")


def test_missing_samples_are_named():
    pv, cv = load_config(EXCITATION)
    rd, _ = run_sampled(pv, cv, 0.5)
    rd.arrays["qmd"][200, 1] = np.nan
    with pytest.raises(ParameterError, match="'qmd' is missing or not finite in 1 samples"):
        recording_from_run_data(rd, pv, "r")


# --------------------------------------------------------------------------- command line
def fjr_identify(*args, cwd):
    return subprocess.run([sys.executable, "-m", "fjr_control.identify", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_command_line_writes_the_controllers_parameters(tmp_path):
    pv, cv = load_config(EXCITATION)
    rd, _ = run_sampled(pv, cv, DURATION)
    rd.save(tmp_path / "run.npz")
    r = fjr_identify(tmp_path / "run.npz", "--out", tmp_path / "id.yaml", "--json", tmp_path / "id.json",
                     cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "condition number" in r.stdout and "J_m2" in r.stdout
    # the controller reads it after its main file: the estimates replace its own
    own = load_yaml_section(EXCITATION, "controller")
    ident = load_yaml_section(tmp_path / "id.yaml", "controller")
    assert set(ident) == {"link_mass_estimates", "joint_stiffness", "rotor_inertia"}
    cv2 = CONTROLLER_SCHEMA.validate({**own, **ident})
    np.testing.assert_allclose(cv2["link_mass_estimates"], pv["link_masses"], rtol=0.02)
    np.testing.assert_allclose(cv2["joint_stiffness"], pv["joint_stiffness"], rtol=0.05)
    np.testing.assert_allclose(cv2["rotor_inertia"], pv["rotor_inertia"], rtol=0.05)
    js = json.loads((tmp_path / "id.json").read_text())
    assert js["condition_number"] < 100 and js["torque_delay_periods"] == 0
    assert set(js["parameters"]) == {"m_1", "m_2", "k_1", "k_2", "J_m1", "J_m2"}


def test_command_line_refuses_a_constant_reference_and_bad_input(tmp_path):
    pv, cv = load_config(CONFIG / "tuned.yaml", CONSTANT)
    rd, _ = run_sampled(pv, cv, 5.0)
    rd.save(tmp_path / "const.npz")
    r = fjr_identify(tmp_path / "const.npz", "--out", tmp_path / "id.yaml", cwd=tmp_path)
    assert r.returncode == 1
    assert "does not excite J_m1, J_m2" in r.stderr and "condition number" in r.stderr
    assert not (tmp_path / "id.yaml").exists()
    r = fjr_identify(tmp_path / "nothing.npz", cwd=tmp_path)
    assert r.returncode == 2 and "no such file" in r.stderr
    r = fjr_identify(tmp_path / "const.npz", "--window-s", "0.002", cwd=tmp_path)
    assert r.returncode == 2 and "polyorder + 2" in r.stderr
    r = fjr_identify(tmp_path / "run.mcap", cwd=tmp_path)
    assert r.returncode == 2

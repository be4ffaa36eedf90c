"""fjr-sim as a user runs it: the console command, its files, its errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fjr_control.rundata import RunData

ROOT = Path(__file__).resolve().parents[1]
REQUIRED = ("mode", "control_rate_hz", "duration_s", "max_constraint_residual", "refused_messages",
            "deadline_misses")
WINDOW_FIELDS = ("max_abs_position_error_rad", "rms_position_error_rad", "max_abs_force_error_N",
                 "rms_force_error_N", "peak_abs_torque_Nm")


def fjr_sim(*args, cwd):
    return subprocess.run([sys.executable, "-m", "fjr_control.sim", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def both_modes(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    r = fjr_sim(ROOT / "config" / "tuned.yaml", "--duration", "6", "--out", out, "--name", "t", cwd=out)
    assert r.returncode == 0, r.stderr
    return out, r.stdout


def test_writes_summary_with_required_fields(both_modes):
    out, stdout = both_modes
    for mode in ("sampled", "continuous"):
        s = json.loads((out / f"t_{mode}.json").read_text())
        for k in REQUIRED:
            assert k in s, k
        assert s["mode"] == mode
        assert s["control_rate_hz"] == 1000.0
        assert s["duration_s"] == pytest.approx(6.0)
        for w in ("[0,10]", "[2,10]", "[5,10]"):
            for k in WINDOW_FIELDS:
                assert np.isfinite(s[w][k]), (w, k)
        # the windows are nested, so the worst error can only shrink from [0,10] to [5,10]
        assert s["[5,10]"]["max_abs_position_error_rad"] <= s["[0,10]"]["max_abs_position_error_rad"]
        assert s["max_constraint_residual"] < 1e-10
        assert mode in stdout


def test_run_data_round_trip_and_agrees_with_summary(both_modes):
    out, _ = both_modes
    rd = RunData.load(out / "t_sampled.npz")
    s = json.loads((out / "t_sampled.json").read_text())
    assert rd.size == 6001
    sel = rd["t"] >= 5.0 - 1e-9
    e_p = np.max(np.abs(rd["q2d_task"] - rd["q2"])[sel])
    assert e_p == pytest.approx(s["[5,10]"]["max_abs_position_error_rad"], rel=1e-12)
    assert rd.meta["joint_names"] == ["shoulder", "elbow"]


def test_sampled_and_continuous_agree(both_modes):
    """The mass error, not the 1 kHz sampling, limits tracking: both modes within 20 %."""
    out, _ = both_modes
    a = json.loads((out / "t_sampled.json").read_text())["[5,10]"]
    b = json.loads((out / "t_continuous.json").read_text())["[5,10]"]
    for k in ("max_abs_position_error_rad", "max_abs_force_error_N"):
        assert a[k] == pytest.approx(b[k], rel=0.2), k


def test_bad_override_names_the_parameter(tmp_path):
    r = fjr_sim(ROOT / "config" / "tuned.yaml", "--mode", "sampled", "--duration", "0.1",
                "--set", "controller.rho_max=-1", "--out", tmp_path, cwd=tmp_path)
    assert r.returncode == 2
    assert "'rho_max'" in r.stderr


def test_unknown_parameter_in_file_names_it(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("/**/controller:\n  ros__parameters:\n    beta_one: [1.0, 2.0]\n")
    r = fjr_sim(cfg, "--mode", "sampled", "--duration", "0.1", "--out", tmp_path, cwd=tmp_path)
    assert r.returncode == 2
    assert "'beta_one'" in r.stderr

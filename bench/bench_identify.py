"""fjr-identify on simulated recordings: time, accuracy, uncertainty, conditioning.

    python bench/bench_identify.py      # ~2 min; writes bench/results/identify.json

* **Time**: a 60 s recording of config/excitation.yaml at 1 kHz (fjr-sim's sampled loop, saved
  and read back as ``.npz``), from reading the file to the estimates, as ``fjr-identify`` does
  (``load_recording`` + ``identify``), wall and CPU time of this process (the CPU time is the
  figure to read on a shared host); clean and with the task family's sensor noise.
* **Accuracy**: the estimates against the plant's truths, and the torque predicted on a held-out
  run (the paper's task, config/tuned.yaml, 10 s, its own noise): RMS error / RMS torque.
* **Uncertainty**: the reported standard uncertainty against the scatter of the estimates over
  five noise seeds (20 s runs): the formula assumes independent residuals, the filter does not
  give them.
* **Conditioning**: the condition number on the excitation, the paper's task, a constant
  reference, and the three-link arm (config/three_link.yaml, its own references).
* **Unmodelled torque**: the excitation and a constant reference with a disturbance τ_d the
  identified model lacks (0.2 and 2 N·m at 1 Hz on both joints; 2 N·m is the task family's):
  what the condition limit guards against.

The noisy recordings are the ones the controller measured (test/test_identify.py ``as_measured``).
"""

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from common import write_results
from tasks import TASKS

from fjr_control.identify import (PoorExcitation, identify, load_recording, recording_from_run_data,
                                  torque_prediction_error)
from fjr_control.sim import load_config, run_sampled
from test_identify import CONSTANT, as_measured

ROOT = Path(__file__).resolve().parents[1]
EXC = ROOT / "config" / "excitation.yaml"
NOISE = {k: TASKS["noise_both"]["loop"][k] for k in ("angle_noise", "force_noise", "seed")}


def simulate(cfg, duration, overrides=None, noise=None):
    pv, cv = load_config(cfg, overrides)
    rd, _ = run_sampled(pv, cv, duration, **(noise or {}))
    return rd, pv


def truths(pv):
    return {"link_masses": pv["link_masses"], "joint_stiffness": pv["joint_stiffness"],
            "rotor_inertia": pv["rotor_inertia"]}


def errors(est, pv):
    return {"link_masses": list(est.masses / np.asarray(pv["link_masses"]) - 1),
            "joint_stiffness": list(est.stiffness / np.asarray(pv["joint_stiffness"]) - 1),
            "rotor_inertia": list(est.rotor_inertia / np.asarray(pv["rotor_inertia"]) - 1)}


def timed_60s(noise, tmp):
    rd, pv = simulate(EXC, 60.0, noise=noise)
    rec0 = recording_from_run_data(rd, pv, "exc")
    if noise:
        rec0 = as_measured(rec0, **noise)
        rd.arrays["q"][:] = rec0.q
        rd.arrays["qm"][:] = rec0.qm
        rd.arrays["lam"][:] = rec0.lam
    path = Path(tmp) / f"exc_{'noise' if noise else 'clean'}.npz"
    rd.save(path)
    t0, c0 = time.perf_counter(), time.process_time()
    rec = load_recording(path)
    est = identify(rec)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return est, pv, wall, cpu


def main():
    out = {"truths": None, "runs_60s": {}, "held_out": {}, "seeds": {}, "conditioning": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for label, noise in (("clean", None), ("noise", NOISE)):
            est, pv, wall, cpu = timed_60s(noise, tmp)
            out["truths"] = truths(pv)
            out["runs_60s"][label] = {"identify_wall_s": wall, "identify_cpu_s": cpu, "identify_inside_s": est.seconds,
                                      "samples": est.samples, "estimate": est.to_dict(),
                                      "relative_error": errors(est, pv)}
            print(f"60 s {label}: identified in {wall:.2f} s wall, {cpu:.2f} s CPU (file to estimates), "
                  f"condition {est.condition:.3g}")
            print(est.table())
            if label == "noise":
                fit = est
    # held out: the paper's task, its own noise seed
    held_noise = dict(NOISE, seed=2)
    rd, pv = simulate(ROOT / "config" / "tuned.yaml", 10.0, noise=held_noise)
    held = as_measured(recording_from_run_data(rd, pv, "tuned"), **held_noise)
    rel = torque_prediction_error(held, fit)
    out["held_out"] = {"config": "config/tuned.yaml", "duration_s": 10.0, "noise": held_noise,
                       "fitted_on": "60 s excitation with noise",
                       "rms_torque_error_over_rms_torque": list(rel)}
    print(f"held-out torque prediction (paper task): RMS error / RMS torque = {', '.join(f'{r:.2e}' for r in rel)}")
    # uncertainty vs scatter over seeds
    ests = []
    for seed in range(1, 6):
        noise = dict(NOISE, seed=seed)
        rd, pv = simulate(EXC, 20.0, noise=noise)
        ests.append(identify(as_measured(recording_from_run_data(rd, pv, "exc"), **noise)))
    vals = np.array([e.values for e in ests])
    stds = np.array([e.std for e in ests])
    out["seeds"] = {"duration_s": 20.0, "seeds": [1, 2, 3, 4, 5], "names": ests[0].names,
                    "mean": list(vals.mean(0)), "scatter_std": list(vals.std(0, ddof=1)),
                    "reported_std_mean": list(stds.mean(0)),
                    "scatter_over_reported": list(vals.std(0, ddof=1) / stds.mean(0))}
    print("over 5 seeds: " + ", ".join(f"{n} scatter {s:.2g} / reported {r:.2g}"
                                       for n, s, r in zip(ests[0].names, vals.std(0, ddof=1), stds.mean(0))))
    # conditioning
    cases = (("excitation", EXC, None, None), ("paper_task", ROOT / "config" / "tuned.yaml", None, None),
             ("constant_reference", ROOT / "config" / "tuned.yaml", CONSTANT, None),
             ("constant_reference_noise", ROOT / "config" / "tuned.yaml", CONSTANT, NOISE),
             ("three_link", ROOT / "config" / "three_link.yaml", None, None))
    for name, cfg, over, noise in cases:
        rd, pv = simulate(cfg, 20.0, over, noise)
        rec = recording_from_run_data(rd, pv, name)
        if noise:
            rec = as_measured(rec, **noise)
        try:
            est = identify(rec)
            refused = False
        except PoorExcitation as e:
            est, refused = e.estimate, True
        out["conditioning"][name] = {"config": str(cfg.relative_to(ROOT)), "duration_s": 20.0,
                                     "condition_number": est.condition, "refused": refused, "weak": est.weak,
                                     "relative_error": errors(est, pv)}
        print(f"{name}: condition {est.condition:.3g}{' refused: ' + ', '.join(est.weak) if refused else ''}; "
              f"max relative error {max(abs(x) for v in errors(est, pv).values() for x in v):.2e}")
    out["unmodelled_disturbance"] = {}
    for amp in (0.2, 2.0):
        for name, cfg, over in (("excitation", EXC, {}),
                                ("constant_reference", ROOT / "config" / "tuned.yaml", CONSTANT)):
            o = {"plant": {**over.get("plant", {}), "disturbance.amplitude": [amp, amp],
                           "disturbance.frequency_hz": [1.0, 1.0]}, "controller": over.get("controller", {})}
            rd, pv = simulate(cfg, 20.0, o)
            est = identify(recording_from_run_data(rd, pv, name), check=False)
            key = f"{name}_{amp:g}Nm_1Hz"
            out["unmodelled_disturbance"][key] = {"condition_number": est.condition, "weak": est.weak,
                                                  "relative_error": errors(est, pv)}
            print(f"{key}: condition {est.condition:.3g}, relative error of J_m "
                  f"{', '.join(f'{x:+.2e}' for x in errors(est, pv)['rotor_inertia'])}, of the masses "
                  f"{', '.join(f'{x:+.2e}' for x in errors(est, pv)['link_masses'])}")
    print(write_results("identify", out))


if __name__ == "__main__":
    main()

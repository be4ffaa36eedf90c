"""The task family: named tasks beyond the paper's one, each an override set on any controller's file.

A task is plant overrides, controller overrides (what the controller is told about the
task: references, model estimates, the wall) and loop options (``run_sampled``'s
delay, seeded sensor noise). Every task runs on a controller's parameter file:

    python bench/tasks.py --list                      # names and one-line notes
    python bench/tasks.py --command wall_angle_+0.6   # the fjr-sim line for it on config/tuned.yaml
    fjr-sim config/tuned.yaml --mode sampled --set plant.rate_hz=500 ... --delay-periods 1 --force-noise 0.05

The base task is the paper's §4: q2d = π/4 + (π/24) sin(πt) on the shoulder, λd = 5 +
sin(πt) N, the wall x = 1, estimates 1.2 against true masses 1, 1 kHz, no delay, no
noise, no disturbance. Each other task changes one axis, or a few (``combo_*``):

* references: q2d offsets across the reachable range on both elbow branches (the
  constraint is reachable while |d − cos(q_s − θ)| < 1; every reference keeps ≤ 0.85),
  amplitudes up to 0.4 rad, frequencies up to 1.5 Hz, a smooth step (0.6 rad in the 1 s
  C⁴ start blend, reference.py); λd offsets 2–20 N, amplitudes 40 % of the offset,
  up to 2 Hz;
* model error: mass estimates 0.6 and 1.6 of the truth, each link on its own (the other
  exact) and crossed; stiffness and rotor-inertia models ±25 %;
* disturbance: τ_d = 2 sin(2π f t) N·m on both joints, f = 0.2, 1, 5 Hz;
* sensors: white noise 1e-4 rad on q and q_m, 0.05 N on λ, alone and together (seed 1);
* surfaces: wall normal angle ±0.6 rad, offsets 0.6 and 1.6 m (reference moved with it);
* loop: 250 Hz, 500 Hz, 2 kHz; one and two periods of command delay.

Tasks off the paper's elbow-down branch or wall set ``force_filter_orientation: auto``
(the sign of Λ_λ that pushes into the surface there, step1.py): a no-op for the
baselines and where the given sign is already right.
"""

from __future__ import annotations

import argparse
import math
import sys

PI = math.pi
QS0 = PI / 4                      # the paper's shoulder offset
LOOP_DEFAULTS = {"delay_periods": 0, "angle_noise": 0.0, "force_noise": 0.0, "seed": 1}

__all__ = ["TASKS", "TUNING_TASKS", "TEST_TASKS", "task_overrides", "elbow_angle", "LOOP_DEFAULTS"]


def elbow_angle(q_s: float, theta: float = 0.0, d: float = 1.0, branch: str = "down") -> float:
    """Elbow angle that puts the tip on n·x = d (unit links), n = (cos θ, sin θ)."""
    c = d - math.cos(q_s - theta)
    if abs(c) >= 1.0:
        raise ValueError(f"shoulder {q_s} cannot reach the wall (θ={theta}, d={d})")
    a = math.acos(c)
    return theta - q_s - a if branch == "down" else theta - q_s + a


def _check_reach(offset, amp, theta, d):
    for qs in (offset - amp, offset, offset + amp):
        assert abs(d - math.cos(qs - theta)) <= 0.85 + 1e-9, (offset, amp, theta, d)


def make(*, q_offset=QS0, q_amp=PI / 24, q_hz=0.5, q_start=None, branch="down", lam_offset=5.0,
         lam_amp=1.0, lam_hz=0.5, theta=0.0, d=1.0, estimates=(1.2, 1.2), stiffness_model=None,
         rotor_model=None, dist_amp=0.0, dist_hz=0.0, rate=None, delay=0, angle_noise=0.0,
         force_noise=0.0, note=""):
    """One task from its axes (defaults: the paper's task)."""
    _check_reach(q_offset, abs(q_amp), theta, d)
    qs0 = 0.5 if (q_start is None and q_offset == QS0 and theta == 0.0 and d == 1.0) else \
        (q_offset if q_start is None else q_start)
    plant = {"initial.joint_positions": [qs0, elbow_angle(qs0, theta, d, branch)],
             "initial.contact_force": [lam_offset],
             "constraint.normal_angle": theta, "constraint.offset": d}
    ctrl = {"reference.q2d.offset": [q_offset], "reference.q2d.amplitude": [q_amp],
            "reference.q2d.omega": [2 * PI * q_hz], "reference.lambda_d.offset": [lam_offset],
            "reference.lambda_d.amplitude": [lam_amp], "reference.lambda_d.omega": [2 * PI * lam_hz],
            "link_mass_estimates": list(estimates), "constraint.normal_angle": theta, "constraint.offset": d}
    if branch != "down" or theta != 0.0 or d != 1.0:
        ctrl["force_filter_orientation"] = "auto"
    if stiffness_model is not None:
        ctrl["joint_stiffness"] = [stiffness_model] * 2
    if rotor_model is not None:
        ctrl["rotor_inertia"] = [rotor_model] * 2
    if dist_amp:
        plant["disturbance.amplitude"] = [dist_amp] * 2
        plant["disturbance.frequency_hz"] = [dist_hz] * 2
    if rate is not None:
        plant["rate_hz"] = rate
    loop = dict(LOOP_DEFAULTS, delay_periods=delay, angle_noise=angle_noise, force_noise=force_noise)
    return {"plant": plant, "controller": ctrl, "loop": loop, "note": note}


TASKS: dict[str, dict] = {
    "paper": make(note="the paper's §4 task (estimates 1.2)"),
    # references: q2d
    "q2d_offset_-0.5": make(q_offset=-0.5, note="shoulder below horizontal, elbow down"),
    "q2d_offset_1.2": make(q_offset=1.2, note="near the reach limit, elbow down"),
    "q2d_elbow_up": make(branch="up", note="paper reference, elbow-up branch"),
    "q2d_elbow_up_offset_1.2": make(q_offset=1.2, branch="up", note="near the reach limit, elbow up"),
    "q2d_amp_0.4": make(q_amp=0.4, note="amplitude 0.4 rad at 0.5 Hz"),
    "q2d_1.5hz": make(q_hz=1.5, note="paper amplitude at 1.5 Hz"),
    "q2d_amp_0.2_1hz": make(q_amp=0.2, q_hz=1.0, note="0.2 rad at 1 Hz"),
    "q2d_amp_0.4_1.5hz": make(q_amp=0.4, q_hz=1.5, note="0.4 rad at 1.5 Hz (the extreme)"),
    "q2d_smooth_step": make(q_offset=1.1, q_amp=0.0, q_start=0.5, note="0.5 → 1.1 rad in the 1 s C⁴ blend"),
    # references: λd
    "lamd_2": make(lam_offset=2.0, lam_amp=0.8, note="λd = 2 + 0.8 sin πt"),
    "lamd_20": make(lam_offset=20.0, lam_amp=8.0, note="λd = 20 + 8 sin πt"),
    "lamd_5_2hz": make(lam_offset=5.0, lam_amp=2.0, lam_hz=2.0, note="λd = 5 + 2 sin 4πt"),
    "lamd_20_2hz": make(lam_offset=20.0, lam_amp=8.0, lam_hz=2.0, note="λd = 20 + 8 sin 4πt"),
    # model error
    "mass_link1_0.6": make(estimates=(0.6, 1.0), note="link-1 mass estimate 0.6 of truth, link 2 exact"),
    "mass_link1_1.6": make(estimates=(1.6, 1.0), note="link-1 estimate 1.6"),
    "mass_link2_0.6": make(estimates=(1.0, 0.6), note="link-2 estimate 0.6"),
    "mass_link2_1.6": make(estimates=(1.0, 1.6), note="link-2 estimate 1.6"),
    "mass_0.6_1.6": make(estimates=(0.6, 1.6), note="link 1 at 0.6, link 2 at 1.6"),
    "stiffness_model_+25": make(stiffness_model=25.0, note="K model 25 (plant 20)"),
    "stiffness_model_-25": make(stiffness_model=15.0, note="K model 15 (plant 20)"),
    "rotor_model_+25": make(rotor_model=0.625, note="J_m model 0.625 (plant 0.5)"),
    "rotor_model_-25": make(rotor_model=0.375, note="J_m model 0.375 (plant 0.5)"),
    # disturbance
    "dist_2Nm_0.2hz": make(dist_amp=2.0, dist_hz=0.2, note="τ_d = 2 sin(0.4πt) N·m"),
    "dist_2Nm_1hz": make(dist_amp=2.0, dist_hz=1.0, note="τ_d = 2 sin(2πt) N·m"),
    "dist_2Nm_5hz": make(dist_amp=2.0, dist_hz=5.0, note="τ_d = 2 sin(10πt) N·m"),
    # sensors
    "noise_angle": make(angle_noise=1e-4, note="1e-4 rad on q, q_m"),
    "noise_force": make(force_noise=0.05, note="0.05 N on λ"),
    "noise_both": make(angle_noise=1e-4, force_noise=0.05, note="both"),
    # surfaces
    "wall_angle_-0.6": make(theta=-0.6, q_offset=-0.6 + QS0, note="normal −0.6 rad, reference moved with it"),
    "wall_angle_+0.6": make(theta=0.6, q_offset=0.6 + QS0, note="normal +0.6 rad"),
    "wall_offset_0.6": make(d=0.6, note="wall x = 0.6"),
    "wall_offset_1.6": make(d=1.6, q_offset=0.3, note="wall x = 1.6, shoulder 0.3"),
    # loop
    "rate_250": make(rate=250.0, note="250 Hz"),
    "rate_500": make(rate=500.0, note="500 Hz"),
    "rate_2000": make(rate=2000.0, note="2 kHz"),
    "delay_1": make(delay=1, note="one period of command delay"),
    "delay_2": make(delay=2, note="two periods of command delay"),
    # combinations
    "combo_fast_mass_dist": make(q_amp=0.2, q_hz=1.0, estimates=(0.8, 1.4), dist_amp=1.0, dist_hz=2.0,
                                 note="0.2 rad at 1 Hz, estimates (0.8, 1.4), τ_d 1 N·m at 2 Hz"),
    "combo_wall_noise_delay": make(theta=0.4, d=1.2, q_offset=0.4 + 0.6, angle_noise=1e-4, force_noise=0.05,
                                   delay=1, rate=500.0, note="wall (0.4 rad, 1.2 m), noise, 1 delay, 500 Hz"),
    "combo_force_models_rate": make(lam_offset=10.0, lam_amp=4.0, lam_hz=1.5, stiffness_model=15.0,
                                    rotor_model=0.6, rate=500.0,
                                    note="λd = 10 + 4 sin 3πt, K model −25 %, J_m +20 %, 500 Hz"),
    "combo_elbow_up_mass_dist": make(branch="up", estimates=(1.4, 0.7), lam_offset=10.0, lam_amp=2.0,
                                     dist_amp=1.0, dist_hz=0.5,
                                     note="elbow up, estimates (1.4, 0.7), λd 10 + 2 sin πt, τ_d 1 N·m at 0.5 Hz"),
}

# the fair-tuning subset (bench/study_tasks.py --tune): the same for every controller
TUNING_TASKS = ("paper", "q2d_amp_0.2_1hz", "lamd_20_2hz", "mass_0.6_1.6", "dist_2Nm_1hz", "noise_both",
                "rate_250")
# the test's subset (test/test_tasks.py)
TEST_TASKS = ("paper", "mass_link1_0.6", "delay_1")


def task_overrides(name: str) -> tuple[dict, dict, dict]:
    t = TASKS[name]
    return dict(t["plant"]), dict(t["controller"]), dict(t["loop"])


def _yaml(v) -> str:
    import json
    return json.dumps(v)


def command(name: str, config: str = "config/tuned.yaml") -> str:
    plant, ctrl, loop = task_overrides(name)
    args = ["fjr-sim", config, "--mode", "sampled"]
    args += [f"--set plant.{k}={_yaml(v)!r}" for k, v in plant.items()]
    args += [f"--set controller.{k}={_yaml(v)!r}" for k, v in ctrl.items()]
    if loop["delay_periods"]:
        args.append(f"--delay-periods {loop['delay_periods']}")
    if loop["angle_noise"]:
        args.append(f"--angle-noise {loop['angle_noise']}")
    if loop["force_noise"]:
        args.append(f"--force-noise {loop['force_noise']}")
    if loop["angle_noise"] or loop["force_noise"]:
        args.append(f"--seed {loop['seed']}")
    return " ".join(args)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="the task family of bench/study_tasks.py")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--command", metavar="TASK", help="print the fjr-sim command line of one task")
    ap.add_argument("--config", default="config/tuned.yaml")
    a = ap.parse_args(argv)
    if a.command:
        print(command(a.command, a.config))
    else:
        for k, t in TASKS.items():
            print(f"{k:<28} {t['note']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``fjr-report``: the report of a recorded run, from its bag.

    fjr-report out/run.mcap [-o OUTDIR] [--config CONFIG] [--stats DIR] [--mode lockstep|realtime]

Reads the bag (:func:`fjr_control.bag.read_bag`), builds the run data from the full-rate
topics (:func:`build_run_data`), sums it up (:func:`summarize`) and judges it (:func:`judge`),
then prints the summary table and writes ``<run>.npz``, ``summary.json``, ``figures/`` and a
full-rate ``<run>.rrd`` (:func:`write_rrd`). ``make demo`` ends with the same code. ROS-free.
Exit status: 0 ok, 1 not ok (diverged, a lost message, a safe stop), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

from .bag import CONFIG_ATTACHMENT, BagError, Recording, read_bag
from .rundata import WINDOWS, RunData, summary

__all__ = ["ReportError", "load_run_config", "build_run_data", "summarize", "judge", "report", "write_rrd", "main"]

STATUS_OK, STATUS_SATURATED, STATUS_STOPPED = 0, 4, 5     # fjr/ControllerState (STOPPED: the supervisor gave up)
ANSWERED = (STATUS_OK, STATUS_SATURATED)

# What a run must hold (realtime targets: warnings, not failures)
TARGET_ON_TIME = 0.999        # plant states published ≤ 1 period late, of those due
TARGET_ANSWERED = 0.995       # states whose command arrived before the next state was due
BOUNDED_E_P_RAD = 0.1         # |e_p| and |λ̃| over the second half: beyond these the loop diverged
BOUNDED_LAMBDA_N = 5.0
JUDGE_AFTER_S = 2.0           # runs shorter than twice this are not judged for divergence (start transient)

# Stats fields that only mean something in realtime (a lockstep summary leaves them out)
# (lateness and on-time counts are against the wall clock's schedule, the recorder's lag compares
# wall time with sim-time stamps; a lockstep loop has no deadline)
REALTIME_ONLY = {"plant": ("states_on_time", "commands_answered_in_time", "late_ticks", "skipped_states",
                           "lateness", "command_latency"),
                 "controller": ("deadline_misses",),
                 "recorder": ("lag_receive_minus_stamp",)}
STATS = ("plant", "controller", "recorder")


class ReportError(ValueError):
    """Bad input to the report (the bag, its config): the message names the problem."""


# --------------------------------------------------------------------------- the config
def load_run_config(rec: Recording, config: str | Path | None) -> tuple[dict, dict, str]:
    """(plant values, controller values, where they came from): ``config`` if given, else the
    parameter file attached to the bag; ReportError if neither."""
    from fjr_common.params import ParameterError

    from .sim import load_config

    if config is not None:
        source, path, tmp = str(config), Path(config), None
    else:
        text = rec.attachment_text(CONFIG_ATTACHMENT)
        if text is None:
            raise ReportError(f"{rec.path}: the bag carries no parameter file (no '{CONFIG_ATTACHMENT}' "
                              "attachment); give the run's with --config")
        source = f"{rec.path} ({CONFIG_ATTACHMENT})"
        fd, tmp = tempfile.mkstemp(suffix=".yaml")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        path = Path(tmp)
    try:
        pv, cv = load_config(path)
    except ParameterError as e:
        raise ReportError(f"{source}: {e}") from None
    except OSError as e:
        raise ReportError(f"{source}: cannot read it ({e.strerror or e})") from None
    finally:
        if tmp is not None:
            os.unlink(tmp)
    return pv, cv, source


def run_meta(pv: dict, mode: str, cv: dict) -> dict:
    """The run's meta (as fjr-sim's): the robot description under its own names, the mode, the rate."""
    from fjr_plant.constraint import Partition
    from fjr_plant.description import ROBOT_DESCRIPTION

    n = len(pv["joint_names"])
    ind = Partition(n, list(pv["constraint.dependent_joints"])).independent
    return {"mode": mode, **{p.name: pv[p.name] for p in ROBOT_DESCRIPTION}, "joint_stiffness": pv["joint_stiffness"],
            "independent_joints": ind, "control_rate_hz": pv["rate_hz"], "transport": "ros2",
            "config_controller_start_blend_s": cv["start.blend_time_s"]}


# --------------------------------------------------------------------------- run data
def _field(msg, name: str, default=None):
    """A message field that older or newer bags may not have."""
    return getattr(msg, name, default)


def build_run_data(rec: Recording, pv: dict, cv: dict, mode: str) -> tuple[RunData, dict]:
    """RunData from the full-rate topics; (run data, notes).

    One row per joint state from the first answered one (t = 0 there): q, q̇, q_m, q̇_m from
    joint_states; x_ee, σ(q), σ̇ = A(q) q̇ from the arm's kinematics (ArmGeometry); the force
    from contact_wrench and λ from it through the surface (Surface.lambda_from_force); τ the
    command that answered the state (effort_controller/commands, by the stamp in its label),
    held while unanswered; q2d, λd of the task from the config's ``reference.*``. The law's
    internals (s, z̃, ρ, V3, ...) from controller/state, at the rate it came, into the run's
    law table (RunData.set_law) and into the rows of the states they answered.
    """
    from fjr_plant.constraint import Surface, make_constraint
    from fjr_plant.geometry import ArmGeometry

    from .sim import _Task

    meta = run_meta(pv, mode, cv)
    names = list(pv["joint_names"]) + list(pv["rotor_joint_names"])
    missing = [j for j in names if j not in rec.js_names]
    if rec.js_t.size and missing:
        raise ReportError(f"{rec.path}: the joint states have no {missing} (they name {rec.js_names}): "
                          "not the config's robot")
    n = len(pv["joint_names"])
    constraint = make_constraint(pv["constraint.kind"])
    m = constraint.m
    ind = meta["independent_joints"]
    ctl = rec.controller
    ctl_idx = np.flatnonzero(np.isin(ctl.column("status"), ANSWERED)) if len(ctl) else np.zeros(0, int)
    ctl_stamp = _state_stamps(ctl)[ctl_idx]
    answered = np.unique(rec.cmd_answers[rec.cmd_answers >= 0])
    if not answered.size:                          # commands without a stamp label: the controller's word
        answered = np.unique(ctl_stamp)
    stamps, first = np.unique(rec.js_t, return_index=True)     # sorted; a repeated stamp counted once
    notes = {"states": int(stamps.size), "answered": int(answered.size),
             "controller_states": len(ctl), "controller_states_answered": int(ctl_idx.size)}
    if not answered.size:
        return RunData(n, m, 1, meta), notes
    t0 = int(answered[0])
    keep = stamps >= t0
    rows = first[keep]
    stamps = stamps[keep]
    N = int(stamps.size)
    notes["controller_start_offset_s"] = t0 * 1e-9          # the plant starts at t = 0
    col = [rec.js_names.index(j) for j in names]
    pos = rec.js_position[rows][:, col]
    vel = rec.js_velocity[rows][:, col]
    q, qm, qd, qmd = pos[:, :n], pos[:, n:], vel[:, :n], vel[:, n:]
    c = constraint.params_from_values(pv)
    arm = ArmGeometry.from_lengths(constraint, pv["link_lengths"], c)
    surface = Surface(constraint)
    x_ee, sigma, sigma_dot = _kinematics(arm, q, qd, m)
    force, lam = _contact(rec, stamps, x_ee, surface, c, m)
    tau = _commands(rec, ctl, ctl_idx, ctl_stamp, stamps, n)
    answered_rows = np.isfinite(tau).all(axis=1)
    notes["unanswered_states"] = int(N - answered_rows.sum())
    notes["missing_wrenches"] = int(N - np.isfinite(force[:, 0]).sum())
    for i in range(1, N):                           # held: what the plant kept applying
        if not answered_rows[i]:
            tau[i] = tau[i - 1]
    t = (stamps - t0) * 1e-9
    task = _Task(cv)
    q2d_t, q2d_dot_t, lamd_t = (np.asarray(a, float).reshape(N, -1) for a in task(t[:, None]))
    rd = RunData(n, m, N, meta)
    A = rd.arrays
    for name, v in (("t", t[:, None]), ("q", q), ("qd", qd), ("qm", qm), ("qmd", qmd), ("q2", q[:, ind]),
                    ("q2dot", qd[:, ind]), ("q2d_task", q2d_t), ("q2d_dot_task", q2d_dot_t), ("lamd_task", lamd_t),
                    ("x_ee", x_ee), ("lam", lam), ("sigma", sigma), ("sigma_dot", sigma_dot), ("force", force),
                    ("tau", tau)):
        A[name][:] = v
    rd.size = N
    _law(rd, ctl, ctl_idx[ctl_stamp >= t0], ctl_stamp[ctl_stamp >= t0], stamps, t0, ind)
    notes["law_samples"] = int(len(rd.law_arrays["t"]))
    return rd, notes


def _kinematics(arm, q: np.ndarray, qd: np.ndarray, m: int):
    """x_ee, σ(q) and σ̇ = A(q) q̇ per row (one evaluation of the arm's function for the three)."""
    N, n = q.shape
    x_ee, sigma, sigma_dot = np.empty((N, 2)), np.empty((N, m)), np.empty((N, m))
    for i in range(N):
        tips, sig, A = arm._eval(q[i])
        x_ee[i] = tips[-2:]
        sigma[i] = sig
        sigma_dot[i] = A.reshape(m, n, order="F") @ qd[i]
    return x_ee, sigma, sigma_dot


def _contact(rec: Recording, stamps: np.ndarray, x_ee: np.ndarray, surface, c, m: int):
    """The wrench recorded with each state (NaN where none was) and λ from it through the surface."""
    N = len(stamps)
    force = np.full((N, 2), np.nan)
    w_stamps, w_first = np.unique(rec.wrench_t, return_index=True)
    if w_stamps.size:
        at = np.searchsorted(w_stamps, stamps).clip(0, w_stamps.size - 1)
        found = w_stamps[at] == stamps
        force[found] = rec.wrench_force[w_first[at[found]]]
    lam = np.full((N, m), np.nan)
    for i in np.flatnonzero(np.isfinite(force[:, 0])):
        lam[i] = surface.lambda_from_force(x_ee[i], force[i], c)
    return force, lam


def _commands(rec: Recording, ctl, ctl_idx: np.ndarray, ctl_stamp: np.ndarray, stamps: np.ndarray, n: int):
    """τ of the command that answered each state (the last one to its stamp), NaN where none did:
    by the stamp in the commands' labels, or, without labels, the controller states' own τ."""
    N = len(stamps)
    tau = np.full((N, n), np.nan)
    labelled = rec.cmd_answers >= 0
    if labelled.any() and rec.cmd_tau.shape[1] >= n:
        c_ans = rec.cmd_answers[labelled]
        c_tau = rec.cmd_tau[labelled][:, :n]
        last = {int(s): k for k, s in enumerate(c_ans)}
        pos_in = np.searchsorted(stamps, np.fromiter(last, np.int64, len(last)))
        for (s, k), j in zip(last.items(), pos_in):
            if j < N and stamps[j] == s:
                tau[j] = c_tau[k]
    elif ctl_idx.size and ctl.column("tau").shape[1] >= n:
        j = np.searchsorted(stamps, ctl_stamp).clip(0, N - 1)
        hit = stamps[j] == ctl_stamp
        tau[j[hit]] = ctl.column("tau")[ctl_idx[hit], :n]
    return tau


def _state_stamps(ctl) -> np.ndarray:
    """Per ControllerState, the stamp of the joint state it answered (its header's if it has none)."""
    if not len(ctl):
        return np.zeros(0, np.int64)

    def ns(prefix):
        return (ctl.column(prefix + ".sec").astype(np.int64) * 1_000_000_000
                + ctl.column(prefix + ".nanosec").astype(np.int64))
    header = ns("header.stamp")
    return np.where(ns("state_stamp") != 0, ns("state_stamp"), header) if ctl.has("state_stamp.sec") else header


LAW_ARRAYS = {"lamd": "lambda_d", "q2d": "q2d", "e_lam": "e_lambda", "s": "s", "z1_tilde": "z1_tilde",
              "z2_tilde": "z2_tilde", "tau_raw": "tau_raw", "tau": "tau"}


def _law(rd: RunData, ctl, idx: np.ndarray, st: np.ndarray, stamps: np.ndarray, t0: int, ind: list) -> None:
    """The law's table from the answered controller states ``idx`` (stamps ``st``, at or after
    t0; those with every array, of the first one's lengths), and the same values into the rows
    of the states they answered. q2d_dot, where a state has none: ė_p + q̇2 of its row."""
    if idx.size:
        lengths = np.stack([ctl.lengths(f)[idx] for f in LAW_ARRAYS.values()], axis=1)
        whole = (lengths == lengths[0]).all(axis=1) & (lengths[0] > 0).all()
        idx, st = idx[whole], st[whole]
    N, k = rd.size, len(ind)
    j = np.searchsorted(stamps, st).clip(0, max(N - 1, 0))
    j = np.where(stamps[j] == st, j, -1) if N else np.full(len(st), -1)
    law = {name: ctl.column(f)[idx] if idx.size else np.zeros((0, 1)) for name, f in LAW_ARRAYS.items()}
    law = {name: v[:, : int(ctl.lengths(LAW_ARRAYS[name])[idx[0]])] if idx.size else v for name, v in law.items()}
    law["t"] = (st - t0) * 1e-9
    for name, f in (("rho", "rho"), ("V3", "v3"), ("compute_time_s", "compute_time_s")):
        law[name] = ctl.column(f)[idx].astype(float) if idx.size else np.zeros(0)
    q2d_dot = np.full((len(idx), k), np.nan)
    if idx.size and ctl.has("q2d_dot"):
        has = ctl.lengths("q2d_dot")[idx] == k
        q2d_dot[has] = ctl.column("q2d_dot")[idx[has], :k]
    if idx.size:                                       # ė_p = q̇2d − q̇2
        derive = ~np.isfinite(q2d_dot).all(axis=1) & (j >= 0) & (ctl.lengths("e_p_dot")[idx] == k)
        q2d_dot[derive] = ctl.column("e_p_dot")[idx[derive], :k] + rd.arrays["q2dot"][j[derive]]
    ok = np.isfinite(q2d_dot).all(axis=1)
    law["q2d_dot"] = q2d_dot
    rd.set_law(**{name: v[ok] for name, v in law.items()})
    A = rd.arrays
    rows = j[ok]
    sel = rows >= 0
    if sel.any():
        for name in ("lamd", "q2d", "q2d_dot", "e_lam", "s", "z1_tilde", "z2_tilde", "rho", "V3", "tau_raw",
                     "compute_time_s"):
            A[name][rows[sel]] = rd.law_arrays[name][sel]


# --------------------------------------------------------------------------- summary and judgement
def _counters(rec: Recording) -> dict:
    """The plant's and the controller's own counters, from their last messages."""
    ctl = rec.controller
    cs, st = rec.constraint_last, (ctl.message(len(ctl) - 1) if len(ctl) else None)
    stopped = np.flatnonzero(ctl.column("status") == STATUS_STOPPED) if len(ctl) else ()
    return {"plant_refused_commands": int(_field(cs, "refused_commands", 0) or 0),
            "plant_command_timeouts": int(_field(cs, "command_timeouts", 0) or 0),
            "controller_refused_states": int(_field(st, "refused_states", 0) or 0),
            "controller_stale_events": int(_field(st, "stale_events", 0) or 0),
            "controller_restarts": int(_field(st, "restarts", 0) or 0),
            "controller_stopped_states": len(stopped),
            "deadline_misses": int(_field(st, "deadline_misses", 0) or 0),
            "commands_recorded": int(rec.counts.get("commands", 0)),
            "commands_finite": bool(np.isfinite(rec.cmd_tau).all()) if rec.cmd_tau is not None else True,
            "messages_recorded": dict(rec.counts)}


def bag_missed(rec: Recording) -> dict:
    """Per topic, what the publishers' own counters in the bag say was sent and is not in it:
    ConstraintState.states_published (joint states, and one wrench each) — or, in bags from
    before that field, its sequence — and sequence (constraint states); ControllerState
    .sequence and .commands_published. Counts up to the last message of each publisher."""
    out = {}
    cs = rec.constraint_last
    if cs is not None:
        states = _field(cs, "states_published")
        states = int(states) if states is not None else int(cs.sequence) + 1
        for k in ("joint_states", "contact_wrench"):
            out[k] = {"published": states, "received": rec.counts[k], "missed": max(states - rec.counts[k], 0)}
        out["constraint_state"] = {"published": int(cs.sequence) + 1, "received": rec.counts["constraint_state"],
                                   "missed": max(int(cs.sequence) + 1 - rec.counts["constraint_state"], 0)}
    if len(rec.controller):
        st = rec.controller.message(len(rec.controller) - 1)
        published = int(st.sequence) + 1
        out["controller_state"] = {"published": published, "received": rec.counts["controller_state"],
                                   "missed": max(published - rec.counts["controller_state"], 0)}
        cmds = int(st.commands_published)
        got = int(rec.counts["commands"])
        out["commands"] = {"published": cmds, "received": got, "missed": max(cmds - got, 0)}
    return out


def summarize(rd: RunData, rec: Recording, notes: dict, mode: str, pv: dict, stats: dict | None = None,
              extra: dict | None = None) -> dict:
    """The summary of a run (rundata.summary and what the bag counts), without the judgement."""
    counters = _counters(rec)
    deadline = counters.pop("deadline_misses")
    stats = {k: v for k, v in (stats or {}).items() if v is not None}
    if mode == "lockstep":                          # what only realtime means
        stats = {k: {f: x for f, x in v.items() if f not in REALTIME_ONLY.get(k, ())} for k, v in stats.items()}
    duration = float(rd["t"][-1]) if rd.size else 0.0
    windows = WINDOWS + (((5.0, duration),) if duration > 10 else ())    # and [5, end] for long runs
    more = {**counters, **notes, **(extra or {}), "stats": stats}
    more.setdefault("wall_time_s", rec.wall_span_s)
    more.setdefault("real_time_factor", duration / more["wall_time_s"] if more["wall_time_s"] else math.nan)
    if rd.size:
        s = summary(rd, mode=mode, control_rate_hz=pv["rate_hz"], refused_messages=counters[
            "plant_refused_commands"] + counters["controller_refused_states"], deadline_misses=deadline,
            extra=more, windows=windows)
    else:
        s = {"mode": mode, "control_rate_hz": pv["rate_hz"], "samples": 0, **more}
    if mode == "lockstep":
        s.pop("deadline_misses", None)
    if rd.size and rd["t"][-1] >= 2 * JUDGE_AFTER_S:
        t = rd["t"]
        half = t >= t[-1] / 2                      # the second half, once past the start transient
        e_p = np.abs(rd["q2d_task"] - rd["q2"])[half]
        e_l = np.abs(rd["lamd_task"] - rd["lam"])[half & np.isfinite(rd["force"]).all(axis=1)]  # recorded force
        s["second_half"] = {"max_abs_position_error_rad": float(np.max(e_p)) if np.isfinite(e_p).all() else math.inf,
                            "max_abs_force_error_N": float(np.max(e_l)) if np.isfinite(e_l).all() else math.inf}
    ps = stats.get("plant")
    if mode == "realtime" and ps is not None and ps.get("states_due"):
        due = ps["states_due"]
        s["realtime"] = {"states_due": due, "on_time_fraction": ps["states_on_time"] / due,
                         "answered_in_time_fraction": ps["commands_answered_in_time"] / due,
                         "late_ticks": ps["late_ticks"], "skipped_states": ps["skipped_states"],
                         "command_timeouts": ps["timeouts"], "command_latency_ms": ps["command_latency"],
                         "lateness_ms": ps["lateness"]}
    return s


def judge(s: dict, mode: str, rec: Recording | None = None) -> tuple[list[str], list[str]]:
    """(problems, warnings) of a summarized run. Not ok: divergence, a lost message (by the
    recorder's stats if the summary has them, else by the publishers' counters in the bag),
    a safe stop (a STOPPED controller state, or the controller's supervisor_stops), a
    non-finite command, no samples; lockstep: an unanswered state. A missed timing target
    (realtime) is a warning."""
    problems, warnings = [], []
    stats = s.get("stats") or {}
    if not s.get("samples"):
        problems.append("no samples: the controller answered no state")
    half = s.get("second_half")
    if half and not (half["max_abs_position_error_rad"] < BOUNDED_E_P_RAD
                     and half["max_abs_force_error_N"] < BOUNDED_LAMBDA_N):
        problems.append(f"diverged: max |e_p| {half['max_abs_position_error_rad']:.3g} rad, max |λ̃| "
                        f"{half['max_abs_force_error_N']:.3g} N over the second half (bounded: < "
                        f"{BOUNDED_E_P_RAD} rad, < {BOUNDED_LAMBDA_N} N)")
    rs = stats.get("recorder")
    if rs is not None:
        missed = {k: m["missed"] for k, m in rs.get("missed", {}).items() if m["missed"]}
        if missed:
            problems.append(f"the recorder missed messages (by the publishers' counts): {missed}")
        if not rs.get("missed"):
            problems.append("the recorder got nothing to count against")
    elif rec is not None:
        missed = {k: m["missed"] for k, m in bag_missed(rec).items() if m["missed"]}
        if missed:
            problems.append(f"messages missing from the bag (by the publishers' counters in it): {missed}")
    stops = (stats.get("controller") or {}).get("supervisor_stops", 0) or 0
    if s.get("controller_stopped_states") or stops:
        problems.append(f"safe stop: the controller's supervisor gave up ({s.get('controller_stopped_states', 0)} "
                        f"STOPPED states, supervisor_stops {stops})")
    if not s.get("commands_finite", True):
        problems.append("a non-finite command was published")
    if mode == "lockstep" and s.get("samples"):
        if s.get("unanswered_states"):
            problems.append(f"lockstep: {s['unanswered_states']} states without a controller answer")
        if s.get("controller_start_offset_s"):
            problems.append(f"lockstep: the controller's first answer is to the state at "
                            f"{s['controller_start_offset_s']:g} s")
    r = s.get("realtime")
    if r:
        if r["on_time_fraction"] < TARGET_ON_TIME:
            warnings.append(f"{100 * r['on_time_fraction']:.2f} % of states on time (target ≥ "
                            f"{100 * TARGET_ON_TIME:.1f} %)")
        if r["answered_in_time_fraction"] < TARGET_ANSWERED:
            warnings.append(f"{100 * r['answered_in_time_fraction']:.2f} % of states answered before the next "
                            f"was due (target ≥ {100 * TARGET_ANSWERED:.1f} %)")
    return problems, warnings


# --------------------------------------------------------------------------- the .rrd
def _rerun_cli() -> str | None:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


def write_rrd(bag: Path, rd: RunData, path: Path, *, arm_every_n: int = 33) -> tuple[Path, str]:
    """The full-rate .rrd of a run: (path, how it was made).

    Rerun's own MCAP converter (``rerun mcap convert``) brings every message of the bag — its
    JointState series, and each message whole, to be browsed field by field — on the bag's
    time lines; it does not plot the fjr messages, and its joint states are on its own
    ``ros2_timestamp`` line and layout. So the run data is logged too, with the live
    recorder's layout, sim_time line and blueprint (rerun_log.log_run: every sample, the arm
    every ``arm_every_n``), and both are merged (``rerun rrd merge``) into one recording.
    Without the ``rerun`` executable, only the run data."""
    from .rerun_log import log_run

    path.parent.mkdir(parents=True, exist_ok=True)
    rid = str(uuid.uuid4())
    cli = _rerun_cli()
    if cli is None:
        log_run(rd, path, recording_id=rid, arm_every_n=arm_every_n)
        return path, "run data only (no rerun executable for the bag's messages)"
    with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
        conv, ours = Path(tmp) / "bag.rrd", Path(tmp) / "run.rrd"
        env = dict(os.environ, RERUN_LOG="warn")
        with open(Path(tmp) / "convert.log", "w+") as log:      # the converter runs beside log_run
            p = subprocess.Popen([cli, "mcap", "convert", str(bag), "-o", str(conv), "--application-id", "fjr",
                                  "--recording-id", rid, "--timeline-type", "duration"],
                                 stdout=subprocess.DEVNULL, stderr=log, env=env)
            try:
                log_run(rd, ours, recording_id=rid, arm_every_n=arm_every_n)
            finally:
                code = p.wait()
            log.seek(0)
            err = log.read().strip()
        if code != 0:
            shutil.move(ours, path)
            return path, f"run data only (rerun mcap convert failed: {err[-200:]})"
        p = subprocess.run([cli, "rrd", "merge", str(conv), str(ours), "-o", str(path)],
                           capture_output=True, text=True, env=env)
        if p.returncode != 0:
            shutil.move(ours, path)
            return path, f"run data only (rerun rrd merge failed: {p.stderr.strip()[-200:]})"
    return path, "the bag's messages (rerun mcap convert) and the run data (log_run), merged"


# --------------------------------------------------------------------------- the report
def report(bag: str | Path, out: str | Path, *, config: str | Path | None = None, pv_cv: tuple | None = None,
           mode: str | None = None, stats: dict | None = None, extra: dict | None = None,
           problems: list[str] | None = None, name: str | None = None, rrd: bool = True,
           prog: str = "report") -> tuple[dict, int]:
    """Read, build, summarize, judge, print and write (module docstring); (summary, exit status).
    ``pv_cv``: the (plant, controller) values when the caller has them (the demo); ``problems``:
    what the caller already found (a process that failed), judged with the rest."""
    t_start, cpu_start = time.perf_counter(), _cpu_s()
    bag, out = Path(bag), Path(out)
    rec = read_bag(bag)
    t_read = time.perf_counter()
    if pv_cv is None:
        pv, cv, source = load_run_config(rec, config)
    else:
        (pv, cv), source = pv_cv, str(config)
    ps = (stats or {}).get("plant") or {}
    mode, mode_from = ((mode, "given") if mode else (ps["timing_mode"], "the plant's stats") if ps.get("timing_mode")
                       else (pv["timing_mode"], "the config's timing_mode; --mode to say otherwise"))
    print(f"{prog}: {bag}: {mode} run ({mode_from}), config {source}")
    rd, notes = build_run_data(rec, pv, cv, mode)
    t_build = time.perf_counter()
    s = summarize(rd, rec, notes, mode, pv, stats, {"bag": str(bag), "config": source, **(extra or {})})
    found, warnings = judge(s, mode, rec)
    problems = list(problems or []) + found
    s.update(ok=not problems, problems=problems, warnings=warnings)
    name = name or bag.stem
    out.mkdir(parents=True, exist_ok=True)
    npz = rd.save(out / f"{name}.npz")
    (out / "summary.json").write_text(json.dumps(s, indent=2, default=str) + "\n")
    _print_summary(s, mode)
    print(f"wrote {out / 'summary.json'}, {npz}")
    t_fig = time.perf_counter()
    _figures(rd, out / "figures")
    t_rrd = time.perf_counter()
    if rrd and rd.size:
        try:
            path, how = write_rrd(bag, rd, out / f"{name}.rrd")
            print(f"rrd: {path}: {how}")
        except ImportError as e:
            print(f"rrd: skipped ({e})")
    t_end = time.perf_counter()
    print(f"{prog}: {s.get('duration_s', 0.0):.1f} s of run ({sum(rec.counts.values())} messages) reported in "
          f"{t_end - t_start:.2f} s (read {t_read - t_start:.2f}, run data {t_build - t_read:.2f}, figures "
          f"{t_rrd - t_fig:.2f}, rrd {t_end - t_rrd:.2f}; CPU {_cpu_s() - cpu_start:.2f} s)")
    for w in warnings:
        print(f"{prog}: warning: {w}")
    print(f"{prog}: ok: {s['ok']}")
    if problems:
        print(f"{prog}: FAILED:\n  " + "\n  ".join(problems), file=sys.stderr)
    return s, (0 if not problems else 1)


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (the rerun converter)."""
    import resource

    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                 resource.getrusage(resource.RUSAGE_CHILDREN)))


def _print_summary(s: dict, mode: str) -> None:
    from .sim import format_table

    if s.get("samples"):
        print(format_table([s]))
        print(f"{mode}: {s['states']} states recorded, {s['answered']} answered, {s['law_samples']} law samples; "
              f"refused {s['plant_refused_commands']} commands (plant) + {s['controller_refused_states']} states "
              f"(controller)" + (f", {s['deadline_misses']} deadline misses" if "deadline_misses" in s else "")
              + f", {s['plant_command_timeouts']} command timeouts, {s['controller_restarts']} controller restarts")
    if "realtime" in s:
        r = s["realtime"]
        lat = r["command_latency_ms"] or {}
        print(f"realtime: {100 * r['on_time_fraction']:.2f} % of {r['states_due']} states on time, "
              f"{100 * r['answered_in_time_fraction']:.2f} % answered before the next was due, {r['late_ticks']} late "
              f"ticks ({r['skipped_states']} states integrated without being published); state stamp → command at "
              f"the plant p50 {lat.get('p50_ms', math.nan):.3f} / p99 {lat.get('p99_ms', math.nan):.3f} / max "
              f"{lat.get('max_ms', math.nan):.3f} ms")
    rs = (s.get("stats") or {}).get("recorder")
    if rs is not None:
        print("recorder: " + ", ".join(f"{k} {m['received']}/{m['published']}" for k, m in rs.get("missed", {}).items())
              + " (received/published)")


def _figures(rd: RunData, folder: Path) -> None:
    try:
        from .figures import make_figures
    except ImportError as e:
        print(f"figures: skipped ({e})")
        return
    if rd.size > 1:
        try:
            paths = make_figures(rd, folder)
            print(f"figures: {len(paths)} PNGs in {folder}")
        except Exception as e:  # noqa: BLE001 - figures are optional: report and go on
            print(f"figures: failed ({type(e).__name__}: {e})")


def load_stats(folder: str | Path | None) -> dict | None:
    """{plant, controller, recorder: stats dict or None} from a folder of ``<name>_stats.json``."""
    if folder is None:
        return None
    out = {}
    for name in STATS:
        f = Path(folder) / f"{name}_stats.json"
        try:
            out[name] = json.loads(f.read_text())
        except FileNotFoundError:
            out[name] = None
        except (OSError, ValueError) as e:
            raise ReportError(f"{f}: not a stats file ({e})") from None
    if not any(out.values()):
        raise ReportError(f"{folder}: no plant_stats.json, controller_stats.json or recorder_stats.json in it")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="fjr-report", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", help="the run's ROS 2 bag (.mcap) written by the recorder")
    ap.add_argument("-o", "--out", default=None, help="output folder (default: the bag's folder)")
    ap.add_argument("--config", default=None, help="the run's parameter file (default: the one attached to the bag)")
    ap.add_argument("--stats", default=None, metavar="DIR",
                    help="folder of the nodes' stats_path files (<node>_stats.json; the demo's <out>/logs): "
                         "the recorder's counts and the plant's timing")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                    help="the run's timing_mode (default: the plant's stats, else the config's)")
    ap.add_argument("--no-rrd", action="store_true", help="do not write the .rrd")
    a = ap.parse_args(argv)
    try:
        stats = load_stats(a.stats)
        _s, code = report(a.bag, a.out or Path(a.bag).parent, config=a.config, mode=a.mode, stats=stats,
                          rrd=not a.no_rrd, prog="fjr-report")
    except (ReportError, BagError) as e:
        print(f"fjr-report: {e}", file=sys.stderr)
        return 2
    return code


if __name__ == "__main__":
    sys.exit(main())

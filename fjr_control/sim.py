"""``fjr-sim``: the closed loop offline, no ROS.

Runs the plant simulator with the controller in the loop from a parameter file (the same
``config/*.yaml`` the nodes read; :func:`load_config`), in two modes: ``sampled``
(:func:`run_sampled`, what the ROS loop does) and ``continuous`` (:func:`run_continuous`, the
law inside every RK4 stage). Both print a summary table and write ``<out>/<name>_<mode>.json``
(the fields of ``summary.json``) and ``<out>/<name>_<mode>.npz`` (RunData), and optionally an
``.rrd`` through the recorder's logging code. :func:`main` is the command line.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path

import casadi as cs
import numpy as np

from fjr_plant.codegen import compile_function
from fjr_common.extras import EXIT_MISSING_EXTRA, MissingExtra, require
from fjr_common.params import ParameterError, load_yaml_section
from fjr_plant.description import ROBOT_DESCRIPTION
from fjr_plant.plant_config import PLANT_SCHEMA, Plant, build_plant
from fjr_plant.simulator import build_ode, build_outputs, build_projection

from .controller import Controller, SampledController, build_controller, check_force_orientation
from .controller_config import CONTROLLER_SCHEMA
from .law import OUTPUT_NAMES
from .reduced import force_filter_omega, force_filter_rhs
from .rundata import RunData, summary

__all__ = ["load_config", "run_sampled", "run_continuous", "main"]


def load_config(path: str | Path, overrides: dict | None = None) -> tuple[dict, dict]:
    """Validated (plant, controller) values from one parameter file."""
    overrides = overrides or {}
    pv = PLANT_SCHEMA.validate({**load_yaml_section(path, "plant"), **overrides.get("plant", {})})
    cv = CONTROLLER_SCHEMA.validate({**load_yaml_section(path, "controller"), **overrides.get("controller", {})})
    return pv, cv


def _meta(plant: Plant, ctrl: Controller, mode: str) -> dict:
    """The run's meta: the robot description under its own names (what
    rerun_log.Geometry.from_description draws from), and the run's mode and rate."""
    pv = plant.values
    return {"mode": mode, **{p.name: pv[p.name] for p in ROBOT_DESCRIPTION},
            "joint_stiffness": pv["joint_stiffness"],
            "independent_joints": plant.partition.independent, "control_rate_hz": pv["rate_hz"]}


class _Task:
    """The task references (no blend) for error metrics: evaluated from θ's formula."""

    def __init__(self, cv: dict):
        self.q = [np.asarray(cv[f"reference.q2d.{k}"], float) for k in ("offset", "amplitude", "omega", "phase")]
        self.l = [np.asarray(cv[f"reference.lambda_d.{k}"], float) for k in ("offset", "amplitude", "omega", "phase")]

    def __call__(self, t):
        o, a, w, ph = self.q
        lo, la, lw, lph = self.l
        return (o + a * np.sin(w * t + ph), a * w * np.cos(w * t + ph), lo + la * np.sin(lw * t + lph))


def _record(rd: RunData, task: "_Task", ind: list[int], o, out: dict, e_lam, tau, compute_time_s: float) -> None:
    """One RunData row from the plant's outputs ``o`` and the law's outputs ``out`` at o.t."""
    q2d_t, q2d_dot_t, lamd_t = task(o.t)
    rd.append(t=o.t, q=o.q, qd=o.qd, qm=o.qm, qmd=o.qmd, lam=o.lam, lamd=out["lamd"], lamd_task=lamd_t,
              q2=o.q[ind], q2dot=o.qd[ind], q2d=out["q2d"], q2d_dot=out["q2d_dot"], q2d_task=q2d_t,
              q2d_dot_task=q2d_dot_t, e_lam=e_lam, s=out["s"], z1_tilde=out["z1_tilde"],
              z2_tilde=out["z2_tilde"], rho=out["rho"], V3=out["V3"], tau_raw=out["tau"], tau=tau,
              x_ee=o.x_ee, force=o.force, sigma=o.sigma, sigma_dot=o.sigma_dot, compute_time_s=compute_time_s)


def _prepare(pv: dict, cv: dict, compiled=None) -> tuple[Plant, Controller]:
    plant = build_plant(pv, compiled=compiled)
    ctrl = build_controller(cv, compiled=compiled)
    if ctrl.robot.n != plant.robot.n:
        raise ParameterError("controller: parameter 'joint_names': controller and plant differ in joint count")
    check_force_orientation(ctrl, plant.sim.x[: plant.n])
    return plant, ctrl


def run_sampled(pv: dict, cv: dict, duration: float, *, compiled=None, delay_periods: int = 0,
                answer_every: int = 1, angle_noise: float = 0.0, force_noise: float = 0.0,
                seed: int = 0) -> tuple[RunData, dict]:
    """Sampled closed loop: per state, exactly what the controller node does
    (:class:`fjr_control.controller.SampledController`, stamps ``round(t·1e9)`` ns): the law
    evaluated once per control period at the plant's ``rate_hz``, torque held (zero-order
    hold), saturation and rate limits applied, the force filter advanced exactly between
    samples. This is what the ROS loop does.

    ``delay_periods`` = d applies the command computed at sample k over period k + d (a
    realtime plant applies the answer to state k one tick late: d = 1); ``answer_every``
    = a answers only every a-th state (the others hold the last command), as an
    overloaded realtime controller does. ``angle_noise`` (rad) and ``force_noise`` (N)
    add white Gaussian noise of that standard deviation to what the controller measures
    — the link and rotor angles q, q_m, and the contact force λ — seeded by ``seed``
    (numpy's default generator), the plant itself unaffected. Defaults: the lockstep loop.
    ``fjr-sim``'s ``--delay-periods``, ``--angle-noise``, ``--force-noise``, ``--seed`` set
    them; the task family of ``bench/tasks.py`` uses them.
    """
    plant, ctrl = _prepare(pv, cv, compiled)
    sim = plant.sim
    sc = SampledController(ctrl, period_s=sim.dt)     # the expected period, as the node's rate_hz
    n, m = plant.n, plant.robot.m
    ind = plant.partition.independent
    dt = sim.dt
    steps = int(round(duration / dt))
    rd = RunData(n, m, steps + 1, _meta(plant, ctrl, "sampled"))
    task = _Task(cv)
    rng = np.random.default_rng(seed) if (angle_noise or force_noise) else None
    queue: collections.deque = collections.deque()
    held = plant.safe_torque()  # what a plant applies before its first command
    t_wall = time.perf_counter()
    for k in range(steps + 1):
        o = sim.outputs()
        sc.q[:] = o.q
        sc.q2dot[:] = o.qd[ind]
        sc.qm[:] = o.qm
        sc.qmd[:] = o.qmd
        sc.lam[:] = o.lam
        if rng is not None:
            sc.q += rng.normal(0.0, angle_noise, n)
            sc.qm += rng.normal(0.0, angle_noise, n)
            sc.lam += rng.normal(0.0, force_noise, m)
        c0 = time.perf_counter_ns()
        tau = sc.answer(round(o.t * 1e9))
        c1 = time.perf_counter_ns()
        if tau is None:
            raise FloatingPointError(f"non-finite torque at t = {o.t:.4f} s ({sc.reason})")
        _record(rd, task, ind, o, sc.out, sc.e_lam, tau, (c1 - c0) * 1e-9)
        if sc.phi_hat.size:                       # adaptation on: φ̂ used at this sample
            rd.arrays["phi_hat"][rd.size - 1] = sc.phi_hat
        if k == steps:
            break
        if delay_periods or answer_every > 1:
            queue.append(tau.copy() if k % answer_every == 0 else None)
            if len(queue) > delay_periods:
                c = queue.popleft()
                if c is not None:
                    held = c
            sim.step(held)
        else:
            sim.step(tau)
    wall = time.perf_counter() - t_wall
    return rd, summary(rd, mode="sampled", control_rate_hz=pv["rate_hz"],
                       extra={"wall_time_s": wall, "real_time_factor": duration / wall})


def build_closed_loop(plant: Plant, ctrl: Controller, substeps: int) -> cs.Function:
    """One control period of the continuous-time closed loop (law inside every RK4 stage).

    State ``xc = (x, e_λ, ζ, φ̂)`` (ζ: the force measurement filter, φ̂: the adapted masses,
    each empty when its option is off); returns xc after ``substeps`` RK4 steps with projection
    (φ̂ clipped to its box after each, the projection of docs/adaptation.md). The angle observer (a sampled-loop device,
    for noisy angles) is not part of this loop: its measurements are exact.
    """
    robot = plant.robot
    n, m = robot.n, robot.m
    nz = ctrl.law.n_zeta                          # force measurement filter states (0: off)
    nph = ctrl.law.n_phi                          # adapted link masses (0: off)
    ind = plant.partition.independent
    ode = build_ode(robot)
    proj = build_projection(robot)
    lam_f = build_outputs(robot)
    xc = cs.SX.sym("xc", 4 * n + m + nz + nph)
    t = cs.SX.sym("t")
    dist = cs.SX.sym("dist", 4 * n)
    p = cs.SX.sym("p", robot.layout.size)
    theta = cs.SX.sym("theta", ctrl.layout.size)
    p0 = cs.SX.sym("p0", robot.layout.size)
    lim = cs.SX.sym("lim", n)
    x, e_lam, zeta = xc[:4 * n], xc[4 * n:4 * n + m], xc[4 * n + m:4 * n + m + nz]
    q, qd, qm, qmd = (x[i * n:(i + 1) * n] for i in range(4))
    lam = lam_f(x, p)[0]
    X = cs.vertcat(q, qd[ind], qm, qmd, lam, e_lam, zeta, xc[4 * n + m + nz:])
    law_out = ctrl.law.function(X, t, theta, p0)
    tau = cs.fmin(cs.fmax(law_out[OUTPUT_NAMES.index("tau")], -lim), lim)
    e_lam_dot = law_out[OUTPUT_NAMES.index("e_lam_dot")]
    parts = [ode(x, t, tau, dist, p)[0], e_lam_dot]
    if nz:
        parts.append(force_filter_rhs(force_filter_omega(ctrl.layout.unpack(theta)), lam, zeta, m))
    if nph:                                       # φ̂̇ = Proj Γ Yᵀ T s, the law's own output
        parts.append(law_out[ctrl.law.function.name_out().index("phi_hat_dot")])
    rhs = cs.Function("fjr_cl_rhs", [xc, t, dist, p, theta, p0, lim], [cs.vertcat(*parts)])
    names = ("dist", "p", "theta", "p0", "lim")
    args = (dist, p, theta, p0, lim)
    # MX wrapper so generated C calls rhs four times instead of inlining it
    XC = cs.MX.sym("xc", 4 * n + m + nz + nph)
    T = cs.MX.sym("t")
    H = cs.MX.sym("h")
    A_ = [cs.MX.sym(nm, a.shape[0]) for nm, a in zip(names, args)]
    rhs_mx = lambda xx, tt: rhs(xx, tt, *A_)
    k1 = rhs_mx(XC, T)
    k2 = rhs_mx(XC + 0.5 * H * k1, T + 0.5 * H)
    k3 = rhs_mx(XC + 0.5 * H * k2, T + 0.5 * H)
    k4 = rhs_mx(XC + H * k3, T + H)
    xn = XC + (H / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    if nph:
        th = ctrl.layout.unpack(A_[2])
        xn = cs.vertcat(proj(xn[:4 * n], A_[1]), xn[4 * n:-nph],
                        cs.fmin(cs.fmax(xn[-nph:], th["link_mass_min"]), th["link_mass_max"]))
    else:
        xn = cs.vertcat(proj(xn[:4 * n], A_[1]), xn[4 * n:])
    sub = cs.Function("fjr_cl_substep", [XC, T, *A_, H], [xn, T + H])
    acc = sub.mapaccum("fjr_cl_acc", substeps, 2)
    XC0, T0, DT = cs.MX.sym("xc", 4 * n + m + nz + nph), cs.MX.sym("t"), cs.MX.sym("dt")
    B = [cs.MX.sym(nm, a.shape[0]) for nm, a in zip(names, args)]
    xs, _ = acc(XC0, T0, *[cs.repmat(b, 1, substeps) for b in B], cs.repmat(DT / substeps, 1, substeps))
    return cs.Function("fjr_closed_loop", [XC0, T0, *B, DT], [xs[:, -1]])


def run_continuous(pv: dict, cv: dict, duration: float, *, substeps: int = 50, compiled=None) -> tuple[RunData, dict]:
    """Continuous closed loop: the law evaluated inside the integrator at every RK4 stage
    (fixed step, ``substeps`` per period — ``--continuous-substeps`` — projection after each),
    the force filter integrated with the plant. Saturation applies; the rate limit does not
    (it is a sampled-loop device). The plant is the bilateral DAE (``build_ode``): a unilateral
    or compliant ``contact.model`` is refused (its events are handled by the plant's own
    stepping, which the sampled mode uses)."""
    if pv["contact.model"] != "bilateral":
        raise ParameterError(f"plant: parameter 'contact.model': the continuous mode integrates the bilateral "
                             f"constraint only, got '{pv['contact.model']}'; use --mode sampled")
    plant, ctrl = _prepare(pv, cv, compiled)
    sim, law = plant.sim, ctrl.law
    n, m = plant.n, plant.robot.m
    ind = plant.partition.independent
    dt = sim.dt
    steps = int(round(duration / dt))
    o = sim.outputs()
    nz = law.n_zeta
    zeta0 = np.tile(o.lam, nz // m) if nz else np.zeros(0)    # the force measurement filter at rest at λ(0)
    phi0 = ctrl.robot.unpack(law.p0)["masses"][:law.n_phi]   # adaptation starts at φ0 (empty when off)
    ctrl.start(np.concatenate([o.q, o.qd[ind], o.qm, o.qmd, o.lam, np.zeros(m), zeta0, phi0]), o.t)
    cl = compile_function(build_closed_loop(plant, ctrl, substeps), compiled=compiled)
    cl.inputs[2][:] = sim.dist
    cl.inputs[3][:] = sim.p
    cl.inputs[4][:] = law.theta
    cl.inputs[5][:] = law.p0
    cl.inputs[6][:] = ctrl.torque_limit
    cl.inputs[7][0] = dt
    rd = RunData(n, m, steps + 1, _meta(plant, ctrl, "continuous"))
    task = _Task(cv)
    xc = np.concatenate([sim.x, np.zeros(m), zeta0, phi0])
    tau = np.zeros(n)
    t_wall = time.perf_counter()
    for k in range(steps + 1):
        t = k * dt
        sim.x[:] = xc[:4 * n]
        sim.t = t
        o = sim.outputs()
        e_lam = xc[4 * n:4 * n + m]
        out = law.compute(o.q, o.qd[ind], o.qm, o.qmd, o.lam, e_lam, t, zeta=xc[4 * n + m:4 * n + m + nz],
                          phi_hat=xc[4 * n + m + nz:])
        np.clip(out["tau"], -ctrl.torque_limit, ctrl.torque_limit, out=tau)
        if not np.all(np.isfinite(xc)):
            raise FloatingPointError(f"non-finite state at t = {t:.4f} s")
        _record(rd, task, ind, o, out, e_lam, tau, np.nan)
        if law.n_phi:
            rd.arrays["phi_hat"][rd.size - 1] = xc[4 * n + m + nz:]
        if k == steps:
            break
        cl.inputs[0][:] = xc
        cl.inputs[1][0] = t
        (xn,) = cl.eval()
        xc = xn.copy()
    wall = time.perf_counter() - t_wall
    return rd, summary(rd, mode="continuous", control_rate_hz=pv["rate_hz"],
                       extra={"wall_time_s": wall, "real_time_factor": duration / wall,
                              "continuous_substeps_per_period": substeps})


def format_table(summaries: list[dict]) -> str:
    rows = [f"{'mode':<11} {'window':<8} {'max|e_p| rad':>13} {'rms e_p':>10} {'max|λ̃| N':>11} "
            f"{'rms λ̃':>10} {'peak|τ| N·m':>12} {'TV τ N·m/s':>18}"]
    for s in summaries:
        for key in ("[0,10]", "[2,10]", "[5,10]"):
            w = s.get(key)
            if not w:
                continue
            tv = "/".join(f"{x:.1f}" for x in w["torque_total_variation_Nm_per_s"])
            rows.append(f"{s['mode']:<11} {key:<8} {w['max_abs_position_error_rad']:>13.3e} "
                        f"{w['rms_position_error_rad']:>10.2e} {w['max_abs_force_error_N']:>11.3e} "
                        f"{w['rms_force_error_N']:>10.2e} {w['peak_abs_torque_Nm']:>12.3g} {tv:>18}")
    for s in summaries:
        rows.append(f"{s['mode']}: max |σ| = {s['max_constraint_residual']:.2e}, wall {s['wall_time_s']:.2f} s, "
                    f"{s['real_time_factor']:.1f}× real time")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="fjr-sim", description=__doc__.split("\n\n")[0])
    ap.add_argument("config", help="ROS 2 parameter file with plant and controller sections")
    ap.add_argument("--mode", choices=("sampled", "continuous", "both"), default="both")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    ap.add_argument("--continuous-substeps", type=int, default=50, help="RK4 steps per control period")
    ap.add_argument("--out", default="out", help="output folder (default out/)")
    ap.add_argument("--name", default=None, help="run name (default: config file stem)")
    ap.add_argument("--rrd", action="store_true",
                    help="also write an .rrd (Rerun) per mode (needs the 'viz' extra: pip install '.[viz]')")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=YAML",
                    help="override a parameter, e.g. --set controller.rho_max=50")
    ap.add_argument("--delay-periods", type=int, default=0,
                    help="sampled mode: apply the command of sample k over period k + d (default 0)")
    ap.add_argument("--angle-noise", type=float, default=0.0,
                    help="sampled mode: white noise (rad, std) on the measured q and q_m (default 0)")
    ap.add_argument("--force-noise", type=float, default=0.0,
                    help="sampled mode: white noise (N, std) on the measured λ (default 0)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    a = ap.parse_args(argv)
    if a.delay_periods < 0 or a.angle_noise < 0 or a.force_noise < 0:
        ap.error("--delay-periods, --angle-noise and --force-noise must be ≥ 0")
    if a.rrd:                       # before the runs: not after minutes of simulation
        try:
            require("fjr-sim", "--rrd", "viz")
        except MissingExtra as e:
            print(e, file=sys.stderr)
            return EXIT_MISSING_EXTRA
    import yaml
    overrides: dict = {"plant": {}, "controller": {}}
    for item in a.set:
        key, _, val = item.partition("=")
        node, _, name = key.partition(".")
        if node not in overrides or not name or not _:
            ap.error(f"--set {item!r}: expected plant.NAME=VALUE or controller.NAME=VALUE")
        overrides[node][name] = yaml.safe_load(val)
    try:
        pv, cv = load_config(a.config, overrides)
    except ParameterError as e:
        print(f"fjr-sim: {e}", file=sys.stderr)
        return 2
    name = a.name or Path(a.config).stem
    out = Path(a.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"fjr-sim: --out {out}: cannot create the output folder: {e.strerror}", file=sys.stderr)
        return 2
    modes = ("sampled", "continuous") if a.mode == "both" else (a.mode,)
    sums = []
    for mode in modes:
        try:
            if mode == "sampled":
                rd, s = run_sampled(pv, cv, a.duration, delay_periods=a.delay_periods,
                                    angle_noise=a.angle_noise, force_noise=a.force_noise, seed=a.seed)
            else:
                rd, s = run_continuous(pv, cv, a.duration, substeps=a.continuous_substeps)
        except ParameterError as e:
            print(f"fjr-sim: {e}", file=sys.stderr)
            return 2
        s["config"] = str(a.config)
        sums.append(s)
        rd.save(out / f"{name}_{mode}.npz")
        (out / f"{name}_{mode}.json").write_text(json.dumps(s, indent=2) + "\n")
        if a.rrd:
            from .rerun_log import log_run
            log_run(rd, out / f"{name}_{mode}.rrd")
    print(format_table(sums))
    return 0


if __name__ == "__main__":
    sys.exit(main())

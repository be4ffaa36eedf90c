"""The controller's supervisor (fjr_control/supervisor.py), in-process and deterministic: an
injected clock, integer stamps; the give-up rule against a brute-force restatement; a gap in
the closed loop (plant + SampledController) ridden through or re-started as the node does."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fjr_control.controller import SampledController
from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_control.sim import _prepare, load_config
from fjr_control.supervisor import GAP, SATURATED, TRACKING, Supervisor

from conftest import CONFIG


class Clock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def values(**kw) -> dict:
    v = CONTROLLER_SCHEMA.validate({})
    v.update(kw)
    return v


def test_gap_is_measured_between_answered_stamps():
    s = Supervisor(values(max_input_gap_s=0.05))
    assert s.gap(10_000_000, None) is None                 # nothing answered yet
    assert s.gap(60_000_000, 10_000_000) is None           # exactly the tolerance: ridden through
    assert s.gap(60_000_001, 10_000_000) == pytest.approx(0.050000001)


def test_a_gap_is_a_gap_on_both_clocks():
    s = Supervisor(values(max_input_gap_s=0.05))
    assert s.wall_gap(10.0, None)                           # nothing answered yet
    assert s.wall_gap(10.05, 10.0) and not s.wall_gap(10.049, 10.0)


def test_restarts_within_the_window_stop_and_reactivation_clears():
    clock = Clock()
    s = Supervisor(values(supervisor_max_restarts=3, supervisor_window_s=1.0), clock)
    assert not s.restart(GAP) and s.stopped is None
    clock.t += 0.4
    assert not s.restart(GAP)
    clock.t += 0.7                                          # 1.1 s after the first: it has left the window
    assert not s.restart(TRACKING) and s.stopped is None
    clock.t += 0.2                                          # three within 0.9 s
    assert s.restart(GAP + " of 0.3 s")
    assert "3 re-starts within 0.9 s" in s.stopped and "input gap of 0.3 s" in s.stopped
    assert s.restarts == 4 and s.causes == {GAP: 3, TRACKING: 1}
    s.reset()
    assert s.stopped is None and not s.restart(GAP)         # a fresh window after re-activation


def test_window_zero_never_gives_up():
    clock = Clock()
    s = Supervisor(values(supervisor_max_restarts=1, supervisor_window_s=0.0), clock)
    assert not any(s.restart(GAP) for _ in range(100))


@settings(max_examples=300, deadline=None)
@given(gaps=st.lists(st.floats(0.0, 2.0, allow_nan=False), min_size=1, max_size=40),
       n=st.integers(1, 6), window=st.floats(0.01, 3.0))
def test_give_up_rule_matches_its_statement(gaps, n, window):
    """Stopped exactly at the first restart that completes n restarts within window seconds."""
    clock = Clock(0.0)
    s = Supervisor(values(supervisor_max_restarts=n, supervisor_window_s=window), clock)
    times = []
    for g in gaps:
        clock.t += g
        times.append(clock.t)
        expected = len(times) >= n and times[-1] - times[-n] <= window
        assert s.restart(GAP) == expected
        if expected:
            break
        assert s.stopped is None


def test_tracking_lost_and_torque_at_its_limit_restart_after_their_time():
    s = Supervisor(values(restart_after_s=0.2, restart_position_error=0.1, restart_force_error=5.0,
                          max_saturated_s=0.1, **{"start.blend_time_s": 1.0}))
    lim = np.array([200.0, 200.0])
    small, big = np.array([0.01]), np.array([0.5])
    tau = np.array([10.0, -20.0])
    # within the blend (+ restart_after_s) large errors are the start's: no re-start
    assert all(s.after_answer(t, big, np.zeros(1), tau, lim) is None for t in np.arange(0.0, 1.2, 0.001))
    causes = [s.after_answer(t, big, np.zeros(1), tau, lim) for t in np.arange(1.3, 1.6, 0.001)]
    first = next(i for i, c in enumerate(causes) if c)
    assert causes[first].startswith(TRACKING) and first * 1e-3 == pytest.approx(0.2, abs=1.5e-3)
    assert all(c is None for c in causes[first + 1:first + 150])   # the timer starts again
    # the torque at its limit on one joint for max_saturated_s
    s = Supervisor(s.values)
    at = np.array([200.0, 3.0])
    causes = [s.after_answer(t, small, np.zeros(1), at, lim) for t in np.arange(2.0, 2.2, 0.001)]
    first = next(i for i, c in enumerate(causes) if c)
    assert causes[first].startswith(SATURATED) and first * 1e-3 == pytest.approx(0.1, abs=1.5e-3)
    # off the limit in between: the timer restarts
    s = Supervisor(s.values)
    seq = [at if (i // 50) % 2 == 0 else tau for i in range(400)]
    assert all(s.after_answer(2.0 + i * 1e-3, small, np.zeros(1), x, lim) is None for i, x in enumerate(seq))


def _gap_run(pv, cv, gap_s: float, supervise: bool, t_gap: float = 3.0, T: float = 6.0):
    """The closed loop with the controller silent for gap_s at t_gap (the plant: the last command for
    3 periods, then its brake), resumed as the node does it (supervise) or integrating across."""
    plant, ctrl = _prepare(pv, cv)
    sim, sc = plant.sim, SampledController(ctrl)
    sup = Supervisor(ctrl.values)
    ind = plant.partition.independent
    dt = sim.dt
    kg, G = round(t_gap / dt), round(gap_s / dt)
    held, peak_after, err_end, restarts = plant.safe_torque(), 0.0, 0.0, 0
    for k in range(round(T / dt)):
        o = sim.outputs()
        if kg <= k < kg + G:
            sim.step(held if k - kg < 3 else plant.safe_torque())
            continue
        sc.q[:], sc.q2dot[:], sc.qm[:], sc.qmd[:], sc.lam[:] = o.q, o.qd[ind], o.qm, o.qmd, o.lam
        ns = round(o.t * 1e9)
        if supervise and sc.answers >= 2 and sup.gap(ns, sc.last_ns) is not None:
            sup.restart(GAP)
            sc.reset()
            restarts += 1
        tau = sc.answer(ns)
        assert tau is not None
        held = tau.copy()
        if k >= kg + G:
            peak_after = max(peak_after, float(np.abs(tau).max()))
        if o.t > T - 1.0:
            err_end = max(err_end, float(np.abs(sc.out["e_p"]).max()))
        sim.step(tau)
    return peak_after, err_end, restarts


def test_a_gap_beyond_the_tolerance_is_restarted_and_converges():
    """Measured tolerance (max_input_gap_s 50 ms, bench/bench_gap.py): a 300 ms gap ridden through
    kicks the arm harder than the re-start through the start blend; both converge again."""
    pv, cv = load_config(CONFIG / "tuned.yaml")
    peak_ride, err_ride, r0 = _gap_run(pv, cv, 0.3, supervise=False)
    peak_restart, err_restart, r1 = _gap_run(pv, cv, 0.3, supervise=True)
    peak_none, err_none, _ = _gap_run(pv, cv, 0.0, supervise=True)
    assert (r0, r1) == (0, 1)
    assert peak_restart < peak_ride
    assert err_restart < 2 * err_none + 1e-3 and err_ride < 2 * err_none + 1e-3
    # within the tolerance nothing is re-started
    assert _gap_run(pv, cv, 0.04, supervise=True)[2] == 0


def _answer_every(s: Supervisor, k: int, seconds: float, start_ns: int = 0) -> tuple[str | None, int]:
    """Answers every k-th period at 1 kHz for ``seconds``: (the stop reason, the stamp it came at)."""
    last = None
    for ns in range(start_ns, start_ns + round(seconds * 1e9), k * 1_000_000):
        why = s.lateness(ns, last)
        if why is not None:
            return why, ns
        last = ns
    return None, -1


def test_chronic_lateness_stops_an_overloaded_loop():
    v = values(rate_hz=1000.0, supervisor_window_s=1.0, supervisor_max_missed_fraction=0.5, max_input_gap_s=0.05)
    assert _answer_every(Supervisor(v), 1, 5.0) == (None, -1)          # every period: healthy
    assert _answer_every(Supervisor(v), 2, 5.0) == (None, -1)          # one in two missed: at the bound, not past
    s = Supervisor(v)
    why, at = _answer_every(s, 3, 5.0)                                 # two in three missed: an overloaded host
    assert why is not None and why.startswith("overload") and s.stopped == why
    assert at == pytest.approx(0.5e9, abs=3e6)                         # judged once half a window is in
    # gaps beyond max_input_gap_s are the re-start's business, not lateness
    assert _answer_every(Supervisor(v), 100, 20.0) == (None, -1)
    # off
    off = values(rate_hz=1000.0, supervisor_max_missed_fraction=0.0)
    assert _answer_every(Supervisor(off), 5, 3.0) == (None, -1)
    # re-activation forgets the window
    s.reset()
    assert s.stopped is None and _answer_every(s, 1, 2.0, start_ns=10**10) == (None, -1)


@settings(max_examples=200, deadline=None)
@given(steps=st.lists(st.integers(1, 60), min_size=1, max_size=400), frac=st.floats(0.05, 0.95))
def test_lateness_rule_matches_its_statement(steps, frac):
    """Stopped exactly when, over the answers of the last second (stamp time), the unanswered periods in
    steps ≤ 50 exceed frac of those steps' periods, once half a second of them is in."""
    v = values(rate_hz=1000.0, supervisor_window_s=1.0, supervisor_max_missed_fraction=frac, max_input_gap_s=0.05)
    s = Supervisor(v)
    ns, last, hist = 0, None, []
    for k in steps:
        ns += k * 1_000_000
        why = s.lateness(ns, last)
        if last is not None and k <= 50:
            hist.append((ns, k))
        recent = [(t, p) for t, p in hist if t > ns - 1_000_000_000]
        periods = sum(p for _, p in recent)
        missed = sum(p - 1 for _, p in recent)
        expected = last is not None and k <= 50 and periods * 1_000_000 >= 500_000_000 and missed > frac * periods
        assert (why is not None) == expected
        if why is not None:
            break
        last = ns

"""The plant's wall-clock hold and command watchdog (fjr_plant/hold.py), in-process: wall times
given, the real simulator, every result against the same simulator driven by hand."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fjr_plant.hold import WallClockHold
from fjr_plant.plant_config import build_plant
from fjr_control.sim import load_config

from conftest import CONFIG

PV, _ = load_config(CONFIG / "tuned.yaml")
TAU = np.array([3.0, -2.0])
T0 = 0.0                      # (a large T0 would round the arrival-in-period: the reference must see the same h)


def pair():
    """Two plants in the same state: one behind the hold, one driven by hand."""
    a, b = build_plant(PV), build_plant(PV)
    logs = []
    hold = WallClockHold(a.sim, a.safe_torque, 3, lambda text, warn: logs.append((text, warn)))
    hold.start(T0)
    return a, b, hold, logs


def test_a_command_is_in_force_from_its_arrival():
    a, b, hold, _ = pair()
    dt = a.sim.dt
    safe = b.safe_torque().copy()
    hold.command(T0 + 0.3 * dt, TAU, 0)                 # 30 % into period 0
    assert hold.tick(T0 + 1.0 * dt) == 1
    b.sim.advance(safe, 0.3 * dt)
    b.sim.advance(TAU, dt - 0.3 * dt, completes_period=True)  # the rest of the period, as the hold computes it
    assert np.array_equal(a.sim.x, b.sim.x) and a.sim.steps == b.sim.steps == hold.k == 1
    assert hold.in_time == 1 and not hold.safe_active


def test_a_late_tick_integrates_the_missed_periods_under_the_torque_in_force():
    a, b, hold, _ = pair()
    dt = a.sim.dt
    hold.command(T0, TAU, 0)
    hold.after_publish()
    assert hold.tick(T0 + 2.5 * dt) == 2
    assert (hold.late_ticks, hold.skipped, hold.k) == (1, 1, 2)
    b.sim.advance(TAU, dt, completes_period=True)
    b.sim.step(TAU)
    assert np.array_equal(a.sim.x, b.sim.x)
    assert T0 + hold.k * dt <= T0 + 2.5 * dt < hold.deadline()


def test_a_stalled_plant_brakes_within_its_catch_up():
    """A valid command at state 0, then one tick 10 periods later: the command for the watchdog's 3
    periods plus the one in which it fires, then the brake, re-evaluated every period."""
    a, b, hold, logs = pair()
    dt = a.sim.dt
    hold.command(T0, TAU, 0)
    assert hold.tick(T0 + 10.2 * dt) == 10
    b.sim.advance(TAU, dt, completes_period=True)
    for _ in range(3):
        b.sim.step(TAU)
    for _ in range(6):
        b.sim.step(b.safe_torque())
    assert np.array_equal(a.sim.x, b.sim.x)
    assert hold.timed_out and hold.safe_active and hold.timeouts == 1
    assert logs[-1][1] and "no valid command for 4 periods" in logs[-1][0]
    hold.after_publish()
    assert hold.timeouts == 1                            # once per outage
    hold.command(T0 + 10.5 * dt, TAU, 10)
    assert not hold.timed_out and not hold.safe_active and logs[-1] == ("commands are back at t = 0.010 s", False)


def test_a_refused_command_puts_the_safe_torque_in_force_from_its_arrival():
    a, b, hold, _ = pair()
    dt = a.sim.dt
    hold.command(T0, TAU, 0)
    hold.command(T0 + 0.5 * dt, None, 0)
    hold.tick(T0 + dt)
    b.sim.advance(TAU, 0.5 * dt)
    b.sim.advance(b.safe_torque(), 0.5 * dt, completes_period=True)
    assert np.array_equal(a.sim.x, b.sim.x) and hold.safe_active


def test_answered_in_time_counts_each_state_once_before_the_next_was_due():
    a, _, hold, _ = pair()
    dt = a.sim.dt
    hold.command(T0 + 0.9 * dt, TAU, 0)                  # state 0, before state 1 was due
    hold.command(T0 + 0.95 * dt, TAU, 0)                 # the same state again: not counted twice
    hold.tick(T0 + 1.0 * dt)
    hold.command(T0 + 2.1 * dt, TAU, 1)                  # state 1, after state 2 was due
    assert hold.in_time == 1 and hold.answered_k == 1


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 4.0), st.booleans(), st.booleans()), min_size=1, max_size=30))
def test_sim_time_follows_the_wall_clock_and_every_period_is_accounted(events):
    """Any sequence of waits, commands (valid or refused) and ticks: after each tick the sim time is
    the last whole period of the wall clock, published ticks + skipped periods = k, and a timeout
    happens at most once per stretch of valid-then-silent commands."""
    plant = build_plant(PV)
    hold = WallClockHold(plant.sim, plant.safe_torque, 3)
    hold.start(T0)
    dt = plant.sim.dt
    now, ticks = T0, 0
    for wait, send, valid in events:
        now += wait * dt
        if send:
            hold.command(now, TAU if valid else None, hold.k)
        if now >= hold.deadline():
            hold.tick(now)
            ticks += 1
            hold.after_publish()
            assert hold.k * dt <= now - T0 + 1e-12 and now - T0 < (hold.k + 1) * dt + 1e-12
            assert ticks + hold.skipped == hold.k == plant.sim.steps
    assert hold.timeouts <= sum(1 for _, send, valid in events if send and valid)
    assert np.isfinite(plant.sim.x).all()

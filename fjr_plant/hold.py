"""The torque in force on the simulated plant, and when: the wall-clock hold and the command watchdog.

ROS-free; wall time is passed in (``now``, ``arrival``: one monotonic clock), so the timing
rules are tested in-process and deterministically (test/test_hold.py). The plant node
(plant_node.py) only waits, takes commands and publishes around it.

* **Realtime**: sim time follows the wall clock from ``t0`` — state k is due at t0 + k·dt.
  A command is in force from its arrival: the current period is integrated up to the arrival
  with the torque that was in force (a zero-order hold in wall time, as on a robot). A tick
  completes the current period; a late tick also integrates the whole periods it missed under
  the torque in force (the world does not wait for the plant), and the node publishes one
  state.
* **The command watchdog**: ``command_timeout_periods`` periods without a valid command — also
  inside a late tick's catch-up, so a stalled plant brakes in time — put the safe torque in
  force, counted once per outage, until the next valid command.
* **Lockstep** uses the same torque and counters: one period per answered state.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

__all__ = ["WallClockHold"]


class WallClockHold:
    """The torque in force on ``sim`` (a Simulator: ``step``, ``advance``, ``steps``, ``dt``) and its clock."""

    def __init__(self, sim, safe_torque: Callable[[], np.ndarray], timeout_periods: int,
                 log: Callable[[str, bool], None] | None = None):
        self.sim = sim
        self.dt = sim.dt
        self.safe_torque = safe_torque
        self.timeout = timeout_periods
        self.log = log or (lambda text, warn: None)
        self.tau = np.array(safe_torque(), float)   # in force over the period that ends at the next state
        self.safe_active = True
        self.t0 = math.nan               # wall time of state 0 (realtime)
        self.k = 0                       # index of the latest published state
        self.offset = 0.0                # seconds of the current period already integrated
        self.cmd_valid = False           # the latest command was valid (else the safe torque is in force)
        self.cmd_k = -1                  # the state index current when the last valid command came
        self.timed_out = False           # the watchdog holds the safe torque
        self.answered_k = -1             # the latest state index an arrived command answered
        self.in_time = 0                 # states whose answer came before the next state was due
        self.late_ticks = 0
        self.skipped = 0                 # periods integrated by late ticks without a state of their own
        self.timeouts = 0

    # -- the clock ----------------------------------------------------------------------------
    def start(self, now: float) -> None:
        """State 0 is published at ``now``."""
        self.t0 = now

    def resume(self, now: float) -> None:
        """Activated again after a pause: the clock re-based, sim time goes on from k·dt + offset."""
        self.t0 = now - self.k * self.dt - self.offset

    def deadline(self) -> float:
        """The wall time at which the next state is due."""
        return self.t0 + (self.k + 1) * self.dt

    def due(self, k: int) -> float:
        """The wall time at which state ``k`` was due."""
        return self.t0 + k * self.dt

    def _integrate_to(self, into: float) -> None:
        """Integrate the current period up to ``into`` seconds after its start, with the torque in force."""
        if self.offset < into < self.dt:
            self.sim.advance(self.tau, into - self.offset)
            self.offset = into

    def pause(self, now: float) -> None:
        """Deactivated mid-period: the period integrated up to ``now``."""
        self._integrate_to(min(now - self.due(self.k), self.dt))

    # -- commands -------------------------------------------------------------------------------
    def command(self, arrival: float, tau: np.ndarray | None, k_answered: int) -> None:
        """A command arrived (realtime): ``tau`` valid, or None (refused: the safe torque), answering
        state ``k_answered``; in force from ``arrival`` on."""
        valid = tau is not None
        if valid or self.cmd_valid:              # the torque in force changes
            self._integrate_to(arrival - self.due(self.k))
            if valid:
                self.tau[:] = tau
                self.safe_active = False
                self.cmd_k = self.k
                if self.timed_out:
                    self.timed_out = False
                    self.log(f"commands are back at t = {self.k * self.dt:.3f} s", False)
            else:
                self.tau[:] = self.safe_torque()
                self.safe_active = True
        self.cmd_valid = valid
        if k_answered > self.answered_k:
            self.answered_k = k_answered
            if arrival < self.due(k_answered + 1):
                self.in_time += 1                # before the next state was due

    # -- ticks ----------------------------------------------------------------------------------
    def tick(self, now: float, final_step: int | None = None) -> int:
        """The tick at ``now``: complete the current period and integrate the whole periods missed
        since (at most up to ``final_step``), the watchdog between them. Returns the periods done."""
        sim, dt = self.sim, self.dt
        periods = int((now - self.t0) / dt) - self.k
        if final_step is not None:
            periods = min(periods, final_step - self.k)
        if periods > 1:
            self.late_ticks += 1
            self.skipped += periods - 1
        for i in range(periods):
            if i == 0:
                sim.advance(self.tau, dt - self.offset, completes_period=True)
                self.offset = 0.0
            else:
                if self.safe_active:             # the brake is a feedback: re-evaluated each period
                    self.tau[:] = self.safe_torque()
                sim.step(self.tau)
            if i < periods - 1:
                self.watchdog()                  # within a catch-up too: a stalled plant brakes in time
        self.k = sim.steps
        return periods

    def after_publish(self) -> None:
        """After the state of a tick is out: the watchdog, and the brake re-evaluated at the new state."""
        self.watchdog()
        if self.safe_active:
            self.tau[:] = self.safe_torque()

    def watchdog(self) -> None:
        """After ``timeout`` periods without a valid command: the safe torque, counted once per outage."""
        steps = self.sim.steps
        if self.timeout and not self.timed_out and self.cmd_valid and steps - self.cmd_k > self.timeout:
            self.timed_out = True
            self.timeouts += 1
            self.safe_active = True
            self.tau[:] = self.safe_torque()
            self.log(f"no valid command for {steps - self.cmd_k} periods (command_timeout_periods {self.timeout}): "
                     f"the safe torque until one arrives (timeout #{self.timeouts})", True)

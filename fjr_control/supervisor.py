"""The controller's supervisor: when to re-start the law, and when to give up. ROS-free.

The law (law.py, through :class:`fjr_control.controller.SampledController`) integrates its
filters over the stamp difference of two states and assumes its errors start small. Four
things break that, and each is answered by a re-start from the measured state through the
start blend (reference.py), counted with its cause:

* an **input gap** — two accepted states more than ``max_input_gap_s`` apart, by their stamps
  and by the wall clock (the controller was stopped, starved or late; the plant went on under
  its own safe torque): the law is not integrated across it;
* **tracking lost** — |e_p| above ``restart_position_error`` or |λ̃| above
  ``restart_force_error`` for ``restart_after_s``, past the start blend;
* **torque held at its limit** for ``max_saturated_s``: the law has lost the arm;
* a **new time base** or a **new reference** (decided by the node, counted here).

**Giving up.** ``supervisor_max_restarts`` re-starts within ``supervisor_window_s`` of wall
time mean the loop does not come back (a law that cannot hold the task), and so does chronic
lateness — more than ``supervisor_max_missed_fraction`` of the control periods of the last
``supervisor_window_s`` (of stamp time) went by unanswered in steps shorter than a gap (an
overloaded host: the controller answers every few periods and the plant moves on; a gap is a
re-start's business): the supervisor stops. The node then sends the safe command once, reports ERROR with
:attr:`Supervisor.stopped` as the reason, and answers nothing more until it is re-activated
(lifecycle); the plant or driver brakes on its command watchdog.

Wall time is injected (``clock``), stamps are integer nanoseconds: tested in-process and
deterministically (test/test_supervisor.py).
"""

from __future__ import annotations

import collections
import time
from typing import Callable

import numpy as np

__all__ = ["Supervisor", "GAP", "TRACKING", "SATURATED", "TIME_BASE", "REFERENCE"]

GAP = "input gap"
TRACKING = "tracking lost"
SATURATED = "torque held at its limit"
TIME_BASE = "new time base"
REFERENCE = "new reference"
CAUSES = (GAP, TRACKING, SATURATED, TIME_BASE, REFERENCE)


class Supervisor:
    """Re-start decisions and the give-up rule for one controller; ``values`` are its parameters."""

    def __init__(self, values: dict, clock: Callable[[], float] = time.monotonic):
        self.clock = clock
        self.configure(values)
        self.restarts = 0
        self.causes: collections.Counter = collections.Counter()
        self.reset()

    def configure(self, values: dict) -> None:
        """(Re-)read the parameters (at configure, and when they are set live)."""
        self.values = values
        self.max_gap_ns = round(values["max_input_gap_s"] * 1e9)
        self._window = collections.deque(maxlen=max(int(values["supervisor_max_restarts"]), 1))
        self.period_ns = round(1e9 / values["rate_hz"])
        self._steps: collections.deque = collections.deque()     # (stamp ns, periods, unanswered) per answer
        self._periods = self._missed = 0

    def reset(self) -> None:
        """Forget the re-starts of the window and a stop: the controller is (re-)activated."""
        self._window = collections.deque(maxlen=self._window.maxlen)
        self._steps = collections.deque()
        self._periods = self._missed = 0
        self.stopped: str | None = None
        self._lost_since: float | None = None
        self._limit_since: float | None = None

    # -- checks, one per accepted state -------------------------------------------------------
    def gap(self, ns: int, last_ns: int | None) -> float | None:
        """The stamp gap in seconds if the state at ``ns`` comes more than max_input_gap_s after the
        last answered one (``last_ns``), else None."""
        if last_ns is None or ns - last_ns <= self.max_gap_ns:
            return None
        return (ns - last_ns) * 1e-9

    def wall_gap(self, now: float, last_answer: float | None) -> bool:
        """Did at least max_input_gap_s of wall time pass since the last answer (``last_answer``,
        the same clock as ``now``)? A gap is a gap on both clocks: a stamp that jumps ahead while
        the wall clock did not (a garbage stamp, a plant's clock that jumped) is not a gap but a
        state that is not the next one — refused by the node, not a reason to re-start the law."""
        return last_answer is None or now - last_answer >= self.max_gap_ns * 1e-9

    def lateness(self, ns: int, last_ns: int | None) -> str | None:
        """After answering the state at ``ns`` (the previous answer's at ``last_ns``): the reason to stop
        if chronic lateness is past its bound (and :attr:`stopped` set), else None."""
        frac_max = self.values["supervisor_max_missed_fraction"]
        window_ns = round(self.values["supervisor_window_s"] * 1e9)
        if last_ns is None or ns <= last_ns or frac_max <= 0 or window_ns <= 0:
            return None
        step = ns - last_ns
        if step > self.max_gap_ns:                 # a gap: re-started, not lateness
            return None
        periods = max(round(step / self.period_ns), 1)
        self._steps.append((ns, periods, periods - 1))
        self._periods += periods
        self._missed += periods - 1
        while self._steps and self._steps[0][0] <= ns - window_ns:
            _, p, m = self._steps.popleft()
            self._periods -= p
            self._missed -= m
        span = self._periods * self.period_ns
        if span >= window_ns // 2 and self._missed > frac_max * self._periods:
            self.stopped = (f"overload: {self._missed} of the last {self._periods} control periods "
                            f"({100 * self._missed / self._periods:.0f} %) went unanswered "
                            f"(supervisor_max_missed_fraction {frac_max:g} over supervisor_window_s "
                            f"{self.values['supervisor_window_s']:g})")
            return self.stopped
        return None

    def after_answer(self, t: float, e_p: np.ndarray, lam_tilde: np.ndarray, tau: np.ndarray,
                     torque_limit: np.ndarray) -> str | None:
        """After an answer at controller time ``t`` (s since the law's start): the cause of a re-start
        if tracking is lost or the torque has been held at its limit too long, else None."""
        v = self.values
        lost = (t > v["start.blend_time_s"] + v["restart_after_s"]
                and (np.abs(e_p).max() > v["restart_position_error"]
                     or np.abs(lam_tilde).max() > v["restart_force_error"]))
        if not lost:
            self._lost_since = None
        elif self._lost_since is None:
            self._lost_since = t
        elif t - self._lost_since >= v["restart_after_s"]:
            self._lost_since = None
            return (f"{TRACKING} for {v['restart_after_s']:g} s (|e_p| {np.abs(e_p).max():.3g} rad, "
                    f"|λ̃| {np.abs(lam_tilde).max():.3g} N)")
        at_limit = bool(np.any(np.abs(tau) >= torque_limit))
        if not at_limit or v["max_saturated_s"] <= 0:
            self._limit_since = None
        elif self._limit_since is None:
            self._limit_since = t
        elif t - self._limit_since >= v["max_saturated_s"]:
            self._limit_since = None
            return f"{SATURATED} for {v['max_saturated_s']:g} s (|τ| = {np.abs(tau).max():.4g} N·m)"
        return None

    # -- the re-start count and the give-up rule ---------------------------------------------------
    def restart(self, cause: str) -> bool:
        """Count a re-start for ``cause``; True if it makes the supervisor give up (:attr:`stopped` set)."""
        self.restarts += 1
        self.causes[next((k for k in CAUSES if cause.startswith(k)), cause)] += 1
        self._lost_since = self._limit_since = None
        now = self.clock()
        w = self._window
        w.append(now)
        window_s = self.values["supervisor_window_s"]
        if len(w) == w.maxlen and window_s > 0 and now - w[0] <= window_s:
            self.stopped = (f"{len(w)} re-starts within {now - w[0]:.3g} s (supervisor_max_restarts "
                            f"{w.maxlen} in supervisor_window_s {window_s:g}); the last: {cause}")
            return True
        return False

"""What drives a node's control loop: a lean wait-set loop, or an rclpy executor as fallback.

``loop: waitset`` (default) waits on the node's hot-path subscriptions with one rcl wait
set and a timeout, then takes every message that is there and hands it to its callback —
no executor, one wake-up per burst of messages. The node's other entities (parameter
services, timers) are served between two control steps by a ``SingleThreadedExecutor``
that never sees the hot path (its subscriptions sit in a :class:`HotPath` callback group,
which no executor may execute). ``loop: executor`` runs the same callbacks through that
executor instead. Both are tested; the wait-set path uses rclpy's private
``_rclpy.WaitSet`` and ``Subscription.handle.take_message`` (rclpy 9.1.2, pinned in
requirements.txt) — keep this module the only place that does.

Also here: the optional real-time scheduling of a loop process (``SCHED_FIFO``, CPU
affinity) and ``gc.freeze()`` after start-up. Measured costs: docs/realtime_notes.md.
"""

from __future__ import annotations

import gc
import os
import resource
import signal
import time

from rclpy.callback_groups import CallbackGroup, ReentrantCallbackGroup
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

__all__ = ["HotPath", "Loop", "LOOP_STYLES", "Publishing", "apply_realtime", "freeze_gc", "leave_realtime",
           "restore_realtime"]

LOOP_STYLES = ("waitset", "executor")
HOUSEKEEPING_PERIOD_S = 0.02      # parameter services & timers served at most this often (waitset)
RT_CPU_LIMIT_S = 0.5              # RLIMIT_RTTIME: a SCHED_FIFO thread that runs this long without blocking gets SIGXCPU
_RT_LIMIT_US = int(RT_CPU_LIMIT_S * 1e6)


class HotPath(CallbackGroup):
    """Callback group of the subscriptions a :class:`Loop` takes itself: no executor runs them."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class Loop:
    """Drive ``node``'s hot-path subscriptions (``style`` 'waitset' or 'executor').

    Create the hot subscriptions with :meth:`subscribe`; then call :meth:`spin_once`
    repeatedly. Callbacks get the message only.
    """

    def __init__(self, node, style: str = "waitset", *, housekeeping_period_s: float = HOUSEKEEPING_PERIOD_S):
        if style not in LOOP_STYLES:
            raise ValueError(f"loop style {style!r} is not one of {LOOP_STYLES}")
        self.node = node
        self.style = style
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self._group = HotPath() if style == "waitset" else None
        self._hot: list = []                  # (subscription, callback, message type)
        self._ws = None
        self._hk_period = housekeeping_period_s
        self._hk_next = 0.0
        self.wakeups = 0                      # wait returns with something ready (waitset)
        self.taken = 0                        # messages taken from the hot subscriptions

    def subscribe(self, msg_type, topic: str, callback, qos, *, wakes: bool = True, **kwargs):
        """A hot-path subscription, taken by this loop in the order subscribed.

        ``wakes``: whether a message on it ends a wait (waitset style; :meth:`set_wakes`
        changes it). Every hot subscription is taken at every wake-up, waking or not.
        """
        cb = callback if self.style == "waitset" else self._counting(callback)
        sub = self.node.create_subscription(msg_type, topic, cb, qos, callback_group=self._group, **kwargs)
        with_info = sub._callback_type is sub.CallbackType.WithMessageInfo
        self._hot.append([sub, callback, msg_type, wakes, with_info])
        self._ws = None
        if self._group is not None and sub.event_handlers:
            # QoS events (message lost, incompatible QoS) are served by housekeeping, not the hot path
            events = self._events = getattr(self, "_events", None) or ReentrantCallbackGroup()
            for handler in sub.event_handlers:
                handler.callback_group = events
                events.add_entity(handler)
        return sub

    def unsubscribe_all(self) -> None:
        """Destroy the hot-path subscriptions (a lifecycle cleanup)."""
        for entry in self._hot:
            self.node.destroy_subscription(entry[0])
        self._hot.clear()
        self._ws = None

    def set_wakes(self, sub, wakes: bool) -> None:
        for entry in self._hot:
            if entry[0] is sub:
                entry[3] = wakes

    def ok(self) -> bool:
        return self.node.context.ok()

    def spin_once(self, timeout_s: float) -> int:
        """Wait at most ``timeout_s`` for a message on a waking hot-path subscription, then
        take every message that is there on all of them and hand each to its callback.

        Returns the number of hot-path messages taken (executor style: callbacks run, at
        most one). Housekeeping (the node's services and timers) runs when due.
        """
        if self.style == "executor":
            before = self.taken
            self.executor.spin_once(timeout_sec=max(timeout_s, 0.0))
            return self.taken - before
        hot = self._hot
        if self._ws is None:
            self._ws = _rclpy.WaitSet(len(hot), 0, 0, 0, 0, 0, self.node.context.handle)
        ws = self._ws
        ws.clear_entities()
        waiting = 0
        for sub, _, _, wakes, _ in hot:
            if wakes:
                ws.add_subscription(sub.handle)
                waiting += 1
        timeout_ns = max(int(timeout_s * 1e9), 0)
        if waiting:
            ws.wait(timeout_ns)
        elif timeout_ns:
            time.sleep(timeout_ns * 1e-9)
        n = 0
        for sub, callback, msg_type, _, with_info in hot:
            with sub.handle:
                take = sub.handle.take_message
                raw = sub.raw
                while True:
                    got = take(msg_type, raw)
                    if got is None:
                        break
                    n += 1
                    if with_info:
                        callback(got[0], got[1])
                    else:
                        callback(got[0])
        if n:
            self.wakeups += 1
            self.taken += n
        now = time.monotonic()
        if now >= self._hk_next:
            self._hk_next = now + self._hk_period
            self.housekeeping()
        return n

    def housekeeping(self) -> None:
        """Serve the node's non-hot entities once, without waiting (waitset style); give back a
        real-time priority dropped by a flood once it is over."""
        self.executor.spin_once(timeout_sec=0.0)
        if realtime_dropped:
            restore_realtime()

    def _counting(self, callback):
        """An executor-style callback that counts its messages in :attr:`taken`."""
        import inspect

        if len(inspect.signature(callback).parameters) == 2:
            def counted_with_info(msg, info):
                self.taken += 1
                callback(msg, info)
            return counted_with_info

        def counted(msg):
            self.taken += 1
            callback(msg)
        return counted

    def shutdown(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)


class Publishing:
    """Publish without letting a refused write end the loop.

    A reliable Fast DDS writer whose history is full of samples an overloaded reader has not
    acknowledged blocks up to 100 ms and then refuses the write (``RCLError: cannot publish
    data``: seen under a 10× message flood). The loop goes on; the failures are counted and
    logged at most once a second. A command that is not sent is covered by the plant's
    command watchdog.
    """

    def __init__(self, node):
        self._node = node
        self.failures = 0
        self._logged = -1e9

    def publish(self, pub, msg) -> bool:
        try:
            pub.publish(msg)
            return True
        except _rclpy.RCLError as e:
            if not self._node.context.ok():
                raise                            # shutting down: not ours to hide
            self.failures += 1
            now = time.monotonic()
            if now - self._logged >= 1.0:
                self._logged = now
                self._node.get_logger().error(f"publish on {pub.topic_name} failed ({self.failures} so far): "
                                              f"{str(e).splitlines()[0]}")
            return False


def apply_realtime(priority: int, cpus: list[int] | tuple[int, ...] = ()) -> str:
    """Give every thread of this process SCHED_FIFO ``priority`` (1–99; 0 = leave as is)
    and pin them to ``cpus`` (empty = leave as is). Threads created later inherit both.

    Only for loops that always block (a wait with a timeout): a SCHED_FIFO thread that
    spins starves the machine. As a safety net, RLIMIT_RTTIME signals a real-time thread
    that runs ``RT_CPU_LIMIT_S`` without blocking (SIGXCPU), and the process drops to normal
    scheduling (:func:`_drop_realtime`). Returns what was done, or raises
    PermissionError/OSError with the reason (the caller reports it).
    """
    done = []
    if cpus:
        for tid in _threads():
            os.sched_setaffinity(tid, set(cpus))
        done.append(f"CPUs {sorted(set(cpus))}")
    if priority > 0:
        resource.setrlimit(resource.RLIMIT_RTTIME, (_RT_LIMIT_US, _RT_LIMIT_US + 2_000_000))
        signal.signal(signal.SIGXCPU, _drop_realtime)
        global _rt_priority
        _rt_priority = priority
        count = _schedule_all(os.SCHED_FIFO, priority, strict=True)
        done.append(f"SCHED_FIFO {priority} on {count} threads")
    return ", ".join(done) or "default scheduling"


def _threads() -> list[int]:
    return [int(t) for t in os.listdir("/proc/self/task")]


def _schedule_all(policy: int, priority: int, *, strict: bool = False) -> int:
    """Every thread of this process to ``policy`` at ``priority``; the number of threads. With
    ``strict`` a refusal is raised (start-up), else a thread that is gone or refuses is skipped."""
    tids = _threads()
    param = os.sched_param(priority)
    for tid in tids:
        try:
            os.sched_setscheduler(tid, policy, param)
        except OSError:
            if strict:
                raise
    return len(tids)


#: Set while the loop has lost its real-time priority (SIGXCPU): the nodes report it.
realtime_dropped = False
_rt_priority = 0
_dropped_at = 0.0
RT_RESTORE_AFTER_S = 2.0          # a dropped priority is given back this long after the drop


def restore_realtime() -> None:
    """Give a dropped priority back once RT_RESTORE_AFTER_S have passed (called between steps):
    a flood that is over should not leave the loop starving behind others; one that goes on
    drops it again."""
    global realtime_dropped
    if realtime_dropped and time.monotonic() - _dropped_at >= RT_RESTORE_AFTER_S:
        realtime_dropped = False
        _schedule_all(os.SCHED_FIFO, _rt_priority)
        # The kernel counts RLIMIT_RTTIME per thread until the thread wakes up from a sleep *as a
        # real-time thread*, and it raised the soft limit by 1 s with each SIGXCPU. A loop kept
        # busy by a flood (never sleeping while dropped) went on from its old count, and after
        # two drops met the hard limit: SIGKILL (reproduced in test_rt_loop.py). So: sleep once,
        # now under SCHED_FIFO (the count restarts at the wake-up; the other threads block on their
        # own), then put the soft limit back.
        time.sleep(1e-4)
        try:
            resource.setrlimit(resource.RLIMIT_RTTIME, (_RT_LIMIT_US, resource.getrlimit(resource.RLIMIT_RTTIME)[1]))
        except (OSError, ValueError):
            pass


def _drop_realtime(signum, frame) -> None:
    """SIGXCPU: a real-time thread ran RT_CPU_LIMIT_S without blocking (a flood of messages
    keeps the loop busy, or a bug spins it). Drop every thread to normal scheduling — the
    machine stays responsive, the loop goes on — instead of being killed by the hard limit;
    :func:`restore_realtime` gives it back later."""
    global realtime_dropped, _dropped_at
    realtime_dropped = True
    _dropped_at = time.monotonic()
    _schedule_all(os.SCHED_OTHER, 0)
    os.write(2, b"fjr: real-time priority dropped: a thread ran 0.5 s without blocking (SIGXCPU); "
                b"normal scheduling for 2 s\n")


def leave_realtime() -> None:
    """At shutdown: every thread back to normal scheduling and SIGXCPU ignored. Python restores
    the default handlers while it finalizes, and a SIGXCPU then (a shutdown that keeps a
    real-time thread busy for RT_CPU_LIMIT_S) would end a clean exit as 'CPU time limit
    exceeded' (exit 152)."""
    if not _rt_priority:
        return
    signal.signal(signal.SIGXCPU, signal.SIG_IGN)
    _schedule_all(os.SCHED_OTHER, 0)


def freeze_gc() -> None:
    """Move everything allocated so far out of the collector's reach (``gc.freeze``): the
    loop then allocates little, and a full collection of start-up objects (18.5 ms
    measured in the plant) no longer lands in a control period."""
    gc.collect()
    gc.freeze()

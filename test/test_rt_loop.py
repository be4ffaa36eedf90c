"""The real-time safety net of fjr_common/rt_loop.py, on the kernel's own RLIMIT_RTTIME.

A SCHED_FIFO loop that a flood keeps busy (never sleeping) gets SIGXCPU after
RT_CPU_LIMIT_S and drops to normal scheduling; ``restore_realtime`` gives SCHED_FIFO back
two seconds later. The kernel counts a thread's real-time CPU time until it wakes from a
sleep as a real-time thread, and raises the soft limit by 1 s with each SIGXCPU: restored
without a sleep, the count went on and the second drop met the hard limit — SIGKILL (the
controller died so in test_fuzz.py). Here: three drop/restore cycles of a spinning process,
each dropped after ~RT_CPU_LIMIT_S again, and a clean exit (not 137 = SIGKILL, nor 152 =
a SIGXCPU while Python finalizes).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = r'''
import os, sys, time
from fjr_common import rt_loop
rt_loop.apply_realtime(5)
def spin(s):
    end = time.monotonic() + s
    while time.monotonic() < end:
        pass
for cycle in range(3):
    t0 = time.monotonic()
    while not rt_loop.realtime_dropped and time.monotonic() - t0 < 3:
        spin(0.02)
    print(f"dropped {time.monotonic() - t0:.3f}", flush=True)
    spin(rt_loop.RT_RESTORE_AFTER_S + 0.05)     # busy while dropped, never sleeping
    rt_loop.restore_realtime()                  # as the loop calls it between steps
    assert os.sched_getscheduler(0) == os.SCHED_FIFO
rt_loop.leave_realtime()
print("done", flush=True)
'''


def test_drop_and_restore_cycles_never_meet_the_hard_limit(tmp_path):
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (PermissionError, OSError) as e:
        pytest.skip(f"SCHED_FIFO not permitted here: {e}")
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, (out.returncode, out.stdout, out.stderr)
    drops = [float(ln.split()[1]) for ln in out.stdout.splitlines() if ln.startswith("dropped")]
    from fjr_common.rt_loop import RT_CPU_LIMIT_S
    assert len(drops) == 3 and all(0.8 * RT_CPU_LIMIT_S < d < 2.5 * RT_CPU_LIMIT_S for d in drops), out.stdout
    assert out.stdout.rstrip().endswith("done")

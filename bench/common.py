"""Helpers shared by the benchmarks in bench/: timing, statistics, environment, results.

Timing uses :func:`time.perf_counter_ns` (monotonic, integer nanoseconds). Statistics
are order statistics (median, p99), robust to the odd scheduler hiccup; every summary
keeps the sample count and the extremes so a reader can judge the tail.

    from bench.common import Timer, summarize, env_info, write_results

    t = Timer()
    for _ in range(10_000):
        with t:
            work()
    print(summarize(t.samples_ns))
    write_results("mine", {"work": summarize(t.samples_ns)})   # bench/results/mine.json

A script run as ``python bench/x.py`` puts the repo root on ``sys.path`` first (see
bench_plant.py) so that ``bench.common`` and the source tree's packages import.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

__all__ = ["now_ns", "Timer", "time_calls", "time_repeats", "summarize", "timer_overhead_ns",
           "env_info", "host_speed", "write_results", "RESULTS_DIR", "fmt_ns"]

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent
RESULTS_DIR = BENCH_DIR / "results"

now_ns = time.perf_counter_ns

# Environment variables that change numerical libraries' behaviour or our code paths.
_ENV_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_CORETYPE",
             "FJR_CODEGEN", "FJR_CACHE_DIR", "CC", "PYTHONHASHSEED")


class Timer:
    """Context manager collecting one perf_counter_ns sample per ``with`` block."""

    def __init__(self):
        self.samples_ns: list[int] = []
        self._t0 = 0

    def __enter__(self):
        self._t0 = now_ns()
        return self

    def __exit__(self, *exc):
        self.samples_ns.append(now_ns() - self._t0)
        return False


def time_calls(fn: Callable[[int], object], count: int) -> np.ndarray:
    """Time ``fn(i)`` for i in range(count) one call at a time (ns per call, int64).

    Includes one timer read (see :func:`timer_overhead_ns`)."""
    out = np.empty(count, dtype=np.int64)
    for i in range(count):
        t0 = now_ns()
        fn(i)
        out[i] = now_ns() - t0
    return out


def time_repeats(fn: Callable[[], object], repeats: int, warmup: int = 1) -> np.ndarray:
    """Wall time of ``fn()`` (ns), ``warmup`` untimed calls then ``repeats`` timed ones."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeats, dtype=np.int64)
    for i in range(repeats):
        t0 = now_ns()
        fn()
        out[i] = now_ns() - t0
    return out


def timer_overhead_ns(count: int = 100_000) -> float:
    """Median cost of two back-to-back perf_counter_ns reads: the floor of any sample."""
    s = np.empty(count, dtype=np.int64)
    for i in range(count):
        t0 = now_ns()
        s[i] = now_ns() - t0
    return float(np.median(s))


def summarize(samples_ns: Iterable[float], scale: float = 1.0) -> dict:
    """Order statistics of samples in ns (divided by ``scale``, e.g. a per-call count)."""
    a = np.asarray(list(samples_ns) if not isinstance(samples_ns, np.ndarray) else samples_ns,
                   dtype=float) / scale
    if a.size == 0:
        raise ValueError("no samples")
    return {"n": int(a.size), "median_ns": float(np.median(a)), "p90_ns": float(np.percentile(a, 90)),
            "p99_ns": float(np.percentile(a, 99)), "mean_ns": float(a.mean()),
            "min_ns": float(a.min()), "max_ns": float(a.max())}


def fmt_ns(ns: float) -> str:
    """Human-readable duration."""
    for unit, f in (("s", 1e9), ("ms", 1e6), ("µs", 1e3)):
        if ns >= f:
            return f"{ns / f:.3g} {unit}"
    return f"{ns:.3g} ns"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _run(cmd: list[str], cwd: Path | None = None) -> str | None:
    try:
        r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def _version(mod: str) -> str | None:
    try:
        m = __import__(mod)
    except ImportError:
        return None
    return getattr(m, "__version__", None)


def host_speed() -> dict:
    """Two facts that say how fast this host is for our kind of work, comparable between hosts:
    the cost of one clock read (``time.perf_counter_ns``, median of 20 runs of 10⁵) and the
    wall time of a fixed pure-Python loop (10⁷ iterations of ``s += i``, best of 3)."""
    reads = []
    for _ in range(20):
        t0 = time.perf_counter_ns()
        for _ in range(100_000):
            time.perf_counter_ns()
        reads.append((time.perf_counter_ns() - t0) / 100_000)
    loops = []
    for _ in range(3):
        t0 = time.perf_counter()
        s = 0
        for i in range(10_000_000):
            s += i
        loops.append(time.perf_counter() - t0)
    return {"clock_read_ns": float(np.median(reads)), "python_loop_1e7_s": min(loops)}


def env_info() -> dict:
    """Where and when the figures were measured."""
    cc = os.environ.get("CC") or "cc"
    cc_version = _run([cc, "--version"])
    commit = _run(["git", "rev-parse", "HEAD"], REPO)
    dirty = _run(["git", "status", "--porcelain", "--untracked-files=no"], REPO)
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    return {
        "timestamp": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpus_usable": affinity,
        "python": sys.version.split()[0],
        "python_implementation": platform.python_implementation(),
        "numpy": _version("numpy"),
        "scipy": _version("scipy"),
        "casadi": _version("casadi"),
        "cc": cc_version.splitlines()[0] if cc_version else None,
        "git_commit": commit,
        "git_dirty": bool(dirty) if dirty is not None else None,
        "env": {k: os.environ.get(k) for k in _ENV_VARS},
        "timer_overhead_ns": timer_overhead_ns(),
        "host_speed": host_speed(),
        "load_average_1_5_15": list(os.getloadavg()),   # other work on the host when the figures were written
    }


def write_results(name: str, data: dict, directory: Path | str | None = None) -> Path:
    """Write ``{"benchmark": name, "environment": env_info(), **data}`` to
    ``<directory>/<name>.json`` (default bench/results/) atomically; returns the path."""
    d = Path(directory) if directory is not None else RESULTS_DIR
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{name}.json"
    doc = {"benchmark": name, "environment": env_info(), **data}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=_json_default) + "\n")
    os.replace(tmp, path)
    return path


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")

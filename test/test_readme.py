"""The README's own flow, as written: its commands are extracted from README.md and run.

The section "Run it here, one terminal per node" gives three blocks: the nodes (recorder,
controller, plant — started in that order, the plant ends itself after ``duration_s``), the
commands for a running loop (``fjr-param``, ``fjr-lifecycle``), and the report. They are run
as the README gives them, in a fresh ``out/`` (a temporary folder) and on an isolated domain,
with one change: the plant's ``duration_s`` is shortened to 2 s. Waits are for events (a node's
log line, a process's exit), never fixed times.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

from conftest import REPO

START_TIMEOUT = 60.0          # a node's start-up (imports, compiled code) on a slow host

SECTION = "## Run it here, one terminal per node"


def readme_blocks() -> list[list[str]]:
    """The fenced blocks of the README's section, each as its commands (continuations joined)."""
    text = (REPO / "README.md").read_text()
    start = text.index(SECTION)
    end = text.index("\n## ", start + len(SECTION))
    blocks = re.findall(r"```\n(.*?)```", text[start:end], flags=re.S)
    out = []
    for b in blocks:
        joined = re.sub(r"\\\n\s*", " ", b)
        out.append([ln.strip() for ln in joined.splitlines() if ln.strip() and not ln.strip().startswith("#")])
    return out


def as_run(cmd: str, out: Path) -> str:
    """The command as the README gives it, in a fresh out/ and with a 2 s run."""
    cmd = cmd.replace("out/", f"{out}/")
    return re.sub(r"duration_s:=[0-9.]+", "duration_s:=2.0", cmd)


def bash(cmd: str, env: dict, log: Path) -> subprocess.Popen:
    fh = open(log, "wb")
    return subprocess.Popen(["bash", "-c", f"source tools/env.sh >/dev/null && exec {cmd}"], cwd=REPO, env=env,
                            stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def wait_for(proc: subprocess.Popen, log: Path, text: str, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in log.read_text(errors="replace"):
            return True
        if proc.poll() is not None:
            return text in log.read_text(errors="replace")
        time.sleep(0.05)
    return False


def test_the_readme_flow_runs_as_written(ros_env, tmp_path):
    nodes, running, report = readme_blocks()
    assert [c.split()[0].rsplit("/", 1)[-1] for c in nodes] == ["recorder", "controller", "plant"], nodes
    assert all(c.split()[0] in ("fjr-param", "fjr-lifecycle") for c in running), running
    assert len(report) == 1 and "fjr-report" in report[0], report
    out = tmp_path / "out"
    env = dict(ros_env)
    procs = []
    try:
        logs = [tmp_path / f"{c.split()[0].rsplit('/', 1)[-1]}.log" for c in nodes]
        rec = bash(as_run(nodes[0], out), env, logs[0])
        procs.append(rec)
        assert wait_for(rec, logs[0], "recording", START_TIMEOUT), logs[0].read_text()
        ctrl = bash(as_run(nodes[1], out), env, logs[1])
        procs.append(ctrl)
        assert wait_for(ctrl, logs[1], "gc frozen after start-up", START_TIMEOUT), logs[1].read_text()
        plant = bash(as_run(nodes[2], out), env, logs[2])
        procs.append(plant)
        assert plant.wait(timeout=120) == 0, logs[2].read_text()        # it ends itself after duration_s
        assert "duration reached" in logs[2].read_text()
        # on the still running controller: the parameter and lifecycle commands, as written
        for cmd in running:
            p = subprocess.run(["bash", "-c", f"source tools/env.sh >/dev/null && {cmd}"], cwd=REPO, env=env,
                               capture_output=True, text=True, timeout=60)
            assert p.returncode == 0, (cmd, p.stdout, p.stderr)
        # the order to stop: the recorder (it drains and closes the bag), then the controller
        os.killpg(rec.pid, signal.SIGINT)
        assert rec.wait(timeout=30) == 0, logs[0].read_text()
        assert "none missed" in logs[0].read_text(), logs[0].read_text()
        os.killpg(ctrl.pid, signal.SIGINT)
        assert ctrl.wait(timeout=30) == 0, logs[1].read_text()
        assert "Failed to publish log message" not in logs[1].read_text()   # a clean end is clean
        p = subprocess.run(["bash", "-c", f"source tools/env.sh >/dev/null && {as_run(report[0], out)}"], cwd=REPO,
                           env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stdout + p.stderr
        summary = json.loads((out / "summary.json").read_text())
        assert summary["ok"] and summary["samples"] >= 1500, summary
        assert (out / "run.npz").is_file() and (out / "run.rrd").stat().st_size > 0
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)


def test_the_readme_names_only_files_that_exist():
    """Every repository path the README names (in backticks, or as a link) is there."""
    text = (REPO / "README.md").read_text()
    paths = set(re.findall(r"`((?:config|docs|examples|bench|tools|test|fjr_\w+)/[\w./-]+)`", text))
    paths |= set(re.findall(r"\]\(((?:docs|bench)/[\w./-]+)\)", text))
    missing = sorted(p for p in paths if not (REPO / p.split(" ")[0]).exists())
    assert not missing, missing

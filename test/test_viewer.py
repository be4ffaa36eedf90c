"""Rerun viewers that fjr starts listen on 127.0.0.1 unless asked (fjr_control/viewer.py).

The listening sockets are read from the kernel (/proc/net/tcp, tcp6), not from rerun's
own log: a viewer started by :func:`spawn_viewer` listens on 127.0.0.1 only, and one
started with rerun's defaults on every interface — the reason the bind address is given.
The viewer runs as a gRPC server only (``window=False``): this host has no display.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time

import pytest
import rerun as rr

from fjr_control.viewer import LOCALHOST, rerun_executable, spawn_viewer, viewer_command


def free_port() -> int:
    with socket.socket() as s:
        s.bind((LOCALHOST, 0))
        return s.getsockname()[1]


def _sockets():
    """(local address, local port, remote port, state) of every TCP socket on the host, from /proc/net."""
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        try:
            with open(table) as fh:
                lines = fh.read().splitlines()[1:]
        except FileNotFoundError:
            continue
        for line in lines:
            local, remote, state = line.split()[1:4]
            addr, p = local.split(":")
            if v6:
                words = [addr[i:i + 8] for i in range(0, 32, 8)]
                ip = socket.inet_ntop(socket.AF_INET6, b"".join(bytes.fromhex(w)[::-1] for w in words))
            else:
                ip = socket.inet_ntoa(bytes.fromhex(addr)[::-1])
            yield ip, int(p, 16), int(remote.split(":")[1], 16), state


def listening_on(port: int) -> set[str]:
    """Local addresses of the TCP sockets in LISTEN (0A) on ``port``, any process."""
    return {ip for ip, p, _, state in _sockets() if state == "0A" and p == port}


def connections_to(port: int) -> int:
    """ESTABLISHED (01) connections whose remote end is ``port``."""
    return sum(1 for _, _, rp, state in _sockets() if state == "01" and rp == port)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)       # its own session (start_new_session)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def wait_listening(port: int, proc: subprocess.Popen, timeout: float = 30.0) -> set[str]:
    end = time.monotonic() + timeout
    while not (found := listening_on(port)):
        assert proc.poll() is None, f"rerun exited with {proc.returncode}"
        assert time.monotonic() < end, f"nothing listens on {port}"
        time.sleep(0.05)
    return found


def test_spawned_viewer_listens_on_localhost_only(tmp_path):
    port = free_port()
    rec = rr.RecordingStream("fjr_test_viewer")
    proc = spawn_viewer(rec, port=port, window=False, timeout_s=30.0, log_path=tmp_path / "rerun.log")
    try:
        assert proc is not None and proc.poll() is None
        assert listening_on(port) == {"127.0.0.1"}, (listening_on(port), (tmp_path / "rerun.log").read_text())
        rec.log("x", rr.Scalars([1.0]))               # the stream is connected to it and sends
        rec.flush(timeout_sec=30.0)
        assert connections_to(port) >= 1
        # a second spawn on the same port reuses the running viewer, as rr.spawn does
        assert spawn_viewer(rr.RecordingStream("fjr_test_viewer"), port=port, window=False) is None
    finally:
        rec.disconnect()
        stop(proc)


def test_rerun_defaults_listen_on_every_interface():
    """Why the bind is given: `rerun --serve-grpc` with rerun's own --bind listens on 0.0.0.0."""
    assert "[default: 0.0.0.0]" in subprocess.run([rerun_executable(), "--help"], capture_output=True,
                                                  text=True, check=True).stdout
    port = free_port()
    cmd = [a for a in viewer_command(port=port, window=False)]
    i = cmd.index("--bind")
    del cmd[i:i + 2]                                  # rerun's default bind
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        assert wait_listening(port, proc) == {"0.0.0.0"}
    finally:
        stop(proc)


def test_viewer_command_and_bad_port():
    cmd = viewer_command(port=9876)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and "--serve-grpc" not in cmd
    assert viewer_command(bind="0.0.0.0", window=False)[2] == "0.0.0.0"
    with pytest.raises(ValueError, match="port 0 is not in 1..65535"):
        viewer_command(port=0)

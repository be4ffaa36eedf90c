"""A Rerun viewer started by fjr listens on 127.0.0.1 unless asked otherwise.

rerun-sdk 0.41 binds its servers to every interface by default (``rerun --help``:
``--bind`` "[default: 0.0.0.0]"): the native viewer's gRPC server (9876), and with
``--serve-web`` the web viewer (9090) too, and ``rr.spawn()`` has no bind option. Neither
server authenticates: whoever reaches the port reads the recording and can log into it.
:func:`spawn_viewer` is ``RecordingStream.spawn`` with the bind address given
(``--bind 127.0.0.1`` by default); docs/security.md says how to open a viewer to a trusted
network. ROS-free; needs the ``viz`` extra (rerun-sdk).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

__all__ = ["LOCALHOST", "DEFAULT_PORT", "rerun_executable", "viewer_command", "spawn_viewer"]

LOCALHOST = "127.0.0.1"
DEFAULT_PORT = 9876          # rerun's own default gRPC port


def rerun_executable() -> str:
    """The ``rerun`` binary of rerun-sdk's ``rerun_cli`` package, else ``rerun`` on PATH.

    The venv's ``bin/rerun`` is a Python script that runs the binary as its child, so
    stopping the script would leave the viewer running: the binary is started directly.
    """
    try:
        import rerun_cli
        exe = Path(rerun_cli.__file__).parent / "rerun"
        if os.access(exe, os.X_OK):
            return str(exe)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("no Rerun viewer: rerun-sdk's rerun_cli is not installed and 'rerun' is not on PATH "
                                "(pip install '.[viz]')")
    return found


def viewer_command(*, port: int = DEFAULT_PORT, bind: str = LOCALHOST, window: bool = True,
                   memory_limit: str = "75%", server_memory_limit: str = "1GiB") -> list[str]:
    """argv of a viewer listening on ``bind:port``; ``window=False``: only its gRPC server
    (``--serve-grpc``: it buffers the recording for a viewer that connects later)."""
    if not 0 < port < 65536:
        raise ValueError(f"viewer port {port} is not in 1..65535")
    cmd = [rerun_executable(), "--bind", bind, "--port", str(port), "--memory-limit", memory_limit,
           "--server-memory-limit", server_memory_limit, "--expect-data-soon"]
    return cmd + ([] if window else ["--serve-grpc"])


def _connect_host(bind: str) -> str:
    """Where to reach a server bound to ``bind`` from this host (a wildcard: its loopback)."""
    return {"0.0.0.0": LOCALHOST, "::": "::1", "": LOCALHOST}.get(bind, bind)


def _listening(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def spawn_viewer(rec, *, port: int = DEFAULT_PORT, bind: str = LOCALHOST, window: bool = True,
                 default_blueprint=None, timeout_s: float = 10.0, log_path: str | Path | None = None):
    """Start a viewer on ``bind:port`` and connect the RecordingStream ``rec`` to it.

    As ``rec.spawn()``: a viewer already listening on the port is reused (and None
    returned); otherwise the started process (its own session, output to ``log_path`` or
    discarded) once its port accepts connections. RuntimeError if it exits first,
    TimeoutError if it does not listen within ``timeout_s``.
    """
    host = _connect_host(bind)
    proc = None
    if not _listening(host, port):
        cmd = viewer_command(port=port, bind=bind, window=window)
        out = open(log_path, "ab") if log_path else subprocess.DEVNULL
        try:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=out, start_new_session=True,
                                    env={**os.environ, "RERUN_APP_ONLY": "true"})   # as rr.spawn: no analytics prompt
        finally:
            if log_path:
                out.close()
        end = time.monotonic() + timeout_s
        while not _listening(host, port):
            if proc.poll() is not None:
                raise RuntimeError(f"the Rerun viewer ({' '.join(cmd)}) exited with code {proc.returncode} "
                                   f"before listening on {bind}:{port}")
            if time.monotonic() > end:
                proc.kill()
                proc.wait()
                raise TimeoutError(f"the Rerun viewer did not listen on {bind}:{port} within {timeout_s:g} s")
            time.sleep(0.05)
    url_host = f"[{host}]" if ":" in host else host
    rec.connect_grpc(f"rerun+http://{url_host}:{port}/proxy", default_blueprint=default_blueprint)
    return proc

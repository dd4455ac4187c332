"""The perception service as the benchmarks start it: ``swarmvlm serve`` in its own process
on a free loopback port, waited for until ready, stopped with SIGTERM (then SIGKILL)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

import httpx

ROOT = Path(__file__).resolve().parents[1]


def start_service(
    env: dict[str, str],
    args: tuple[str, ...] = (),
    stderr: IO[Any] | int = subprocess.DEVNULL,
    ready_s: float = 240.0,
) -> tuple[subprocess.Popen[bytes], str, int]:
    """``swarmvlm serve [args]`` with ``env`` over this process's environment; returns the
    process, its base URL and its port once ``/readyz`` answers 200."""
    sys.path.insert(0, str(ROOT))
    from sim.nodes.launcher import free_port

    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmvlm.cli", "serve", *args, "--port", str(port)],
        env={**os.environ, **env},
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=stderr,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + ready_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"swarmvlm serve exited with {proc.returncode}")
        try:
            if httpx.get(url + "/readyz", timeout=2).status_code == 200:
                return proc, url, port
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    stop_service(proc)
    raise SystemExit(f"the service did not become ready in {ready_s:.0f} s")


def stop_service(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)

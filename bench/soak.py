"""Soak: mixed load against the perception service and, at the same time, whole lockstep runs
on a bus that carries hostile messages. Nothing may die, answer with a server error or grow.

    .venv/bin/python bench/soak.py [--minutes 10] [--clients 8]

The service is ``swarmvlm serve`` (detector backend) in its own process on loopback. For the
whole soak:

- ``--clients`` clients post valid frames (``docs/frames/case2_good.png``) back to back; a 503
  is the service's deliberate backpressure, and the client waits its ``Retry-After``;
- one client sends bad inputs in turn: bytes that are no image, a truncated PNG, a 16 kB PNG
  that declares 4096 x 4096, made-up HTTP methods, a 2 MB case PUT without a token, and raw
  sockets that send half a body and hang up;
- lockstep stacks (router, world, drone, robot; ``case1``) run one after another, while a
  thread puts out-of-envelope parameter sets on the perception key and garbage on every key.

It reports: answers by status, server errors (5xx other than 503), the stacks' runs and their
outcomes, processes that died, and the service's resident memory (``VmRSS``) after the first
minute and at the end. Passing: no server error, no dead process, every stack run a success,
the memory at the end within 10 % of the first minute's.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.serving import start_service, stop_service  # noqa: E402
from sim.nodes.launcher import Stack, StackSpec  # noqa: E402

TOKEN = "soak-admin-token"


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def declared_png(width: int, height: int) -> bytes:
    """A small PNG whose header declares ``width`` x ``height`` (its data is one row)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\x00" + b"\x00" * 3 * width)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def start(state: Path) -> tuple[subprocess.Popen[bytes], str, int]:
    env = {
        "SWARMVLM_PERCEPTION_CASES_PATH": str(state / "cases.json"),
        "SWARMVLM_PERCEPTION_ADMIN_TOKEN": TOKEN,
    }
    log = open(state / "service.log", "wb")  # noqa: SIM115 - the service's, for its life
    return start_service(env, ("--backend", "detector"), stderr=log)


class Tally:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.status: collections.Counter[str] = collections.Counter()
        self.errors: list[str] = []

    def add(self, what: str, code: int | str) -> None:
        with self.lock:
            self.status[f"{what} {code}"] += 1
            if isinstance(code, int) and code >= 500 and code != 503:
                self.errors.append(f"{what} {code}")


def valid_client(url: str, png: bytes, stop: threading.Event, tally: Tally) -> None:
    with httpx.Client(base_url=url, timeout=60) as c:
        while not stop.is_set():
            try:
                r = c.post("/v1/perceive", content=png, headers={"Content-Type": "image/png"})
            except httpx.HTTPError as exc:
                tally.add("valid", type(exc).__name__)
                continue
            tally.add("valid", r.status_code)
            if r.status_code == 503:
                stop.wait(float(r.headers.get("Retry-After", "1")))


def half_body(port: int) -> str:
    """Headers for a 200 kB body, 1 kB of it, then hang up."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(
            b"POST /v1/perceive HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\n"
            b"Content-Length: 200000\r\n\r\n" + b"\x89PNG" + b"\x00" * 1000
        )
    return "sent"


def bad_client(url: str, port: int, png: bytes, stop: threading.Event, tally: Tally) -> None:
    huge = declared_png(4096, 4096)
    junk = os.urandom(4096)
    big_case = json.dumps({"descriptions": ["x" * 1_000_000, "y" * 1_000_000]}).encode()
    with httpx.Client(base_url=url, timeout=60) as c:
        while not stop.is_set():
            for what, send in (
                (
                    "junk",
                    lambda: c.post(
                        "/v1/perceive", content=junk, headers={"Content-Type": "image/png"}
                    ),
                ),
                (
                    "truncated",
                    lambda: c.post(
                        "/v1/perceive",
                        content=png[: len(png) // 3],
                        headers={"Content-Type": "image/png"},
                    ),
                ),
                (
                    "declared 4096x4096",
                    lambda: c.post(
                        "/v1/perceive", content=huge, headers={"Content-Type": "image/png"}
                    ),
                ),
                ("method", lambda: c.request("BREW", "/v1/perceive")),
                ("method", lambda: c.request(f"X{os.urandom(3).hex()}", "/metrics")),
                (
                    "case PUT, no token",
                    lambda: c.put(
                        "/v1/cases/II",
                        content=big_case,
                        headers={"Content-Type": "application/json"},
                    ),
                ),
            ):
                try:
                    tally.add(what, send().status_code)
                except httpx.HTTPError as exc:
                    tally.add(what, type(exc).__name__)
            try:
                tally.add("half body", half_body(port))
            except OSError as exc:
                tally.add("half body", type(exc).__name__)
            stop.wait(0.05)


def hostile_bus(stack: Stack, stop: threading.Event) -> None:
    from shared.bus import Bus, bus_config
    from shared.keys import Keys

    keys = Keys()
    bad_params = json.dumps(
        {
            "schema_version": 1,
            "t": 0.0,
            "case_id": "I",
            "confident": True,
            "distance": 0.0,
            "m": 1e-9,
            "k": 400.0,
            "d": 1e-9,
            "f_coeff": 0.45,
        }
    ).encode()
    with Bus(bus_config("client", [stack.spec.endpoint], None, None), keys, "hostile") as bus:
        targets = keys.data_keys()
        while not stop.is_set():
            bus.session.put(keys.params_perception, bad_params)
            for key in targets:
                bus.session.put(key, b'{"schema_version": 1, "nonsense": true}')
            stop.wait(0.05)


def stacks(stop: threading.Event, results: list[dict[str, object]], logs: Path) -> None:
    from shared.bus import Bus, bus_config
    from shared.keys import Keys
    from shared.messages import RunOutcome

    while not stop.is_set():
        spec = StackSpec(scenario="case1", params="I", timeout_s=300, log_dir=logs)
        with Stack(spec) as s:
            s.start("router")
            quiet = threading.Event()
            hostile = threading.Thread(target=hostile_bus, args=(s, quiet), daemon=True)
            with Bus(bus_config("client", [spec.endpoint], None, None), Keys(), "soak") as bus:
                outcome = bus.latest(Keys().outcome, RunOutcome)
                for role in ("world", "drone", "robot"):
                    s.start(role)
                hostile.start()
                msg = outcome.wait(timeout=300)
                quiet.set()
                hostile.join(timeout=30)
                died = {r: p.poll() for r, p in s.procs.items() if p.poll() not in (None, 0)}
                results.append({"success": bool(msg and msg.summary.success), "died": died})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--clients", type=int, default=8)
    args = ap.parse_args()
    png = (ROOT / "docs" / "frames" / "case2_good.png").read_bytes()
    with tempfile.TemporaryDirectory(prefix="swarmvlm-soak-") as tmp:
        state = Path(tmp)
        proc, url, port = start(state)
        tally, stop = Tally(), threading.Event()
        runs: list[dict[str, object]] = []
        threads = [
            threading.Thread(target=valid_client, args=(url, png, stop, tally))
            for _ in range(args.clients)
        ]
        threads.append(threading.Thread(target=bad_client, args=(url, port, png, stop, tally)))
        threads.append(threading.Thread(target=stacks, args=(stop, runs, state / "stacks")))
        t0 = time.monotonic()
        for t in threads:
            t.start()
        rss_first: float | None = None
        samples = []
        try:
            while time.monotonic() - t0 < args.minutes * 60:
                time.sleep(5.0)
                if proc.poll() is not None:
                    break
                samples.append((time.monotonic() - t0, rss_mb(proc.pid)))
                if rss_first is None and samples[-1][0] >= 60.0:
                    rss_first = samples[-1][1]
        finally:
            stop.set()
            for t in threads:
                t.join(timeout=400)
            service_alive = proc.poll() is None
            rss_end = rss_mb(proc.pid) if service_alive else float("nan")
            stop_service(proc)
        log_lines = len((state / "service.log").read_text(errors="replace").splitlines())
    print(
        f"machine: {platform.platform()}, python {platform.python_version()}, {os.cpu_count()} CPUs"
    )
    print(f"soak of {args.minutes:g} min, {args.clients} valid clients + 1 hostile, stacks beside")
    print("| answers | count |")
    print("|---|---|")
    for key, n in sorted(tally.status.items()):
        print(f"| {key} | {n} |")
    ok_runs = sum(bool(r["success"]) for r in runs)
    died = [r["died"] for r in runs if r["died"]]
    print(f"server errors (5xx but 503): {len(tally.errors)}")
    print(
        f"stack runs: {len(runs)}, successful: {ok_runs}, with a dead process: {len(died)} {died}"
    )
    print(f"service alive at the end: {service_alive}; its log: {log_lines} lines")
    ratio = rss_end / rss_first if rss_first else float("nan")
    print(
        f"service RSS: {rss_first:.0f} MB after 1 min, {rss_end:.0f} MB at the end ({ratio:.3f}x)"
    )
    passed = (
        not tally.errors
        and not died
        and ok_runs == len(runs)
        and runs
        and service_alive
        and ratio <= 1.10
    )
    print("PASS" if passed else "FAIL")
    sys.exit(0 if passed else 1)


if __name__ == "__main__":
    main()

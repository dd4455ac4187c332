"""The perception service under concurrent load, over real HTTP: N clients (1, 2, 4, 8, 64)
posting the same valid frame to one ``swarmvlm serve`` on loopback.

    .venv/bin/python bench/service_load.py [--clients 1,2,4,8,64] [--seconds 10]
        [--max-requests 400] [--set TORCH_THREADS=1 --set MAX_IN_FLIGHT=2 ...]
        [--no-retry-after]

The service runs as ``swarmvlm serve`` (uvicorn, one worker) in a process of its own, started
and stopped by this script; its settings are the defaults, or ``--set KEY=VALUE`` for
``SWARMVLM_PERCEPTION_KEY``. The frame is ``docs/frames/case2_good.png`` (640x480, case II).
Each client is a thread with its own keep-alive connection, sending its next request when the
last is answered; after a 503 it waits the answer's ``Retry-After`` as a client should
(``--no-retry-after``: it asks again at once). Each client count runs for ``--seconds`` or
``--max-requests`` requests, whichever comes first.

Per client count: the answers per second (200s only), their ratio to one client's in the same
run, the p50 and p99 latency of the 200s, the share of 503s, the longest any request waited for
its answer or its 503, and the CPU the service's process and this one used (in cores, Linux
only): the clients share the machine with the service, so on a small machine they take part of
its cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.serving import start_service, stop_service  # noqa: E402

FRAME = ROOT / "docs" / "frames" / "case2_good.png"


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def loadavg() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def cpu_seconds(pid: int | None = None) -> float:
    """CPU time [s] of process ``pid`` (``/proc``), or of this one; nan where unknown."""
    if pid is None:
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def start(settings: dict[str, str], workdir: Path) -> tuple[subprocess.Popen[bytes], str]:
    env = {
        "SWARMVLM_PERCEPTION_CASES_PATH": str(workdir / "cases.json"),
        **{f"SWARMVLM_PERCEPTION_{k.upper()}": v for k, v in settings.items()},
    }
    proc, url, _ = start_service(env, ready_s=180.0)
    return proc, url


@dataclass
class Level:
    clients: int
    seconds: float = 0.0
    ok: list[float] = field(default_factory=list)  # latency of each 200 [s]
    busy: list[float] = field(default_factory=list)  # time to each 503 [s]
    other: dict[str, int] = field(default_factory=dict)  # any other outcome, counted
    server_cpu: float = float("nan")  # cores the service used on average
    client_cpu: float = float("nan")  # cores this process used on average

    @property
    def answers(self) -> int:
        return len(self.ok) + len(self.busy) + sum(self.other.values())

    @property
    def throughput(self) -> float:
        return len(self.ok) / self.seconds if self.seconds else 0.0

    @property
    def longest(self) -> float:
        return max(self.ok + self.busy, default=float("nan"))


def run_level(
    url: str,
    png: bytes,
    clients: int,
    seconds: float,
    max_requests: int,
    retry_after: bool,
    server_pid: int | None = None,
) -> Level:
    level = Level(clients)
    lock = threading.Lock()
    sent = 0
    t_end = 0.0  # set once every client is connected, just before they start
    go = threading.Barrier(clients + 1)

    def client() -> None:
        nonlocal sent
        # plain HTTP on loopback: no TLS context (loading CA certificates 64 times is work)
        with httpx.Client(base_url=url, timeout=120, verify=False) as c:
            c.get("/healthz")  # connected before the clock starts
            go.wait()
            while time.monotonic() < t_end:
                with lock:
                    if sent >= max_requests:
                        return
                    sent += 1
                t0 = time.perf_counter()
                try:
                    r = c.post("/v1/perceive", content=png, headers={"Content-Type": "image/png"})
                    outcome = str(r.status_code)
                except httpx.HTTPError as exc:
                    outcome, r = type(exc).__name__, None
                dt = time.perf_counter() - t0
                with lock:
                    if outcome == "200":
                        level.ok.append(dt)
                    elif outcome == "503":
                        level.busy.append(dt)
                    else:
                        level.other[outcome] = level.other.get(outcome, 0) + 1
                if outcome == "503" and retry_after and r is not None:
                    wait = float(r.headers.get("retry-after", "1"))
                    time.sleep(min(wait, max(0.0, t_end - time.monotonic())))

    threads = [threading.Thread(target=client, daemon=True) for _ in range(clients)]
    for t in threads:
        t.start()
    t_end = time.monotonic() + seconds
    go.wait()
    t0 = time.perf_counter()
    cpu0 = (cpu_seconds(server_pid), cpu_seconds())
    for t in threads:
        t.join(seconds + 180)
    level.seconds = time.perf_counter() - t0
    if server_pid is not None:
        level.server_cpu = (cpu_seconds(server_pid) - cpu0[0]) / level.seconds
    level.client_cpu = (cpu_seconds() - cpu0[1]) / level.seconds
    return level


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", default="1,2,4,8,64", help="client counts, comma-separated")
    ap.add_argument("--seconds", type=float, default=10.0, help="longest run per client count")
    ap.add_argument("--max-requests", type=int, default=400, help="most requests per count")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--no-retry-after", action="store_true", help="ask again at once on 503")
    args = ap.parse_args()
    counts = [int(x) for x in args.clients.split(",")]
    settings = dict(kv.split("=", 1) for kv in args.set)
    png = FRAME.read_bytes()
    print(
        f"machine: {platform.platform()}, {os.cpu_count()} cpus, python "
        f"{platform.python_version()}; load average before: {loadavg()}"
    )
    shown = " ".join(f"{k}={v}" for k, v in settings.items()) or "defaults"
    print(
        f"service: swarmvlm serve, settings {shown}; frame {FRAME.name} ({len(png)} bytes); "
        f"up to {args.seconds:g} s or {args.max_requests} requests per client count; "
        f"on 503 the clients {'ask again at once' if args.no_retry_after else 'wait Retry-After'}"
    )
    with tempfile.TemporaryDirectory(prefix="service-load-") as tmp:
        proc, url = start(settings, Path(tmp))
        try:
            run_level(url, png, 1, 3.0, 20, True)  # warm-up
            levels = [
                run_level(
                    url,
                    png,
                    n,
                    args.seconds,
                    args.max_requests,
                    not args.no_retry_after,
                    proc.pid,
                )
                for n in counts
            ]
        finally:
            stop_service(proc)
    base = next((lv.throughput for lv in levels if lv.clients == 1), levels[0].throughput)
    print()
    print(
        "| clients | requests | answers/s | vs 1 client | p50 ms | p99 ms | 503 share "
        "| longest wait ms | service cores | client cores | other |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for lv in levels:
        other = ", ".join(f"{k}: {v}" for k, v in sorted(lv.other.items())) or "-"
        print(
            f"| {lv.clients} | {lv.answers} | {lv.throughput:.1f} | "
            f"{lv.throughput / base if base else float('nan'):.2f} | "
            f"{pct(lv.ok, 0.5) * 1e3:.0f} | {pct(lv.ok, 0.99) * 1e3:.0f} | "
            f"{len(lv.busy) / max(1, lv.answers):.0%} | {lv.longest * 1e3:.0f} | "
            f"{lv.server_cpu:.2f} | {lv.client_cpu:.2f} | {other} |"
        )
    print()
    print(f"load average after: {loadavg()}")
    print("answers/s: 200s per second; p50/p99: the 200s' round trip; longest wait: the")
    print("longest any request waited for its answer or its 503")


if __name__ == "__main__":
    main()

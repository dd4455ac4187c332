"""Perception latency over real HTTP: one 640x480 frame, p50 and p99, split by stage, and the
throughput with 4 concurrent clients.

    .venv/bin/python bench/perception_latency.py [--requests 300] [--backend detector]

The service runs as ``swarmvlm serve`` (uvicorn, one worker) in its own process; this process is
the client. Each frame is a PNG rendered by the project (``docs/frames``): the clean good-light
frame (9 kB) and the same view in poor light as a PNG (660 kB of sensor noise, the dearest
frame to decode). The description cache makes a repeated description cost nothing to embed,
so the run is made twice: with the cache, and without it
(``SWARMVLM_PERCEPTION_EMBED_CACHE_SIZE=0``).
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.serving import start_service, stop_service  # noqa: E402


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def frame_png(name: str) -> bytes:
    path = next((ROOT / "docs" / "frames").glob(f"{name}.*"))
    buf = io.BytesIO()
    Image.open(path).convert("RGB").save(buf, "PNG")
    return buf.getvalue()


def start(backend: str, cache: bool) -> tuple[subprocess.Popen[bytes], str]:
    env = {"SWARMVLM_PERCEPTION_CASES_PATH": f"/tmp/bench-cases-{os.getpid()}-{int(cache)}.json"}
    if not cache:
        env["SWARMVLM_PERCEPTION_EMBED_CACHE_SIZE"] = "0"
    proc, url, _ = start_service(env, ("--backend", backend), ready_s=180.0)
    return proc, url


def one_client(url: str, png: bytes, n: int) -> tuple[list[float], list[dict[str, float]]]:
    lat: list[float] = []
    stages: list[dict[str, float]] = []
    with httpx.Client(base_url=url, timeout=60) as c:
        for _ in range(n):
            t0 = time.perf_counter()
            r = c.post("/v1/perceive", content=png, headers={"Content-Type": "image/png"})
            lat.append(time.perf_counter() - t0)
            r.raise_for_status()
            stages.append(r.json()["timings_ms"])
    return lat, stages


def concurrent(url: str, png: bytes, clients: int, per_client: int) -> float:
    done: list[int] = []

    def run() -> None:
        lat, _ = one_client(url, png, per_client)
        done.append(len(lat))

    threads = [threading.Thread(target=run) for _ in range(clients)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return sum(done) / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=300)
    ap.add_argument("--backend", default="detector")
    args = ap.parse_args()
    frames = {
        "case2, good light": frame_png("case2_good"),
        "case2, poor light": frame_png("case2_poor"),
    }
    print(
        f"machine: {platform.platform()}, {os.cpu_count()} cpus, python {platform.python_version()}"
    )
    print(f"backend {args.backend}, {args.requests} requests per row, client in another process")
    print()
    print(
        "| frame | embed cache | p50 ms | p99 ms | decode | model | embed | search "
        "| 4 clients req/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for cache in (True, False):
        proc, url = start(args.backend, cache)
        try:
            for label, png in frames.items():
                one_client(url, png, 20)  # warm-up
                lat, stages = one_client(url, png, args.requests)
                med = {k: statistics.median(s[k] for s in stages) for k in stages[0]}
                rps = concurrent(url, png, 4, max(args.requests // 4, 10))
                print(
                    f"| {label}, PNG {len(png) // 1024} kB | {'on' if cache else 'off'} | "
                    f"{pct(lat, 0.5) * 1e3:.1f} | {pct(lat, 0.99) * 1e3:.1f} | "
                    f"{med['decode']:.1f} | {med['model']:.1f} | {med['embed']:.2f} | "
                    f"{med['search']:.2f} | {rps:.0f} |"
                )
        finally:
            stop_service(proc)
    print()
    print("stage columns: the service's own medians [ms]; p50/p99: the client's round trip")


if __name__ == "__main__":
    main()

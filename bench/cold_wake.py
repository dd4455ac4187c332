"""What sleeping costs the next piece of work: decoding a world tick after an idle gap.

    .venv/bin/python bench/cold_wake.py [--repeats 400]

A lockstep agent sleeps while the world steps its physics (about 1 ms a tick) and wakes to
decode the next ``WorldTick``. This times that decode (``WorldTick.model_validate_json`` of a
tick without a scan, 479 bytes), and a plain ``json.loads`` of the same bytes, back to back
and after sleeping 0.5, 2 and 5 ms, one process, nothing else running. On a virtual machine
whose idle vCPUs give their cores away, the work after a sleep runs from cold caches;
``bench/bus_latency.py``'s paced baseline exists because of this.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared.messages import Clock, Pose, WorldTick, encode  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=400)
    args = ap.parse_args()
    pose = Pose(t=1.0, tick=3, position=(1.12, 2.23, 1.0), velocity=(0.1, 0.2, 0.0), yaw=0.3)
    clock = Clock(tick=3, t=1.0, dt=1 / 48, scan=False, frame=False, timing="lockstep")
    payload = encode(WorldTick(clock=clock, drone_pose=pose, robot_pose=pose))
    print(f"machine: {platform.platform()}, python {platform.python_version()}")
    print(
        f"| idle gap before it | WorldTick decode p50 us | json.loads p50 us |  ({len(payload)} B)"
    )
    print("|---|---|---|")
    for gap in (0.0, 0.0005, 0.002, 0.005):
        cols = []
        for work in (lambda: WorldTick.model_validate_json(payload), lambda: json.loads(payload)):
            xs = []
            for _ in range(args.repeats):
                if gap:
                    time.sleep(gap)
                t0 = time.perf_counter()
                work()
                xs.append(time.perf_counter() - t0)
            cols.append(statistics.median(xs) * 1e6)
        label = "none (back to back)" if gap == 0 else f"{gap * 1e3:g} ms"
        print(f"| {label} | {cols[0]:.1f} | {cols[1]:.1f} |")


if __name__ == "__main__":
    main()

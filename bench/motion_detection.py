"""How soon the robot's tracker calls a mover moving, and how often it calls a still box moving.

    .venv/bin/python bench/motion_detection.py [--cross 60] [--clutter 30] [--workers 2]

Flies the ``cross`` family (crossing carts) and the ``clutter`` family (still boxes only) on
design seeds from 0 with the method and Table I's row, and records every scan's lidar clusters
with the movers' true places and whether each is moving. The records are then replayed
through :class:`agents.robot.obstacle_tracks.ObstacleTracker` twice, in the same run: with the
returns' registration (the default) and with the centre's test alone
(``TrackFilterConfig(registration=False)``). A track is matched to the true object nearest its
centre (within 0.6 m). Printed, for each: the delay from each start of a mover's motion to its
track first being called moving (median and 90th percentile, and starts never seen as
moving), and the still boxes ever called moving with the scans they were. Machine and date
too.

The replay holds the closed loop's scans fixed, so both trackers see the same clusters; the
layouts are design seeds, which the thresholds were set on (nothing here is a held-out figure).
"""

from __future__ import annotations

import argparse
import datetime as dt
import platform
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def record(family: str, seed: int) -> dict[str, Any]:
    """One closed-loop run's scans: (t, [(centre, radius, points)], {mover: (pos, moving)})."""
    from dataclasses import replace

    from agents.robot import obstacle_tracks
    from evaluation.trials import _layout
    from shared.params import TABLE_I, ActiveParams
    from sim.runner import Runner, make_config

    scenario = _layout(family, seed)
    runner = Runner(
        scenario,
        ActiveParams(scenario.family, TABLE_I[scenario.family], "default", 1),
        replace(make_config(), stop_on_collision=True),
    )
    world = runner.world
    scans: list[Any] = []
    update = obstacle_tracks.ObstacleTracker.update

    def spy(self: Any, t: float, clusters: list[Any]) -> Any:
        movers = {
            m.name: (
                m.position().copy(),
                m.wait_s <= 0 and not m.paused and (m.mode == "shuttle" or m.s < m.length),
            )
            for m in world.movers
        }
        scans.append((t, [(c.center.copy(), c.radius, c.points.copy()) for c in clusters], movers))
        return update(self, t, clusters)

    obstacle_tracks.ObstacleTracker.update = spy  # type: ignore[method-assign]
    try:
        runner.run()
    finally:
        obstacle_tracks.ObstacleTracker.update = update  # type: ignore[method-assign]
    still = [(o.name, np.asarray(o.center_w)[:2]) for o in scenario.short()]
    return {"scans": scans, "still": still}


def replay(runs: list[dict[str, Any]], registration: bool) -> dict[str, Any]:
    from agents.robot.obstacle_links import ObstacleLinkConfig
    from agents.robot.obstacle_tracks import Cluster, ObstacleTracker, TrackFilterConfig

    delays: list[float] = []
    unseen = 0
    false_boxes = 0
    false_scans = 0
    for run in runs:
        tracker = ObstacleTracker(
            ObstacleLinkConfig(), TrackFilterConfig(registration=registration)
        )
        started: dict[str, float] = {}
        seen: set[str] = set()
        was: dict[str, bool] = {}
        flagged: set[str] = set()
        for t, clusters, movers in run["scans"]:
            for name, (_, moving) in movers.items():
                if moving and not was.get(name, False):
                    started[name] = t
                    seen.discard(name)
                    unseen += 1
                was[name] = moving
            tracks = tracker.update(t, [Cluster(c, r, p) for c, r, p in clusters])
            for tr in tracks:
                if tr.last_seen != t or not tr.moving:
                    continue
                best, best_d, kind = "", 0.6, ""
                for name, (pos, moving) in movers.items():
                    d = float(np.linalg.norm(tr.center - pos))
                    if d < best_d:
                        best, best_d, kind = name, d, "moving" if moving else "waiting"
                for name, pos in run["still"]:
                    d = float(np.linalg.norm(tr.center - pos))
                    if name not in movers and d < best_d:
                        best, best_d, kind = name, d, "still"
                if kind == "moving" and best not in seen and best in started:
                    seen.add(best)
                    unseen -= 1
                    delays.append(t - started[best])
                elif kind == "still":
                    false_scans += 1
                    flagged.add(best)
        false_boxes += len(flagged)
    d = np.array(delays)
    return {
        "starts": len(d) + unseen,
        "p50_s": float(np.median(d)) if len(d) else None,
        "p90_s": float(np.percentile(d, 90)) if len(d) else None,
        "unseen": unseen,
        "false_boxes": false_boxes,
        "false_scans": false_scans,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cross", type=int, default=60, help="cross design seeds from 0")
    ap.add_argument("--clutter", type=int, default=30, help="clutter design seeds from 0")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    jobs = [("cross", s) for s in range(args.cross)] + [("clutter", s) for s in range(args.clutter)]
    with ProcessPoolExecutor(args.workers) as pool:
        runs = list(pool.map(record, [f for f, _ in jobs], [s for _, s in jobs]))
    cross, clutter = runs[: args.cross], runs[args.cross :]
    print(f"machine: {platform.node()} {platform.machine()}, {dt.date.today()}")
    print(f"cross seeds 0-{args.cross - 1}, clutter seeds 0-{args.clutter - 1} (design)")
    for name, reg in (("registration + centre", True), ("centre alone", False)):
        a, b = replay(cross, reg), replay(clutter, reg)
        print(
            f"{name:22s} starts {a['starts']}: delay p50 {a['p50_s']:.2f} s, p90 "
            f"{a['p90_s']:.2f} s, never seen {a['unseen']} | still boxes called moving: "
            f"{b['false_boxes']} ({b['false_scans']} scans)"
        )


if __name__ == "__main__":
    main()

"""Small values several test files share (not fixtures: they are used at import time too)."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from shared.bus import Bus, bus_config
from shared.keys import Keys
from shared.messages import Clock, Pose, RunOutcome, WorldTick
from shared.summary import RunSummary


def example_summary(**changes: Any) -> RunSummary:
    """A run's summary as a world puts it; its figures are plausible and mean nothing."""
    fields: dict[str, Any] = {
        "scenario": "case1",
        "family": "I",
        "seed": None,
        "success": True,
        "clean_success": True,
        "reason": "success",
        "collisions": 0,
        "drone_path_m": 4.2,
        "robot_path_m": 5.6,
        "max_deviation_m": 0.4,
        "rms_jerk_mps3": 3.0,
        "formation_rms_m": 0.1,
        "formation_max_m": 0.3,
        "near_misses": 0,
        "min_clearance_m": 0.3,
        "safety_interventions": 0,
        "obstacle_links_formed": 1,
        "stuck": False,
        "time_to_goal_s": 20.0,
        "sim_time_s": 20.0,
        "wall_time_s": 2.0,
        "realtime_factor": 10.0,
        "params": {
            "case_id": "I",
            "m": 1.0,
            "k": 5.0,
            "d": 2.5,
            "f_coeff": 0.68,
            "source": "default",
            "version": 0,
        },
    }
    return RunSummary(**{**fields, **changes})


def speed(p: Pose) -> float:
    """Horizontal speed [m/s] of a pose."""
    return float(np.hypot(p.velocity[0], p.velocity[1]))


class Watcher:
    """A test's own window on the bus: the sim time and both vehicles' speeds."""

    def __init__(self, endpoint: str) -> None:
        self.keys = Keys()
        self.bus = Bus(bus_config("client", [endpoint], None, None), self.keys, "test")
        # a lockstep world sends each tick as one WorldTick, a realtime one key by key
        self.ticks = self.bus.queue(self.keys.world_tick, WorldTick, maxsize=100000)
        self.clock = self.bus.latest(self.keys.clock, Clock)
        self.robot = self.bus.queue(self.keys.robot_pose, Pose, maxsize=100000)
        self.drone = self.bus.queue(self.keys.drone_pose, Pose, maxsize=100000)
        self.outcome = self.bus.latest(self.keys.outcome, RunOutcome)
        self.robot_log: list[Pose] = []
        self.drone_log: list[Pose] = []
        self._t = -1.0

    def sim_time(self) -> float:
        self.collect()
        c = self.clock.get()
        return max(self._t, -1.0 if c is None else c.t)

    def wait_sim_time(self, t: float, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while self.sim_time() < t:
            assert time.monotonic() < deadline, f"sim time never reached {t}"
            time.sleep(0.02)

    def collect(self) -> None:
        for tick in self.ticks.drain():
            self.robot_log.append(tick.robot_pose)
            self.drone_log.append(tick.drone_pose)
            self._t = tick.clock.t
        self.robot_log += self.robot.drain()
        self.drone_log += self.drone.drain()

    def close(self) -> None:
        self.bus.close()


@contextlib.contextmanager
def flooding(put_once: Callable[[], None], period_s: float, most: int) -> Iterator[None]:
    """Call ``put_once`` every ``period_s`` (at most ``most`` times) on a thread while the
    ``with`` block runs; the thread is stopped and joined at its end."""
    done = threading.Event()

    def run() -> None:
        for _ in range(most):
            if done.is_set():
                return
            put_once()
            done.wait(period_s)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join(timeout=30)

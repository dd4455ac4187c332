"""What an agent's control period costs in itself, and what building a message costs.

    .venv/bin/python bench/agent_tick_cost.py [--scenario case4]

One in-process run of the scenario (``sim.runner``) with the drone agent's and the robot
agent's ``tick`` timed (``time.perf_counter``), the robot's split by whether a lidar scan came
with the tick; then a ``RobotCommand`` message built 10,000 times from numpy scalars and from
plain floats (``shared.messages.vec2``), the two ways its fields can arrive, in five
alternating rounds (the fastest round of each is printed). This is the
computation the bus round trip (``bench/bus_latency.py``) carries beyond the transport.

Last, how numpy's ``np.dot`` of two 2-vectors rounds, on random pairs: against the plain
expression ``a0*b0 + a1*b1`` and against one fused multiply-add, ``fma(a1, b1, a0*b0)``
(computed exactly with fractions). The agents' control laws take such dots in their inner
loops (the APF planner's repulsion and barriers), so a port of them to plain floats keeps
their bits, and the replicated runs', only if it rounds the way ``np.dot`` does.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from fractions import Fraction
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from agents.drone.agent import DroneAgent  # noqa: E402
from agents.robot.agent import RobotAgent  # noqa: E402
from shared.messages import RobotCommand, vec2  # noqa: E402
from sim.runner import run_scenario  # noqa: E402
from sim.scenarios import load_scenario  # noqa: E402


def _timed(cls: type, key: Any, out: dict[str, list[float]]) -> None:
    orig = cls.tick

    def tick(self: Any, *a: Any, **k: Any) -> Any:
        t0 = time.perf_counter()
        result = orig(self, *a, **k)
        out[key(a)].append(time.perf_counter() - t0)
        return result

    cls.tick = tick


def _message_cost(make: Any, n: int = 10000) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        make()
    return (time.perf_counter() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="case4")
    args = ap.parse_args()
    times: dict[str, list[float]] = {"drone": [], "robot, no scan": [], "robot, scan": []}
    _timed(DroneAgent, lambda a: "drone", times)
    # RobotAgent.tick(t, pos, yaw, vel, drone_pos, drone_vel, scan, route)
    _timed(RobotAgent, lambda a: "robot, scan" if a[6] is not None else "robot, no scan", times)
    summary = run_scenario(load_scenario(args.scenario))
    print(f"machine: {platform.platform()}, python {platform.python_version()}")
    print(f"run: {args.scenario}, success {summary['success']}")
    print("| tick | n | p50 us | p90 us |")
    print("|---|---|---|---|")
    for name, xs in times.items():
        xs = sorted(xs)
        print(
            f"| {name} | {len(xs)} | {statistics.median(xs) * 1e6:.0f} | "
            f"{xs[int(0.9 * len(xs))] * 1e6:.0f} |"
        )
    x = np.array([1.0, 2.0])
    fields: dict[str, Any] = {
        "t": 1.0,
        "tick": 3,
        "omega": 0.1,
        "wheel_left": 1.0,
        "wheel_right": 2.0,
        "links": [],
        "intervened": False,
        "stuck": False,
        "clearance": 0.3,
        "mode": "track",
    }

    def numpy_fields() -> Any:
        return RobotCommand(
            v=np.float64(0.3), x_ref=tuple(x), delta=tuple(x), dx=tuple(x), **fields
        )

    def float_fields() -> Any:
        return RobotCommand(v=0.3, x_ref=vec2(x), delta=vec2(x), dx=vec2(x), **fields)

    # five alternating rounds, the fastest of each: the machine's noise is larger than the gap
    costs: dict[str, list[float]] = {"numpy": [], "floats": []}
    for _ in range(5):
        costs["numpy"].append(_message_cost(numpy_fields))
        costs["floats"].append(_message_cost(float_fields))
    from_numpy, from_floats = min(costs["numpy"]), min(costs["floats"])
    print(
        f"RobotCommand built from numpy scalars {from_numpy * 1e6:.1f} us, "
        f"from plain floats {from_floats * 1e6:.1f} us ({from_numpy / from_floats:.1f}x)"
    )
    plain, fused, n = dot_rounding()
    print(
        f"np.dot of two 2-vectors equals a0*b0 + a1*b1 in {plain} of {n} random pairs, "
        f"and fma(a1, b1, a0*b0) in {fused} of {n}"
    )


def dot_rounding(n: int = 20000, seed: int = 0) -> tuple[int, int, int]:
    """Of ``n`` random pairs of 2-vectors, how many ``np.dot`` gives the same bits as the
    plain expression, and as one fused multiply-add (exact in fractions, rounded once)."""
    rng = np.random.default_rng(seed)
    a, b = rng.standard_normal((n, 2)), rng.standard_normal((n, 2))
    plain = fused = 0
    for u, v in zip(a, b, strict=True):
        d = float(np.dot(u, v))
        a0, a1, b0, b1 = float(u[0]), float(u[1]), float(v[0]), float(v[1])
        plain += d == a0 * b0 + a1 * b1
        fused += d == float(Fraction(a1) * Fraction(b1) + Fraction(a0 * b0))
    return plain, fused, n


if __name__ == "__main__":
    main()

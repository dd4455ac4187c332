"""The baseline follower: a Nav2-style DWB local planner on the robot.

What these tests prove (a unicycle integrated here, scans ray-cast against circles; no
simulator):

* following a straight drone track in the open, the commands drive the robot along the
  track to within its goal tolerance, and it never gets ahead of the drone;
* with a box of returns dead on the path, no trajectory the planner chooses brings a return
  within the footprint's padding, and the robot never touches the box: it goes around or
  stops;
* every command keeps the robot's velocity limits and, where the safety layer left it
  alone, its acceleration limits;
* ``set_params`` changes nothing, and ``brake`` slows at the acceleration limit;
* the footprint costmap counts every return within the padded rectangle at any pose (the
  exact point-to-rectangle distance as reference) and none far beyond it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from agents.robot.agent import RobotAgentConfig, RobotCommand, Scan
from agents.robot.local_planner import (
    NAV2_DEFAULTS,
    DwbFollower,
    FootprintCostmap,
    LocalPlannerConfig,
)
from agents.robot.safety import footprint_distances
from shared.geometry import Arena
from shared.params import TABLE_I, ActiveParams

CFG = RobotAgentConfig()
FP = CFG.footprint
PLANNER = LocalPlannerConfig()
DT = CFG.dt
# the drone's track: a straight line from the origin at 30 degrees, flown at cruise
HEADING = math.radians(30.0)
DIRECTION = np.array([math.cos(HEADING), math.sin(HEADING)])
NORMAL = np.array([-DIRECTION[1], DIRECTION[0]])
CRUISE = 0.45
GOAL_ALONG = 6.0
GOAL = GOAL_ALONG * DIRECTION
# a 0.6 m square box of nine small circles, centred on the track 3 m along it
BOX_ALONG = 3.0
BOX = [
    (*(BOX_ALONG * DIRECTION + a * DIRECTION + b * NORMAL), 0.1)
    for a in (-0.2, 0.0, 0.2)
    for b in (-0.2, 0.0, 0.2)
]
Circles = list[tuple[float, float, float]]


def ray_cast(origin: np.ndarray, yaw: float, circles: Circles, t: float = 0.0) -> Scan:
    """A 180-beam, 4 m scan from ``origin`` against circles ``(x, y, r)``."""
    angles = np.linspace(-math.pi, math.pi, 180, endpoint=False)
    d = np.stack([np.cos(angles + yaw), np.sin(angles + yaw)], axis=1)
    ranges = np.full(len(angles), 4.0)
    for cx, cy, r in circles:
        oc = origin - (cx, cy)
        b = d @ oc
        disc = b * b - (oc @ oc - r * r)
        hit = -b - np.sqrt(np.maximum(disc, 0.0))
        ranges = np.where((disc >= 0.0) & (hit > 0.0), np.minimum(ranges, hit), ranges)
    return Scan(t, origin.copy(), yaw, angles, ranges, 4.0)


def circle_points(circles: Circles, n: int = 90) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return np.concatenate(
        [np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1) for x, y, r in circles]
    )


def follower(active: str = "I") -> DwbFollower:
    return DwbFollower(CFG, ActiveParams(active, TABLE_I[active]), GOAL, Arena(), [])


def drone_at(t: float) -> tuple[np.ndarray, np.ndarray]:
    """The drone's ground position and its planned route ahead (to 2 m on, or the goal)."""
    s = min(CRUISE * t, GOAL_ALONG)
    route = np.linspace(s, min(s + 2.0, GOAL_ALONG), 10)[:, None] * DIRECTION
    return s * DIRECTION, route


def run(
    circles: Circles,
    seconds: float,
    agent: DwbFollower | None = None,
    each: Callable[[DwbFollower, float, np.ndarray, float, Scan | None], None] | None = None,
) -> dict[str, Any]:
    """Drive a unicycle with the follower's commands; scans every 4th tick (12 Hz)."""
    agent = agent or follower()
    pos, yaw, v = np.zeros(2), HEADING, 0.0
    poses, drone, cmds = [], [], []
    plans: list[tuple[np.ndarray, np.ndarray]] = []
    for k in range(int(round(seconds / DT))):
        t = k * DT
        p_d, route = drone_at(t)
        scan = ray_cast(pos, yaw, circles, t) if k % 4 == 0 else None
        if each is not None:
            each(agent, t, pos, yaw, scan)
        vel = v * np.array([math.cos(yaw), math.sin(yaw)])
        plan_before = agent.plan
        cmd = agent.tick(t, pos, yaw, vel, p_d, np.zeros(2), scan, route)
        if agent.plan is not plan_before and agent.plan is not None and len(agent.plan.poses):
            plans.append((agent.plan.poses, agent.costmap.points))
        v, w = cmd.v, cmd.omega
        mid = yaw + 0.5 * w * DT
        pos = pos + v * DT * np.array([math.cos(mid), math.sin(mid)])
        yaw += w * DT
        poses.append((pos[0], pos[1], yaw))
        drone.append(p_d)
        cmds.append(cmd)
    return {
        "poses": np.array(poses),
        "drone": np.array(drone),
        "cmds": cmds,
        "plans": plans,
        "agent": agent,
    }


@pytest.fixture(scope="module")
def open_run() -> dict[str, Any]:
    return run([], 19.0)


@pytest.fixture(scope="module")
def box_run() -> dict[str, Any]:
    return run(BOX, 12.0)


def test_it_follows_the_track_to_the_goal_without_overtaking_the_drone(
    open_run: dict[str, Any],
) -> None:
    xy, drone = open_run["poses"][:, :2], open_run["drone"]
    along, lateral = xy @ DIRECTION, xy @ NORMAL
    assert np.all(along <= drone @ DIRECTION + 0.02)  # never ahead of the drone
    assert np.abs(lateral).max() < 0.05  # on the track
    assert math.dist(xy[-1], GOAL) <= CFG.goal_tolerance
    last: RobotCommand = open_run["cmds"][-1]
    assert last.v == 0.0 and not last.stuck
    # the local goal (x_ref) is never past the drone either, but for the final goal once
    # the drone is there
    goals = np.array([c.x_ref for c in open_run["cmds"]]) @ DIRECTION
    arrived = np.linalg.norm(drone - GOAL, axis=1) <= PLANNER.drone_arrival
    assert np.all((goals <= drone @ DIRECTION + 1e-9) | (arrived & (goals <= GOAL_ALONG + 1e-9)))
    assert open_run["agent"].safety.interventions == 0
    # it keeps up: within 1 m of the drone along the track while the drone cruises
    cruising = (drone @ DIRECTION > 1.0) & (drone @ DIRECTION < GOAL_ALONG)
    assert np.all((drone @ DIRECTION - along)[cruising] < 1.0)


def test_with_a_box_on_the_path_it_keeps_the_footprint_clear_and_goes_around_or_stops(
    box_run: dict[str, Any],
) -> None:
    poses = box_run["poses"]
    surface = circle_points(BOX)
    clearance = footprint_distances(poses[:, :2], poses[:, 2], surface, FP).min()
    assert clearance > 0.0  # never touches the box
    # every chosen trajectory keeps the padding from the returns the planner saw
    assert box_run["plans"]
    for traj, returns in box_run["plans"]:
        if len(returns):
            d = footprint_distances(traj[:, :2], traj[:, 2], returns, FP)
            assert d.min() >= PLANNER.footprint_padding
    along = poses[:, :2] @ DIRECTION
    went_around = along[-1] > BOX_ALONG + 0.3 + FP.half_length
    stopped = all(c.v == 0.0 for c in box_run["cmds"][-48:])
    assert went_around or stopped
    assert along.max() > 1.5  # it did drive toward the box first


@pytest.mark.parametrize("which", ["open_run", "box_run"])
def test_commands_keep_the_velocity_and_acceleration_limits(
    which: str, request: pytest.FixtureRequest
) -> None:
    result = request.getfixturevalue(which)
    tr = CFG.tracker
    prev = (0.0, 0.0)
    for cmd in result["cmds"]:
        assert abs(cmd.v) <= tr.v_max + 1e-12 and abs(cmd.omega) <= tr.w_max + 1e-12
        if not cmd.intervened:
            assert cmd.v >= PLANNER.min_vel_x
            assert abs(cmd.v - prev[0]) <= tr.a_max * DT + 1e-12
            assert abs(cmd.omega - prev[1]) <= PLANNER.acc_lim_theta * DT + 1e-12
        prev = (cmd.v, cmd.omega)
        wl, wr = CFG.drive.wheel_speeds(cmd.v, cmd.omega)
        assert (cmd.wheel_left, cmd.wheel_right) == (wl, wr)
        assert not cmd.links and not cmd.delta.any() and not cmd.dx.any()


def test_set_params_changes_nothing() -> None:
    rows = list(TABLE_I)
    other = follower("VI")
    commands: list[tuple[float, float, np.ndarray]] = []

    def shadow(agent: DwbFollower, t: float, pos: np.ndarray, yaw: float, scan: Any) -> None:
        k = int(round(t / DT))
        other.set_params(ActiveParams(rows[k % len(rows)], TABLE_I[rows[k % len(rows)]]))
        p_d, route = drone_at(t)
        cmd = other.tick(t, pos, yaw, np.zeros(2), p_d, np.zeros(2), scan, route)
        commands.append((cmd.v, cmd.omega, cmd.x_ref))

    result = run(BOX, 6.0, each=shadow)
    assert len(commands) == len(result["cmds"])
    for (v, w, x_ref), cmd in zip(commands, result["cmds"], strict=True):
        assert (v, w) == (cmd.v, cmd.omega)
        assert np.array_equal(x_ref, cmd.x_ref)
    assert other.links.formed_count == 0


def test_the_costmap_counts_every_return_within_the_padded_footprint() -> None:
    rng = np.random.default_rng(3)
    grid = FootprintCostmap(5.0, PLANNER.resolution, PLANNER.orientation_bins)
    pad = PLANNER.footprint_padding
    for _ in range(20):
        center = rng.uniform(-1.0, 1.0, 2)
        points = center + rng.uniform(-2.2, 2.2, (40, 2))
        grid.update(points, center)
        x, y = center[0] + rng.uniform(-1.2, 1.2, 300), center[1] + rng.uniform(-1.2, 1.2, 300)
        yaw = rng.uniform(-7.0, 7.0, 300)
        counted = grid.count(x, y, yaw, FP.half_length + pad, FP.half_width + pad)
        d = footprint_distances(np.stack([x, y], axis=1), yaw, points, FP)
        assert np.all(counted >= (d < pad).sum(axis=1))
        # a cell's diagonal and the orientation bin's turn at most beyond the padding
        assert np.all(counted[d.min(axis=1) > pad + 0.1] == 0)


def test_limits_come_from_the_robot_and_nav2_defaults_are_named() -> None:
    agent = follower()
    assert (agent.v_max, agent.w_max, agent.a_max) == (
        CFG.tracker.v_max,
        CFG.tracker.w_max,
        CFG.tracker.a_max,
    )
    assert agent.inflation_radius >= FP.half_width
    fields = {f.name for f in dataclasses.fields(LocalPlannerConfig)}
    assert set(NAV2_DEFAULTS) <= fields
    kept = ("vx_samples", "vtheta_samples", "sim_time", "cost_scaling_factor", "path_dist_scale")
    for name in kept:
        assert getattr(PLANNER, name) == NAV2_DEFAULTS[name]
    vt, wt = agent.window(0.3, 0.2)
    assert vt.min() >= PLANNER.min_vel_x and vt.max() <= CFG.tracker.v_max
    assert np.abs(wt).max() <= CFG.tracker.w_max and 0.0 in wt
    assert len(vt) == PLANNER.vx_samples * (PLANNER.vtheta_samples + 1)


def test_brake_slows_at_the_limit_and_holds() -> None:
    agent = follower()
    last = run([], 6.0, agent=agent)["cmds"][-1]
    assert last.v > 0.3
    cmd = agent.brake(6.0, np.zeros(2))
    assert cmd.v == pytest.approx(last.v - CFG.tracker.a_max * DT) and cmd.omega == 0.0
    assert agent.brake(6.1, np.zeros(2), stop_now=True).v == 0.0

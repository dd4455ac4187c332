"""The ground robot's brain: impedance link to the drone, obstacle links, safety, PID.

One control period (``tick``) of the robot agent, the same whether it runs inside
``swarmvlm sim`` or as its own process on the bus::

    scan    -> obstacles (clusters, tracks) -> obstacle links -> delta       (eq. 3)
    v_d     -> F_ext = -c_link v_d -> impedance link -> dx;  x_ref = p_d + dx  (eq. 2)
    x_ref   -> PID on distance and heading -> (v, omega) -> safety layer -> wheels

Pure numpy; time is passed in, so it runs on sim time and wall time alike.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from agents.robot.impedance import ImpedanceLink
from agents.robot.obstacle_links import (
    Link,
    ObstacleLinkConfig,
    ObstacleLinks,
    cluster_scan,
    mapped_beams,
    project_on_polyline,
    scan_points,
)
from agents.robot.obstacle_tracks import ObstacleTracker, Track
from agents.robot.room import room_function
from agents.robot.safety import SafetyConfig, SafetyLayer, StuckDetector
from agents.robot.speed_plan import SpeedPlanConfig, SpeedPlanner
from agents.robot.tracker import DiffDrive, ReferenceTracker, TrackerConfig
from agents.robot.yielding import YieldConfig, Yielder, predicted
from shared.geometry import Arena, FloatArray, Footprint, Obstacle2D, row_norms
from shared.params import ActiveParams

logger = logging.getLogger(__name__)


def crosses(track: Track, route_w: FloatArray) -> bool:
    """Whether a moving track goes more across the route than along it, where it meets it."""
    if not track.moving:
        return False
    _, _, d_hat = project_on_polyline(track.center, route_w)
    along = abs(float(np.dot(track.velocity, d_hat)))
    across = abs(float(d_hat[0] * track.velocity[1] - d_hat[1] * track.velocity[0]))
    return across > along


# The drone's ground track is kept as points this far apart, this many at most.
TRACK_SPACING_M = 0.05
TRACK_POINTS = 400


class GroundTrack:
    """The drone's ground track as the robot keeps it: points at least ``TRACK_SPACING_M``
    apart, the last ``TRACK_POINTS`` of them. The method and the baseline planner both follow
    it from the robot onward."""

    def __init__(self) -> None:
        self._points: list[FloatArray] = []
        # the track as one array (K, 2), built when first needed after it grows
        self._array: FloatArray | None = None

    def add(self, p_d: FloatArray) -> None:
        """Take the drone's ground position (2,) of this control period."""
        last = self._points[-1] if self._points else None
        if last is None or math.hypot(last[0] - p_d[0], last[1] - p_d[1]) >= TRACK_SPACING_M:
            self._points.append(p_d.copy())
            if len(self._points) > TRACK_POINTS:
                del self._points[0]
            self._array = None

    def ahead_of(self, pos: FloatArray) -> FloatArray:
        """The track (K, 2) from its point nearest ``pos`` on (read-only; empty at first)."""
        if self._array is None:
            self._array = np.array(self._points).reshape(-1, 2)
            self._array.setflags(write=False)
        track = self._array
        if len(track):
            track = track[int(np.argmin(row_norms(track - pos))) :]
        return track


@dataclass(frozen=True)
class RobotAgentConfig:
    footprint: Footprint = field(default_factory=Footprint)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    links: ObstacleLinkConfig = field(default_factory=ObstacleLinkConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    drive: DiffDrive = field(default_factory=DiffDrive)
    yielding: YieldConfig = field(default_factory=YieldConfig)
    speed_plan: SpeedPlanConfig = field(default_factory=SpeedPlanConfig)
    # F_ext = -c_link * v_d [N*s/m]
    c_link: float = 1.0
    # control period [s]
    dt: float = 1.0 / 48.0
    # the robot's goal tolerance [m]
    goal_tolerance: float = 0.3
    # ablations: replace the impedance link by a rigid follow / switch obstacle links off
    impedance: bool = True
    obstacle_links: bool = True


@dataclass(frozen=True)
class Scan:
    """A 2-D lidar scan with the robot pose it was taken at."""

    t: float
    # sensor origin [m, world] (2,) and the robot's yaw [rad] at the time of the scan
    origin_w: FloatArray
    yaw: float
    # beam angles [rad, body frame] (N,) and ranges [m] (N,); no return = max_range or inf
    angles: FloatArray
    ranges: FloatArray
    max_range: float


@dataclass(frozen=True)
class RobotCommand:
    v: float
    omega: float
    wheel_left: float
    wheel_right: float
    x_ref: FloatArray
    delta: FloatArray
    dx: FloatArray
    links: tuple[Link, ...]
    intervened: bool
    stuck: bool
    clearance: float


class RobotAgent:
    def __init__(
        self,
        cfg: RobotAgentConfig,
        active: ActiveParams,
        goal_w: FloatArray,
        arena: Arena,
        tall: list[Obstacle2D],
    ) -> None:
        self.cfg = cfg
        self.active = active
        self.goal = np.asarray(goal_w, dtype=float)[:2].copy()
        self.arena = arena
        self.tall = list(tall)
        self.link = ImpedanceLink(active.params, cfg.dt, cfg.c_link)
        self.tracker = ReferenceTracker(cfg.tracker)
        self.obstacles = ObstacleTracker(cfg.links)
        self.links = ObstacleLinks(cfg.links, cfg.footprint)
        self.safety = SafetyLayer(cfg.footprint, cfg.safety)
        self.stuck = StuckDetector(cfg.safety)
        self._room = room_function(self.tall, arena)
        self._points = np.zeros((0, 2))
        self._prev_ref: FloatArray | None = None
        self._delta = np.zeros(2)
        self.track = GroundTrack()
        self.yielder = Yielder(cfg.yielding, cfg.footprint)
        self.speed_planner = SpeedPlanner(cfg.speed_plan, cfg.footprint)
        # the moving tracks of the latest scan, for the space-time speed plan, and the
        # scan's other returns
        self._movers: list[Track] = []
        self._crossing: list[Track] = []
        self._still = np.zeros((0, 2))
        # the speed cap that crossing traffic sets [m/s] and the escape speed, per scan
        self._cap = math.inf
        self._escape: float | None = None
        # the moving tracks' returns and velocities of the latest scan, for the safety layer
        self._moving: tuple[FloatArray, FloatArray] | None = None

    def set_map(self, tall: list[Obstacle2D]) -> None:
        self.tall = list(tall)
        self._room = room_function(self.tall, self.arena)

    def set_params(self, active: ActiveParams) -> None:
        """Adopt a new parameter set while moving; the link's state carries over."""
        if active != self.active:
            logger.info(
                "robot adopts params %s (%s v%d)", active.case_id, active.source, active.version
            )
        self.active = active
        self.link.set_params(active.params)

    def _route(self, pos: FloatArray, drone_route_w: FloatArray | None) -> FloatArray:
        """The drone's track from the robot onward, then its planned route (K, 2)."""
        track = self.track.ahead_of(pos)
        ahead = np.zeros((0, 2)) if drone_route_w is None else np.asarray(drone_route_w)
        route = np.vstack([track, ahead]) if len(ahead) else track
        if len(route) < 2:
            route = np.array([pos, self.goal])
        return route

    def observe_scan(
        self, scan: Scan, speed: float, route_w: FloatArray, pos_w: FloatArray, yaw: float
    ) -> None:
        pts, valid = scan_points(scan.origin_w, scan.yaw, scan.angles, scan.ranges, scan.max_range)
        self._points = self._still = pts[valid]
        if not self.cfg.obstacle_links:
            return
        # walls and mapped tall obstacles form no links: their beams are marked once,
        # for the whole scan, and their groups never become clusters
        mapped = mapped_beams(pts, valid, self.tall, self.arena, self.cfg.links.map_tolerance)
        clusters = cluster_scan(
            scan.origin_w,
            scan.yaw,
            scan.angles,
            scan.ranges,
            scan.max_range,
            self.cfg.links,
            exclude=mapped,
            points=(pts, valid),
        )
        tracks = self.obstacles.update(scan.t, clusters)
        # only the tracks seen in this scan are taken as moving: a lost track's prediction
        # runs on from its last sighting, and can run far
        seen = [tr for tr in tracks if tr.last_seen == scan.t]
        self._moving = self._moving_points(seen)
        self._movers = [tr for tr in seen if tr.moving] if self.cfg.yielding.enabled else []
        self._crossing = []
        self._still = self._still_points(seen)
        route = np.asarray(route_w, dtype=float).reshape(-1, 2)
        linked = tracks
        self._cap, self._escape = math.inf, None
        if self._movers and len(route) >= 2:
            if self.cfg.yielding.planner == "windows":
                s_robot = project_on_polyline(pos_w, route)[0]
                conflicts = self.yielder.conflicts_on(scan.t, route, s_robot, tracks)
                self._cap = self.yielder.speed_cap(s_robot, conflicts)
                self._escape = self.yielder.escape(scan.t, pos_w, yaw, speed, tracks)
            # a mover that crosses the route is let pass, not swerved round: the speed plan
            # times the robot's way past it; one going along the route is swerved round
            self._crossing = [tr for tr in self._movers if crosses(tr, route)]
            linked = [tr for tr in tracks if tr not in self._crossing]
        self._delta = self.links.update(
            scan.t, pos_w, yaw, speed, route_w, linked, self.active.params, self._room
        )

    def tick(
        self,
        t: float,
        pos_w: FloatArray,
        yaw: float,
        vel_w: FloatArray,
        drone_pos_w: FloatArray,
        drone_vel_w: FloatArray,
        scan: Scan | None = None,
        drone_route_w: FloatArray | None = None,
    ) -> RobotCommand:
        cfg = self.cfg
        pos = np.asarray(pos_w, dtype=float)[:2]
        vel = np.asarray(vel_w, dtype=float)[:2]
        heading = np.array([math.cos(yaw), math.sin(yaw)])
        speed = float(np.dot(vel, heading))
        p_d = np.asarray(drone_pos_w, dtype=float)[:2]
        v_d = np.asarray(drone_vel_w, dtype=float)[:2]
        self.track.add(p_d)
        if scan is not None:
            self.observe_scan(scan, speed, self._route(pos, drone_route_w), pos, yaw)
        delta = self._delta if cfg.obstacle_links else np.zeros(2)
        if cfg.impedance:
            dx = self.link.step(v_d, delta)
        else:
            dx = delta.copy()
        x_ref = p_d + dx
        ref_vel = np.zeros(2) if self._prev_ref is None else (x_ref - self._prev_ref) / cfg.dt
        self._prev_ref = x_ref.copy()
        d_goal = math.hypot(self.goal[0] - pos[0], self.goal[1] - pos[1])
        v_before = self.tracker.last_v
        v, w = self.tracker.command(cfg.dt, pos, yaw, x_ref, ref_vel, v_d)
        if self._crossing and cfg.yielding.planner == "space-time":
            v, w = self._plan_speed(t, pos, yaw, speed, v, w, v_before, drone_route_w)
        elif self._escape is not None:
            v, w = self.tracker.limit(cfg.dt, self._escape, v_before), 0.0
            self.yielder.escape_ticks += 1
        elif v > self._cap:
            v = self.tracker.limit(cfg.dt, self._cap, v_before)
            self.yielder.yield_ticks += 1
        # the moving tracks' returns are checked where they will be, the rest where they are
        v, w, intervened = self.safety.filter(pos, yaw, v, w, self._still, self._moving)
        stuck = self.stuck.update(t, d_goal, done=d_goal <= cfg.goal_tolerance)
        wl, wr = cfg.drive.wheel_speeds(v, w)
        return RobotCommand(
            v,
            w,
            wl,
            wr,
            x_ref,
            delta.copy(),
            dx.copy(),
            tuple(self.links.links.values()),
            intervened,
            stuck,
            self.safety.last_clearance,
        )

    def brake(
        self, t: float, pos_w: FloatArray, stop_now: bool = False, decel: float | None = None
    ) -> RobotCommand:
        """Brake to a stop and hold (the drone's plan is stale, the mission is aborted,
        or an emergency stop: ``stop_now`` drops the speed to zero at once).

        Speed falls at ``decel`` [m/s^2] (default: the tracker's acceleration limit), the
        controllers' memory is cleared (so nothing winds up while standing), and the stuck
        timer is paused.
        """
        cfg = self.cfg
        v_prev = self.tracker.last_v
        step = (cfg.tracker.a_max if decel is None else decel) * cfg.dt
        v = 0.0 if stop_now else math.copysign(max(abs(v_prev) - step, 0.0), v_prev)
        self.tracker.hold(v)
        self._prev_ref = None
        self.stuck.reset(t)
        wl, wr = cfg.drive.wheel_speeds(v, 0.0)
        pos = np.asarray(pos_w, dtype=float)[:2]
        return RobotCommand(
            v,
            0.0,
            wl,
            wr,
            pos.copy(),
            self._delta.copy(),
            self.link.state.dx.copy(),
            tuple(self.links.links.values()),
            False,
            False,
            self.safety.last_clearance,
        )

    def _plan_speed(
        self,
        t: float,
        pos: FloatArray,
        yaw: float,
        speed: float,
        v: float,
        w: float,
        v_before: float,
        drone_route_w: FloatArray | None,
    ) -> tuple[float, float]:
        """The tracker's (v, omega), or the space-time plan's speed where the movers' way
        asks for another (docs/DESIGN.md, "Moving obstacles")."""
        planner = self.speed_planner
        movers = [(tr.radius, predicted(tr, t, planner.taus)) for tr in self._crossing]
        choice = planner.choose(
            self._route(pos, drone_route_w), pos, speed, v, movers, yaw, self._still
        )
        if choice is None:
            return v, w
        if choice.kind == "yield":
            self.yielder.yield_ticks += 1
        else:
            self.yielder.escape_ticks += 1
        v = self.tracker.limit(self.cfg.dt, choice.speed, v_before)
        return v, (0.0 if v < 0.0 else w)

    def _still_points(self, tracks: list[Track]) -> FloatArray:
        """The latest scan's returns (N, 2) less those of the moving tracks (within their
        radius and a 0.1 m band of their centre)."""
        pts = self._points
        moving = [tr for tr in tracks if tr.moving]
        if len(pts) == 0 or not moving:
            return pts
        keep = np.ones(len(pts), dtype=bool)
        for tr in moving:
            keep &= row_norms(pts - tr.center) > tr.radius + 0.1
        out: FloatArray = pts[keep]
        return out

    @staticmethod
    def _moving_points(tracks: list[Track]) -> tuple[FloatArray, FloatArray] | None:
        """The returns of the moving tracks (M, 2) and each one's velocity (M, 2), for the
        safety layer's time-aligned check (docs/DESIGN.md, "Moving obstacles")."""
        moving = [tr for tr in tracks if tr.moving and len(tr.points)]
        if not moving:
            return None
        pts = np.vstack([tr.points for tr in moving])
        vel = np.vstack([np.repeat(tr.velocity[None, :], len(tr.points), axis=0) for tr in moving])
        return pts, vel

    def set_goal(self, goal_w: FloatArray) -> None:
        self.goal = np.asarray(goal_w, dtype=float)[:2].copy()

"""The robot's temporary impedance links to short obstacles (SwarmVLM, eq. 3).

The drone flies over short obstacles, so the robot handles them alone. Its lidar
returns are grouped into obstacles (a centre and a radius ``r_o`` each); tracked
obstacles that are in the tall-obstacle map, or are walls, form no links. For the
others (docs/DESIGN.md, "Control laws")::

    r_imp    = r_o + half_width + margin                       influence radius [m]
    t_s      = 8 m / d                                         link settling time [s]
    forms    when surface-to-footprint distance <= r_imp + v_look * t_s
    k_impF   = f_coeff * clip(|v_robot| / v_nominal, 0, 1)     at formation, held
    delta_o  = k_impF * r_imp, perpendicular to the direction of travel, away from
               the obstacle (dead ahead: away from the nearer wall or tall obstacle,
               a tie goes left)                                 eq. 3 [m]
    released once the obstacle is behind the robot;  delta = sum_o delta_o

Where an obstacle is ahead, how far it sits to the side and which way is "the direction
of travel" are measured against the route the robot is on: the drone's ground track from
the robot onward, then the drone's planned route (the robot follows the drone, so that
is where it will travel). ``v_look`` is the robot's speed, capped at its cruise speed
``v_nominal`` (so at cruise it is the contract's ``v_nominal * t_s``: the distance
covered while the swerve develops), plus, for a tracked obstacle that moves toward the
robot, its closing speed. Using the actual speed rather than always ``v_nominal`` keeps
a robot that is still starting up from forming a link early, at a speed that would make
``k_impF`` (and so the swerve) nearly zero. A link only forms for an obstacle that is
ahead and whose lateral offset from the line of travel is under ``r_imp``: one farther
to the side never enters the influence radius. The deflection vector is frozen when the
link forms, so a link is a step in the spring's rest point that the impedance link
smooths.

Pure numpy: the scan arrives as arrays.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from shared.geometry import (
    Arena,
    FloatArray,
    Footprint,
    Obstacle2D,
    norm2,
    rect_distance,
    row_norms,
)
from shared.params import ImpedanceParams


@dataclass(frozen=True)
class ObstacleLinkConfig:
    # added to r_o + half-width to give r_imp [m]
    margin: float = 0.3
    # the robot's cruise speed v_nominal [m/s]
    v_nominal: float = 0.5
    # consecutive returns farther apart than this start a new obstacle [m]
    cluster_gap: float = 0.25
    # fewest returns that make an obstacle [-]
    min_points: int = 2
    # smallest radius an obstacle is given [m]
    min_radius: float = 0.05
    # lateral offset under which an obstacle counts as dead ahead [m]
    dead_ahead: float = 0.05
    # an obstacle this close to a mapped tall obstacle or a wall is that one [m]
    map_tolerance: float = 0.2
    # largest centre jump matched to the same tracked obstacle between scans [m]
    track_gate: float = 0.45
    # a track not seen for this long is dropped [s]
    forget_s: float = 1.5
    # time constant of the tracked velocity's low-pass filter [s]
    velocity_filter_s: float = 0.4
    # add an approaching obstacle's closing speed to the look-ahead
    use_closing_speed: bool = True
    # bound each swerve by the free room on its side and take the other side when that
    # passes clearly wider (False: the paper's k_impF * r_imp, always away)
    room_aware: bool = True
    # the clearance [m] a swerve must leave, beyond the footprint's half-width, to the
    # obstacle and to every wall and tall obstacle, before the paper's swerve is replaced
    room_margin: float = 0.2
    # widest swerve searched [m] and the step of that search [m]
    room_search_m: float = 1.5
    room_step_m: float = 0.05

    def __post_init__(self) -> None:
        if self.margin < 0 or self.v_nominal <= 0 or self.cluster_gap <= 0:
            raise ValueError("obstacle-link margin, v_nominal and cluster_gap must be positive")


@dataclass(frozen=True)
class Cluster:
    """One obstacle seen in a scan: centre [m, world] (2,), radius [m], points (N, 2)."""

    center: FloatArray
    radius: float
    points: FloatArray


def scan_points(
    origin_w: FloatArray, yaw: float, angles: FloatArray, ranges: FloatArray, max_range: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """World points (N, 2) of the valid returns, and a boolean mask over the beams."""
    valid = np.isfinite(ranges) & (ranges < max_range * 0.999) & (ranges > 0.0)
    a = angles + yaw
    r = np.where(valid, ranges, 0.0)
    pts = np.empty((len(r), 2))
    pts[:, 0] = origin_w[0] + r * np.cos(a)
    pts[:, 1] = origin_w[1] + r * np.sin(a)
    return pts, valid


# np.roll(np.arange(n), -1) and np.arange(n) by scan size: the same for every scan of a lidar
_BEAM_INDEX: dict[int, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}


def _beam_index(n: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(next beam of each beam, wrapping round; the beams in order) for a scan of ``n``."""
    index = _BEAM_INDEX.get(n)
    if index is None:
        beams = np.arange(n)
        nxt = np.roll(beams, -1)
        beams.setflags(write=False)
        nxt.setflags(write=False)
        index = _BEAM_INDEX[n] = (nxt, beams)
    return index


def cluster_scan(
    origin_w: FloatArray,
    yaw: float,
    angles: FloatArray,
    ranges: FloatArray,
    max_range: float,
    cfg: ObstacleLinkConfig,
    exclude: NDArray[np.bool_] | None = None,
    points: tuple[FloatArray, NDArray[np.bool_]] | None = None,
) -> list[Cluster]:
    """Group a 2-D scan (beam ``angles`` [rad, body], ``ranges`` [m]) into obstacles.

    ``exclude`` (N,) marks beams whose return is known to be something else (a wall, a
    mapped tall obstacle): a group holding any of them is dropped before its geometry
    is worked out, as ``is_mapped`` would drop it afterwards. ``points``: the scan's
    :func:`scan_points`, where the caller has them already.
    """
    origin = np.asarray(origin_w, dtype=float)
    pts, valid = scan_points(origin, yaw, angles, ranges, max_range) if points is None else points
    n = len(ranges)
    if not np.any(valid):
        return []
    # Walk round the scan starting at an invalid beam or a jump, so wrap-around joins.
    nxt, beam = _beam_index(n)
    close = valid & valid[nxt] & (row_norms(pts - pts[nxt]) <= cfg.cluster_gap)
    jumps = ~close  # beam i does not connect to beam i+1
    start = 0 if not np.any(jumps) else int(np.argmax(jumps)) + 1
    order = (start + beam) % n
    group_id = np.concatenate([[0], np.cumsum(jumps[order][:-1])])
    keep = valid[order]
    ids, beams = group_id[keep], order[keep]
    if not len(beams):
        return []
    # the groups as runs [first, end) of ``beams``; small or excluded ones never get further
    bounds = np.flatnonzero(np.diff(ids)) + 1
    firsts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [len(beams)]])
    wanted = ends - firsts >= cfg.min_points
    if exclude is not None:
        excluded = np.add.reduceat(exclude[beams].astype(np.int64), firsts) > 0
        wanted &= ~excluded
    out: list[Cluster] = []
    for i0, i1 in zip(firsts[wanted].tolist(), ends[wanted].tolist(), strict=True):
        p = pts[beams[i0:i1]]
        d = row_norms(p - origin)
        nearest = p[int(np.argmin(d))]
        u = nearest - origin
        u = u / max(norm2(u), 1e-9)
        half_span = 0.5 * norm2(p[0] - p[-1])
        r0 = max(half_span, cfg.min_radius)
        center = nearest + r0 * u
        radius = max(float(row_norms(p - center).max()), cfg.min_radius)
        out.append(Cluster(center, radius, p))
    return out


def mapped_beams(
    points_w: FloatArray,
    valid: NDArray[np.bool_],
    tall: list[Obstacle2D],
    arena: Arena,
    tolerance: float,
) -> NDArray[np.bool_]:
    """Per beam: does its return lie on a wall or a mapped tall obstacle? (N,)"""
    out = np.zeros(len(points_w), dtype=bool)
    if not np.any(valid):
        return out
    p = points_w[valid]
    near = arena.wall_distance(p) < tolerance
    for ob in tall:
        near |= ob.distance(p) < tolerance
    out[valid] = near
    return out


def is_mapped(cluster: Cluster, tall: list[Obstacle2D], arena: Arena, tolerance: float) -> bool:
    """True when a cluster is a wall or a tall obstacle of the map (no link for those):
    the per-cluster form of :func:`mapped_beams`."""
    pts = cluster.points
    return bool(np.any(mapped_beams(pts, np.ones(len(pts), dtype=bool), tall, arena, tolerance)))


@dataclass
class Track:
    """A short obstacle followed across scans."""

    track_id: int
    center: FloatArray
    radius: float
    velocity: FloatArray
    last_seen: float


class ObstacleTracker:
    """Nearest-neighbour association of clusters to tracks, with a velocity estimate."""

    def __init__(self, cfg: ObstacleLinkConfig) -> None:
        self.cfg = cfg
        self.tracks: dict[int, Track] = {}
        self._next_id = 0

    def update(self, t: float, clusters: list[Cluster]) -> list[Track]:
        cfg = self.cfg
        unmatched = dict(self.tracks)
        for c in clusters:
            best_id, best_d = -1, cfg.track_gate
            for tid, tr in unmatched.items():
                pred = tr.center + tr.velocity * (t - tr.last_seen)
                dd = norm2(c.center - pred)
                if dd < best_d:
                    best_id, best_d = tid, dd
            if best_id >= 0:
                tr = unmatched.pop(best_id)
                dt = max(t - tr.last_seen, 1e-6)
                raw_v = (c.center - tr.center) / dt
                alpha = dt / (cfg.velocity_filter_s + dt)
                tr.velocity = tr.velocity + alpha * (raw_v - tr.velocity)
                tr.center = c.center
                tr.radius = max(0.8 * tr.radius + 0.2 * c.radius, c.radius)
                tr.last_seen = t
            else:
                tid = self._next_id
                self._next_id += 1
                self.tracks[tid] = Track(tid, c.center.copy(), c.radius, np.zeros(2), t)
        for tid, tr in list(unmatched.items()):
            if t - tr.last_seen > cfg.forget_s:
                del self.tracks[tid]
        return list(self.tracks.values())


@dataclass
class Link:
    """An active obstacle link; its deflection is frozen at formation."""

    obstacle_id: int
    center: FloatArray
    radius: float
    r_imp: float
    deflection: FloatArray
    travel_dir: FloatArray
    formed_t: float
    k_impf: float = field(default=0.0)


def influence_radius(r_o: float, footprint: Footprint, margin: float) -> float:
    """r_imp = r_o + half-width + margin [m]."""
    return r_o + footprint.half_width + margin


def deflection_gain(f_coeff: float, speed: float, v_nominal: float) -> float:
    """k_impF = f_coeff * clip(|v| / v_nominal, 0, 1) [-]."""
    return f_coeff * min(max(abs(speed) / v_nominal, 0.0), 1.0)


class ObstacleLinks:
    """Forms, holds and releases the links; ``delta`` is the sum of their deflections."""

    def __init__(self, cfg: ObstacleLinkConfig, footprint: Footprint) -> None:
        self.cfg = cfg
        self.footprint = footprint
        self.links: dict[int, Link] = {}
        self._released: dict[int, FloatArray] = {}
        self.formed_count = 0

    def reset(self) -> None:
        self.links.clear()
        self._released.clear()

    @property
    def delta(self) -> FloatArray:
        total = np.zeros(2)
        for link in self.links.values():
            total = total + link.deflection
        return total

    def _footprint_distance(
        self, pos_w: FloatArray, yaw: float, center: FloatArray, radius: float
    ) -> float:
        half = np.array([self.footprint.half_length, self.footprint.half_width])
        return float(rect_distance(center[None, :], pos_w, yaw, half)[0]) - radius

    def update(
        self,
        t: float,
        pos_w: FloatArray,
        yaw: float,
        speed: float,
        path_w: FloatArray,
        tracks: list[Track],
        params: ImpedanceParams,
        room: Callable[[FloatArray], float] | None = None,
    ) -> FloatArray:
        """Form and release links for this scan; returns delta (2,) [m, world].

        ``path_w`` (K, 2) is the route the robot is travelling: the drone's ground
        track from the robot onward, then the drone's planned route. An obstacle's
        lateral offset and the direction of travel are taken where the obstacle meets
        that route. ``room(point)`` gives the free distance [m] at a point to the nearest
        wall or tall obstacle, used to pick a side for an obstacle dead ahead.
        """
        cfg = self.cfg
        pos = np.asarray(pos_w, dtype=float)
        path = np.asarray(path_w, dtype=float).reshape(-1, 2)
        by_id = {tr.track_id: tr for tr in tracks}
        # Release links whose obstacle is behind the robot.
        for oid, link in list(self.links.items()):
            tr = by_id.get(oid)
            if tr is not None:
                link.center = tr.center.copy()
            along = float(np.dot(link.center - pos, link.travel_dir))
            if along < -(self.footprint.half_length + link.radius):
                del self.links[oid]
                self._released[oid] = link.center.copy()
        if len(path) < 2:
            return self.delta
        s_robot: float | None = None  # the robot's place on the route, once a track needs it
        t_s = params.settling_time_s
        for tr in tracks:
            if tr.track_id in self.links:
                continue
            released_at = self._released.get(tr.track_id)
            if released_at is not None and norm2(tr.center - released_at) < 0.5:
                continue  # passed already; only an obstacle that has moved on links again
            if s_robot is None:
                s_robot = project_on_polyline(pos, path)[0]
            s_obs, foot, d_hat = project_on_polyline(tr.center, path)
            if s_obs <= s_robot or float(np.dot(tr.center - pos, d_hat)) <= 0.0:
                continue
            left = np.array([-d_hat[1], d_hat[0]])
            r_imp = influence_radius(tr.radius, self.footprint, cfg.margin)
            closing = max(0.0, -float(np.dot(tr.velocity, d_hat))) if cfg.use_closing_speed else 0.0
            lookahead = r_imp + (min(abs(speed), cfg.v_nominal) + closing) * t_s
            if self._footprint_distance(pos, yaw, tr.center, tr.radius) > lookahead:
                continue
            lateral = float(np.dot(tr.center - foot, left))
            t_pass = (s_obs - s_robot) / max(abs(speed) + closing, 0.1)
            lateral_pass = lateral + float(np.dot(tr.velocity, left)) * min(t_pass, t_s)
            if min(abs(lateral), abs(lateral_pass)) >= r_imp:
                continue
            if abs(lateral) > cfg.dead_ahead:
                side = -1.0 if lateral > 0.0 else 1.0
            else:
                side = 1.0
                if room is not None:
                    room_left = room(tr.center + left * r_imp)
                    room_right = room(tr.center - left * r_imp)
                    if room_right > room_left + 0.01:
                        side = -1.0
            k_impf = deflection_gain(params.f_coeff, speed, cfg.v_nominal)
            magnitude = k_impf * r_imp
            if cfg.room_aware and room is not None:
                stretch = route_stretch(path, s_robot, s_obs, self.cfg.room_step_m * 5)
                side, magnitude = self._roomy_swerve(
                    room, foot, left, side, magnitude, lateral_pass, tr.radius, stretch
                )
            deflection = side * magnitude * left
            self.links[tr.track_id] = Link(
                tr.track_id, tr.center.copy(), tr.radius, r_imp, deflection, d_hat.copy(), t, k_impf
            )
            self.formed_count += 1
        return self.delta


    def _roomy_swerve(
        self,
        room: Callable[[FloatArray], float],
        foot: FloatArray,
        left: FloatArray,
        side: float,
        magnitude: float,
        lateral_pass: float,
        r_o: float,
        stretch: FloatArray,
    ) -> tuple[float, float]:
        """(side, magnitude) of the swerve, the paper's unless it leaves too little room.

        For a signed offset ``o`` of the reference from the route (left positive) the robot
        passes the obstacle's predicted centre with clearance
        ``c_obs(o) = |o - lateral_pass| - r_o - half_width`` and the nearest wall or tall
        obstacle with ``c_map(o) = min_q room(q + o left) - half_width`` over the points
        ``q`` of ``stretch``, the route from the robot to the obstacle (the swerve holds
        over all of it). The paper's offset
        ``o* = side k_impF r_imp`` is kept when ``min(c_obs, c_map) >= comfort``; otherwise
        the offset nearest ``o*`` that reaches ``comfort``; when none does, the one with the
        largest ``min(c_obs, c_map)``.
        """
        cfg = self.cfg
        hw = self.footprint.half_width
        steps = int(round(cfg.room_search_m / cfg.room_step_m))
        offsets = np.concatenate(
            [[side * magnitude], np.arange(-steps, steps + 1) * cfg.room_step_m]
        )
        c_obs = np.abs(offsets - lateral_pass) - r_o - hw
        # every point of the stretch, at every offset: (stretch, offsets, 2)
        pts = stretch[:, None, :] + offsets[None, :, None] * left[None, None, :]
        free = _many(room)(pts.reshape(-1, 2)).reshape(len(stretch), len(offsets))
        c_map = free.min(axis=0) - hw
        worst = np.minimum(c_obs, c_map)
        if worst[0] >= cfg.room_margin:
            return side, magnitude
        ok = worst >= cfg.room_margin
        if np.any(ok):
            far = np.where(ok, np.abs(offsets - offsets[0]), np.inf)
            pick = int(np.argmin(far))
        else:
            pick = int(np.argmax(worst))
        o = float(offsets[pick])
        return (1.0 if o >= 0.0 else -1.0), abs(o)


def _many(room: Callable[[FloatArray], float]) -> Callable[[FloatArray], FloatArray]:
    """The vectorised form of a room function (its ``many``), or a loop over points."""
    many = getattr(room, "many", None)
    if many is not None:
        return many  # type: ignore[no-any-return]
    return lambda pts: np.array([room(p) for p in pts])


def route_stretch(path_w: FloatArray, s0: float, s1: float, step: float) -> FloatArray:
    """Points (N >= 2, 2) of a polyline between arc lengths ``s0`` and ``s1``, ``step`` apart."""
    seg = row_norms(np.diff(path_w, axis=0))
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(math.ceil(abs(s1 - s0) / step)) + 1)
    s = np.linspace(s0, s1, n)
    out: FloatArray = np.column_stack(
        [np.interp(s, cum, path_w[:, 0]), np.interp(s, cum, path_w[:, 1])]
    )
    return out


def project_on_polyline(
    point_w: FloatArray, path_w: FloatArray
) -> tuple[float, FloatArray, FloatArray]:
    """Nearest point of a polyline (K >= 2, 2): (arc length [m], foot (2,), unit tangent (2,))."""
    a = path_w[:-1]
    ab = path_w[1:] - a
    seg_len = row_norms(ab)
    ok = seg_len > 1e-9
    if not np.any(ok):
        return 0.0, path_w[0].copy(), np.array([1.0, 0.0])
    a, ab, seg_len = a[ok], ab[ok], seg_len[ok]
    t = np.clip(np.sum((point_w - a) * ab, axis=1) / (seg_len**2), 0.0, 1.0)
    feet = a + t[:, None] * ab
    i = int(np.argmin(row_norms(feet - point_w)))
    s0 = float(np.sum(seg_len[:i]))
    tangent: FloatArray = ab[i] / seg_len[i]
    foot: FloatArray = feet[i]
    return s0 + float(t[i] * seg_len[i]), foot, tangent


def room_function(tall: list[Obstacle2D], arena: Arena) -> Callable[[FloatArray], float]:
    """Free distance [m] at a point to the nearest wall or tall obstacle."""
    many = room_many(tall, arena)

    def room(point: FloatArray) -> float:
        return float(many(np.asarray(point, dtype=float)[None, :2])[0])

    room.many = many  # type: ignore[attr-defined]
    return room


def room_many(tall: list[Obstacle2D], arena: Arena) -> Callable[[FloatArray], FloatArray]:
    """Free distances [m] at points (N, 2) to the nearest wall or tall obstacle, (N,)."""

    def many(points: FloatArray) -> FloatArray:
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        best: FloatArray = arena.wall_distance(p)
        for ob in tall:
            best = np.minimum(best, ob.distance(p))
        return best

    return many

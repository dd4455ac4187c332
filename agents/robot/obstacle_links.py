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
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from agents.robot.obstacle_tracks import Cluster, Track
from agents.robot.room import Room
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
    # add an approaching obstacle's closing speed to the look-ahead
    use_closing_speed: bool = True
    # move the summed swerve where the room along the stretch allows (docs/DESIGN.md, the
    # room rule; False: the paper's sum of k_impF * r_imp swerves)
    room_aware: bool = True
    # the clearance [m] a swerve must leave, beyond the footprint's half-width, to the
    # obstacle and to every wall and tall obstacle, before the paper's swerve is replaced
    room_margin: float = 0.2
    # widest swerve searched [m] and the step of that search [m]
    room_search_m: float = 1.5
    room_step_m: float = 0.05
    # offsets this close to the best clearance count as equally good [m]
    room_tie_m: float = 0.05
    # a link is also released when its obstacle is this far beyond r_imp off the route [m]
    release_margin_m: float = 0.2

    def __post_init__(self) -> None:
        if self.margin < 0 or self.v_nominal <= 0 or self.cluster_gap <= 0:
            raise ValueError("obstacle-link margin, v_nominal and cluster_gap must be positive")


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
        # the summed swerve's lateral offset as the room rule last chose it [m]
        self._total: float | None = None

    def reset(self) -> None:
        self.links.clear()
        self._released.clear()
        self._total = None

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
        room: Room | None = None,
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
        # Release links whose obstacle is behind the robot or has left the way.
        for oid, link in list(self.links.items()):
            tr = by_id.get(oid)
            if tr is not None:
                link.center = tr.center.copy()
            along = float(np.dot(link.center - pos, link.travel_dir))
            aside = False
            if len(path) >= 2:  # it has left the way: off the route beyond its radius
                _, foot, d_hat = project_on_polyline(link.center, path)
                lateral = float(
                    d_hat[0] * (link.center[1] - foot[1]) - d_hat[1] * (link.center[0] - foot[0])
                )
                aside = abs(lateral) >= link.r_imp + cfg.release_margin_m
            if along < -(self.footprint.half_length + link.radius) or aside:
                del self.links[oid]
                self._released[oid] = link.center.copy()
        if len(path) < 2:
            return self.delta
        s_robot = project_on_polyline(pos, path)[0]
        for tr in tracks:
            held = self.links.get(tr.track_id)
            if held is not None:
                if tr.moving:  # re-decided against the new prediction; through the spring
                    again = self._swerve(tr, t, pos, speed, path, s_robot, params, room, held)
                    if again is not None:
                        self.links[tr.track_id] = again
                continue
            released_at = self._released.get(tr.track_id)
            if released_at is not None and norm2(tr.center - released_at) < 0.5:
                continue  # passed already; only an obstacle that has moved on links again
            s_obs, _, d_hat = project_on_polyline(tr.center, path)
            if s_obs <= s_robot or float(np.dot(tr.center - pos, d_hat)) <= 0.0:
                continue
            r_imp = influence_radius(tr.radius, self.footprint, cfg.margin)
            closing = max(0.0, -float(np.dot(tr.motion(), d_hat))) if cfg.use_closing_speed else 0.0
            lookahead = r_imp + (min(abs(speed), cfg.v_nominal) + closing) * params.settling_time_s
            if self._footprint_distance(pos, yaw, tr.center, tr.radius) > lookahead:
                continue
            formed = self._swerve(tr, t, pos, speed, path, s_robot, params, room, None)
            if formed is not None:
                self.links[tr.track_id] = formed
                self.formed_count += 1
        if not self.links:
            self._total = None
            return self.delta
        if cfg.room_aware and room is not None:
            return self._room_total(pos, path, s_robot, tracks, room)
        return self.delta

    def _swerve(
        self,
        tr: Track,
        t: float,
        pos: FloatArray,
        speed: float,
        path: FloatArray,
        s_robot: float,
        params: ImpedanceParams,
        room: Room | None,
        held: Link | None,
    ) -> Link | None:
        """The link to ``tr`` (None when it stays out of the influence radius); ``held``: the
        link already formed to it, whose gain and formation time are kept."""
        cfg = self.cfg
        s_obs, foot, d_hat = project_on_polyline(tr.center, path)
        left = np.array([-d_hat[1], d_hat[0]])
        r_imp = influence_radius(tr.radius, self.footprint, cfg.margin)
        v_obs = tr.motion()
        closing = max(0.0, -float(np.dot(v_obs, d_hat))) if cfg.use_closing_speed else 0.0
        lateral = float(np.dot(tr.center - foot, left))
        t_pass = max(s_obs - s_robot, 0.0) / max(abs(speed) + closing, 0.1)
        lateral_pass = lateral + float(np.dot(v_obs, left)) * min(t_pass, params.settling_time_s)
        if held is None and min(abs(lateral), abs(lateral_pass)) >= r_imp:
            return None
        if abs(lateral_pass) > cfg.dead_ahead:
            side = -1.0 if lateral_pass > 0.0 else 1.0
        else:
            side = 1.0
            if room is not None:
                room_left = room(tr.center + left * r_imp)
                room_right = room(tr.center - left * r_imp)
                if room_right > room_left + 0.01:
                    side = -1.0
        if held is not None:
            k_impf, formed = held.k_impf, held.formed_t
        else:
            k_impf, formed = deflection_gain(params.f_coeff, speed, cfg.v_nominal), t
        magnitude = k_impf * r_imp
        deflection = side * magnitude * left
        return Link(
            tr.track_id,
            tr.center.copy(),
            tr.radius,
            r_imp,
            deflection,
            d_hat.copy(),
            formed,
            k_impf,
        )

    def _room_total(
        self,
        pos: FloatArray,
        path: FloatArray,
        s_robot: float,
        tracks: list[Track],
        room: Room,
    ) -> FloatArray:
        """The summed swerve, moved where the room allows (docs/DESIGN.md, "Control laws").

        The links' swerves (eq. 3) sum to a lateral offset of the reference from the route,
        held over the stretch ``q`` of the route from the robot past the nearest linked
        obstacle (to its far side plus the footprint's half-length; farther ones are decided
        as the nearer are passed). For a constant offset ``o`` (left of the route where it
        meets the nearest linked obstacle) the clearance is
        ``c(o) = min_q free(q + o left) - half_width``,
        ``free`` the distance to the nearest wall, tall obstacle or lidar return of a tracked
        obstacle. The preferred offset (the one chosen last scan, else the links' sum) is
        kept when ``c >= room_margin``; otherwise the offset nearest it that reaches
        ``room_margin``; when none does, the offset nearest it among those within
        ``room_tie_m`` of the largest ``c``.
        """
        cfg = self.cfg
        paper = self.delta
        nearest, near_s = None, math.inf
        for lk in self.links.values():
            s_obs = project_on_polyline(lk.center, path)[0]
            if s_obs < near_s:
                nearest, near_s = lk, s_obs
        assert nearest is not None
        _, _, d_hat = project_on_polyline(nearest.center, path)
        left = np.array([-d_hat[1], d_hat[0]])
        s_far = max(near_s + nearest.radius + self.footprint.half_length, s_robot)
        preferred = self._total if self._total is not None else float(np.dot(paper, left))
        steps = int(round(cfg.room_search_m / cfg.room_step_m))
        offsets = np.concatenate([[preferred], np.arange(-steps, steps + 1) * cfg.room_step_m])
        stretch = route_stretch(path, s_robot, s_far, cfg.room_step_m * 5)
        flat = (stretch[:, None, :] + offsets[None, :, None] * left[None, None, :]).reshape(-1, 2)
        free = room.many(flat)
        seen = [o.points for o in tracks if len(o.points)]
        if seen:
            pts = np.vstack(seen)
            d2 = (
                np.sum(flat**2, axis=1)[:, None]
                - 2.0 * flat @ pts.T
                + np.sum(pts**2, axis=1)[None, :]
            )
            free = np.minimum(free, np.sqrt(np.maximum(d2.min(axis=1), 0.0)))
        c = free.reshape(len(stretch), len(offsets)).min(axis=0) - self.footprint.half_width
        # the offset nearest the preferred one among those that reach the margin, or else
        # among those within room_tie_m of the best
        best = float(c.max())
        good = c >= (cfg.room_margin if best >= cfg.room_margin else best - cfg.room_tie_m)
        pick = 0 if good[0] else int(np.argmin(np.where(good, np.abs(offsets - preferred), np.inf)))
        self._total = float(offsets[pick])
        out: FloatArray = self._total * left
        return out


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

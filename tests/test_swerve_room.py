"""The room rule on the summed swerve (docs/DESIGN.md, "Control laws", the room rule).

What these tests prove, on a straight route along +x through the robot:

* in open space, with the obstacle's returns more than the margin from the paper's swerve,
  the swerve is the paper's ``k_impF * r_imp`` (the rule changes nothing where there is room);
* a swerve that would leave under ``room_margin`` to the obstacle is widened to the nearest
  offset that leaves it;
* a swerve toward a wall or a tall obstacle is held short of it, or turned to the other side
  when that one has room, and the clearance kept is the margin where one side can give it;
* in a gap between two obstacles narrower than twice the margin, the reference goes to the
  offset that leaves the most clearance (the middle of the gap), not the paper's swerve;
* the choice holds from scan to scan while it keeps the margin (no flip-flop).
"""

from __future__ import annotations

import numpy as np
import pytest

from agents.robot.obstacle_links import ObstacleLinkConfig, ObstacleLinks
from agents.robot.obstacle_tracks import Track
from agents.robot.room import room_function
from shared.geometry import Arena, Footprint, Obstacle2D
from shared.params import TABLE_I

CFG = ObstacleLinkConfig()
FP = Footprint()
PARAMS = TABLE_I["I"]
ROUTE = np.array([[-5.0, 0.0], [10.0, 0.0]])
OPEN = Arena(-50.0, 50.0, -50.0, 50.0)


def box_track(tid: int, x: float, y: float, r: float = 0.2) -> Track:
    """A still obstacle whose returns are the circle of radius ``r`` round (x, y)."""
    a = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    pts = np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1)
    return Track(tid, np.array([x, y]), r, np.zeros(2), 0.0, points=pts)


def run(tracks: list[Track], arena: Arena = OPEN, tall: list[Obstacle2D] | None = None) -> float:
    links = ObstacleLinks(CFG, FP)
    room = room_function(tall or [], arena)
    delta = links.update(0.0, np.zeros(2), 0.0, 0.5, ROUTE, tracks, PARAMS, room)
    return float(delta[1])


def paper(r: float = 0.2) -> float:
    return PARAMS.f_coeff * (r + FP.half_width + CFG.margin)


def test_with_room_the_swerve_is_the_papers() -> None:
    # an obstacle 0.2 m right of the route: the paper swerves left by k r_imp, which passes
    # it with more than the margin
    y = run([box_track(1, 1.5, -0.2)])
    assert y == pytest.approx(paper())
    assert y + 0.2 - 0.2 - FP.half_width >= CFG.room_margin


def test_a_swerve_too_small_to_pass_with_the_margin_is_widened() -> None:
    # dead ahead: the paper's swerve (0.57 m) leaves 0.035 m to the obstacle; widened to the
    # first grid offset that leaves the margin
    y = run([box_track(1, 1.5, 0.0)])
    need = 0.2 + FP.half_width + CFG.room_margin
    assert y >= need - 1e-9
    assert y < need + CFG.room_step_m + 1e-9


def test_a_swerve_toward_a_wall_goes_to_the_side_with_room() -> None:
    # the obstacle 0.1 m right of the route, a wall 0.9 m to the left: the paper's left
    # swerve (0.57 m) would leave 0.9 - 0.57 - hw = 0.0 m to the wall; the right side has room
    wall = Arena(-50.0, 50.0, -50.0, 0.9)
    y = run([box_track(1, 1.5, -0.1)], arena=wall)
    assert y < 0.0
    assert abs(y - -0.1) - 0.2 - FP.half_width >= CFG.room_margin - 1e-9


def test_a_tall_obstacle_beside_the_way_counts_as_a_wall() -> None:
    tall = [Obstacle2D("t", "tall", "box", (1.5, 1.25), (0.5, 0.2), 2.0)]
    y = run([box_track(1, 1.5, -0.1)], tall=tall)
    # left of the route the tall box's face is at y = 1.05: a left swerve must leave the margin
    if y > 0:
        assert 1.05 - y - FP.half_width >= CFG.room_margin - 1e-9
    else:
        assert abs(y + 0.1) - 0.2 - FP.half_width >= CFG.room_margin - 1e-9


def test_in_a_tight_gap_the_reference_takes_the_middle() -> None:
    # two obstacles 1.5 m ahead, at y = +-0.75: a gap of 1.1 m between their faces, under the
    # robot's width plus twice the margin; the best clearance is in the middle
    y = run([box_track(1, 1.5, 0.75), box_track(2, 1.5, -0.75)])
    assert y == pytest.approx(0.0, abs=CFG.room_step_m + 1e-9)


def test_the_choice_holds_from_scan_to_scan() -> None:
    links = ObstacleLinks(CFG, FP)
    room = room_function([], OPEN)
    tracks = [box_track(1, 1.5, 0.0)]
    ys = [
        float(
            links.update(0.1 * i, np.array([0.05 * i, 0.0]), 0.0, 0.5, ROUTE, tracks, PARAMS, room)[
                1
            ]
        )
        for i in range(10)
    ]
    assert len(set(np.round(ys, 9))) == 1

"""Paper-style figures of one run, drawn from its ``RunLog`` (see ``sim.records.record``).

``plot_trajectory`` is the top-down view of the warehouse (world frame, metres): the
drone's path in black, the robot's in blue, the robot's obstacle links as thin red lines,
tall obstacles dark grey, short ones orange with a hatch, moving ones with their track.
``plot_velocity`` is the speed of each agent against the distance it has travelled.

Example::

    from sim.records.plot import plot_trajectory, plot_velocity
    from sim.records.record import read_run

    run = read_run("runs/case_III.mcap")
    plot_trajectory(run, "runs/case_III.png")
    plot_velocity(run, "runs/case_III_velocity.png")

Figures are plain ``matplotlib.figure.Figure`` objects on an Agg canvas, never
registered with pyplot, so nothing leaks between calls and no display is needed.
PNGs are written to ``<out>.tmp`` and moved into place with ``os.replace``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Patch, Polygon, Rectangle
from numpy.typing import NDArray

from shared.files import atomic_write
from shared.geometry import rot2
from sim.records.record import RunLog

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

# resolution of the saved PNGs [dots per inch]
DPI = 150
# spacing between drawn link samples [s]
LINK_SAMPLE_PERIOD_S = 0.25

DRONE_COLOR = "black"
ROBOT_COLOR = "blue"
LINK_COLOR = "red"
TALL_FACE, TALL_EDGE = "#4d4d4d", "#262626"
SHORT_FACE, SHORT_EDGE, SHORT_HATCH = "#f0a030", "#8b4513", "///"
MOVER_COLOR = "tab:purple"
WALL_COLOR = "0.25"


def _save(fig: Figure, out_png: str | Path) -> Path:
    """Write ``fig`` as PNG to ``out_png`` atomically and drop the figure's artists."""
    try:
        out = atomic_write(out_png, lambda fh: fig.savefig(fh, format="png", dpi=DPI))
    finally:
        fig.clear()
    logger.info("figure written: %s", out)
    return out


def _new_figure(
    figsize: tuple[float, float],
    layout: Literal["constrained", "compressed"] = "constrained",
) -> tuple[Figure, Axes]:
    fig = Figure(figsize=figsize, layout=layout)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _default_title(run: RunLog) -> str:
    name = str(run.scenario.get("name") or "run")
    if run.outcome is None:
        return f"{name}: no outcome"
    return f"{name}: {'success' if run.outcome.get('success') else 'failure'}"


def _mover_tracks(run: RunLog) -> dict[str, FloatArray]:
    """Mover name -> its centres (N, 2) [m] in time order."""
    points: dict[str, list[Sequence[float]]] = {}
    for _t, movers in run.movers:
        for mover in movers:
            center = mover.get("center")
            if center is not None and mover.get("name") is not None:
                points.setdefault(str(mover["name"]), []).append(center)
    return {name: np.asarray(pts, dtype=float).reshape(-1, 2) for name, pts in points.items()}


def _obstacle_patch(obstacle: dict[str, Any], center: FloatArray) -> Patch:
    tall = obstacle.get("kind", "tall") == "tall"
    style: dict[str, Any] = (
        {"facecolor": TALL_FACE, "edgecolor": TALL_EDGE}
        if tall
        else {"facecolor": SHORT_FACE, "edgecolor": SHORT_EDGE, "hatch": SHORT_HATCH}
    )
    size = np.asarray(obstacle.get("size", (0.1, 0.1)), dtype=float)
    if obstacle.get("shape") == "cylinder":
        return Circle(
            (float(center[0]), float(center[1])), float(size[0]), linewidth=1.0, zorder=2, **style
        )
    corners_b = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]]) * size
    corners_w = corners_b @ rot2(float(obstacle.get("yaw", 0.0))).T + center
    return Polygon(corners_w, closed=True, linewidth=1.0, zorder=2, **style)


def _draw_obstacles(ax: Axes, run: RunLog) -> None:
    tracks = _mover_tracks(run)
    labelled: set[str] = set()
    for obstacle in run.scenario.get("obstacles", []):
        name = str(obstacle.get("name", ""))
        track = tracks.pop(name, None) if obstacle.get("moving") else None
        center = np.asarray(obstacle.get("center", (0.0, 0.0)), dtype=float)
        if track is not None and len(track):
            center = track[0]
        patch = _obstacle_patch(obstacle, center)
        label = "tall obstacle" if obstacle.get("kind", "tall") == "tall" else "short obstacle"
        if label not in labelled:
            patch.set_label(label)
            labelled.add(label)
        ax.add_patch(patch)
        if track is not None:
            _draw_track(ax, track, labelled)
    for track in tracks.values():  # movers the scenario does not list
        _draw_track(ax, track, labelled)


def _draw_track(ax: Axes, track: FloatArray, labelled: set[str]) -> None:
    """A mover's track as a dashed line with an arrow at its end."""
    if len(track) < 2:
        return
    label = "moving obstacle track" if "track" not in labelled else None
    labelled.add("track")
    ax.plot(
        track[:, 0],
        track[:, 1],
        linestyle="--",
        color=MOVER_COLOR,
        linewidth=1.2,
        zorder=3,
        label=label,
    )
    end = track[-1]
    far = np.linalg.norm(track - end, axis=1) >= 0.1
    if not far.any():
        return
    tail = track[np.flatnonzero(far)[-1]]
    ax.annotate(
        "",
        xy=(float(end[0]), float(end[1])),
        xytext=(float(tail[0]), float(tail[1])),
        arrowprops={"arrowstyle": "-|>", "color": MOVER_COLOR, "linewidth": 1.2},
        zorder=3,
    )


def _link_segments(run: RunLog) -> list[FloatArray]:
    """Robot -> linked obstacle centre segments, one sample every LINK_SAMPLE_PERIOD_S."""
    valid = np.isfinite(run.robot_xy).all(axis=1)
    robot_t, robot_xy = run.robot_t[valid], run.robot_xy[valid]
    if len(robot_t) == 0:
        return []
    segments: list[FloatArray] = []
    last_drawn = -np.inf
    for t, links in run.links:
        if not links or t < last_drawn + LINK_SAMPLE_PERIOD_S - 1e-9:
            continue
        last_drawn = t
        robot = np.array(
            [np.interp(t, robot_t, robot_xy[:, 0]), np.interp(t, robot_t, robot_xy[:, 1])]
        )
        for link in links:
            center = link.get("center")
            if center is not None:
                segments.append(np.array([robot, np.asarray(center, dtype=float)]))
    return segments


def plot_trajectory(run: RunLog, out_png: str | Path, title: str | None = None) -> Path:
    """Top-down view of the run [m, world frame], saved as PNG; returns the path."""
    arena = run.scenario.get("arena")
    margin = 0.3  # space drawn outside the walls [m]
    figsize = (9.0, 5.8)
    if arena:
        x0, x1 = float(arena["x_min"]), float(arena["x_max"])
        y0, y1 = float(arena["y_min"]), float(arena["y_max"])
        # equal aspect: the axes is ~4.9 in high; leave ~2.9 in for tick labels and legend
        aspect = (x1 - x0 + 2 * margin) / (y1 - y0 + 2 * margin)
        figsize = (min(max(4.9 * aspect + 2.9, 6.0), 16.0), 5.8)
    # "compressed": constrained layout that also packs a fixed-aspect (equal) axes
    fig, ax = _new_figure(figsize, layout="compressed")
    if arena:
        ax.add_patch(
            Rectangle(
                (x0, y0),
                x1 - x0,
                y1 - y0,
                fill=False,
                edgecolor=WALL_COLOR,
                linewidth=2.5,
                zorder=1,
                label="arena walls",
            )
        )
        ax.set_xlim(x0 - margin, x1 + margin)
        ax.set_ylim(y0 - margin, y1 + margin)

    _draw_obstacles(ax, run)

    segments = _link_segments(run)
    if segments:
        ax.add_collection(
            LineCollection(
                segments, colors=LINK_COLOR, linewidths=0.8, zorder=4, label="impedance link"
            )
        )
    if len(run.drone_xyz):
        ax.plot(
            run.drone_xyz[:, 0],
            run.drone_xyz[:, 1],
            color=DRONE_COLOR,
            linewidth=1.6,
            zorder=5,
            label="drone",
        )
    if len(run.robot_xy):
        ax.plot(
            run.robot_xy[:, 0],
            run.robot_xy[:, 1],
            color=ROBOT_COLOR,
            linewidth=1.6,
            zorder=5,
            label="robot",
        )

    start = run.scenario.get("start")
    if start is None and len(run.robot_xy):
        start = run.robot_xy[0]
    if start is not None:
        ax.plot(
            float(start[0]),
            float(start[1]),
            marker="o",
            markersize=9,
            linestyle="none",
            color="limegreen",
            markeredgecolor="darkgreen",
            zorder=6,
            label="start",
        )
    goal = run.scenario.get("goal")
    if goal is not None:
        ax.plot(
            float(goal[0]),
            float(goal[1]),
            marker="*",
            markersize=16,
            linestyle="none",
            color="gold",
            markeredgecolor="black",
            zorder=6,
            label="goal",
        )

    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title if title is not None else _default_title(run))
    ax.grid(True, linewidth=0.3, alpha=0.5)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize=8, frameon=False)
    return _save(fig, out_png)


def path_distance(xy: FloatArray) -> FloatArray:
    """Cumulative distance [m] along a path of points (N, 2), starting at 0; NaN steps count 0."""
    if len(xy) == 0:
        return np.zeros(0)
    steps = np.nan_to_num(np.linalg.norm(np.diff(xy, axis=0), axis=1), nan=0.0)
    return np.concatenate([[0.0], np.cumsum(steps)])


def plot_velocity(run: RunLog, out_png: str | Path, title: str | None = None) -> Path:
    """Speed [m/s] of drone and robot against the horizontal distance each has travelled [m].

    The drone's speed is the norm of its full 3-D velocity, so a vertical take-off shows as
    speed at zero distance.
    """
    fig, ax = _new_figure((7.5, 3.6))
    if len(run.drone_t):
        ax.plot(
            path_distance(run.drone_xyz[:, :2]),
            run.drone_speed,
            color=DRONE_COLOR,
            linewidth=1.4,
            label="drone",
        )
    if len(run.robot_t):
        ax.plot(
            path_distance(run.robot_xy),
            run.robot_speed,
            color=ROBOT_COLOR,
            linewidth=1.4,
            label="robot",
        )
    ax.set_xlabel("path distance [m]")
    ax.set_ylabel("speed [m/s]")
    name = str(run.scenario.get("name") or "run")
    ax.set_title(title if title is not None else f"{name}: velocity along the trajectory")
    ax.set_xlim(left=0.0)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, linewidth=0.3, alpha=0.5)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    return _save(fig, out_png)

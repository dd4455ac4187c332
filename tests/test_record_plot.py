"""The run record (MCAP) round-trips, opens as Foxglove expects, and plots.

A synthetic run: the drone flies straight from (-2, 0) to (2, 0) at 0.5 m/s, the robot
follows 0.3 m behind and swerves around a short box at the origin with an obstacle link
active for 2 s, next to one tall cylinder and one moving cylinder.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.image import imread
from mcap.reader import make_reader
from mcap.writer import Writer

from sim.records.plot import plot_trajectory, plot_velocity
from sim.records.record import CHANNELS, RunLog, RunRecorder, read_run

DT = 0.05  # sample period [s]
DURATION = 8.0  # [s]
LINK_ON, LINK_OFF = 3.0, 5.0  # the obstacle link is active on [LINK_ON, LINK_OFF) [s]

SCENARIO: dict[str, Any] = {
    "name": "synthetic swerve",
    "seed": 7,
    "arena": {"x_min": -4.5, "x_max": 4.5, "y_min": -3.25, "y_max": 3.25},
    "start": [-2.3, 0.0, 0.0],
    "goal": [2.0, 0.0],
    "obstacles": [
        {
            "name": "pillar",
            "kind": "tall",
            "shape": "cylinder",
            "center": [0.0, 1.6],
            "size": [0.3, 0.3],
            "height": 2.5,
            "yaw": 0.0,
            "moving": False,
        },
        {
            "name": "crate",
            "kind": "short",
            "shape": "box",
            "center": [0.0, -0.1],
            "size": [0.2, 0.15],
            "height": 0.3,
            "yaw": 0.3,
            "moving": False,
        },
        {
            "name": "cart",
            "kind": "tall",
            "shape": "cylinder",
            "center": [1.2, -2.5],
            "size": [0.2, 0.2],
            "height": 1.5,
            "yaw": 0.0,
            "moving": True,
        },
    ],
}


def synthetic_messages() -> list[tuple[str, float, dict[str, Any]]]:
    """(topic, t [s], message) in the order a sim would write them."""
    out: list[tuple[str, float, dict[str, Any]]] = [("/scenario", 0.0, SCENARIO)]
    params = {
        "case_id": "III",
        "m": 1.2,
        "k": 3.5,
        "d": 3.0,
        "f_coeff": 0.45,
        "source": "default",
        "version": 0,
    }
    out.append(("/params", 0.0, params))
    n = round(DURATION / DT) + 1
    for i in range(n):
        t = i * DT
        drone = [-2.0 + 0.5 * t, 0.0, 1.0]
        x = -2.3 + 0.5 * t
        y = 0.45 * math.exp(-(x**2) / 0.3)
        vx = 0.5
        vy = 0.5 * 0.45 * math.exp(-(x**2) / 0.3) * (-2.0 * x / 0.3)
        speed = math.hypot(vx, vy)
        yaw = math.atan2(vy, vx)
        out.append(("/drone/pose", t, {"position": drone, "velocity": [0.5, 0.0, 0.0], "yaw": 0.0}))
        out.append(
            (
                "/drone/setpoint",
                t,
                {"position": [drone[0] + 0.1, 0.0, 1.0], "velocity": [0.5, 0.0, 0.0]},
            )
        )
        out.append(
            (
                "/robot/pose",
                t,
                {"position": [x, y], "yaw": yaw, "velocity": [vx, vy], "speed": speed},
            )
        )
        out.append(
            (
                "/robot/cmd",
                t,
                {
                    "v": speed,
                    "omega": 0.1 * math.sin(t),
                    "wheel_left": speed / 0.165 - 0.2,
                    "wheel_right": speed / 0.165 + 0.2,
                },
            )
        )
        active = LINK_ON - 1e-9 <= t < LINK_OFF - 1e-9
        deflection = [0.0, 0.3] if active else [0.0, 0.0]
        out.append(
            (
                "/robot/reference",
                t,
                {"x_ref": drone[:2], "delta": [0.3, -y], "deflection": deflection},
            )
        )
        links = (
            [
                {
                    "obstacle_id": 1,
                    "center": [0.0, -0.1],
                    "radius": 0.25,
                    "r_imp": 0.8,
                    "deflection": deflection,
                }
            ]
            if active
            else []
        )
        out.append(("/robot/links", t, {"links": links}))
        out.append(
            (
                "/obstacles/movers",
                t,
                {"movers": [{"name": "cart", "center": [1.2, -2.5 + 0.15 * t]}]},
            )
        )
        if i == n // 2:
            out.append(("/params", t, {**params, "k": 3.8, "source": "operator", "version": 1}))
    out.append(
        ("/outcome", DURATION, {"success": True, "time_s": DURATION, "min_clearance_m": 0.12})
    )
    return out


@pytest.fixture(scope="module")
def messages() -> list[tuple[str, float, dict[str, Any]]]:
    return synthetic_messages()


@pytest.fixture(scope="module")
def run_path(
    tmp_path_factory: pytest.TempPathFactory, messages: list[tuple[str, float, dict[str, Any]]]
) -> Path:
    path = tmp_path_factory.mktemp("run") / "synthetic.mcap"
    with RunRecorder(path) as rec:
        for topic, t, msg in messages:
            rec.write(topic, t, msg)
    return path


@pytest.fixture(scope="module")
def run(run_path: Path) -> RunLog:
    return read_run(run_path)


def _on(
    messages: list[tuple[str, float, dict[str, Any]]], topic: str
) -> list[tuple[float, dict[str, Any]]]:
    return [(t, m) for tp, t, m in messages if tp == topic]


def _close(actual: Any, desired: Any) -> None:
    """Equal to 1e-9, element by element."""
    np.testing.assert_allclose(
        np.asarray(actual, dtype=float), np.asarray(desired, dtype=float), atol=1e-9, rtol=0.0
    )


# --- a small JSON Schema check (the jsonschema package is not a dependency) ----------------

_JSON_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,),
    "array": (list,),
    "string": (str,),
    "boolean": (bool,),
    "integer": (int,),
    "number": (int, float),
    "null": (type(None),),
}


def schema_errors(value: Any, schema: dict[str, Any], where: str = "$") -> list[str]:
    """Violations of type, enum, required, properties, items, minItems and maxItems."""
    errors: list[str] = []
    types = schema.get("type")
    if types is not None:
        names = [types] if isinstance(types, str) else list(types)
        ok = any(
            isinstance(value, _JSON_TYPES[n])
            and not (n in ("integer", "number") and isinstance(value, bool))
            for n in names
        )
        if not ok:
            return [f"{where}: {value!r} is not of type {names}"]
    if "enum" in schema and value not in schema["enum"]:
        errors.append(f"{where}: {value!r} not in {schema['enum']}")
    if isinstance(value, dict):
        errors += [f"{where}: missing {k!r}" for k in schema.get("required", []) if k not in value]
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                errors += schema_errors(value[key], sub, f"{where}.{key}")
    if isinstance(value, list):
        if len(value) < schema.get("minItems", 0):
            errors.append(f"{where}: fewer than {schema['minItems']} items")
        if len(value) > schema.get("maxItems", math.inf):
            errors.append(f"{where}: more than {schema['maxItems']} items")
        if "items" in schema:
            for i, item in enumerate(value):
                errors += schema_errors(item, schema["items"], f"{where}[{i}]")
    return errors


# --- the record ----------------------------------------------------------------------------


def test_every_schema_is_an_object_with_properties_and_required() -> None:
    for topic, schema in CHANNELS.items():
        assert schema["type"] == "object", topic
        assert isinstance(schema["properties"], dict) and schema["properties"], topic
        assert set(schema["required"]) <= set(schema["properties"]), topic
        json.dumps(schema)  # serialisable as the MCAP schema data


def test_read_run_returns_the_written_samples(
    run: RunLog, messages: list[tuple[str, float, dict[str, Any]]]
) -> None:
    assert run.scenario == SCENARIO

    drone = _on(messages, "/drone/pose")
    assert run.drone_t.shape == (len(drone),)
    _close(run.drone_t, [t for t, _ in drone])
    _close(run.drone_xyz, [m["position"] for _, m in drone])
    _close(run.drone_vel, [m["velocity"] for _, m in drone])
    _close(run.drone_speed, 0.5)

    setpoint = _on(messages, "/drone/setpoint")
    _close(run.setpoint_xyz, [m["position"] for _, m in setpoint])

    robot = _on(messages, "/robot/pose")
    assert run.robot_xy.shape == (len(robot), 2)
    _close(run.robot_t, [t for t, _ in robot])
    _close(run.robot_xy, [m["position"] for _, m in robot])
    _close(run.robot_yaw, [m["yaw"] for _, m in robot])
    _close(run.robot_vel, [m["velocity"] for _, m in robot])
    _close(run.robot_speed, [m["speed"] for _, m in robot])

    cmd = _on(messages, "/robot/cmd")
    _close(run.cmd_v, [m["v"] for _, m in cmd])
    _close(run.cmd_omega, [m["omega"] for _, m in cmd])
    _close(run.cmd_wheels, [[m["wheel_left"], m["wheel_right"]] for _, m in cmd])

    ref = _on(messages, "/robot/reference")
    _close(run.ref_xy, [m["x_ref"] for _, m in ref])
    _close(run.ref_delta, [m["delta"] for _, m in ref])
    _close(run.ref_deflection, [m["deflection"] for _, m in ref])

    links = _on(messages, "/robot/links")
    assert len(run.links) == len(links)
    assert [ls for _, ls in run.links] == [m["links"] for _, m in links]
    _close([t for t, _ in run.links], [t for t, _ in links])
    active = [t for t, ls in run.links if ls]
    assert active[0] == pytest.approx(LINK_ON) and active[-1] < LINK_OFF

    movers = _on(messages, "/obstacles/movers")
    assert [ms for _, ms in run.movers] == [m["movers"] for _, m in movers]

    params = _on(messages, "/params")
    assert [p for _, p in run.params] == [m for _, m in params]
    assert [t for t, _ in run.params] == pytest.approx([t for t, _ in params], abs=1e-9)
    assert run.outcome == {"success": True, "time_s": DURATION, "min_clearance_m": 0.12}
    assert run.extra == {}


def test_file_opens_with_mcap_reader_as_foxglove_expects(
    run_path: Path, messages: list[tuple[str, float, dict[str, Any]]]
) -> None:
    with open(run_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert set(topics) == set(CHANNELS)
        for topic, channel in topics.items():
            assert channel.message_encoding == "json", topic
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema", topic
            assert json.loads(schema.data) == CHANNELS[topic]
        assert summary.statistics is not None
        counts = summary.statistics.channel_message_counts
        for topic, channel in topics.items():
            assert counts.get(channel.id, 0) == len(_on(messages, topic)), topic

        for _schema, channel, message in reader.iter_messages():
            assert message.log_time == message.publish_time
            decoded = json.loads(message.data)
            errors = schema_errors(decoded, CHANNELS[channel.topic])
            assert not errors, (channel.topic, errors)


def test_schema_check_is_not_vacuous() -> None:
    pose = CHANNELS["/drone/pose"]
    assert not schema_errors({"position": [0, 0, 1], "velocity": [0, 0, 0], "yaw": 0.0}, pose)
    assert schema_errors({"position": [0, 0], "velocity": [0, 0, 0], "yaw": 0.0}, pose)
    assert schema_errors({"position": [0, 0, 1], "velocity": [0, 0, 0]}, pose)
    assert schema_errors({"position": [0, 0, 1], "velocity": [0, 0, 0], "yaw": "x"}, pose)
    bad_kind = {**SCENARIO, "obstacles": [{**SCENARIO["obstacles"][0], "kind": "medium"}]}
    assert schema_errors(bad_kind, CHANNELS["/scenario"])


def test_invalid_writes_raise(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    with RunRecorder(path) as rec:
        with pytest.raises(ValueError, match="unknown topic"):
            rec.write("/drone/pos", 0.0, {"position": [0, 0, 0]})
        with pytest.raises(ValueError, match="required"):
            rec.write("/drone/pose", 0.0, {"position": [0, 0, 0], "yaw": 0.0})
        with pytest.raises(ValueError, match="sim time"):
            rec.write("/outcome", -1.0, {"success": False})
    assert read_run(path).drone_t.shape == (0,)
    with pytest.raises(RuntimeError, match="closed"):
        rec.write("/outcome", 1.0, {"success": False})


def test_no_tmp_left_after_close(run_path: Path) -> None:
    assert run_path.is_file() and run_path.stat().st_size > 0
    assert list(run_path.parent.glob("*.tmp")) == []


def test_numpy_values_and_non_finite_numbers(tmp_path: Path) -> None:
    path = tmp_path / "np.mcap"
    rec = RunRecorder(path)
    assert rec.tmp_path.is_file() and not path.exists()
    rec.write(
        "/drone/pose",
        np.float64(0.5),
        {
            "position": np.array([1.0, 2.0, 3.0]),
            "velocity": (np.float32(0.25), 0.0, math.nan),
            "yaw": np.float64(0.1),
        },
    )
    rec.close()
    rec.close()  # idempotent
    assert path.is_file() and not rec.tmp_path.exists()
    run = read_run(path)
    np.testing.assert_allclose(run.drone_t, [0.5])
    np.testing.assert_allclose(run.drone_xyz, [[1.0, 2.0, 3.0]])
    assert run.drone_vel[0, 0] == 0.25 and np.isnan(run.drone_vel[0, 2])


def test_exception_inside_with_keeps_a_readable_partial_run(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "crash.mcap"
    with caplog.at_level(logging.WARNING, logger="sim.records.record"):
        with pytest.raises(ZeroDivisionError), RunRecorder(path) as rec:
            rec.write("/scenario", 0.0, SCENARIO)
            rec.write(
                "/robot/pose",
                0.1,
                {"position": [1.0, 2.0], "yaw": 0.0, "velocity": [0.0, 0.0], "speed": 0.0},
            )
            _ = 1 / 0
    assert any("partial" in r.getMessage() for r in caplog.records)
    assert path.is_file() and not (tmp_path / "crash.mcap.tmp").exists()
    run = read_run(path)
    assert run.scenario["name"] == SCENARIO["name"]
    np.testing.assert_allclose(run.robot_xy, [[1.0, 2.0]])
    assert run.outcome is None


def test_read_run_tolerates_an_unknown_topic(tmp_path: Path) -> None:
    path = tmp_path / "extra.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        ids = {}
        for topic in ("/scenario", "/drone/pose", "/debug/apf_force"):
            schema = CHANNELS.get(topic, {"type": "object", "properties": {}, "required": []})
            sid = writer.register_schema(
                name=topic, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            ids[topic] = writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        for topic, t_ns, msg in [
            ("/scenario", 0, SCENARIO),
            ("/debug/apf_force", 100_000_000, {"force": [0.1, 0.2]}),
            (
                "/drone/pose",
                200_000_000,
                {"position": [0, 0, 1], "velocity": [0, 0, 0], "yaw": 0.0},
            ),
        ]:
            writer.add_message(
                channel_id=ids[topic],
                log_time=t_ns,
                publish_time=t_ns,
                data=json.dumps(msg).encode(),
            )
        writer.finish()  # type: ignore[no-untyped-call]
    run = read_run(path)
    assert run.extra == {"/debug/apf_force": [(0.1, {"force": [0.1, 0.2]})]}
    np.testing.assert_allclose(run.drone_xyz, [[0.0, 0.0, 1.0]])


# --- the figures ---------------------------------------------------------------------------


def _pixels(png: Path) -> np.ndarray:
    img = imread(png)
    rgb = img[..., :3]
    return np.round(rgb * 255.0) if rgb.dtype.kind == "f" else rgb.astype(float)


def _count(rgb: np.ndarray, color: str) -> int:
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    masks = {
        "black": (r < 40) & (g < 40) & (b < 40),
        "blue": (b > 200) & (r < 70) & (g < 70),
        "red": (r > 200) & (g < 70) & (b < 70),
    }
    return int(masks[color].sum())


def test_plot_trajectory_draws_paths_links_and_obstacles(run: RunLog, tmp_path: Path) -> None:
    png = plot_trajectory(run, tmp_path / "traj.png")
    assert png == tmp_path / "traj.png" and png.stat().st_size > 10_000
    assert list(tmp_path.glob("*.tmp")) == []
    rgb = _pixels(png)
    height, width = rgb.shape[:2]
    assert 600 <= height <= 1200 and 900 <= width <= 1800
    assert width > height  # the arena is wider than deep
    counts = {c: _count(rgb, c) for c in ("black", "blue", "red")}
    assert counts["blue"] > 300 and counts["red"] > 100, counts

    # Each colour comes from its own data: take the data away and the pixels go.
    no_links = _pixels(
        plot_trajectory(dataclasses.replace(run, links=[]), tmp_path / "no_links.png")
    )
    assert _count(no_links, "red") < counts["red"] // 10
    no_robot = dataclasses.replace(run, robot_xy=np.zeros((0, 2)), robot_t=np.zeros(0))
    no_robot_rgb = _pixels(plot_trajectory(no_robot, tmp_path / "no_robot.png"))
    assert _count(no_robot_rgb, "blue") < counts["blue"] // 10
    no_drone = _pixels(
        plot_trajectory(
            dataclasses.replace(run, drone_xyz=np.zeros((0, 3))), tmp_path / "no_drone.png"
        )
    )
    assert counts["black"] - _count(no_drone, "black") > 300


def test_plot_velocity_draws_both_agents(run: RunLog, tmp_path: Path) -> None:
    png = plot_velocity(run, tmp_path / "vel.png")
    assert png.is_file() and png.stat().st_size > 5_000
    assert list(tmp_path.glob("*.tmp")) == []
    rgb = _pixels(png)
    height, width = rgb.shape[:2]
    assert 400 <= height <= 800 and 800 <= width <= 1500
    assert _count(rgb, "blue") > 300 and _count(rgb, "black") > 300


def test_plots_of_an_empty_run_still_write_pngs(tmp_path: Path) -> None:
    empty = RunLog()
    assert plot_trajectory(empty, tmp_path / "empty.png").stat().st_size > 0
    assert plot_velocity(empty, tmp_path / "empty_vel.png").stat().st_size > 0

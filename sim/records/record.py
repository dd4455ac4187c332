"""The run record: one MCAP file per run, readable by Foxglove and by ``read_run``.

Every stream is one MCAP channel with a JSON Schema (schema encoding ``jsonschema``)
and JSON messages (message encoding ``json``). A message's ``log_time`` and
``publish_time`` are the sim time [ns] at which it was written. Positions are in the
world frame (ENU, metres), angles in radians, yaw counter-clockwise from +x.

Writing::

    with RunRecorder("runs/case_III.mcap") as rec:
        rec.write("/scenario", 0.0, scenario_dict)
        rec.write("/drone/pose", t, {"position": p, "velocity": v, "yaw": yaw})
        ...

The file is written to ``<path>.tmp`` and moved onto ``<path>`` with ``os.replace``
when the recorder closes, so a reader never sees a half-written file under the final
name. An exception inside the ``with`` still finalizes the file (the partial run stays
readable) and logs a warning.

Reading: ``read_run(path)`` returns a ``RunLog`` of numpy arrays per stream.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer
from numpy.typing import NDArray

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
_NS_PER_S = 1_000_000_000


# --- JSON Schema building blocks -----------------------------------------------------------


def _num(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _vec(n: int, description: str) -> dict[str, Any]:
    return {
        "type": "array",
        "items": {"type": "number"},
        "minItems": n,
        "maxItems": n,
        "description": description,
    }


def _obj(
    title: str, properties: dict[str, Any], required: list[str] | None = None, description: str = ""
) -> dict[str, Any]:
    """An object schema; every property is required unless ``required`` says otherwise."""
    schema: dict[str, Any] = {
        "title": title,
        "type": "object",
        "properties": properties,
        "required": list(properties) if required is None else required,
    }
    if description:
        schema["description"] = description
    return schema


_OBSTACLE = _obj(
    "swarmvlm.Obstacle",
    {
        "name": {"type": "string"},
        "kind": {
            "type": "string",
            "enum": ["tall", "short"],
            "description": "tall: the drone flies around it; short: only the robot must",
        },
        "shape": {"type": "string", "enum": ["box", "cylinder"]},
        "center": _vec(2, "footprint centre [m; world]"),
        "size": _vec(2, "box half extents [m] or [radius, radius] [m]"),
        "height": _num("height [m]"),
        "yaw": _num("footprint yaw [rad]"),
        "moving": {"type": "boolean"},
    },
)

_LINK = _obj(
    "swarmvlm.ObstacleLink",
    {
        "obstacle_id": {"type": "integer"},
        "center": _vec(2, "linked obstacle centre [m; world]"),
        "radius": _num("obstacle radius [m]"),
        "r_imp": _num("impedance radius at which the link engages [m]"),
        "deflection": _vec(2, "deflection this link adds to the reference [m; world]"),
    },
)

_MOVER = _obj(
    "swarmvlm.Mover",
    {
        "name": {"type": "string"},
        "center": _vec(2, "current centre [m; world]"),
    },
)

#: topic -> JSON Schema of its messages. Extra keys in a message are allowed.
CHANNELS: dict[str, dict[str, Any]] = {
    "/scenario": _obj(
        "swarmvlm.Scenario",
        {
            "name": {"type": "string"},
            "seed": {"type": ["integer", "null"]},
            "arena": _obj(
                "swarmvlm.Arena",
                {
                    "x_min": _num("[m]"),
                    "x_max": _num("[m]"),
                    "y_min": _num("[m]"),
                    "y_max": _num("[m]"),
                },
            ),
            "start": _vec(3, "robot start [x m, y m, yaw rad]"),
            "goal": _vec(2, "goal [m; world]"),
            "obstacles": {"type": "array", "items": _OBSTACLE},
        },
        description="the world of the run, written once at t = 0",
    ),
    "/drone/pose": _obj(
        "swarmvlm.DronePose",
        {
            "position": _vec(3, "[m; world]"),
            "velocity": _vec(3, "[m/s; world]"),
            "yaw": _num("[rad]"),
        },
    ),
    "/drone/setpoint": _obj(
        "swarmvlm.DroneSetpoint",
        {
            "position": _vec(3, "[m; world]"),
            "velocity": _vec(3, "[m/s; world]"),
        },
    ),
    "/robot/pose": _obj(
        "swarmvlm.RobotPose",
        {
            "position": _vec(2, "[m; world]"),
            "yaw": _num("[rad]"),
            "velocity": _vec(2, "[m/s; world]"),
            "speed": _num("[m/s]"),
        },
    ),
    "/robot/cmd": _obj(
        "swarmvlm.RobotCmd",
        {
            "v": _num("forward speed [m/s]"),
            "omega": _num("yaw rate [rad/s]"),
            "wheel_left": _num("left wheel rate [rad/s]"),
            "wheel_right": _num("right wheel rate [rad/s]"),
        },
    ),
    "/robot/reference": _obj(
        "swarmvlm.RobotReference",
        {
            "x_ref": _vec(2, "reference the robot tracks [m; world]"),
            "delta": _vec(2, "impedance link displacement [m; world]"),
            "deflection": _vec(2, "sum of obstacle-link deflections [m; world]"),
        },
    ),
    "/robot/links": _obj(
        "swarmvlm.RobotLinks",
        {
            "links": {"type": "array", "items": _LINK},
        },
        description="the obstacle links active at this instant (may be empty)",
    ),
    "/obstacles/movers": _obj(
        "swarmvlm.Movers",
        {
            "movers": {"type": "array", "items": _MOVER},
        },
    ),
    "/params": _obj(
        "swarmvlm.Params",
        {
            "case_id": {"type": "string"},
            "m": _num("virtual mass [kg]"),
            "k": _num("virtual stiffness [N/m]"),
            "d": _num("virtual damping [N*s/m]"),
            "f_coeff": _num("deflection coefficient [-]"),
            "source": {"type": "string"},
            "version": {"type": "integer"},
        },
        description="the impedance parameters, written at start and on every change",
    ),
    "/outcome": _obj(
        "swarmvlm.Outcome",
        {
            "success": {"type": "boolean"},
        },
        description="the run's summary, written once at the end",
    ),
}


# --- writing -------------------------------------------------------------------------------


def _to_jsonable(value: Any) -> Any:
    """Numpy arrays and scalars to lists and floats; non-finite floats to None (JSON null)."""
    if isinstance(value, Mapping):
        return {str(k): _to_jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [_to_jsonable(v) for v in value.tolist()]
    if isinstance(value, list | tuple):
        return [_to_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class RunRecorder:
    """Writes one run to an MCAP file, atomically (``<path>.tmp``, then ``os.replace``).

    All channels of ``CHANNELS`` are registered when the recorder opens, so Foxglove
    lists every stream even where a run wrote nothing to it.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream: IO[bytes] | None = open(self.tmp_path, "wb")
        self._writer = Writer(self._stream)
        self._writer.start(profile="", library="swarmvlm sim.records.record")
        self._channel_ids: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        for topic, schema in CHANNELS.items():
            schema_id = self._writer.register_schema(
                name=str(schema["title"]),
                encoding=SCHEMA_ENCODING,
                data=json.dumps(schema).encode("utf-8"),
            )
            self._channel_ids[topic] = self._writer.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id
            )
            self._sequence[topic] = 0
        self._nulled: set[str] = set()
        logger.info("recording run to %s", self.path)

    @property
    def closed(self) -> bool:
        return self._stream is None

    def write(self, topic: str, t_sim: float, message: Mapping[str, Any]) -> None:
        """Append one message at sim time ``t_sim`` [s] (>= 0) to ``topic``.

        Raises ``ValueError`` for a topic not in ``CHANNELS``, a message missing one of
        the schema's required top-level keys, or a negative or non-finite time.
        """
        if self._stream is None:
            raise RuntimeError(f"recorder for {self.path} is closed")
        channel_id = self._channel_ids.get(topic)
        if channel_id is None:
            raise ValueError(f"unknown topic {topic!r}: expected one of {', '.join(CHANNELS)}")
        if not (math.isfinite(t_sim) and t_sim >= 0.0):
            raise ValueError(f"sim time must be finite and >= 0, got {t_sim!r}")
        missing = [k for k in CHANNELS[topic]["required"] if k not in message]
        if missing:
            raise ValueError(f"message on {topic} lacks required keys {missing}")
        payload = _to_jsonable(message)
        data = json.dumps(payload, separators=(",", ":"), allow_nan=False).encode("utf-8")
        if b"null" in data and topic not in self._nulled and _has_new_null(message):
            self._nulled.add(topic)
            logger.warning(
                "non-finite values on %s written as null (first at t=%.3f s)", topic, t_sim
            )
        t_ns = round(t_sim * _NS_PER_S)
        self._writer.add_message(
            channel_id=channel_id,
            log_time=t_ns,
            data=data,
            publish_time=t_ns,
            sequence=self._sequence[topic],
        )
        self._sequence[topic] += 1

    def close(self) -> None:
        """Finish the MCAP file and move it onto ``path``. Calling it again does nothing."""
        if self._stream is None:
            return
        stream, self._stream = self._stream, None
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
            stream.flush()
            os.fsync(stream.fileno())
        finally:
            stream.close()
        os.replace(self.tmp_path, self.path)
        logger.info("run record written: %s", self.path)

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None:
            logger.warning(
                "run ended by %s: %s; keeping the partial record %s",
                exc_type.__name__,
                exc,
                self.path,
            )
        self.close()


def _has_new_null(value: Any) -> bool:
    """Whether a message holds a non-finite float (one ``_to_jsonable`` turns into null)."""
    if isinstance(value, Mapping):
        return any(_has_new_null(v) for v in value.values())
    if isinstance(value, np.ndarray):
        return bool(np.issubdtype(value.dtype, np.floating) and not np.isfinite(value).all())
    if isinstance(value, list | tuple):
        return any(_has_new_null(v) for v in value)
    if isinstance(value, float | np.floating):
        return not math.isfinite(float(value))
    return False


# --- reading -------------------------------------------------------------------------------


def _empty(width: int = 0) -> FloatArray:
    return np.zeros((0, width)) if width else np.zeros(0)


Sample = tuple[float, dict[str, Any]]


@dataclass
class RunLog:
    """One run, read back. Times [s] are sim times; every array has one row per sample.

    Missing values (JSON null, an absent key) read as NaN.
    """

    scenario: dict[str, Any] = field(default_factory=dict)
    # /drone/pose: time (N,) [s], position (N, 3) [m], velocity (N, 3) [m/s], yaw (N,) [rad],
    # speed |velocity| (N,) [m/s]
    drone_t: FloatArray = field(default_factory=_empty)
    drone_xyz: FloatArray = field(default_factory=lambda: _empty(3))
    drone_vel: FloatArray = field(default_factory=lambda: _empty(3))
    drone_yaw: FloatArray = field(default_factory=_empty)
    drone_speed: FloatArray = field(default_factory=_empty)
    # /drone/setpoint: time (N,) [s], position (N, 3) [m], velocity (N, 3) [m/s]
    setpoint_t: FloatArray = field(default_factory=_empty)
    setpoint_xyz: FloatArray = field(default_factory=lambda: _empty(3))
    setpoint_vel: FloatArray = field(default_factory=lambda: _empty(3))
    # /robot/pose: time (N,) [s], position (N, 2) [m], yaw (N,) [rad], velocity (N, 2) [m/s],
    # speed (N,) [m/s]
    robot_t: FloatArray = field(default_factory=_empty)
    robot_xy: FloatArray = field(default_factory=lambda: _empty(2))
    robot_yaw: FloatArray = field(default_factory=_empty)
    robot_vel: FloatArray = field(default_factory=lambda: _empty(2))
    robot_speed: FloatArray = field(default_factory=_empty)
    # /robot/cmd: time (N,) [s], v (N,) [m/s], omega (N,) [rad/s],
    # wheel rates (N, 2) [rad/s] as (left, right)
    cmd_t: FloatArray = field(default_factory=_empty)
    cmd_v: FloatArray = field(default_factory=_empty)
    cmd_omega: FloatArray = field(default_factory=_empty)
    cmd_wheels: FloatArray = field(default_factory=lambda: _empty(2))
    # /robot/reference: time (N,) [s], x_ref, delta, deflection, each (N, 2) [m]
    ref_t: FloatArray = field(default_factory=_empty)
    ref_xy: FloatArray = field(default_factory=lambda: _empty(2))
    ref_delta: FloatArray = field(default_factory=lambda: _empty(2))
    ref_deflection: FloatArray = field(default_factory=lambda: _empty(2))
    # /robot/links: (t, links) per sample, links as written (possibly empty)
    links: list[tuple[float, list[dict[str, Any]]]] = field(default_factory=list)
    # /obstacles/movers: (t, movers) per sample
    movers: list[tuple[float, list[dict[str, Any]]]] = field(default_factory=list)
    # /params: (t, params dict) for every change, in time order
    params: list[Sample] = field(default_factory=list)
    # /outcome: the last one written, or None for a run that never wrote one
    outcome: dict[str, Any] | None = None
    # topics this reader does not know: topic -> (t, message) samples
    extra: dict[str, list[Sample]] = field(default_factory=dict)


def _times(samples: list[Sample]) -> FloatArray:
    return np.array([t for t, _ in samples], dtype=float)


def _column(samples: list[Sample], key: str, width: int = 0) -> FloatArray:
    """Stack ``msg[key]`` over samples: (N,) for scalars, (N, width) for vectors."""
    shape = (len(samples), width) if width else (len(samples),)
    out = np.full(shape, np.nan)
    for i, (_, msg) in enumerate(samples):
        value = msg.get(key)
        if value is None:
            continue
        if width:
            row = np.array([np.nan if v is None else v for v in value][:width], dtype=float)
            out[i, : row.shape[0]] = row
        else:
            out[i] = float(value)
    return out


def read_run(path: str | Path) -> RunLog:
    """Read a run record written by ``RunRecorder``; unknown topics go to ``RunLog.extra``."""
    by_topic: dict[str, list[Sample]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.message_encoding != MESSAGE_ENCODING:
                logger.warning(
                    "skipping %s: message encoding %r is not json",
                    channel.topic,
                    channel.message_encoding,
                )
                continue
            t = message.log_time / _NS_PER_S
            by_topic.setdefault(channel.topic, []).append((t, json.loads(message.data)))

    def take(topic: str) -> list[Sample]:
        return by_topic.pop(topic, [])

    scenario = take("/scenario")
    if not scenario:
        logger.warning("%s has no /scenario message", path)
    drone, setpoint, robot = take("/drone/pose"), take("/drone/setpoint"), take("/robot/pose")
    cmd, ref = take("/robot/cmd"), take("/robot/reference")
    links, movers = take("/robot/links"), take("/obstacles/movers")
    params, outcome = take("/params"), take("/outcome")

    drone_vel = _column(drone, "velocity", 3)
    return RunLog(
        scenario=scenario[0][1] if scenario else {},
        drone_t=_times(drone),
        drone_xyz=_column(drone, "position", 3),
        drone_vel=drone_vel,
        drone_yaw=_column(drone, "yaw"),
        drone_speed=np.linalg.norm(drone_vel, axis=1),
        setpoint_t=_times(setpoint),
        setpoint_xyz=_column(setpoint, "position", 3),
        setpoint_vel=_column(setpoint, "velocity", 3),
        robot_t=_times(robot),
        robot_xy=_column(robot, "position", 2),
        robot_yaw=_column(robot, "yaw"),
        robot_vel=_column(robot, "velocity", 2),
        robot_speed=_column(robot, "speed"),
        cmd_t=_times(cmd),
        cmd_v=_column(cmd, "v"),
        cmd_omega=_column(cmd, "omega"),
        cmd_wheels=np.column_stack([_column(cmd, "wheel_left"), _column(cmd, "wheel_right")]),
        ref_t=_times(ref),
        ref_xy=_column(ref, "x_ref", 2),
        ref_delta=_column(ref, "delta", 2),
        ref_deflection=_column(ref, "deflection", 2),
        links=[(t, list(msg.get("links") or [])) for t, msg in links],
        movers=[(t, list(msg.get("movers") or [])) for t, msg in movers],
        params=params,
        outcome=outcome[-1][1] if outcome else None,
        extra=by_topic,
    )

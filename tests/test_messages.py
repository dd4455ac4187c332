"""The wire messages and the key layout: round trips, rejection of bad payloads, no Zenoh."""

from __future__ import annotations

import itertools
import json
import logging
from typing import Any

import pytest
from helpers import example_summary
from pydantic import BaseModel, ValidationError

from shared import codec
from shared import messages as msgs
from shared.keys import Keys
from shared.messages import Decoder, drop_counts, encode

_unique = itertools.count()


def _key(name: str) -> str:
    """A key no other test uses, so drop counts and warning rate limits start fresh."""
    return f"test/{name}/{next(_unique)}"


LINK = msgs.LinkInfo(
    obstacle_id=3, center=(1.0, -0.5), radius=0.2, r_imp=0.85, deflection=(0.0, 0.4)
)
ARENA = msgs.ArenaInfo(x_min=-5.0, x_max=5.0, y_min=-4.0, y_max=4.0)
TALL = msgs.ObstacleInfo(
    name="shelf_1", kind="tall", shape="box", center=(1.0, 2.0), size=(0.5, 2.0), height=2.5
)
SHORT = msgs.ObstacleInfo(
    name="box_a", kind="short", shape="cylinder", center=(2.0, 0.3), size=(0.4, 0.4), height=0.4
)
POSE = msgs.Pose(t=1.25, tick=60, position=(0.1, 0.2, 1.0), velocity=(0.5, 0.0, 0.0), yaw=0.3)
SCAN = msgs.LidarScan(
    t=1.25,
    tick=60,
    origin=(0.1, 0.2),
    yaw=0.3,
    angles=[-0.1, 0.0, 0.1],
    ranges=[1.0, 2.5, 8.0],
    max_range=8.0,
)
CLOCK = msgs.Clock(tick=60, t=1.25, dt=1 / 48, scan=True, frame=False, timing="lockstep")
PLAN_FIELDS: dict[str, Any] = {
    "t": 2.0,
    "tick": 96,
    "target": (4.0, 0.0, 1.0),
    "velocity": (0.3, 0.1, 0.0),
    "robot_position": (0.5, 0.0),
    "path": [],
    "at_goal": False,
    "leashed": False,
}

EXAMPLES: list[BaseModel] = [
    POSE,
    msgs.Pose(t=1.25, tick=None, position=(0, 0, 0), velocity=(0, 0, 0), yaw=-3.1, yaw_rate=0.2),
    msgs.DroneSetpoint(t=2.0, tick=96, position=(1.0, 1.0, 1.0), velocity=(0.3, 0, 0), yaw=0.0),
    msgs.DronePlan(
        t=2.0,
        tick=96,
        target=(4.0, 0.0, 1.0),
        velocity=(0.3, 0.1, 0.0),
        robot_position=(0.5, 0.0),
        path=[(1.0, 0.0), (2.0, 0.5)],
        at_goal=False,
        leashed=True,
        reason="leash",
    ),
    msgs.DronePlan(
        t=0.0,
        tick=None,
        target=(0, 0, 1),
        velocity=(0, 0, 0),
        robot_position=None,
        path=[],
        at_goal=True,
        leashed=False,
        holding=True,
    ),
    LINK,
    msgs.RobotCommand(
        t=3.0,
        tick=144,
        v=0.5,
        omega=-0.2,
        wheel_left=2.9,
        wheel_right=3.4,
        x_ref=(1.0, 0.1),
        delta=(0.0, 0.4),
        dx=(-0.2, 0.4),
        links=[LINK],
        intervened=True,
        clearance=0.31,
        mode="brake",
    ),
    msgs.RobotCommand(
        t=3.0,
        tick=None,
        v=0.0,
        omega=0.0,
        wheel_left=0.0,
        wheel_right=0.0,
        x_ref=(0, 0),
        delta=(0, 0),
        dx=(0, 0),
    ),
    msgs.LidarScan(
        t=0.5,
        tick=24,
        origin=(0.0, 0.0),
        yaw=0.1,
        angles=[-0.1, 0.0, 0.1],
        ranges=[1.0, 2.5, 8.0],
        max_range=8.0,
    ),
    TALL,
    SHORT,
    ARENA,
    msgs.TallMap(t=0.0, arena=ARENA, obstacles=[TALL], goal=(4.0, 0.0)),
    msgs.TallMap(t=0.0, arena=ARENA, obstacles=[], goal=None),
    msgs.ScenarioInfo(
        t=0.0,
        scenario={"name": "case4", "seed": None, "obstacles": [{"kind": "tall", "xy": [1, 2]}]},
        timing="lockstep",
        control_hz=48,
        physics_hz=240,
    ),
    msgs.Clock(tick=12, t=0.25, dt=1 / 48, scan=True, frame=False, timing="lockstep"),
    msgs.Clock(tick=0, t=0.0, dt=0.02, scan=False, frame=True, timing="realtime", running=False),
    msgs.Ack(tick=12, agent="camera"),
    msgs.CameraFrame(
        t=1.0, tick=48, encoding="png", width=640, height=480, data=b"\x89PNG\r\n\x1a\n\x00\xff"
    ),
    msgs.ActiveParamsMsg(
        t=0.0, case_id="III", m=1.0, k=2.0, d=3.0, f_coeff=0.5, source="default", version=0
    ),
    msgs.ParamsRequest(action="set", case_id="II", t=4.0),
    msgs.ParamsRequest(action="clear"),
    msgs.PerceptionParams(
        t=5.0, case_id="IV", confident=True, distance=0.12, m=1.0, k=2.0, d=3.0, f_coeff=0.8
    ),
    msgs.MissionCommand(action="goto", goal=(4.0, 0.0)),
    msgs.MissionCommand(action="estop", t=9.0),
    msgs.ObstaclePoses(t=3.0, tick=144, positions={"box_b": (1.1, -0.2)}),
    msgs.RunOutcome(t=30.0, summary=example_summary(timing="lockstep", perception=None)),
    # a plan that introduces preview 3, and one that refers to it
    msgs.DronePlan(**PLAN_FIELDS, preview_id=3, preview=[(4.0, 0.0), (4.5, 0.1), (5.0, 0.2)]),
    msgs.DronePlan(**PLAN_FIELDS, preview_id=3, preview_start=2),
    msgs.WorldTick(clock=CLOCK, drone_pose=POSE, robot_pose=POSE, scan=SCAN),
    msgs.WorldTick(
        clock=CLOCK.model_copy(update={"scan": False}),
        drone_pose=POSE,
        robot_pose=POSE,
        obstacles=msgs.ObstaclePoses(t=1.25, tick=60, positions={"box_b": (1.1, -0.2)}),
    ),
]


def test_every_wire_model_has_an_example() -> None:
    wire = {
        obj
        for obj in vars(msgs).values()
        if isinstance(obj, type) and issubclass(obj, msgs.Message) and obj is not msgs.Message
    }
    assert wire == {type(m) for m in EXAMPLES}


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg: BaseModel) -> None:
    key = _key("round_trip")
    payload = encode(msg)
    assert isinstance(payload, bytes)
    assert b"\n" not in payload and b": " not in payload  # compact JSON
    assert json.loads(payload)["schema_version"] == 1
    back = Decoder(type(msg), key)(payload)
    assert back == msg
    assert type(back) is type(msg)
    assert key not in drop_counts()


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_models_are_frozen_and_strict(msg: BaseModel) -> None:
    field = next(iter(type(msg).model_fields))
    with pytest.raises(ValidationError):
        setattr(msg, field, None)
    with pytest.raises(ValidationError):
        type(msg).model_validate({**msg.model_dump(), "surprise": 1})


def test_camera_frame_bytes_travel_as_base64() -> None:
    data = bytes(range(256)) * 4
    frame = msgs.CameraFrame(t=0.0, tick=None, encoding="jpeg", width=2, height=2, data=data)
    payload = encode(frame)
    assert isinstance(json.loads(payload)["data"], str)
    back = Decoder(msgs.CameraFrame, _key("camera"))(payload)
    assert back is not None and back.data == data


BAD_POSE_PAYLOADS: dict[str, bytes] = {
    "garbage": b"\xff\x00garbage",
    "empty": b"",
    "not_an_object": b"[1, 2, 3]",
    "wrong_model": encode(msgs.Ack(tick=1, agent="camera")),
    "schema_version_2": json.dumps({**json.loads(encode(POSE)), "schema_version": 2}).encode(),
    "nan": encode(POSE).replace(b'"yaw":0.3', b'"yaw":NaN'),
    "short_vector": encode(POSE).replace(b"[0.1,0.2,1.0]", b"[0.1,0.2]"),
}


@pytest.mark.parametrize("payload", BAD_POSE_PAYLOADS.values(), ids=BAD_POSE_PAYLOADS.keys())
def test_decoder_drops_and_counts_bad_payloads(payload: bytes) -> None:
    key = _key("bad")
    decode = Decoder(msgs.Pose, key)
    assert decode(payload) is None
    assert decode(payload) is None
    assert drop_counts()[key] == 2
    assert codec.DROPS[key] == 2


def test_decoder_never_raises_even_on_a_non_bytes_payload() -> None:
    key = _key("not_bytes")
    decode = Decoder(msgs.Pose, key)
    assert decode(12345) is None  # type: ignore[arg-type]
    assert drop_counts()[key] == 1


def test_drop_counts_is_a_copy() -> None:
    key = _key("copy")
    Decoder(msgs.Pose, key)(b"x")
    counts = drop_counts()
    counts[key] = 99
    assert drop_counts()[key] == 1


def test_drop_warnings_are_rate_limited_and_short(caplog: pytest.LogCaptureFixture) -> None:
    key, other = _key("rate"), _key("rate_other")
    secret = b'{"t": "' + b"S" * 500 + b'"}'
    with caplog.at_level(logging.WARNING, logger="shared.codec"):
        Decoder(msgs.Pose, key)(secret)
        Decoder(msgs.Pose, key)(b"\xff\x00garbage")
        Decoder(msgs.Pose, other)(b"\xff\x00garbage")
    records = [r for r in caplog.records if r.name == "shared.codec"]
    assert [key in r.getMessage() for r in records] == [True, False]
    assert [other in r.getMessage() for r in records] == [False, True]
    assert "S" * 20 not in caplog.text  # the payload never reaches the log
    assert drop_counts()[key] == 2
    reason = records[0].getMessage().rsplit(": ", 1)[-1]
    assert len(reason) <= codec.REASON_CHARS


def test_drop_warning_comes_back_after_the_period(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    key = _key("period")
    now = [1000.0]
    monkeypatch.setattr(codec, "_monotonic", lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="shared.codec"):
        for _ in range(3):
            Decoder(msgs.Pose, key)(b"x")
        now[0] += codec.WARN_PERIOD_S + 0.1
        Decoder(msgs.Pose, key)(b"x")
    lines = [r.getMessage() for r in caplog.records if key in r.getMessage()]
    assert len(lines) == 2
    assert "2 since the last warning" in lines[1]


@pytest.mark.parametrize(
    ("model", "fields"),
    [
        (msgs.MissionCommand, {"action": "goto"}),
        (msgs.MissionCommand, {"action": "fly"}),
        (msgs.ParamsRequest, {"action": "set"}),
        (msgs.Pose, {"t": 0, "tick": 0, "position": (0, 0), "velocity": (0, 0, 0), "yaw": 0}),
        (
            msgs.Pose,
            {"t": float("inf"), "tick": 0, "position": (0, 0, 0), "velocity": (0, 0, 0), "yaw": 0},
        ),
        (
            msgs.LidarScan,
            {
                "t": 0,
                "tick": 0,
                "origin": (0, 0),
                "yaw": 0,
                "angles": [0.0],
                "ranges": [],
                "max_range": 8,
            },
        ),
        (msgs.TallMap, {"t": 0, "arena": ARENA, "obstacles": [SHORT], "goal": None}),
        (
            msgs.ScenarioInfo,
            {"t": 0, "scenario": {}, "timing": "lockstep", "control_hz": 50, "physics_hz": 240},
        ),
        (msgs.ArenaInfo, {"x_min": 1, "x_max": 0, "y_min": 0, "y_max": 1}),
        (msgs.Clock, {"tick": 0, "t": 0, "dt": 0, "scan": 0, "frame": 0, "timing": "lockstep"}),
        (msgs.Pose, {**POSE.model_dump(), "schema_version": 2}),
        # a path both written out and by reference; a preview without its id; a start past it
        (msgs.DronePlan, {**PLAN_FIELDS, "path": [(1, 0)], "preview_id": 0}),
        (msgs.DronePlan, {**PLAN_FIELDS, "preview": [(1, 0)]}),
        (msgs.DronePlan, {**PLAN_FIELDS, "preview_id": 0, "preview": [(1, 0)], "preview_start": 2}),
        # a world tick whose parts are of another tick, or whose scan contradicts its clock
        (
            msgs.WorldTick,
            {
                "clock": CLOCK,
                "drone_pose": POSE.model_copy(update={"tick": 59}),
                "robot_pose": POSE,
                "scan": SCAN,
            },
        ),
        (msgs.WorldTick, {"clock": CLOCK, "drone_pose": POSE, "robot_pose": POSE}),
    ],
    ids=lambda v: v.__name__ if isinstance(v, type) else "",
)
def test_invalid_messages_are_rejected(model: type[BaseModel], fields: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        model(**fields)


def test_goto_goal_is_required_but_other_actions_need_none() -> None:
    assert msgs.MissionCommand(action="goto", goal=(1, 2)).goal == (1.0, 2.0)
    assert msgs.MissionCommand(action="start").goal is None


# --- keys ----------------------------------------------------------------------------------


def _key_strings(keys: Keys) -> dict[str, str]:
    names = [
        name
        for name, value in vars(Keys).items()
        if isinstance(value, property) and not name.startswith("_")
    ]
    out = {name: getattr(keys, name) for name in names}
    out["alive(drone)"] = keys.alive("drone")
    return out


def test_key_layout() -> None:
    keys = Keys("fleetA")
    assert keys.drone_pose == "swarmvlm/fleetA/drone/1/pose"
    assert keys.drone_setpoint == "swarmvlm/fleetA/drone/1/setpoint"
    assert keys.drone_plan == "swarmvlm/fleetA/drone/1/plan"
    assert keys.robot_pose == "swarmvlm/fleetA/robot/1/pose"
    assert keys.robot_cmd == "swarmvlm/fleetA/robot/1/cmd"
    assert keys.robot_scan == "swarmvlm/fleetA/robot/1/scan"
    assert keys.clock == "swarmvlm/fleetA/world/clock"
    assert keys.tall_map == "swarmvlm/fleetA/world/tall_map"
    assert keys.scenario == "swarmvlm/fleetA/world/scenario"
    assert keys.outcome == "swarmvlm/fleetA/world/outcome"
    assert keys.camera_frame == "swarmvlm/fleetA/camera/frame"
    assert keys.camera_ack == "swarmvlm/fleetA/camera/ack"
    assert keys.params_active == "swarmvlm/fleetA/params/active"
    assert keys.params_operator == "swarmvlm/fleetA/params/operator"
    assert keys.params_perception == "swarmvlm/fleetA/params/perception"
    assert keys.mission == "swarmvlm/fleetA/mission"
    assert keys.alive_prefix == "swarmvlm/fleetA/alive"
    assert keys.alive("camera") == "swarmvlm/fleetA/alive/camera/1"
    assert keys.alive("robot", "r2") == "swarmvlm/fleetA/alive/robot/r2"
    assert keys.alive_all == "swarmvlm/fleetA/alive/**"
    assert keys.all == "swarmvlm/fleetA/**"
    assert Keys().drone_pose == "swarmvlm/default/drone/1/pose"
    assert Keys(drone_id="7", robot_id="husky").robot_cmd == "swarmvlm/default/robot/husky/cmd"


def test_every_key_is_distinct_and_under_its_fleet() -> None:
    keys = _key_strings(Keys("a"))
    assert len(set(keys.values())) == len(keys)
    assert keys.pop("prefix") == "swarmvlm/a"
    assert all(v.startswith("swarmvlm/a/") for v in keys.values())


def test_two_fleets_never_share_a_key() -> None:
    a = set(_key_strings(Keys("a")).values())
    b = set(_key_strings(Keys("ab")).values())
    assert not a & b
    # nor does one fleet's wildcard reach the other's keys
    assert not any(k.startswith("swarmvlm/a/") for k in b)


@pytest.mark.parametrize(
    "fields",
    [
        {"fleet": ""},
        {"fleet": "a/b"},
        {"fleet": "*"},
        {"fleet": "**"},
        {"drone_id": "1 "},
        {"robot_id": "r$1"},
        {"fleet": "é"},
    ],
)
def test_keys_reject_bad_names(fields: dict[str, str]) -> None:
    with pytest.raises(ValueError, match=r"\[A-Za-z0-9_-\]\+"):
        Keys(**fields)


def test_alive_rejects_bad_names() -> None:
    with pytest.raises(ValueError):
        Keys().alive("camera/1")
    with pytest.raises(ValueError):
        Keys().alive("camera", "*")


def test_a_payload_over_its_model_s_size_limit_is_dropped_unparsed() -> None:
    key = _key("too_big")
    decode = Decoder(msgs.Pose, key)
    assert decode(b" " * (codec.DEFAULT_MAX_BYTES + 1)) is None
    assert drop_counts()[key] == 1
    assert Decoder(msgs.CameraFrame, key).max_bytes > codec.DEFAULT_MAX_BYTES


@pytest.mark.parametrize(
    ("model", "field", "n"),
    [
        (msgs.LidarScan, "ranges", msgs.MAX_BEAMS + 1),
        (msgs.DronePlan, "path", msgs.MAX_POINTS + 1),
        (msgs.TallMap, "obstacles", msgs.MAX_OBSTACLES + 1),
    ],
)
def test_lists_longer_than_their_limit_are_refused(model: Any, field: str, n: int) -> None:
    example = next(m for m in EXAMPLES if isinstance(m, model))
    data = json.loads(encode(example))
    item = data[field][0] if data[field] else [0.0, 0.0]
    data[field] = [item] * n
    with pytest.raises(ValidationError, match=field):
        model.model_validate(data)


def test_data_keys_name_every_message_key_of_the_fleet() -> None:
    """``Keys.data_keys`` lists every key a message goes on, so a flood test covers a new one."""
    keys = Keys("lab")
    props = [
        name
        for name, value in vars(Keys).items()
        if isinstance(value, property) and not name.startswith(("_", "alive", "prefix", "all"))
    ]
    assert sorted(keys.data_keys()) == sorted(getattr(keys, name) for name in props)

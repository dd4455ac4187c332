"""The MAVLink adapter (agents/drone/mavlink/ adapter.py, link.py) against a fake vehicle.

A second pymavlink endpoint plays the vehicle on UDP loopback (mavlink_fakes.FakeVehicle); the
bus's side is a :class:`Feed` without a bus. Heartbeats, the target stream, arming and mode
requests, refusals and timeouts, and the failsafes end to end. Every socket and thread is
closed.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from mavlink_fakes import (
    ARDUPILOT,
    PX4,
    SETPOINT,
    TARGET,
    FakeVehicle,
    _free_port,
    _is_setpoint,
    _is_target,
    _plan,
    _until,
)
from pymavlink.dialects.v20 import common as mavlink2

from agents.drone.mavlink import (
    Action,
    CommandRefusedError,
    CommandTimeoutError,
    Inputs,
    MavlinkAdapter,
    MavlinkConfig,
    MavlinkError,
)
from shared.messages import DronePlan, DroneSetpoint, MissionCommand, Pose


class Feed:
    """The bus's side of the adapter without a bus: what the test hands in, stamped on receipt
    (as ``Latest`` does), and a drone agent thread that sends ``setpoint`` (and ``plan``) at
    50 Hz while ``active`` is set."""

    def __init__(self, setpoint: DroneSetpoint) -> None:
        self.lock = threading.Lock()
        self.setpoint: DroneSetpoint = setpoint
        self.plan: DronePlan | None = None
        self.active = threading.Event()
        self._in: dict[str, tuple[Any, float]] = {}
        self._missions: list[MissionCommand] = []
        # what the adapter would publish on keys.drone_pose
        self.poses: list[Pose] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._agent, name="fake-agent", daemon=True)
        self._thread.start()

    def _agent(self) -> None:
        while not self._stop.wait(0.02):
            if self.active.is_set():
                with self.lock:
                    now = time.monotonic()
                    self._in["setpoint"] = (self.setpoint, now)
                    if self.plan is not None:
                        self._in["plan"] = (self.plan, now)

    def on_pose(self, pose: Pose) -> None:
        self.poses.append(pose)

    def mission(self, action: str) -> None:
        with self.lock:
            self._missions.append(MissionCommand(action=action))  # type: ignore[arg-type]

    def __call__(self, now: float) -> Inputs:
        with self.lock:
            sp, sp_at = self._in.get("setpoint", (None, None))
            plan, plan_at = self._in.get("plan", (None, None))
            missions, self._missions = tuple(self._missions), []
        return Inputs(setpoint=sp, setpoint_at=sp_at, plan=plan, plan_at=plan_at, missions=missions)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


@contextlib.contextmanager
def _flight(
    autopilot: int = PX4, setpoint: DroneSetpoint = SETPOINT, **cfg: Any
) -> Iterator[tuple[MavlinkAdapter, FakeVehicle, Feed]]:
    """An adapter listening on a free UDP port (as for PX4 SITL), its loop running on a
    ``Feed``, and a vehicle sending to it; all closed afterwards."""
    port = _free_port(socket.SOCK_DGRAM)
    config = MavlinkConfig(device=f"udpin:127.0.0.1:{port}", **cfg)
    stop = threading.Event()
    feed = Feed(setpoint)
    with MavlinkAdapter(config) as adapter:
        vehicle = FakeVehicle(("127.0.0.1", port), autopilot=autopilot)
        thread = threading.Thread(target=adapter.run, args=(stop, feed, feed.on_pose), daemon=True)
        thread.start()
        try:
            assert _until(lambda: adapter.vehicle.system == 1), "the adapter never saw the vehicle"
            yield adapter, vehicle, feed
        finally:
            stop.set()
            thread.join(5.0)
            feed.close()
            vehicle.close()
            assert not thread.is_alive(), "the adapter's loop did not stop"


def test_heartbeats_at_1_hz_and_a_steady_stream_of_exact_targets() -> None:
    with _flight() as (adapter, vehicle, feed):
        feed.active.set()
        assert _until(lambda: len(vehicle.of("HEARTBEAT")) >= 3, timeout=4.5)
        beats = vehicle.of("HEARTBEAT")
        gaps = [b.at - a.at for a, b in itertools.pairwise(beats)]
        assert all(0.7 < g < 1.3 for g in gaps), gaps
        assert 0.9 < (beats[-1].at - beats[0].at) / len(gaps) < 1.1, gaps
        hb = beats[-1].msg
        assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
        assert hb.system_status == mavlink2.MAV_STATE_ACTIVE
        # 20 Hz between the first and the last heartbeat, every one the setpoint in NED
        window = [r for r in vehicle.of(TARGET) if beats[0].at <= r.at <= beats[-1].at]
        rate = len(window) / (beats[-1].at - beats[0].at)
        assert 15.0 < rate < 21.5, rate
        assert all(_is_setpoint(r.msg) for r in window)
        assert adapter.action is Action.FOLLOW
        # the pose stream was asked for, once each, and the vehicle accepted
        intervals = vehicle.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert sorted((int(c.param1), c.param2) for c in intervals) == [
            (mavlink2.MAVLINK_MSG_ID_ATTITUDE, pytest.approx(1e6 / 30)),
            (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, pytest.approx(1e6 / 30)),
        ]
        # and the vehicle's pose comes back in ENU, each one as it comes (25 Hz here)
        in_window = [p for p in feed.poses if p.t >= feed.poses[-1].t - 2.0]
        assert len(in_window) > 30, len(in_window)
        pose = feed.poses[-1]
        assert pose.tick is None and abs(pose.t - time.time()) < 1.0
        assert pose.position == (-2.25, 1.5, 1.0) and pose.velocity == (0.5, 0.25, 0.125)
        assert pose.yaw == pytest.approx(math.pi / 2 - 0.5) and pose.yaw_rate == -0.125
        state = adapter.vehicle
        assert state.heartbeat_age(time.monotonic()) is not None
        assert state.heartbeat_age(time.monotonic()) < 0.5  # type: ignore[operator]
        assert (state.autopilot, state.mode, state.armed) == (PX4, "POSCTL", False)
        status = adapter.status(time.monotonic())
        assert status["action"] == "follow" and status["mode"] == "POSCTL"
        assert status["armed"] is False and status["heartbeat_age_s"] < 0.5
    vehicle.check_everything_decoded()


@pytest.mark.parametrize(
    ("autopilot", "mode", "params"),
    [(PX4, "OFFBOARD", (1.0, 6.0, 0.0)), (ARDUPILOT, "GUIDED", (1.0, 4.0, 0.0))],
    ids=["px4", "ardupilot"],
)
def test_arming_and_mode_requests_are_acknowledged_and_read_back(
    autopilot: int, mode: str, params: tuple[float, float, float]
) -> None:
    with _flight(autopilot=autopilot) as (adapter, vehicle, _):
        assert adapter.vehicle.mode == ("POSCTL" if autopilot == PX4 else "LOITER")
        adapter.request_offboard()
        (cmd,) = vehicle.commands(mavlink2.MAV_CMD_DO_SET_MODE)
        assert (cmd.param1, cmd.param2, cmd.param3, cmd.confirmation) == (*params, 0)
        assert _until(lambda: adapter.vehicle.mode == mode)
        adapter.arm()
        assert _until(lambda: adapter.vehicle.armed)
        adapter.disarm()
        assert _until(lambda: not adapter.vehicle.armed)
        arms = vehicle.commands(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
        assert [c.param1 for c in arms] == [1.0, 0.0]
    vehicle.check_everything_decoded()


def test_refusals_and_silence_raise_clear_errors() -> None:
    with _flight(command_timeout_s=0.2, command_tries=2) as (adapter, vehicle, _):
        vehicle.results[mavlink2.MAV_CMD_COMPONENT_ARM_DISARM] = mavlink2.MAV_RESULT_DENIED
        vehicle.texts[mavlink2.MAV_CMD_COMPONENT_ARM_DISARM] = "Arming denied: no RC"
        with pytest.raises(
            CommandRefusedError,
            match=r"the vehicle refused ARM \(MAV_RESULT_DENIED\): Arming denied: no RC",
        ) as refused:
            adapter.arm()
        assert refused.value.result == mavlink2.MAV_RESULT_DENIED
        vehicle.unanswered.add(mavlink2.MAV_CMD_DO_SET_MODE)
        t0 = time.monotonic()
        with pytest.raises(
            CommandTimeoutError,
            match=r"did not acknowledge mode OFFBOARD .*no COMMAND_ACK after 2 tries of 0.2 s",
        ):
            adapter.request_offboard()
        assert 0.35 < time.monotonic() - t0 < 1.5
        tries = vehicle.commands(mavlink2.MAV_CMD_DO_SET_MODE)
        assert [c.confirmation for c in tries] == [0, 1]
        with pytest.raises(ValueError, match="PX4 has no mode 'warp'"):
            adapter.set_mode("warp")
        # in progress first, then accepted
        vehicle.results.clear()
        vehicle.texts.clear()
        vehicle.in_progress.add(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
        adapter.arm()
        assert _until(lambda: adapter.vehicle.armed)
        assert not adapter.vehicle.mode.startswith("OFFBOARD")
    vehicle.check_everything_decoded()
    # nobody there
    with MavlinkAdapter(
        MavlinkConfig(device=f"udpin:127.0.0.1:{_free_port(socket.SOCK_DGRAM)}")
    ) as lonely:
        with pytest.raises(MavlinkError, match="no vehicle heartbeat yet"):
            lonely.arm()
        with pytest.raises(MavlinkError, match="no vehicle heartbeat yet"):
            lonely.set_mode("OFFBOARD")


def test_failsafes_hold_in_place_land_on_estop_and_recover() -> None:
    with _flight() as (adapter, vehicle, feed):
        hold_yaw = 0.5  # the vehicle's heading (ATTITUDE) when the hold begins
        # before any setpoint: a hold where the vehicle is, so offboard can be entered
        assert _until(
            lambda: _is_target(vehicle.last_target(), vehicle.position, (0, 0, 0), hold_yaw)
        )
        assert adapter.decision is not None and adapter.decision.reason == "no setpoint yet"
        feed.active.set()
        assert _until(lambda: _is_setpoint(vehicle.last_target()))
        assert adapter.action is Action.FOLLOW

        # setpoints stop: after the stale limit the vehicle holds where it is then
        vehicle.position = (3.0, 4.0, -2.0)
        assert _until(lambda: adapter.vehicle.position_ned == (3.0, 4.0, -2.0))
        feed.active.clear()
        stopped = time.monotonic()
        assert _until(lambda: adapter.action is Action.HOLD)
        assert 0.25 < time.monotonic() - stopped < 1.5
        vehicle.position = (9.0, 9.0, -9.0)  # the hold does not follow the vehicle

        def holds() -> list[Any]:
            return [m for m in vehicle.targets_since(stopped) if not _is_setpoint(m)]

        assert _until(lambda: len(holds()) >= 8)
        assert all(_is_target(m, (3.0, 4.0, -2.0), (0, 0, 0), hold_yaw) for m in holds())
        after = [_is_setpoint(m) for m in vehicle.targets_since(stopped)]
        assert after == sorted(after, reverse=True)  # setpoints, then only the hold

        # setpoints resume: follow again
        feed.active.set()
        assert _until(lambda: _is_setpoint(vehicle.last_target()))
        assert adapter.action is Action.FOLLOW

        # the drone agent's plan says it holds
        with feed.lock:
            feed.plan = _plan(SETPOINT, holding=True, reason="mission aborted")
        assert _until(lambda: adapter.action is Action.HOLD)
        assert adapter.decision is not None
        assert adapter.decision.reason == "drone agent holds: mission aborted"
        assert _until(
            lambda: _is_target(vehicle.last_target(), (9.0, 9.0, -9.0), (0, 0, 0), hold_yaw)
        )
        with feed.lock:
            feed.plan = _plan(SETPOINT)
        assert _until(lambda: _is_setpoint(vehicle.last_target()))

        # emergency stop: LAND, acknowledged, and no more targets
        feed.mission("estop")
        assert _until(lambda: len(vehicle.commands(mavlink2.MAV_CMD_NAV_LAND)) == 1)
        assert _until(lambda: adapter.action is Action.LAND)
        assert _until(lambda: adapter.vehicle.mode == "AUTO.LAND")
        sent = adapter.targets_sent
        time.sleep(0.4)
        assert adapter.targets_sent == sent
        assert adapter.status(time.monotonic())["action"] == "land"
        assert len(vehicle.commands(mavlink2.MAV_CMD_NAV_LAND)) == 1  # accepted: not resent
        assert len(vehicle.of("HEARTBEAT")) >= 1

        # reset: the fresh setpoints are followed again
        reset = time.monotonic()
        feed.mission("reset")
        assert _until(lambda: any(_is_setpoint(m) for m in vehicle.targets_since(reset)))
        assert adapter.action is Action.FOLLOW
    vehicle.check_everything_decoded()


def test_a_silent_bus_lands_an_armed_vehicle() -> None:
    with _flight(stale_s=0.2, land_after_s=0.6) as (adapter, vehicle, feed):
        vehicle.armed = True
        feed.active.set()
        assert _until(lambda: adapter.vehicle.armed and _is_setpoint(vehicle.last_target()))
        feed.active.clear()
        silent = time.monotonic()
        assert _until(lambda: vehicle.commands(mavlink2.MAV_CMD_NAV_LAND) != [])
        assert 0.55 < time.monotonic() - silent < 2.0
        assert adapter.decision is not None
        assert adapter.decision.reason == "bus silent for more than 0.6 s"
    vehicle.check_everything_decoded()


def test_a_lost_vehicle_heartbeat_stops_the_stream(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="agents.drone.mavlink"):
        with _flight(vehicle_timeout_s=0.5) as (adapter, vehicle, feed):
            feed.active.set()
            assert _until(lambda: _is_setpoint(vehicle.last_target()))
            vehicle.beating = False
            assert _until(lambda: adapter.action is Action.IDLE)
            sent = adapter.targets_sent
            time.sleep(0.3)
            assert adapter.targets_sent == sent and adapter.action is Action.IDLE
            assert "action IDLE: vehicle heartbeat lost (none for 0.5 s)" in caplog.text
            vehicle.beating = True
            assert _until(
                lambda: _is_setpoint(vehicle.last_target()) and adapter.action is Action.FOLLOW
            )
            assert "vehicle heartbeat back" in caplog.text
            # on the new connection the pose stream is asked for again
            assert _until(lambda: len(vehicle.commands(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL)) == 4)
    vehicle.check_everything_decoded()

"""The adapter: failsafes, the target stream, heartbeats and commands for one vehicle.

:class:`MavlinkAdapter` stands where the simulator's flight controller stands in ``sim``: each
stream period (``rate_hz``, default 20 Hz) it asks the :class:`~agents.drone.mavlink.failsafe.
Failsafe` what to do with the bus's inputs (:class:`Inputs`, receipt times on the monotonic
clock [s]) and streams SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED: the drone agent's
setpoint converted from world ENU, or a position hold), its own HEARTBEAT at 1 Hz, and the
commands of the stream loop (land, the pose stream's rates) without blocking. On each
(re)connection it asks for LOCAL_POSITION_NED and ATTITUDE at ``pose_rate_hz``
(MAV_CMD_SET_MESSAGE_INTERVAL), and hands each new vehicle position back as a world-ENU
``Pose`` (wall time). :meth:`MavlinkAdapter.arm`, :meth:`~MavlinkAdapter.disarm`,
:meth:`~MavlinkAdapter.set_mode` and :meth:`~MavlinkAdapter.request_offboard` block until
the vehicle acknowledges. :class:`MavlinkConfig` holds the settings (the ``swarmvlm mavlink``
flags).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from agents.drone.mavlink.failsafe import _WAITING, Action, Decision, Failsafe
from agents.drone.mavlink.frames import ZERO3
from agents.drone.mavlink.link import MavlinkError, MavlinkLink, VehicleState
from agents.drone.mavlink.protocol import (
    OFFBOARD_MODES,
    NedTarget,
    check_device,
    heartbeat_message,
    hold_target,
    mode_request,
    pose_from_ned,
    position_target_message,
    result_name,
    target_from_setpoint,
)
from shared.messages import DronePlan, DroneSetpoint, MissionCommand, Pose, Vec3

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MavlinkConfig:
    """The adapter's settings (``swarmvlm mavlink`` flags)."""

    # MAVLink connection (see check_device)
    device: str = "udpin:127.0.0.1:14540"
    # target stream rate [Hz]; offboard control needs a continuous stream above 2 Hz
    rate_hz: float = 20.0
    # our heartbeat's period [s]
    heartbeat_period_s: float = 1.0
    # setpoints older than this hold the vehicle [s] (receipt age)
    stale_s: float = 0.3
    # a bus silent this long lands an armed vehicle [s]
    land_after_s: float = 2.0
    # no vehicle heartbeat for this long: the vehicle is lost [s]
    vehicle_timeout_s: float = 3.0
    # our MAVLink system and component ids
    source_system: int = 245
    source_component: int = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
    # the vehicle's system id; None: the first autopilot that sends a heartbeat
    target_system: int | None = None
    # where the vehicle's local NED origin is in the world (3,) [m; ENU]
    origin_enu: Vec3 = ZERO3
    # rate asked for LOCAL_POSITION_NED and ATTITUDE [Hz]; 0 leaves the vehicle's rates
    pose_rate_hz: float = 30.0
    # one command waits this long for its ack before it is resent [s]
    command_timeout_s: float = 1.0
    # tries of an arm, disarm or mode command
    command_tries: int = 3
    # tries of the land command while it is neither accepted nor acknowledged
    land_tries: int = 10

    def __post_init__(self) -> None:
        check_device(self.device)
        if not 2.0 < self.rate_hz <= 100.0:
            raise ValueError(
                f"rate_hz must be above 2 Hz (offboard needs a continuous stream) and at most "
                f"100 Hz, got {self.rate_hz}"
            )
        for name in ("heartbeat_period_s", "stale_s", "vehicle_timeout_s", "command_timeout_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.land_after_s < self.stale_s:
            raise ValueError(
                f"land_after_s ({self.land_after_s}) must not be shorter than stale_s "
                f"({self.stale_s})"
            )
        for name in ("source_system", "source_component"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"{name} must be 1..255, got {getattr(self, name)}")
        if self.target_system is not None and not 1 <= self.target_system <= 255:
            raise ValueError(f"target_system must be 1..255, got {self.target_system}")
        if self.pose_rate_hz < 0:
            raise ValueError(f"pose_rate_hz must not be negative, got {self.pose_rate_hz}")
        if self.command_tries < 1 or self.land_tries < 1:
            raise ValueError("command_tries and land_tries must be at least 1")


@dataclass(frozen=True)
class Inputs:
    """What the bus said, as of one period; receipt times on the monotonic clock [s]."""

    setpoint: DroneSetpoint | None = None
    setpoint_at: float | None = None
    plan: DronePlan | None = None
    plan_at: float | None = None
    # mission commands received since the previous period, oldest first
    missions: tuple[MissionCommand, ...] = ()


@dataclass
class _Pending:
    """A command the stream loop sends without blocking, and resends until acknowledged."""

    name: str
    command: int
    params: tuple[float, ...]
    tries_left: int
    # a refusal is an error (and is retried), not a warning
    required: bool
    mark: int = 0
    sent_at: float | None = None
    retry_at: float = -math.inf
    confirmation: int = 0


class MavlinkAdapter:
    """The vehicle's side: failsafes, the target stream, heartbeats and commands.

    :meth:`tick` does one stream period on the inputs given; :meth:`run` calls it at
    ``rate_hz`` and hands each new vehicle pose to a callback. :meth:`arm`, :meth:`disarm`,
    :meth:`set_mode` and :meth:`request_offboard` block until acknowledged, from any thread.
    """

    def __init__(
        self,
        cfg: MavlinkConfig,
        link: MavlinkLink | None = None,
        # the loop's clock: the link stamps receipts with time.monotonic, so keep to it
        clock: Callable[[], float] = time.monotonic,
        # the poses' time stamps (wall time, as Pose.t in realtime)
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.cfg = cfg
        self.clock, self.wall = clock, wall
        self.link = link or MavlinkLink(
            cfg.device,
            source_system=cfg.source_system,
            source_component=cfg.source_component,
            target_system=cfg.target_system,
            vehicle_timeout_s=cfg.vehicle_timeout_s,
        )
        self.failsafe = Failsafe(cfg.stale_s, cfg.land_after_s, cfg.vehicle_timeout_s)
        self.decision: Decision | None = None
        self.targets_sent = 0
        self.heartbeats_sent = 0
        self._t0 = clock()
        self._next_heartbeat = -math.inf
        self._hold: NedTarget | None = None
        self._pending: list[_Pending] = []
        self._epoch = 0
        self._seen_vehicle: tuple[bool, str] | None = None
        self._positions = 0

    @property
    def vehicle(self) -> VehicleState:
        """What the vehicle last said (armed, mode, heartbeat time, position...)."""
        return self.link.state()

    @property
    def action(self) -> Action | None:
        return None if self.decision is None else self.decision.action

    def status(self, now: float) -> dict[str, Any]:
        """The adapter and the vehicle in one flat dict, for a log line or a test."""
        state = self.link.state()
        age = state.heartbeat_age(now)
        return {
            "action": None if self.decision is None else self.decision.action.value,
            "reason": None if self.decision is None else self.decision.reason,
            "system": state.system,
            "armed": state.armed,
            "mode": state.mode,
            "heartbeat_age_s": None if age is None else round(age, 3),
            "targets_sent": self.targets_sent,
            "heartbeats_sent": self.heartbeats_sent,
        }

    # ------------------------------------------------------------------ one period
    def tick(self, now: float, inputs: Inputs) -> Decision:
        """One stream period at ``now`` [s, the adapter's clock]."""
        for cmd in inputs.missions:
            if cmd.action == "estop":
                logger.warning("EMERGENCY STOP from the bus: landing the vehicle")
                self.failsafe.estop()
            elif cmd.action == "reset":
                if self.failsafe.land_reason is not None:
                    logger.info("mission reset: the land latch is released")
                self.failsafe.reset(now)
                self._pending = [p for p in self._pending if p.name != "LAND"]
        state = self.link.state()
        self._note_vehicle(state)
        plan = inputs.plan
        plan_fresh = inputs.plan_at is not None and now - inputs.plan_at <= self.cfg.stale_s
        heard = [t for t in (inputs.setpoint_at, inputs.plan_at) if t is not None]
        previous = self.action
        decision = self.failsafe.update(
            now,
            setpoint_at=inputs.setpoint_at,
            plan_holding=plan is not None and plan_fresh and plan.holding,
            plan_reason="" if plan is None else plan.reason,
            bus_at=max(heard) if heard else None,
            vehicle_at=state.heartbeat_at,
            armed=state.armed,
        )
        self.decision = decision
        if decision.changed:
            calm = decision.action is Action.FOLLOW or decision.reason in _WAITING
            log = logger.info if calm else logger.warning
            log("action %s: %s", decision.action.value.upper(), decision.reason)
        if now >= self._next_heartbeat:
            self.link.send(heartbeat_message(self.link.codec))
            self.heartbeats_sent += 1
            step = self.cfg.heartbeat_period_s
            late = now - self._next_heartbeat > step  # the first, or after a stall
            self._next_heartbeat = now + step if late else self._next_heartbeat + step
        if decision.action is Action.LAND and previous is not Action.LAND:
            self._pending.append(
                _Pending("LAND", mavlink2.MAV_CMD_NAV_LAND, (), self.cfg.land_tries, True)
            )
        if decision.action is not Action.HOLD:
            self._hold = None
        target = self._target(decision.action, inputs, state)
        if target is not None and state.system is not None and state.component is not None:
            self.link.send(
                position_target_message(
                    self.link.codec,
                    target,
                    time_boot_ms=int((now - self._t0) * 1000.0),
                    system=state.system,
                    component=state.component,
                )
            )
            self.targets_sent += 1
        self._service_pending(now, state)
        return decision

    def _target(self, action: Action, inputs: Inputs, state: VehicleState) -> NedTarget | None:
        if action is Action.FOLLOW and inputs.setpoint is not None:
            return target_from_setpoint(inputs.setpoint, self.cfg.origin_enu)
        if action is not Action.HOLD:
            return None
        if self._hold is None:
            last = (
                None
                if inputs.setpoint is None
                else target_from_setpoint(inputs.setpoint, self.cfg.origin_enu)
            )
            yaw = state.yaw_ned if state.yaw_ned is not None else (last.yaw if last else None)
            if state.position_ned is not None:
                self._hold = hold_target(state.position_ned, yaw)
            elif last is not None:
                self._hold = hold_target(last.position, yaw)
            if self._hold is not None:
                p = self._hold.position
                logger.info("holding at (%.2f, %.2f, %.2f) m NED", *p)
        return self._hold

    def _note_vehicle(self, state: VehicleState) -> None:
        """Log the vehicle's arming and mode changes; ask for its pose stream on connection."""
        seen = (state.armed, state.mode)
        if state.system is not None and seen != self._seen_vehicle:
            logger.info(
                "vehicle %d: %s, mode %s",
                state.system,
                "ARMED" if state.armed else "disarmed",
                state.mode,
            )
            self._seen_vehicle = seen
        if state.epoch != self._epoch:
            if self._epoch:
                logger.info("vehicle heartbeat back")
            self._epoch = state.epoch
            if self.cfg.pose_rate_hz > 0:
                interval_us = 1e6 / self.cfg.pose_rate_hz
                for msg_id, name in (
                    (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED"),
                    (mavlink2.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE"),
                ):
                    self._pending.append(
                        _Pending(
                            f"{name} at {self.cfg.pose_rate_hz:g} Hz",
                            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                            (float(msg_id), interval_us),
                            self.cfg.command_tries,
                            False,
                        )
                    )

    def _service_pending(self, now: float, state: VehicleState) -> None:
        """Send, check and resend the commands of the stream loop (never blocks)."""
        if state.system is None:
            return
        keep: list[_Pending] = []
        for p in self._pending:
            if p.sent_at is not None:
                ack = self.link.ack_after(p.command, p.mark)
                waiting_since = p.sent_at
                if ack is not None and ack.result == mavlink2.MAV_RESULT_IN_PROGRESS:
                    waiting_since, ack = max(p.sent_at, ack.at), None
                if ack is None:
                    if now - waiting_since < self.cfg.command_timeout_s:
                        keep.append(p)
                        continue
                    p.sent_at = None
                elif ack.result == mavlink2.MAV_RESULT_ACCEPTED:
                    logger.info("vehicle accepted %s", p.name)
                    continue
                else:
                    log = logger.error if p.required else logger.warning
                    said = "; ".join(self.link.texts_after(p.mark))
                    log(
                        "vehicle refused %s (%s)%s",
                        p.name,
                        result_name(ack.result),
                        f": {said}" if said else "",
                    )
                    if not p.required:
                        continue
                    p.sent_at, p.retry_at = None, now + self.cfg.command_timeout_s
            if now < p.retry_at:
                keep.append(p)
                continue
            if p.tries_left <= 0:
                logger.error("gave up on %s: not accepted after its tries", p.name)
                continue
            p.mark = self.link.send_command(p.command, p.params, p.confirmation)
            p.sent_at = now
            p.tries_left -= 1
            p.confirmation += 1
            keep.append(p)
        self._pending = keep

    def take_pose(self) -> Pose | None:
        """The vehicle's pose (ENU ``Pose``, wall time) if a new position came since the last
        call, else None."""
        state = self.link.state()
        if state.positions == self._positions or state.position_ned is None:
            return None
        self._positions = state.positions
        assert state.velocity_ned is not None
        return pose_from_ned(
            self.wall(),
            state.position_ned,
            state.velocity_ned,
            state.yaw_ned,
            state.yaw_rate_ned,
            self.cfg.origin_enu,
        )

    # ------------------------------------------------------------------ the loop
    def run(
        self,
        stop: threading.Event,
        inputs: Callable[[float], Inputs],
        on_pose: Callable[[Pose], None] | None = None,
    ) -> None:
        """Tick at ``rate_hz`` until ``stop`` is set; each new vehicle pose goes to
        ``on_pose`` as soon as it comes. ``inputs(now)`` gives each period's inputs."""
        period = 1.0 / self.cfg.rate_hz
        next_t = self.clock()
        while not stop.is_set():
            now = self.clock()
            if now >= next_t:
                self.tick(now, inputs(now))
                next_t += period
                if next_t <= now:  # fell behind: no burst to catch up
                    next_t = now + period
            pose = self.take_pose()
            if pose is not None and on_pose is not None:
                on_pose(pose)
            self.link.wait_position(self._positions, min(period, next_t - self.clock()))
        logger.info("mavlink adapter stops: %s", self.status(self.clock()))

    # ------------------------------------------------------------------ commands
    def _command(self, name: str, command: int, params: Sequence[float]) -> None:
        self.link.command(
            name,
            command,
            params,
            timeout_s=self.cfg.command_timeout_s,
            tries=self.cfg.command_tries,
        )

    def arm(self) -> None:
        """Arm the vehicle (MAV_CMD_COMPONENT_ARM_DISARM 1); raises if refused or unanswered."""
        self._command("ARM", mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))

    def disarm(self) -> None:
        """Disarm the vehicle (MAV_CMD_COMPONENT_ARM_DISARM 0)."""
        self._command("DISARM", mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))

    def set_mode(self, name: str) -> None:
        """Switch to the autopilot's mode ``name`` (MAV_CMD_DO_SET_MODE); ValueError for a mode
        this autopilot has not, :class:`CommandRefusedError` if the vehicle says no."""
        state = self.link.state()
        if state.system is None:
            raise MavlinkError(f"no vehicle heartbeat yet: cannot request mode {name}")
        params = mode_request(state.autopilot, name)
        self._command(f"mode {name.upper()}", mavlink2.MAV_CMD_DO_SET_MODE, params)

    def request_offboard(self) -> None:
        """Switch to the mode that follows our targets: OFFBOARD (PX4) or GUIDED (ArduPilot)."""
        state = self.link.state()
        if state.autopilot not in OFFBOARD_MODES:
            raise MavlinkError(
                "no offboard mode known for this vehicle's autopilot "
                f"({'none seen yet' if state.autopilot is None else state.autopilot})"
            )
        self.set_mode(OFFBOARD_MODES[state.autopilot])

    def land(self) -> None:
        """Land now (MAV_CMD_NAV_LAND), blocking until acknowledged."""
        self._command("LAND", mavlink2.MAV_CMD_NAV_LAND, ())

    # ------------------------------------------------------------------ closing
    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> MavlinkAdapter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

"""The adapter's failsafes: a pure state machine fed with receipt times.

No I/O and no clock of its own: every time is passed in [s], on one monotonic clock (the
adapter's, which stamps receipts), ``None`` for never. :meth:`Failsafe.update` runs once per
stream period and picks the first action that applies, in this order:

==============================================  ======  =====================================
condition                                       action  what goes to the vehicle
==============================================  ======  =====================================
``mission estop`` came, or the bus was silent   LAND    MAV_CMD_NAV_LAND, resent until
(no setpoint or plan) for more than                     accepted (``land_tries``); no more
``land_after_s`` (default 2.0 s) while the              targets. Latched until ``mission
vehicle is armed, after a setpoint came                 reset``; the vehicle stays in its
                                                        land mode until someone changes it.
no vehicle heartbeat yet, or none for           IDLE    our heartbeat only; the loss and the
``vehicle_timeout_s`` (heartbeat lost)                  return are logged
no setpoint yet, setpoints older than           HOLD    the vehicle's position when the hold
``stale_s`` (default 0.3 s, the project's               began, zero velocity, its yaw then:
stale limit), or the newest plan (not older             a position hold, streamed on so the
than ``stale_s``) says ``holding``                      autopilot stays in offboard
otherwise                                       FOLLOW  each setpoint, converted to NED
==============================================  ======  =====================================

The bus-silence landing waits for an armed vehicle and a first setpoint, so a vehicle on the
ground, or an adapter started before the drone agent, only holds. Recovery is automatic from
HOLD (fresh setpoints, a plan that no longer holds) and from IDLE (heartbeats again); never
from LAND (docs/DESIGN.md, "Timing": staleness is judged on the time a message was received).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum


class Action(StrEnum):
    """What the adapter does with the vehicle this period."""

    # nothing streamed (no vehicle heartbeat)
    IDLE = "idle"
    # a position hold streamed
    HOLD = "hold"
    # the drone agent's setpoints streamed
    FOLLOW = "follow"
    # landing commanded, nothing streamed
    LAND = "land"


# reasons that are a normal start, not a failsafe
_WAITING = ("no vehicle heartbeat yet", "no setpoint yet")


@dataclass(frozen=True)
class Decision:
    action: Action
    # why, for people
    reason: str
    # the action or the reason differs from the previous update's
    changed: bool


class Failsafe:
    """The failsafe mapping of the module docstring, as a state machine fed with times.

    Every time is on one monotonic clock [s]; ``*_at`` is when something was last received,
    ``None`` if never.
    """

    def __init__(self, stale_s: float, land_after_s: float, vehicle_timeout_s: float) -> None:
        if stale_s <= 0 or vehicle_timeout_s <= 0:
            raise ValueError("stale_s and vehicle_timeout_s must be positive")
        if land_after_s < stale_s:
            raise ValueError(
                f"land_after_s ({land_after_s}) must not be shorter than stale_s ({stale_s})"
            )
        self.stale_s, self.land_after_s = stale_s, land_after_s
        self.vehicle_timeout_s = vehicle_timeout_s
        # why the vehicle is told to land; None while it is not (latched until reset)
        self.land_reason: str | None = None
        # setpoints received before this time are ignored (the time of the last reset)
        self._reset_at = -math.inf
        self._last: tuple[Action, str] | None = None

    def estop(self) -> None:
        """An emergency stop: LAND from the next update on, until :meth:`reset`."""
        if self.land_reason is None:
            self.land_reason = "emergency stop"

    def reset(self, now: float) -> None:
        """Release a latched LAND; setpoints received before ``now`` no longer count."""
        self.land_reason = None
        self._reset_at = now

    def update(
        self,
        now: float,
        *,
        setpoint_at: float | None,
        plan_holding: bool,
        bus_at: float | None,
        vehicle_at: float | None,
        armed: bool,
        plan_reason: str = "",
    ) -> Decision:
        """The action for this period.

        ``setpoint_at``: the newest setpoint's receipt; ``plan_holding``: the newest fresh plan
        says it holds (``plan_reason`` its reason); ``bus_at``: the last message of any kind
        from the bus; ``vehicle_at``: the vehicle's last heartbeat; ``armed``: as it reports.
        """
        engaged = setpoint_at is not None and setpoint_at > self._reset_at
        if (
            self.land_reason is None
            and engaged
            and armed
            and (bus_at is None or now - bus_at > self.land_after_s)
        ):
            self.land_reason = f"bus silent for more than {self.land_after_s:g} s"
        if self.land_reason is not None:
            action, reason = Action.LAND, self.land_reason
        elif vehicle_at is None:
            action, reason = Action.IDLE, "no vehicle heartbeat yet"
        elif now - vehicle_at > self.vehicle_timeout_s:
            action, reason = (
                Action.IDLE,
                f"vehicle heartbeat lost (none for {self.vehicle_timeout_s:g} s)",
            )
        elif not engaged:
            action, reason = Action.HOLD, "no setpoint yet"
        elif setpoint_at is not None and now - setpoint_at > self.stale_s:
            action, reason = Action.HOLD, f"setpoints stale (over {self.stale_s:g} s old)"
        elif plan_holding:
            action, reason = Action.HOLD, f"drone agent holds: {plan_reason or 'holding'}"
        else:
            action, reason = Action.FOLLOW, "setpoints fresh"
        changed = self._last != (action, reason)
        self._last = (action, reason)
        return Decision(action, reason, changed)

"""The adapter on the bus: the ``swarmvlm mavlink`` process.

:class:`MavlinkNode` takes the drone agent's ``DroneSetpoint`` (``keys.drone_setpoint``), its
``DronePlan`` (``keys.drone_plan``) and the ``MissionCommand``s (``keys.mission``) from the bus,
all in the world frame (ENU), feeds them to a :class:`~agents.drone.mavlink.adapter.
MavlinkAdapter` with their receipt times [s, monotonic], and publishes the vehicle's pose on
``keys.drone_pose`` (ENU, ``tick`` None, ``t`` wall time) as each position arrives. Zenoh
callbacks only store; the adapter's loop reads.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

from agents.drone.mavlink.adapter import Inputs, MavlinkAdapter, MavlinkConfig
from shared.keys import Keys
from shared.messages import DronePlan, DroneSetpoint, MissionCommand, Pose

if TYPE_CHECKING:
    from shared.bus import Bus

logger = logging.getLogger(__name__)


class MavlinkNode:
    """The adapter as a process: the drone's setpoints, plans and the mission from the bus in,
    the vehicle's pose out on ``keys.drone_pose``; a liveliness token ``mavlink/<drone_id>``.

    Zenoh callbacks only store (``latest``, ``queue``); the adapter's loop reads them.
    """

    def __init__(
        self, bus: Bus, keys: Keys, cfg: MavlinkConfig, adapter: MavlinkAdapter | None = None
    ) -> None:
        self.bus, self.keys, self.cfg = bus, keys, cfg
        self.setpoint = bus.latest(keys.drone_setpoint, DroneSetpoint)
        self.plan = bus.latest(keys.drone_plan, DronePlan)
        self.mission = bus.queue(keys.mission, MissionCommand)
        self.adapter = adapter if adapter is not None else MavlinkAdapter(cfg)
        self.poses = 0

    def inputs(self, now: float) -> Inputs:
        """The bus's inputs as of ``now`` [s, monotonic] (receipt times from their ages)."""
        sp_age, plan_age = self.setpoint.age(), self.plan.age()
        return Inputs(
            setpoint=self.setpoint.get(),
            setpoint_at=None if sp_age is None else now - sp_age,
            plan=self.plan.get(),
            plan_at=None if plan_age is None else now - plan_age,
            missions=tuple(self.mission.drain()),
        )

    def publish_pose(self, pose: Pose) -> None:
        self.bus.publish(self.keys.drone_pose, pose)
        self.poses += 1

    def run(self, stop: threading.Event) -> None:
        self.bus.token("mavlink", self.keys.drone_id)
        self.adapter.run(stop, self.inputs, self.publish_pose)
        logger.info("mavlink node: %d poses published", self.poses)

    def close(self) -> None:
        self.adapter.close()

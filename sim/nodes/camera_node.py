"""The top-down camera as a process of its own.

    swarmvlm camera --connect tcp/127.0.0.1:7447 [--timing lockstep] [--rate-hz 1]

It keeps a mirror of the world from the bus (the scenario once, then the vehicles'
poses and the moving obstacles' places), renders 640x480 frames with PyBullet's CPU
renderer and publishes them as PNG. Rendering happens in this process, so it never
stalls the physics in ``realtime``. In ``lockstep`` the camera answers each frame tick
as soon as it has copied that tick's state into its mirror; the frame itself is
rendered in the background and published before the next frame tick's answer, so the
world waits on the camera only when the camera falls behind, and every frame shows
exactly the state of its tick.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from shared.bus import Bus
from shared.keys import Keys
from shared.messages import Ack, CameraFrame, ScenarioInfo, at_tick
from shared.runtime import Timing
from sim.physics.camera import encode_jpeg, encode_png
from sim.physics.quiet import import_pybullet
from sim.scenarios.spec import Scenario

p = import_pybullet()
logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class CameraNodeConfig:
    timing: Timing = "lockstep"
    # frames per second of the source's time, in realtime mode [Hz]
    rate_hz: float = 1.0
    lighting: str = "good"
    # how frames travel: "jpeg" (quality 90) or "png" (lossless; a noisy poor-light frame
    # is about ten times the JPEG's bytes, bench/camera_cost.py)
    encoding: Literal["jpeg", "png"] = "jpeg"
    # randomised appearance from this seed (None: the fixed look)
    appearance_seed: int | None = None
    startup_timeout_s: float = 60.0


class CameraNode:
    def __init__(self, bus: Bus, keys: Keys, cfg: CameraNodeConfig) -> None:
        self.bus, self.keys, self.cfg = bus, keys, cfg
        self.scenario_msg = bus.latest(keys.scenario, ScenarioInfo)
        world = bus.world_inputs(obstacles=True)
        assert world.obstacles is not None
        self.drone, self.robot, self.movers, self.clock = (
            world.drone_pose,
            world.robot_pose,
            world.obstacles,
            world.clock,
        )
        self.world: Any = None
        self._render_thread: threading.Thread | None = None
        self.frames = 0

    def _start(self, stop: threading.Event) -> bool:
        from sim.physics.world import World

        deadline = time.monotonic() + self.cfg.startup_timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            msg = self.scenario_msg.wait(timeout=0.25)
            if msg is not None:
                data = dict(msg.scenario)
                sc = Scenario.model_validate(
                    {
                        "name": data["name"],
                        "family": data["family"],
                        "seed": data.get("seed"),
                        "arena": data["arena"],
                        "start": {
                            "x": data["start"][0],
                            "y": data["start"][1],
                            "yaw": data["start"][2],
                        },
                        "goal": {"x": data["goal"][0], "y": data["goal"][1]},
                        "obstacles": [
                            {
                                k: o[k]
                                for k in (
                                    "name",
                                    "kind",
                                    "shape",
                                    "center",
                                    "size",
                                    "height",
                                    "yaw",
                                )
                            }
                            for o in data["obstacles"]
                        ],
                        "movers": data.get("movers", []),
                    }
                )
                self.world = World(sc)
                self.world.set_appearance(self.cfg.appearance_seed)
                logger.info("camera mirror of %s ready", sc.name)
                return True
        return False

    def _mirror(self) -> None:
        """Copy the newest poses into the mirror (no physics: bodies are placed)."""
        w = self.world
        assert w is not None
        c = w.client
        d = self.drone.get()
        if d is not None:
            p.resetBasePositionAndOrientation(
                w.drone.body_id,
                list(d.position),
                p.getQuaternionFromEuler([0, 0, d.yaw]),
                physicsClientId=c,
            )
        r = self.robot.get()
        if r is not None:
            pos, _ = p.getBasePositionAndOrientation(w.robot, physicsClientId=c)
            p.resetBasePositionAndOrientation(
                w.robot,
                [r.position[0], r.position[1], pos[2]],
                p.getQuaternionFromEuler([0, 0, r.yaw]),
                physicsClientId=c,
            )
        m = self.movers.get()
        if m is not None:
            for name, (x, y) in m.positions.items():
                body = w.bodies.get(name)
                if body is not None:
                    w._place(body, np.array([x, y]), w.obstacles[name])

    def _render(self, t: float, tick: int | None) -> None:
        w = self.world
        assert w is not None
        frame = w.render(self.cfg.lighting, np.random.default_rng(tick or self.frames))
        data = encode_png(frame) if self.cfg.encoding == "png" else encode_jpeg(frame)
        self.bus.publish(
            self.keys.camera_frame,
            CameraFrame(
                t=t,
                tick=tick,
                encoding=self.cfg.encoding,
                width=int(frame.shape[1]),
                height=int(frame.shape[0]),
                data=data,
            ),
        )
        self.frames += 1

    def _wait_render(self) -> None:
        if self._render_thread is not None:
            self._render_thread.join()
            self._render_thread = None

    def run(self, stop: threading.Event) -> None:
        if not self._start(stop):
            return
        # the liveliness token says "ready": the world's barrier counts on us from now
        self.bus.token("camera")
        try:
            if self.cfg.timing == "lockstep":
                while not stop.is_set():
                    clk = self.clock.get(timeout=0.2)
                    if clk is None or not clk.frame:
                        continue
                    self.drone.wait(at_tick(clk.tick), timeout=1.0)
                    self.robot.wait(at_tick(clk.tick), timeout=1.0)
                    self._wait_render()  # the previous frame is out before we answer again
                    self._mirror()
                    self.bus.publish(self.keys.camera_ack, Ack(tick=clk.tick, agent="camera"))
                    self._render_thread = threading.Thread(
                        target=self._render, args=(clk.t, clk.tick), daemon=True
                    )
                    self._render_thread.start()
            else:
                period = 1.0 / self.cfg.rate_hz
                while not stop.wait(period):
                    self._mirror()
                    self._render(time.time(), None)
        finally:
            self._wait_render()
            logger.info("camera published %d frames", self.frames)
            if self.world is not None:
                self.world.close()

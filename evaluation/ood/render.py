"""Frames of the out-of-distribution set: PyBullet directly, bodies, look and light of its own.

    with OodRenderer() as r:
        frames = r.render(request, seed)     # [(480, 640, 3) uint8], two for a IV pair

Nothing of the simulator's scene building or appearance is used: the floor is a textured quad
of this module (its texture a PNG generated with numpy into a temporary folder and loaded with
``pybullet.loadTexture``), the obstacles are PyBullet primitives of other proportions than the
simulator's (poles, tanks, capsules, spheres, discs, bollards), extruded irregular prisms and
meshes of ``pybullet_data`` stretched to their footprint and height; the Husky is its URDF, the
drone a few primitives. The view and projection matrices are computed here with
``computeViewMatrix`` / ``computeProjectionMatrixFOV`` from the camera contract's numbers
(:class:`shared.camera_model.CameraCalibration`: 7 m above the arena centre, straight down,
60 deg vertical field of view, image right = world +x, image up = world +y).

The look of a request (colours, texture, light direction and colour, shadows, and the sensor
model of its lighting: :mod:`evaluation.ood.look`) draws from ``SeedSequence([seed, index, 1])``,
the sensor noise from ``[seed, index, 2]``.
"""

from __future__ import annotations

import math
import tempfile
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from evaluation.ood.layout import CAMERA, Flat, Obstacle, Request
from evaluation.ood.look import RGB, FrameU8, Look, draw_look, floor_texture, sensor
from shared.camera_model import CameraCalibration
from sim.physics.quiet import import_pybullet, quiet_c_stdout

p = import_pybullet()

# mesh name -> (file under pybullet_data, which of its axes is up)
MESHES: dict[str, tuple[str, str]] = {
    "duck": ("duck.obj", "y"),
    "teddy": ("teddy2_VHACD_CHs.obj", "z"),
    "bunny": ("bunny.obj", "y"),
    "mug": ("objects/mug.obj", "z"),
    "ball": ("soccerball.obj", "z"),
    "torus": ("torus/torus_textured.obj", "y"),
    "rock": ("random_urdfs/008/008.obj", "z"),
    "block": ("random_urdfs/003/003.obj", "z"),
}
LIGHT_DISTANCE_M = 15.0


@cache
def _mesh_bounds(path: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    vs = []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                vs.append([float(t) for t in line.split()[1:4]])
    a = np.asarray(vs)
    lo, hi = a.min(axis=0), a.max(axis=0)
    return (float(lo[0]), float(lo[1]), float(lo[2])), (float(hi[0]), float(hi[1]), float(hi[2]))


def _yaw(axis: tuple[float, float]) -> float:
    return math.atan2(axis[1], axis[0])


def _prism(radii: tuple[float, ...], radius: float, height: float) -> dict[str, Any]:
    """An extruded irregular polygon: vertices, indices and normals (flat faces)."""
    n = len(radii)
    ring = [
        (radius * f * math.cos(2 * math.pi * i / n), radius * f * math.sin(2 * math.pi * i / n))
        for i, f in enumerate(radii)
    ]
    h2 = height / 2
    verts: list[list[float]] = []
    norms: list[list[float]] = []
    idx: list[int] = []
    top0 = len(verts)
    verts.append([0.0, 0.0, h2])
    norms.append([0.0, 0.0, 1.0])
    for x, y in ring:
        verts.append([x, y, h2])
        norms.append([0.0, 0.0, 1.0])
    for i in range(n):
        idx += [top0, top0 + 1 + i, top0 + 1 + (i + 1) % n]
    for i in range(n):
        (x0, y0), (x1, y1) = ring[i], ring[(i + 1) % n]
        nx, ny = y1 - y0, -(x1 - x0)
        ln = math.hypot(nx, ny) or 1.0
        nrm = [nx / ln, ny / ln, 0.0]
        b = len(verts)
        verts += [[x0, y0, -h2], [x1, y1, -h2], [x1, y1, h2], [x0, y0, h2]]
        norms += [nrm] * 4
        idx += [b, b + 1, b + 2, b, b + 2, b + 3]
    return {"vertices": verts, "indices": idx, "normals": norms}


class OodRenderer:
    """A PyBullet client of its own that renders requests of the set."""

    def __init__(self, calibration: CameraCalibration | None = None) -> None:
        import pybullet_data

        self.cal = calibration if calibration is not None else CAMERA
        self.data = Path(pybullet_data.getDataPath())
        with quiet_c_stdout():
            self.client = p.connect(p.DIRECT)
        self._tmp = tempfile.TemporaryDirectory(prefix="swarmvlm-ood-")
        cal = self.cal
        x, y, z = cal.position
        self.view = p.computeViewMatrix(
            cameraEyePosition=[x, y, z],
            cameraTargetPosition=[x, y, 0.0],
            cameraUpVector=[0.0, 1.0, 0.0],
            physicsClientId=self.client,
        )
        self.projection = p.computeProjectionMatrixFOV(
            fov=cal.fov_v_deg,
            aspect=cal.width / cal.height,
            nearVal=cal.near,
            farVal=cal.far,
            physicsClientId=self.client,
        )

    # -- bodies ---------------------------------------------------------------------------
    def _body(self, vis: int, pos: list[float], yaw: float = 0.0, roll: float = 0.0) -> int:
        quat = p.getQuaternionFromEuler([roll, 0.0, yaw])
        return int(
            p.createMultiBody(
                0, -1, vis, basePosition=pos, baseOrientation=quat, physicsClientId=self.client
            )
        )

    def _box(self, half: list[float], rgb: RGB, pos: list[float], yaw: float = 0.0) -> int:
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=half, rgbaColor=[*rgb, 1.0], physicsClientId=self.client
        )
        return self._body(vis, pos, yaw)

    def _floor(self, req: Request, look: Look) -> None:
        c = self.client
        self._box([20.0, 20.0, 0.005], look.surround, [0.0, 0.0, -0.02])
        x0, x1, y0, y1 = req.arena
        w, h = x1 - x0, y1 - y0
        verts = [
            [-w / 2, -h / 2, 0.0],
            [w / 2, -h / 2, 0.0],
            [w / 2, h / 2, 0.0],
            [-w / 2, h / 2, 0.0],
        ]
        vis = p.createVisualShape(
            p.GEOM_MESH,
            vertices=verts,
            indices=[0, 1, 2, 0, 2, 3],
            uvs=[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
            normals=[[0.0, 0.0, 1.0]] * 4,
            rgbaColor=[1.0, 1.0, 1.0, 1.0] if look.floor_texture != "plain" else [*look.floor, 1],
            physicsClientId=c,
        )
        body = self._body(vis, [(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
        if look.floor_texture != "plain":
            tex = floor_texture(look.floor_texture, look.floor, (w, h), req.index)
            path = Path(self._tmp.name) / f"floor_{req.index}.png"
            Image.fromarray(tex).save(path)
            tid = p.loadTexture(str(path), physicsClientId=c)
            p.changeVisualShape(body, -1, textureUniqueId=tid, physicsClientId=c)
        if req.walls is not None:
            wh, wt = req.walls
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            for pos, half in (
                ([cx, y1 + wt / 2, wh / 2], [w / 2 + wt, wt / 2, wh / 2]),
                ([cx, y0 - wt / 2, wh / 2], [w / 2 + wt, wt / 2, wh / 2]),
                ([x1 + wt / 2, cy, wh / 2], [wt / 2, h / 2, wh / 2]),
                ([x0 - wt / 2, cy, wh / 2], [wt / 2, h / 2, wh / 2]),
            ):
                self._box(half, look.wall, pos)

    def _obstacle(self, o: Obstacle, rgb: RGB) -> int:
        c, rgba = self.client, [*rgb, 1.0]
        h, r, yaw = o.height, o.radius, _yaw(o.axis)
        if o.shape in ("pole", "bollard", "tank", "disc"):
            vis = p.createVisualShape(
                p.GEOM_CYLINDER, radius=r, length=h, rgbaColor=rgba, physicsClientId=c
            )
        elif o.shape == "sphere":
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=r, rgbaColor=rgba, physicsClientId=c)
        elif o.shape == "capsule":
            vis = p.createVisualShape(
                p.GEOM_CAPSULE, radius=r, length=h - 2 * r, rgbaColor=rgba, physicsClientId=c
            )
        elif o.shape == "prism":
            vis = p.createVisualShape(
                p.GEOM_MESH, rgbaColor=rgba, physicsClientId=c, **_prism(o.polygon, r, h)
            )
        else:
            vis = self._mesh(o, rgba)
        return self._body(vis, [o.centre[0], o.centre[1], h / 2], yaw)

    def _mesh(self, o: Obstacle, rgba: list[float]) -> int:
        file, up = MESHES[o.mesh]
        path = str(self.data / file)
        lo, hi = _mesh_bounds(path)
        ext = [max(b - a, 1e-6) for a, b in zip(lo, hi, strict=True)]
        mid = [(a + b) / 2 for a, b in zip(lo, hi, strict=True)]
        fx, fy, fz = 2 * o.half[0], 2 * o.half[1], o.height
        if up == "z":
            scale = [fx / ext[0], fy / ext[1], fz / ext[2]]
            quat = [0.0, 0.0, 0.0, 1.0]
        else:  # local y up: turn +90 deg about x (local y -> world z, local z -> world -y)
            scale = [fx / ext[0], fz / ext[1], fy / ext[2]]
            quat = list(p.getQuaternionFromEuler([math.pi / 2, 0.0, 0.0]))
        centre = [m * s for m, s in zip(mid, scale, strict=True)]
        rotated = p.multiplyTransforms([0, 0, 0], quat, centre, [0, 0, 0, 1])[0]
        return int(
            p.createVisualShape(
                p.GEOM_MESH,
                fileName=path,
                meshScale=scale,
                rgbaColor=rgba,
                visualFramePosition=[-v for v in rotated],
                visualFrameOrientation=quat,
                physicsClientId=self.client,
            )
        )

    def _flat(self, f: Flat, rgb: RGB) -> None:
        yaw = _yaw(f.axis)
        if f.kind == "cable":
            vis = p.createVisualShape(
                p.GEOM_CYLINDER,
                radius=f.half[1],
                length=2 * f.half[0],
                rgbaColor=[*rgb, 1.0],
                physicsClientId=self.client,
            )
            # the cylinder's axis is its z: roll it onto the floor, then turn it to ``axis``
            quat = p.getQuaternionFromEuler([0.0, math.pi / 2, yaw])
            p.createMultiBody(
                0, -1, vis, [f.centre[0], f.centre[1], f.half[1]], quat, physicsClientId=self.client
            )
        elif f.kind == "zone":  # an outline of four painted strips
            t = 0.05
            ca, sa = f.axis
            for du, dv, hu, hv in (
                (0, f.half[1], f.half[0], t),
                (0, -f.half[1], f.half[0], t),
                (f.half[0], 0, t, f.half[1]),
                (-f.half[0], 0, t, f.half[1]),
            ):
                x = f.centre[0] + ca * du - sa * dv
                y = f.centre[1] + sa * du + ca * dv
                self._box([hu, hv, f.height / 2], rgb, [x, y, f.height / 2], yaw)
        else:
            self._box([f.half[0], f.half[1], f.height / 2], rgb, [*f.centre, f.height / 2], yaw)

    def _robot(self, pose: tuple[float, float, float, float]) -> int:
        c = self.client
        quat = p.getQuaternionFromEuler([0.0, 0.0, math.atan2(pose[3], pose[2])])
        with quiet_c_stdout():
            body = int(
                p.loadURDF(
                    str(self.data / "husky" / "husky.urdf"),
                    [pose[0], pose[1], 0.0],
                    quat,
                    useFixedBase=True,
                    physicsClientId=c,
                )
            )
        lowest = min(
            p.getAABB(body, link, physicsClientId=c)[0][2]
            for link in range(-1, p.getNumJoints(body, physicsClientId=c))
        )
        p.resetBasePositionAndOrientation(
            body, [pose[0], pose[1], -lowest], quat, physicsClientId=c
        )
        return body

    def _drone(self, pose: tuple[float, float, float, float, float], rgb: RGB) -> int:
        c = self.client
        dark = [*rgb, 1.0]
        body_vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[0.08, 0.06, 0.03], rgbaColor=dark, physicsClientId=c
        )
        arm = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[0.12, 0.012, 0.008], rgbaColor=dark, physicsClientId=c
        )
        rotor = p.createVisualShape(
            p.GEOM_CYLINDER,
            radius=0.08,
            length=0.008,
            rgbaColor=[0.8, 0.8, 0.8, 1.0],
            physicsClientId=c,
        )
        links, pos, orn = [], [], []
        for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
            links.append(arm)
            pos.append([0.085 * sx, 0.085 * sy, 0.0])
            orn.append(p.getQuaternionFromEuler([0.0, 0.0, math.atan2(sy, sx)]))
            links.append(rotor)
            pos.append([0.17 * sx, 0.17 * sy, 0.02])
            orn.append([0.0, 0.0, 0.0, 1.0])
        n = len(links)
        quat = p.getQuaternionFromEuler([0.0, 0.0, math.atan2(pose[4], pose[3])])
        return int(
            p.createMultiBody(
                0,
                -1,
                body_vis,
                basePosition=list(pose[:3]),
                baseOrientation=quat,
                linkMasses=[0.0] * n,
                linkCollisionShapeIndices=[-1] * n,
                linkVisualShapeIndices=links,
                linkPositions=pos,
                linkOrientations=orn,
                linkInertialFramePositions=[[0.0, 0.0, 0.0]] * n,
                linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
                linkParentIndices=[0] * n,
                linkJointTypes=[p.JOINT_FIXED] * n,
                linkJointAxis=[[0.0, 0.0, 1.0]] * n,
                physicsClientId=c,
            )
        )

    # -- frames ---------------------------------------------------------------------------
    def _shot(self, look: Look) -> FrameU8:
        cal = self.cal
        result = p.getCameraImage(
            cal.width,
            cal.height,
            viewMatrix=self.view,
            projectionMatrix=self.projection,
            lightDirection=list(look.light_direction),
            lightColor=list(look.light_color),
            lightDistance=LIGHT_DISTANCE_M,
            shadow=int(look.shadow),
            lightAmbientCoeff=look.ambient,
            lightDiffuseCoeff=look.diffuse,
            lightSpecularCoeff=look.specular,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
        )
        w, h = int(result[0]), int(result[1])
        rgba = np.asarray(result[2], dtype=np.uint8).reshape(h, w, 4)
        return np.ascontiguousarray(rgba[:, :, :3])

    def render(self, req: Request, seed: int) -> list[FrameU8]:
        """The request's frames: one, or for a IV pair two, 1 s of motion apart."""
        c = self.client
        p.resetSimulation(physicsClientId=c)
        look = draw_look(seed, req)
        noise = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, req.index, 2])))
        self._floor(req, look)
        for f, rgb in zip(req.flats, look.flats, strict=True):
            self._flat(f, rgb)
        bodies = [
            self._obstacle(o, rgb) for o, rgb in zip(req.obstacles, look.obstacles, strict=True)
        ]
        robot = self._robot(req.robot)
        drone = self._drone(req.drone, look.drone)
        frames = [sensor(self._shot(look), look, noise)]
        if req.frames == 2:
            assert req.robot_to is not None and req.drone_to is not None
            for o, b in zip(req.obstacles, bodies, strict=True):
                if o.to is not None:
                    q = p.getQuaternionFromEuler([0.0, 0.0, _yaw(o.axis)])
                    p.resetBasePositionAndOrientation(
                        b, [o.to[0], o.to[1], o.height / 2], q, physicsClientId=c
                    )
            rz = p.getBasePositionAndOrientation(robot, physicsClientId=c)[0][2]
            rt = req.robot_to
            p.resetBasePositionAndOrientation(
                robot,
                [rt[0], rt[1], rz],
                p.getQuaternionFromEuler([0.0, 0.0, math.atan2(rt[3], rt[2])]),
                physicsClientId=c,
            )
            dt = req.drone_to
            p.resetBasePositionAndOrientation(
                drone,
                list(dt[:3]),
                p.getQuaternionFromEuler([0.0, 0.0, math.atan2(dt[4], dt[3])]),
                physicsClientId=c,
            )
            frames.append(sensor(self._shot(look), look, noise))
        return frames

    def close(self) -> None:
        if self.client >= 0:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:
                pass
            self.client = -1
        self._tmp.cleanup()

    def __enter__(self) -> OodRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

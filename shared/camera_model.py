"""The top-down camera's pinhole model: calibration, PyBullet matrices, pixel <-> world.

Pure numpy (no pybullet): the simulator's renderer (``sim/physics/camera.py``) and the perception
service share this one model, so a pixel the renderer drew and a pixel perception reads back
mean the same floor point.

Conventions
-----------
- World frame ENU [m]. The camera centre is ``position``; it looks straight down (-z).
  ``yaw`` rotates the image axes about world z: image right is world
  ``(cos yaw, sin yaw, 0)`` and image up is world ``(-sin yaw, cos yaw, 0)``. With the default
  ``yaw = 0`` image right is +x and image up is +y.
- Pixel coordinates ``uv = [u, v]`` are continuous, origin at the image's top-left corner,
  u to the right, v downward. Pixel ``(row j, column i)`` covers ``[i, i+1) x [j, j+1)``, so its
  centre is ``(i + 0.5, j + 0.5)`` and ``floor(uv)`` is the index of the pixel a point falls in;
  the image centre is ``(width / 2, height / 2)``.
- Field of view is vertical (PyBullet's ``computeProjectionMatrixFOV`` convention); pixels are
  square, so ``fx == fy``.

Pinhole equations (camera frame c: x = image right, y = image down, z = optical axis)::

    p_c = R_wc^T (p_w - t_w)
    u   = fx * x_c / z_c + cx,        v = fy * y_c / z_c + cy
    fy  = (height / 2) / tan(fov_v / 2),   fx = fy,   cx = width / 2,   cy = height / 2

which is exactly what PyBullet's view and projection matrices do, followed by the viewport map
``u = (x_ndc + 1) / 2 * width``, ``v = (1 - y_ndc) / 2 * height``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics and pose of the downward-looking camera (the project's default camera)."""

    # image width [px]
    width: int = 640
    # image height [px]
    height: int = 480
    # vertical field of view [deg]
    fov_v_deg: float = 60.0
    # camera centre [m; world frame], (3,)
    position: tuple[float, float, float] = (0.0, 0.0, 7.0)
    # rotation of the image axes about world z [rad]; 0 puts image right on +x, image up on +y
    yaw: float = 0.0
    # near clipping distance along the optical axis [m]
    near: float = 0.1
    # far clipping distance along the optical axis [m]
    far: float = 20.0

    def __post_init__(self) -> None:
        if not (isinstance(self.width, int) and isinstance(self.height, int)):
            raise TypeError(
                f"camera width and height must be whole pixels, got {self.width!r} x "
                f"{self.height!r}"
            )
        if self.width <= 0 or self.height <= 0:
            raise ValueError(
                f"camera width and height must be positive, got {self.width} x {self.height}"
            )
        if not (0.0 < self.fov_v_deg < 180.0):
            raise ValueError(
                f"vertical field of view must lie in (0, 180) deg, got {self.fov_v_deg}"
            )
        if len(self.position) != 3 or not all(math.isfinite(c) for c in self.position):
            raise ValueError(f"camera position must be 3 finite numbers [m], got {self.position}")
        if not math.isfinite(self.yaw):
            raise ValueError(f"camera yaw must be finite [rad], got {self.yaw}")
        if not (0.0 < self.near < self.far):
            raise ValueError(
                f"clipping planes must satisfy 0 < near < far, got near={self.near}, far={self.far}"
            )

    # -- derived quantities -------------------------------------------------------------------

    @property
    def aspect(self) -> float:
        """Width over height (dimensionless)."""
        return self.width / self.height

    def intrinsics(self) -> tuple[float, float, float, float]:
        """``(fx, fy, cx, cy)`` [px] of the pinhole model (see the module docstring)."""
        fy = 0.5 * self.height / math.tan(0.5 * math.radians(self.fov_v_deg))
        return fy, fy, 0.5 * self.width, 0.5 * self.height

    def rotation_wc(self) -> FloatArray:
        """Rotation (3, 3) camera to world; columns are image right, image down, optical axis."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        right = [c, s, 0.0]
        down = [s, -c, 0.0]
        forward = [0.0, 0.0, -1.0]
        return np.array([right, down, forward], dtype=np.float64).T

    # -- PyBullet matrices --------------------------------------------------------------------

    def view_matrix(self) -> list[float]:
        """16 floats, column-major: what ``pybullet.computeViewMatrix`` returns for this camera.

        Equivalent call: ``computeViewMatrix(position, position - (0, 0, 1), up)`` with
        ``up = (-sin yaw, cos yaw, 0)`` (gluLookAt: rows s, u, -f and translation -R t).
        """
        r_wc = self.rotation_wc()
        s = r_wc[:, 0]  # image right
        u = -r_wc[:, 1]  # image up
        f = r_wc[:, 2]  # forward
        eye = np.array(self.position, dtype=np.float64)
        m = np.eye(4)
        m[0, :3] = s
        m[1, :3] = u
        m[2, :3] = -f
        m[:3, 3] = [-s @ eye, -u @ eye, f @ eye]
        return [float(x) for x in m.T.reshape(16)]

    def projection_matrix(self) -> list[float]:
        """16 floats, column-major: what ``pybullet.computeProjectionMatrixFOV`` returns.

        Call: ``computeProjectionMatrixFOV(fov_v_deg, width / height, near, far)``.
        """
        y_scale = 1.0 / math.tan(0.5 * math.radians(self.fov_v_deg))
        x_scale = y_scale / self.aspect
        n, f = self.near, self.far
        m = np.zeros((4, 4))
        m[0, 0] = x_scale
        m[1, 1] = y_scale
        m[2, 2] = (n + f) / (n - f)
        m[2, 3] = 2.0 * f * n / (n - f)
        m[3, 2] = -1.0
        return [float(x) for x in m.T.reshape(16)]

    # -- pixel <-> world ----------------------------------------------------------------------

    def world_to_pixel(self, points_w: ArrayLike) -> FloatArray:
        """Pixel coordinates (N, 2) ``[u, v]`` of world points (N, 3) [m].

        Points on or behind the camera plane (z_c <= 0) have no image and come back as NaN.
        A single point of shape (3,) is accepted and returns shape (1, 2).
        """
        pts = np.atleast_2d(np.asarray(points_w, dtype=np.float64))
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points_w must have shape (N, 3), got {pts.shape}")
        fx, fy, cx, cy = self.intrinsics()
        p_c = (pts - np.array(self.position)) @ self.rotation_wc()  # = R^T (p - t) per row
        z = p_c[:, 2]
        uv = np.full((pts.shape[0], 2), np.nan)
        ok = z > 0.0
        uv[ok, 0] = fx * p_c[ok, 0] / z[ok] + cx
        uv[ok, 1] = fy * p_c[ok, 1] / z[ok] + cy
        return uv

    def pixel_to_floor(self, uv: ArrayLike, z: float = 0.0) -> FloatArray:
        """World xy (N, 2) [m] where the rays through pixels ``uv`` (N, 2) meet the plane ``z``.

        Rays that never reach the plane in front of the camera come back as NaN.
        """
        pix = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        if pix.ndim != 2 or pix.shape[1] != 2:
            raise ValueError(f"uv must have shape (N, 2), got {pix.shape}")
        fx, fy, cx, cy = self.intrinsics()
        rays_c = np.column_stack(
            [(pix[:, 0] - cx) / fx, (pix[:, 1] - cy) / fy, np.ones(pix.shape[0])]
        )
        rays_w = rays_c @ self.rotation_wc().T
        origin = np.array(self.position, dtype=np.float64)
        xy = np.full((pix.shape[0], 2), np.nan)
        dz = rays_w[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (z - origin[2]) / dz
        ok = np.isfinite(t) & (t > 0.0)
        xy[ok] = origin[:2] + t[ok, None] * rays_w[ok, :2]
        return xy

    def floor_extent(self, z: float = 0.0) -> tuple[float, float]:
        """``(width_m, height_m)`` [m] of the plane ``z`` the image covers (about 10.8 x 8.1)."""
        distance = self.position[2] - z
        if distance <= 0.0:
            raise ValueError(f"the plane z={z} m is not below the camera at {self.position[2]} m")
        fx, fy, _, _ = self.intrinsics()
        return self.width * distance / fx, self.height * distance / fy

"""How far an obstacle's lidar returns moved between two scans: a translation-only,
point-to-line registration of the new returns on the old ones (docs/DESIGN.md, "Moving
obstacles").

A cluster's returns come in beam order, so the old ones form a polyline that stands for the
obstacle's visible surface. Each new return ``q_i`` is matched to its nearest segment (unit
normal ``n_i``), and the shift ``s`` minimises the point-to-line residuals::

    s = argmin sum_i (n_i . (q_i - s - f_i))^2 = A^-1 sum_i n_i (n_i . (q_i - f_i)),
    A = sum_i n_i n_i^T,   cov(s) = sigma_r^2 A^-1

iterated from ``s = 0`` or from a guess (the shift the track's velocity predicts). Returns
whose foot falls beyond either end of the old polyline are left out: they are surface the old
scan did not see (a still obstacle shows another face as the robot drives by), not motion. A
face seen edge-on constrains the shift only along its normal; ``cov`` says so, and the track's
filter weighs the shift by it.

Why not the cluster's centre: a still obstacle's centre wanders by centimetres per scan as the
robot's viewpoint changes and the cluster gains or loses beams, which reads as speed; the
surface itself does not move.

Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.geometry import FloatArray


@dataclass(frozen=True)
class Registration:
    """The shift [m] (2,) with new ~ old + shift, its covariance (2, 2), and how many of the
    new returns it rests on."""

    shift: FloatArray
    cov: FloatArray
    inliers: int


# the shift's information gets this much isotropic regularisation, so an edge-on face gives
# a finite (large) variance along itself rather than a singular system [1/m^2 per return]
_REG = 1e-3
# tolerance on a foot's place along its end segment [m]
_END_TOL = 0.01


def register(
    old: FloatArray,
    new: FloatArray,
    gate_m: float,
    sigma_m: float,
    iterations: int = 8,
    min_points: int = 3,
    guess: FloatArray | None = None,
) -> Registration | None:
    """The translation taking the old returns (M, 2, beam order) onto the new ones (N, 2),
    from new returns within ``gate_m`` of the old polyline; None when fewer than
    ``min_points`` returns take part. ``sigma_m`` is a residual's standard deviation (both
    scans' range noise). ``guess``: where the iteration starts (the shift a track's velocity
    predicts), so that a large shift finds the right faces."""
    old = np.asarray(old, dtype=float).reshape(-1, 2)
    new = np.asarray(new, dtype=float).reshape(-1, 2)
    if len(old) < 2 or len(new) < min_points:
        return None
    a = old[:-1]
    ab = old[1:] - a
    length = np.linalg.norm(ab, axis=1)
    keep = length > 1e-6
    a, ab, length = a[keep], ab[keep], length[keep]
    if len(a) == 0:
        return None
    u = ab / length[:, None]
    normal = np.stack([-u[:, 1], u[:, 0]], axis=1)
    last = len(a) - 1
    idx = np.arange(len(new))
    shift = np.zeros(2) if guess is None else np.asarray(guess, dtype=float).copy()
    info = np.zeros((2, 2))
    used = 0
    for _ in range(iterations):
        q = new - shift
        rel = q[:, None, :] - a[None, :, :]
        along = np.einsum("nkj,kj->nk", rel, u)
        feet = a[None, :, :] + np.clip(along, 0.0, length[None, :])[:, :, None] * u[None, :, :]
        dist = np.linalg.norm(q[:, None, :] - feet, axis=2)
        k = np.argmin(dist, axis=1)
        t_k = along[idx, k]
        beyond = ((k == 0) & (t_k < -_END_TOL)) | ((k == last) & (t_k > length[k] + _END_TOL))
        inl = (dist[idx, k] < gate_m) & ~beyond
        used = int(inl.sum())
        if used < min_points:
            return None
        n = normal[k[inl]]
        r = np.einsum("nj,nj->n", q[inl] - feet[idx, k][inl], n)
        info = n.T @ n + _REG * np.eye(2)
        step = np.linalg.solve(info, n.T @ r)
        shift = shift + step
        if float(np.hypot(step[0], step[1])) < 1e-4:
            break
    cov: FloatArray = np.asarray(sigma_m**2 * np.linalg.inv(info), dtype=float)
    return Registration(shift, cov, used)

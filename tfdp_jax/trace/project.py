"""The paper's perspective projection of world points into a camera's image."""

from __future__ import annotations

import jax.numpy as jnp

from tfdp_jax.trace.camera import Camera
from tfdp_jax.trace.checks import check_shape

MIN_DEPTH = 1e-6
"""A point is in front of the camera (``valid``) when its depth exceeds this (metres)."""


def project(camera: Camera, points_w: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Projects world points into pixel coordinates.

    With T_cw = [[R, t], [0, 1]] and p_c = R p_w + t = (x, y, z):

        [ũ, ṽ, z̃]ᵀ = K [x, y, z]ᵀ,   (u, v) = (ũ / z̃, ṽ / z̃),   depth = z.

    (u, v) = (column, row), 0-based, pixel centres at integers. A point with depth <= 1e-6
    (behind or on the camera plane) is invalid; its ``uv`` is the finite but meaningless
    (ũ, ṽ) (divided by 1, never by ~0), so neither values nor gradients become NaN/inf.
    Points outside the image stay valid: their Gaussians still reach into the frame.

    The products are plain float32 sums (no matmul, so no TF32 rounding on GPU).

    Args:
      camera: the camera (unbatched; vmap over cameras if needed).
      points_w: float[..., 3] points in the world frame.

    Returns:
      uv: float32[..., 2]; depth: float32[...]; valid: bool[...].
    """
    check_shape("camera.K", camera.K, (3, 3))
    check_shape("camera.T_cw", camera.T_cw, (4, 4))
    points_w = jnp.asarray(points_w, jnp.float32)
    if points_w.ndim < 1 or points_w.shape[-1] != 3:
        raise ValueError(f"points_w must have shape [..., 3], got {points_w.shape}")
    R, t = camera.T_cw[:3, :3], camera.T_cw[:3, 3]
    p_c = jnp.sum(R * points_w[..., None, :], axis=-1) + t
    homogeneous = jnp.sum(camera.K * p_c[..., None, :], axis=-1)
    depth = p_c[..., 2]
    valid = depth > MIN_DEPTH
    safe_z = jnp.where(valid, homogeneous[..., 2], 1.0)
    uv = homogeneous[..., :2] / safe_z[..., None]
    return uv, depth, valid

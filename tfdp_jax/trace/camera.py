"""A pinhole camera as a pytree: intrinsics ``K`` and the world-to-camera pose ``T_cw``.

Conventions (OpenCV): the camera frame has x right, y down, z forward; a pixel is addressed as
(u, v) = (column, row), 0-based, with pixel centres at integers, so the image spans
u in [-0.5, width - 0.5] and v in [-0.5, height - 0.5]. A symmetric camera with vertical field of
view ``fovy`` therefore has

    fy = (height / 2) / tan(fovy / 2),   fx = fy,   cx = (width - 1) / 2,   cy = (height - 1) / 2.

``K`` and ``T_cw`` are pytree leaves (they can be traced, vmapped over, differentiated);
``height`` and ``width`` are static ints (they fix array shapes under ``jit``).
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from tfdp_jax.trace.checks import check_image_size, check_shape


def _normalize(v: jnp.ndarray) -> jnp.ndarray:
    return v / jnp.linalg.norm(v)


def _rotate(R: jnp.ndarray, v: jnp.ndarray) -> jnp.ndarray:
    """R @ v as a plain float32 sum (a GPU matmul may round to TF32)."""
    return jnp.sum(R * v, axis=-1)


def _pose(R_cw: jnp.ndarray, t_cw: jnp.ndarray) -> jnp.ndarray:
    """The 4x4 homogeneous transform [[R, t], [0, 0, 0, 1]]."""
    top = jnp.concatenate([R_cw, t_cw[:, None]], axis=1)
    return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]], top.dtype)], axis=0)


def _focal_from_fovy(fovy_deg: float, height: int) -> jnp.ndarray:
    return (height / 2.0) / jnp.tan(jnp.deg2rad(jnp.asarray(fovy_deg, jnp.float32)) / 2.0)


@struct.dataclass
class Camera:
    """A calibrated pinhole camera.

    Attributes:
      K: float32[3, 3] intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]].
      T_cw: float32[4, 4] world -> camera transform: p_c = R_cw p_w + t_cw (OpenCV camera axes).
      height: image rows (static).
      width: image columns (static).
    """

    K: jnp.ndarray
    T_cw: jnp.ndarray
    height: int = struct.field(pytree_node=False)
    width: int = struct.field(pytree_node=False)

    @classmethod
    def from_intrinsics(cls, fx, fy, cx, cy, T_cw, height: int, width: int) -> "Camera":
        """A camera from focal lengths and principal point in pixels (centres at integers).

        For a symmetric camera of vertical field of view fovy: fy = (height/2)/tan(fovy/2),
        cx = (width-1)/2, cy = (height-1)/2. ``T_cw`` is the 4x4 world -> camera transform
        (OpenCV axes), e.g. straight from a calibration.
        """
        check_image_size(height, width)
        T_cw = jnp.asarray(T_cw, jnp.float32)
        check_shape("T_cw", T_cw, (4, 4))
        zero, one = jnp.zeros((), jnp.float32), jnp.ones((), jnp.float32)
        fx, fy, cx, cy = (jnp.asarray(x, jnp.float32) for x in (fx, fy, cx, cy))
        K = jnp.stack([jnp.stack([fx, zero, cx]), jnp.stack([zero, fy, cy]),
                       jnp.stack([zero, zero, one])])
        return cls(K=K, T_cw=T_cw, height=int(height), width=int(width))

    @classmethod
    def look_at(cls, eye, target, up, fovy_deg: float, height: int, width: int) -> "Camera":
        """A symmetric camera at ``eye`` looking at ``target``, ``up`` pointing up in the image.

        Camera axes in world: z = normalize(target - eye) (forward), x = normalize(z x up)
        (right), y = z x x (down). R_cw has rows x, y, z and t_cw = -R_cw eye.
        ``fovy_deg`` is the vertical field of view in degrees. ``up`` must not be parallel to
        the viewing direction.
        """
        check_image_size(height, width)
        eye, target, up = (jnp.asarray(a, jnp.float32) for a in (eye, target, up))
        for name, a in (("eye", eye), ("target", target), ("up", up)):
            check_shape(name, a, (3,))
        forward = _normalize(target - eye)
        right = _normalize(jnp.cross(forward, up))
        down = jnp.cross(forward, right)
        R_cw = jnp.stack([right, down, forward])
        f = _focal_from_fovy(fovy_deg, height)
        return cls.from_intrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0,
                                   _pose(R_cw, -_rotate(R_cw, eye)), height, width)

    @classmethod
    def from_mujoco(cls, pos, xmat, fovy_deg, height: int, width: int) -> "Camera":
        """The camera MuJoCo renders, from ``cam_xpos[i]``, ``cam_xmat[i]`` and ``cam_fovy[i]``.

        MuJoCo's ``cam_xmat`` (3x3, or its 9 row-major entries) has as columns the camera's
        x (right), y (up) and z (backward: the camera looks along -z) axes in world. OpenCV axes
        are x right, y down, z forward, so R_wc = xmat @ diag(1, -1, -1), R_cw = R_wcᵀ and
        t_cw = -R_cw pos. ``fovy_deg`` is MuJoCo's vertical field of view in degrees; intrinsics
        as in ``look_at``. Jittable: ``pos``, ``xmat`` and ``fovy_deg`` may be traced.
        """
        check_image_size(height, width)
        pos = jnp.asarray(pos, jnp.float32)
        xmat = jnp.asarray(xmat, jnp.float32)
        check_shape("pos", pos, (3,))
        if xmat.shape not in ((3, 3), (9,)):
            raise ValueError(f"xmat must have shape (3, 3) or (9,), got {xmat.shape}")
        R_wc = xmat.reshape(3, 3) * jnp.array([1.0, -1.0, -1.0], jnp.float32)
        R_cw = R_wc.T
        f = _focal_from_fovy(fovy_deg, height)
        return cls.from_intrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0,
                                   _pose(R_cw, -_rotate(R_cw, pos)), height, width)

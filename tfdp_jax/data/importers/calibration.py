"""The global camera's calibration file (``CAMERA.json``), in the robot's base frame.

Two forms, both with OpenCV's conventions (camera x right, y down, z forward; pixel centres at
integers)::

    {"K": [[fx, s, cx], [0, fy, cy], [0, 0, 1]],
     "T_cw": [[r11, r12, r13, tx], ..., [0, 0, 0, 1]],      base frame -> camera frame
     "image_size": [width, height]}                          the images K was calibrated at

    {"K": ..., "rvec": [rx, ry, rz], "tvec": [tx, ty, tz], "image_size": [width, height]}

``rvec`` / ``tvec`` are what OpenCV's ``solvePnP`` or ``calibrateHandEye`` return for the same
base -> camera transform: p_c = R(rvec) p_base + tvec, with R(rvec) Rodrigues' rotation about
rvec / |rvec| by |rvec| radians. Units: metres, radians, pixels.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from tfdp_jax.data.episode import EpisodeFormatError, check_camera


@dataclasses.dataclass(frozen=True)
class Calibration:
    """K: float64[3, 3]; T_cw: float64[4, 4] base -> camera; image_size: (width, height)."""

    K: np.ndarray
    T_cw: np.ndarray
    image_size: tuple[int, int]


def rodrigues(rvec) -> np.ndarray:
    """float64[3, 3]: the rotation of the axis-angle vector ``rvec`` (angle |rvec| radians about
    rvec / |rvec|): R = I + sin(θ) [k]x + (1 - cos(θ)) [k]x², [k]x the cross-product matrix of
    the unit axis k (the identity for θ = 0)."""
    rvec = np.asarray(rvec, np.float64)
    theta = np.linalg.norm(rvec)
    if theta == 0.0:
        return np.eye(3)
    kx, ky, kz = rvec / theta
    cross = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + np.sin(theta) * cross + (1.0 - np.cos(theta)) * cross @ cross


def rescale_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """float64[3, 3]: ``K`` for images resized from (width, height) ``from_size`` to ``to_size``.

    With pixel centres at integers, pixel u spans [u - 1/2, u + 1/2], so a resize by
    s = new / old along an axis maps u to s (u + 1/2) - 1/2: fx, skew and cx scale by sx,
    fy and cy by sy, and the principal point also shifts by (s - 1) / 2.
    """
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    A = np.array([[sx, 0.0, (sx - 1.0) / 2.0], [0.0, sy, (sy - 1.0) / 2.0], [0.0, 0.0, 1.0]])
    return A @ np.asarray(K, np.float64)


def _matrix(path: str, raw: dict, field: str, shape: tuple[int, ...]) -> np.ndarray:
    if field not in raw:
        raise EpisodeFormatError(f"{path}: field '{field}' is missing")
    try:
        value = np.asarray(raw[field], np.float64)
    except (TypeError, ValueError):
        raise EpisodeFormatError(f"{path}: field '{field}' must be numbers of shape {shape}") from None
    if value.shape != shape:
        raise EpisodeFormatError(f"{path}: field '{field}' must have shape {shape}, got {value.shape}")
    if not np.all(np.isfinite(value)):
        raise EpisodeFormatError(f"{path}: field '{field}' contains NaN or inf")
    return value


def read_calibration(path: str) -> Calibration:
    """Reads and checks ``CAMERA.json`` (module docstring).

    Raises:
      EpisodeFormatError (a ValueError) naming the file and field: a missing or malformed field,
      a K that is not upper-triangular with positive focal lengths, a T_cw that is not rigid or
      is left-handed (det R = -1), both or neither of T_cw and rvec / tvec.
    """
    try:
        with open(path) as f:
            raw = json.load(f)
    except OSError as e:
        raise EpisodeFormatError(f"{path}: cannot read the calibration ({e.strerror})") from None
    except json.JSONDecodeError as e:
        raise EpisodeFormatError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(raw, dict):
        raise EpisodeFormatError(f"{path}: must hold a JSON object with K, T_cw (or rvec and "
                                 "tvec) and image_size")
    K = _matrix(path, raw, "K", (3, 3))
    has_pose, has_rvec = "T_cw" in raw, ("rvec" in raw or "tvec" in raw)
    if has_pose == has_rvec:
        raise EpisodeFormatError(f"{path}: give the camera pose either as field 'T_cw' (4x4) or "
                                 "as fields 'rvec' and 'tvec' (OpenCV), not both or neither")
    if has_pose:
        T_cw = _matrix(path, raw, "T_cw", (4, 4))
    else:
        T_cw = np.eye(4)
        T_cw[:3, :3] = rodrigues(_matrix(path, raw, "rvec", (3,)))
        T_cw[:3, 3] = _matrix(path, raw, "tvec", (3,))
    size = raw.get("image_size")
    if (not isinstance(size, list) or len(size) != 2
            or not all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in size)):
        raise EpisodeFormatError(f"{path}: field 'image_size' must be [width, height] in pixels "
                                 f"(positive integers), got {size!r}")
    check_camera(path, K, T_cw, fields=("K", "T_cw"))
    return Calibration(K=K, T_cw=T_cw, image_size=(size[0], size[1]))

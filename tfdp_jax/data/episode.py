"""The episode format on disk, and its validation at the boundary.

A dataset is a folder of ``episode_NNN.npz`` files plus ``meta.json``. Each episode holds

    global, side, wrist   uint8[T, H, W, 3]   the three cameras
    ee_pos                float[T, 3]         end-effector position, base frame, metres
    action                float[T, A]         absolute target (x, y, z) + grip in [0, 1]
    camera_K              float[3, 3]         global camera intrinsics (OpenCV)
    camera_T_cw           float[4, 4]         global camera world -> camera transform

Everything is checked when it is read and when it is written (a readable archive, shapes, dtypes,
finiteness, a rigid ``camera_T_cw`` with some ``ee_pos`` in front of the camera, an
upper-triangular ``camera_K`` with positive focal lengths); an error names the file, the field and
what was expected. Nothing downstream checks again. ``save_episode`` and ``save_meta`` are the one
writer of each file (simulated collection, the importers of users' datasets, the synthetic test
data): they validate, then write atomically.
"""

from __future__ import annotations

import json
import os
import re
import zipfile
import zlib

import numpy as np

from tfdp_jax.files import atomic_open, write_json
from tfdp_jax.trace.project import MIN_DEPTH

IMAGE_FIELDS = ("global", "side", "wrist")
EPISODE_FIELDS = IMAGE_FIELDS + ("ee_pos", "action", "camera_K", "camera_T_cw")
EPISODE_NAME = re.compile(r"^episode_(\d+)\.npz$")
"""The file name of episode NNN of a dataset folder (group 1: its number)."""
_RIGID_TOL = 1e-4


class EpisodeFormatError(ValueError):
    """An episode file or ``meta.json`` does not follow the episode format."""


def _fail(path: str, field: str, message: str) -> None:
    raise EpisodeFormatError(f"{path}: field '{field}' {message}")


def _require_shape(path, field, array, shape) -> None:
    """``shape`` may hold None for a free dimension."""
    ok = array.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, array.shape))
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        _fail(path, field, f"must have shape {want}, got {array.shape}")


def _require_finite_float(path, field, array) -> None:
    if not np.issubdtype(array.dtype, np.floating):
        _fail(path, field, f"must be a float array, got dtype {array.dtype}")
    if not np.all(np.isfinite(array)):
        _fail(path, field, "contains NaN or inf")


def check_camera(path: str, K: np.ndarray, T_cw: np.ndarray,
                 fields: tuple[str, str] = ("camera_K", "camera_T_cw")) -> None:
    """Rejects a ``K`` that is not upper-triangular with K[2, 2] = 1 and positive focal lengths,
    and a ``T_cw`` that is not a rigid transform with a proper rotation (det R = +1: a mirrored,
    left-handed frame is rejected). ``fields`` names the two arrays in the error message."""
    K_field, T_field = fields
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        _fail(path, K_field, f"must be upper-triangular with K[2, 2] = 1, got {K.tolist()}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        _fail(path, K_field, f"must have positive focal lengths, got fx={K[0, 0]}, fy={K[1, 1]}")
    R = T_cw[:3, :3].astype(np.float64)
    rigid = (np.allclose(R.T @ R, np.eye(3), atol=_RIGID_TOL)
             and abs(np.linalg.det(R) - 1.0) < _RIGID_TOL
             and np.array_equal(T_cw[3], np.array([0.0, 0.0, 0.0, 1.0], T_cw.dtype)))
    if not rigid:
        _fail(path, T_field, "must be a rigid transform [[R, t], [0, 0, 0, 1]] with R a "
              f"rotation (R^T R = I, det R = 1 within {_RIGID_TOL}), got {T_cw.tolist()}")


def validate_episode(path: str, episode: dict) -> dict[str, np.ndarray]:
    """Checks the arrays of one episode; returns them with float fields as float32.

    ``path`` is the file the episode comes from or goes to (for the error message).

    Raises:
      EpisodeFormatError (a ValueError) naming the file and the field on any violation.
    """
    missing = [f for f in EPISODE_FIELDS if f not in episode]
    if missing:
        _fail(path, missing[0], f"is missing (an episode needs {', '.join(EPISODE_FIELDS)})")
    episode = {f: np.asarray(episode[f]) for f in EPISODE_FIELDS}
    num_frames = episode["global"].shape[0] if episode["global"].ndim == 4 else None
    height, width = (episode["global"].shape[1:3] if num_frames is not None else (None, None))
    if not num_frames:
        _fail(path, "global", f"must have shape (T, H, W, 3) with T >= 1, got {episode['global'].shape}")
    for field in IMAGE_FIELDS:
        _require_shape(path, field, episode[field], (num_frames, height, width, 3))
        if episode[field].dtype != np.uint8:
            _fail(path, field, f"must be uint8, got dtype {episode[field].dtype}")
    _require_shape(path, "ee_pos", episode["ee_pos"], (num_frames, 3))
    _require_shape(path, "action", episode["action"], (num_frames, None))
    _require_shape(path, "camera_K", episode["camera_K"], (3, 3))
    _require_shape(path, "camera_T_cw", episode["camera_T_cw"], (4, 4))
    for field in ("ee_pos", "action", "camera_K", "camera_T_cw"):
        _require_finite_float(path, field, episode[field])
        episode[field] = episode[field].astype(np.float32)
    check_camera(path, episode["camera_K"], episode["camera_T_cw"])
    _check_trace_visible(path, episode["ee_pos"], episode["camera_T_cw"])
    return episode


def _check_trace_visible(path: str, ee_pos: np.ndarray, T_cw: np.ndarray) -> None:
    """At least one ee_pos in front of the global camera, or the episode has no trace at all."""
    depth = ee_pos.astype(np.float64) @ T_cw[2, :3].astype(np.float64) + float(T_cw[2, 3])
    if not np.any(depth > MIN_DEPTH):
        _fail(path, "camera_T_cw", f"puts every ee_pos behind the camera (depths {depth.min():.3f} "
              f"to {depth.max():.3f} m), so the episode has no trace: it must map the base frame "
              "to the camera (OpenCV axes, z forward); a camera-to-world pose must be inverted")


def read_episode(path: str) -> dict[str, np.ndarray]:
    """Reads and validates one ``episode_NNN.npz``; float fields come back as float32.

    Raises:
      EpisodeFormatError (a ValueError) naming the file and the field on any violation, or the
      file itself if it is not a readable archive (truncated or corrupt).
    """
    try:
        with np.load(path) as npz:
            episode = {f: npz[f] for f in EPISODE_FIELDS if f in npz.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as error:
        raise EpisodeFormatError(f"{path}: not a readable .npz archive (truncated or corrupt: "
                                 f"{type(error).__name__}: {error})") from None
    return validate_episode(path, episode)


def episode_paths(directory: str) -> list[str]:
    """The ``episode_NNN.npz`` files of a dataset folder, in episode-number order."""
    if not os.path.isdir(directory):
        raise EpisodeFormatError(f"{directory}: not a dataset folder")
    numbered = [(int(m.group(1)), name) for name in os.listdir(directory)
                if (m := EPISODE_NAME.match(name))]
    if not numbered:
        raise EpisodeFormatError(f"{directory}: no episode_NNN.npz files")
    return [os.path.join(directory, name) for _, name in sorted(numbered)]


def read_meta(directory: str) -> dict:
    """The dataset's ``meta.json`` (task, control rate, image size, action layout, counts)."""
    path = os.path.join(directory, "meta.json")
    if not os.path.isfile(path):
        raise EpisodeFormatError(f"{path}: missing (a dataset folder needs meta.json)")
    with open(path) as f:
        try:
            meta = json.load(f)
        except json.JSONDecodeError as e:
            raise EpisodeFormatError(f"{path}: not valid JSON ({e})") from None
    _check_meta(path, meta)
    return meta


def _check_meta(path: str, meta) -> None:
    """What a reader of ``meta.json`` relies on: a JSON object whose ``control_hz``, where given,
    is a positive number and whose ``action_layout``, where given, is a list of names."""
    if not isinstance(meta, dict):
        raise EpisodeFormatError(f"{path}: must hold a JSON object, got {type(meta).__name__}")
    hz = meta.get("control_hz")
    if hz is not None and not (isinstance(hz, (int, float)) and not isinstance(hz, bool) and hz > 0):
        raise EpisodeFormatError(f"{path}: field 'control_hz' must be a positive number, got {hz!r}")
    layout = meta.get("action_layout")
    if layout is not None and not (isinstance(layout, list) and all(isinstance(n, str) for n in layout)):
        raise EpisodeFormatError(f"{path}: field 'action_layout' must be a list of names, got {layout!r}")


def save_meta(directory: str, meta: dict) -> None:
    """Writes ``meta`` as the dataset's ``<directory>/meta.json`` atomically (a temporary file,
    then ``os.replace``), after the checks ``read_meta`` makes; a value JSON cannot hold fails
    before any file is touched."""
    path = os.path.join(directory, "meta.json")
    _check_meta(path, meta)
    try:
        write_json(path, meta)
    except TypeError as e:
        raise EpisodeFormatError(f"{path}: {e}") from None


def save_episode(path: str, episode: dict, compressed: bool = True) -> None:
    """Validates one episode (``validate_episode``) and writes it to ``path`` (.npz) atomically:
    a temporary file beside it, then ``os.replace``, so that a reader never sees half a file.

    ``compressed`` trades writing time for disk space (zlib); both read back the same.
    """
    arrays = validate_episode(path, episode)
    with atomic_open(path, "wb") as f:
        (np.savez_compressed if compressed else np.savez)(f, **arrays)

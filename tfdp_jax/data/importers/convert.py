"""A user's recorded episodes -> a dataset folder of the episode format (``data/episode.py``).

Per episode, from the source's own keys (``keys.py``'s column specs for the vectors):

    global, side, wrist   the three cameras' frames, area-resized to image_size x image_size
    ee_pos                float32[T, 3]: the ee-pos columns, base frame, metres
    action                float32[T, 4]: the action columns (x, y, z, grip); grip is mapped
                          from the source's (open, closed) values onto [0, 1] (0 open, 1 closed):
                          grip = (g - open) / (closed - open); a value mapping outside [0, 1]
                          (beyond 1e-6) is an error, since the range given is then wrong
    camera_K              float32[3, 3]: the calibration's K rescaled from its image size to the
                          resized images (``calibration.rescale_intrinsics``)
    camera_T_cw           float32[4, 4]: the calibration's base -> camera transform

The global camera's frames must have the calibration's image size. Every episode is validated and
written by ``save_episode`` (atomically) as ``episode_NNN.npz``; ``meta.json`` records the
source, the keys, the grip range, the calibration and the control rate.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Callable, Optional, Sequence

import numpy as np

from tfdp_jax.data.episode import episode_paths, save_episode, save_meta
from tfdp_jax.data.importers.calibration import Calibration, rescale_intrinsics
from tfdp_jax.data.importers.keys import Columns, gather
from tfdp_jax.data.importers.source import SourceEpisode, SourceFormatError

ACTION_LAYOUT = ("x", "y", "z", "grip")
_GRIP_SLACK = 1e-6


@dataclasses.dataclass(frozen=True)
class FieldMap:
    """Which source keys make which episode fields.

    Attributes:
      global_key, side_key, wrist_key: the three cameras' keys.
      ee_pos: column spec of the end-effector position (3 columns).
      action: column spec of the action (4 columns: x, y, z, grip).
      grip_range: the source's grip values for (fully open, fully closed).
    """

    global_key: str
    side_key: str
    wrist_key: str
    ee_pos: tuple[Columns, ...]
    action: tuple[Columns, ...]
    grip_range: tuple[float, float] = (0.0, 1.0)

    def __post_init__(self):
        if self.grip_range[0] == self.grip_range[1]:
            raise ValueError(f"the grip range's open and closed values must differ, got {self.grip_range}")


def convert_episode(source: SourceEpisode, fields: FieldMap, calibration: Calibration,
                    calibration_path: str, image_size: int) -> dict[str, np.ndarray]:
    """The arrays of one episode of the format from one source episode (module docstring)."""
    where = source.where
    ee_pos = gather(fields.ee_pos, source.vector, where)
    if ee_pos.shape[1] != 3:
        raise SourceFormatError(f"{where}: the ee-pos columns {', '.join(map(str, fields.ee_pos))} "
                                f"must be 3 (x, y, z), got {ee_pos.shape[1]}")
    action = gather(fields.action, source.vector, where)
    if action.shape[1] != len(ACTION_LAYOUT):
        raise SourceFormatError(f"{where}: the action columns {', '.join(map(str, fields.action))} "
                                f"must be 4 (x, y, z, grip), got {action.shape[1]}")
    num_frames = ee_pos.shape[0]
    if action.shape[0] != num_frames:
        raise SourceFormatError(f"{where}: the action has {action.shape[0]} frames, the ee-pos "
                                f"{num_frames}")
    for name, values in (("ee-pos", ee_pos), ("action", action)):
        if not np.all(np.isfinite(values)):
            raise SourceFormatError(f"{where}: the {name} columns contain NaN or inf")
    open_value, closed_value = fields.grip_range
    grip = (action[:, 3] - open_value) / (closed_value - open_value)
    if np.any(grip < -_GRIP_SLACK) or np.any(grip > 1 + _GRIP_SLACK):
        raise SourceFormatError(
            f"{where}: grip column {fields.action[-1]} spans [{action[:, 3].min():g}, "
            f"{action[:, 3].max():g}], outside the grip range (open {open_value:g}, closed "
            f"{closed_value:g}); give the source's open and closed values (--grip-open, --grip-closed)")
    action[:, 3] = np.clip(grip, 0.0, 1.0)

    size = source.frame_size(fields.global_key)
    if size != calibration.image_size:
        raise SourceFormatError(
            f"{where}: camera '{fields.global_key}' has frames of {size[0]} x {size[1]} pixels but "
            f"{calibration_path} field 'image_size' is {list(calibration.image_size)}: calibrate "
            "the global camera at the resolution it was recorded at")
    episode = {}
    for field, key in (("global", fields.global_key), ("side", fields.side_key),
                       ("wrist", fields.wrist_key)):
        frames = source.frames(key, image_size, image_size)
        if frames.shape[0] != num_frames:
            raise SourceFormatError(f"{where}: camera '{key}' has {frames.shape[0]} frames, the "
                                    f"ee-pos {num_frames}")
        episode[field] = frames
    episode.update(
        ee_pos=ee_pos.astype(np.float32),
        action=action.astype(np.float32),
        camera_K=rescale_intrinsics(calibration.K, calibration.image_size,
                                    (image_size, image_size)).astype(np.float32),
        camera_T_cw=calibration.T_cw.astype(np.float32),
    )
    return episode


def import_episodes(episodes: Sequence[SourceEpisode], out_dir: str, fields: FieldMap,
                    calibration: Calibration, calibration_path: str, image_size: int = 128,
                    source: Optional[dict] = None, control_hz: Optional[float] = None,
                    progress: Optional[Callable[[int, int], None]] = None) -> dict:
    """Converts and writes every episode into ``out_dir`` (created; it must hold no episodes).

    Args:
      episodes: the source episodes, in order (``episode_000.npz`` is the first).
      out_dir: the dataset folder to write.
      fields, calibration, calibration_path, image_size: as for ``convert_episode``.
      source: what the data came from (format, path), recorded in ``meta.json``.
      control_hz: the recording's frame rate, if known.
      progress: called with (episodes written, episodes) after each one.

    Returns:
      The ``meta.json`` contents.
    """
    if not episodes:
        raise SourceFormatError(f"{(source or {}).get('path', 'the source')}: holds no episode")
    if image_size < 1:
        raise ValueError(f"image_size must be positive, got {image_size}")
    os.makedirs(out_dir, exist_ok=True)
    try:
        existing = episode_paths(out_dir)
    except ValueError:
        existing = []
    if existing:
        raise ValueError(f"{out_dir}: already holds episodes ({os.path.basename(existing[0])}, ...); "
                         "import into an empty folder")
    lengths = []
    for i, episode in enumerate(episodes):
        arrays = convert_episode(episode, fields, calibration, calibration_path, image_size)
        save_episode(os.path.join(out_dir, f"episode_{i:03d}.npz"), arrays)
        lengths.append(int(arrays["ee_pos"].shape[0]))
        if progress is not None:
            progress(i + 1, len(episodes))
    meta = dict(
        task=None,
        source=source or {},
        control_hz=control_hz,
        image_size=[image_size, image_size],
        action_layout=list(ACTION_LAYOUT),
        cameras=["global", "side", "wrist"],
        keys=dict(global_key=fields.global_key, side_key=fields.side_key, wrist_key=fields.wrist_key,
                  ee_pos=",".join(map(str, fields.ee_pos)), action=",".join(map(str, fields.action))),
        grip_range=dict(open=fields.grip_range[0], closed=fields.grip_range[1]),
        calibration=dict(file=os.path.abspath(calibration_path), K=calibration.K.tolist(),
                         T_cw=calibration.T_cw.tolist(), image_size=list(calibration.image_size)),
        episodes=len(lengths),
        frames=lengths,
    )
    save_meta(out_dir, meta)
    return meta

"""A dataset on the device: every episode's frames concatenated into flat per-frame arrays.

Design decision: the trace image and the trace-focused global image of frame t are deterministic
functions of the episode up to t (open loop, as the paper trains), so they are rendered ONCE here
(one jitted ``lax.scan`` per episode, all episodes padded to one length so it compiles once) and
stored as uint8 beside the camera images, instead of being re-rendered for every sampled window.
This costs two more image streams of memory and makes a training step's input a pure gather.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
from flax import struct

from tfdp_jax.data.episode import IMAGE_FIELDS, EpisodeFormatError, episode_paths, read_episode, read_meta
from tfdp_jax.data.render import TraceRendering, render_episode_views
from tfdp_jax.trace import Camera

"""The image streams a Dataset holds: the three cameras and the two rendered trace views."""


@struct.dataclass
class Dataset:
    """N frames of E episodes, device-resident.

    Attributes:
      images: {'global', 'side', 'wrist', 'trace', 'focused_global'} -> uint8[N, H, W, 3].
      ee_pos: float32[N, 3] end-effector positions (base frame, metres).
      action: float32[N, A] absolute targets + grip.
      episode_start: int32[N] index of the first frame of each frame's episode.
      episode_end: int32[N] one past the last frame of each frame's episode.
      camera_K: float32[E, 3, 3] each episode's global camera intrinsics.
      camera_T_cw: float32[E, 4, 4] each episode's global camera pose.
      episode_bounds: int32[E, 2] (start, end) of each episode.
    """

    images: dict[str, jax.Array]
    ee_pos: jax.Array
    action: jax.Array
    episode_start: jax.Array
    episode_end: jax.Array
    camera_K: jax.Array
    camera_T_cw: jax.Array
    episode_bounds: jax.Array

    @property
    def num_frames(self) -> int:
        return self.ee_pos.shape[0]

    @property
    def num_episodes(self) -> int:
        return self.episode_bounds.shape[0]

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of every image stream."""
        return tuple(self.images["global"].shape[1:3])

    @property
    def action_dim(self) -> int:
        return self.action.shape[1]

    def camera(self, episode: int) -> Camera:
        """The global camera of one episode."""
        height, width = self.image_size
        return Camera(K=self.camera_K[episode], T_cw=self.camera_T_cw[episode],
                      height=height, width=width)


@functools.partial(jax.jit, static_argnames=("height", "width", "rendering"))
def _render_padded_episode(K, T_cw, ee_pos, global_images, *, height, width, rendering):
    camera = Camera(K=K, T_cw=T_cw, height=height, width=width)
    return render_episode_views(camera, ee_pos, global_images, rendering)


def _pad_frames(array: np.ndarray, length: int) -> np.ndarray:
    """Repeats the last frame up to ``length`` frames (padding is rendered, then dropped)."""
    pad = [(0, length - array.shape[0])] + [(0, 0)] * (array.ndim - 1)
    return np.pad(array, pad, mode="edge")


def _check_consistent(episodes: list[dict], paths: list[str], meta: dict, meta_path: str) -> None:
    first = episodes[0]
    image_shape = first["global"].shape[1:]
    action_dim = first["action"].shape[1]
    for path, episode in zip(paths, episodes):
        if episode["global"].shape[1:] != image_shape:
            raise EpisodeFormatError(
                f"{path}: field 'global' must have frames of shape {image_shape} like "
                f"{paths[0]}, got {episode['global'].shape[1:]}")
        if episode["action"].shape[1] != action_dim:
            raise EpisodeFormatError(
                f"{path}: field 'action' must have shape (T, {action_dim}) like {paths[0]}, "
                f"got {episode['action'].shape}")
    size = meta.get("image_size")
    if size is not None:
        expected = [size, size] if isinstance(size, int) else list(size)
        if expected != list(image_shape[:2]):
            raise EpisodeFormatError(
                f"{meta_path}: field 'image_size' says {size} but the episodes' images are "
                f"{image_shape[0]} x {image_shape[1]}")


def load_dataset(directory: str, rendering: TraceRendering = TraceRendering(),
                 min_frames: int = 1) -> Dataset:
    """Reads, validates and uploads a dataset folder, rendering the trace views of every frame.

    Args:
      directory: a folder of ``episode_NNN.npz`` files and ``meta.json`` (see ``episode.py``).
      rendering: how the trace image and the focused global image are rendered; it must match
        the policy's (``PolicyConfig.rendering``).
      min_frames: the fewest frames an episode may have (a policy's observation window,
        ``PolicyConfig.obs_steps``: a shorter episode has no window of real observations).

    Raises:
      EpisodeFormatError (a ValueError) naming the file and the field on any violation.
    """
    paths = episode_paths(directory)
    meta = read_meta(directory)
    episodes = [read_episode(path) for path in paths]
    for path, episode in zip(paths, episodes):
        if episode["ee_pos"].shape[0] < min_frames:
            raise EpisodeFormatError(
                f"{path}: has {episode['ee_pos'].shape[0]} frames, fewer than the policy's "
                f"observation window of {min_frames} (drop the episode or shorten n_obs_steps)")
    _check_consistent(episodes, paths, meta, f"{directory}/meta.json")

    height, width = episodes[0]["global"].shape[1:3]
    lengths = np.array([e["ee_pos"].shape[0] for e in episodes])
    longest = int(lengths.max())
    traces, focused = [], []
    for episode, length in zip(episodes, lengths):
        trace, focus = _render_padded_episode(
            episode["camera_K"], episode["camera_T_cw"], _pad_frames(episode["ee_pos"], longest),
            _pad_frames(episode["global"], longest), height=height, width=width,
            rendering=rendering)
        traces.append(np.asarray(trace[:length]))
        focused.append(np.asarray(focus[:length]))

    ends = np.cumsum(lengths)
    starts = ends - lengths
    images = {field: np.concatenate([e[field] for e in episodes]) for field in IMAGE_FIELDS}
    images["trace"] = np.concatenate(traces)
    images["focused_global"] = np.concatenate(focused)
    return jax.device_put(Dataset(
        images=images,
        ee_pos=np.concatenate([e["ee_pos"] for e in episodes]),
        action=np.concatenate([e["action"] for e in episodes]),
        episode_start=np.repeat(starts, lengths).astype(np.int32),
        episode_end=np.repeat(ends, lengths).astype(np.int32),
        camera_K=np.stack([e["camera_K"] for e in episodes]),
        camera_T_cw=np.stack([e["camera_T_cw"] for e in episodes]),
        episode_bounds=np.stack([starts, ends], axis=1).astype(np.int32),
    ))

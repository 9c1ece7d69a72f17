"""Episode files -> device-resident arrays (with the trace views rendered once), and jitted windows."""

from tfdp_jax.data.augment import center_crop, crop, crop_shape, random_crop, random_crop_offsets
from tfdp_jax.data.dataset import Dataset, load_dataset
from tfdp_jax.data.episode import (EPISODE_FIELDS, EpisodeFormatError, read_episode, read_meta,
                                   save_episode, save_meta)
from tfdp_jax.data.render import TraceRendering, add_trace_point, render_episode_views, render_views
from tfdp_jax.data.window import sample_window, sample_windows, window_indices

__all__ = [
    "center_crop", "crop", "crop_shape", "random_crop", "random_crop_offsets",
    "Dataset", "EPISODE_FIELDS", "EpisodeFormatError", "TraceRendering",
    "add_trace_point", "load_dataset", "read_episode", "read_meta", "render_episode_views",
    "render_views", "sample_window", "sample_windows", "save_episode", "save_meta", "window_indices",
]

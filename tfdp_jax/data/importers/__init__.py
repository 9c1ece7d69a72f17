"""Users' recorded demonstrations -> the episode format: LeRobot (v2.x, v3.0), Diffusion Policy's
zarr replay buffer and robomimic HDF5, plus the global camera's calibration file.

Each format has a reader returning source episodes (``source.py``); ``convert.import_episodes``
maps their keys onto the format's fields, resizes, checks and writes; ``preview.trace_preview``
draws the projected trace. The format libraries (pyarrow, av, zarr, h5py: the ``import`` extra)
are imported only by the reader that needs them.
"""

from tfdp_jax.data.importers.calibration import Calibration, read_calibration, rescale_intrinsics, rodrigues
from tfdp_jax.data.importers.convert import ACTION_LAYOUT, FieldMap, convert_episode, import_episodes
from tfdp_jax.data.importers.keys import Columns, parse_columns
from tfdp_jax.data.importers.lerobot import LeRobotDataset
from tfdp_jax.data.importers.preview import trace_preview
from tfdp_jax.data.importers.resize import resize_image, resize_image_jax
from tfdp_jax.data.importers.robomimic import read_robomimic
from tfdp_jax.data.importers.source import ArrayEpisode, SourceFormatError
from tfdp_jax.data.importers.zarr_buffer import read_zarr_buffer

__all__ = [
    "ACTION_LAYOUT", "ArrayEpisode", "Calibration", "Columns", "FieldMap", "LeRobotDataset",
    "SourceFormatError", "convert_episode", "import_episodes", "parse_columns", "read_calibration",
    "read_robomimic", "read_zarr_buffer", "rescale_intrinsics", "resize_image", "resize_image_jax",
    "rodrigues", "trace_preview",
]

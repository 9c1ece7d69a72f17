"""LeRobot datasets in a local folder, codebase versions v2.0 / v2.1 and v3.0.

Both versions describe themselves in ``meta/info.json``: ``codebase_version``, ``fps``,
``features`` (name -> dtype, shape, names; a camera has dtype ``video`` and names such as
["height", "width", "channels"] giving the meaning of its shape's axes), and the path templates
``data_path`` and ``video_path``. Per-frame values are parquet columns (a vector feature is a list
column; columns ``episode_index``, ``frame_index`` and ``timestamp``, seconds from the episode's
start, are always there). A camera is dtype ``video`` (MP4 files, below) or ``image`` (a parquet
column of encoded images, structs with the image file's ``bytes``).

- v3.0: a parquet file holds many episodes' frames; ``meta/episodes/*/*.parquet`` has a row per
  episode with ``episode_index``, ``data/chunk_index``, ``data/file_index`` and, per camera
  ``K``, ``videos/K/chunk_index``, ``videos/K/file_index`` and ``videos/K/from_timestamp``: a
  video holds consecutive episodes, and frame k of an episode is at ``from_timestamp + timestamp_k``
  in its file. Templates: ``data_path`` takes chunk_index, file_index; ``video_path`` also
  video_key.
- v2.x: one parquet file and one MP4 per camera and episode; ``meta/episodes.jsonl`` lists the
  episodes; episode e lies in chunk e // ``chunks_size``; templates take episode_chunk,
  episode_index (and video_key); frame k is at ``timestamp_k`` of its own video.

Each requested frame must have a decoded frame within a quarter of a frame period
(0.25 / fps) of its time.
"""

from __future__ import annotations

import glob
import json
import math
import os

import numpy as np

from tfdp_jax.data.importers.resize import resize_image
from tfdp_jax.data.importers.source import SourceFormatError
from tfdp_jax.data.importers.video import decode_frames, decode_image

_TOLERANCE_FRAMES = 0.25


def _read_parquet(path: str):
    import pyarrow.parquet as pq

    if not os.path.isfile(path):
        raise SourceFormatError(f"{path}: missing (a LeRobot data file the episode list names)")
    return pq.read_table(path)


class LeRobotDataset:
    """The episodes of the LeRobot dataset in the folder ``root`` (module docstring)."""

    def __init__(self, root: str):
        self.root = root
        self.info_path = os.path.join(root, "meta", "info.json")
        if not os.path.isfile(self.info_path):
            raise SourceFormatError(f"{self.info_path}: missing (a LeRobot dataset describes "
                                    "itself in meta/info.json)")
        with open(self.info_path) as f:
            try:
                info = json.load(f)
            except json.JSONDecodeError as e:
                raise SourceFormatError(f"{self.info_path}: not valid JSON ({e})") from None
        for field in ("codebase_version", "fps", "features", "data_path"):
            if field not in info:
                raise SourceFormatError(f"{self.info_path}: field '{field}' is missing")
        self.version = str(info["codebase_version"])
        if not self.version.startswith(("v2.", "v3.")):
            raise SourceFormatError(f"{self.info_path}: field 'codebase_version' is "
                                    f"{self.version!r}; versions v2.x and v3.x are read")
        self.info, self.fps, self.features = info, float(info["fps"]), info["features"]
        self._table_path, self._table = None, None
        self.rows = self._episode_rows()

    def _episode_rows(self) -> list[dict]:
        if self.version.startswith("v3."):
            files = sorted(glob.glob(os.path.join(self.root, "meta", "episodes", "*", "*.parquet")))
            if not files:
                raise SourceFormatError(f"{os.path.join(self.root, 'meta', 'episodes')}: no "
                                        "episode parquet files (a v3 dataset lists its episodes there)")
            rows = [row for path in files for row in _read_parquet(path).to_pylist()]
        else:
            path = os.path.join(self.root, "meta", "episodes.jsonl")
            if not os.path.isfile(path):
                raise SourceFormatError(f"{path}: missing (a v2 dataset lists its episodes there)")
            with open(path) as f:
                rows = [json.loads(line) for line in f if line.strip()]
            chunk = int(self.info.get("chunks_size", 1000))
            for row in rows:
                row["episode_chunk"] = row["episode_index"] // chunk
        return sorted(rows, key=lambda row: row["episode_index"])

    def table(self, path: str):
        """The parquet table at ``path`` (the last one read is kept: episodes share files)."""
        if path != self._table_path:
            self._table, self._table_path = _read_parquet(path), path
        return self._table

    def feature(self, key: str, camera: bool) -> dict:
        """``info.json``'s description of ``key``: a camera (dtype video or image) or a vector."""
        feature = self.features.get(key)
        kind = "camera (dtype video or image)" if camera else "per-frame vector"
        if feature is None:
            raise SourceFormatError(f"{self.info_path}: feature '{key}' is missing; there are "
                                    f"{', '.join(sorted(self.features))}")
        dtype = feature.get("dtype")
        if camera and dtype not in ("video", "image"):
            raise SourceFormatError(f"{self.info_path}: feature '{key}' must be a {kind}, its "
                                    f"dtype is {dtype!r}")
        if not camera and dtype in ("video", "image", "string"):
            raise SourceFormatError(f"{self.info_path}: feature '{key}' must be a {kind}, its "
                                    f"dtype is {dtype!r}")
        return feature

    def episodes(self) -> list["LeRobotEpisode"]:
        return [LeRobotEpisode(self, row) for row in self.rows]


class LeRobotEpisode:
    """One episode of a ``LeRobotDataset`` (the source-episode protocol of ``source.py``)."""

    def __init__(self, dataset: LeRobotDataset, row: dict):
        self.dataset, self.row = dataset, row
        self.index = int(row["episode_index"])
        self.where = f"{dataset.root} episode {self.index}"
        self._frames = None

    def _template_fields(self, prefix: str) -> dict:
        row = self.row
        if self.dataset.version.startswith("v3."):
            try:
                return dict(chunk_index=row[f"{prefix}/chunk_index"], file_index=row[f"{prefix}/file_index"])
            except KeyError as e:
                raise SourceFormatError(f"{self.dataset.root}/meta/episodes: column {e} is missing "
                                        f"for episode {self.index}") from None
        return dict(episode_chunk=row["episode_chunk"], episode_index=self.index)

    def _frames_table(self):
        """(the data file, this episode's rows of it in frame order), read once."""
        import pyarrow.compute as pc

        if self._frames is not None:
            return self._frames
        path = os.path.join(self.dataset.root,
                            self.dataset.info["data_path"].format(**self._template_fields("data")))
        table = self.dataset.table(path)
        for column in ("episode_index", "frame_index", "timestamp"):
            if column not in table.column_names:
                raise SourceFormatError(f"{path}: column '{column}' is missing")
        mine = table.filter(pc.equal(table["episode_index"], self.index)).sort_by("frame_index")
        if mine.num_rows == 0:
            raise SourceFormatError(f"{path}: holds no frame of episode {self.index}")
        self._frames = path, mine
        return self._frames

    def vector(self, key: str) -> np.ndarray:
        import pyarrow as pa

        feature = self.dataset.feature(key, camera=False)
        path, table = self._frames_table()
        if key not in table.column_names:
            raise SourceFormatError(f"{path}: column '{key}' is missing")
        column = table[key].combine_chunks()
        if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type) or pa.types.is_large_list(column.type):
            values = column.flatten().to_numpy(zero_copy_only=False).reshape(len(column), -1)
        else:
            values = column.to_numpy(zero_copy_only=False)[:, None]
        width = math.prod(feature.get("shape", [values.shape[1]]))
        if values.shape[1] != width:
            raise SourceFormatError(f"{path}: column '{key}' has {values.shape[1]} values a frame "
                                    f"but meta/info.json gives it shape {feature.get('shape')}")
        return values

    def frame_size(self, key: str) -> tuple[int, int]:
        feature = self.dataset.feature(key, camera=True)
        shape, names = feature.get("shape"), feature.get("names")
        if (not isinstance(shape, list) or not isinstance(names, list) or len(shape) != len(names)
                or "height" not in names or "width" not in names):
            raise SourceFormatError(
                f"{self.dataset.info_path}: feature '{key}' needs 'shape' and 'names' naming its "
                f"'height' and 'width' axes, got shape {shape} and names {names}")
        return int(shape[names.index("width")]), int(shape[names.index("height")])

    def frames(self, key: str, height: int, width: int) -> np.ndarray:
        size = self.frame_size(key)
        if self.dataset.features[key]["dtype"] == "image":
            return self._parquet_images(key, size, height, width)
        template = self.dataset.info.get("video_path")
        if template is None:
            raise SourceFormatError(f"{self.dataset.info_path}: field 'video_path' is missing")
        fields = self._template_fields(f"videos/{key}")
        path = os.path.join(self.dataset.root, template.format(video_key=key, **fields))
        start = 0.0
        if self.dataset.version.startswith("v3."):
            column = f"videos/{key}/from_timestamp"
            if column not in self.row:
                raise SourceFormatError(f"{self.dataset.root}/meta/episodes: column '{column}' is "
                                        f"missing for episode {self.index}")
            start = float(self.row[column])
        _, table = self._frames_table()
        times = start + table["timestamp"].to_numpy().astype(np.float64)
        if not os.path.isfile(path):
            raise SourceFormatError(f"{path}: missing (the video of '{key}' for episode {self.index})")
        return decode_frames(path, times, _TOLERANCE_FRAMES / self.dataset.fps, height, width,
                             expect_size=size)

    def _parquet_images(self, key: str, size: tuple[int, int], height: int, width: int) -> np.ndarray:
        path, table = self._frames_table()
        if key not in table.column_names:
            raise SourceFormatError(f"{path}: column '{key}' is missing")
        frames = []
        for k, value in enumerate(table[key].to_pylist()):
            where = f"{path}: column '{key}', frame {k} of episode {self.index}"
            if not isinstance(value, dict) or not value.get("bytes"):
                raise SourceFormatError(f"{where} must hold the encoded image's bytes")
            image = decode_image(value["bytes"], where)
            if (image.shape[1], image.shape[0]) != size:
                raise SourceFormatError(f"{where} is {image.shape[1]} x {image.shape[0]} pixels but "
                                        f"meta/info.json says {size[0]} x {size[1]}")
            frames.append(resize_image(image, height, width))
        return np.stack(frames)

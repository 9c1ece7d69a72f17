"""Camera frames decoded with PyAV (FFmpeg): an MP4's frames at given times, or one encoded image.

A frame's time is its presentation timestamp times the stream's time base (seconds). For each
requested time the decoder returns the frame nearest to it, which must lie within ``tolerance``
seconds; it seeks to the key frame before the first time and stops after the last, so an
episode in the middle of a long video costs only its own frames (plus a group of pictures).
"""

from __future__ import annotations

import io

import numpy as np

from tfdp_jax.data.importers.resize import resize_image
from tfdp_jax.data.importers.source import SourceFormatError


def decode_frames(path: str, times: np.ndarray, tolerance: float, height: int, width: int,
                  expect_size: tuple[int, int] | None = None) -> np.ndarray:
    """uint8[len(times), height, width, 3]: the RGB frames of ``path`` nearest to ``times``
    (seconds, increasing), each area-resized.

    ``expect_size`` (width, height), if given, is the size the video's frames must have.
    """
    import av

    times = np.asarray(times, np.float64)
    try:
        container = av.open(path)
    except (OSError, av.error.FFmpegError) as e:
        raise SourceFormatError(f"{path}: cannot open the video ({e})") from None
    with container:
        if not container.streams.video:
            raise SourceFormatError(f"{path}: holds no video stream")
        stream = container.streams.video[0]
        if expect_size is not None and (stream.codec_context.width, stream.codec_context.height) != tuple(expect_size):
            raise SourceFormatError(
                f"{path}: frames are {stream.codec_context.width} x {stream.codec_context.height} "
                f"pixels but meta/info.json says {expect_size[0]} x {expect_size[1]}")
        first, last = times[0] - tolerance, times[-1] + tolerance
        if first > 0:
            container.seek(int(first / stream.time_base), stream=stream, backward=True, any_frame=False)
        kept_times, kept = [], []
        for frame in container.decode(stream):
            if frame.pts is None:
                raise SourceFormatError(f"{path}: a frame has no presentation timestamp")
            t = float(frame.pts * stream.time_base)
            if t > last:
                break
            if t >= first:
                kept_times.append(t)
                kept.append(resize_image(frame.to_ndarray(format="rgb24"), height, width))
    if not kept:
        raise SourceFormatError(f"{path}: no frame between {first:.4f} s and {last:.4f} s")
    kept_times = np.asarray(kept_times)
    nearest = np.abs(kept_times[None, :] - times[:, None]).argmin(axis=1)
    gaps = np.abs(kept_times[nearest] - times)
    if np.any(gaps > tolerance):
        k = int(np.argmax(gaps > tolerance))
        raise SourceFormatError(f"{path}: no frame within {tolerance:.4f} s of {times[k]:.4f} s "
                                f"(the nearest is at {kept_times[nearest[k]]:.4f} s)")
    return np.stack([kept[i] for i in nearest])


def decode_image(data: bytes, where: str) -> np.ndarray:
    """uint8[H, W, 3]: one encoded image (PNG, JPEG, ...; FFmpeg probes the format) as RGB."""
    import av

    try:
        with av.open(io.BytesIO(data)) as container:
            return next(container.decode(video=0)).to_ndarray(format="rgb24")
    except (av.error.FFmpegError, StopIteration) as e:
        raise SourceFormatError(f"{where}: cannot decode the image ({e})") from None

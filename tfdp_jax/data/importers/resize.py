"""Area resampling of uint8 images, consistent with ``calibration.rescale_intrinsics``.

Each source pixel is a constant unit square; an output pixel is the mean of the source image over
its own footprint, a box of (H / h) x (W / w) source pixels. Output pixel i along an axis of
scale s = old / new covers source coordinates [i s, (i + 1) s) (pixel edges at integers), so its
centre sits at source pixel centre s (i + 1/2) - 1/2, the inverse of ``rescale_intrinsics``'s
map. Shrinking by an integer factor averages whole blocks; enlarging repeats pixels, blending
at boundaries. The two axes are separable: out = Wy · image · Wxᵀ per channel.

``resize_image`` (NumPy, float64) resizes the training data; ``resize_image_jax`` is the same map
inside a compiled program (the robot's control step, ``tfdp_jax.deploy``), in float32: a mean
within float32 rounding (about 1e-5 of a level) of a half level may round the other way, so the
two agree to one level; exactly for an integer factor that is odd (no block mean is a tie) or a
power of two (every product and sum is exact).
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np


@functools.lru_cache(maxsize=16)
def _weights(old: int, new: int) -> np.ndarray:
    """float64[new, old]: row i holds the overlap of output pixel i's footprint with each source
    pixel, divided by the footprint's length (rows sum to 1)."""
    scale = old / new
    lo = np.arange(new)[:, None] * scale
    hi = lo + scale
    j = np.arange(old)[None, :]
    overlap = np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0.0, None)
    return overlap / scale


def resize_image(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """uint8[height, width, C]: ``image`` (uint8[H, W, C]) area-resampled, rounded to nearest."""
    if image.shape[:2] == (height, width):
        return image
    out = np.einsum("yi,ijc,xj->yxc", _weights(image.shape[0], height), image.astype(np.float64),
                    _weights(image.shape[1], width), optimize=True)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def resize_image_jax(image, height: int, width: int):
    """uint8[height, width, C]: ``resize_image`` as a jittable function of ``image``
    (uint8[H, W, C]; the shapes static), its weights constants of the program."""
    if image.shape[:2] == (height, width):
        return image
    wy = jnp.asarray(_weights(image.shape[0], height), jnp.float32)
    wx = jnp.asarray(_weights(image.shape[1], width), jnp.float32)
    out = jnp.einsum("yi,ijc,xj->yxc", wy, image.astype(jnp.float32), wx)
    return jnp.clip(jnp.rint(out), 0, 255).astype(jnp.uint8)

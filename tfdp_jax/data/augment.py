"""Image crops: the random crop of training and the centre crop of inference.

Images are (..., H, W, C) of any dtype; every image among the leading dimensions gets its own
crop window. Offsets are (..., 2) int32 ``(row, column)`` of the window's top-left pixel, so
``crop(images, offsets, ch, cw)[n] == images[n, r:r + ch, c:c + cw]`` with ``(r, c) = offsets[n]``.
Diffusion Policy crops 90 % of each side at random in training and the centre at inference.
"""

import jax
import jax.numpy as jnp

def crop_shape(height: int, width: int, fraction: float) -> tuple[int, int]:
    """The crop size keeping ``fraction`` of each side, rounded: (128, 128), 0.9 -> (115, 115)."""
    return round(height * fraction), round(width * fraction)


def _check(shape: tuple[int, ...], crop_h: int, crop_w: int) -> None:
    if len(shape) < 3:
        raise ValueError(f"images must have shape (..., H, W, C), got {shape}")
    height, width = shape[-3], shape[-2]
    if not (0 < crop_h <= height and 0 < crop_w <= width):
        raise ValueError(f"crop (crop_h, crop_w) = ({crop_h}, {crop_w}) must fit images of H, W = {height}, {width}")


def random_crop_offsets(rng: jax.Array, shape: tuple[int, ...], crop_h: int, crop_w: int) -> jax.Array:
    """Uniform top-left corners: rows in [0, H - crop_h], columns in [0, W - crop_w].

    Args:
      rng: a PRNG key.
      shape: the images' shape (..., H, W, C).

    Returns:
      (..., 2) int32 offsets, independent per image.
    """
    _check(shape, crop_h, crop_w)
    leading, height, width = shape[:-3], shape[-3], shape[-2]
    row_key, col_key = jax.random.split(rng)
    rows = jax.random.randint(row_key, leading, 0, height - crop_h + 1)
    cols = jax.random.randint(col_key, leading, 0, width - crop_w + 1)
    return jnp.stack([rows, cols], axis=-1).astype(jnp.int32)


def crop(images: jax.Array, offsets: jax.Array, crop_h: int, crop_w: int) -> jax.Array:
    """Cut a (crop_h, crop_w) window at each image's offset: (..., H, W, C) -> (..., crop_h, crop_w, C)."""
    _check(images.shape, crop_h, crop_w)
    if offsets.shape != images.shape[:-3] + (2,):
        raise ValueError(f"offsets must have shape {images.shape[:-3] + (2,)}, got {offsets.shape}")
    flat_images = images.reshape((-1,) + images.shape[-3:])
    flat_offsets = offsets.reshape(-1, 2)

    def one(image, offset):
        return jax.lax.dynamic_slice(image, (offset[0], offset[1], 0), (crop_h, crop_w, image.shape[-1]))

    windows = jax.vmap(one)(flat_images, flat_offsets)
    return windows.reshape(images.shape[:-3] + windows.shape[1:])


def random_crop(rng: jax.Array, images: jax.Array, crop_h: int, crop_w: int) -> jax.Array:
    """A uniformly placed (crop_h, crop_w) window per image (training augmentation)."""
    return crop(images, random_crop_offsets(rng, images.shape, crop_h, crop_w), crop_h, crop_w)


def center_crop(images: jax.Array, crop_h: int, crop_w: int) -> jax.Array:
    """The central (crop_h, crop_w) window, top-left at ((H - crop_h) // 2, (W - crop_w) // 2)."""
    _check(images.shape, crop_h, crop_w)
    top = (images.shape[-3] - crop_h) // 2
    left = (images.shape[-2] - crop_w) // 2
    return images[..., top : top + crop_h, left : left + crop_w, :]

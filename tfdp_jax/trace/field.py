"""The trace-focused field: a sum of isotropic Gaussians centred on the projected trace points.

The paper's field over pixel centres (u, v) (0-based here, like ``project``'s ``uv``) is

    F(v, u) = Σ_t valid_t · exp(-((u - u_t)² + (v - v_t)²) / (2σ²)).

Each Gaussian factorises, exp(-(a + b)) = exp(-a)·exp(-b), so with
Gy[t, v] = exp(-(v - v_t)² / (2σ²)) and Gx[t, u] = exp(-(u - u_t)² / (2σ²)):

    F = Gyᵀ · diag(valid) · Gx,   an (H x T)(T x W) matrix product,

which costs T·(H + W) exponentials instead of T·H·W, and puts the sum on the matrix unit.
Online (closed loop) the field grows by one point per step with ``accumulate_field`` in O(H·W).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tfdp_jax.trace.checks import check_image_size, check_positive, check_trace


def _gaussian_1d(centres: jnp.ndarray, size: int, sigma) -> jnp.ndarray:
    """float32[..., size]: exp(-(x - c)² / (2σ²)) at pixel centres x = 0 .. size-1."""
    x = jnp.arange(size, dtype=jnp.float32)
    return jnp.exp(-jnp.square(x - centres[..., None]) / (2.0 * jnp.square(sigma)))


def gaussian_field(uv, valid, height: int, width: int, sigma,
                   precision: jax.lax.Precision = jax.lax.Precision.HIGHEST) -> jnp.ndarray:
    """The paper's trace-focused field F = Σ_t valid_t G_t, computed as Gyᵀ diag(valid) Gx.

    Args:
      uv: float[T, 2] trace points (u = column, v = row; pixel centres at integers).
      valid: bool[T]; invalid points (behind the camera, unfilled buffer slots) add nothing.
      height, width: the field's shape (static).
      sigma: the Gaussian's standard deviation in pixels, > 0.
      precision: passed to the (H x T)(T x W) matmul. On CPU both choices are plain float32.
        On GPU, ``DEFAULT`` lets the product run in TF32 (10-bit mantissa): expected ~1e-3
        relative error; ``HIGHEST`` keeps float32: expected ~1e-6 (the measured errors are in
        ``benchmarks/RESULTS.md``, "Measurements behind the docstrings"). HIGHEST is the default because the product is small (H·T·W = 4.9 M multiply-adds at
        128 x 128, T = 300) next to the T·(H + W) exponentials, launch and memory traffic, so full
        precision should cost little, and the field feeds an image encoder trained on it.

    Returns:
      float32[H, W], F[v, u]. Entries are >= 0; the maximum is at most the number of valid points.
    """
    check_image_size(height, width)
    check_positive("sigma", sigma)
    uv = jnp.asarray(uv, jnp.float32)
    valid = jnp.asarray(valid)
    check_trace(uv, valid)
    gx = _gaussian_1d(uv[:, 0], width, sigma) * valid[:, None].astype(jnp.float32)  # [T, W]
    gy = _gaussian_1d(uv[:, 1], height, sigma)  # [T, H]
    return jnp.matmul(gy.T, gx, precision=precision)


def accumulate_field(field, uv, valid, sigma) -> jnp.ndarray:
    """Adds one trace point's Gaussian to a field: F + valid · gy ⊗ gx, an O(H·W) outer product.

    Accumulating a trace point by point from zeros equals ``gaussian_field`` of the whole trace
    (up to float32 summation order), which is how the field is rendered online.

    Args:
      field: float32[H, W] the field so far.
      uv: float[2] the new point (u, v).
      valid: bool scalar; an invalid point leaves the field unchanged.
      sigma: standard deviation in pixels, > 0.

    Returns:
      float32[H, W].
    """
    check_positive("sigma", sigma)
    field = jnp.asarray(field, jnp.float32)
    uv = jnp.asarray(uv, jnp.float32)
    if field.ndim != 2:
        raise ValueError(f"field must have shape [H, W], got {field.shape}")
    if uv.shape != (2,):
        raise ValueError(f"uv must have shape (2,), got {uv.shape}")
    if jnp.shape(valid) != ():
        raise ValueError(f"valid must be a scalar (shape ()), got {jnp.shape(valid)}")
    height, width = field.shape
    gx = _gaussian_1d(uv[0], width, sigma)
    gy = _gaussian_1d(uv[1], height, sigma)
    return field + jnp.asarray(valid, jnp.float32) * (gy[:, None] * gx[None, :])

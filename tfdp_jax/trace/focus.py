"""Focusing the global image on the trace: the paper's Ĩ = I ⊙ F, with optional normalisation."""

from __future__ import annotations

import jax.numpy as jnp

NORMALIZATIONS = ("none", "max", "saturate")


def focus(image, field, normalize: str = "max", floor=0.0) -> jnp.ndarray:
    """Multiplies an image by a (normalised) trace-focused field.

    With N(F) one of
        'none':     N(F) = F                    (the paper's literal I ⊙ F; may exceed 1),
        'max':      N(F) = F / max F            (0 where the field is all zero),
        'saturate': N(F) = 1 - exp(-F)          (in [0, 1); ~F for a faint field, 1 on dense trace),
    the result is  Ĩ[v, u, c] = I[v, u, c] · (floor + (1 - floor) · N(F)[v, u]),
    so ``floor`` mixes in ambient light (floor = 0: pure I ⊙ N(F); floor = 1: the image itself).
    An all-zero field gives floor · I for every normalisation.

    Args:
      image: float[H, W, C] (float32 in [0, 1] at the model boundary).
      field: float[H, W], e.g. from ``gaussian_field``; >= 0.
      normalize: 'none', 'max' or 'saturate' (static).
      floor: ambient fraction in [0, 1].

    Returns:
      float32[H, W, C]; in [0, 1] for an image in [0, 1] unless normalize='none'.
    """
    image = jnp.asarray(image, jnp.float32)
    field = jnp.asarray(field, jnp.float32)
    if image.ndim != 3:
        raise ValueError(f"image must have shape [H, W, C], got {image.shape}")
    if field.shape != image.shape[:2]:
        raise ValueError(f"field must have shape [H, W] = {image.shape[:2]}, got {field.shape}")
    if normalize not in NORMALIZATIONS:
        raise ValueError(f"normalize must be one of {NORMALIZATIONS}, got {normalize!r}")
    if jnp.ndim(floor) != 0:
        raise ValueError(f"floor must be a scalar (shape ()), got shape {jnp.shape(floor)}")
    if normalize == "max":
        peak = jnp.max(field)
        safe_peak = jnp.where(peak > 0, peak, 1.0)
        field = jnp.where(peak > 0, field / safe_peak, 0.0)
    elif normalize == "saturate":
        field = -jnp.expm1(-field)
    weight = floor + (1.0 - floor) * field
    return image * weight[..., None]

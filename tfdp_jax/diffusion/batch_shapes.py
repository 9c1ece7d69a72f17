"""Shape checks at the samplers' boundary, and per-example broadcasting.

Every array the samplers handle has shape (B, ...): a batch of B examples of any event shape.
"""

import jax
import jax.numpy as jnp

_SHAPE_EXPECTED = "shape must be a tuple (batch, ...) of positive ints"


def check_sample_shape(shape) -> tuple[int, ...]:
    """Returns `shape` as a tuple, or raises ValueError unless it is (B, ...) of positive ints."""
    try:
        shape = tuple(shape)
    except TypeError:
        raise ValueError(f"{_SHAPE_EXPECTED}, got {shape!r}") from None
    if not shape or not all(isinstance(d, int) and d > 0 for d in shape):
        raise ValueError(f"{_SHAPE_EXPECTED}, got {shape!r}")
    return shape


def check_batch(x0: jax.Array) -> None:
    """Raises ValueError unless x0 is a floating array of shape (B, ...) with B >= 1."""
    if getattr(x0, "ndim", 0) < 1 or x0.shape[0] < 1:
        shape = getattr(x0, "shape", x0)
        raise ValueError(f"x0 must have shape (batch, ...) with batch >= 1, got {shape}")
    if not jnp.issubdtype(x0.dtype, jnp.floating):
        raise ValueError(f"x0 must be a floating array, got dtype {x0.dtype}")


def per_example(values: jax.Array, like: jax.Array) -> jax.Array:
    """Reshapes values (B,) to (B, 1, ..., 1) so that they broadcast against `like` (B, ...)."""
    return values.reshape(values.shape + (1,) * (like.ndim - 1))


def mean_per_example(x: jax.Array) -> jax.Array:
    """The mean over all but the leading axis: (B, ...) -> (B,)."""
    return jnp.mean(x.reshape(x.shape[0], -1), axis=1)

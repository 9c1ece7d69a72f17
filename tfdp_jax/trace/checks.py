"""Argument checks run at trace time, at the module's boundary (never inside jitted maths)."""

from __future__ import annotations

import numbers

import jax
import jax.numpy as jnp


def check_shape(name: str, array, shape: tuple[int, ...]) -> None:
    """Raises ValueError unless ``array`` has exactly ``shape``."""
    if tuple(jnp.shape(array)) != shape:
        raise ValueError(f"{name} must have shape {shape}, got {tuple(jnp.shape(array))}")


def check_image_size(height, width) -> None:
    """Raises ValueError unless ``height`` and ``width`` are positive integers (static shapes)."""
    if not all(isinstance(n, numbers.Integral) and n > 0 for n in (height, width)):
        raise ValueError(f"height and width must be positive ints, got {height!r} x {width!r}")


def check_positive(name: str, value) -> None:
    """Raises ValueError unless ``value`` is a scalar and, when concrete (not traced), > 0."""
    if jnp.ndim(value) != 0:
        raise ValueError(f"{name} must be a scalar (shape ()), got shape {jnp.shape(value)}")
    try:
        concrete = float(value)
    except jax.errors.ConcretizationTypeError:
        return
    if not concrete > 0.0:
        raise ValueError(f"{name} must be > 0, got {value}")


def check_trace(uv, valid) -> None:
    """Raises ValueError unless ``uv`` is [T, 2] and ``valid`` is [T]."""
    if jnp.ndim(uv) != 2 or jnp.shape(uv)[1] != 2:
        raise ValueError(f"uv must have shape [T, 2], got {tuple(jnp.shape(uv))}")
    if tuple(jnp.shape(valid)) != tuple(jnp.shape(uv)[:1]):
        raise ValueError(f"valid must have shape [T] = {tuple(jnp.shape(uv)[:1])}, "
                         f"got {tuple(jnp.shape(valid))}")

"""Min-max normalisation of actions and end-effector positions to [-1, 1] per dimension.

For a dimension with range [lo, hi] fitted on the dataset,

    normalize(x)   = (x - m) · s,      m = (lo + hi) / 2,   s = 2 / (hi - lo),
    unnormalize(y) = y / s + m,

so lo -> -1 and hi -> 1. A (nearly) constant dimension, hi - lo < 1e-4, gets s = 1: it maps to
~0 instead of dividing by ~0 (Diffusion Policy guards the same way).
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

RANGE_EPS = 1e-4


@struct.dataclass
class Normalizer:
    """Per-dimension ranges: action_low/high float32[A], ee_pos_low/high float32[3]."""

    action_low: jax.Array
    action_high: jax.Array
    ee_pos_low: jax.Array
    ee_pos_high: jax.Array

    @classmethod
    def fit(cls, action, ee_pos) -> "Normalizer":
        """Ranges of float[N, A] actions and float[N, 3] positions (e.g. a Dataset's)."""
        action, ee_pos = np.asarray(action, np.float32), np.asarray(ee_pos, np.float32)
        return cls(action_low=action.min(0), action_high=action.max(0),
                   ee_pos_low=ee_pos.min(0), ee_pos_high=ee_pos.max(0))

    def normalize_action(self, action: jax.Array) -> jax.Array:
        mid, scale = self._affine("action")
        return (action - mid) * scale

    def unnormalize_action(self, action: jax.Array) -> jax.Array:
        mid, scale = self._affine("action")
        return action / scale + mid

    def normalize_ee_pos(self, ee_pos: jax.Array) -> jax.Array:
        mid, scale = self._affine("ee_pos")
        return (ee_pos - mid) * scale

    def _affine(self, name: str):
        """(m, s) of the ``name`` dimensions."""
        low, high = getattr(self, f"{name}_low"), getattr(self, f"{name}_high")
        span = high - low
        scale = jnp.where(span < RANGE_EPS, 1.0, 2.0 / jnp.maximum(span, RANGE_EPS))
        return (low + high) / 2, scale

    def to_json(self) -> str:
        return json.dumps({k: np.asarray(v).tolist() for k, v in self.__dict__.items()}, indent=2)

    @classmethod
    def from_json(cls, text: str) -> "Normalizer":
        return cls(**{k: np.asarray(v, np.float32) for k, v in json.loads(text).items()})

"""Noise schedules of the discrete diffusion process used by DDPM and DDIM.

A schedule over K training steps is the sequence of per-step noise variances beta_k,
k = 0, ..., K - 1, with alpha_k = 1 - beta_k and abar_k = prod_{j <= k} alpha_j, so that the
forward process reaches step k in one jump:  x_k = sqrt(abar_k) x0 + sqrt(1 - abar_k) eps.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class NoiseSchedule:
    """A discrete noise schedule; every field has shape (K,) and dtype float32.

    Attributes:
      betas: beta_k, the variance of the noise added at step k.
      alphas: alpha_k = 1 - beta_k.
      alphas_cumprod: abar_k = prod_{j <= k} alpha_j, decreasing from ~1 towards 0.
    """

    betas: jax.Array
    alphas: jax.Array
    alphas_cumprod: jax.Array

    @property
    def num_steps(self) -> int:
        """K, the number of training steps (static even under `jit`)."""
        return self.betas.shape[0]


def schedule_from_betas(betas) -> NoiseSchedule:
    """Builds the schedule of a 1-D sequence of betas, each in (0, 1]."""
    betas = np.asarray(betas, dtype=np.float64)
    if betas.ndim != 1 or betas.shape[0] < 1:
        raise ValueError(f"betas must have shape (K,) with K >= 1, got {betas.shape}")
    if not np.all((betas > 0.0) & (betas <= 1.0)):
        raise ValueError("betas must all lie in (0, 1]")
    alphas = 1.0 - betas
    return NoiseSchedule(
        betas=jnp.asarray(betas, jnp.float32),
        alphas=jnp.asarray(alphas, jnp.float32),
        alphas_cumprod=jnp.asarray(np.cumprod(alphas), jnp.float32),
    )


def squared_cosine_schedule(
    num_steps: int, s: float = 0.008, max_beta: float = 0.999
) -> NoiseSchedule:
    """The squared-cosine schedule of Nichol & Dhariwal (2021), as Diffusion Policy uses it.

    With f(u) = cos(((u + s) / (1 + s)) * pi / 2)^2 for u in [0, 1],
        beta_k = min(1 - f((k + 1) / K) / f(k / K), max_beta),   k = 0, ..., K - 1.
    The cap keeps the last beta (where f reaches 0) below 1.
    """
    _check_num_steps(num_steps)
    if not 0.0 < max_beta <= 1.0:
        raise ValueError(f"max_beta must lie in (0, 1], got {max_beta}")

    def f(u):
        return math.cos((u + s) / (1.0 + s) * math.pi / 2.0) ** 2

    betas = [1.0 - f((k + 1) / num_steps) / f(k / num_steps) for k in range(num_steps)]
    return schedule_from_betas(np.minimum(betas, max_beta))


def linear_schedule(
    num_steps: int,
    beta_start: float = 1e-4,
    beta_end: float = 0.02,
    reference_steps: int = 1000,
) -> NoiseSchedule:
    """The linear schedule of Ho et al. (2020), rescaled to K steps (Nichol & Dhariwal, 2021).

    beta_start and beta_end are the end points for `reference_steps` steps; both are scaled by
    r = reference_steps / K so that the total noise does not depend on K:
        beta_k = r * (beta_start + (beta_end - beta_start) * k / (K - 1)).
    Pass reference_steps=num_steps for the unscaled ramp.
    """
    _check_num_steps(num_steps)
    scale = reference_steps / num_steps
    return schedule_from_betas(np.linspace(scale * beta_start, scale * beta_end, num_steps))


def _check_num_steps(num_steps):
    if not isinstance(num_steps, int) or num_steps < 1:
        raise ValueError(f"num_steps must be a positive int, got {num_steps!r}")

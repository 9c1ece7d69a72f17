"""Flow matching (Lipman et al., 2023) on the straight path from noise to data.

Convention: t = 0 is noise, t = 1 is data,
    x_t = (1 - t) noise + t x0,   noise ~ N(0, I),
and the model predicts the velocity, `denoise_fn(x_t, t) -> v_hat` (t float32 of shape (B,)),
trained against the target v = dx_t/dt = x0 - noise.

Training times: t ~ U{0, 1/K, ..., (K - 1)/K} with K = num_train_steps, or t ~ U[0, 1) when
num_train_steps is None.
Sampling integrates dx/dt = v_hat(x, t) from x(0) ~ N(0, I) to t = 1 in n steps of h = 1/n,
at t_k = k / n (on the training grid when n divides K):
    Euler:  x_{k+1} = x_k + h v_hat(x_k, t_k)                                  (n evaluations)
    Heun:   x~ = x_k + h v_hat(x_k, t_k),
            x_{k+1} = x_k + h/2 (v_hat(x_k, t_k) + v_hat(x~, t_k + h))         (2n evaluations)
and clips the result to [-1, 1] if clip_sample.
"""

from typing import Callable, ClassVar, Optional

import jax
import jax.numpy as jnp
from flax import struct

from tfdp_jax.diffusion import batch_shapes

DenoiseFn = Callable[[jax.Array, jax.Array], jax.Array]  # (x_t (B, ...), t (B,) float32) -> v
INTEGRATORS = ("euler", "heun")


@struct.dataclass
class FlowMatchingSampler:
    """Flow-matching loss and ODE sampler; a pytree with only static configuration.

    Attributes:
      num_inference_steps: n integration steps (the paper uses 10).
      num_train_steps: K, the grid of training times, or None for continuous t.
      clip_sample: clip the final sample to [-1, 1].
      integrator: "euler" (the default) or "heun".
      unroll: steps per iteration of the device loop (``lax.scan``'s ``unroll``): 1 loops n
        times; n is straight-line code, which XLA may schedule as one program (its command
        buffers then cover every step). The samples are the same; compilation grows with it.
    """

    num_inference_steps: int = struct.field(pytree_node=False, default=10)
    num_train_steps: Optional[int] = struct.field(pytree_node=False, default=100)
    clip_sample: bool = struct.field(pytree_node=False, default=True)
    integrator: str = struct.field(pytree_node=False, default="euler")
    unroll: int = struct.field(pytree_node=False, default=1)
    kind: ClassVar[str] = "flow"

    @property
    def schedule(self) -> None:
        """Flow matching has no noise schedule: None, for one interface with DDPM and DDIM."""
        return None

    def loss_per_example(self, denoise_fn: DenoiseFn, rng: jax.Array, x0: jax.Array) -> jax.Array:
        """Per-example velocity error (B, ...) -> (B,): mean of (v_hat - (x0 - noise))^2."""
        batch_shapes.check_batch(x0)
        time_key, noise_key = jax.random.split(rng)
        batch = (x0.shape[0],)
        if self.num_train_steps is None:
            t = jax.random.uniform(time_key, batch, jnp.float32)
        else:
            k = jax.random.randint(time_key, batch, 0, self.num_train_steps)
            t = k.astype(jnp.float32) / self.num_train_steps
        noise = jax.random.normal(noise_key, x0.shape, x0.dtype)
        t_b = batch_shapes.per_example(t, x0)
        prediction = denoise_fn((1.0 - t_b) * noise + t_b * x0, t)
        return batch_shapes.mean_per_example(jnp.square(prediction - (x0 - noise)))

    def loss(self, denoise_fn: DenoiseFn, rng: jax.Array, x0: jax.Array) -> jax.Array:
        """Mean squared error of the velocity prediction over the batch: a scalar."""
        return jnp.mean(self.loss_per_example(denoise_fn, rng, x0))

    def sample(self, denoise_fn: DenoiseFn, rng: jax.Array, shape) -> jax.Array:
        """Draws x0 of `shape` (B, ...) by integrating from t = 0 to t = 1 (one scan).

        `rng` only draws the initial noise; the integration is deterministic.
        """
        shape = batch_shapes.check_sample_shape(shape)
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")
        n = self.num_inference_steps
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"num_inference_steps must be a positive int, got {n!r}")
        h = 1.0 / n

        def velocity(x, t):
            return denoise_fn(x, jnp.full((shape[0],), t, jnp.float32))

        def step(x, k):
            t = k * h
            v = velocity(x, t)
            if self.integrator == "heun":
                v = 0.5 * (v + velocity(x + h * v, t + h))
            return x + h * v, None

        x_init = jax.random.normal(rng, shape)
        x, _ = jax.lax.scan(step, x_init, jnp.arange(n, dtype=jnp.float32), unroll=self.unroll)
        return jnp.clip(x, -1.0, 1.0) if self.clip_sample else x

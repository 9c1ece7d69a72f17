"""DDIM (Song et al., 2021): the DDPM-trained epsilon model sampled in fewer steps.

Training is DDPM's (see `forward_process`). A step from t to s < t (abar_{-1} = 1):
    x0_hat  = (x_t - sqrt(1 - abar_t) eps_hat) / sqrt(abar_t),  clipped to [-1, 1] if clip_sample
    eps_dir = (x_t - sqrt(abar_t) x0_hat) / sqrt(1 - abar_t)
    sigma   = eta sqrt((1 - abar_s) / (1 - abar_t) (1 - abar_t / abar_s))
    x_s     = sqrt(abar_s) x0_hat + sqrt(1 - abar_s - sigma^2) eps_dir + sigma z,  z ~ N(0, I).
eta = 0 is deterministic (the default); eta = 1 with all K steps is DDPM's ancestral sampler.
eps_dir is re-derived from the clipped x0_hat so that x_s stays consistent with it (it equals
eps_hat when nothing is clipped; diffusers' default keeps eps_hat instead).
"""

from typing import ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from tfdp_jax.diffusion.batch_shapes import check_sample_shape
from tfdp_jax.diffusion.forward_process import DenoiseFn, EpsilonTraining, predict_x0
from tfdp_jax.diffusion.schedules import NoiseSchedule
from tfdp_jax.diffusion.timesteps import inference_timesteps


@struct.dataclass
class DDIMSampler(EpsilonTraining):
    """DDIM sampler; a pytree (the schedule) with static configuration.

    Attributes:
      schedule: the noise schedule of K = num_train_steps steps.
      num_inference_steps: n <= K evenly spaced steps (the paper samples in 10).
      clip_sample: clip each x0 estimate to [-1, 1].
      eta: scale of the injected noise, 0 (deterministic) to 1 (DDPM's posterior variance).
      timestep_spacing: "leading" (90, 80, ..., 0 for K = 100, n = 10; diffusers' default, as
        Diffusion Policy uses) or "trailing" (99, 89, ..., 9); see `inference_timesteps`.
      unroll: steps per iteration of the device loop (``lax.scan``'s ``unroll``): 1 loops n
        times; n is straight-line code, which XLA may schedule as one program (its command
        buffers then cover every step). The samples are the same; compilation grows with it.
    """

    schedule: NoiseSchedule
    num_inference_steps: int = struct.field(pytree_node=False, default=10)
    clip_sample: bool = struct.field(pytree_node=False, default=True)
    eta: float = struct.field(pytree_node=False, default=0.0)
    timestep_spacing: str = struct.field(pytree_node=False, default="leading")
    unroll: int = struct.field(pytree_node=False, default=1)
    kind: ClassVar[str] = "ddim"

    def sample(self, denoise_fn: DenoiseFn, rng: jax.Array, shape) -> jax.Array:
        """Draws x0 of `shape` (B, ...) from x_T ~ N(0, I) in n DDIM steps (one scan)."""
        shape = check_sample_shape(shape)
        t_seq, t_prev_seq = inference_timesteps(
            self.num_train_steps, self.num_inference_steps, self.timestep_spacing
        )
        # Index -1 (the step after the last) reads abar = 1, the clean data.
        abar = jnp.append(self.schedule.alphas_cumprod, 1.0)
        init_key, steps_key = jax.random.split(rng)

        def step(x_t, inputs):
            t, t_prev, key = inputs
            abar_t, abar_s = abar[t], abar[t_prev]
            eps = denoise_fn(x_t, jnp.full((shape[0],), t, jnp.int32))
            x0 = predict_x0(x_t, eps, abar_t)
            if self.clip_sample:
                x0 = jnp.clip(x0, -1.0, 1.0)
                eps = (x_t - jnp.sqrt(abar_t) * x0) / jnp.sqrt(1.0 - abar_t)
            variance = (1.0 - abar_s) / (1.0 - abar_t) * (1.0 - abar_t / abar_s)
            sigma = self.eta * jnp.sqrt(jnp.maximum(variance, 0.0))
            direction = jnp.sqrt(jnp.maximum(1.0 - abar_s - sigma**2, 0.0))
            x_s = jnp.sqrt(abar_s) * x0 + direction * eps
            if self.eta > 0.0:
                x_s = x_s + sigma * jax.random.normal(key, shape)
            return x_s, None

        x_init = jax.random.normal(init_key, shape)
        step_keys = jax.random.split(steps_key, len(t_seq))
        x0, _ = jax.lax.scan(step, x_init, (t_seq, t_prev_seq, step_keys), unroll=self.unroll)
        return x0

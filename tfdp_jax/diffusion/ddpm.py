"""DDPM (Ho et al., 2020): epsilon-prediction training and ancestral sampling.

Forward process: x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eps, t in [0, K - 1].
Reverse step from t to s < t (s = t - 1 when all K steps are used; abar_{-1} = 1), with the
"fixed small" variance, that of the posterior q(x_s | x_t, x0):
    x0_hat = (x_t - sqrt(1 - abar_t) eps_hat) / sqrt(abar_t),  clipped to [-1, 1] if clip_sample
    beta   = 1 - abar_t / abar_s,   alpha = 1 - beta
    mean   = (sqrt(abar_s) beta x0_hat + sqrt(alpha) (1 - abar_s) x_t) / (1 - abar_t)
    var    = (1 - abar_s) / (1 - abar_t) beta
    x_s    = mean + sqrt(var) z,   z ~ N(0, I).
The last step moves to s = -1, where var = 0 and x_s = x0_hat.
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
class DDPMSampler(EpsilonTraining):
    """Ancestral DDPM sampler; a pytree (the schedule) with static configuration.

    Attributes:
      schedule: the noise schedule of K = num_train_steps steps.
      num_inference_steps: n <= K steps visited, "leading" spacing (make_sampler's default: K).
      clip_sample: clip each x0 estimate to [-1, 1].
      unroll: steps per iteration of the device loop (``lax.scan``'s ``unroll``): 1 loops n
        times; n is straight-line code, which XLA may schedule as one program (its command
        buffers then cover every step). The samples are the same; compilation grows with it.
    """

    schedule: NoiseSchedule
    num_inference_steps: int = struct.field(pytree_node=False)
    clip_sample: bool = struct.field(pytree_node=False, default=True)
    unroll: int = struct.field(pytree_node=False, default=1)
    kind: ClassVar[str] = "ddpm"

    def sample(self, denoise_fn: DenoiseFn, rng: jax.Array, shape) -> jax.Array:
        """Draws x0 of `shape` (B, ...) from x_T ~ N(0, I) in n ancestral steps (one scan)."""
        shape = check_sample_shape(shape)
        t_seq, t_prev_seq = inference_timesteps(self.num_train_steps, self.num_inference_steps)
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
            beta = 1.0 - abar_t / abar_s
            mean = jnp.sqrt(abar_s) * beta * x0 + jnp.sqrt(1.0 - beta) * (1.0 - abar_s) * x_t
            mean = mean / (1.0 - abar_t)
            std = jnp.sqrt(jnp.maximum((1.0 - abar_s) / (1.0 - abar_t) * beta, 0.0))
            return mean + std * jax.random.normal(key, shape), None

        x_init = jax.random.normal(init_key, shape)
        step_keys = jax.random.split(steps_key, len(t_seq))
        x0, _ = jax.lax.scan(step, x_init, (t_seq, t_prev_seq, step_keys), unroll=self.unroll)
        return x0

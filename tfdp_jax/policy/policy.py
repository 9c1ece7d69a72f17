"""The policy as pure functions of its parameters: ``init``, the training loss, ``predict_action``.

Observations enter as uint8 images and world-unit end-effector positions; the policy converts
images to float32 in [0, 1], normalises positions and actions to [-1, 1] (``Normalizer``) and
returns actions in world units. Training sees random crops (``tfdp_jax.data.sample_window``);
inference sees the centre crop of the same size.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from tfdp_jax.diffusion import make_sampler
from tfdp_jax.data import center_crop
from tfdp_jax.jitting import UNOPTIMISED, top_level_jit
from tfdp_jax.models import cast_weights
from tfdp_jax.policy.config import PolicyConfig
from tfdp_jax.policy.network import PolicyNetwork
from tfdp_jax.policy.normalizer import Normalizer


def _initial_params(config: PolicyConfig, action_dim: int, rng: jax.Array):
    """Flax's initialisation of the ``PolicyNetwork`` of ``config`` for actions of size
    ``action_dim``, from ``rng`` (a key)."""
    obs = {s: jnp.zeros((1, config.obs_steps, *config.crop_size, 3), jnp.float32) for s in config.streams}
    obs["ee_pos"] = jnp.zeros((1, config.obs_steps, 3), jnp.float32)
    x = jnp.zeros((1, config.prediction_horizon, action_dim), jnp.float32)
    return PolicyNetwork(config).init(rng, obs, x, jnp.zeros((1,), jnp.int32))["params"]


# ``_initial_params`` as one compiled program. Run eagerly, Flax compiles every layer's
# initialiser as a program of its own, each too short for the persistent compilation cache; as one
# program the cache keeps it, and policies whose networks are equal (whatever their sampler or
# seed) share it. It runs once per process, and its compilation (a threefry per parameter array,
# about 1700 fusions for the smoke networks) costs far more than its run: the backend compiles it
# unoptimised (LLVM -O0), in half the time (benchmarks/RESULTS.md, "The test suite"). Inside
# another program's trace (``jax.eval_shape`` of a train state) it traces inline.
initial_params = top_level_jit(_initial_params, static_argnums=(0, 1), compiler_options=UNOPTIMISED)


@struct.dataclass
class Policy:
    """A configured policy: its normaliser (a pytree) and its static configuration.

    Attributes:
      normalizer: ranges fitted on the training data.
      config: the PolicyConfig (static).
      action_dim: A, the action size (static).
    """

    normalizer: Normalizer
    config: PolicyConfig = struct.field(pytree_node=False)
    action_dim: int = struct.field(pytree_node=False)

    @classmethod
    def for_dataset(cls, config: PolicyConfig, dataset) -> "Policy":
        """The policy of ``config`` fitted to a Dataset: image size, action size, normaliser."""
        height, width = dataset.image_size
        if height != width:
            raise ValueError(f"dataset images must be square, got {height} x {width}")
        return cls(normalizer=Normalizer.fit(dataset.action, dataset.ee_pos),
                   config=dataclasses.replace(config, image_size=height),
                   action_dim=dataset.action_dim)

    @property
    def network(self) -> PolicyNetwork:
        return PolicyNetwork(self.config)

    @property
    def sampler(self):
        cfg = self.config
        return make_sampler(cfg.sampler, cfg.num_train_steps, cfg.num_inference_steps, cfg.clip_sample)

    def init(self, rng: jax.Array):
        """Fresh parameters for observations of the configured crop size (``initial_params``)."""
        return initial_params(self.config, self.action_dim, rng)

    def model_inputs(self, obs: dict[str, jax.Array]) -> dict[str, jax.Array]:
        """uint8 images -> float32 [0, 1]; ee_pos -> [-1, 1]; only the variant's streams."""
        inputs = {s: obs[s].astype(jnp.float32) / 255.0 for s in self.config.streams}
        inputs["ee_pos"] = self.normalizer.normalize_ee_pos(obs["ee_pos"])
        return inputs

    def encode(self, params, obs: dict[str, jax.Array]) -> jax.Array:
        """The global condition (B, G) of a batch of (cropped) observation windows."""
        return self.network.apply({"params": params}, self.model_inputs(obs),
                                  method=PolicyNetwork.encode)

    def condition(self, params, obs: dict[str, jax.Array]) -> jax.Array:
        """The UNet's FiLM terms (B, Σ 2 C_i) of the observations' condition, once per observation."""
        return self.network.apply({"params": params}, self.encode(params, obs),
                                  method=PolicyNetwork.condition)

    def denoiser(self, params, conditioning):
        """The network as the samplers call it: ``(x_t (B, H, A), t (B,) int32) -> (B, H, A)``
        (epsilon, or the velocity for flow) under the FiLM terms ``conditioning`` (B, Σ 2 C_i)."""
        def denoise(x_t, t):
            return self.network.apply({"params": params}, x_t, t, conditioning, method=PolicyNetwork.denoise)
        return denoise

    def sampling_params(self, params):
        """``params`` as the denoising loop reads them: the UNet's weights cast to the computation
        dtype once (``models.unet.cast_weights``; the same outputs, and no change in float32)
        rather than by its layers at every step."""
        return {**params, "unet": cast_weights(params["unet"], self.config.jnp_dtype)}

    def loss_per_example(self, params, window: dict[str, jax.Array], keys: jax.Array) -> jax.Array:
        """The sampler's loss of each window, each with its own noise key.

        Args:
          window: a batch of ``sample_window`` outputs (cropped uint8 images, ee_pos,
            action float32[B, prediction_horizon, A] in world units).
          keys: (B,) PRNG keys, one per example, so the noise of an example does not depend on
            which other examples share its batch (or its device).

        Returns:
          float32[B].
        """
        conditioning = self.condition(params, window)
        x0 = self.normalizer.normalize_action(window["action"])
        sampler = self.sampler

        def one(key, x0_i, conditioning_i):
            return sampler.loss(self.denoiser(params, conditioning_i[None]), key, x0_i[None])

        return jax.vmap(one)(keys, x0, conditioning)

    def predict_action(self, params, obs: dict[str, jax.Array], rng: jax.Array) -> jax.Array:
        """The next ``n_action_steps`` actions, in world units.

        Args:
          params: the network's parameters (use the EMA parameters).
          obs: the variant's streams, each uint8[obs_steps, H, W, 3] (oldest first), and
            'ee_pos' float32[obs_steps, 3] in metres.
          rng: the sampler's key.

        Returns:
          float32[n_action_steps, A]: a_t, ..., a_{t + n_action_steps - 1}.
        """
        cfg = self.config
        crops = {s: center_crop(obs[s], *cfg.crop_size)[None] for s in cfg.streams}
        crops["ee_pos"] = obs["ee_pos"][None]
        conditioning = self.condition(params, crops)
        x0 = self.sampler.sample(self.denoiser(self.sampling_params(params), conditioning), rng,
                                 (1, cfg.prediction_horizon, self.action_dim))
        actions = self.normalizer.unnormalize_action(x0[0])
        first = cfg.obs_steps - 1
        return actions[first:first + cfg.n_action_steps]

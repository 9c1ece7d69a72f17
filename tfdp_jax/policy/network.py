"""The policy network: per-stream image encoders + an ee_pos MLP -> global condition -> FiLM UNet.

For observations o_{t-n+1..t} of the variant's image streams S and end-effector positions,

    c = concat_{k = t-n+1..t} [ enc_s(I_k^s) for s in S ] ++ [ mlp(p_k) ]        (B, n · (|S| F + P))
    ε̂ = unet(x_t, t, c)                                                           (B, horizon, A)

with one ImageEncoder (ResNet-GN trunk + pooling) per stream (weights not shared between streams, shared across the
n observation steps), F = 512 for average pooling of ResNet-18, P the MLP's last width.
The condition, and the UNet's FiLM terms of it (``condition``: its c-rows, ``models/unet.py``),
are computed once per observation and reused for every denoising step (``encode`` ->
``condition`` -> ``denoise``).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from tfdp_jax.models import MLP, ConditionalUnet1D, ImageEncoder
from tfdp_jax.policy.config import PolicyConfig


class ObservationEncoder(nn.Module):
    """{stream: (B, n, h, w, 3) float [0, 1], 'ee_pos': (B, n, 3) normalised} -> (B, G) condition."""

    config: PolicyConfig

    @nn.compact
    def __call__(self, obs: dict[str, jax.Array]) -> jax.Array:
        cfg = self.config
        features = [ImageEncoder(pool=cfg.image_pool, num_keypoints=cfg.num_keypoints,
                                 dtype=cfg.jnp_dtype, stage_widths=cfg.trunk_widths,
                                 name=f"{stream}_encoder")(obs[stream])
                    for stream in cfg.streams]
        features.append(MLP(cfg.ee_pos_widths, cfg.jnp_dtype, name="ee_pos_mlp")(obs["ee_pos"]))
        features = jnp.concatenate(features, axis=-1)
        return features.reshape(features.shape[0], -1)


def unet_of(cfg: PolicyConfig) -> ConditionalUnet1D:
    """The noise predictor of ``cfg``: its UNet widths, computing in its dtype with its convolutions
    (``PolicyConfig.conv_impl``)."""
    return ConditionalUnet1D(down_dims=cfg.down_dims, kernel_size=cfg.kernel_size, n_groups=cfg.n_groups,
                             step_embed_dim=cfg.step_embed_dim, dtype=cfg.jnp_dtype, conv_impl=cfg.conv_impl)


class PolicyNetwork(nn.Module):
    """The noise (or velocity) predictor conditioned on encoded observations."""

    config: PolicyConfig

    def setup(self):
        cfg = self.config
        self.encoder = ObservationEncoder(cfg)
        self.unet = unet_of(cfg)

    def encode(self, obs: dict[str, jax.Array]) -> jax.Array:
        """(B, G) global condition."""
        return self.encoder(obs)

    def condition(self, cond: jax.Array) -> jax.Array:
        """(B, G) -> (B, Σ 2 C_i): the condition's share of every FiLM layer."""
        return self.unet.condition(cond)

    def denoise(self, x_t: jax.Array, t: jax.Array, conditioning: jax.Array) -> jax.Array:
        return self.unet(x_t, t, conditioning=conditioning)

    def __call__(self, obs, x_t, t):
        return self.unet(x_t, t, self.encode(obs))

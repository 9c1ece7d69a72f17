"""Flax networks of the policy: ResNet-18-GN image encoder, poolings, and the FiLM 1-D UNet."""

from tfdp_jax.models.embedding import CONTINUOUS_TIME_SCALE, StepEncoder, diffusion_time, sinusoidal_embedding
from tfdp_jax.models.encoder import ImageEncoder
from tfdp_jax.models.mlp import MLP
from tfdp_jax.models.pooling import SpatialSoftmax, global_average_pool, spatial_softmax
from tfdp_jax.models.resnet import CHANNELS_PER_GROUP, BasicBlock, ResNet18
from tfdp_jax.models.unet import ConditionalResidualBlock1D, ConditionalUnet1D, Conv1dBlock, cast_weights

__all__ = [
    "BasicBlock",
    "CHANNELS_PER_GROUP",
    "CONTINUOUS_TIME_SCALE",
    "ConditionalResidualBlock1D",
    "ConditionalUnet1D",
    "Conv1dBlock",
    "ImageEncoder",
    "MLP",
    "ResNet18",
    "SpatialSoftmax",
    "StepEncoder",
    "cast_weights",
    "diffusion_time",
    "global_average_pool",
    "sinusoidal_embedding",
    "spatial_softmax",
]

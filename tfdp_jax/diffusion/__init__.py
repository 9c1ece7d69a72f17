"""Generative cores of the policy: noise schedules, DDPM, DDIM and flow matching.

`make_sampler(kind, ...)` builds any of them behind one interface (`loss`, `loss_per_example`,
`sample`); see `sampler.py` for the conventions.
"""

from tfdp_jax.diffusion.ddim import DDIMSampler
from tfdp_jax.diffusion.ddpm import DDPMSampler
from tfdp_jax.diffusion.flow import FlowMatchingSampler
from tfdp_jax.diffusion.forward_process import add_noise, predict_x0
from tfdp_jax.diffusion.sampler import KINDS, Sampler, make_sampler
from tfdp_jax.diffusion.schedules import (
    NoiseSchedule,
    linear_schedule,
    schedule_from_betas,
    squared_cosine_schedule,
)
from tfdp_jax.diffusion.timesteps import inference_timesteps

__all__ = [
    "KINDS",
    "DDIMSampler",
    "DDPMSampler",
    "FlowMatchingSampler",
    "NoiseSchedule",
    "Sampler",
    "add_noise",
    "inference_timesteps",
    "linear_schedule",
    "make_sampler",
    "predict_x0",
    "schedule_from_betas",
    "squared_cosine_schedule",
]

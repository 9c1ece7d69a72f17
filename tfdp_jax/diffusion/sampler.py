"""One constructor for the three generative cores: DDPM, DDIM and flow matching.

Every sampler offers
    loss(denoise_fn, rng, x0) -> scalar           mean squared error of the prediction target,
    loss_per_example(denoise_fn, rng, x0) -> (B,)
    sample(denoise_fn, rng, shape) -> x0           one `lax.scan`; jittable, vmappable over rng,
and the attributes `kind`, `schedule`, `num_train_steps`, `num_inference_steps`.
`denoise_fn(x_t, t)` receives x_t of shape (B, ...) and t of shape (B,): int32 steps in
[0, K - 1] for "ddpm" and "ddim" (it returns epsilon), float32 times in [0, 1] for "flow" (it
returns the velocity x0 - noise). Conditioning is closed over by the caller. A sampler is a
frozen pytree: close over it in a jitted function, or pass it as an argument.
"""

from typing import Union

from tfdp_jax.diffusion.ddim import DDIMSampler
from tfdp_jax.diffusion.ddpm import DDPMSampler
from tfdp_jax.diffusion.flow import INTEGRATORS, FlowMatchingSampler
from tfdp_jax.diffusion.schedules import NoiseSchedule, linear_schedule, squared_cosine_schedule
from tfdp_jax.diffusion.timesteps import inference_timesteps

Sampler = Union[DDPMSampler, DDIMSampler, FlowMatchingSampler]
KINDS = ("ddpm", "ddim", "flow")
BETA_SCHEDULES = {"squared_cosine": squared_cosine_schedule, "linear": linear_schedule}
_OPTIONS = {
    "ddpm": ("beta_schedule",),
    "ddim": ("beta_schedule", "eta", "timestep_spacing"),
    "flow": ("integrator",),
}


def make_sampler(
    kind: str,
    num_train_steps: int | None = 100,
    num_inference_steps: int | None = None,
    clip_sample: bool = True,
    unroll: int = 1,
    **options,
) -> Sampler:
    """Builds the sampler of `kind` with the paper's defaults.

    Args:
      kind: "ddpm", "ddim" or "flow".
      num_train_steps: K diffusion steps (100). For "flow", the grid of training times
        {0, 1/K, ..., (K - 1)/K}, or None for continuous t ~ U[0, 1).
      num_inference_steps: sampling steps; None means K for "ddpm" and 10 for "ddim" and "flow".
      clip_sample: clip x0 estimates (ddpm, ddim) or the final sample (flow) to [-1, 1].
      unroll: denoising steps per iteration of the sampling loop (1; the samplers' ``unroll``).
        Fully unrolled, a many-step sampler whose denoiser is a few elementwise operations can
        exhaust the compiler's memory (``benchmarks/RESULTS.md``); meant for few-step samplers.
      **options: for "ddpm", beta_schedule: "squared_cosine" (the default), "linear", or a
        `NoiseSchedule` of K steps. For "ddim", beta_schedule, eta (0.0) and timestep_spacing
        ("leading", the default, or "trailing"). For "flow", integrator ("euler" or "heun").

    Raises:
      ValueError: for an unknown kind or option, or a number of steps out of range.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    unknown = sorted(set(options) - set(_OPTIONS[kind]))
    if unknown:
        raise ValueError(f"options {unknown} do not apply to {kind!r}; allowed: {_OPTIONS[kind]}")
    if num_train_steps is not None and not (
        isinstance(num_train_steps, int) and num_train_steps >= 1
    ):
        raise ValueError(f"num_train_steps must be a positive int, got {num_train_steps!r}")
    if not (isinstance(unroll, int) and not isinstance(unroll, bool) and unroll >= 1):
        raise ValueError(f"unroll must be a positive int (steps per loop iteration), got {unroll!r}")

    if kind == "flow":
        n = 10 if num_inference_steps is None else num_inference_steps
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"num_inference_steps must be a positive int, got {n!r}")
        integrator = options.get("integrator", "euler")
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
        return FlowMatchingSampler(n, num_train_steps, clip_sample, integrator, unroll)

    if num_train_steps is None:
        raise ValueError(f"num_train_steps must be a positive int for {kind!r}, got None")
    schedule = _noise_schedule(options.get("beta_schedule", "squared_cosine"), num_train_steps)
    if kind == "ddpm":
        n = num_train_steps if num_inference_steps is None else num_inference_steps
        inference_timesteps(num_train_steps, n)
        return DDPMSampler(schedule, n, clip_sample, unroll)

    n = 10 if num_inference_steps is None else num_inference_steps
    eta = float(options.get("eta", 0.0))
    if not 0.0 <= eta <= 1.0:
        raise ValueError(f"eta must lie in [0, 1], got {eta}")
    spacing = options.get("timestep_spacing", "leading")
    inference_timesteps(num_train_steps, n, spacing)
    return DDIMSampler(schedule, n, clip_sample, eta, spacing, unroll)


def _noise_schedule(beta_schedule, num_train_steps: int) -> NoiseSchedule:
    if isinstance(beta_schedule, NoiseSchedule):
        if beta_schedule.num_steps != num_train_steps:
            raise ValueError(
                f"beta_schedule must have num_train_steps={num_train_steps} steps, "
                f"got {beta_schedule.num_steps}"
            )
        return beta_schedule
    if beta_schedule not in BETA_SCHEDULES:
        raise ValueError(
            f"beta_schedule must be one of {tuple(BETA_SCHEDULES)} or a NoiseSchedule, "
            f"got {beta_schedule!r}"
        )
    return BETA_SCHEDULES[beta_schedule](num_train_steps)

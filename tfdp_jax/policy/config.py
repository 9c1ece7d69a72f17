"""The policy's configuration: one frozen dataclass with the paper's values as defaults, and the
policy halves of the presets (``tfdp_jax.presets`` pairs them with their training halves).

Variants (paper, "Methods for Comparison"), all built from the same episode data:

    dp          {global, side, wrist, ee_pos}                     Diffusion Policy
    dp_histact  the same with a window of the past 8 observations  DP with history
    tfdp_trace  {global, side, wrist, trace, ee_pos}              TF-DP with the trace image only
    tfdp        {focused_global, side, wrist, trace, ee_pos}      full TF-DP (Ĩ = I ⊙ F replaces I)

Actions follow Diffusion Policy's alignment: the model denoises ``horizon`` actions starting at
the oldest observation, a_{t - n_obs + 1} ... a_{t - n_obs + horizon}, and executes the
``n_action_steps`` from the current one, a_t ... a_{t + n_action_steps - 1}. That needs
horizon >= n_obs + n_action_steps - 1; dp_histact's 8 observations therefore lengthen its horizon
to 12 (``prediction_horizon``: the smallest multiple of 4, as the UNet needs, covering it).
"""

from __future__ import annotations

import dataclasses
import json
import math

import jax
import jax.numpy as jnp

from tfdp_jax.data.render import TraceRendering
from tfdp_jax.diffusion import KINDS
from tfdp_jax.data import crop_shape
from tfdp_jax.models.conv1d import IMPLS as CONV_IMPLS
from tfdp_jax.models.encoder import POOLS
from tfdp_jax.models.resnet import STAGE_WIDTHS

VARIANT_STREAMS = {
    "dp": ("global", "side", "wrist"),
    "dp_histact": ("global", "side", "wrist"),
    "tfdp_trace": ("global", "side", "wrist", "trace"),
    "tfdp": ("focused_global", "side", "wrist", "trace"),
}
"""The image streams each variant encodes (every variant also encodes ee_pos)."""

VARIANTS = tuple(VARIANT_STREAMS)
DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}
_UNET_MULTIPLE = 4


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Everything that defines a policy; defaults are the paper's (or Diffusion Policy's image
    configuration where the paper is silent).

    Attributes:
      variant: 'dp', 'dp_histact', 'tfdp_trace' or 'tfdp'.
      horizon: predicted actions per denoising (8).
      n_obs_steps: observations conditioned on (3).
      n_action_steps: actions executed per prediction (4; the paper's table says 8).
      histact_obs_steps: dp_histact's observation window (8, "the past 8 observations").
      image_size: side of the square images; training takes it from the data.
      crop_fraction: random crop (training) / centre crop (inference) keeping this much of each side.
      rendering: how the trace image and the trace-focused global image are rendered.
      sampler: 'ddpm', 'ddim' or 'flow'.
      num_train_steps: diffusion steps K (100).
      num_inference_steps: sampling steps; None is the sampler's default (K for ddpm, 10 otherwise).
      clip_sample: clip x0 to [-1, 1].
      image_pool: 'avg' (512 features per image) or 'spatial_softmax'.
      num_keypoints: keypoints of 'spatial_softmax'.
      trunk_widths: the ResNet trunk's stem and stage widths (ResNet-18's by default; the smoke
        and quick presets shrink them; multiples of 16 for GroupNorm's 16-channel groups).
      ee_pos_widths: the end-effector MLP's layer widths.
      down_dims, kernel_size, n_groups, step_embed_dim: the ConditionalUnet1D.
      unet_conv_impl: how the UNet's convolutions compute, 'xla' (XLA's convolution), 'matmul'
        (im2col matmuls, ``models/conv1d.py``) or 'auto' (``conv_impl``: 'matmul' on the CPU,
        'xla' elsewhere); the same parameters and outputs either way, so it is not part of a
        trained model (a run resumes, and a checkpoint evaluates, with any).
      dtype: 'float32' or 'bfloat16' computation (parameters stay float32).
    """

    variant: str = "tfdp"
    horizon: int = 8
    n_obs_steps: int = 3
    n_action_steps: int = 4
    histact_obs_steps: int = 8
    image_size: int = 128
    crop_fraction: float = 0.9
    rendering: TraceRendering = TraceRendering()
    sampler: str = "ddpm"
    num_train_steps: int = 100
    num_inference_steps: int | None = None
    clip_sample: bool = True
    image_pool: str = "avg"
    num_keypoints: int = 32
    trunk_widths: tuple[int, ...] = STAGE_WIDTHS
    ee_pos_widths: tuple[int, ...] = (64, 64)
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    unet_conv_impl: str = "auto"
    dtype: str = "float32"

    def __post_init__(self):
        choices = {"variant": VARIANTS, "sampler": KINDS, "image_pool": POOLS,
                   "unet_conv_impl": ("auto", *CONV_IMPLS),
                   "dtype": tuple(DTYPES)}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name in ("horizon", "n_obs_steps", "n_action_steps", "histact_obs_steps", "image_size"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive int, got {getattr(self, name)!r}")
        if self.n_obs_steps + self.n_action_steps - 1 > self.horizon:
            raise ValueError(f"horizon must be >= n_obs_steps + n_action_steps - 1 = "
                             f"{self.n_obs_steps + self.n_action_steps - 1}, got {self.horizon}")
        if not 0.0 < self.crop_fraction <= 1.0:
            raise ValueError(f"crop_fraction must lie in (0, 1], got {self.crop_fraction}")
        if len(self.trunk_widths) != 4 or any(w % 16 for w in self.trunk_widths):
            raise ValueError(f"trunk_widths must be 4 multiples of 16, got {self.trunk_widths}")

    @property
    def streams(self) -> tuple[str, ...]:
        """The variant's image streams."""
        return VARIANT_STREAMS[self.variant]

    @property
    def uses_trace(self) -> bool:
        """Whether the variant needs the rendered trace views online."""
        return "trace" in self.streams

    @property
    def obs_steps(self) -> int:
        """Observations per prediction: histact_obs_steps for dp_histact, else n_obs_steps."""
        return self.histact_obs_steps if self.variant == "dp_histact" else self.n_obs_steps

    @property
    def prediction_horizon(self) -> int:
        """``horizon``, lengthened to a multiple of 4 covering obs_steps + n_action_steps - 1."""
        needed = self.obs_steps + self.n_action_steps - 1
        return max(self.horizon, _UNET_MULTIPLE * math.ceil(needed / _UNET_MULTIPLE))

    @property
    def crop_size(self) -> tuple[int, int]:
        """(h, w) of the crops the image encoders see."""
        return crop_shape(self.image_size, self.image_size, self.crop_fraction)

    @property
    def jnp_dtype(self):
        return DTYPES[self.dtype]

    @property
    def conv_impl(self) -> str:
        """``unet_conv_impl`` with 'auto' resolved for JAX's default backend: 'matmul' on the CPU,
        where it samples faster (``benchmarks/RESULTS.md``, conv_bench), 'xla' elsewhere."""
        if self.unet_conv_impl != "auto":
            return self.unet_conv_impl
        return "matmul" if jax.default_backend() == "cpu" else "xla"

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2)

    @classmethod
    def from_json(cls, text: str) -> "PolicyConfig":
        fields = json.loads(text)
        fields["rendering"] = TraceRendering(**fields["rendering"])
        for name in ("trunk_widths", "ee_pos_widths", "down_dims"):
            fields[name] = tuple(fields[name])
        return cls(**fields)


PAPER = PolicyConfig()
"""The paper's configuration (ResNet-18 per stream, UNet (512, 1024, 2048), DDPM 100 steps)."""

SMOKE = PolicyConfig(
    image_size=32, trunk_widths=(16, 16, 32, 32), ee_pos_widths=(16,),
    down_dims=(16, 32, 64), kernel_size=3, n_groups=4, step_embed_dim=16, num_train_steps=20)
"""Tiny networks for tests and pipeline checks: every code path, none of the capacity."""

QUICK = PolicyConfig(
    image_size=64, trunk_widths=(32, 32, 64, 128), ee_pos_widths=(32, 32),
    down_dims=(64, 128, 256), n_groups=8, step_embed_dim=64, num_train_steps=50, sampler="ddim",
    crop_fraction=1.0, rendering=TraceRendering(focus_floor=0.3))
"""A small policy sized to train in minutes on a CPU. It samples with DDIM-10 (the same
epsilon network and loss as DDPM; DDPM's 50 steps make CPU evaluations slow). No random crop and a
field floor of 0.3 (the focused global view keeps 30 % of the scene away from the trace): the
evidence for these choices is in ``experiments/RESULTS.md``."""

GPU = dataclasses.replace(PAPER, sampler="ddim", dtype="bfloat16", crop_fraction=1.0, horizon=16,
                          n_action_steps=8, rendering=TraceRendering(focus_floor=0.3))
"""The paper's networks with the settings of the recipe measured to solve the keyboard task on one
GPU (with the 'gpu' training preset; ``experiments/RESULTS.md``): bfloat16 computation (float32
parameters), no random crop, field floor 0.3, DDIM-10 sampling of the same 100-step epsilon
network (the paper's DDIM setting), and 8 executed actions per chunk (the paper's table; its
appendix executes 4) out of a 16-step prediction (Diffusion Policy's; the paper's appendix
predicts 8, which from 3 observations holds at most 6 executed actions)."""

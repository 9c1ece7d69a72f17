"""Observation variants, the normaliser, the policy's pure functions and the online runner."""

from tfdp_jax.policy.config import PAPER, QUICK, SMOKE, VARIANT_STREAMS, VARIANTS, PolicyConfig
from tfdp_jax.policy.network import ObservationEncoder, PolicyNetwork
from tfdp_jax.policy.normalizer import Normalizer
from tfdp_jax.policy.policy import Policy
from tfdp_jax.policy.runner import SEED_AXES, Runner, RunnerState

__all__ = [
    "Normalizer", "ObservationEncoder", "PAPER", "Policy", "PolicyConfig",
    "PolicyNetwork", "QUICK", "Runner", "RunnerState", "SEED_AXES", "SMOKE", "VARIANTS",
    "VARIANT_STREAMS",
]

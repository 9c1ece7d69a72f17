"""tfdp-jax: the Trace-Focused Diffusion Policy in JAX/Flax, with an MJX simulation of its tasks."""

__version__ = "0.1.0"

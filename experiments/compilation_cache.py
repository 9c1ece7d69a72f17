"""A persistent XLA compilation cache for the experiment CLIs, on by default.

Most of a CLI's first minutes on a CPU are XLA compiling (the expert's episodes, the training
step, the closed-loop evaluation: 45 to 110 s each, ``benchmarks/RESULTS.md``). With a persistent
cache a second run with the same task and policy configurations loads those programs from disk.

The directory, in order of precedence:
  - the one JAX is already configured with (``jax.config.update('jax_compilation_cache_dir', ...)``,
    as the test suite does);
  - ``$JAX_COMPILATION_CACHE_DIR`` when set; set it empty to turn the cache off;
  - ``$XDG_CACHE_HOME/tfdp_jax/xla`` (``~/.cache/tfdp_jax/xla`` when XDG_CACHE_HOME is unset).
Programs that compile in less than JAX's threshold (``jax_persistent_cache_min_compile_time_secs``,
1 s by default) are not stored.
"""

from __future__ import annotations

import os

import jax

ENV_VAR = "JAX_COMPILATION_CACHE_DIR"


def use_compilation_cache() -> str | None:
    """Points JAX at the cache directory above unless one is configured; returns the directory
    in use, or None when the cache is off."""
    configured = jax.config.jax_compilation_cache_dir
    if configured or ENV_VAR in os.environ:
        return configured or None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = os.path.join(base, "tfdp_jax", "xla")
    jax.config.update("jax_compilation_cache_dir", path)
    return path

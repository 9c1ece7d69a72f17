"""``jax.jit`` with XLA compiler options, for a function that may also be called inside another
program's trace.

JAX takes ``compiler_options`` on top-level programs only: a function jitted with them and called
while another program traces (under ``jax.jit``, ``jax.eval_shape``, ``jax.make_jaxpr``) raises.
``top_level_jit`` compiles ``fun`` with its options when called with concrete arguments, and traces
``fun`` inline when any argument is a tracer, so that the outer program's compilation applies.
"""

from __future__ import annotations

import contextlib
import functools
from typing import Callable

import jax

UNOPTIMISED = {"xla_backend_optimization_level": 0}
"""XLA options for a program that runs once: LLVM -O0 compiles in about half the time and runs
slower (``benchmarks/RESULTS.md``, "The test suite")."""


def top_level_jit(fun: Callable, *, compiler_options: dict | Callable[[], dict | None] | None = None,
                  context: Callable[[], contextlib.AbstractContextManager] = contextlib.nullcontext,
                  **jit_kwargs) -> Callable:
    """``jax.jit(fun, compiler_options=..., **jit_kwargs)`` at the top level; ``fun`` itself,
    inline, when called with traced arguments.

    Args:
      fun: the function to compile.
      compiler_options: XLA options, or a function giving them, called at the first top-level
        call (so that importing a module that uses it does not start JAX's backends).
      context: a context manager entered around each top-level call and lowering (the trace of
        ``fun`` happens inside it), not around an inline call.
      **jit_kwargs: ``jax.jit``'s other arguments (``static_argnums``, ...).

    Returns:
      ``fun``'s wrapper, with ``lower(*args)`` for compiling ahead of time.
    """
    @functools.cache
    def jitted():
        options = compiler_options() if callable(compiler_options) else compiler_options
        return jax.jit(fun, compiler_options=options, **jit_kwargs)

    @functools.wraps(fun)
    def call(*args, **kwargs):
        if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves((args, kwargs))):
            return fun(*args, **kwargs)
        with context():
            return jitted()(*args, **kwargs)

    def lower(*args, **kwargs):
        with context():
            return jitted().lower(*args, **kwargs)

    call.lower = lower
    return call

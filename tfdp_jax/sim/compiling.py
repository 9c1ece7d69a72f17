"""Compiling programs that step an ``Env``: on the CPU, its physics substeps looped.

``Env.step`` runs ``env.substeps`` physics steps (``mjx.step``) per control step. Unrolled, XLA
compiles that many copies of ``mjx.step``; looped (a ``lax.scan``), one. On XLA:CPU a loop of
physics steps nested in a rollout's loop runs about 90x slower than the unrolled steps, unless
XLA's while-loop-invariant code motion pass is off for that program: then the rollout runs about as
fast as unrolled and compiles in less than half the time (the figures are in
``benchmarks/RESULTS.md``, "Simulation"). So:

- ``jit`` is ``jax.jit`` for programs that step an env. On the CPU it traces them with the substeps
  looped (``substeps_looped()`` is true while it traces) and compiles them with that pass off
  (``compiler_options()``); on other backends it is plain ``jax.jit``.
- ``Env.step`` loops its substeps only while ``substeps_looped()``; any other program (a plain
  ``jax.jit`` of a function that steps an env) gets them unrolled, never the slow combination.

A program compiled ahead of time (``jax.jit(f).lower(...).compile()``) does the same with
``looped_substeps()`` around the lowering and ``compile(compiler_options())``. JAX caches a jitted
function's trace by its arguments, not by this setting, so a function under a plain ``jax.jit``
that steps an env should not be called both inside and outside such programs.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools

import jax

from tfdp_jax.jitting import top_level_jit

_LOOPED = contextvars.ContextVar("tfdp_jax_substeps_looped", default=False)

# The pass whose hoisting, in a loop nested in a loop, makes XLA:CPU run MJX's contacts slowly.
CPU_COMPILER_OPTIONS = {"xla_disable_hlo_passes": "while-loop-invariant-code-motion"}


def substeps_looped() -> bool:
    """Whether ``Env.step`` being traced now should loop its substeps rather than unroll them."""
    return _LOOPED.get()


def _on_cpu() -> bool:
    return jax.default_backend() == "cpu"


def compiler_options() -> dict | None:
    """XLA options for a program traced under ``looped_substeps()``: the pass off on the CPU,
    None (the defaults) elsewhere."""
    return dict(CPU_COMPILER_OPTIONS) if _on_cpu() else None


@contextlib.contextmanager
def looped_substeps():
    """Within it, ``Env.step`` traces with its substeps looped on the CPU (unrolled elsewhere)."""
    token = _LOOPED.set(_on_cpu())
    try:
        yield
    finally:
        _LOOPED.reset(token)


def jit(fun=None, **jit_kwargs):
    """``jax.jit(fun, **jit_kwargs)`` for a program that steps an env (see the module docstring).

    Usable as ``jit(f)``, ``@jit`` or ``@functools.partial(jit, static_argnums=0)``. Called inside
    another program's trace, it traces ``fun`` there, inline (``tfdp_jax.jitting.top_level_jit``):
    the outer program's compilation decides whether the substeps loop (a plain ``jax.jit`` around
    it keeps them unrolled). The backend is looked up at the first call, not at decoration, so
    importing a module that uses it does not start JAX's backends.
    """
    if fun is None:
        return functools.partial(jit, **jit_kwargs)
    return top_level_jit(fun, compiler_options=compiler_options, context=looped_substeps, **jit_kwargs)

"""``top_level_jit``: compiler options at the top level, an inline trace inside other programs."""

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tfdp_jax.jitting import top_level_jit

OPTIONS = {"xla_backend_optimization_level": 0}


def _recording():
    """A ``top_level_jit`` of x -> 2x + 1 with OPTIONS, and the list of its contexts' entries."""
    entered = []

    @contextlib.contextmanager
    def context():
        entered.append(True)
        yield

    return top_level_jit(lambda x: 2 * x + 1, compiler_options=OPTIONS, context=context), entered


def test_a_plain_jit_with_options_cannot_be_called_inside_another_program():
    """The JAX behaviour the wrapper exists for (if JAX lifts it, the wrapper can go)."""
    plain = jax.jit(lambda x: 2 * x + 1, compiler_options=OPTIONS)
    with pytest.raises(ValueError, match="compiler_options"):
        jax.jit(lambda x: plain(x) - 1)(jnp.ones(3))


def test_inside_other_programs_it_traces_inline_without_its_context():
    f, entered = _recording()
    x = jnp.arange(3.0)
    np.testing.assert_allclose(jax.jit(lambda x: f(x) - 1)(x), 2 * np.arange(3.0))
    assert jax.eval_shape(f, x).shape == (3,)
    # traced inline: the arithmetic itself, not a nested program
    assert [e.primitive.name for e in jax.make_jaxpr(f)(x).jaxpr.eqns] == ["mul", "add"]
    assert entered == []


def test_at_the_top_level_it_runs_and_lowers_in_its_context():
    f, entered = _recording()
    np.testing.assert_allclose(f(jnp.arange(3.0)), [1.0, 3.0, 5.0])
    assert len(entered) == 1
    lowered = f.lower(jnp.arange(3.0))
    assert len(entered) == 2
    np.testing.assert_allclose(lowered.compile()(jnp.ones(3)), [3.0, 3.0, 3.0])


def test_options_given_as_a_function_are_read_once_at_the_first_call():
    calls = []

    def options():
        calls.append(True)
        return OPTIONS

    f = top_level_jit(lambda x: x + 1, compiler_options=options)
    assert calls == []
    f(jnp.ones(2))
    f(jnp.ones(2))
    assert calls == [True]

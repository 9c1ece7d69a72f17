"""``tfdp_jax.sim.compiling``: programs compiled by its ``jit`` loop the env's physics substeps (on
the CPU, with XLA's loop-invariant code motion off) and step the env as the unrolled substeps of
a plain ``jax.jit`` do; every other program keeps them unrolled.

Reference: the same control steps compiled by plain ``jax.jit``, whose substeps are unrolled.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tfdp_jax.sim import compiling, demos, make_env

CONTROL_STEPS = 3


@pytest.fixture(scope="module")
def env():
    """Place-cube (the cube rests on the table: contacts from the first step), two substeps."""
    return make_env("place_cube", image_size=16, control_dt=0.04, max_steps=CONTROL_STEPS)


def _contains(jaxpr, primitive: str) -> bool:
    return any(eqn.primitive.name == primitive or any(_contains(sub, primitive) for sub in
               jax.extend.core.jaxprs_in_params(eqn.params)) for eqn in jaxpr.eqns)


def _substep_unrolls(jaxpr) -> list:
    """The ``unroll`` of every scan anywhere in ``jaxpr`` that runs 2 physics steps (its body holds
    the constraint solver's ``while``)."""
    found = []
    for eqn in jaxpr.eqns:
        if (eqn.primitive.name == "scan" and eqn.params["length"] == 2
                and _contains(eqn.params["jaxpr"].jaxpr, "while")):
            found.append(eqn.params["unroll"])
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            found += _substep_unrolls(sub)
    return found


def test_the_substeps_loop_only_while_tracing_for_a_looped_program(env):
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))  # tracing needs only the shapes
    action = jnp.asarray([0.5, 0.0, 0.3, 1.0])
    assert not compiling.substeps_looped()
    assert _substep_unrolls(jax.make_jaxpr(env.step)(state, action).jaxpr) == [2]
    with compiling.looped_substeps():
        assert compiling.substeps_looped() == (jax.default_backend() == "cpu")
        looped = _substep_unrolls(jax.make_jaxpr(env.step)(state, action).jaxpr)
    assert looped == ([1] if jax.default_backend() == "cpu" else [2])
    assert not compiling.substeps_looped()
    with pytest.raises(RuntimeError), compiling.looped_substeps():
        raise RuntimeError
    assert not compiling.substeps_looped()


def test_inside_another_program_the_outer_compilation_decides(env):
    """``compiling.jit`` called while another program traces is traced inline, in that program's
    setting: unrolled under a plain ``jax.jit`` (whose default passes would run a loop slowly),
    looped where the outer program loops them."""
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    actions = jnp.zeros((CONTROL_STEPS, 4))

    def outer():  # a new function per trace: JAX caches a function's trace by its arguments alone
        return lambda state, actions: demos.recorded_rollout(env, state, actions, False)

    assert _substep_unrolls(jax.make_jaxpr(outer())(state, actions).jaxpr) == [2]
    with compiling.looped_substeps():
        looped = _substep_unrolls(jax.make_jaxpr(outer())(state, actions).jaxpr)
    assert looped == ([1] if jax.default_backend() == "cpu" else [2])


def test_a_looped_program_steps_the_env_as_the_unrolled_one(env):
    key = jax.random.PRNGKey(4)
    # ``demos.expert_start(env, key)`` in two programs: the env's reset, which is the program
    # test_sim_place_cube compiles (a reset depends on neither the image size nor the control step),
    # then the expert's plan
    state = jax.jit(env.reset)(demos.episode_reset_key(key))
    plan = jax.jit(env.expert_plan)(state, jax.random.split(key)[1])
    # the expert's first steps, the gripper opening: the arm moves while the cube lies in contact
    actions = demos.plan_actions(plan, CONTROL_STEPS).at[:, 3].set(0.0)

    def final(state, actions):
        end, trajectory = demos.rollout(env, state, actions, render=False)
        return end.data.qpos, end.data.qvel, end.data.qfrc_constraint, trajectory["ee_pos"]

    looped = jax.device_get(compiling.jit(final)(state, actions))
    unrolled = jax.device_get(jax.jit(final)(state, actions))
    assert np.abs(unrolled[2]).max() > 1e-2  # constraint forces: the cube's contacts with the table
    for got, want in zip(looped, unrolled):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert np.abs(unrolled[0] - np.asarray(state.data.qpos)).max() > 1e-3  # the arm moved

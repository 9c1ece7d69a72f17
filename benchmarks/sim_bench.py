"""Throughput of the MJX keyboard env: physics steps/s and control steps/s with three cameras.

Usage (from the repository root; runs unchanged on CPU and GPU):

    python -m benchmarks.sim_bench [--batches 1,64,1024] [--image-size 128] [--steps 10]
                                   [--cases physics control ...] [--quick] [--json FILE]

For each batch B (envs vmapped in one jitted call):
- ``physics``: a ``lax.scan`` of ``steps * substeps`` raw ``mjx.step`` calls on the keyboard
  scene; reports physics steps per second summed over the batch.
- ``physics (no vmap)``, batch 1 only: the same scan for one env without ``vmap``, the baseline
  that shows what ``vmap`` costs MJX on the CPU.
- ``substeps looped`` / ``substeps unrolled``, batch 1 only, no ``vmap``: the
  same physics steps as a scan over control steps of a scan over ``substeps`` physics steps,
  the inner scan looped or unrolled: what nesting one loop of physics steps in another costs to
  compile and to run. ``looped, LICM off``: looped, compiled by ``tfdp_jax.sim.compiling.jit``
  (on the CPU without XLA's while-loop-invariant code motion), as the env's rollouts are.
- ``control``: a ``lax.scan`` of ``steps`` control steps, each rendering the three cameras
  (``env.observe``) and then stepping the env (IK + ``substeps`` physics steps) towards a fixed
  target; reports control steps per second summed over the batch (and frames = 3 x that).
Times are the median wall time per call after compilation (``benchmarks.timing``); the first
call's time (compile + run) is reported too. ``--cases`` keeps only the rows named (e.g.
``--cases physics control``: the batch-1 diagnostics cost two minutes of compiling on a GPU).
``--quick`` (for a small CPU) uses batches 1 and 8, and 5 control steps.
"""

from __future__ import annotations

import argparse
import functools

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from benchmarks.timing import compile_seconds, run_meta, save_rows, time_call
from tfdp_jax.sim import compiling, make_env


def physics_call(env, batch: int, steps: int):
    model = env.mjx_model
    data = jax.vmap(lambda k: env.reset(k).data)(jax.random.split(jax.random.PRNGKey(0), batch))

    @jax.jit
    def run(data):
        return jax.vmap(lambda d: jax.lax.scan(lambda d, _: (mjx.step(model, d), None), d, None,
                                               length=steps)[0])(data)

    return lambda: run(data).qpos


def single_physics_call(env, batch: int, steps: int):
    """The baseline: one env, no ``vmap`` (``batch`` is ignored; it is 1)."""
    model = env.mjx_model
    data = env.reset(jax.random.PRNGKey(0)).data
    run = jax.jit(lambda d: jax.lax.scan(lambda d, _: (mjx.step(model, d), None), d, None,
                                         length=steps)[0])
    return lambda: run(data).qpos


def nested_physics_call(env, batch: int, steps: int, unroll: bool, jit=jax.jit):
    """One env (``batch`` is ignored; it is 1), ``steps // env.substeps`` control steps of
    ``env.substeps`` physics steps each, compiled by ``jit``."""
    model = env.mjx_model
    data = env.reset(jax.random.PRNGKey(0)).data

    def control_step(d, _):
        return jax.lax.scan(lambda d, _: (mjx.step(model, d), None), d, None,
                            length=env.substeps, unroll=unroll)[0], None

    run = jit(lambda d: jax.lax.scan(control_step, d, None, length=steps // env.substeps)[0])
    return lambda: run(data).qpos


def control_call(env, batch: int, steps: int):
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
    target = jnp.asarray(np.append(env.home_tcp + np.array([0.1, 0.05, -0.2]), 1.0), jnp.float32)

    def episode(state):
        def step(s, _):  # every camera's pixels feed the output, so XLA renders all three
            obs = env.observe(s)
            return env.step(s, target), sum(obs[name].sum(dtype=jnp.int32) for name in env.camera_names)
        return jax.lax.scan(step, state, None, length=steps)

    run = jax.jit(jax.vmap(episode))
    return lambda: run(states)[1]


CASES = ("physics (no vmap)", "substeps looped", "substeps unrolled", "looped, LICM off", "physics",
         "control")


def parse_args(argv=None) -> argparse.Namespace:
    """The command line's options (``argv``: the arguments, default ``sys.argv[1:]``)."""
    parser = argparse.ArgumentParser(description=__doc__, allow_abbrev=False,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", default="1,64,1024")
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--steps", type=int, default=10, help="control steps per timed call")
    parser.add_argument("--cases", nargs="+", choices=CASES, default=CASES, metavar="CASE",
                        help="the rows to run (default: all): " + "; ".join(CASES))
    parser.add_argument("--quick", action="store_true", help="batches 1,8 and 5 control steps")
    parser.add_argument("--json", help="write the results here")
    return parser.parse_args(argv)


def main(argv=None) -> None:
    args = parse_args(argv)
    batches = [1, 8] if args.quick else [int(b) for b in args.batches.split(",")]
    steps = 5 if args.quick else args.steps

    env = make_env("keyboard", image_size=args.image_size)
    meta = run_meta(image_size=args.image_size, substeps=env.substeps,
                    timestep=float(env.mj_model.opt.timestep), cameras=3,
                    units=dict(physics="physics steps / s (all envs)",
                               control="control steps / s (all envs), 3 cameras rendered each"))
    rows = []
    print(f"{'what':17s} {'batch':>6s} {'per s':>12s} {'ms/call':>10s} {'first call s':>13s}")
    for batch in batches:
        cases = [("physics", physics_call, steps * env.substeps), ("control", control_call, steps)]
        if batch == 1:
            cases[:0] = [
                ("physics (no vmap)", single_physics_call, steps * env.substeps),
                ("substeps looped", functools.partial(nested_physics_call, unroll=False),
                 steps * env.substeps),
                ("substeps unrolled", functools.partial(nested_physics_call, unroll=True),
                 steps * env.substeps),
                ("looped, LICM off", functools.partial(nested_physics_call, unroll=False,
                                                       jit=compiling.jit), steps * env.substeps),
            ]
        for what, make, per_call in [case for case in cases if case[0] in args.cases]:
            call = make(env, batch, per_call)
            first = compile_seconds(call)
            timing = time_call(call, rounds=3, min_round_seconds=0.5)
            rate = batch * per_call / timing["median"]
            rows.append(dict(what=what, batch=batch, steps_per_call=per_call, per_second=rate,
                             ms_per_call=1e3 * timing["median"], first_call_s=first))
            print(f"{what:17s} {batch:6d} {rate:12.1f} {1e3 * timing['median']:10.1f} {first:13.1f}", flush=True)
            save_rows(meta, rows, args.json)


if __name__ == "__main__":
    main()

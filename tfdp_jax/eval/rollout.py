"""Closed-loop evaluation: every seed's episode in one compiled call.

For seeds s_1..s_N the episodes run in lockstep. Seed s resets the environment with
``k_s = fold_in(PRNGKey(RESET_STREAM), s)`` (or with a reset key given for it, e.g. the key a
demonstration was collected from, to replay that demonstration's scene) and draws the sampler's noise of control step t from
``fold_in(fold_in(PRNGKey(sampler_rng_seed), s), t)``, so an episode depends on its own seed only,
never on which other seeds share the batch. Control step t = 0 .. T - 1 (T = env.max_steps) does

    o_t = env.observe(x_t)                      render global, side, wrist; ee_pos = TCP
    a_t, r_{t+1} = runner.step(r_t, o_t, key_t) trace + field update; re-plans every n steps
    x_{t+1} = x_t if done(x_t) else env.step(x_t, a_t)

as one ``lax.scan`` over control steps of the step ``vmap``ped over seeds on an accelerator.
On the CPU the episodes run one after the other as ONE ``lax.scan`` of N x T control steps
(``over_seeds='scan'``; step k is control step k mod T of episode k // T, which resets at its
first step), still one compiled program. Both alternatives are far slower there: MJX under
``vmap``, and a ``lax.map`` over seeds of the per-episode scan (XLA:CPU runs the physics several
times slower in the nested loop; the timings are in ``benchmarks/RESULTS.md``). ``over_seeds`` overrides the choice. Under ``vmap`` the
runner's state is batched along the runner's ``seed_axes`` (``tfdp_jax.policy.SEED_AXES``: its step
counter, which starts at 0 in every episode and advances by one per step, shared by all seeds), so
the runner's re-planning ``lax.cond`` stays a branch that all seeds take together every
n_action_steps, not a select that would run the policy at every step; a runner without
``seed_axes`` has all of its state batched. (A ``vmap`` of the per-episode scan finds the
same batching by a fixpoint that batches the whole step several times, which makes tracing
several times slower: ``benchmarks/RESULTS.md``, "The test suite".) A finished
episode (success or failure, both latched by the env) is frozen, so its outcome, events and step
count are those at the moment it ended. The whole evaluation is one XLA program, compiled ahead of
time (``compile_evaluation``, on the CPU with the env's substeps looped as
``tfdp_jax.sim.compiling`` describes) so that compile time and run time are measured apart. With
``on_steps`` it reports its progress to the host as it runs (``jax.debug.callback`` every
``report_every`` control steps).

The runner is anything with ``init(camera, max_trace_len) -> state`` and
``step(state, obs, rng) -> (action, state)`` (and, optionally, ``seed_axes``: its state's ``vmap``
axes over seeds), e.g. ``tfdp_jax.policy.Runner``. It is shared by all
seeds (``runner_axes=None``) or, for per-episode controllers such as a scripted expert, batched
along axis 0 like the seeds (``runner_axes=0``).
"""

from __future__ import annotations

import time
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tfdp_jax.sim import compiling

RESET_STREAM = 20_000_000
"""The key stream of evaluation resets, apart from the demonstrations' seeds."""


@struct.dataclass
class Rollouts:
    """Per-seed outcomes of an evaluation (leading axis: seeds, N).

    Attributes:
      seeds: int32[N].
      success, failed: bool[N], the latched outcomes.
      stage: int32[N], the task's progress when the episode ended.
      events: int32[N, MAX_EVENTS], the task's event codes in order (-1 unused).
      event_count: int32[N].
      steps: int32[N], control steps taken until the episode ended (T if it ran out of time).
      tcp_path: float32[N, T, 3], the TCP position observed at each control step (frozen once done).
      actions: float32[N, T, A], the actions the runner issued.
      metrics: the env's counters (action_nan, action_clipped, physics_nan), int32[N] each.
      camera: the global camera of each episode (batched ``tfdp_jax.trace.Camera``).
      frames: uint8[T, H, W, 3], the global view of the first seed at each step, or None (the
        program records every seed's, N·T·H·W·3 bytes, and returns the first).
      compile_seconds, run_seconds: wall-clock seconds of compiling and of running the call.
    """

    seeds: jax.Array
    success: jax.Array
    failed: jax.Array
    stage: jax.Array
    events: jax.Array
    event_count: jax.Array
    steps: jax.Array
    tcp_path: jax.Array
    actions: jax.Array
    metrics: dict
    camera: Any
    frames: jax.Array | None = None
    compile_seconds: float = struct.field(pytree_node=False, default=float("nan"))
    run_seconds: float = struct.field(pytree_node=False, default=float("nan"))


def episode_keys(seeds: jax.Array, sampler_rng_seed: int) -> tuple[jax.Array, jax.Array]:
    """(reset keys (N, 2), per-seed sampler keys (N, 2)) of int32[N] ``seeds``."""
    fold = jax.vmap(jax.random.fold_in, in_axes=(None, 0))
    return (fold(jax.random.PRNGKey(RESET_STREAM), seeds),
            fold(jax.random.PRNGKey(sampler_rng_seed), seeds))


OVER_SEEDS = ("vmap", "scan")
OUTCOME_FIELDS = ("success", "failed", "stage", "events", "event_count", "t", "metrics")
"""The fields of an episode's final env state that a rollout returns."""


def default_over_seeds() -> str:
    """'scan' on the CPU (vmapped MJX and nested loops are slow there), 'vmap' on accelerators."""
    return "scan" if jax.default_backend() == "cpu" else "vmap"


def make_rollout(env, *, runner_axes: int | None = None, record_frames: bool = False,
                 over_seeds: str | None = None, on_steps: Callable[[int], None] | None = None,
                 report_every: int = 10) -> Callable:
    """The pure evaluation ``rollout(runner, seeds int32[N], sampler_rng_seed int32[],
    reset_keys uint32[N, 2]) -> Rollouts`` (``episode_keys`` gives the seeds' own reset keys).

    Args:
      env: a ``tfdp_jax.sim.Env``.
      runner_axes: None if one runner serves all seeds, 0 if the runner is batched per seed.
        Under 'vmap' the runner's state is batched along ``runner.seed_axes`` if it has them.
      record_frames: also return the first seed's global view at every step.
      over_seeds: 'vmap' (episodes in lockstep) or 'scan' (one after the other in one scan of
        N x T steps); default ``default_over_seeds()``.
      on_steps: called on the host with the number of episode-steps (seeds x control steps)
        just finished, every ``report_every`` control steps; their sum over a run is N x T.
    """
    over_seeds = over_seeds or default_over_seeds()
    if over_seeds not in OVER_SEEDS:
        raise ValueError(f"over_seeds must be one of {OVER_SEEDS}, got {over_seeds!r}")
    if report_every < 1:
        raise ValueError(f"report_every must be >= 1, got {report_every}")
    num_steps = env.max_steps

    def report(t, lanes):
        """One host call per ``report_every`` steps (t is unbatched under vmap: one call for all)."""
        if on_steps is None:
            return
        finished, remainder = t + 1, (t + 1) % report_every
        since_last = jnp.where(remainder == 0, report_every, remainder)
        due = (remainder == 0) | (finished == num_steps)
        jax.lax.cond(due, lambda: jax.debug.callback(on_steps, since_last * lanes), lambda: None)

    def start(runner, reset_key):
        state = env.reset(reset_key)
        camera = env.camera(state, "global")
        return state, runner.init(camera, num_steps), camera

    def control(runner, sampler_key, state, runner_state, t):
        obs = env.observe(state)
        action, runner_state = runner.step(runner_state, obs, jax.random.fold_in(sampler_key, t))
        stepped = env.step(state, action)
        stepped = jax.tree.map(lambda old, new: jnp.where(state.done, old, new), state, stepped)
        record = (obs["ee_pos"], action, obs["global"] if record_frames else None)
        return stepped, runner_state, record

    def outcome(state):
        return {name: getattr(state, name) for name in OUTCOME_FIELDS}

    def episodes_in_lockstep(runner, reset_keys, sampler_keys):
        """The N episodes side by side: one scan over control steps of the step vmapped over
        seeds, the runner's state along its ``seed_axes`` (all along axis 0 if it has none)."""
        count = reset_keys.shape[0]
        runner_state_axes = getattr(runner, "seed_axes", 0)
        state, runner_state, camera = jax.vmap(
            start, in_axes=(runner_axes, 0), out_axes=(0, runner_state_axes, 0))(runner, reset_keys)
        step = jax.vmap(control, in_axes=(runner_axes, 0, 0, runner_state_axes, None),
                        out_axes=(0, runner_state_axes, 0))

        def body(carry, t):
            state, runner_state, record = step(runner, sampler_keys, *carry, t)
            report(t, count)
            return (state, runner_state), record

        (state, _), records = jax.lax.scan(body, (state, runner_state), jnp.arange(num_steps))
        tcp, actions, frames = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), records)  # [N, T, ...]
        return outcome(state), camera, tcp, actions, frames

    def episodes_in_one_scan(runner, reset_keys, sampler_keys):
        """The N episodes back to back as one scan of N * T control steps: no nested loop."""
        count = reset_keys.shape[0]
        runner_of = ((lambda i: runner) if runner_axes is None else
                     (lambda i: jax.tree.map(lambda leaf: leaf[i], runner)))

        def body(carry, k):
            i, t = k // num_steps, k % num_steps
            state, runner_state, camera = jax.lax.cond(
                t == 0, lambda: start(runner_of(i), reset_keys[i]), lambda: carry)
            state, runner_state, record = control(runner_of(i), sampler_keys[i], state, runner_state, t)
            report(t, 1)
            return (state, runner_state, camera), (record, outcome(state), camera)

        _, ((tcp, actions, frames), outcomes, cameras) = jax.lax.scan(
            body, start(runner_of(0), reset_keys[0]), jnp.arange(count * num_steps))

        def per_episode(x):
            return x.reshape(count, num_steps, *x.shape[1:])

        def last(x):
            return per_episode(x)[:, -1]

        frames = None if frames is None else per_episode(frames)
        return (jax.tree.map(last, outcomes), jax.tree.map(last, cameras), per_episode(tcp),
                per_episode(actions), frames)

    def rollout(runner, seeds, sampler_rng_seed, reset_keys):
        _, sampler_keys = episode_keys(seeds, sampler_rng_seed)
        if over_seeds == "vmap":
            outputs = episodes_in_lockstep(runner, reset_keys, sampler_keys)
        else:
            outputs = episodes_in_one_scan(runner, reset_keys, sampler_keys)
        outcomes, cameras, tcp, actions, frames = outputs
        return Rollouts(
            seeds=seeds, success=outcomes["success"], failed=outcomes["failed"],
            stage=outcomes["stage"], events=outcomes["events"],
            event_count=outcomes["event_count"], steps=outcomes["t"], tcp_path=tcp,
            actions=actions, metrics=outcomes["metrics"], camera=cameras,
            frames=frames[0] if record_frames else None)

    return rollout


@struct.dataclass
class CompiledEvaluation:
    """An evaluation compiled for a number of seeds: call it with (runner, seeds, sampler seed).

    Attributes:
      compiled: the ahead-of-time compiled rollout (``jax.stages.Compiled``).
      num_seeds: N, the batch it was compiled for.
      compile_seconds: wall-clock seconds of tracing, lowering and compiling.
      jaxpr: the traced rollout (``jax.extend.core.ClosedJaxpr``), to inspect what it runs.
    """

    compiled: Any = struct.field(pytree_node=False)
    num_seeds: int = struct.field(pytree_node=False)
    compile_seconds: float = struct.field(pytree_node=False)
    jaxpr: Any = struct.field(pytree_node=False, default=None)

    def __call__(self, runner, seeds: Sequence[int], sampler_rng_seed: int = 0,
                 reset_keys=None) -> Rollouts:
        """Runs the episodes of ``seeds`` (exactly ``num_seeds`` of them); times the run.

        ``reset_keys`` (uint32[N, 2]), if given, replace the seeds' own reset keys: episode i then
        starts from the scene of ``reset_keys[i]`` (its sampler noise still follows seeds[i]).
        """
        seeds = _seed_array(seeds)
        if seeds.shape != (self.num_seeds,):
            raise ValueError(f"seeds must have shape ({self.num_seeds},) (the compiled batch), "
                             f"got {seeds.shape}")
        if reset_keys is None:
            reset_keys = episode_keys(seeds, 0)[0]
        reset_keys = jnp.asarray(reset_keys, jnp.uint32)
        if reset_keys.shape != (self.num_seeds, 2):
            raise ValueError(f"reset_keys must have shape ({self.num_seeds}, 2), got {reset_keys.shape}")
        began = time.perf_counter()
        rollouts = jax.block_until_ready(
            self.compiled(runner, seeds, jnp.int32(sampler_rng_seed), reset_keys))
        return rollouts.replace(compile_seconds=self.compile_seconds,
                                run_seconds=time.perf_counter() - began)


def compile_evaluation(env, runner, num_seeds: int, *, compiler_options: dict | None = None,
                       **options) -> CompiledEvaluation:
    """Lowers and compiles the rollout of ``num_seeds`` seeds for ``runner``'s shapes.

    The program is lowered from the shapes and dtypes of the runner's arrays alone, not from
    where they lie: parameters fresh from training (on a one-device mesh, as ``pmap`` leaves
    them) and the same parameters restored from a checkpoint then give one XLA program, which
    the persistent compilation cache serves to both.

    ``compiler_options``: XLA's, for a program that steps an env (default
    ``compiling.compiler_options()``; ``{}`` for XLA's defaults).
    ``options``: runner_axes, record_frames, over_seeds, on_steps, report_every (``make_rollout``).
    """
    if num_seeds < 1:
        raise ValueError(f"num_seeds must be >= 1, got {num_seeds}")
    rollout = make_rollout(env, **options)
    began = time.perf_counter()
    runner_shapes = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, weak_type=getattr(x, "weak_type", False)), runner)
    with compiling.looped_substeps():
        traced = jax.jit(rollout).trace(
            runner_shapes, jax.ShapeDtypeStruct((num_seeds,), jnp.int32), jax.ShapeDtypeStruct((), jnp.int32),
            jax.ShapeDtypeStruct((num_seeds, 2), jnp.uint32))
        lowered = traced.lower()
    compiled = lowered.compile(compiling.compiler_options() if compiler_options is None else compiler_options)
    return CompiledEvaluation(compiled=compiled, num_seeds=num_seeds,
                              compile_seconds=time.perf_counter() - began, jaxpr=traced.jaxpr)


def _seed_array(seeds) -> jax.Array:
    array = np.asarray(seeds)
    if array.ndim != 1 or array.size == 0 or not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"seeds must be a non-empty 1-D sequence of ints, got {seeds!r}")
    return jnp.asarray(array, jnp.int32)

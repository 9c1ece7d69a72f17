"""The online policy: what runs at control rate on a robot, and inside the vmapped evaluator.

Each control step t, given the cameras' images and the end-effector position p_t:

1. p_t is projected into the global camera and appended to a fixed-size trace buffer; its
   Gaussian is added to the field (``accumulate_field``, O(H·W)): H_t = H_{t-1} ∪ {p_t}.
2. The trace image and the focused global image of frame t are rendered from the buffer and the
   field with ``tfdp_jax.data.render_views`` — the same function, on the same trace, as the
   loader's open-loop rendering of a demonstration.
3. The observation window slides by one frame (at t = 0 it is filled with the first frame, the
   padding the training windows use).
4. Every ``n_action_steps`` steps the policy re-plans (``lax.cond``) and the next chunk of
   actions replaces the queue; the step returns the queue's current action.

Everything is a pure function of (state, obs, rng); ``Runner`` itself is a pytree holding the
policy and its parameters, so pass it as an argument of the jitted function (its parameters are
then shared, not copied, when ``step`` is vmapped over seeds). Rollouts vmapped together share
their step counter; vmapping with ``SEED_AXES`` keeps that counter unbatched, so the re-planning
``lax.cond`` stays a branch (a batched predicate would turn it into a select that runs the policy
every step):

    step = jax.vmap(Runner.step, in_axes=(None, SEED_AXES, 0, 0), out_axes=(0, SEED_AXES))
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from tfdp_jax.data.render import add_trace_point, render_views
from tfdp_jax.policy.policy import Policy
from tfdp_jax.trace import Camera


@struct.dataclass
class RunnerState:
    """The online state of one rollout.

    Attributes:
      camera: the global camera (calibration).
      trace_uv: float32[L, 2] projected trace points; trace_valid: bool[L]; trace_count: int32[]
        points stored so far (a full buffer drops later points).
      field: float32[H, W] the accumulated trace-focused field.
      window: the variant's streams, uint8[obs_steps, H, W, 3] each, and 'ee_pos'
        float32[obs_steps, 3]; oldest first.
      actions: float32[n_action_steps, A] the current action chunk.
      step: int32[] control steps taken.
    """

    camera: Camera
    trace_uv: jax.Array
    trace_valid: jax.Array
    trace_count: jax.Array
    field: jax.Array
    window: dict[str, jax.Array]
    actions: jax.Array
    step: jax.Array


SEED_AXES = RunnerState(camera=0, trace_uv=0, trace_valid=0, trace_count=0, field=0, window=0,
                        actions=0, step=None)
"""``vmap`` axes of a RunnerState batched over seeds that advance in lockstep."""


@struct.dataclass
class Runner:
    """A policy with its (EMA) parameters, run online.

    Attributes:
      policy: the Policy (config, normaliser).
      params: its network parameters.
    """

    policy: Policy
    params: Any

    @property
    def seed_axes(self) -> RunnerState:
        """``SEED_AXES``: how the lockstep evaluator (``tfdp_jax.eval``) vmaps this runner's state."""
        return SEED_AXES

    def init(self, camera: Camera, max_trace_len: int) -> RunnerState:
        """The state before the first step; ``max_trace_len`` (static) bounds the trace buffer."""
        cfg = self.policy.config
        if max_trace_len < 1:
            raise ValueError(f"max_trace_len must be >= 1, got {max_trace_len}")
        if (camera.height, camera.width) != (cfg.image_size, cfg.image_size):
            raise ValueError(f"camera must have height, width = {cfg.image_size}, {cfg.image_size} "
                             f"(the policy's image size), got {camera.height}, {camera.width}")
        size = (cfg.obs_steps, cfg.image_size, cfg.image_size, 3)
        window = {s: jnp.zeros(size, jnp.uint8) for s in cfg.streams}
        window["ee_pos"] = jnp.zeros((cfg.obs_steps, 3), jnp.float32)
        return RunnerState(
            camera=camera,
            trace_uv=jnp.zeros((max_trace_len, 2), jnp.float32),
            trace_valid=jnp.zeros((max_trace_len,), bool),
            trace_count=jnp.zeros((), jnp.int32),
            field=jnp.zeros((cfg.image_size, cfg.image_size), jnp.float32),
            window=window,
            actions=jnp.zeros((cfg.n_action_steps, self.policy.action_dim), jnp.float32),
            step=jnp.zeros((), jnp.int32))

    def frame(self, state: RunnerState, obs: dict[str, jax.Array]) -> tuple[dict, RunnerState]:
        """Steps 1-2: updates the trace and renders this frame's streams (uint8[H, W, 3] each)."""
        cfg = self.policy.config
        sigma = cfg.rendering.sigma_pixels(cfg.image_size)
        field, trace_uv, trace_valid, count = add_trace_point(
            state.field, state.trace_uv, state.trace_valid, state.trace_count, state.camera,
            obs["ee_pos"], sigma)
        state = state.replace(field=field, trace_uv=trace_uv, trace_valid=trace_valid,
                              trace_count=count)
        frame = {s: obs[s] for s in ("global", "side", "wrist")}
        if cfg.uses_trace:
            frame["trace"], frame["focused_global"] = render_views(
                obs["global"], field, trace_uv, trace_valid, cfg.rendering)
        frame["ee_pos"] = obs["ee_pos"]
        return frame, state

    def step(self, state: RunnerState, obs: dict[str, jax.Array],
             rng: jax.Array) -> tuple[jax.Array, RunnerState]:
        """One control step.

        Args:
          state: the RunnerState.
          obs: 'global', 'side', 'wrist' uint8[H, W, 3] and 'ee_pos' float32[3] (metres).
          rng: the sampler's key for this step (used when the step re-plans).

        Returns:
          (action float32[A] in world units, the next state).
        """
        cfg = self.policy.config
        frame, state = self.frame(state, obs)
        first = state.step == 0
        window = {name: jnp.where(first, jnp.broadcast_to(frame[name], history.shape),
                                  jnp.concatenate([history[1:], frame[name][None]]))
                  for name, history in state.window.items()}
        slot = state.step % cfg.n_action_steps
        actions = jax.lax.cond(slot == 0,
                               lambda: self.policy.predict_action(self.params, window, rng),
                               lambda: state.actions)
        return actions[slot], state.replace(window=window, actions=actions, step=state.step + 1)

"""Scripted experts as pure functions: waypoints joined by minimum-jerk segments.

A ``Plan`` holds ``S + 1`` waypoints ``w_0..w_S`` (x, y, z, grip) and the end times ``e_1..e_S`` of
the ``S`` segments, in control steps (``e_0 = 0``). At time ``τ`` inside segment ``k``

    a(τ) = w_{k-1} + m(s) (w_k - w_{k-1}),   s = (τ - e_{k-1}) / (e_k - e_{k-1}),
    m(s) = 10 s³ - 15 s⁴ + 6 s⁵              (zero velocity and acceleration at both ends),

and after ``e_S`` the plan holds ``w_S``. A segment whose two waypoints are equal is a dwell.
The action issued at control step ``t`` is the plan's pose at ``τ = t + 1``: the target the
controller should reach by the end of that step. Plans of a task are built per episode from its
randomised state (``Env.expert_plan``) with jittered durations; all shapes are static, so plans
vmap over episodes.
"""

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Plan:
    """A piecewise minimum-jerk trajectory.

    Attributes:
      waypoints: float32[S + 1, 4], (x, y, z, grip) at the segment boundaries.
      ends: float32[S], end time of each segment in control steps (increasing).
    """

    waypoints: jax.Array
    ends: jax.Array


def min_jerk(s: jax.Array) -> jax.Array:
    """m(s) = 10 s³ - 15 s⁴ + 6 s⁵ for s clipped to [0, 1]."""
    s = jnp.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def jittered_plan(
    rng: jax.Array,
    waypoints: jax.Array,
    durations: jax.Array,
    min_durations: jax.Array,
    timing_jitter: float,
) -> Plan:
    """A plan whose segment ``k`` lasts ``max(durations[k] * U(1 - j, 1 + j), min_durations[k])`` steps.

    Args:
      rng: PRNG key for the timing jitter.
      waypoints: float32[S + 1, 4].
      durations: float32[S], nominal segment durations (control steps).
      min_durations: float32[S], floors (e.g. the hover dwell of n_obs_steps + 2).
      timing_jitter: j, the relative spread of the durations.
    """
    scale = jax.random.uniform(rng, durations.shape, minval=1.0 - timing_jitter, maxval=1.0 + timing_jitter)
    ends = jnp.cumsum(jnp.maximum(durations * scale, min_durations))
    return Plan(waypoints=jnp.asarray(waypoints, jnp.float32), ends=ends.astype(jnp.float32))


def pose_at(plan: Plan, tau: jax.Array) -> jax.Array:
    """float32[4], the plan's (x, y, z, grip) at time ``tau`` (control steps)."""
    starts = jnp.concatenate([jnp.zeros((1,), plan.ends.dtype), plan.ends[:-1]])
    k = jnp.clip(jnp.searchsorted(plan.ends, tau, side="right"), 0, plan.ends.shape[0] - 1)
    s = (tau - starts[k]) / jnp.maximum(plan.ends[k] - starts[k], 1e-6)
    start, end = plan.waypoints[k], plan.waypoints[k + 1]
    return start + min_jerk(s) * (end - start)


def action(plan: Plan, t: jax.Array) -> jax.Array:
    """float32[4], the action at control step ``t``: the plan's pose at ``t + 1``."""
    return pose_at(plan, jnp.asarray(t, jnp.float32) + 1.0)

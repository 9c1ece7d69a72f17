"""The JSON-ready summary of an evaluation (``results.json``): outcomes per seed and overall.

Each episode's failure is classified from its latched state: ``unstable physics`` if the env
rejected a non-finite physics step, ``wrong event`` if an event was registered after the correct
prefix (event ``events[stage]`` broke the sequence), else ``time limit``.
"""

from __future__ import annotations

import os
import platform

import jax
import numpy as np

from tfdp_jax.eval.rollout import Rollouts
from tfdp_jax.sim.env import SCENE_OPTIONS


def device_description() -> str:
    """Where a result is being measured: JAX's devices, the host's cores and the JAX version,
    e.g. 'cpu x1 (2 host cores, jax 0.10.2)' or 'NVIDIA H100 80GB HBM3 x1 (16 host cores, jax 0.11.2)'."""
    devices = jax.local_devices()
    kind = devices[0].device_kind if devices[0].platform != "cpu" else "cpu"
    return (f"{kind} x{len(devices)} ({os.cpu_count()} host cores, {platform.machine()}, "
            f"jax {jax.__version__})")


def event_names(env) -> tuple[str, ...] | None:
    """The names of the task's event codes (``Env.event_names``, from the task registry's env
    class), if the env has them."""
    names = getattr(env, "event_names", None)
    return tuple(names) if names is not None else None


def failure_of(success: bool, stage: int, events: list, physics_nan: int) -> dict | None:
    """None for a success, else ``{'reason', 'stage'[, 'event']}`` (see the module docstring)."""
    if success:
        return None
    if physics_nan > 0:
        return {"reason": "unstable physics", "stage": stage}
    if len(events) > stage:
        return {"reason": "wrong event", "stage": stage, "event": events[stage]}
    return {"reason": "time limit", "stage": stage}


def summary(rollouts: Rollouts, env, *, task: str, variant: str, sampler: str,
            sampler_steps: int | None = None) -> dict:
    """A dict for ``results.json``.

    Keys: task, variant, sampler, sampler_steps, disturbance (the env's visual disturbance
    level, ``EnvConfig.disturbance``), scene (the env's ``SCENE_OPTIONS``), device
    (``device_description``), seeds, success (one bool per seed), success_rate
    (= mean(success)), stage (per seed), max_steps, episodes (per seed: seed, success, stage,
    events (names when the task names them), steps, failure), failures (count per reason),
    compile_seconds, run_seconds.
    """
    names = event_names(env)
    seeds = np.asarray(rollouts.seeds).tolist()
    success = np.asarray(rollouts.success).astype(bool).tolist()
    stage = np.asarray(rollouts.stage).tolist()
    steps = np.asarray(rollouts.steps).tolist()
    counts = np.minimum(np.asarray(rollouts.event_count), rollouts.events.shape[1])
    physics_nan = np.asarray(rollouts.metrics["physics_nan"]).tolist()
    episodes, failures = [], {}
    for i, seed in enumerate(seeds):
        codes = np.asarray(rollouts.events[i, :counts[i]]).tolist()
        events = [names[c] if names is not None and 0 <= c < len(names) else c for c in codes]
        failure = failure_of(success[i], stage[i], events, physics_nan[i])
        if failure is not None:
            failures[failure["reason"]] = failures.get(failure["reason"], 0) + 1
        episodes.append({"seed": seed, "success": success[i], "stage": stage[i], "events": events,
                         "steps": steps[i], "failure": failure})
    return {
        "task": task, "variant": variant, "sampler": sampler, "sampler_steps": sampler_steps,
        "disturbance": env.config.disturbance,
        "scene": {name: getattr(env.config, name) for name in SCENE_OPTIONS},
        "device": device_description(),
        "seeds": seeds, "success": success, "success_rate": float(np.mean(success)),
        "stage": stage, "max_steps": env.max_steps, "episodes": episodes, "failures": failures,
        "compile_seconds": rollouts.compile_seconds, "run_seconds": rollouts.run_seconds,
    }

"""MJX simulation of the paper's tasks on a Franka Research 3: model, controller, envs, experts.

``make_env(task, **options)`` builds a task environment (see ``tfdp_jax.sim.env`` for the API).
Tasks register a constructor in ``TASKS``; 'place_cube' and 'drawers' are planned on the same core
(gripper, graspable objects, per-task ``_evaluate``) and are not built yet.
"""

from tfdp_jax.sim.env import MAX_EVENTS, Env, State
from tfdp_jax.sim.expert import Plan


def _keyboard(**options):
    from tfdp_jax.sim.tasks.keyboard import KeyboardEnv

    return KeyboardEnv(**options)


TASKS = {"keyboard": _keyboard}
PLANNED_TASKS = ("place_cube", "drawers")


def make_env(task: str, **options) -> Env:
    """The environment of ``task`` ('keyboard'; 'place_cube' and 'drawers' are planned)."""
    if task in PLANNED_TASKS:
        raise NotImplementedError(f"task {task!r} is planned but not built yet; available: {sorted(TASKS)}")
    if task not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {task!r}")
    return TASKS[task](**options)


__all__ = ["Env", "State", "Plan", "MAX_EVENTS", "TASKS", "make_env"]

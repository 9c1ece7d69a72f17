"""MJX simulation of the paper's tasks on a Franka Research 3: model, controller, envs, experts.

``make_env(task, **overrides)`` builds a task environment (see ``tfdp_jax.sim.env`` for the API);
the tasks and what is known about them are registered in ``tfdp_jax.sim.tasks.TASKS``.
"""

from tfdp_jax.sim.env import MAX_EVENTS, SCENE_OPTIONS, Env, EnvConfig, State, scene_options
from tfdp_jax.sim.expert import Plan
from tfdp_jax.sim.tasks import TASKS, TaskSpec, make_env

__all__ = ["Env", "EnvConfig", "State", "Plan", "MAX_EVENTS", "SCENE_OPTIONS", "TASKS", "TaskSpec",
           "make_env", "scene_options"]

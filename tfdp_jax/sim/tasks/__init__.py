"""The registry of the paper's MA² tasks on the shared FR3 tabletop (one file per task).

Each task registers a ``TaskSpec`` in ``TASKS``: its ``Env`` subclass and config dataclass, the
paper's number of demonstrations and its real-robot success rates for the task (Table I: clean
scene; Table II: visual disturbances; its Q4 table: other generative cores; %, 12 trials each). Everything that needs a fact about a task
(``make_env``, the CLIs' ``--task`` choices, demonstration counts, table writers, the event names in
summaries) reads it from here. Adding a task: a file with its config and env, and one entry below.
"""

from __future__ import annotations

import dataclasses

from tfdp_jax.sim.env import Env, EnvConfig
from tfdp_jax.sim.tasks.drawers import DrawersConfig, DrawersEnv
from tfdp_jax.sim.tasks.keyboard import KeyboardConfig, KeyboardEnv
from tfdp_jax.sim.tasks.place_cube import PlaceCubeConfig, PlaceCubeEnv


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """What the rest of the project knows about one task.

    Attributes:
      env_class: the task's ``Env`` subclass (built from a ``config_class`` instance).
      config_class: its frozen config dataclass; the defaults are the task's.
      demonstrations: the paper's number of demonstrations for the task.
      paper_table_i: variant -> the paper's success rate (%) in the clean scene.
      paper_table_ii: variant -> the paper's success rate (%) under visual disturbances.
      paper_q4: core (``tfdp_jax.diffusion.KINDS``) -> variant -> the paper's success rate (%)
        with that generative core (its Q4 table: DDIM-10 and flow matching, drawers only); the
        paper's DDPM figures are those of Table I.
      ambiguity_horizon_s: seconds after the repeated observation window (the MA² state) by which
        the expert's two continuations have parted (what the contract test checks).
    """

    env_class: type[Env]
    config_class: type[EnvConfig]
    demonstrations: int
    paper_table_i: dict[str, float]
    paper_table_ii: dict[str, float]
    ambiguity_horizon_s: float
    paper_q4: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)

    @property
    def event_names(self) -> tuple[str, ...]:
        """The names of the task's event codes (code ``i`` is ``event_names[i]``)."""
        return self.env_class.event_names


TASKS: dict[str, TaskSpec] = {
    "place_cube": TaskSpec(
        env_class=PlaceCubeEnv, config_class=PlaceCubeConfig, demonstrations=30,
        paper_table_i={"dp": 16.67, "dp_histact": 8.33, "tfdp_trace": 75.00, "tfdp": 91.67},
        paper_table_ii={"dp": 0.00, "tfdp_trace": 50.00, "tfdp": 91.67},
        ambiguity_horizon_s=4.0),
    "keyboard": TaskSpec(
        env_class=KeyboardEnv, config_class=KeyboardConfig, demonstrations=30,
        paper_table_i={"dp": 8.33, "dp_histact": 16.67, "tfdp_trace": 75.00, "tfdp": 100.00},
        paper_table_ii={"dp": 0.00, "tfdp_trace": 66.67, "tfdp": 91.67},
        ambiguity_horizon_s=2.0),
    "drawers": TaskSpec(
        env_class=DrawersEnv, config_class=DrawersConfig, demonstrations=50,
        paper_table_i={"dp": 8.33, "dp_histact": 0.00, "tfdp_trace": 66.67, "tfdp": 83.33},
        paper_table_ii={"dp": 8.33, "tfdp_trace": 58.33, "tfdp": 83.33},
        ambiguity_horizon_s=2.5,
        paper_q4={"ddim": {"dp": 0.00, "tfdp": 66.67}, "flow": {"dp": 0.00, "tfdp": 58.33}}),
}
"""The registered tasks: the paper's three."""


def make_env(task: str, **overrides) -> Env:
    """The environment of ``task`` with its config's defaults replaced by ``overrides``.

    Raises:
      ValueError: an unknown task, or an override that is not a field of the task's config.
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {task!r}")
    spec = TASKS[task]
    fields = {f.name for f in dataclasses.fields(spec.config_class)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown {task} options {unknown}; known: {sorted(fields)}")
    return spec.env_class(spec.config_class(**overrides))

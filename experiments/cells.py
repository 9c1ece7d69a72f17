"""The cells of ``experiments.replicate``: which (task, variant, core) each table needs, where
each cell's files live, and which cells are finished.

A cell is one trained policy of one task evaluated with one generative core (a sampler kind of
``tfdp_jax.diffusion.KINDS``), named ``task/variant/core`` (``keyboard/tfdp/ddim``):

    1    every task x (dp, dp_histact, tfdp_trace, tfdp) at the tables' core (the preset's sampler,
         or ``--set policy.sampler=...``), evaluated clean
    2    every task x (dp, tfdp_trace, tfdp) at the tables' core: the same cells as Table 1,
         evaluated clean and with the visual disturbance
    q4   (drawers, keyboard) x (dp, tfdp) x (ddpm, ddim, flow), evaluated clean
    q3   no cells: it reads benchmark JSON (``experiments.tables``)

DDPM and DDIM share one trained network (both predict epsilon from the same loss): the network of
a ddpm or ddim cell is trained with the tables' core when that is ddpm or ddim (``ddim`` with the
``gpu`` and ``quick`` presets, ``ddpm`` with ``paper``), else with ddpm, and the other of the two is
that network sampled with the other sampler (DDIM-10, or DDPM with all K diffusion steps). A flow
cell's network is trained with flow matching.

Files under the replicate's ``--out``:

    runs/<task>/<variant>_<sampler>/           the training run (checkpoints, metrics.jsonl, ...)
    cells/<task>/<variant>/<core>/             the clean evaluation: results.json, paths.npz
    cells/<task>/<variant>/<core>/disturbed_<L>/   the evaluation at disturbance level L (Table 2)
"""

from __future__ import annotations

import dataclasses
import fnmatch
import json
import os
from collections.abc import Iterable, Sequence

from tfdp_jax.diffusion import KINDS
from tfdp_jax.policy import VARIANTS
from tfdp_jax.sim.env import SCENE_OPTIONS, EnvConfig

TABLES = ("1", "2", "q3", "q4")
TABLE_I_VARIANTS = VARIANTS
TABLE_II_VARIANTS = ("dp", "tfdp_trace", "tfdp")
Q4_TASKS = ("drawers", "keyboard")
Q4_VARIANTS = ("dp", "tfdp")
RESULTS = "results.json"


@dataclasses.dataclass(frozen=True)
class Cell:
    """One trained policy of ``task`` and ``variant``, evaluated with the sampler ``core``."""

    task: str
    variant: str
    core: str

    @property
    def name(self) -> str:
        """'task/variant/core', what ``--cells`` patterns match."""
        return f"{self.task}/{self.variant}/{self.core}"


def table_cells(table: str, tasks: Sequence[str], core: str) -> list[Cell]:
    """The cells of ``table`` (one of ``TABLES``) for ``tasks`` with the tables' ``core``."""
    if table == "1":
        return [Cell(t, v, core) for t in tasks for v in TABLE_I_VARIANTS]
    if table == "2":
        return [Cell(t, v, core) for t in tasks for v in TABLE_II_VARIANTS]
    if table == "q4":
        return [Cell(t, v, k) for t in tasks if t in Q4_TASKS for v in Q4_VARIANTS for k in KINDS]
    return []


def plan(tables: Sequence[str], tasks: Sequence[str], core: str) -> dict[Cell, bool]:
    """Every cell the ``tables`` need, in table order without repeats -> whether it is also
    evaluated with the disturbance (it is a Table 2 cell)."""
    cells: dict[Cell, bool] = {}
    for table in tables:
        for cell in table_cells(table, tasks, core):
            cells[cell] = cells.get(cell, False) or table == "2"
    return cells


def select(cells: Iterable[Cell], patterns: Sequence[str]) -> list[Cell]:
    """The cells whose name matches one of the glob ``patterns`` (``fnmatch``; a pattern of fewer
    parts matches every cell below it: 'keyboard/tfdp' is 'keyboard/tfdp/*').

    Raises:
      ValueError naming --cells, the pattern that matches no cell, and the cells there are.
    """
    cells = list(cells)
    if not patterns:
        return cells
    for pattern in patterns:
        if not any(_matches(cell, pattern) for cell in cells):
            raise ValueError(f"--cells: {pattern!r} matches none of the tables' cells "
                             f"({', '.join(cell.name for cell in cells) or 'none'})")
    return [cell for cell in cells if any(_matches(cell, p) for p in patterns)]


def _matches(cell: Cell, pattern: str) -> bool:
    return fnmatch.fnmatchcase(cell.name, pattern) or fnmatch.fnmatchcase(cell.name, pattern + "/*")


def network(core: str, tables_core: str) -> str:
    """The sampler the network of a ``core`` cell is trained with (see the module docstring)."""
    if core == "flow":
        return "flow"
    return tables_core if tables_core in ("ddpm", "ddim") else "ddpm"


def run_folder(out: str, cell: Cell, tables_core: str) -> str:
    """``<out>/runs/<task>/<variant>_<sampler>``: the training run that ``cell`` evaluates."""
    return os.path.join(out, "runs", cell.task, f"{cell.variant}_{network(cell.core, tables_core)}")


def cell_folder(out: str, cell: Cell, disturbance: int = 0) -> str:
    """``<out>/cells/<task>/<variant>/<core>[/disturbed_<L>]``: one evaluation's files."""
    folder = os.path.join(out, "cells", cell.task, cell.variant, cell.core)
    return os.path.join(folder, f"disturbed_{disturbance}") if disturbance else folder


def finished_results(folder: str, seeds: Sequence[int], disturbance: int = 0,
                     scene: dict | None = None, max_steps: int | None = None) -> dict | None:
    """The ``results.json`` in ``folder`` if it holds the evaluation of ``seeds`` at
    ``disturbance`` in ``scene`` (scene options, ``tfdp_jax.sim.SCENE_OPTIONS``; unnamed ones,
    and those a results file from before them lacks, at their defaults) with episodes of
    ``max_steps`` control steps (if given), else None."""
    path = os.path.join(folder, RESULTS)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        results = json.load(f)
    defaults = {name: getattr(EnvConfig(), name) for name in SCENE_OPTIONS}
    same = (results.get("seeds") == list(seeds) and results.get("disturbance", 0) == disturbance
            and {**defaults, **results.get("scene", {})} == {**defaults, **(scene or {})}
            and (max_steps is None or results.get("max_steps") == max_steps))
    return results if same else None

"""Reproduce the paper's tables in simulation: ``python -m experiments.replicate --tables 1,2,q3,q4``.

    python -m experiments.replicate [--tables 1,2,q3,q4] [--tasks keyboard,place_cube,drawers]
        [--eval-seeds 24] [--cells PATTERN ...] [--disturbance 1] [--out DIR]
        [--dry-run | --collect-only] [--preset P] [the recipe flags of experiments.train]
        [--set part.field=value ...]

The tables need cells (``experiments.cells``): a cell ``task/variant/core`` is one trained policy
evaluated with one generative core. Table 1 is every task x (dp, dp_histact, tfdp_trace, tfdp) at
the preset's core; Table 2 evaluates the Table 1 checkpoints of (dp, tfdp_trace, tfdp) again with
``--disturbance`` (no new training); Q4 is (drawers, keyboard) x (dp, tfdp) x (ddpm, ddim, flow),
where DDPM and DDIM sample one network, trained with the preset's core where that is ddpm or ddim
(``ddim`` in the gpu and quick presets, ``ddpm`` in paper), and flow has its own; Q3 reads the
benchmark JSON in ``--bench-dir`` (``experiments.tables.read_benchmarks``) and trains nothing.

For each cell in turn it collects the task's demonstrations if they are not cached under
``--data-root`` (shared by all cells of the task), trains (``experiments.train.run_job``),
evaluates clean and, for a Table 2 cell, disturbed (on an accelerator both compile beside the
training), each evaluation's ``results.json`` and ``paths.npz`` written into the cell's folder as
soon as it is done. A cell whose results of the same seeds, camera and time limit are there,
evaluated at its run's latest checkpoint, is skipped, and an interrupted cell resumes from its last
checkpoint, so a replicate run again continues where it stopped. A cell that fails (its run busy in
another process, a NaN loss) leaves the others to run; an interrupt stops them all. ``--cells``
picks cells by glob patterns ('keyboard/*', '*/tfdp/ddim', 'drawers/dp'), so that the work can be
spread over several sessions into one ``--out``; ``--dry-run`` lists the cells and which are
finished, and runs nothing; ``--collect-only`` collects the chosen cells' demonstrations and stops
(before several replicate processes share them, ``experiments/replicate_gpu.sh``).

Writes into ``--out`` (default ``runs/replicate_<preset>``, ``..._tilt<DEG>`` with
``--global-camera-tilt``): ``runs/<task>/<variant>_<sampler>/`` (the training runs),
``cells/<task>/<variant>/<core>/`` (``results.json``, ``paths.npz``, and ``disturbed_<L>/`` for
Table 2), then ``tables.md`` and ``tables.json`` (every cell of the tables,
'not run' where a cell has no results yet; ``experiments.tables``) and ``fig4_<task>.png`` (DP
beside TF-DP, ``experiments.figures``; skipped with one line without matplotlib). The recipe flags
(``--epochs 150 --dtype bfloat16 --batch-size 256``, ``--set policy.n_action_steps=8``, ...) apply
to every cell; ``--set policy.sampler=KIND`` sets the core of Tables 1 and 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

from experiments import cells, evaluate, train
from experiments.cli import HelpFormatter, comma_list, parse_seeds, renamed
from experiments.compilation_cache import use_compilation_cache
from experiments.evaluate import PATHS
from experiments.figures import plot_outcome_paths, read_paths
from experiments.tables import METHODS, read_benchmarks, tables_markdown, tables_record
from tfdp_jax.files import write_json, write_text
from tfdp_jax.sim.disturbance import LEVELS as DISTURBANCE_LEVELS
from tfdp_jax.sim.tasks import TASKS


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=HelpFormatter, allow_abbrev=False)
    parser.add_argument("--tables", default="1", help=f"comma-separated, from {','.join(cells.TABLES)}")
    parser.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated, from {','.join(TASKS)}")
    parser.add_argument("--cells", nargs="+", action="extend", default=[], metavar="PATTERN",
                        help="run only the cells matching these glob patterns of task/variant/core, "
                             "e.g. 'keyboard/*' '*/tfdp/ddim' (default: all the tables' cells)")
    parser.add_argument("--eval-seeds", default="24",
                        help="evaluation trials of every cell: '24' (seeds 0-23), '0-23' or '1,5,7'")
    parser.add_argument("--disturbance", type=int, default=1, choices=sorted(DISTURBANCE_LEVELS),
                        help="the visual disturbance level of Table 2 (tfdp_jax.sim.disturbance)")
    parser.add_argument("--eval-max-steps", type=int, default=None,
                        help="the evaluation episodes' time limit in control steps (default: the task's)")
    parser.add_argument("--bench-dir", default=os.path.join("benchmarks", "results"),
                        help="the benchmark JSON that Q3 reads")
    parser.add_argument("--out", default=None,
                        help="default: runs/replicate_<preset>, with _tilt<DEG> for a tilted camera")
    parser.add_argument("--dry-run", action="store_true",
                        help="list the cells and which are finished; run nothing, write nothing")
    parser.add_argument("--collect-only", action="store_true",
                        help="collect (or find cached) the demonstrations of the chosen cells' tasks, "
                             "then stop: before several replicates share them (replicate_gpu.sh)")
    train.add_recipe_flags(parser)
    train.add_collection_flags(parser.add_argument_group("demonstrations"))
    renamed(parser, steps="--train-steps (optimiser steps)",
            seeds="--eval-seeds ('24' is seeds 0-23, as in experiments.train and evaluate)",
            task="--tasks TASK[,TASK...] (with --tables 1, the one task's Table I)",
            variants="--cells 'TASK/VARIANT' ... (glob patterns of task/variant/core)",
            sampler="--set policy.sampler=KIND (the core of Tables 1 and 2; Q4 runs every core)")
    return parser


def cell_configs(args: argparse.Namespace, cell: cells.Cell, core: str):
    """(PolicyConfig, TrainConfig) of ``cell``: the recipe flags and --set with the cell's
    variant and the sampler its network is trained with (``cells.network``)."""
    policy, config = train.build_configs(argparse.Namespace(**vars(args), variant=cell.variant, sampler=None))
    return dataclasses.replace(policy, sampler=cells.network(cell.core, core)), config


def tables_core(args: argparse.Namespace) -> str:
    """The core of Tables 1 and 2: the preset's sampler after the flags and --set."""
    return train.build_configs(argparse.Namespace(**vars(args), variant="tfdp", sampler=None))[0].sampler


def scene(args: argparse.Namespace) -> dict:
    """The scene options of the cells' demonstrations and evaluations."""
    return {"global_camera_tilt_deg": args.global_camera_tilt}


def finished(args, cell: cells.Cell, seeds, disturbance: int = 0) -> dict | None:
    """The cell's results at ``disturbance`` if they are those of these options (seeds, scene,
    time limit: ``--eval-max-steps``, else the task's), else None."""
    max_steps = args.eval_max_steps or TASKS[cell.task].config_class().max_steps
    return cells.finished_results(cells.cell_folder(args.out, cell, disturbance), seeds, disturbance,
                                  scene(args), max_steps)


def _stale(run: str, step: int | None) -> bool:
    """Whether the run folder's latest checkpoint is another step than the ``step`` its results
    were evaluated at (a run killed between its final results and its final checkpoint, which a
    disturbed evaluation of the latest checkpoint would then not match)."""
    from tfdp_jax.training import checkpoint_manager, read_run_files

    if not os.path.isdir(os.path.join(run, "checkpoints")):
        return False
    latest = checkpoint_manager(run, read_run_files(run)[1]).latest_step()
    return latest is not None and latest != step


def status(args, cell: cells.Cell, disturbed: bool, core: str, seeds) -> str:
    """'finished', or what is left of the cell."""
    left = []
    if finished(args, cell, seeds) is None:
        left.append("clean")
    if disturbed and finished(args, cell, seeds, args.disturbance) is None:
        left.append(f"disturbed_{args.disturbance}")
    if not left:
        return "finished"
    run = cells.run_folder(args.out, cell, core)
    checkpoints = os.path.join(run, "checkpoints")
    trained = os.path.isdir(checkpoints) and os.listdir(checkpoints)
    return f"to run: {' + '.join(left)}" + (f" (resumes {run})" if trained else "")


def cell_episodes(args: argparse.Namespace) -> int | None:
    """The demonstrations a cell collects: --episodes, the smoke job's few, or (None) the task's."""
    return args.episodes or (train.SMOKE_EPISODES if args.preset == "smoke" else None)


def collect_demonstrations(args, chosen: list[cells.Cell], core: str) -> int:
    """Collects (or finds cached) the demonstrations of every task among ``chosen``, as their
    cells would; the exit code, as ``evaluate.exit_code`` gives it (2 a bad input, 1 a fault,
    130 Ctrl-C)."""
    first_cells = {}
    for cell in chosen:
        first_cells.setdefault(cell.task, cell)
    for task, cell in first_cells.items():
        policy, config = cell_configs(args, cell, core)
        code, _ = evaluate.exit_code(
            lambda: train.job_dataset(task, args.data_root, policy, config, cell_episodes(args),
                                      args.image_size, args.global_camera_tilt),
            f"the {task} demonstrations are not all collected; rerun to collect the rest")
        if code != 0:
            return code
    return 0


def run_cell(args, cell: cells.Cell, disturbed: bool, core: str, seeds) -> int:
    """Trains (or resumes) and evaluates one cell, skipping what is finished; the exit code."""
    run = cells.run_folder(args.out, cell, core)
    clean_folder = cells.cell_folder(args.out, cell)
    folder = cells.cell_folder(args.out, cell, args.disturbance)
    policy, config = cell_configs(args, cell, core)
    sampler = None if cell.core == policy.sampler else cell.core  # the other of ddpm / ddim
    clean = finished(args, cell, seeds)
    if clean is not None and _stale(run, clean.get("checkpoint_step")):
        clean = None  # killed between its results and its last checkpoint: resume, evaluate again
    if clean is None:
        print(f"== {cell.name}: training {run}, evaluating into {clean_folder}", file=sys.stderr, flush=True)
        evaluation = train.EvalOptions(tuple(seeds), sampler=sampler, max_steps=args.eval_max_steps,
                                       out=clean_folder,
                                       disturbed=((args.disturbance, folder),) if disturbed else ())
        code, _ = train.run_job(policy, config, run, task=cell.task, data_root=args.data_root,
                                episodes=cell_episodes(args), image_size=args.image_size,
                                global_camera_tilt=args.global_camera_tilt, evaluation=evaluation,
                                resume=True, devices=args.devices)
        if code != 0:
            return code
    if disturbed and finished(args, cell, seeds, args.disturbance) is None:
        print(f"== {cell.name}: evaluating {run} at disturbance {args.disturbance} into {folder}",
              file=sys.stderr, flush=True)
        code, _ = evaluate.exit_code(
            lambda: evaluate.run_evaluation(
                run, seeds, sampler, out_dir=folder, task=cell.task, max_steps=args.eval_max_steps,
                disturbance=args.disturbance, show_bar=sys.stderr.isatty(),
                progress=lambda message: print(message, file=sys.stderr, flush=True)),
            "the disturbed evaluation stopped before its results")
        return code
    return 0


def write_tables(args, tables, tasks, core, seeds) -> str:
    """Writes tables.md and tables.json of every cell of ``tables`` found finished in --out, then
    the figures; returns the markdown."""
    every = cells.plan(tables, tasks, core)
    clean = {c.name: r for c in every if (r := finished(args, c, seeds))}
    disturbed = {c.name: r for c in every if every[c] and (r := finished(args, c, seeds, args.disturbance))}
    benchmarks = read_benchmarks(args.bench_dir) if "q3" in tables else {}
    markdown = tables_markdown(tables, clean, disturbed, tasks, core, args.disturbance, benchmarks,
                               args.bench_dir)
    write_text(os.path.join(args.out, "tables.md"), markdown)
    record = tables_record(tables, clean, disturbed, tasks, core, args.disturbance, benchmarks)
    record.update(preset=args.preset, eval_seeds=list(seeds), eval_max_steps=args.eval_max_steps)
    write_json(os.path.join(args.out, "tables.json"), record)
    write_figures(args.out, tasks, core, clean)
    return markdown


def write_figures(out: str, tasks, core: str, clean: dict) -> None:
    """fig4_<task>.png for each task with a finished dp or tfdp cell at ``core`` (its
    ``paths.npz``)."""
    for task in tasks:
        found = {v: cells.Cell(task, v, core) for v in ("dp", "tfdp")}
        paths = {v: os.path.join(cells.cell_folder(out, c), PATHS) for v, c in found.items()
                 if c.name in clean}
        if not any(os.path.exists(p) for p in paths.values()):
            continue
        panels = [(METHODS[v], read_paths(paths[v]) if os.path.exists(paths.get(v, "")) else None)
                  for v in found]
        try:
            plot_outcome_paths(panels, os.path.join(out, f"fig4_{task}.png"),
                               title=f"{task}: TCP paths ({core})")
        except ModuleNotFoundError as error:
            print(f"skipped the fig4 figures ({error.name} is missing: pip install -e '.[viz]')",
                  file=sys.stderr)
            return


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    use_compilation_cache()
    if args.preset is None:
        args.preset = train.default_preset()
        print(f"preset {args.preset!r} (by JAX's backend; --preset chooses)", file=sys.stderr)
    try:
        tables = comma_list("--tables", args.tables, cells.TABLES)
        tasks = [t for t in TASKS if t in comma_list("--tasks", args.tasks, list(TASKS))]
        try:
            seeds = parse_seeds(args.eval_seeds)
        except ValueError as error:
            raise ValueError(f"--eval-seeds: {error}") from None
        if any(a.partition("=")[0].strip() == "policy.variant" for a in args.set):
            raise ValueError("--set policy.variant: the cells choose the variant (--cells)")
        core = tables_core(args)
        planned = cells.plan(tables, tasks, core)
        chosen = cells.select(planned, args.cells)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    tilt = f"_tilt{args.global_camera_tilt:g}" if args.global_camera_tilt else ""
    args.out = args.out or os.path.join("runs", f"replicate_{args.preset}{tilt}")
    width = max((len(c.name) for c in chosen), default=0)
    lines = [f"{c.name:<{width}}  {status(args, c, planned[c], core, seeds)}" for c in chosen]
    finished = sum(line.endswith("finished") for line in lines)
    print("\n".join(lines + [f"{finished} of {len(chosen)} cells finished "
                             f"({len(planned)} in tables {','.join(tables)}; core {core}; {args.out})"]),
          file=sys.stderr)
    if args.dry_run:
        return 0
    if args.collect_only:
        return collect_demonstrations(args, chosen, core)
    os.makedirs(args.out, exist_ok=True)
    code = 0
    for cell in chosen:  # a cell that fails (its run folder busy in another process, a NaN loss)
        cell_code = run_cell(args, cell, planned[cell], core, seeds)  # leaves the others to run
        code = code or cell_code
        if cell_code == 130:  # Ctrl-C, or the planned SIGINT of a time limit: stop here
            break
    print(write_tables(args, tables, tasks, core, seeds))
    return code


if __name__ == "__main__":
    sys.exit(main())

"""Train a policy: ``python -m experiments.train --data DIR`` or ``--task keyboard`` [...].

With ``--task`` and no ``--data`` it is the whole job: it collects the paper's number of expert
demonstrations in simulation (cached under ``--data-root`` and reused), trains, evaluates
``--eval-seeds`` closed-loop trials on the final EMA parameters (``experiments.evaluate
.PolicyEvaluator``), prints one summary line and writes ``results.json`` into ``--out``. With
``--eval-epochs`` it also evaluates during training, with the same compiled program, and writes
the learning curve to ``curve.json``. Without ``--preset`` it takes the ``gpu`` preset (the
paper's networks with the recipe measured to learn the keyboard task) on an accelerator and the
CPU-sized ``quick`` preset on a CPU, and says which.

Writes into ``--out``: the run's JSON files, orbax checkpoints (``tfdp_jax.training.checkpoint``)
and ``metrics.jsonl`` (one JSON object per report: step, loss, learning rate, gradient norm,
samples/s, ...). A progress bar with rate and ETA goes to stderr. The batch size is global (split
over ``--devices``); the image size comes from the data. Ctrl-C saves a checkpoint and stops;
``--resume`` continues from the latest one.

``main`` is parse_args -> ``run_job`` (the configurations, the run folder, the data source and
``EvalOptions``: the job as values, which ``experiments.replicate`` calls for each of its cells)
-> dataset folder (``--data``, or collected for ``--task``) -> run_training [-> evaluation].
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from collections.abc import Sequence

import jax

from experiments.cli import HelpFormatter, add_global_camera_tilt, by_preset, parse_seeds, renamed
from experiments.compilation_cache import use_compilation_cache
from experiments.evaluate import run_evaluation, summary_line
from experiments.progress import ProgressBar
from tfdp_jax.data import load_dataset
from tfdp_jax.data.episode import read_meta
from tfdp_jax.diffusion import KINDS
from tfdp_jax.files import write_json
from tfdp_jax.policy import VARIANTS
from tfdp_jax.policy.config import DTYPES
from tfdp_jax.presets import PRESETS, Preset, override
from tfdp_jax.sim import scene_options
from tfdp_jax.sim.tasks import TASKS
from tfdp_jax.training import (CheckpointWriteError, NonFiniteLossError, record_training_data,
                               recorded_training_data, refuse_existing_run, run_lock, train)

SMOKE_EPISODES, SMOKE_EVAL_SEEDS = 1, "1"


def _preset_default(value) -> str:
    return f"the preset's: {by_preset(PRESETS, lambda p: value(p.policy))}"


def _train_default(value) -> str:
    return f"the preset's: {by_preset(PRESETS, lambda p: value(p.train))}"


def add_recipe_flags(parser: argparse.ArgumentParser) -> None:
    """The flags that build the configurations (``build_configs``): --preset, --devices, the run's
    length, batch, rate, dtype, the policy settings, report and checkpoint intervals, --set and
    --seed. ``experiments.train`` and ``experiments.replicate`` share them."""
    parser.add_argument("--preset", default=None, choices=sorted(PRESETS),
                        help="network and optimisation sizes (default: 'gpu', the paper's networks with "
                             "the measured recipe, on an accelerator; 'quick' on a CPU)")
    parser.add_argument("--devices", type=int, default=None, help="devices to split the batch over (default: all)")
    length = parser.add_mutually_exclusive_group()
    run_length = _train_default(lambda c: f"{c.epochs:g} epochs" if c.epochs else f"{c.num_steps} steps")
    length.add_argument("--train-steps", type=int, default=None,
                        help=f"optimiser steps (default: {run_length})")
    length.add_argument("--epochs", type=float, default=None,
                        help=f"passes over the training frames instead of --train-steps (default: "
                             f"{run_length})")
    parser.add_argument("--batch-size", type=int, default=None,
                        help=f"global batch (default: {_train_default(lambda c: c.batch_size)})")
    parser.add_argument("--learning-rate", type=float, default=None,
                        help=f"peak AdamW rate (default: {_train_default(lambda c: c.learning_rate)})")
    parser.add_argument("--dtype", default=None, choices=tuple(DTYPES),
                        help=f"computation dtype; parameters stay float32 (default: {_preset_default(lambda p: p.dtype)})")
    recipe = parser.add_argument_group("policy settings")
    recipe.add_argument("--crop-fraction", type=float, default=None,
                        help=f"random / centre crop kept (default: {_preset_default(lambda p: p.crop_fraction)})")
    recipe.add_argument("--n-action-steps", type=int, default=None,
                        help=f"actions executed per prediction (default: {_preset_default(lambda p: p.n_action_steps)})")
    recipe.add_argument("--field-floor", type=float, default=None,
                        help="ambient fraction of the focused global view away from the trace "
                             f"(default: {_preset_default(lambda p: p.rendering.focus_floor)})")
    parser.add_argument("--log-every", type=int, default=None,
                        help=f"steps between reports (default: {_train_default(lambda c: c.log_every)})")
    parser.add_argument("--checkpoint-every", type=int, default=None,
                        help=f"steps between checkpoints (default: {_train_default(lambda c: c.checkpoint_every)})")
    parser.add_argument("--set", nargs="+", action="extend", default=[], metavar="PART.FIELD=VALUE",
                        help="any configuration field, after the other flags, e.g. "
                             "policy.n_action_steps=8 train.learning_rate=3e-4 "
                             "policy.rendering.focus_floor=0.3 (tfdp_jax.presets)")
    parser.add_argument("--seed", type=int, default=0, help="the training seed")


def add_collection_flags(group) -> None:
    """The flags of a sim task's demonstrations (``task_dataset``): --episodes, --image-size,
    --global-camera-tilt, --data-root."""
    group.add_argument("--episodes", type=int, default=None,
                       help="demonstrations to collect (default: the paper's for the task; "
                            f"{SMOKE_EPISODES} with --preset smoke)")
    group.add_argument("--image-size", type=int, default=None,
                       help=f"camera images (default: {_preset_default(lambda p: p.image_size)})")
    add_global_camera_tilt(group)
    group.add_argument("--data-root", default="data", help="where collected demonstrations are cached")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=HelpFormatter, allow_abbrev=False)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", help="dataset folder (episode_NNN.npz + meta.json)")
    source.add_argument("--task", choices=sorted(TASKS),
                        help="collect demonstrations of this sim task (if not cached), train, evaluate")
    parser.add_argument("--variant", default="tfdp", choices=VARIANTS)
    parser.add_argument("--sampler", default=None, choices=KINDS,
                        help=f"generative core (default: {_preset_default(lambda p: p.sampler)})")
    add_recipe_flags(parser)
    parser.add_argument("--out", default=None,
                        help="run folder (default: runs/[<task>_]<variant>_<sampler>_seed<S>)")
    parser.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    task = parser.add_argument_group("with --task")
    add_collection_flags(task)
    task.add_argument("--eval-seeds", default=None,
                      help=f"closed-loop trials, '12' or '0-11' (default: the paper's 12; "
                           f"{SMOKE_EVAL_SEEDS} with --preset smoke); 'none' skips evaluation")
    task.add_argument("--eval-sampler", default=None, choices=KINDS,
                      help="evaluate with this sampler (default: the trained one)")
    task.add_argument("--sample-steps", type=int, default=None,
                      help="sampling steps of the evaluation (default: the sampler's: all K "
                           "diffusion steps for ddpm, 10 for ddim and flow)")
    task.add_argument("--eval-max-steps", type=int, default=None,
                      help="the evaluation episodes' time limit in control steps (default: the task's)")
    task.add_argument("--eval-epochs", default=None,
                      help="a learning curve: also evaluate at these epochs, e.g. '50,100' "
                           "(written to curve.json as each is done)")
    renamed(parser, steps="--train-steps (optimiser steps)",
            eval_sample_steps="--sample-steps (the evaluation's sampling steps)")
    return parser


def default_preset() -> str:
    """'gpu' where JAX has an accelerator (the paper's networks with the recipe measured to learn
    the keyboard task), 'quick' on a CPU (sized to train there in minutes)."""
    return "quick" if jax.default_backend() == "cpu" else "gpu"


TASK_ONLY = ("episodes", "image_size", "global_camera_tilt", "data_root", "eval_seeds",
             "eval_sampler", "sample_steps", "eval_max_steps", "eval_epochs")
"""The flags of the "with --task" group: what --data's demonstrations already fix, or the
evaluation that only a sim task has (``--eval-seeds none`` may stand beside --data)."""


def parse_args(argv=None) -> argparse.Namespace:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.data is not None:
        no_evaluation = {"eval_seeds": "none"}  # what --data means anyway
        given = [f"--{dest.replace('_', '-')}" for dest in TASK_ONLY
                 if getattr(args, dest) not in (parser.get_default(dest), no_evaluation.get(dest))]
        if given:
            parser.error(f"{', '.join(given)} apply only with --task: with --data the dataset "
                         "fixes its demonstrations and cameras, and no sim task evaluates the run")
    if args.preset is None:
        args.preset = default_preset()
        print(f"preset {args.preset!r} (JAX backend {jax.default_backend()}; --preset chooses)",
              file=sys.stderr)
    return args


def _given(**values) -> dict:
    return {name: value for name, value in values.items() if value is not None}


def build_configs(args: argparse.Namespace):
    """(PolicyConfig, TrainConfig) of the preset with the flags applied, then ``--set``."""
    policy = PRESETS[args.preset].policy
    rendering = policy.rendering
    if args.field_floor is not None:
        rendering = dataclasses.replace(rendering, focus_floor=args.field_floor)
    policy = dataclasses.replace(policy, variant=args.variant, rendering=rendering, **_given(
        sampler=args.sampler, dtype=args.dtype, crop_fraction=args.crop_fraction,
        n_action_steps=args.n_action_steps))
    config = PRESETS[args.preset].train
    if args.train_steps is not None:
        config = dataclasses.replace(config, num_steps=args.train_steps, epochs=None)
    config = dataclasses.replace(config, seed=args.seed, **_given(
        epochs=args.epochs, batch_size=args.batch_size, learning_rate=args.learning_rate,
        log_every=args.log_every, checkpoint_every=args.checkpoint_every))
    preset = override(Preset(policy, config), args.set)
    return preset.policy, preset.train


@dataclasses.dataclass(frozen=True)
class EvalOptions:
    """The closed-loop evaluation of a job on a sim task (``run_job``).

    Attributes:
      seeds: the trials' seeds.
      sampler, sample_steps: evaluate with this sampler / number of sampling steps (None: the
        trained ones; ``experiments.evaluate.with_sampler``).
      max_steps: the episodes' time limit in control steps (None: the task's).
      epochs: a learning curve: also evaluate at these epochs (``curve_epochs``).
      out: the folder of the final evaluation's files (None: the run folder).
      disturbed: (level, folder) pairs: the final evaluation also at these visual disturbance
        levels (``tfdp_jax.sim.disturbance``), each into its folder, compiled beside training as
        the clean one is.
    """

    seeds: tuple[int, ...]
    sampler: str | None = None
    sample_steps: int | None = None
    max_steps: int | None = None
    epochs: tuple[float, ...] = ()
    out: str | None = None
    disturbed: tuple[tuple[int, str], ...] = ()


def compile_beside_training() -> bool:
    """Whether the evaluation compiles in a background thread while training runs: on an
    accelerator, whose host has cores to spare for XLA's compiler while the device trains (the
    evaluation's compile took 108 s after training on one H200); not on a CPU, where both would
    share the same cores (the smoke job, nearly all compiling, still gained: README)."""
    return jax.default_backend() != "cpu"


def run_training(policy_config, config, out: str, data_dir: str, *, resume: bool = False,
                 devices: int | None = None, evaluation=None, snapshot_epochs: Sequence[float] = ()):
    """Loads ``data_dir``, trains ``policy_config`` with ``config`` into the run folder ``out`` on
    the first ``devices`` local devices (None: all); returns (policy, state, history, out).

    ``evaluation``, if given, is called as ``evaluation(epochs, policy, state, out, final)`` at the
    steps of ``snapshot_epochs`` and after the last step; one with a ``start(policy, state, out)``
    method has it called before the first step where ``compile_beside_training()``.
    """
    if not resume:  # before anything is written into the folder
        refuse_existing_run(out, config)
    else:
        recorded = recorded_training_data(out)
        if recorded is not None and recorded != os.path.abspath(data_dir):
            raise ValueError(f"{out}: --resume continues a run trained on {recorded}, not on "
                             f"{os.path.abspath(data_dir)} (training_data.json)")
    devices = jax.local_devices()[:devices] if devices else jax.local_devices()
    print(f"loading {data_dir}", file=sys.stderr)
    dataset = load_dataset(data_dir, policy_config.rendering, min_frames=policy_config.obs_steps)
    config = config.for_frames(dataset.num_frames)
    per_epoch = config.steps_per_epoch(dataset.num_frames)
    print(f"{dataset.num_frames} frames of {dataset.num_episodes} episodes, images "
          f"{dataset.image_size[0]}x{dataset.image_size[1]}; training {policy_config.variant} "
          f"({policy_config.sampler}, {policy_config.dtype}) on {len(devices)} {devices[0].platform} "
          f"device(s), batch {config.batch_size}, {config.num_steps} steps "
          f"({config.num_steps / per_epoch:.1f} epochs) -> {out}", file=sys.stderr)
    snapshots = {}
    if evaluation is not None:
        for epochs in snapshot_epochs:
            step = round(epochs * per_epoch)
            if not 1 <= step <= config.num_steps:
                raise ValueError(f"--eval-epochs {epochs:g} lies outside the run's "
                                 f"{config.num_steps / per_epoch:.1f} epochs")
            snapshots[step] = epochs
        snapshots[config.num_steps] = config.num_steps / per_epoch

    def on_snapshot(step, policy, state):
        evaluation(snapshots[step], policy, state, out, step == config.num_steps)

    start = getattr(evaluation, "start", None)
    on_start = (lambda policy, state: start(policy, state, out)) if start and compile_beside_training() else None

    os.makedirs(out, exist_ok=True)
    meta = read_meta(data_dir)
    record_training_data(out, data_dir, meta.get("task"), scene_options(meta.get("task_config") or {}))
    bar = ProgressBar(config.num_steps)  # no summary: it would time the final evaluation too
    with open(os.path.join(out, "metrics.jsonl"), "a" if resume else "w") as metrics:
        def progress(record):
            metrics.write(json.dumps(record) + "\n")
            metrics.flush()
            bar.update(record["step"], record["steps_per_s"], f"loss {record['loss']:.4f}")
        try:
            policy, state, history = train(policy_config, dataset, out, config, devices=devices,
                                           resume=resume, progress=progress,
                                           snapshot_steps=snapshots, on_snapshot=on_snapshot,
                                           on_start=on_start)
        finally:
            bar.close()
    return policy, state, history, out


def run_folder(args: argparse.Namespace) -> str:
    """``--out``, or runs/[<task>_]<variant>_<sampler>_seed<S>."""
    if args.out:
        return args.out
    policy, config = build_configs(args)
    prefix = f"{args.task}_" if args.task else ""
    return os.path.join("runs", f"{prefix}{policy.variant}_{policy.sampler}_seed{config.seed}")


def curve_epochs(text: str | None) -> tuple[float, ...]:
    """The learning curve's epochs of ``--eval-epochs`` ('50,100' -> (50.0, 100.0); None -> ())."""
    if not text:
        return ()
    try:
        epochs = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ValueError(f"--eval-epochs must look like '50,100,150', got {text!r}") from None
    if any(e <= 0 for e in epochs):
        raise ValueError(f"--eval-epochs must be positive, got {text!r}")
    return tuple(sorted(set(epochs)))


def cache_mismatch(meta: dict, episodes: int, task_config: dict, defaults: dict | None = None) -> str | None:
    """Why a cached dataset's ``meta.json`` cannot serve (too few episodes, or collected with
    another task configuration: the fields that differ), or None if it can. A field of
    ``defaults`` that the cached record lacks (written before the field existed) is taken to hold
    that value; any other missing field counts as changed."""
    if meta.get("succeeded", 0) < episodes:
        return f"it holds {meta.get('succeeded', 0)} of the {episodes} demonstrations"
    cached = meta.get("task_config")
    if cached is None:
        return "its meta.json does not record the task configuration it was collected with"
    cached = {**(defaults or {}), **cached}
    changed = sorted(k for k in task_config.keys() | cached.keys() if cached.get(k) != task_config.get(k))
    if changed:
        return "the task configuration changed since: " + ", ".join(
            f"{k} {cached.get(k)} -> {task_config.get(k)}" for k in changed)
    return None


def job_dataset(task: str, data_root: str, policy_config, config, episodes: int | None = None,
                image_size: int | None = None, global_camera_tilt: float = 0.0) -> str:
    """The demonstrations ``run_job`` trains on for a sim ``task`` (``task_dataset`` with the
    job's defaults: the training seed, the policy's image size, the task's number of
    demonstrations), collected now unless cached."""
    return task_dataset(task, data_root, config.seed, image_size or policy_config.image_size,
                        episodes or TASKS[task].demonstrations, global_camera_tilt)


def task_dataset(task: str, data_root: str, seed: int, image_size: int, episodes: int,
                 global_camera_tilt: float = 0.0) -> str:
    """The dataset folder ``<data_root>/<task>_<image_size>px[_tilt<T>]_seed<seed>`` of
    ``episodes`` demonstrations of the sim ``task`` (the global camera tilted ``T`` degrees, if
    not 0): collected now unless a complete one of the same task configuration is cached there."""
    from tfdp_jax.data.collect import collect_demos
    from tfdp_jax.sim.demos import config_record

    tilt = f"_tilt{global_camera_tilt:g}" if global_camera_tilt else ""
    data_dir = os.path.join(data_root, f"{task}_{image_size}px{tilt}_seed{seed}")
    task_config = TASKS[task].config_class(image_size=image_size, global_camera_tilt_deg=global_camera_tilt)
    if os.path.exists(os.path.join(data_dir, "meta.json")):
        scene_defaults = scene_options(config_record(TASKS[task].config_class()))
        reason = cache_mismatch(read_meta(data_dir), episodes, config_record(task_config), scene_defaults)
        if reason is None:
            print(f"using the cached demonstrations in {data_dir}", file=sys.stderr)
            return data_dir
        print(f"not reusing {data_dir}: {reason}", file=sys.stderr)
    print(f"collecting {episodes} {task} demonstrations ({image_size}x{image_size}) -> {data_dir}",
          file=sys.stderr)
    bar = ProgressBar(episodes, f"{task} demonstrations collected")

    def progress(report):
        bar.update(report["succeeded"], report["succeeded"] / max(report["elapsed_s"], 1e-9),
                   f"demos ({report['attempted']} attempted)")

    try:
        meta = collect_demos(task, episodes, data_dir, seed=seed, image_size=image_size,
                             progress=progress, global_camera_tilt_deg=global_camera_tilt)
    finally:
        bar.close()
    if meta["succeeded"] < episodes:
        raise ValueError(f"the {task} expert succeeded in only {meta['succeeded']} of "
                         f"{meta['attempted']} attempts; {data_dir} is incomplete")
    return data_dir


def evaluation_seeds(args: argparse.Namespace) -> list[int] | None:
    """The ``--task`` job's closed-loop seeds, None for no evaluation; parsed before anything
    runs, so that a typo fails at once rather than after the training."""
    if not args.task or args.eval_seeds == "none":
        return None
    try:
        return parse_seeds(args.eval_seeds or (SMOKE_EVAL_SEEDS if args.preset == "smoke" else "0-11"))
    except ValueError as error:
        raise ValueError(f"--eval-seeds: {error}") from None


class SnapshotEvaluation:
    """A job's closed-loop evaluations during training (``run_training``'s ``evaluation``): one
    compiled program for all of a run's snapshots on the sim ``task``, as ``options`` say. Each
    snapshot's results go to ``<out>/curve/epoch_<E>/``, and a line per snapshot to
    ``<out>/curve.json``; the final one to ``options.out`` (default: ``<out>``)'s ``results.json``,
    and, for each of ``options.disturbed``, the final evaluation at that disturbance level (one
    more compiled program each) to its folder. A resumed run (``resume``) keeps the points of
    ``curve.json`` before its first snapshot."""

    def __init__(self, task: str, options: EvalOptions, resume: bool = False):
        self.task, self.options, self.resume = task, options, resume
        self.evaluators, self.curve, self.final = {}, None, None

    def start(self, policy, state, out: str) -> None:
        """Starts compiling the evaluations (clean, then each disturbed one) beside the training
        that is about to begin (``PolicyEvaluator.compile_ahead``)."""
        for level in (0, *(level for level, _ in self.options.disturbed)):
            self._evaluator(policy, out, level).compile_ahead(state.ema_params)

    def _evaluator(self, policy, out: str, disturbance: int = 0):
        from experiments.evaluate import PolicyEvaluator, with_sampler
        from tfdp_jax.training import recorded_scene

        if disturbance not in self.evaluators:
            options = self.options
            # The bar reports from inside the compiled rollout, and a program with host callbacks
            # is never stored in JAX's compilation cache: without a terminal to show it, leave it
            # out, so that a resumed or repeated run reuses the compiled evaluation.
            self.evaluators[disturbance] = PolicyEvaluator(
                with_sampler(policy, options.sampler, options.sample_steps), options.seeds,
                task=self.task, max_steps=options.max_steps, scene=recorded_scene(out),
                disturbance=disturbance, show_bar=sys.stderr.isatty(),
                progress=lambda message: print(message, file=sys.stderr, flush=True))
        return self.evaluators[disturbance]

    def __call__(self, epochs: float, policy, state, out: str, final: bool) -> None:
        options, evaluator = self.options, self._evaluator(policy, out)
        step = int(state.step)
        if self.curve is None:
            self.curve = _points_before(os.path.join(out, "curve.json"), step) if self.resume else []
        folder = (options.out or out) if final else os.path.join(out, "curve", f"epoch_{epochs:g}")
        results = evaluator(state.ema_params, folder, checkpoint=out, checkpoint_step=step,
                            epochs=epochs)
        self.curve.append({"epochs": epochs, "step": step, "success_rate": results["success_rate"],
                           "failures": results["failures"], "results": results["files"]["results"]})
        write_json(os.path.join(out, "curve.json"), self.curve)
        print(f"epoch {epochs:g} (step {step}): {summary_line(results)}", file=sys.stderr, flush=True)
        if final:
            self.final = results
            for level, folder in options.disturbed:
                disturbed = self._evaluator(policy, out, level)(state.ema_params, folder, checkpoint=out,
                                                                checkpoint_step=step, epochs=epochs)
                print(f"epoch {epochs:g} (step {step}), disturbance {level}: {summary_line(disturbed)}",
                      file=sys.stderr, flush=True)


def _points_before(path: str, step: int) -> list[dict]:
    """The learning curve's points in ``path`` (a run's ``curve.json``) before ``step``; none if
    there is no such file, or it is not a curve (said on stderr)."""
    if not os.path.exists(path):
        return []
    try:
        with open(path) as f:
            points = json.load(f)
        return [p for p in points if p["step"] < step]
    except (OSError, ValueError, TypeError, KeyError) as error:
        print(f"{path}: not a learning curve ({error}); starting it afresh", file=sys.stderr)
        return []


def run(args: argparse.Namespace) -> tuple[int, dict | None]:
    """The job of the command line ``args``: (exit code, the evaluation's results or None).
    Every flag is checked here, before anything is collected, trained or written."""
    try:
        policy, config = build_configs(args)
        seeds = evaluation_seeds(args)
        epochs = curve_epochs(args.eval_epochs)
        if epochs and seeds is None:
            raise ValueError("--eval-epochs needs an evaluation: --task, and --eval-seeds not 'none'")
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2, None
    evaluation = None if seeds is None else EvalOptions(
        tuple(seeds), args.eval_sampler, args.sample_steps, args.eval_max_steps, epochs)
    return run_job(policy, config, run_folder(args), task=args.task, data=args.data,
                   data_root=args.data_root, image_size=args.image_size, evaluation=evaluation,
                   episodes=args.episodes or (SMOKE_EPISODES if args.preset == "smoke" else None),
                   global_camera_tilt=args.global_camera_tilt, resume=args.resume,
                   devices=args.devices)


def run_job(policy, config, out: str, *, task: str | None = None, data: str | None = None,
            data_root: str = "data", episodes: int | None = None, image_size: int | None = None,
            global_camera_tilt: float = 0.0, evaluation: EvalOptions | None = None,
            resume: bool = False, devices: int | None = None) -> tuple[int, dict | None]:
    """Trains ``policy`` (a ``PolicyConfig``) with ``config`` (a ``TrainConfig``) into the run
    folder ``out`` and evaluates it: the job of ``python -m experiments.train``, as values.

    Args:
      task: the sim task; without ``data`` its demonstrations are collected (``task_dataset``:
        ``episodes``, default the paper's count, of ``image_size``, default the policy's, seen
        by the global camera tilted ``global_camera_tilt`` degrees, with the training seed, cached
        under ``data_root``).
      data: a dataset folder to train on instead.
      evaluation: the closed-loop evaluation on ``task`` (None: none).
      resume: continue from the latest checkpoint in ``out`` (a run with nothing left to train
        is evaluated from it).
      devices: split the batch over the first ``devices`` local devices (None: all).

    Returns:
      (exit code, the final evaluation's results dict or None). Errors are printed as one line;
      the code is 2 for a bad input, 1 for a fault (NaN loss, a full disk), 130 for Ctrl-C.
    """
    try:
        with run_lock(out):  # taken first: a busy or read-only run folder fails at once
            return _run_job(policy, config, out, task=task, data=data, data_root=data_root,
                            episodes=episodes, image_size=image_size,
                            global_camera_tilt=global_camera_tilt, evaluation=evaluation,
                            resume=resume, devices=devices)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2, None


def _trained_steps(history: dict, out: str) -> str:
    """'steps A-B in S s, compiling included': the steps this call trained and the loop's time
    up to its last report (``elapsed_s`` of the last line of metrics.jsonl, before the final
    evaluation)."""
    with open(os.path.join(out, "metrics.jsonl")) as metrics:
        last = json.loads(metrics.readlines()[-1])
    return (f"steps {int(history['step'][0])}-{int(history['step'][-1])} in {last['elapsed_s']:.1f} s, "
            "compiling included")


def _run_job(policy_config, config, out, *, task, data, data_root, episodes, image_size,
             global_camera_tilt, evaluation, resume, devices) -> tuple[int, dict | None]:
    try:
        if evaluation is not None and task is None:
            raise ValueError("an evaluation needs a sim task (--task)")
        snapshots = SnapshotEvaluation(task, evaluation, resume) if evaluation is not None else None
        data_dir = data or job_dataset(task, data_root, policy_config, config, episodes, image_size,
                                       global_camera_tilt)
        _, state, history, out = run_training(
            policy_config, config, out, data_dir, resume=resume, devices=devices,
            evaluation=snapshots, snapshot_epochs=evaluation.epochs if evaluation else ())
    except KeyboardInterrupt:
        print("interrupted: the run is saved up to its last checkpoint; continue with --resume "
              "(a run with nothing left to train evaluates its last checkpoint)", file=sys.stderr)
        return 130, None
    except (NonFiniteLossError, CheckpointWriteError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1, None
    except OSError as error:
        print(f"error: {error}; the finished steps up to the last checkpoint are kept, continue "
              "with --resume once the cause is fixed", file=sys.stderr)
        return 1, None
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2, None
    if len(history["loss"]):
        print(f"trained to step {int(state.step)} ({_trained_steps(history, out)}); mean loss of the last "
              f"10 steps {history['loss'][-10:].mean():.4f}; run folder {out}")
    else:
        print(f"nothing to train: the run in {out} is already at step {int(state.step)}")
    if evaluation is None:
        return 0, None
    results = snapshots.final
    if results is None:  # a resumed run that had nothing left to train
        results = run_evaluation(out, evaluation.seeds, evaluation.sampler, evaluation.sample_steps,
                                 out_dir=evaluation.out or out, task=task,
                                 max_steps=evaluation.max_steps, show_bar=sys.stderr.isatty(),
                                 progress=lambda message: print(message, file=sys.stderr, flush=True))
    print(f"evaluation: compile {results['compile_seconds']:.1f} s, run {results['run_seconds']:.1f} s")
    print(summary_line(results))
    return 0, results


def main(argv=None) -> int:
    args = parse_args(argv)
    use_compilation_cache()
    return run(args)[0]


if __name__ == "__main__":
    sys.exit(main())

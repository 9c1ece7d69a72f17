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

``main`` is three steps: parse_args -> dataset folder (``--data``, or collected for ``--task``)
-> run_training [-> evaluation for ``--task``].
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

import jax

from experiments.cli import HelpFormatter, by_preset, parse_seeds, renamed
from experiments.evaluate import run_evaluation, summary_line
from experiments.progress import ProgressBar
from tfdp_jax.data import load_dataset
from tfdp_jax.data.episode import read_meta
from tfdp_jax.diffusion import KINDS
from tfdp_jax.policy import VARIANTS
from tfdp_jax.policy.config import DTYPES
from tfdp_jax.presets import PRESETS, Preset, override
from tfdp_jax.sim.tasks import TASKS
from tfdp_jax.training import (CheckpointWriteError, NonFiniteLossError, record_training_data,
                               recorded_training_data, refuse_existing_run, run_lock, train)

SMOKE_EPISODES, SMOKE_EVAL_SEEDS = 1, "1"


def build_parser() -> argparse.ArgumentParser:
    def preset(value) -> str:
        return f"the preset's: {by_preset(PRESETS, lambda p: value(p.policy))}"

    def train_preset(value) -> str:
        return f"the preset's: {by_preset(PRESETS, lambda p: value(p.train))}"

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=HelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", help="dataset folder (episode_NNN.npz + meta.json)")
    source.add_argument("--task", choices=sorted(TASKS),
                        help="collect demonstrations of this sim task (if not cached), train, evaluate")
    parser.add_argument("--variant", default="tfdp", choices=VARIANTS)
    parser.add_argument("--sampler", default=None, choices=KINDS,
                        help=f"generative core (default: {preset(lambda p: p.sampler)})")
    parser.add_argument("--preset", default=None, choices=sorted(PRESETS),
                        help="network and optimisation sizes (default: 'gpu', the paper's networks with "
                             "the measured recipe, on an accelerator; 'quick' on a CPU)")
    parser.add_argument("--devices", type=int, default=None, help="devices to split the batch over (default: all)")
    length = parser.add_mutually_exclusive_group()
    length.add_argument("--train-steps", type=int, default=None,
                        help=f"optimiser steps (default: {train_preset(lambda c: c.num_steps)})")
    length.add_argument("--epochs", type=float, default=None,
                        help="passes over the training frames instead of --train-steps")
    parser.add_argument("--batch-size", type=int, default=None,
                        help=f"global batch (default: {train_preset(lambda c: c.batch_size)})")
    parser.add_argument("--learning-rate", type=float, default=None,
                        help=f"peak AdamW rate (default: {train_preset(lambda c: c.learning_rate)})")
    parser.add_argument("--dtype", default=None, choices=tuple(DTYPES),
                        help=f"computation dtype; parameters stay float32 (default: {preset(lambda p: p.dtype)})")
    recipe = parser.add_argument_group("policy settings")
    recipe.add_argument("--crop-fraction", type=float, default=None,
                        help=f"random / centre crop kept (default: {preset(lambda p: p.crop_fraction)})")
    recipe.add_argument("--n-action-steps", type=int, default=None,
                        help=f"actions executed per prediction (default: {preset(lambda p: p.n_action_steps)})")
    recipe.add_argument("--field-floor", type=float, default=None,
                        help="ambient fraction of the focused global view away from the trace "
                             f"(default: {preset(lambda p: p.rendering.focus_floor)})")
    parser.add_argument("--log-every", type=int, default=None,
                        help=f"steps between reports (default: {train_preset(lambda c: c.log_every)})")
    parser.add_argument("--checkpoint-every", type=int, default=None,
                        help=f"steps between checkpoints (default: {train_preset(lambda c: c.checkpoint_every)})")
    parser.add_argument("--set", nargs="+", action="extend", default=[], metavar="PART.FIELD=VALUE",
                        help="any configuration field, after the other flags, e.g. "
                             "policy.n_action_steps=8 train.learning_rate=3e-4 "
                             "policy.rendering.focus_floor=0.3 (tfdp_jax.presets)")
    parser.add_argument("--seed", type=int, default=0, help="the training seed")
    parser.add_argument("--out", default=None,
                        help="run folder (default: runs/[<task>_]<variant>_<sampler>_seed<S>)")
    parser.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    task = parser.add_argument_group("with --task")
    task.add_argument("--episodes", type=int, default=None,
                      help="demonstrations to collect (default: the paper's for the task; "
                           f"{SMOKE_EPISODES} with --preset smoke)")
    task.add_argument("--image-size", type=int, default=None,
                      help=f"camera images (default: {preset(lambda p: p.image_size)})")
    task.add_argument("--data-root", default="data", help="where collected demonstrations are cached")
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


def parse_args(argv=None) -> argparse.Namespace:
    args = build_parser().parse_args(argv)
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


def run_training(args: argparse.Namespace, data_dir: str, evaluation=None):
    """Loads ``data_dir``, trains with the flags' configuration; returns (policy, state, history, out).

    ``evaluation``, if given, is called as ``evaluation(epochs, policy, state, out, final)`` at the
    steps of ``--eval-epochs`` and after the last step.
    """
    policy_config, config = build_configs(args)
    out = run_folder(args)
    if not args.resume:  # before anything is written into the folder
        refuse_existing_run(out, config)
    else:
        recorded = recorded_training_data(out)
        if recorded is not None and recorded != os.path.abspath(data_dir):
            raise ValueError(f"{out}: --resume continues a run trained on {recorded}, not on "
                             f"{os.path.abspath(data_dir)} (training_data.json)")
    devices = jax.local_devices()[:args.devices] if args.devices else jax.local_devices()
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
        for epochs in curve_epochs(args):
            step = round(epochs * per_epoch)
            if not 1 <= step <= config.num_steps:
                raise ValueError(f"--eval-epochs {epochs:g} lies outside the run's "
                                 f"{config.num_steps / per_epoch:.1f} epochs")
            snapshots[step] = epochs
        snapshots[config.num_steps] = config.num_steps / per_epoch

    def on_snapshot(step, policy, state):
        evaluation(snapshots[step], policy, state, out, step == config.num_steps)

    os.makedirs(out, exist_ok=True)
    record_training_data(out, data_dir, read_meta(data_dir).get("task"))
    bar = ProgressBar(config.num_steps)
    with open(os.path.join(out, "metrics.jsonl"), "a" if args.resume else "w") as metrics:
        def progress(record):
            metrics.write(json.dumps(record) + "\n")
            metrics.flush()
            bar.update(record["step"], record["steps_per_s"], f"loss {record['loss']:.4f}")
        try:
            policy, state, history = train(policy_config, dataset, out, config, devices=devices,
                                           resume=args.resume, progress=progress,
                                           snapshot_steps=snapshots, on_snapshot=on_snapshot)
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


def curve_epochs(args: argparse.Namespace) -> list[float]:
    """The learning curve's epochs of ``--eval-epochs`` ('50,100' -> [50.0, 100.0])."""
    if not args.eval_epochs:
        return []
    try:
        epochs = [float(part) for part in args.eval_epochs.split(",") if part.strip()]
    except ValueError:
        raise ValueError(f"--eval-epochs must look like '50,100,150', got {args.eval_epochs!r}") from None
    if any(e <= 0 for e in epochs):
        raise ValueError(f"--eval-epochs must be positive, got {args.eval_epochs!r}")
    return sorted(set(epochs))


def cache_mismatch(meta: dict, episodes: int, task_config: dict) -> str | None:
    """Why a cached dataset's ``meta.json`` cannot serve (too few episodes, or collected with
    another task configuration: the fields that differ), or None if it can."""
    if meta.get("succeeded", 0) < episodes:
        return f"it holds {meta.get('succeeded', 0)} of the {episodes} demonstrations"
    cached = meta.get("task_config")
    if cached is None:
        return "its meta.json does not record the task configuration it was collected with"
    changed = sorted(k for k in task_config.keys() | cached.keys() if cached.get(k) != task_config.get(k))
    if changed:
        return "the task configuration changed since: " + ", ".join(
            f"{k} {cached.get(k)} -> {task_config.get(k)}" for k in changed)
    return None


def task_dataset(args: argparse.Namespace) -> str:
    """The dataset folder of ``--task``: collected now unless a complete one of the same task
    configuration is cached."""
    from tfdp_jax.sim.demos import collect_demos, config_record

    image_size = args.image_size or build_configs(args)[0].image_size
    paper_episodes = TASKS[args.task].demonstrations
    episodes = args.episodes or (SMOKE_EPISODES if args.preset == "smoke" else paper_episodes)
    data_dir = os.path.join(args.data_root, f"{args.task}_{image_size}px_seed{args.seed}")
    meta_path = os.path.join(data_dir, "meta.json")
    if os.path.exists(meta_path):
        with open(meta_path) as f:
            reason = cache_mismatch(json.load(f), episodes,
                                    config_record(TASKS[args.task].config_class(image_size=image_size)))
        if reason is None:
            print(f"using the cached demonstrations in {data_dir}", file=sys.stderr)
            return data_dir
        print(f"not reusing {data_dir}: {reason}", file=sys.stderr)
    print(f"collecting {episodes} {args.task} demonstrations ({image_size}x{image_size}) -> {data_dir}",
          file=sys.stderr)
    bar = ProgressBar(episodes)

    def progress(report):
        bar.update(report["succeeded"], report["succeeded"] / max(report["elapsed_s"], 1e-9),
                   f"demos ({report['attempted']} attempted)")

    try:
        meta = collect_demos(args.task, episodes, data_dir, seed=args.seed, image_size=image_size,
                             progress=progress)
    finally:
        bar.close()
    if meta["succeeded"] < episodes:
        raise ValueError(f"the {args.task} expert succeeded in only {meta['succeeded']} of "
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
    """The ``--task`` job's closed-loop evaluations during training (``run_training``'s
    ``evaluation``): one compiled program for all of a run's snapshots. Each snapshot's results go
    to ``<out>/curve/epoch_<E>/``, and a line per snapshot to ``<out>/curve.json``; the final one is
    also ``<out>/results.json``."""

    def __init__(self, args: argparse.Namespace, seeds: list[int]):
        self.args, self.seeds = args, seeds
        self.evaluator, self.curve, self.final = None, [], None

    def __call__(self, epochs: float, policy, state, out: str, final: bool) -> None:
        from experiments.evaluate import PolicyEvaluator, with_sampler

        if self.evaluator is None:
            policy = with_sampler(policy, self.args.eval_sampler, self.args.sample_steps)
            # The bar reports from inside the compiled rollout, and a program with host callbacks
            # is never stored in JAX's compilation cache: without a terminal to show it, leave it
            # out, so that a resumed or repeated run reuses the compiled evaluation.
            self.evaluator = PolicyEvaluator(
                policy, self.seeds, task=self.args.task, max_steps=self.args.eval_max_steps,
                show_bar=sys.stderr.isatty(),
                progress=lambda message: print(message, file=sys.stderr, flush=True))
        step = int(state.step)
        folder = out if final else os.path.join(out, "curve", f"epoch_{epochs:g}")
        results = self.evaluator(state.ema_params, folder, checkpoint=out, checkpoint_step=step,
                                 epochs=epochs)
        self.curve.append({"epochs": epochs, "step": step, "success_rate": results["success_rate"],
                           "failures": results["failures"], "results": results["files"]["results"]})
        with open(os.path.join(out, "curve.json"), "w") as f:
            json.dump(self.curve, f, indent=2)
        print(f"epoch {epochs:g} (step {step}): {summary_line(results)}", file=sys.stderr, flush=True)
        if final:
            self.final = results


def run(args: argparse.Namespace) -> tuple[int, dict | None]:
    """The job of ``args``: (exit code, the evaluation's results or None)."""
    try:
        with run_lock(run_folder(args)):  # taken first: a busy or read-only --out fails at once
            return _run(args)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2, None


def _run(args: argparse.Namespace) -> tuple[int, dict | None]:
    try:
        seeds = evaluation_seeds(args)
        if curve_epochs(args) and seeds is None:  # checked before collection and training
            raise ValueError("--eval-epochs needs an evaluation: --task, and --eval-seeds not 'none'")
        evaluation = SnapshotEvaluation(args, seeds) if seeds is not None else None
        data_dir = task_dataset(args) if args.task else args.data
        _, state, history, out = run_training(args, data_dir, evaluation)
    except KeyboardInterrupt:
        print("interrupted: the finished steps are checkpointed; continue with --resume "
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
        print(f"trained to step {int(state.step)}; mean loss of the last 10 steps "
              f"{history['loss'][-10:].mean():.4f}; run folder {out}")
    else:
        print(f"nothing to train: the run in {out} is already at step {int(state.step)}")
    if seeds is None:
        return 0, None
    results = evaluation.final
    if results is None:  # a resumed run that had nothing left to train
        results = run_evaluation(out, seeds, args.eval_sampler, args.sample_steps, out_dir=out,
                                 task=args.task, max_steps=args.eval_max_steps, show_bar=sys.stderr.isatty(),
                                 progress=lambda message: print(message, file=sys.stderr, flush=True))
    print(f"evaluation: compile {results['compile_seconds']:.1f} s, run {results['run_seconds']:.1f} s")
    print(summary_line(results))
    return 0, results


def main(argv=None) -> int:
    return run(parse_args(argv))[0]


if __name__ == "__main__":
    sys.exit(main())

"""Train a policy: ``python -m experiments.train --data DIR`` or ``--task keyboard`` [...].

With ``--task`` and no ``--data`` it is the whole job: it collects the paper's number of expert
demonstrations in simulation (cached under ``--data-root`` and reused), trains, evaluates
``--eval-seeds`` closed-loop trials (``experiments.evaluate.run_evaluation``), prints one summary
line and writes ``results.json`` into ``--out``.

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

from experiments.evaluate import parse_seeds, run_evaluation, summary_line
from experiments.progress import ProgressBar
from tfdp_jax.data import load_dataset
from tfdp_jax.policy import PRESETS as POLICY_PRESETS
from tfdp_jax.policy import VARIANTS
from tfdp_jax.sim.tasks import TASKS
from tfdp_jax.training import PRESETS as TRAIN_PRESETS
from tfdp_jax.training import NonFiniteLossError, train

SMOKE_EPISODES, SMOKE_EVAL_SEEDS = 1, "0"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", help="dataset folder (episode_NNN.npz + meta.json)")
    source.add_argument("--task", choices=sorted(TASKS),
                        help="collect demonstrations of this sim task (if not cached), train, evaluate")
    parser.add_argument("--variant", default="tfdp", choices=VARIANTS)
    parser.add_argument("--sampler", default=None, choices=("ddpm", "ddim", "flow"),
                        help="generative core (default: the preset's, ddpm)")
    parser.add_argument("--preset", default="paper", choices=sorted(POLICY_PRESETS),
                        help="network and optimisation sizes")
    parser.add_argument("--devices", type=int, default=None, help="devices to split the batch over (default: all)")
    parser.add_argument("--steps", type=int, default=None, help="optimiser steps (default: the preset's)")
    parser.add_argument("--batch-size", type=int, default=None, help="global batch (default: the preset's)")
    parser.add_argument("--log-every", type=int, default=None, help="steps between reports")
    parser.add_argument("--checkpoint-every", type=int, default=None, help="steps between checkpoints")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None,
                        help="run folder (default: runs/[<task>_]<variant>_<sampler>_seed<S>)")
    parser.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    task = parser.add_argument_group("with --task")
    task.add_argument("--episodes", type=int, default=None,
                      help="demonstrations to collect (default: the paper's for the task; "
                           f"{SMOKE_EPISODES} with --preset smoke)")
    task.add_argument("--image-size", type=int, default=None, help="camera images (default: the preset's)")
    task.add_argument("--data-root", default="data", help="where collected demonstrations are cached")
    task.add_argument("--eval-seeds", default=None,
                      help=f"closed-loop trials, '0-11' (default: the paper's 12; {SMOKE_EVAL_SEEDS} "
                           "with --preset smoke); 'none' skips evaluation")
    return parser


def parse_args(argv=None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def build_configs(args: argparse.Namespace):
    """(PolicyConfig, TrainConfig) of the preset with the flags applied."""
    policy = dataclasses.replace(POLICY_PRESETS[args.preset], variant=args.variant)
    if args.sampler is not None:
        policy = dataclasses.replace(policy, sampler=args.sampler)
    overrides = {"num_steps": args.steps, "batch_size": args.batch_size, "log_every": args.log_every,
                 "checkpoint_every": args.checkpoint_every, "seed": args.seed}
    config = dataclasses.replace(TRAIN_PRESETS[args.preset],
                                 **{k: v for k, v in overrides.items() if v is not None})
    return policy, config


def run_training(args: argparse.Namespace, data_dir: str):
    """Loads ``data_dir``, trains with the flags' configuration; returns (policy, state, history, out)."""
    policy_config, config = build_configs(args)
    prefix = f"{args.task}_" if args.task else ""
    out = args.out or os.path.join(
        "runs", f"{prefix}{policy_config.variant}_{policy_config.sampler}_seed{config.seed}")
    devices = jax.local_devices()[:args.devices] if args.devices else jax.local_devices()
    print(f"loading {data_dir}", file=sys.stderr)
    dataset = load_dataset(data_dir, policy_config.rendering)
    print(f"{dataset.num_frames} frames of {dataset.num_episodes} episodes, images "
          f"{dataset.image_size[0]}x{dataset.image_size[1]}; training {policy_config.variant} "
          f"({policy_config.sampler}) on {len(devices)} {devices[0].platform} device(s), batch "
          f"{config.batch_size}, {config.num_steps} steps -> {out}", file=sys.stderr)
    os.makedirs(out, exist_ok=True)
    bar = ProgressBar(config.num_steps)
    with open(os.path.join(out, "metrics.jsonl"), "a" if args.resume else "w") as metrics:
        def progress(record):
            metrics.write(json.dumps(record) + "\n")
            metrics.flush()
            bar.update(record["step"], record["steps_per_s"], f"loss {record['loss']:.4f}")
        try:
            policy, state, history = train(policy_config, dataset, out, config, devices=devices,
                                           resume=args.resume, progress=progress)
        finally:
            bar.close()
    return policy, state, history, out


def task_dataset(args: argparse.Namespace) -> str:
    """The dataset folder of ``--task``: collected now unless a complete one is cached."""
    from tfdp_jax.sim.demos import collect_demos

    image_size = args.image_size or POLICY_PRESETS[args.preset].image_size
    paper_episodes = TASKS[args.task].demonstrations
    episodes = args.episodes or (SMOKE_EPISODES if args.preset == "smoke" else paper_episodes)
    data_dir = os.path.join(args.data_root, f"{args.task}_{image_size}px_seed{args.seed}")
    meta_path = os.path.join(data_dir, "meta.json")
    if os.path.exists(meta_path):
        with open(meta_path) as f:
            if json.load(f).get("succeeded", 0) >= episodes:
                print(f"using the cached demonstrations in {data_dir}", file=sys.stderr)
                return data_dir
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
    return parse_seeds(args.eval_seeds or (SMOKE_EVAL_SEEDS if args.preset == "smoke" else "0-11"))


def run(args: argparse.Namespace) -> tuple[int, dict | None]:
    """The job of ``args``: (exit code, the evaluation's results or None)."""
    try:
        seeds = evaluation_seeds(args)
        data_dir = task_dataset(args) if args.task else args.data
        _, state, history, out = run_training(args, data_dir)
    except KeyboardInterrupt:
        print("interrupted: the finished steps are checkpointed; continue with --resume", file=sys.stderr)
        return 130, None
    except NonFiniteLossError as error:
        print(f"error: {error}", file=sys.stderr)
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
    results = run_evaluation(out, seeds, out_dir=out, task=args.task,
                             progress=lambda message: print(message, file=sys.stderr, flush=True),
                             show_bar=True)
    print(f"evaluation: compile {results['compile_seconds']:.1f} s, run {results['run_seconds']:.1f} s")
    print(summary_line(results))
    return 0, results


def main(argv=None) -> int:
    return run(parse_args(argv))[0]


if __name__ == "__main__":
    sys.exit(main())

"""Train a policy on a dataset folder: ``python -m experiments.train --data DIR [...]``.

Writes into ``--out``: the run's JSON files, orbax checkpoints (``tfdp_jax.training.checkpoint``)
and ``metrics.jsonl`` (one JSON object per report: step, loss, learning rate, gradient norm,
samples/s, ...). A progress bar with rate and ETA goes to stderr. The batch size is global (split
over ``--devices``); the image size comes from the data. Ctrl-C saves a checkpoint and stops;
``--resume`` continues from the latest one.

``main`` is three steps, so that collection (``--task``) and evaluation can slot in:
parse_args -> dataset folder -> run_training.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax

from tfdp_jax.data import load_dataset
from tfdp_jax.policy import PRESETS as POLICY_PRESETS
from tfdp_jax.policy import VARIANTS
from tfdp_jax.training import PRESETS as TRAIN_PRESETS
from tfdp_jax.training import NonFiniteLossError, train


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--data", required=True, help="dataset folder (episode_NNN.npz + meta.json)")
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
    parser.add_argument("--out", default=None, help="run folder (default: runs/<variant>_<sampler>_seed<S>)")
    parser.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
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


class ProgressBar:
    """``[#####.....] step/total  rate it/s  loss  ETA h:mm:ss`` redrawn in place on a stream."""

    def __init__(self, total: int, stream=sys.stderr, width: int = 30):
        self.total, self.stream, self.width = total, stream, width

    def update(self, step: int, steps_per_s: float, loss: float) -> None:
        filled = int(self.width * step / self.total)
        eta = (self.total - step) / steps_per_s if steps_per_s > 0 else float("inf")
        eta_text = time.strftime("%H:%M:%S", time.gmtime(eta)) if eta < 360_000 else "--:--:--"
        self.stream.write(f"\r[{'#' * filled}{'.' * (self.width - filled)}] {step}/{self.total} "
                          f"{steps_per_s:.2f} it/s  loss {loss:.4f}  ETA {eta_text}")
        self.stream.flush()

    def close(self) -> None:
        self.stream.write("\n")
        self.stream.flush()


def run_training(args: argparse.Namespace, data_dir: str):
    """Loads ``data_dir``, trains with the flags' configuration; returns (policy, state, history, out)."""
    policy_config, config = build_configs(args)
    out = args.out or os.path.join("runs", f"{policy_config.variant}_{policy_config.sampler}_seed{config.seed}")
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
            bar.update(record["step"], record["steps_per_s"], record["loss"])
        try:
            policy, state, history = train(policy_config, dataset, out, config, devices=devices,
                                           resume=args.resume, progress=progress)
        finally:
            bar.close()
    return policy, state, history, out


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        _, state, history, out = run_training(args, args.data)
    except KeyboardInterrupt:
        print("interrupted: the finished steps are checkpointed; continue with --resume", file=sys.stderr)
        return 130
    except NonFiniteLossError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if not len(history["loss"]):
        print(f"nothing to train: the run in {out} is already at step {int(state.step)}")
        return 0
    final = history["loss"][-10:].mean()
    print(f"trained to step {int(state.step)}; mean loss of the last 10 steps {final:.4f}; "
          f"run folder {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

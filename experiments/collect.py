"""Collect scripted expert demonstrations in MJX.

    python -m experiments.collect --task keyboard --episodes 30 [--out data/keyboard] \
        [--seed S] [--image-size 128] [--batch-size B] [--global-camera-tilt DEG] [--preview]

Batched expert rollouts (one jitted, vmapped scan per batch); only successful episodes are kept
and written as ``episode_NNN.npz`` plus ``meta.json``. ``--preview`` writes ``preview.png`` (the
three cameras at a few steps and the TCP path of the first episode) into the output folder.
"""

import argparse
import os
import sys

import numpy as np

from experiments.cli import add_global_camera_tilt
from experiments.compilation_cache import use_compilation_cache
from tfdp_jax.sim import TASKS
from tfdp_jax.data.collect import collect_demos


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, allow_abbrev=False,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", required=True, choices=sorted(TASKS))
    parser.add_argument("--episodes", type=int, default=None,
                        help="successful demonstrations to write (default: the paper's for the task)")
    parser.add_argument("--out", default=None, help="dataset folder (default: data/<task>)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--batch-size", type=int, default=None,
                        help="episodes per vmapped rollout (default: 32 on an accelerator, 1 on the CPU)")
    add_global_camera_tilt(parser)
    parser.add_argument("--preview", action="store_true", help="write preview.png of episode 0")
    args = parser.parse_args(argv)
    if args.episodes is None:
        args.episodes = TASKS[args.task].demonstrations
    if args.episodes < 1 or (args.batch_size or 1) < 1 or args.image_size < 1:
        parser.error("--episodes, --batch-size and --image-size must be positive")
    args.out = args.out or os.path.join("data", args.task)
    return args


def print_progress(p: dict) -> None:
    print(f"batch {p['batch']}: {p['succeeded']}/{p['attempted']} succeeded, "
          f"{p['elapsed_s']:.0f} s elapsed, ETA {p['eta_s']:.0f} s", flush=True)


def main(argv=None) -> int:
    args = parse_args(argv)
    use_compilation_cache()
    meta = collect_demos(args.task, args.episodes, args.out, seed=args.seed, image_size=args.image_size,
                         batch_size=args.batch_size, progress=print_progress,
                         global_camera_tilt_deg=args.global_camera_tilt)
    print(f"wrote {meta['succeeded']} episodes ({meta['attempted']} attempted) to {args.out}")
    if args.preview and meta["succeeded"]:
        from tfdp_jax.sim.preview import preview_sheet

        with np.load(os.path.join(args.out, "episode_000.npz")) as episode:
            preview_sheet(dict(episode), os.path.join(args.out, "preview.png"))
        print(f"preview: {os.path.join(args.out, 'preview.png')}")
    return 0 if meta["succeeded"] >= args.episodes else 1


if __name__ == "__main__":
    sys.exit(main())

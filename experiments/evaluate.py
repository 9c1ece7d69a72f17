"""Evaluate a trained policy closed loop: ``python -m experiments.evaluate --checkpoint DIR``.

All seeds run in ONE compiled call (``tfdp_jax.eval.evaluate``: a ``lax.scan`` over control steps,
vmapped over seeds). Prints the compile time and the run time apart, and one summary line; writes
into ``--out``: ``results.json`` (``tfdp_jax.eval.summary`` plus the checkpoint it came from),
``trajectories.png`` (TCP paths coloured by outcome) and, with ``--video``, ``rollout_seed<S>.gif``
of the first seed with its trace views.

``run_evaluation`` is the reusable part (``experiments.train --task`` and ``experiments.replicate``
call it).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from typing import Callable, Sequence

from experiments.progress import ProgressBar
from tfdp_jax.diffusion import KINDS
from tfdp_jax.sim.tasks import TASKS

RESULTS, TRAJECTORIES = "results.json", "trajectories.png"


def parse_seeds(text: str) -> list[int]:
    """'0-23' -> [0, ..., 23]; '1,5,7' -> [1, 5, 7]; '0-3,8' -> [0, 1, 2, 3, 8]."""
    seeds = []
    for part in text.split(","):
        part = part.strip()
        low, dash, high = part.partition("-")
        try:
            seeds.extend(range(int(low), int(high) + 1) if dash else [int(part)])
        except ValueError:
            raise ValueError(f"seeds must look like '0-23' or '1,5,7', got {text!r}") from None
        if dash and int(high) < int(low):
            raise ValueError(f"seed range {part!r} is empty (high < low)")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must not repeat, got {text!r}")
    return seeds


def with_sampler(policy, sampler: str | None, steps: int | None):
    """The policy with its sampler (and sampling steps) replaced for evaluation.

    DDPM and DDIM share the trained network (both predict epsilon), flow matching does not, so a
    switch between flow and the other two is rejected.
    """
    config = policy.config
    if sampler is None and steps is None:
        return policy
    sampler = sampler or config.sampler
    if sampler not in KINDS:
        raise ValueError(f"sampler must be one of {KINDS}, got {sampler!r}")
    if (sampler == "flow") != (config.sampler == "flow"):
        raise ValueError(f"sampler {sampler!r} cannot run a network trained with {config.sampler!r}")
    if steps is not None and steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    return policy.replace(config=dataclasses.replace(config, sampler=sampler, num_inference_steps=steps))


def run_evaluation(checkpoint_dir: str, seeds: Sequence[int], sampler: str | None = None,
                   steps: int | None = None, out_dir: str | None = None, video: bool = False,
                   progress: Callable[[str], None] | None = None, *, task: str = "keyboard",
                   max_steps: int | None = None, sampler_rng_seed: int = 0,
                   show_bar: bool = False) -> dict:
    """Evaluates the latest checkpoint of a run folder on ``seeds``; returns the results dict.

    Args:
      checkpoint_dir: a training run's folder (``tfdp_jax.training.checkpoint``).
      seeds: the evaluation episodes.
      sampler, steps: override the trained sampler / its number of sampling steps.
      out_dir: where the files go (default: ``<checkpoint_dir>/eval_<sampler>[_<steps>]``).
      video: also write a GIF of the first seed with its trace views.
      progress: called with a short message before and after each phase.
      task: the sim task (a name of ``tfdp_jax.sim.TASKS``).
      max_steps: shorten the episodes (default: the task's time limit).
      sampler_rng_seed: the root of the sampler's noise.
      show_bar: draw a progress bar (episode-steps done, rate, ETA) on stderr while it runs.

    Returns:
      ``tfdp_jax.eval.summary`` plus checkpoint, checkpoint_step and the files written.
    """
    from tfdp_jax.eval import evaluate, plot_trajectories, summary, write_video
    from tfdp_jax.policy import Runner
    from tfdp_jax.sim import make_env
    from tfdp_jax.training import load_trained_policy

    report = progress or (lambda message: None)
    report(f"loading {checkpoint_dir}")
    policy, params, checkpoint_step = load_trained_policy(checkpoint_dir)
    policy = with_sampler(policy, sampler, steps)
    config = policy.config
    options = {"image_size": config.image_size}
    if max_steps is not None:
        options["max_steps"] = max_steps
    env = make_env(task, **options)
    out_dir = out_dir or os.path.join(
        checkpoint_dir, f"eval_{config.sampler}" + (f"_{steps}" if steps else ""))
    os.makedirs(out_dir, exist_ok=True)

    bar, clock, done = ProgressBar(len(seeds) * env.max_steps), [time.perf_counter()], [0]

    def phase(name):
        if name == "running":
            clock[0] = time.perf_counter()
        if name == "done" and show_bar:
            bar.close()
        report(f"evaluation {name}")

    def on_steps(steps):
        done[0] += int(steps)
        bar.update(done[0], done[0] / max(time.perf_counter() - clock[0], 1e-9), "episode-steps")

    rollouts = evaluate(env, Runner(policy, params), seeds, sampler_rng_seed=sampler_rng_seed,
                        record_frames=video, progress=phase, on_steps=on_steps if show_bar else None)
    results = summary(rollouts, env, task=task, variant=config.variant, sampler=config.sampler,
                      sampler_steps=policy.sampler.num_inference_steps)
    results.update(checkpoint=checkpoint_dir, checkpoint_step=checkpoint_step,
                   sampler_rng_seed=sampler_rng_seed, files={})
    title = (f"{task} · {config.variant} · {config.sampler}: "
             f"{sum(results['success'])}/{len(results['success'])} successes")
    results["files"]["trajectories"] = plot_trajectories(
        rollouts, os.path.join(out_dir, TRAJECTORIES), title=title)
    if video:
        report("writing the video")
        name = f"rollout_seed{results['seeds'][0]}.gif"
        results["files"]["video"] = write_video(rollouts, os.path.join(out_dir, name), config.rendering,
                                                fps=1.0 / env.control_dt)
    results["files"]["results"] = os.path.join(out_dir, RESULTS)
    with open(results["files"]["results"], "w") as f:
        json.dump(results, f, indent=2)
    report(f"wrote {out_dir}")
    return results


def summary_line(results: dict) -> str:
    """One line: task, variant, sampler, successes, success rate, failure reasons."""
    failures = ", ".join(f"{reason} {n}" for reason, n in sorted(results["failures"].items())) or "none"
    return (f"{results['task']} {results['variant']} {results['sampler']}"
            f"({results['sampler_steps']} steps): {sum(results['success'])}/{len(results['success'])} "
            f"successes, success rate {results['success_rate']:.3f}; failures: {failures}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--checkpoint", required=True, help="training run folder")
    parser.add_argument("--seeds", default="0-11", help="'0-23' or '1,5,7'")
    parser.add_argument("--sampler", default=None, choices=KINDS, help="default: the trained one")
    parser.add_argument("--steps", type=int, default=None, help="sampling steps (default: the sampler's)")
    parser.add_argument("--task", default="keyboard", choices=sorted(TASKS))
    parser.add_argument("--max-steps", type=int, default=None, help="episode length (default: the task's)")
    parser.add_argument("--video", action="store_true", help="write a GIF of the first seed")
    parser.add_argument("--out", default=None, help="output folder (default: CHECKPOINT/eval_<sampler>)")
    parser.add_argument("--sampler-seed", type=int, default=0)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        results = run_evaluation(args.checkpoint, seeds, args.sampler, args.steps, args.out, args.video,
                                 progress=lambda message: print(message, file=sys.stderr, flush=True),
                                 task=args.task, max_steps=args.max_steps,
                                 sampler_rng_seed=args.sampler_seed, show_bar=True)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"compile {results['compile_seconds']:.1f} s, run {results['run_seconds']:.1f} s "
          f"({len(results['seeds'])} seeds x {results['max_steps']} steps)")
    print(summary_line(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())

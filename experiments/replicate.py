"""Reproduce the paper's Table I in simulation: ``python -m experiments.replicate --task keyboard``.

For each variant it runs the keyboard job of ``experiments.train --task`` (demonstrations are
collected once and shared), evaluates every variant on the same seeds, and writes into ``--out``
``table.md`` (success per variant and where each failure happened, like the paper's Table I) and
``replicate.json`` (the per-variant results behind it). A variant whose run folder already holds
the results of the same seeds is not trained again, and an interrupted one resumes from its last
checkpoint, so an interrupted replicate continues where it stopped when run again. Flags it does not know are passed to every variant's
``experiments.train`` (e.g. ``--epochs 150 --dtype bfloat16 --batch-size 256``), so that all
variants share one recipe.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from experiments import train
from experiments.cli import HelpFormatter, parse_seeds, renamed
from tfdp_jax.diffusion import KINDS
from tfdp_jax.policy import VARIANTS
from tfdp_jax.presets import PRESETS
from tfdp_jax.sim.tasks import TASKS


def failure_cells(results: dict) -> str:
    """'stage 3 wrong event (delete) x2; stage 0 time limit x1' from a results.json dict."""
    counts: dict[str, int] = {}
    for episode in results["episodes"]:
        failure = episode["failure"]
        if failure is None:
            continue
        what = f"stage {failure['stage']} {failure['reason']}"
        if "event" in failure:
            what += f" ({failure['event']})"
        counts[what] = counts.get(what, 0) + 1
    return "; ".join(f"{what} x{n}" for what, n in sorted(counts.items())) or "none"


def table(task: str, rows: dict[str, dict]) -> str:
    """The markdown table: variant, success rate, the paper's figure, failures by stage."""
    paper = TASKS[task].paper_table_i
    lines = ["| variant | success | successes / trials | paper (real FR3) | failures (stage reached, reason) |",
             "|---|---:|---:|---:|---|"]
    for variant, results in rows.items():
        wins, trials = sum(results["success"]), len(results["success"])
        reference = f"{paper[variant]:.2f} %" if variant in paper else "-"
        lines.append(f"| {variant} | {100 * results['success_rate']:.2f} % | {wins} / {trials} "
                     f"| {reference} | {failure_cells(results)} |")
    return "\n".join(lines)


def finished_results(run_dir: str, seeds: list[int]) -> dict | None:
    """The results.json of a finished run in ``run_dir`` evaluated on ``seeds``, else None."""
    path = os.path.join(run_dir, "results.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        results = json.load(f)
    return results if results.get("seeds") == seeds else None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=HelpFormatter)
    parser.add_argument("--task", default="keyboard", choices=sorted(TASKS))
    parser.add_argument("--variants", default="dp,tfdp",
                        help=f"comma-separated, from {','.join(VARIANTS)}")
    parser.add_argument("--eval-seeds", default="24",
                        help="evaluation trials of every variant: '24' (seeds 0-23), '0-23' or '1,5,7'")
    parser.add_argument("--preset", default=None, choices=sorted(PRESETS),
                        help="policy / training preset (default: experiments.train's, by backend)")
    parser.add_argument("--sampler", default=None, choices=KINDS,
                        help="generative core (default: the preset's)")
    parser.add_argument("--train-steps", type=int, default=None,
                        help="optimiser steps (default: the preset's)")
    parser.add_argument("--seed", type=int, default=0, help="the training seed")
    parser.add_argument("--data-root", default="data", help="where demonstrations are cached")
    parser.add_argument("--out", default=None, help="default: runs/replicate_<task>_<preset>")
    renamed(parser, steps="--train-steps (optimiser steps)",
            seeds="--eval-seeds ('24' is seeds 0-23, as in experiments.train and evaluate)")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args, train_flags = parser.parse_known_args(argv)
    args.preset = args.preset or train.default_preset()
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or not variants:
        print(f"error: --variants must be a comma-separated subset of {VARIANTS}, got {args.variants!r}",
              file=sys.stderr)
        return 2
    try:
        seeds = parse_seeds(args.eval_seeds)
    except ValueError as error:
        print(f"error: --eval-seeds: {error}", file=sys.stderr)
        return 2
    out = args.out or os.path.join("runs", f"replicate_{args.task}_{args.preset}")
    os.makedirs(out, exist_ok=True)
    rows = {}
    for variant in variants:
        flags = ["--task", args.task, "--variant", variant, "--preset", args.preset,
                 "--eval-seeds", args.eval_seeds, "--seed", str(args.seed),
                 "--data-root", args.data_root, "--out", os.path.join(out, variant), "--resume"]
        if args.sampler:
            flags += ["--sampler", args.sampler]
        if args.train_steps:
            flags += ["--train-steps", str(args.train_steps)]
        flags += train_flags
        results = finished_results(os.path.join(out, variant), seeds)
        if results is not None:
            print(f"== {variant}: reusing {os.path.join(out, variant, 'results.json')}", file=sys.stderr)
        else:
            print(f"== {variant}: python -m experiments.train {' '.join(flags)}", file=sys.stderr,
                  flush=True)
            code, results = train.run(train.parse_args(flags))
            if code != 0:
                return code
        rows[variant] = results
        with open(os.path.join(out, "replicate.json"), "w") as f:
            json.dump({"task": args.task, "preset": args.preset, "train_flags": train_flags,
                       "variants": rows}, f, indent=2)
    markdown = table(args.task, rows)
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write(markdown + "\n")
    print(markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Closed-loop evaluation throughput: episodes per second of one compiled evaluation over N seeds.

For each number of seeds N it compiles the keyboard task's closed-loop evaluation
(``tfdp_jax.eval.compile_evaluation``, as ``experiments.evaluate`` runs it: every seed's episode
renders its three cameras and steps the physics at every control step and re-plans with the
policy's sampler every ``n_action_steps`` steps; ``vmap`` over seeds on an accelerator, one scan
of all seeds' steps on the CPU) and times its runs: episodes/s and control steps/s summed over the
seeds. The policy has the preset's networks with random weights: its time per chunk does not
depend on their values, and every episode runs to the time limit (``--max-steps``, default the
task's), as a failing policy's would. ``--conv-impls xla matmul`` gives each number of seeds a
row per way of computing the UNet's convolutions (``PolicyConfig.unet_conv_impl``).

    python -m benchmarks.eval_bench [--seeds 24,256] [--variant tfdp] [--preset gpu]
        [--image-size 128] [--max-steps N] [--conv-impls xla ...] [--rounds 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics

import jax

from benchmarks.infer_bench import workspace_normalizer
from benchmarks.timing import report, run_meta, save_rows
from tfdp_jax.eval import compile_evaluation
from tfdp_jax.models.conv1d import IMPLS as CONV_IMPLS
from tfdp_jax.policy import VARIANTS, Policy, Runner
from tfdp_jax.presets import PRESETS
from tfdp_jax.sim import make_env


def bench(env, runner: Runner, seeds: int, rounds: int) -> dict:
    """Compiles the evaluation of ``seeds`` seeds, runs it once untimed and ``rounds`` times."""
    evaluation = compile_evaluation(env, runner, seeds)
    evaluation(runner, range(seeds))
    run_seconds = statistics.median(evaluation(runner, range(seeds), round_ + 1).run_seconds
                                    for round_ in range(rounds))
    steps = env.max_steps
    chunks = seeds * -(-steps // runner.policy.config.n_action_steps)
    return {"seeds": seeds, "conv_impl": runner.policy.config.conv_impl, "max_steps": steps,
            "compile_s": evaluation.compile_seconds,
            "run_s": run_seconds, "episodes_per_s": seeds / run_seconds,
            "control_steps_per_s": seeds * steps / run_seconds, "chunks_per_s": chunks / run_seconds}


def format_table(rows: list[dict]) -> str:
    lines = ["| seeds | convs | steps each | compile s | run s | episodes/s | control steps/s | chunks/s |",
             "|---:|---|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['seeds']} | {r.get('conv_impl', 'xla')} | {r['max_steps']} | {r['compile_s']:.1f} "
              f"| {r['run_s']:.2f} | {r['episodes_per_s']:.1f} | {r['control_steps_per_s']:,.0f} "
              f"| {r['chunks_per_s']:,.0f} |"
              for r in rows]
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    """The command line's options (``argv``: the arguments, default ``sys.argv[1:]``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--seeds", default="24,256", help="comma-separated numbers of seeds")
    parser.add_argument("--variant", default="tfdp", choices=VARIANTS)
    parser.add_argument("--preset", default="gpu", choices=sorted(PRESETS))
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--max-steps", type=int, default=None,
                        help="control steps per episode (default: the task's)")
    parser.add_argument("--conv-impls", nargs="+", default=["auto"], choices=("auto", *CONV_IMPLS),
                        help="the UNet's convolutions, a row per value (default: auto, the library's "
                             "choice: matmul on the CPU, xla elsewhere)")
    parser.add_argument("--rounds", type=int, default=2, help="timed runs per number of seeds")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    try:
        args.seeds = [int(n) for n in args.seeds.split(",")]
    except ValueError:
        parser.error(f"--seeds: comma-separated integers, got {args.seeds!r}")
    if min(args.seeds) < 1 or args.rounds < 1:
        parser.error("--seeds and --rounds must be >= 1")
    return args


def main(argv=None) -> None:
    args = parse_args(argv)
    options = {"image_size": args.image_size}
    if args.max_steps is not None:
        options["max_steps"] = args.max_steps
    env = make_env("keyboard", **options)
    config = dataclasses.replace(PRESETS[args.preset].policy, variant=args.variant, image_size=args.image_size)
    runners = []
    for impl in args.conv_impls:  # the same parameters for every impl
        policy = Policy(normalizer=workspace_normalizer(), action_dim=4,
                        config=dataclasses.replace(config, unet_conv_impl=impl))
        runners.append(Runner(policy=policy, params=policy.init(jax.random.key(0))))
    meta = run_meta(benchmark="eval_bench", task="keyboard", variant=args.variant, preset=args.preset,
                    image_size=args.image_size, sampler=config.sampler, n_action_steps=config.n_action_steps,
                    unit="median seconds of one evaluation run; rates summed over its seeds")
    print(f"# eval_bench {meta['date_utc']} on {meta['backend']} ({meta['device']}), jax {meta['jax']}, "
          f"{args.variant} ({args.preset} preset, {config.sampler}), {args.image_size}x{args.image_size}",
          flush=True)
    rows = []
    for seeds in args.seeds:
        for runner in runners:
            rows.append(bench(env, runner, seeds, args.rounds))
            print(format_table(rows[-1:]).splitlines()[-1], flush=True)
            save_rows(meta, rows, args.json)
    report(format_table(rows), meta, rows, args.json)


if __name__ == "__main__":
    main()

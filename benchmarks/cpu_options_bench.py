"""XLA:CPU options for the programs that step an env: compile and run seconds side by side.

Each program is traced once, as ``tfdp_jax.sim.compiling`` traces it on the CPU (substeps looped),
and compiled with each option set: today's (``compiling.CPU_COMPILER_OPTIONS``: the
while-loop-invariant code motion pass off) first, then the same with LLVM's optimisation level
(``xla_backend_optimization_level``, XLA's default 2) set to each of ``--levels``. Every compiled
program runs ``--rounds`` times after one untimed run; ``max |d ee|`` is the largest difference of
its end-effector path from the first option set's, in metres (the same program, rounded otherwise).

Programs (``--programs``):
  expert_keyboard, expert_drawers  one expert episode of the task, 32 px, rendered, to its time
                                   limit (``demos.rollout``, as collection records it)
  eval_keyboard                    the quick preset's TF-DP closed-loop evaluation, keyboard 64 px,
                                   2 seeds x 60 steps, random weights (``compile_evaluation``)

    python -m benchmarks.cpu_options_bench [--programs ...] [--levels 1] [--rounds 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import statistics
import time

import jax
import numpy as np

from benchmarks.infer_bench import workspace_normalizer
from benchmarks.timing import report, run_meta, save_rows
from tfdp_jax.eval import compile_evaluation
from tfdp_jax.policy import Policy, Runner
from tfdp_jax.presets import PRESETS
from tfdp_jax.sim import compiling, demos, make_env

PROGRAMS = ("expert_keyboard", "expert_drawers", "eval_keyboard")


def expert_program(task: str):
    """(compile(options) -> (run() -> ee path, compile seconds)) of one expert episode."""
    env = make_env(task, image_size=32)
    state, plan = jax.jit(functools.partial(demos.expert_start, env))(jax.random.PRNGKey(0))
    actions = demos.plan_actions(plan, env.max_steps)
    with compiling.looped_substeps():
        began = time.perf_counter()
        lowered = jax.jit(functools.partial(demos.rollout, env, render=True)).lower(state, actions)
        trace_seconds = time.perf_counter() - began

    def compile_with(options):
        began = time.perf_counter()
        compiled = lowered.compile(options)
        return (lambda: compiled(state, actions)[1]["ee_pos"]), trace_seconds + time.perf_counter() - began

    return compile_with


def eval_program():
    """The same for the quick preset's evaluation of 2 seeds x 60 steps."""
    env = make_env("keyboard", image_size=64, max_steps=60)
    config = dataclasses.replace(PRESETS["quick"].policy, variant="tfdp", image_size=64)
    policy = Policy(normalizer=workspace_normalizer(), config=config, action_dim=4)
    runner = Runner(policy=policy, params=policy.init(jax.random.key(0)))

    def compile_with(options):
        evaluation = compile_evaluation(env, runner, 2, compiler_options=options)
        return (lambda: evaluation(runner, [0, 1]).tcp_path), evaluation.compile_seconds

    return compile_with


def option_sets(levels: list[int]) -> list[tuple[str, dict]]:
    today = dict(compiling.CPU_COMPILER_OPTIONS)
    return [("today", today)] + [(f"-O{level}", {**today, "xla_backend_optimization_level": level})
                                 for level in levels]


def format_table(rows: list[dict]) -> str:
    lines = ["| program | options | compile s | run s | max abs d ee (m) |", "|---|---|---:|---:|---:|"]
    lines += [f"| {r['program']} | {r['options']} | {r['compile_s']:.1f} | {r['run_s']:.3f} "
              f"| {r['max_abs_d_ee']:.1e} |" for r in rows]
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    """The command line's options (``argv``: the arguments, default ``sys.argv[1:]``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--programs", nargs="+", default=list(PROGRAMS), choices=PROGRAMS)
    parser.add_argument("--levels", default="1", help="comma-separated LLVM optimisation levels")
    parser.add_argument("--rounds", type=int, default=2, help="timed runs per compiled program")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    try:
        args.levels = [int(level) for level in args.levels.split(",")]
    except ValueError:
        parser.error(f"--levels: comma-separated integers, got {args.levels!r}")
    if args.rounds < 1:
        parser.error("--rounds must be >= 1")
    return args


def main(argv=None) -> None:
    args = parse_args(argv)
    if jax.default_backend() != "cpu":
        raise SystemExit("cpu_options_bench measures XLA:CPU options: run it on the CPU")
    meta = run_meta(benchmark="cpu_options_bench", unit="median seconds of one run of the program")
    print(f"# cpu_options_bench {meta['date_utc']}, {meta['cpu_count']} CPUs, jax {meta['jax']}", flush=True)
    rows = []
    for program in args.programs:
        compile_with = eval_program() if program == "eval_keyboard" else expert_program(program.split("_")[1])
        reference = None
        for name, options in option_sets(args.levels):
            run, seconds = compile_with(options)
            path = np.asarray(run())  # untimed: the first run
            reference = path if reference is None else reference
            run_seconds = []
            for _ in range(args.rounds):
                began = time.perf_counter()
                jax.block_until_ready(run())
                run_seconds.append(time.perf_counter() - began)
            rows.append({"program": program, "options": name, "compiler_options": options,
                         "compile_s": seconds, "run_s": statistics.median(run_seconds),
                         "max_abs_d_ee": float(np.abs(path - reference).max())})
            print(format_table(rows[-1:]).splitlines()[-1], flush=True)
            save_rows(meta, rows, args.json)
    report(format_table(rows), meta, rows, args.json)


if __name__ == "__main__":
    main()

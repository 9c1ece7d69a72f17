"""How far off a policy's actions may be before a task fails: the scripted expert, with its
position targets shifted by a constant offset along one axis, over a few seeds.

    python -m experiments.expert_margin --task keyboard --axis z \
        --offsets 0,0.003,0.006,0.009,0.012 [--eval-seeds 8] [--set press_depth=0.02] [--out FILE]

For each offset d, the expert's actions a_t = (x, y, z, grip) become a_t + d e_axis at every
step; the table gives the success rate and the mean stage reached. A policy whose executed targets
are biased by more than the largest offset that still succeeds cannot solve the task, however
well it has learned the motion. ``--set NAME=VALUE`` overrides a field of the task's configuration
(for example the expert's ``press_depth``; typed and checked by ``tfdp_jax.presets.override``),
to compare task designs by their margins.
"""

import argparse
import dataclasses
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.cli import parse_seeds, renamed
from experiments.compilation_cache import use_compilation_cache
from tfdp_jax.eval import device_description
from tfdp_jax.files import write_json
from tfdp_jax.presets import override
from tfdp_jax.sim import TASKS, compiling, make_env
from tfdp_jax.sim.demos import expert_start, plan_actions, rollout

AXES = {"x": 0, "y": 1, "z": 2}


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, allow_abbrev=False,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", required=True, choices=sorted(TASKS))
    parser.add_argument("--axis", default="z", choices=sorted(AXES))
    parser.add_argument("--offsets", default="0,0.003,0.006,0.009,0.012",
                        help="comma-separated offsets in metres (default: %(default)s)")
    parser.add_argument("--eval-seeds", default="8",
                        help="the expert's episodes per offset: '8' (seeds 0-7), '0-7' or '1,5,7'")
    parser.add_argument("--set", nargs="+", action="extend", default=[], metavar="NAME=VALUE",
                        help="fields of the task's configuration, e.g. press_depth=0.02")
    renamed(parser, seeds="--eval-seeds ('8' is seeds 0-7, as in experiments.train and evaluate)")
    parser.add_argument("--out", default=None, help="write the table as JSON here")
    args = parser.parse_args(argv)
    try:
        args.offsets = [float(v) for v in args.offsets.split(",")]
    except ValueError:
        parser.error(f"--offsets must be comma-separated numbers, got {args.offsets!r}")
    try:
        args.eval_seeds = parse_seeds(args.eval_seeds)
    except ValueError as error:
        parser.error(f"--eval-seeds: {error}")
    try:
        args.overrides = task_overrides(args.task, args.set)
    except ValueError as error:
        parser.error(str(error))
    return args


def task_overrides(task: str, assignments: list[str]) -> dict:
    """The fields of ``task``'s configuration that ``assignments`` (``["press_depth=0.02"]``)
    change, typed and checked as ``tfdp_jax.presets.override`` does: {"press_depth": 0.02}."""
    default = TASKS[task].config_class()
    changed = override(default, assignments)
    return {f.name: getattr(changed, f.name) for f in dataclasses.fields(default)
            if getattr(changed, f.name) != getattr(default, f.name)}


def main(argv=None) -> int:
    args = parse_args(argv)
    use_compilation_cache()
    env = make_env(args.task, **args.overrides)
    axis = AXES[args.axis]

    @compiling.jit
    def episode(rng, offset):
        state, plan = expert_start(env, rng)
        actions = plan_actions(plan, env.max_steps)
        final, _ = rollout(env, state, actions.at[:, axis].add(offset), render=False)
        return final.success, final.stage

    rows, start = [], time.time()
    for offset in args.offsets:
        outcomes = [episode(jax.random.fold_in(jax.random.PRNGKey(0), i), jnp.float32(offset))
                    for i in args.eval_seeds]
        success = np.array([bool(s) for s, _ in outcomes])
        stage = np.array([int(g) for _, g in outcomes])
        rows.append(dict(offset=offset, success_rate=float(success.mean()), mean_stage=float(stage.mean())))
        print(f"{args.axis} {offset * 1000:+6.1f} mm: success {success.mean():5.0%}  mean stage "
              f"{stage.mean():.2f}  ({time.time() - start:.0f} s)", flush=True)
    if args.out:
        write_json(args.out, dict(task=args.task, device=device_description(), axis=args.axis,
                                  seeds=args.eval_seeds, overrides=args.overrides, rows=rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())

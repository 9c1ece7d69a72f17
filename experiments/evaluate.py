"""Evaluate a trained policy closed loop: ``python -m experiments.evaluate --checkpoint DIR``.

All seeds run in ONE compiled call (``tfdp_jax.eval.compile_evaluation``: on a GPU a ``lax.scan``
over control steps of the step vmapped over seeds, on the CPU one scan of the seeds' episodes back
to back). Prints the compile time and the run time apart, and one summary line; writes into
``--out``: ``results.json`` (``tfdp_jax.eval.summary`` plus the checkpoint it came from),
``paths.npz`` (every episode's TCP path, ``write_paths``), then ``trajectories.png`` (TCP paths
coloured by outcome) and, with ``--video``, ``rollout_seed<S>.gif`` of the first seed with its
trace views.

``PolicyEvaluator`` (compiled once, evaluates any parameters of one policy configuration) and
``run_evaluation`` (a run folder's latest checkpoint) are the reusable parts; ``experiments.train
--task`` and ``experiments.replicate`` use them.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import threading
import time
from typing import Callable, Sequence

from experiments.cli import HelpFormatter, parse_seeds, renamed
from experiments.compilation_cache import use_compilation_cache
from experiments.progress import ProgressBar
from tfdp_jax.diffusion import KINDS
from tfdp_jax.files import atomic_open, write_json
from tfdp_jax.sim.disturbance import LEVELS as DISTURBANCE_LEVELS
from tfdp_jax.sim.tasks import TASKS

RESULTS, PATHS, TRAJECTORIES = "results.json", "paths.npz", "trajectories.png"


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


def with_action_steps(policy, n_action_steps: int | None):
    """The policy executing ``n_action_steps`` actions of each predicted chunk (``None``: as
    trained): at most ``prediction_horizon - obs_steps + 1``, which the trained network predicts.
    The network keeps its trained ``prediction_horizon`` (which ``PolicyConfig`` would otherwise
    shorten with fewer actions: 12 -> 8 for dp_histact's 8 observations executing 1)."""
    if n_action_steps is None:
        return policy
    config = policy.config
    most = config.prediction_horizon - config.obs_steps + 1
    if not isinstance(n_action_steps, int) or not 1 <= n_action_steps <= most:
        raise ValueError(f"n_action_steps must be an int in 1-{most} (the network predicts "
                         f"{config.prediction_horizon} steps from {config.obs_steps} observations), "
                         f"got {n_action_steps!r}")
    return policy.replace(config=dataclasses.replace(config, n_action_steps=n_action_steps,
                                                     horizon=config.prediction_horizon))


class InBackground:
    """``fn()`` run in a daemon thread (one that never holds up the interpreter's exit, after a
    Ctrl-C say); ``result()`` waits for it and returns its value or raises its exception."""

    def __init__(self, fn: Callable[[], object]):
        self._value, self._error = None, None
        self._thread = threading.Thread(target=self._run, args=(fn,), daemon=True)
        self._thread.start()

    def _run(self, fn) -> None:
        try:
            self._value = fn()
        except BaseException as error:  # handed to the caller of result()
            self._error = error

    def result(self):
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value


class PolicyEvaluator:
    """Closed-loop evaluation of one policy configuration on fixed seeds, compiled once.

    The first call compiles the rollout (``tfdp_jax.eval.compile_evaluation``); later calls with
    other parameters of the same configuration (a learning curve's snapshots) reuse it. Each call
    writes ``results.json`` and ``paths.npz`` into its folder first, then the trajectory figure (skipped, with one
    line saying so, when matplotlib is missing) and, with ``video``, the GIF. The scenes are the
    task's with ``scene``, the scene options of the policy's demonstrations
    (``tfdp_jax.sim.scene_options``, recorded in the run's ``training_data.json``).
    """

    def __init__(self, policy, seeds: Sequence[int], *, task: str = "keyboard",
                 max_steps: int | None = None, sampler_rng_seed: int = 0, video: bool = False,
                 progress: Callable[[str], None] | None = None, show_bar: bool = False,
                 reset_keys=None, disturbance: int = 0, scene: dict | None = None):
        from tfdp_jax.sim import make_env

        options = {**(scene or {}), "image_size": policy.config.image_size, "disturbance": disturbance}
        if max_steps is not None:
            options["max_steps"] = max_steps
        self.policy, self.seeds, self.task = policy, list(seeds), task
        self.env = make_env(task, **options)
        self.sampler_rng_seed, self.video, self.show_bar = sampler_rng_seed, video, show_bar
        self.reset_keys = reset_keys
        self.report = progress or (lambda message: None)
        self._compiled = self._ahead = None
        self._bar, self._done, self._clock = None, [0], [time.perf_counter()]

    def compile_ahead(self, params) -> None:
        """Starts compiling the rollout for the shapes of ``params`` in a background thread,
        which the first call then waits for (its errors are raised there): what an accelerator's
        host compiles while its device trains."""
        import jax

        from tfdp_jax.policy import Runner

        if self._compiled is None and self._ahead is None:
            shapes = jax.eval_shape(lambda: params)  # the thread holds no parameters
            self._ahead = InBackground(lambda: self._compile(Runner(self.policy, shapes), " beside training"))

    def _compile(self, runner, beside: str = ""):
        from tfdp_jax.eval import compile_evaluation

        self.report("evaluation compiling" + beside)

        def on_steps(steps):
            self._done[0] += int(steps)
            self._bar.update(self._done[0], self._done[0] / max(time.perf_counter() - self._clock[0], 1e-9),
                             "episode-steps")

        return compile_evaluation(self.env, runner, len(self.seeds), record_frames=self.video,
                                  on_steps=on_steps if self.show_bar else None)

    def __call__(self, params, out_dir: str, **provenance) -> dict:
        """Evaluates ``params``; returns the results dict (``tfdp_jax.eval.summary`` plus
        ``provenance``, e.g. checkpoint and checkpoint_step) and writes it to ``out_dir``."""
        from tfdp_jax.eval import plot_trajectories, summary, write_video
        from tfdp_jax.policy import Runner

        runner = Runner(self.policy, params)
        if self._compiled is None:
            self._compiled = self._ahead.result() if self._ahead is not None else self._compile(runner)
        self.report("evaluation running")
        self._bar = ProgressBar(len(self.seeds) * self.env.max_steps, "control steps of all seeds")
        self._done[0], self._clock[0] = 0, time.perf_counter()
        rollouts = self._compiled(runner, self.seeds, self.sampler_rng_seed, self.reset_keys)
        if self.show_bar:
            self._bar.close()
        config = self.policy.config
        results = summary(rollouts, self.env, task=self.task, variant=config.variant,
                          sampler=config.sampler, sampler_steps=self.policy.sampler.num_inference_steps)
        results.update(provenance, n_action_steps=config.n_action_steps,
                       sampler_rng_seed=self.sampler_rng_seed, files={})
        os.makedirs(out_dir, exist_ok=True)
        results["files"]["results"] = os.path.join(out_dir, RESULTS)
        results["files"]["paths"] = write_paths(rollouts, os.path.join(out_dir, PATHS))
        try:
            write_json(results["files"]["results"], results)
        except OSError as error:  # the numbers still reach the user
            raise OSError(error.errno, f"could not write {results['files']['results']} "
                          f"({error.strerror}); the results were: {summary_line(results)}") from error
        title = (f"{self.task} · {config.variant} · {config.sampler}: "
                 f"{sum(results['success'])}/{len(results['success'])} successes")
        figures = {"trajectories": lambda: plot_trajectories(
            rollouts, os.path.join(out_dir, TRAJECTORIES), title=title)}
        if self.video:
            name = f"rollout_seed{results['seeds'][0]}.gif"
            figures["video"] = lambda: write_video(rollouts, os.path.join(out_dir, name),
                                                   config.rendering, fps=1.0 / self.env.control_dt)
        for kind, draw in figures.items():
            try:
                results["files"][kind] = draw()
            except ModuleNotFoundError as error:
                self.report(f"skipped the {kind} ({error.name} is missing: pip install -e '.[viz]')")
        write_json(results["files"]["results"], results)
        self.report(f"wrote {out_dir}")
        return results


def write_paths(rollouts, path: str) -> str:
    """Writes the episodes' TCP paths to ``path`` (npz, atomic) and returns it: seeds int32[N],
    success bool[N], steps int32[N] and tcp_path float32[N, T, 3] (the position observed at each
    control step, frozen once the episode ended), so that where a policy went can be redrawn or
    analysed without the figure's optional dependency."""
    import numpy as np

    with atomic_open(path, "wb") as f:
        np.savez_compressed(f, seeds=np.asarray(rollouts.seeds), success=np.asarray(rollouts.success),
                            steps=np.asarray(rollouts.steps), tcp_path=np.asarray(rollouts.tcp_path))
    return path


def demo_reset_keys(data_dir: str, episodes: Sequence[int]):
    """uint32[N, 2]: the keys the sim demonstrations ``episodes`` of ``data_dir`` were reset from
    (``meta.json``'s ``reset_keys``, written by ``tfdp_jax.data.collect.collect_demos``)."""
    import numpy as np

    from tfdp_jax.data.episode import read_meta

    keys = read_meta(data_dir).get("reset_keys")
    if keys is None:
        raise ValueError(f"{data_dir}/meta.json: field 'reset_keys' is missing (only simulated "
                         "demonstrations collected by experiments.collect record their scenes)")
    if any(not 0 <= e < len(keys) for e in episodes):
        raise ValueError(f"--eval-seeds index the demonstrations of {data_dir}: 0-{len(keys) - 1}, "
                         f"got {list(episodes)}")
    return np.asarray([keys[e] for e in episodes], np.uint32)


def run_evaluation(checkpoint_dir: str, seeds: Sequence[int], sampler: str | None = None,
                   steps: int | None = None, out_dir: str | None = None, video: bool = False,
                   progress: Callable[[str], None] | None = None, *, task: str | None = None,
                   max_steps: int | None = None, sampler_rng_seed: int = 0,
                   show_bar: bool = False, demos: str | None = None, disturbance: int = 0,
                   n_action_steps: int | None = None) -> dict:
    """Evaluates the latest checkpoint of a run folder on ``seeds``; returns the results dict.

    Args:
      checkpoint_dir: a training run's folder (``tfdp_jax.training.checkpoint``).
      seeds: the evaluation episodes.
      sampler, steps: override the trained sampler / its number of sampling steps.
      out_dir: where the files go (default: ``default_out_dir``: one folder per setting).
      video: also write a GIF of the first seed with its trace views.
      progress: called with a short message before and after each phase.
      task: the sim task (a name of ``tfdp_jax.sim.TASKS``; default: the one the run recorded
        in ``training_data.json``, else keyboard); another than the recorded one is an error.
      max_steps: the episodes' time limit in control steps (default: the task's).
      sampler_rng_seed: the root of the sampler's noise.
      show_bar: draw a progress bar (episode-steps done, rate, ETA) on stderr while it runs.
      demos: a folder of simulated demonstrations: episode i then starts from the scene of
        demonstration ``seeds[i]`` (``demo_reset_keys``), e.g. to check that a policy reproduces
        its own training demonstrations.
      disturbance: the visual disturbance level of the scenes (``tfdp_jax.sim.disturbance``).
      n_action_steps: actions executed per predicted chunk (default: the trained setting).

    Returns:
      ``tfdp_jax.eval.summary`` plus checkpoint, checkpoint_step (and demos) and the files written.
    """
    from tfdp_jax.training import (load_trained_policy, read_run_files, recorded_scene, recorded_task,
                                   run_lock)

    read_run_files(checkpoint_dir)  # a folder that is not a run fails here, naming the file
    trained_on = recorded_task(checkpoint_dir)
    if task is None:
        task = trained_on or "keyboard"
    elif trained_on is not None and task != trained_on:
        raise ValueError(f"{checkpoint_dir}: the run was trained on task {trained_on!r} "
                         f"(training_data.json), not {task!r}")
    if task not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {task!r}")
    reset_keys = demo_reset_keys(demos, seeds) if demos else None

    report = progress or (lambda message: None)
    report(f"loading {checkpoint_dir}")
    policy, params, checkpoint_step = load_trained_policy(checkpoint_dir, report=report)
    policy = with_action_steps(with_sampler(policy, sampler, steps), n_action_steps)
    out_dir = out_dir or default_out_dir(checkpoint_dir, policy.config.sampler, steps, n_action_steps,
                                         max_steps, disturbance, demos, sampler_rng_seed)
    with run_lock(out_dir):
        evaluator = PolicyEvaluator(policy, seeds, task=task, max_steps=max_steps,
                                    sampler_rng_seed=sampler_rng_seed, video=video, progress=report,
                                    show_bar=show_bar, reset_keys=reset_keys, disturbance=disturbance,
                                    scene=recorded_scene(checkpoint_dir))
        provenance = {"demos": demos} if demos else {}
        return evaluator(params, out_dir, checkpoint=checkpoint_dir,
                         checkpoint_step=checkpoint_step, **provenance)


def default_out_dir(checkpoint_dir: str, sampler: str, steps: int | None = None,
                    n_action_steps: int | None = None, max_steps: int | None = None,
                    disturbance: int = 0, demos: str | None = None, sampler_rng_seed: int = 0) -> str:
    """``<checkpoint_dir>/eval_<sampler>[_<steps>][_act<n>][_max<N>][_dist<L>][_demos][_seed<S>]``:
    each setting that changes the episodes gets its own folder (a rerun with other ``--eval-seeds``
    replaces the folder's results)."""
    name = f"eval_{sampler}" + "".join(suffix for suffix, given in (
        (f"_{steps}", steps), (f"_act{n_action_steps}", n_action_steps), (f"_max{max_steps}", max_steps),
        (f"_dist{disturbance}", disturbance), ("_demos", demos), (f"_seed{sampler_rng_seed}", sampler_rng_seed))
        if given)
    return os.path.join(checkpoint_dir, name)


def summary_line(results: dict) -> str:
    """One line: task, variant, sampler, successes, success rate, failure reasons."""
    failures = ", ".join(f"{reason} {n}" for reason, n in sorted(results["failures"].items())) or "none"
    return (f"{results['task']} {results['variant']} {results['sampler']}"
            f"({results['sampler_steps']} steps): {sum(results['success'])}/{len(results['success'])} "
            f"successes, success rate {results['success_rate']:.3f}; failures: {failures}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=HelpFormatter, allow_abbrev=False)
    parser.add_argument("--checkpoint", required=True, help="training run folder")
    parser.add_argument("--eval-seeds", default="12", help="'12' (seeds 0-11), '0-23' or '1,5,7'")
    parser.add_argument("--sampler", default=None, choices=KINDS, help="default: the trained one")
    parser.add_argument("--sample-steps", type=int, default=None,
                        help="sampling steps (default: the sampler's: all K diffusion steps for "
                             "ddpm, 10 for ddim and flow)")
    parser.add_argument("--n-action-steps", type=int, default=None,
                        help="actions executed per predicted chunk (default: the trained setting)")
    parser.add_argument("--task", default=None, choices=sorted(TASKS),
                        help="default: the run's own (training_data.json), else keyboard")
    parser.add_argument("--max-steps", type=int, default=None, help="episode length (default: the task's)")
    parser.add_argument("--video", action="store_true", help="write a GIF of the first seed")
    parser.add_argument("--out", default=None,
                        help="output folder (default: CHECKPOINT/eval_<sampler>[_<sample steps>]"
                             "[_act<n>][_max<N>][_dist<L>][_demos][_seed<S>], one per setting)")
    parser.add_argument("--sampler-seed", type=int, default=0)
    parser.add_argument("--demos", default=None,
                        help="start from the scenes of these simulated demonstrations "
                             "(--eval-seeds then index its episodes)")
    parser.add_argument("--disturbance", type=int, default=0, choices=[0, *DISTURBANCE_LEVELS],
                        help="visual disturbance level: distractors and clutter (0: none)")
    renamed(parser, steps="--sample-steps (sampling steps)",
            seeds="--eval-seeds ('12' is seeds 0-11, '0-23' a range, '1,5,7' a list)")
    return parser


def exit_code(evaluation: Callable[[], dict], interrupted: str) -> tuple[int, dict | None]:
    """Runs ``evaluation()`` for a command line: (0, its results), or, having printed why, (130,
    None) on Ctrl-C (``interrupted`` says what is lost), (2, None) on a bad input, (1, None) on a
    failed read or write."""
    try:
        return 0, evaluation()
    except KeyboardInterrupt:
        print(f"interrupted: {interrupted}", file=sys.stderr)
        return 130, None
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2, None
    except OSError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1, None


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    use_compilation_cache()

    def evaluation() -> dict:
        try:
            seeds = parse_seeds(args.eval_seeds)
        except ValueError as error:
            raise ValueError(f"--eval-seeds: {error}") from None
        return run_evaluation(args.checkpoint, seeds, args.sampler, args.sample_steps, args.out,
                              args.video,
                              progress=lambda message: print(message, file=sys.stderr, flush=True),
                              task=args.task, max_steps=args.max_steps,
                              sampler_rng_seed=args.sampler_seed, show_bar=sys.stderr.isatty(),
                              demos=args.demos, disturbance=args.disturbance,
                              n_action_steps=args.n_action_steps)

    code, results = exit_code(evaluation, "the evaluation stopped; its results (results.json, "
                                          "paths.npz) are written once every episode has run, "
                                          "before any figure")
    if code == 0:
        print(f"compile {results['compile_seconds']:.1f} s, run {results['run_seconds']:.1f} s "
              f"({len(results['seeds'])} seeds x {results['max_steps']} steps)")
        print(summary_line(results))
    return code


if __name__ == "__main__":
    sys.exit(main())

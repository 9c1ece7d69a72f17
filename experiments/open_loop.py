"""Open-loop diagnostic: ``python -m experiments.open_loop --checkpoint DIR [--data DIR] ...``.

Feeds the policy every observation window of the chosen demonstrations (cut as training cuts
them) and compares its executed actions with the demonstration's at the same frames
(``tfdp_jax.eval.open_loop``): the mean position error in cm per task stage (read off the
demonstration, ``tfdp_jax.eval.stages``) and overall, beside two baselines:

    hold      execute the current end-effector position for every step (holding still)
    nn        the executed slice of the training window whose ee_pos window is nearest
    nn+time   the same with the frame's index in its episode as one more coordinate,
              weighted ``--time-weight`` metres per control step (``tfdp_jax.eval.nearest``)

On the training data itself (the default ``--data``) the nearest-window baselines leave each
window's own episode out. The grip error is reported apart when the demonstrated grip varies.
``--denoising-steps 0,10,20,49`` adds the one-step denoising error at those diffusion steps
(``tfdp_jax.eval.denoising``: the epsilon error and the executed slice's x0 error in cm), with the
centre crop of inference and, where the policy crops, training's random crop. Prints the tables
and writes everything (per stage and per window) to ``--json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import numpy as np

from experiments.cli import HelpFormatter, parse_seeds
from experiments.compilation_cache import use_compilation_cache
from experiments.evaluate import with_sampler
from experiments.progress import ProgressBar
from tfdp_jax.diffusion import KINDS
from tfdp_jax.files import write_json

HOLD, POLICY, NN, NN_TIME = "hold", "policy", "nn", "nn+time"
METHODS = (POLICY, HOLD, NN, NN_TIME)
UNSEGMENTED = "unsegmented"
DEFAULT_TIME_WEIGHT = 0.01


def parse_episodes(text: str | None, num_episodes: int, flag: str = "--episodes") -> list[int]:
    """'0-3,8' -> [0, 1, 2, 3, 8] (indices in file order); None -> all of them."""
    if text is None:
        return list(range(num_episodes))
    try:
        episodes = parse_seeds(text)
    except ValueError as error:
        raise ValueError(f"{flag}: {str(error).replace('seed', 'episode')}") from None
    bad = [e for e in episodes if not 0 <= e < num_episodes]
    if bad:
        raise ValueError(f"{flag}: episode(s) {bad} out of range: the data has {num_episodes} "
                         f"episodes (0-{num_episodes - 1})")
    return episodes


def parse_steps(text: str) -> list[int]:
    """'0,10,20,49' -> [0, 10, 20, 49], for ``--denoising-steps`` (a list, never a count)."""
    try:
        return [int(part) for part in text.split(",")]
    except ValueError:
        raise ValueError(f"--denoising-steps must be diffusion steps separated by commas, "
                         f"e.g. '0,10,20,49', got {text!r}") from None


def stage_labels(task: str | None, episodes: list[tuple[int, np.ndarray]],
                 warn) -> tuple[tuple[str, ...], list[np.ndarray]]:
    """(stage names, int[T_e] labels per episode) from the task's segmentation, if it has one.

    Args:
      task: the data's task (``meta.json``).
      episodes: (episode index, its actions float[T_e, A]) pairs.
      warn: called with a message for each episode the segmentation rejects; that episode is
        labelled ``unsegmented`` (a last stage). A task without a segmentation gives no stages
        (labels -1: overall only).
    """
    from tfdp_jax.eval import SEGMENTATIONS, StageError

    if task not in SEGMENTATIONS:
        return (), [np.full(len(action), -1) for _, action in episodes]
    names, segment = SEGMENTATIONS[task]
    labels = []
    for i, action in episodes:
        try:
            labels.append(segment(action))
        except StageError as error:
            warn(f"episode {i}: {error}; its windows count as '{UNSEGMENTED}'")
            labels.append(np.full(len(action), len(names)))
    if any((l == len(names)).any() for l in labels):
        names = names + (UNSEGMENTED,)
    return names, labels


def run_open_loop(checkpoint_dir: str, data_dir: str | None = None, episodes: str | None = None,
                  sampler: str | None = None, steps: int | None = None,
                  train_data_dir: str | None = None, time_weight: float = DEFAULT_TIME_WEIGHT,
                  batch_size: int = 64, sampler_rng_seed: int = 0, warn=None,
                  show_bar: bool = False, checkpoint_step: int | None = None,
                  denoising_steps: list[int] | None = None) -> dict:
    """The diagnostic's results dict (see ``build_parser`` for the arguments' meaning).

    Raises:
      ValueError / FileNotFoundError naming the flag or file at fault.
    """
    from tfdp_jax.data import load_dataset, read_meta
    from tfdp_jax.data.episode import episode_paths
    from tfdp_jax.eval import (Trajectories, denoising_errors, device_description, executed_frames, grip_error,
                               nearest_window_actions, position_error, predict_windows,
                               read_trajectories, summarize)
    from tfdp_jax.training import load_trained_policy, read_run_files, recorded_training_data
    from tfdp_jax.training.checkpoint import POLICY_CONFIG

    warn = warn or (lambda message: None)
    if not os.path.isfile(os.path.join(checkpoint_dir, POLICY_CONFIG)):
        raise FileNotFoundError(f"--checkpoint {checkpoint_dir}: not a training run folder "
                                f"(no {POLICY_CONFIG})")
    if batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {batch_size}")
    recorded = recorded_training_data(checkpoint_dir)
    if recorded is not None and not os.path.isdir(recorded):
        warn(f"the training data recorded by {checkpoint_dir} ({recorded}) is gone")
        recorded = None
    data_dir = data_dir or recorded
    if data_dir is None:
        raise ValueError(f"--data is required: {checkpoint_dir} records no training data")
    train_data_dir = train_data_dir or recorded
    cfg = with_sampler(read_run_files(checkpoint_dir)[0], sampler, steps).config
    dataset = load_dataset(data_dir, cfg.rendering)
    if dataset.image_size != (cfg.image_size, cfg.image_size):
        raise ValueError(f"--data {data_dir}: images are {dataset.image_size[0]} x "
                         f"{dataset.image_size[1]}, the policy of {checkpoint_dir} takes "
                         f"{cfg.image_size} x {cfg.image_size}")
    chosen = parse_episodes(episodes, dataset.num_episodes)
    try:
        policy, params, checkpoint_step = load_trained_policy(checkpoint_dir, checkpoint_step)
    except FileNotFoundError as error:  # orbax names no step that exists; say which do
        raise FileNotFoundError(f"--checkpoint-step {checkpoint_step}: {checkpoint_dir} has no such "
                                f"checkpoint ({error})") from None
    policy = with_sampler(policy, sampler, steps)
    bounds = np.asarray(dataset.episode_bounds)
    frames = np.concatenate([np.arange(*bounds[e]) for e in chosen]).astype(np.int32)
    action = np.asarray(dataset.action)
    task = read_meta(data_dir).get("task")
    names, labels = stage_labels(task, [(e, action[slice(*bounds[e])]) for e in chosen], warn)
    labels = np.concatenate(labels)

    window = (cfg.obs_steps, cfg.prediction_horizon, cfg.n_action_steps)
    target = action[executed_frames(dataset, frames, *window)]
    bar, clock = ProgressBar(len(frames), "windows predicted"), time.perf_counter()

    def on_batch(done, total):
        if show_bar:
            bar.update(done, done / max(time.perf_counter() - clock, 1e-9), "windows")

    predicted = predict_windows(policy, params, dataset, frames, jax.random.PRNGKey(sampler_rng_seed),
                                batch_size, on_batch)
    seconds = time.perf_counter() - clock
    if show_bar:
        bar.close()

    nn = {NN: None, NN_TIME: None}
    same_data = train_data_dir is not None and os.path.realpath(train_data_dir) == os.path.realpath(data_dir)
    if train_data_dir is None:
        warn(f"no nearest-window baselines: {checkpoint_dir} records no training data; "
             "pass --train-data")
    else:
        train = (Trajectories(ee_pos=dataset.ee_pos, action=dataset.action,
                              episode_start=dataset.episode_start, episode_end=dataset.episode_end)
                 if same_data else read_trajectories(train_data_dir))
        for name, weight in ((NN, 0.0), (NN_TIME, time_weight)):
            nn[name] = nearest_window_actions(train, dataset, frames, *window, time_weight=weight,
                                              leave_episode_out=same_data)
        if nn[NN] is None:
            warn("no nearest-window baselines: the training data has one episode, and it is "
                 "the evaluated data (its own episode is left out)")

    held = np.asarray(dataset.ee_pos)[frames]
    errors = {POLICY: position_error(predicted, target), HOLD: position_error(held, target),
              **{k: None if v is None else position_error(v, target) for k, v in nn.items()}}
    grip = None
    if target.shape[-1] > 3 and np.ptp(target[..., 3]) > 0:
        grip = summarize({POLICY: grip_error(predicted, target),
                          **{k: None if v is None else grip_error(v, target) for k, v in nn.items()}},
                         labels, names, scale=1.0)
    denoising = None
    if denoising_steps:
        denoising = {}
        for crop, random_crop_images in (("centre", False), ("training", True)):
            if random_crop_images and cfg.crop_fraction == 1.0:
                denoising[crop] = None  # no crop: the same images as the centre "crop"
                continue
            mse, x0 = denoising_errors(policy, params, dataset, frames, denoising_steps,
                                       jax.random.PRNGKey(sampler_rng_seed), batch_size=batch_size,
                                       random_crop_images=random_crop_images)
            denoising[crop] = [{"step": int(k), "epsilon_mse": float(mse[:, i].mean()),
                                "x0_cm": float(100 * position_error(x0[:, i], target).mean())}
                               for i, k in enumerate(denoising_steps)]
    paths = episode_paths(data_dir)
    starts = np.asarray(dataset.episode_start)[frames]
    episode_of = {int(bounds[e][0]): e for e in chosen}
    return {
        "checkpoint": checkpoint_dir, "checkpoint_step": checkpoint_step, "data": data_dir,
        "train_data": train_data_dir, "leave_episode_out": same_data, "task": task,
        "variant": cfg.variant, "sampler": cfg.sampler,
        "sampler_steps": policy.sampler.num_inference_steps, "sampler_seed": sampler_rng_seed,
        "n_obs_steps": cfg.obs_steps, "n_action_steps": cfg.n_action_steps,
        "time_weight_m_per_step": time_weight,
        "episodes": [{"index": e, "file": os.path.basename(paths[e])} for e in chosen],
        "stages": list(names), "position_cm": summarize(errors, labels, names), "grip": grip,
        "denoising": denoising,
        "predict_seconds": seconds, "device": device_description(),
        "windows": [{"episode": episode_of[int(s)], "frame": int(t - s),
                     "stage": names[l] if l >= 0 else None,
                     **{f"{m}_cm": None if errors[m] is None else float(100 * errors[m][i])
                        for m in METHODS}}
                    for i, (t, s, l) in enumerate(zip(frames, starts, labels))],
    }


def format_table(results: dict) -> str:
    """The per-stage table of mean errors (cm), one row per stage and one overall."""
    def cell(entry):
        return f"{entry['mean']:9.2f}" if entry is not None else f"{'-':>9}"

    lines = [f"open-loop error of the {results['n_action_steps']} executed actions "
             f"({results['variant']}, {results['sampler']}-{results['sampler_steps']}, "
             f"{len(results['episodes'])} episodes of {results['data']}): mean |xyz| in cm",
             f"{'stage':<16}{'windows':>8}" + "".join(f"{m:>9}" for m in METHODS)]
    rows = list(results["position_cm"]["stages"].items()) + [("overall", results["position_cm"]["overall"])]
    for name, entry in rows:
        lines.append(f"{name:<16}{entry['windows']:>8}" + "".join(cell(entry[m]) for m in METHODS))
    if results["grip"] is not None:
        grip = results["grip"]["overall"]
        lines.append("grip |error| overall: " + ", ".join(
            f"{m} {grip[m]['mean']:.3f}" for m in (POLICY, NN, NN_TIME) if grip[m] is not None))
    if results["denoising"] is not None:
        crops = {crop: rows for crop, rows in results["denoising"].items() if rows is not None}
        lines.append("one-step denoising error by diffusion step (epsilon MSE, x0 of the executed "
                     "slice in cm), by crop: " + ", ".join(crops))
        lines.append(f"{'step':>6}" + "".join(f"{crop + ' eps':>16}{crop + ' x0':>14}" for crop in crops))
        for i, row in enumerate(next(iter(crops.values()))):
            lines.append(f"{row['step']:>6}" + "".join(
                f"{rows[i]['epsilon_mse']:>16.4f}{rows[i]['x0_cm']:>14.2f}" for rows in crops.values()))
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=HelpFormatter, allow_abbrev=False)
    parser.add_argument("--checkpoint", required=True, help="training run folder")
    parser.add_argument("--data", default=None,
                        help="demonstrations to compare with (default: the run's training data)")
    parser.add_argument("--episodes", default=None, help="'3' (episodes 0-2), '0-3,8': episodes of --data in file order "
                        "(default: all)")
    parser.add_argument("--sampler", default=None, choices=KINDS, help="default: the trained one")
    parser.add_argument("--sample-steps", type=int, default=None,
                        help="sampling steps (default: the sampler's)")
    parser.add_argument("--train-data", default=None,
                        help="training demonstrations for the nearest-window baselines "
                        "(default: the run's recorded training data)")
    parser.add_argument("--time-weight", type=float, default=DEFAULT_TIME_WEIGHT,
                        help="nn+time: metres per control step of the time coordinate")
    parser.add_argument("--batch-size", type=int, default=64, help="windows per policy call")
    parser.add_argument("--sampler-seed", type=int, default=0)
    parser.add_argument("--checkpoint-step", type=int, default=None,
                        help="which of the run's checkpoints (default: the latest)")
    parser.add_argument("--denoising-steps", default=None,
                        help="also the one-step denoising error at these diffusion steps, e.g. "
                        "'0,10,20,49' (ddpm and ddim policies)")
    parser.add_argument("--json", default=None, help="output file (default: CHECKPOINT/open_loop.json)")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    use_compilation_cache()

    def warn(message):
        print(f"warning: {message}", file=sys.stderr, flush=True)

    try:
        denoising_steps = parse_steps(args.denoising_steps) if args.denoising_steps else None
        results = run_open_loop(args.checkpoint, args.data, args.episodes, args.sampler,
                                args.sample_steps, args.train_data, args.time_weight,
                                args.batch_size, args.sampler_seed, warn=warn, show_bar=True,
                                checkpoint_step=args.checkpoint_step,
                                denoising_steps=denoising_steps)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    path = args.json or os.path.join(args.checkpoint, "open_loop.json")
    write_json(path, results)
    print(format_table(results))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

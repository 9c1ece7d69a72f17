"""Where a keyboard evaluation's presses went: ``python -m experiments.presses EVAL_DIR [...]``.

Reads an evaluation folder's ``paths.npz`` and ``results.json`` (``experiments.evaluate``, or a
learning-curve point of ``experiments.train``) and lists, per episode, every press attempt: a
stretch of control steps in which the observed TCP is within ``--near`` (default 1 cm) above the
resting key tops, or below them. At the stretch's lowest point it gives

    key      the key whose centre is nearest in the table plane
    depth    how far below the resting key top the TCP went (m; negative: it stayed above)
    offset   (u, v), the TCP's offset from that key's centre in the keyboard's frame (u across
             the key, v along it; the space bar is 24 mm in u and 120 mm in v)
    on_key   whether the point lies on the key's top face (|u| <= half_u and |v| <= half_v)
    descent  the largest drop of the TCP in one control step on the way into the stretch (m)

beside the events the episode registered, so that a press the keyboard did not count can be told
from one that was never made, or made beside the key. The keyboard's pose of each seed is the
evaluation's (``env.reset`` with the seed's reset key, ``tfdp_jax.eval.rollout.episode_keys``);
evaluations from demonstrations' scenes (``--demos``) are refused, their keys are not the seeds'.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from tfdp_jax.files import write_json

NEAR = 0.01


def press_attempts(tcp_path: np.ndarray, steps: int, centres: np.ndarray, half: np.ndarray,
                   yaw: float, key_top: float, near: float = NEAR) -> list[dict]:
    """The press attempts of one episode.

    Args:
      tcp_path: float[T, 3], the TCP observed at each control step.
      steps: the control steps the episode took (later entries are ignored).
      centres: float[K, 2], each key's centre in the table plane (world frame).
      half: float[K, 2], each key's half extents in the keyboard's frame.
      yaw: the keyboard's rotation about z (rad).
      key_top: the resting key tops' height (m).
      near: a stretch is where tcp z < key_top + near.

    Returns:
      One dict per stretch, in order: start, end (control steps, end exclusive), key (index),
      depth, offset (u, v), on_key, descent.
    """
    z = tcp_path[:steps, 2]
    low = z < key_top + near
    rotation = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])  # world -> keyboard
    attempts, t = [], 0
    while t < steps:
        if not low[t]:
            t += 1
            continue
        end = t
        while end < steps and low[end]:
            end += 1
        bottom = t + int(np.argmin(z[t:end]))
        xy = tcp_path[bottom, :2]
        key = int(np.argmin(np.linalg.norm(centres - xy, axis=1)))
        offset = rotation @ (xy - centres[key])
        drops = -np.diff(z[max(t - 5, 0):bottom + 1])
        attempts.append({
            "start": t, "end": end, "key": key, "depth": float(key_top - z[bottom]),
            "offset": [float(offset[0]), float(offset[1])],
            "on_key": bool(np.all(np.abs(offset) <= half[key])),
            "descent": float(drops.max()) if drops.size else 0.0,
        })
        t = end
    return attempts


def episode_presses(folder: str, near: float = NEAR) -> list[dict]:
    """Per episode of the evaluation in ``folder``: seed, success, steps, events, attempts."""
    import jax

    from tfdp_jax.eval.rollout import episode_keys
    from tfdp_jax.sim import make_env
    from tfdp_jax.sim.tasks.keyboard import KEY_REST_TOP

    with open(os.path.join(folder, "results.json")) as f:
        results = json.load(f)
    if results.get("task") != "keyboard":
        raise ValueError(f"{folder}/results.json: task {results.get('task')!r}; presses are the keyboard's")
    if results.get("demos"):
        raise ValueError(f"{folder}/results.json: evaluated from the scenes of {results['demos']}; "
                         "only evaluations on seeds can be read (their keyboards are the seeds')")
    paths = np.load(os.path.join(folder, "paths.npz"))
    env = make_env("keyboard", image_size=16)
    reset_keys, _ = episode_keys(jax.numpy.asarray(paths["seeds"]), 0)
    reset = jax.jit(env.reset)
    episodes = []
    for i, seed in enumerate(paths["seeds"].tolist()):
        info = reset(reset_keys[i]).info
        centres = np.asarray(env.key_centers(info))[:, :2]
        attempts = press_attempts(paths["tcp_path"][i], int(paths["steps"][i]), centres, env.key_half,
                                  float(info["keyboard_yaw"]), KEY_REST_TOP, near)
        for attempt in attempts:
            attempt["key"] = env.event_names[attempt["key"]]
        episode = results["episodes"][i]
        episodes.append({"seed": seed, "success": episode["success"], "steps": episode["steps"],
                         "events": episode["events"], "attempts": attempts})
    return episodes


def describe(episode: dict) -> str:
    """One line: 'seed 3 fail 180 steps, events space: t23-28 space 21 mm (+0, -0) on key, 17 mm/step; ...'."""
    parts = [f"t{a['start']}-{a['end']} {a['key']} {1000 * a['depth']:.0f} mm "
             f"({1000 * a['offset'][0]:+.0f}, {1000 * a['offset'][1]:+.0f}) "
             f"{'on key' if a['on_key'] else 'off key'}, {1000 * a['descent']:.0f} mm/step"
             for a in episode["attempts"]]
    outcome = "ok  " if episode["success"] else "fail"
    return (f"seed {episode['seed']:3d} {outcome} {episode['steps']:3d} steps, events "
            f"{'-'.join(map(str, episode['events'])) or 'none'}: {'; '.join(parts) or 'no press attempt'}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("folders", nargs="+", help="evaluation folders (results.json + paths.npz)")
    parser.add_argument("--near", type=float, default=NEAR,
                        help="a press attempt is where the TCP is below the key tops + this (m)")
    parser.add_argument("--json", default=None, help="also write every attempt here")
    args = parser.parse_args(argv)
    report = {}
    for folder in args.folders:
        try:
            episodes = episode_presses(folder, args.near)
        except (OSError, ValueError, KeyError) as error:
            print(f"error: {folder}: {error}", file=sys.stderr)
            return 2
        print(f"== {folder}: {sum(e['success'] for e in episodes)} / {len(episodes)} successes")
        for episode in episodes:
            print(describe(episode))
        report[folder] = episodes
    if args.json:
        write_json(args.json, report, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

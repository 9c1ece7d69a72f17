"""The nearest-training-window baseline of the open-loop diagnostic.

A window at current frame t (of its episode [s, e)) is described by its end-effector history,
cut exactly as the policy's observation window (``window_indices``), and optionally its time:

    f_t = (p_{o_1}, ..., p_{o_n})  ∈ R^{3 n}          (metres; o = the clipped observation frames)
    f_t = (p_{o_1}, ..., p_{o_n}, λ (t - s))            with ``time_weight`` λ (metres per control step)

and the baseline executes the executed slice a_{t*}, ..., a_{t* + n_action - 1} (clipped to t*'s
episode) of the training window t* = argmin_t' |f_t - f_t'| (Euclidean; ties to the lowest index).
With λ = 0 it cannot tell the two hovers over the space bar apart (the MA² ambiguity); with λ > 0
frames Δ steps apart in their episodes are λ Δ further apart (λ = 0.01: 10 steps weigh like
10 cm of ee_pos). Evaluated on the training data itself, a window's own
episode is excluded (leave one episode out), else every window would find itself.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tfdp_jax.data import read_episode, window_indices
from tfdp_jax.data.episode import episode_paths
from tfdp_jax.eval.open_loop import executed_frames


@struct.dataclass
class Trajectories:
    """The ee_pos and actions of E episodes, flat per frame like a Dataset's (no images).

    Attributes:
      ee_pos: float32[N, 3]; action: float32[N, A];
      episode_start, episode_end: int32[N] the bounds of each frame's episode.
    """

    ee_pos: jax.Array
    action: jax.Array
    episode_start: jax.Array
    episode_end: jax.Array


def trajectories_of(ee_pos: list[np.ndarray], action: list[np.ndarray]) -> Trajectories:
    """Trajectories of per-episode arrays (float[T_e, 3], float[T_e, A])."""
    lengths = np.array([len(p) for p in ee_pos])
    ends = np.cumsum(lengths)
    return jax.device_put(Trajectories(
        ee_pos=np.concatenate(ee_pos).astype(np.float32),
        action=np.concatenate(action).astype(np.float32),
        episode_start=np.repeat(ends - lengths, lengths).astype(np.int32),
        episode_end=np.repeat(ends, lengths).astype(np.int32)))


def read_trajectories(directory: str) -> Trajectories:
    """The Trajectories of a dataset folder (validated by ``read_episode``)."""
    episodes = [read_episode(path) for path in episode_paths(directory)]
    return trajectories_of([e["ee_pos"] for e in episodes], [e["action"] for e in episodes])


def window_features(data, frames: np.ndarray, obs_steps: int, time_weight: float = 0.0) -> np.ndarray:
    """float64[N, 3 obs_steps (+ 1 if time_weight)]: f_t of each frame (see the module docstring)."""
    obs = jax.vmap(lambda t: window_indices(data, t, obs_steps, obs_steps)[0])(jnp.asarray(frames))
    features = np.asarray(data.ee_pos, np.float64)[np.asarray(obs)].reshape(len(frames), -1)
    if time_weight:
        time = np.asarray(frames) - np.asarray(data.episode_start)[np.asarray(frames)]
        features = np.concatenate([features, time_weight * time[:, None]], axis=1)
    return features


def nearest_frames(query: np.ndarray, train: np.ndarray, query_groups: np.ndarray | None = None,
                   train_groups: np.ndarray | None = None, chunk: int = 1024) -> np.ndarray:
    """int64[Nq]: argmin_j |query_i - train_j| for each query row (ties to the lowest j).

    Args:
      query: float[Nq, D]; train: float[Nt, D].
      query_groups, train_groups: int[Nq], int[Nt] group ids (episodes); a pair with equal ids is
        never chosen. None: no exclusion.
    """
    best = np.empty(len(query), np.int64)
    train_sq = (train ** 2).sum(1)
    for start in range(0, len(query), chunk):
        q = query[start:start + chunk]
        distance = (q ** 2).sum(1)[:, None] + train_sq[None] - 2.0 * q @ train.T
        if query_groups is not None:
            distance[query_groups[start:start + chunk, None] == train_groups[None]] = np.inf
        best[start:start + chunk] = np.argmin(distance, axis=1)
    return best


def nearest_window_actions(train: Trajectories, data, frames: np.ndarray, obs_steps: int,
                           horizon: int, n_action_steps: int, time_weight: float = 0.0,
                           leave_episode_out: bool = False) -> np.ndarray | None:
    """float32[N, n_action_steps, A]: the executed slice of each frame's nearest training window.

    Args:
      train: the training demonstrations.
      data: the evaluated demonstrations (a Dataset or Trajectories) and ``frames`` int[N] in it.
      obs_steps, horizon, n_action_steps: the policy's window (``PolicyConfig``).
      time_weight: λ of the module docstring (0: ee_pos window only).
      leave_episode_out: ``data`` IS ``train`` (same folder): exclude each window's own episode.

    Returns:
      None when leaving the episode out leaves no training window (a single training episode).
    """
    frames = np.asarray(frames)
    train_frames = np.arange(len(train.ee_pos))
    groups = (None, None)
    if leave_episode_out:
        if len(np.unique(train.episode_start)) < 2:
            return None
        groups = (np.asarray(data.episode_start)[frames], np.asarray(train.episode_start))
    best = nearest_frames(window_features(data, frames, obs_steps, time_weight),
                          window_features(train, train_frames, obs_steps, time_weight), *groups)
    executed = executed_frames(train, best, obs_steps, horizon, n_action_steps)
    return np.asarray(train.action)[executed]

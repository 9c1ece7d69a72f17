"""Figures of an evaluation: TCP paths coloured by outcome (the paper's Fig. 4) and a video of one
rollout with its trace views (the paper's Fig. 5: global view, trace image, trace-focused view).

matplotlib and imageio (the ``viz`` extra) are imported only when a figure is written.
"""

from __future__ import annotations

import jax
import numpy as np

from tfdp_jax.eval.rollout import Rollouts
from tfdp_jax.files import atomic_path, save_figure

SUCCESS_COLOR, FAILURE_COLOR = "#2a9d3f", "#d1342c"


def plot_trajectories(rollouts: Rollouts, path: str, *, title: str | None = None) -> str:
    """Writes the seeds' TCP paths to ``path`` (PNG/PDF/SVG by its extension); returns ``path``.

    Left: the table plane (x forward from the robot base, y to its left), as seen from above.
    Right: the TCP height z over the control steps (key presses and grasps show as dips).
    Green: success; red: failure. Each path ends where its episode ended.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tcp = np.asarray(rollouts.tcp_path)
    steps = np.asarray(rollouts.steps)
    success = np.asarray(rollouts.success)
    figure, (plane, height) = plt.subplots(1, 2, figsize=(10, 4.2))
    for i in range(tcp.shape[0]):
        end = max(int(steps[i]), 1)
        color = SUCCESS_COLOR if success[i] else FAILURE_COLOR
        plane.plot(tcp[i, :end, 1], tcp[i, :end, 0], color=color, alpha=0.7, linewidth=1.2)
        plane.plot(tcp[i, end - 1, 1], tcp[i, end - 1, 0], "o", color=color, markersize=3)
        height.plot(np.arange(end), tcp[i, :end, 2], color=color, alpha=0.7, linewidth=1.2)
    plane.plot(tcp[:, 0, 1], tcp[:, 0, 0], "k^", markersize=6, label="start")
    plane.set(xlabel="y (m)", ylabel="x (m)", title="TCP in the table plane", aspect="equal")
    plane.invert_xaxis()  # y grows to the robot's left: seen from above, facing +x
    height.set(xlabel="control step", ylabel="z (m)", title="TCP height")
    handles = [plt.Line2D([], [], color=SUCCESS_COLOR, label=f"success ({int(success.sum())})"),
               plt.Line2D([], [], color=FAILURE_COLOR, label=f"failure ({int((~success).sum())})")]
    height.legend(handles=handles, loc="best")
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    save_figure(figure, path, dpi=120)
    plt.close(figure)
    return path


def trace_view_frames(rollouts: Rollouts, rendering, *, scale: int = 1) -> np.ndarray:
    """uint8[T', h, 3 w, 3]: per step of the first seed, [global + trace | trace | focused global].

    The trace image and the trace-focused view are rendered from the executed TCP path with
    ``tfdp_jax.data.render_episode_views`` (the runner renders the same views online, step by step).
    ``T'`` is the episode's length; ``scale`` enlarges pixels (nearest neighbour).
    """
    from tfdp_jax.data import render_episode_views

    if rollouts.frames is None:
        raise ValueError("rollouts.frames is None: evaluate with record_frames=True for a video")
    end = max(int(rollouts.steps[0]), 1)
    camera = jax.tree.map(lambda x: x[0], rollouts.camera)
    frames = np.asarray(rollouts.frames[:end])
    trace, focused = render_episode_views(camera, rollouts.tcp_path[0, :end], frames, rendering)
    trace, focused = np.asarray(trace), np.asarray(focused)
    painted = trace.max(axis=-1, keepdims=True) > 0
    overlay = np.where(painted, trace, frames)
    panels = np.concatenate([overlay, trace, focused], axis=2)
    return panels.repeat(scale, axis=1).repeat(scale, axis=2)


def write_video(rollouts: Rollouts, path: str, rendering, *, fps: float = 10.0,
                min_height: int = 256) -> str:
    """Writes the first seed's rollout with its trace views to ``path`` (.gif, or .mp4 if imageio's
    ffmpeg plugin is installed); returns ``path``. Pixels are enlarged to at least ``min_height``."""
    import imageio.v2 as imageio

    height = rollouts.frames.shape[1]
    frames = trace_view_frames(rollouts, rendering, scale=max(1, -(-min_height // height)))
    with atomic_path(path) as tmp:
        if path.endswith(".gif"):
            imageio.mimsave(tmp, list(frames), duration=1000.0 / fps, loop=0)  # pillow's unit: ms
        else:
            imageio.mimsave(tmp, list(frames), fps=fps)
    return path

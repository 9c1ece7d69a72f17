"""A preview sheet of imported episodes: global frames with the end-effector trace projected by
the episode's own calibration, so that a wrong calibration (a flipped axis, millimetres for
metres, a mirrored camera) shows at a glance.

One row per episode, ``columns`` evenly spaced frames per row. On each frame: the whole episode's
projected trace (thin white), the trace up to that frame (red) and the current position (yellow).
Projection is ``tfdp_jax.trace.project``, the one training renders the trace with. Needs
matplotlib (the ``viz`` extra), imported here only.
"""

from __future__ import annotations

import numpy as np

from tfdp_jax.files import save_figure
from tfdp_jax.trace import Camera, project


def trace_preview(episodes: list[dict], path: str, columns: int = 5) -> str:
    """Writes the PNG sheet of ``episodes`` (arrays of the episode format) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(episodes), columns, figsize=(2.2 * columns, 2.3 * len(episodes)),
                             squeeze=False)
    for row, episode in enumerate(episodes):
        height, width = episode["global"].shape[1:3]
        camera = Camera(K=episode["camera_K"], T_cw=episode["camera_T_cw"], height=height, width=width)
        uv, _, valid = (np.asarray(a) for a in project(camera, episode["ee_pos"]))
        uv = np.where(valid[:, None], uv, np.nan)
        steps = np.linspace(0, len(uv) - 1, columns).round().astype(int)
        for col, t in enumerate(steps):
            ax = axes[row, col]
            ax.imshow(episode["global"][t])
            ax.plot(uv[:, 0], uv[:, 1], color="white", lw=0.6, alpha=0.7)
            ax.plot(uv[:t + 1, 0], uv[:t + 1, 1], color="red", lw=1.2)
            ax.plot(uv[t, 0], uv[t, 1], "o", color="yellow", ms=4)
            ax.set_xlim(-0.5, width - 0.5)
            ax.set_ylim(height - 0.5, -0.5)
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                ax.set_ylabel(f"episode {row}", fontsize=9)
            ax.set_title(f"t = {t}" + ("" if valid[t] else " (behind camera)"), fontsize=8)
    fig.suptitle("global camera, end-effector trace projected with the calibration", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path

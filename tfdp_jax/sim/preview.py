"""A contact sheet of one collected episode: the three cameras at a few steps and the TCP path.

Needs matplotlib (the ``viz`` extra), imported here only.
"""

import numpy as np

from tfdp_jax.files import save_figure


def preview_sheet(episode: dict, path: str, columns: int = 5, camera_names=("global", "side", "wrist")) -> None:
    """Writes a PNG: one row per camera at ``columns`` evenly spaced steps, then the TCP path.

    Args:
      episode: arrays of the episode format (``global``, ``side``, ``wrist``, ``ee_pos``).
      path: the PNG file to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    length = episode["ee_pos"].shape[0]
    steps = np.linspace(0, length - 1, columns).round().astype(int)
    rows = len(camera_names) + 1
    fig = plt.figure(figsize=(2.2 * columns, 2.2 * rows))
    for r, name in enumerate(camera_names):
        for c, t in enumerate(steps):
            ax = fig.add_subplot(rows, columns, r * columns + c + 1)
            ax.imshow(episode[name][t])
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"t = {t}", fontsize=9)
            if c == 0:
                ax.set_ylabel(name, fontsize=9)
    ee = episode["ee_pos"]
    top = fig.add_subplot(rows, 2, 2 * rows - 1)
    sc = top.scatter(ee[:, 1], ee[:, 0], c=np.arange(length), s=6, cmap="viridis")
    top.plot(ee[:, 1], ee[:, 0], lw=0.5, color="grey")
    top.set_xlabel("y (m)")
    top.set_ylabel("x (m)")
    top.invert_xaxis()
    top.set_title("TCP path seen from above", fontsize=9)
    top.set_aspect("equal", adjustable="datalim")
    side = fig.add_subplot(rows, 2, 2 * rows)
    for k, label in enumerate("xyz"):
        side.plot(np.arange(length), ee[:, k], label=label)
    side.set_xlabel("control step")
    side.set_ylabel("TCP (m)")
    side.legend(fontsize=8)
    fig.colorbar(sc, ax=top, label="step")
    save_figure(fig, path, dpi=100)
    plt.close(fig)

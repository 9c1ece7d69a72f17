"""The replicate's trajectory figure per task, like the paper's Fig. 4: the TCP paths in the table
plane seen from above, DP beside TF-DP, each path coloured by its episode's outcome (green
success, red failure). It draws each cell's ``paths.npz`` (``experiments.evaluate.write_paths``:
seeds int32[N], success bool[N], steps int32[N], tcp_path float32[N, T, 3]); matplotlib (the
``viz`` extra) is imported only here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tfdp_jax.eval.plots import FAILURE_COLOR, SUCCESS_COLOR
from tfdp_jax.files import save_figure


def read_paths(path: str) -> dict[str, np.ndarray]:
    """The arrays of a ``paths.npz``."""
    with np.load(path) as paths:
        return {name: paths[name] for name in ("seeds", "success", "steps", "tcp_path")}


def plot_outcome_paths(panels: Sequence[tuple[str, dict | None]], path: str, title: str) -> str:
    """Writes one panel per (label, ``read_paths`` dict or None: 'not run') side by side to
    ``path``; returns ``path``. Raises ModuleNotFoundError without matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 4.5), squeeze=False)
    for axis, (label, paths) in zip(axes[0], panels):
        axis.set(xlabel="y (m)", ylabel="x (m)", aspect="equal")
        if paths is None:
            axis.set_title(f"{label}: not run")
            continue
        tcp, steps, success = paths["tcp_path"], paths["steps"], paths["success"].astype(bool)
        for i in range(tcp.shape[0]):
            end = max(int(steps[i]), 1)
            axis.plot(tcp[i, :end, 1], tcp[i, :end, 0], alpha=0.7, linewidth=1.2,
                      color=SUCCESS_COLOR if success[i] else FAILURE_COLOR)
        axis.plot(tcp[:, 0, 1], tcp[:, 0, 0], "k^", markersize=6)
        axis.invert_xaxis()  # y grows to the robot's left: seen from above, facing +x
        axis.set_title(f"{label}: {int(success.sum())} / {len(success)} successes")
    figure.suptitle(title)
    figure.tight_layout()
    save_figure(figure, path, dpi=120)
    plt.close(figure)
    return path

"""A text progress bar with rate and ETA for the long phases: collection, training, evaluation."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """``[#####.....] done/total  rate /s  detail  ETA h:mm:ss`` redrawn in place on a stream."""

    def __init__(self, total: int, stream=sys.stderr, width: int = 30):
        self.total, self.stream, self.width = total, stream, width

    def update(self, step: int, steps_per_s: float, detail: str = "") -> None:
        filled = int(self.width * step / self.total)
        eta = (self.total - step) / steps_per_s if steps_per_s > 0 else float("inf")
        eta_text = time.strftime("%H:%M:%S", time.gmtime(eta)) if eta < 360_000 else "--:--:--"
        self.stream.write(f"\r[{'#' * filled}{'.' * (self.width - filled)}] {step}/{self.total} "
                          f"{steps_per_s:.2f}/s  {detail}  ETA {eta_text}")
        self.stream.flush()

    def close(self) -> None:
        self.stream.write("\n")
        self.stream.flush()

"""A text progress bar with rate and ETA for the long phases: collection, training, evaluation."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """``[#####.....] done/total  rate /s  detail  ETA h:mm:ss`` redrawn in place on a stream;
    with a ``unit``, ``close`` leaves one line ``done/total <unit> in <seconds> s`` (the time since
    the bar was made; none if it was never updated), which stays in a log that drops the redrawn
    lines."""

    def __init__(self, total: int, unit: str = "", stream=sys.stderr, width: int = 30):
        self.total, self.unit, self.stream, self.width = total, unit, stream, width
        self.done, self.started = None, time.perf_counter()

    def update(self, step: int, steps_per_s: float, detail: str = "") -> None:
        self.done = step
        filled = int(self.width * step / self.total)
        eta = (self.total - step) / steps_per_s if steps_per_s > 0 else float("inf")
        eta_text = time.strftime("%H:%M:%S", time.gmtime(eta)) if eta < 360_000 else "--:--:--"
        self.stream.write(f"\r[{'#' * filled}{'.' * (self.width - filled)}] {step}/{self.total} "
                          f"{steps_per_s:.2f}/s  {detail}  ETA {eta_text}")
        self.stream.flush()

    def close(self) -> None:
        self.stream.write("\n")
        if self.unit and self.done is not None:
            seconds = time.perf_counter() - self.started
            self.stream.write(f"{self.done}/{self.total} {self.unit} in {seconds:.1f} s\n")
        self.stream.flush()

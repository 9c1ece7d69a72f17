"""The optimisation's configuration: the paper's AdamW, Diffusion Policy's warm-up and EMA."""

from __future__ import annotations

import dataclasses
import json
import math


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Defaults are the paper's (optimiser, batch) and Diffusion Policy's (schedule, EMA).

    Attributes:
      learning_rate, adam_b1, adam_b2, adam_eps, weight_decay: AdamW (1e-4, 0.95, 0.999, 1e-8, 1e-6).
      warmup_steps: linear warm-up from 0, then cosine decay to 0 at ``num_steps`` (500).
      batch_size: the GLOBAL batch, split evenly over the devices (32).
      num_steps: optimiser steps of the whole run (when ``epochs`` is None).
      epochs: if set, the run's length in passes over the training frames instead:
        ``num_steps = ceil(epochs · frames / batch_size)``, resolved by ``for_frames`` when the
        dataset is known (the paper reports its budget as 150 epochs).
      ema_power, ema_max_decay, ema_inv_gamma, ema_min_decay, ema_update_after_step: the EMA's
        warm-up (``ema.py``).
      checkpoint_every: steps between checkpoints (and one at the end).
      keep_checkpoints: how many of the latest checkpoints to keep.
      log_every: steps between metric reports (the only host synchronisation of the loop).
      seed: the run's seed; every batch, crop and noise draw derives from it.
    """

    learning_rate: float = 1e-4
    adam_b1: float = 0.95
    adam_b2: float = 0.999
    adam_eps: float = 1e-8
    weight_decay: float = 1e-6
    warmup_steps: int = 500
    batch_size: int = 32
    num_steps: int = 40_000
    epochs: float | None = None
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    ema_inv_gamma: float = 1.0
    ema_min_decay: float = 0.0
    ema_update_after_step: int = 0
    checkpoint_every: int = 1000
    keep_checkpoints: int = 3
    log_every: int = 100
    seed: int = 0

    def __post_init__(self):
        for name in ("batch_size", "num_steps", "checkpoint_every", "keep_checkpoints", "log_every"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive int, got {getattr(self, name)!r}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.epochs is not None and not self.epochs > 0:
            raise ValueError(f"epochs must be > 0 (or None), got {self.epochs!r}")

    def steps_per_epoch(self, num_frames: int) -> float:
        """Optimiser steps of one pass over ``num_frames`` windows: frames / batch."""
        return num_frames / self.batch_size

    def for_frames(self, num_frames: int) -> "TrainConfig":
        """This config with ``num_steps`` set from ``epochs`` for a dataset of ``num_frames``
        (unchanged when ``epochs`` is None)."""
        if self.epochs is None:
            return self
        steps = max(1, math.ceil(self.epochs * self.steps_per_epoch(num_frames)))
        return dataclasses.replace(self, num_steps=steps)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2)

    @classmethod
    def from_json(cls, text: str) -> "TrainConfig":
        return cls(**json.loads(text))


PAPER_NETWORKS_KEPT = 1
"""Checkpoints kept by the presets of the paper's networks: their state (params, EMA, AdamW's two
moments) is 7.6 GB for tfdp, so the default three would take 23 GB a run, and four runs side by
side (``experiments/replicate_gpu.sh``) would fill a 64 GB disk. One is enough to resume: orbax
deletes the older step only once the newer one is complete."""

PAPER = TrainConfig(epochs=150.0, keep_checkpoints=PAPER_NETWORKS_KEPT)
"""The paper's optimisation: AdamW 1e-4 at batch 32 for 150 epochs of its demonstrations (the
paper's checkpoint; about 17,900 steps for 30 keyboard demonstrations)."""

SMOKE = TrainConfig(batch_size=8, num_steps=50, warmup_steps=10, checkpoint_every=50, log_every=10)
"""A pipeline check of a few dozen steps."""

QUICK = TrainConfig(batch_size=8, num_steps=3000, warmup_steps=100, learning_rate=1e-3,
                    checkpoint_every=500, log_every=20)
"""A CPU run with the quick policy preset, sized to train in tens of minutes there (its step times
are in ``benchmarks/RESULTS.md``, how its length and learning rate were chosen in
``experiments/RESULTS.md``)."""

GPU = TrainConfig(batch_size=256, learning_rate=3e-4, epochs=200.0, log_every=50,
                  keep_checkpoints=PAPER_NETWORKS_KEPT)
"""200 epochs at batch 256 and 3e-4 (the paper's 500 warm-up steps, cosine decay; the paper trains
150 epochs) for the paper's networks on one GPU: with the 'gpu' policy preset, the recipe measured
to solve the keyboard task (success and training time: ``experiments/RESULTS.md``)."""

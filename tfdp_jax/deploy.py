"""A trained run in a robot's control loop: the cameras' frames at their own resolution and the
end-effector position in, the next action out.

    policy = RobotPolicy.load("runs/my_arm", "camera.json", grip_range=(-1.0, 1.0))
    policy.reset()                                  # at the start of every episode
    while not done:
        action = policy.act({"global": g, "side": s, "wrist": w}, ee_pos)
        # float32[4]: x, y, z (the target in the base frame, metres), grip (the source's units)

``act`` does online what ``experiments.import_data`` did to the training data: every frame
(uint8[h, w, 3], RGB) is area-resampled to the policy's image size (``resize_image_jax``, the
importer's ``resize_image`` inside the compiled step, to one level), the global camera is the
calibration's with K rescaled to that size (``rescale_intrinsics``), and the grip maps back from
the policy's [0, 1] to the source's (open, closed) values, g = open + a (closed - open). The rest
is ``policy.Runner.step``: the new position joins the trace and the field, the observation window
slides, and every ``n_action_steps`` calls the policy samples the next chunk (the one slow call;
the others read the chunk's queue). One program does it all for frames of fixed sizes, compiled
by ``load`` so that the first control step does not wait for XLA. Call ``act`` at the training
data's control rate (its ``meta.json``, ``control_hz``). Step t of episode e samples with
``fold_in(fold_in(PRNGKey(seed), e), t)``.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from tfdp_jax.data.episode import IMAGE_FIELDS
from tfdp_jax.data.importers import Calibration, read_calibration, rescale_intrinsics, resize_image_jax
from tfdp_jax.policy import Runner, RunnerState
from tfdp_jax.trace import Camera
from tfdp_jax.training import load_trained_policy

CAMERAS = IMAGE_FIELDS
"""The frames ``act`` takes, the episode format's cameras: the global camera (the calibrated
one), the side and the wrist camera."""


def control_step(runner: Runner, state: RunnerState, frames: dict[str, jax.Array], ee_pos: jax.Array,
                 root_key: jax.Array, episode: jax.Array, t: jax.Array) -> tuple[jax.Array, RunnerState]:
    """``Runner.step`` on the robot's frames (uint8[h, w, 3] each, any sizes) resized to the
    policy's image size, sampling with ``fold_in(fold_in(root_key, episode), t)``."""
    size = runner.policy.config.image_size
    obs = {name: resize_image_jax(frames[name], size, size) for name in CAMERAS}
    obs["ee_pos"] = ee_pos
    return runner.step(state, obs, jax.random.fold_in(jax.random.fold_in(root_key, episode), t))


@dataclasses.dataclass
class RobotPolicy:
    """A trained policy with its online state (module docstring); build it with ``load``.

    Attributes:
      runner: the Runner (policy and EMA parameters).
      camera: the global camera at the policy's image size.
      frame_sizes: (width, height) of each camera's frames; the global camera's is the
        calibration's image size.
      grip_range: the grip values (open, closed) the policy's [0, 1] maps onto.
      max_steps: the trace buffer's length: an episode's positions after the first ``max_steps``
        no longer enter the trace and the field.
      root_key: the sampler's root key, ``PRNGKey(seed)``.
      checkpoint_step: the training step of the loaded parameters.
      compile_seconds: the time ``load`` spent compiling the control step.
    """

    runner: Runner
    camera: Camera
    frame_sizes: dict[str, tuple[int, int]]
    grip_range: tuple[float, float]
    max_steps: int
    root_key: jax.Array
    checkpoint_step: int
    compile_seconds: float
    _step: Any = dataclasses.field(repr=False)
    _state: RunnerState | None = dataclasses.field(default=None, repr=False)
    _episode: int = -1
    _t: int = 0

    @classmethod
    def load(cls, run_dir: str, calibration: str | Calibration, *, step: int | None = None,
             frame_sizes: dict[str, tuple[int, int]] | None = None,
             grip_range: tuple[float, float] = (0.0, 1.0), max_steps: int = 1000,
             seed: int = 0) -> "RobotPolicy":
        """The EMA policy of a run folder's checkpoint, its control step compiled.

        Args:
          run_dir: an ``experiments.train`` run folder.
          calibration: the global camera's ``CAMERA.json`` (``data.importers.calibration``; the
            file the training data was imported with) or a ``Calibration``.
          step: the checkpoint's step (default: the latest complete one).
          frame_sizes: (width, height) of the 'side' and 'wrist' cameras' frames (default: the
            calibration's image size, as for 'global').
          grip_range: the source's grip values (fully open, fully closed), as given to
            ``experiments.import_data`` (``--grip-open``, ``--grip-closed``).
          max_steps: the trace buffer's length (the longest episode, in control steps).
          seed: the sampler's root key.

        Raises:
          RunFolderError, or EpisodeFormatError naming the calibration file and field; ValueError
          for a bad frame size, grip range or ``max_steps``.
        """
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if grip_range[0] == grip_range[1]:
            raise ValueError(f"the grip range's open and closed values must differ, got {grip_range}")
        if not isinstance(calibration, Calibration):
            calibration = read_calibration(calibration)
        sizes = {name: tuple(calibration.image_size) for name in CAMERAS}
        for name, size in (frame_sizes or {}).items():
            if name not in CAMERAS[1:]:
                raise ValueError(f"frame_sizes: {name!r} is not one of 'side', 'wrist' (the global "
                                 "camera's size is the calibration's image_size)")
            if len(size) != 2 or not all(isinstance(n, int) and n > 0 for n in size):
                raise ValueError(f"frame_sizes[{name!r}] must be (width, height) in pixels, got {size!r}")
            sizes[name] = tuple(size)
        policy, params, checkpoint_step = load_trained_policy(run_dir, step)
        size = policy.config.image_size
        camera = Camera(K=jnp.asarray(rescale_intrinsics(calibration.K, calibration.image_size, (size, size)),
                                      jnp.float32),
                        T_cw=jnp.asarray(calibration.T_cw, jnp.float32), height=size, width=size)
        runner = Runner(policy, params)
        frames = {name: jax.ShapeDtypeStruct((h, w, 3), jnp.uint8) for name, (w, h) in sizes.items()}
        start = time.perf_counter()
        root_key, counter = jax.random.PRNGKey(seed), jax.ShapeDtypeStruct((), jnp.int32)
        compiled = jax.jit(control_step).lower(runner, runner.init(camera, max_steps), frames,
                                               jax.ShapeDtypeStruct((3,), jnp.float32),
                                               root_key, counter, counter).compile()
        return cls(runner=runner, camera=camera, frame_sizes=sizes,
                   grip_range=(float(grip_range[0]), float(grip_range[1])), max_steps=max_steps,
                   root_key=root_key, checkpoint_step=checkpoint_step,
                   compile_seconds=time.perf_counter() - start, _step=compiled)

    def reset(self) -> None:
        """Starts an episode: an empty trace and field, a fresh observation window."""
        self._state = self.runner.init(self.camera, self.max_steps)
        self._episode += 1
        self._t = 0

    def act(self, frames: dict[str, np.ndarray], ee_pos) -> np.ndarray:
        """The action of this control step.

        Args:
          frames: 'global', 'side' and 'wrist', uint8[height, width, 3] (RGB, as in the training
            data) at their ``frame_sizes``.
          ee_pos: the end-effector position (3,) in the base frame, metres.

        Returns:
          float32[4]: the target position (x, y, z) in the base frame and the grip command in the
          ``grip_range``'s units.

        Raises:
          ValueError naming the frame or ``ee_pos`` and what was expected; RuntimeError before
          ``reset``.
        """
        if self._state is None:
            raise RuntimeError("call reset() before the first act() of an episode")
        for name in CAMERAS:
            self._check_frame(frames, name)
        ee_pos = np.asarray(ee_pos, np.float32)
        if ee_pos.shape != (3,) or not np.all(np.isfinite(ee_pos)):
            raise ValueError(f"ee_pos must be 3 finite numbers (x, y, z in metres), got {ee_pos!r}")
        if self._t == self.max_steps:
            warnings.warn(f"step {self._t} of the episode: the trace holds max_steps = {self.max_steps} "
                          "positions, later ones do not enter it (load with a larger max_steps)")
        action, self._state = self._step(self.runner, self._state, {name: frames[name] for name in CAMERAS},
                                         ee_pos, self.root_key, np.int32(self._episode), np.int32(self._t))
        self._t += 1
        action = np.array(action, np.float32)
        open_value, closed_value = self.grip_range
        action[3] = open_value + action[3] * (closed_value - open_value)
        return action

    def _check_frame(self, frames: dict[str, np.ndarray], name: str) -> None:
        if name not in frames:
            raise ValueError(f"frames must hold {', '.join(repr(c) for c in CAMERAS)}; "
                             f"{name!r} is missing (got {sorted(frames)})")
        frame = frames[name]
        width, height = self.frame_sizes[name]
        if getattr(frame, "dtype", None) != np.uint8 or np.shape(frame) != (height, width, 3):
            where = " (the calibration's image_size)" if name == "global" else ""
            raise ValueError(f"frame {name!r} must be uint8[{height}, {width}, 3] (RGB, {width} x "
                             f"{height} pixels{where}), got {getattr(frame, 'dtype', type(frame).__name__)}"
                             f"{list(np.shape(frame))}")

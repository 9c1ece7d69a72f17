"""Evaluation: the closed-loop rollout vmapped over seeds, its summary and figures; the open-loop
error on demonstration windows (``open_loop``, ``nearest``) per task stage (``stages``), and the
network's one-step denoising error per diffusion step (``denoising``)."""

from tfdp_jax.eval.denoising import denoising_errors
from tfdp_jax.eval.nearest import Trajectories, nearest_window_actions, read_trajectories
from tfdp_jax.eval.open_loop import executed_frames, grip_error, position_error, predict_windows, summarize
from tfdp_jax.eval.plots import plot_trajectories, trace_view_frames, write_video
from tfdp_jax.eval.rollout import (RESET_STREAM, CompiledEvaluation, Rollouts, compile_evaluation,
                                   episode_keys, make_rollout)
from tfdp_jax.eval.stages import KEYBOARD_STAGES, SEGMENTATIONS, StageError, keyboard_stages
from tfdp_jax.eval.summary import device_description, event_names, failure_of, summary

__all__ = [
    "CompiledEvaluation", "KEYBOARD_STAGES", "RESET_STREAM", "Rollouts", "SEGMENTATIONS",
    "StageError", "Trajectories", "compile_evaluation", "denoising_errors", "device_description", "episode_keys",
    "event_names", "executed_frames", "failure_of", "grip_error", "keyboard_stages", "make_rollout",
    "nearest_window_actions", "plot_trajectories", "position_error", "predict_windows",
    "read_trajectories", "summarize", "summary", "trace_view_frames", "write_video",
]

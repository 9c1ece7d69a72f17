"""Closed-loop evaluation: the vmapped rollout over seeds, its summary, and its figures."""

from tfdp_jax.eval.plots import plot_trajectories, trace_view_frames, write_video
from tfdp_jax.eval.rollout import (RESET_STREAM, CompiledEvaluation, Rollouts, compile_evaluation,
                                   episode_keys, evaluate, make_rollout)
from tfdp_jax.eval.summary import event_names, failure_of, summary

__all__ = [
    "CompiledEvaluation", "RESET_STREAM", "Rollouts", "compile_evaluation", "episode_keys",
    "evaluate", "event_names", "failure_of", "make_rollout", "plot_trajectories", "summary",
    "trace_view_frames", "write_video",
]

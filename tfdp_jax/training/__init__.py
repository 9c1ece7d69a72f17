"""TrainState, the pmapped train step, orbax checkpoints and the training loop."""

from tfdp_jax.training.checkpoint import (RunFolderError, checkpoint_manager, load_trained_policy,
                                          read_run_files, record_training_data, recorded_scene,
                                          recorded_task,
                                          recorded_training_data, refuse_existing_run, restore_latest,
                                          restore_state,
                                          run_lock, save_state, write_run_files)
from tfdp_jax.training.config import TrainConfig
from tfdp_jax.training.ema import ema_decay, ema_update
from tfdp_jax.training.loop import CheckpointWriteError, NonFiniteLossError, train
from tfdp_jax.training.state import (Hyperparameters, TrainState, create_train_state,
                                     learning_rate_schedule, make_optimizer)
from tfdp_jax.training.step import example_keys, make_train_step, replicate

__all__ = [
    "CheckpointWriteError", "Hyperparameters", "NonFiniteLossError", "RunFolderError", "TrainConfig",
    "TrainState", "checkpoint_manager", "create_train_state", "ema_decay", "ema_update", "example_keys",
    "learning_rate_schedule", "load_trained_policy", "make_optimizer", "make_train_step",
    "read_run_files", "record_training_data", "recorded_scene", "recorded_task",
    "recorded_training_data", "refuse_existing_run", "replicate", "restore_latest", "restore_state",
    "run_lock", "save_state", "train", "write_run_files",
]

"""A run folder: orbax checkpoints of the TrainState, with the policy's JSON beside them.

    out_dir/
      policy_config.json   PolicyConfig (variant, networks, sampler, rendering, image size)
      normalizer.json      the ranges fitted on the training data
      train_config.json    TrainConfig
      training_data.json   {"data": the absolute path of the dataset folder it trained on}
                           (written by ``experiments.train``; read by ``experiments.open_loop``)
      checkpoints/<step>/  the TrainState at that step (orbax; written atomically: a temporary
                           folder renamed when complete), the latest ``keep_checkpoints`` kept
"""

from __future__ import annotations

import json
import os

import jax
import orbax.checkpoint as ocp

from tfdp_jax.policy import Normalizer, Policy, PolicyConfig
from tfdp_jax.training.config import TrainConfig
from tfdp_jax.training.state import TrainState, create_train_state

POLICY_CONFIG, NORMALIZER, TRAIN_CONFIG, TRAINING_DATA, CHECKPOINTS = (
    "policy_config.json", "normalizer.json", "train_config.json", "training_data.json", "checkpoints")


def write_run_files(out_dir: str, policy: Policy, config: TrainConfig) -> None:
    """Writes the three JSON files of a run folder."""
    os.makedirs(out_dir, exist_ok=True)
    for name, text in ((POLICY_CONFIG, policy.config.to_json()),
                       (NORMALIZER, policy.normalizer.to_json()), (TRAIN_CONFIG, config.to_json())):
        with open(os.path.join(out_dir, name), "w") as f:
            f.write(text + "\n")


def read_run_files(out_dir: str) -> tuple[Policy, TrainConfig]:
    """The Policy and TrainConfig of a run folder."""
    def read(name):
        with open(os.path.join(out_dir, name)) as f:
            return f.read()
    normalizer = Normalizer.from_json(read(NORMALIZER))
    policy = Policy(normalizer=normalizer, config=PolicyConfig.from_json(read(POLICY_CONFIG)),
                    action_dim=int(normalizer.action_low.shape[0]))
    return policy, TrainConfig.from_json(read(TRAIN_CONFIG))


def record_training_data(out_dir: str, data_dir: str) -> None:
    """Writes ``training_data.json``: where the run's demonstrations are (an absolute path)."""
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, TRAINING_DATA), "w") as f:
        json.dump({"data": os.path.abspath(data_dir)}, f, indent=2)
        f.write("\n")


def recorded_training_data(out_dir: str) -> str | None:
    """The dataset folder ``training_data.json`` names, or None if the run did not record one."""
    path = os.path.join(out_dir, TRAINING_DATA)
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)["data"]


def checkpoint_manager(out_dir: str, config: TrainConfig) -> ocp.CheckpointManager:
    """Saves on request (the loop decides when), keeps the latest ``keep_checkpoints``."""
    options = ocp.CheckpointManagerOptions(max_to_keep=config.keep_checkpoints,
                                           enable_async_checkpointing=False)
    return ocp.CheckpointManager(os.path.abspath(os.path.join(out_dir, CHECKPOINTS)),
                                 options=options)


def save_state(manager: ocp.CheckpointManager, state: TrainState) -> None:
    """Saves an (unreplicated) TrainState under its step."""
    manager.save(int(state.step), args=ocp.args.StandardSave(state), force=True)
    manager.wait_until_finished()


def restore_state(manager: ocp.CheckpointManager, like: TrainState, step: int | None = None) -> TrainState:
    """The TrainState at ``step`` (default the latest), with the structure of ``like``."""
    step = manager.latest_step() if step is None else step
    if step is None:
        raise FileNotFoundError(f"{manager.directory}: no checkpoint to restore")
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
    return manager.restore(step, args=ocp.args.StandardRestore(abstract))


def load_trained_policy(out_dir: str, step: int | None = None):
    """(policy, EMA parameters, step) of a run folder's checkpoint (default: the latest)."""
    policy, config = read_run_files(out_dir)
    like = jax.eval_shape(lambda: create_train_state(policy, config))
    manager = checkpoint_manager(out_dir, config)
    state = restore_state(manager, like, step)
    return policy, state.ema_params, int(state.step)

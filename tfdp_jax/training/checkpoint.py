"""A run folder: orbax checkpoints of the TrainState, with the policy's JSON beside them.

    out_dir/
      policy_config.json   PolicyConfig (variant, networks, sampler, rendering, image size)
      normalizer.json      the ranges fitted on the training data
      train_config.json    TrainConfig
      training_data.json   {"data": the absolute path of the dataset folder it trained on,
                            "task": the sim task of its meta.json, or null,
                            "scene": the scene options its demonstrations were collected with}
                           (written by ``experiments.train``; read by ``experiments.open_loop``,
                           ``experiments.evaluate`` and the learning curve's evaluations)
      checkpoints/<step>/  the TrainState at that step (orbax, its leaves packed into one array
                           per dtype: ``packing``, stored in chunks of ``CHUNK_BYTES``;
                           written atomically: a temporary folder
                           renamed when complete), the latest ``keep_checkpoints`` kept
      run.lock             held (``run_lock``) by the process writing into the folder
      incomplete_checkpoints/<step>/  step folders that could not be restored, moved aside by a
                           resumed run (``restore_latest``)
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import socket
import sys
from collections.abc import Callable, Mapping

import jax
import numpy as np
import orbax.checkpoint as ocp

from tfdp_jax.files import write_json, write_text
from tfdp_jax.policy import Normalizer, Policy, PolicyConfig
from tfdp_jax.training.config import TrainConfig
from tfdp_jax.training.packing import LayoutError, pack, packed_shapes, unpack
from tfdp_jax.training.state import TrainState, create_train_state

POLICY_CONFIG, NORMALIZER, TRAIN_CONFIG, TRAINING_DATA, CHECKPOINTS, LOCK, INCOMPLETE = (
    "policy_config.json", "normalizer.json", "train_config.json", "training_data.json", "checkpoints",
    "run.lock", "incomplete_checkpoints")


class RunFolderError(ValueError):
    """A run folder is not one, is another run's, is busy, or cannot be written."""


_held_locks: dict[str, int] = {}


@contextlib.contextmanager
def run_lock(out_dir: str):
    """Holds ``out_dir/run.lock`` (an exclusive ``flock``, released when the process ends, however
    it ends) while a run writes into ``out_dir``; re-entrant within one process.

    Raises:
      RunFolderError: another process holds the lock, or ``out_dir`` cannot be written.
    """
    key = os.path.realpath(out_dir)
    if key in _held_locks:
        _held_locks[key] += 1
        try:
            yield
        finally:
            _held_locks[key] -= 1
        return
    try:
        os.makedirs(out_dir, exist_ok=True)
        handle = open(os.path.join(out_dir, LOCK), "a+")
    except OSError as error:
        raise RunFolderError(f"{out_dir}: cannot write into this folder ({error.strerror})") from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise RunFolderError(f"{out_dir}: another run ({holder}) is writing into this folder; "
                             "wait for it to end or choose another output folder") from None
    handle.truncate(0)
    handle.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
    handle.flush()
    _held_locks[key] = 1
    try:
        yield
    finally:
        del _held_locks[key]
        handle.truncate(0)
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()


def write_run_files(out_dir: str, policy: Policy, config: TrainConfig) -> None:
    """Writes the three JSON files of a run folder, each atomically."""
    os.makedirs(out_dir, exist_ok=True)
    for name, text in ((POLICY_CONFIG, policy.config.to_json()),
                       (NORMALIZER, policy.normalizer.to_json()), (TRAIN_CONFIG, config.to_json())):
        write_text(os.path.join(out_dir, name), text + "\n")


def read_run_files(out_dir: str) -> tuple[Policy, TrainConfig]:
    """The Policy and TrainConfig of a run folder.

    Raises:
      RunFolderError: a file of the run folder is missing.
    """
    def read(name):
        path = os.path.join(out_dir, name)
        if not os.path.isfile(path):
            raise RunFolderError(f"{out_dir}: not a training run folder ({name} is missing)")
        with open(path) as f:
            return f.read()
    config = PolicyConfig.from_json(read(POLICY_CONFIG))
    normalizer = Normalizer.from_json(read(NORMALIZER))
    policy = Policy(normalizer=normalizer, config=config, action_dim=int(normalizer.action_low.shape[0]))
    return policy, TrainConfig.from_json(read(TRAIN_CONFIG))


def record_training_data(out_dir: str, data_dir: str, task: str | None = None,
                         scene: dict | None = None) -> None:
    """Writes ``training_data.json``: where the run's demonstrations are (an absolute path), their
    sim task (None for data from elsewhere) and the scene options they were collected with
    (``tfdp_jax.sim.scene_options``), which the run's evaluations must use."""
    os.makedirs(out_dir, exist_ok=True)
    write_json(os.path.join(out_dir, TRAINING_DATA),
               {"data": os.path.abspath(data_dir), "task": task, "scene": dict(scene or {})})


def _training_record(out_dir: str) -> dict:
    path = os.path.join(out_dir, TRAINING_DATA)
    if not os.path.isfile(path):
        return {}
    with open(path) as f:
        return json.load(f)


def recorded_training_data(out_dir: str) -> str | None:
    """The dataset folder ``training_data.json`` names, or None if the run did not record one."""
    return _training_record(out_dir).get("data")


def recorded_task(out_dir: str) -> str | None:
    """The sim task ``training_data.json`` names, or None if the run did not record one."""
    return _training_record(out_dir).get("task")


def recorded_scene(out_dir: str) -> dict:
    """The scene options ``training_data.json`` records ({} if none: the task's defaults)."""
    return dict(_training_record(out_dir).get("scene") or {})


def _numpy_handler() -> ocp.type_handlers.NumpyHandler:
    """orbax's handler of host arrays without its copy before a write, where the installed orbax
    has the option (0.12.13 has it, 0.12.4 does not: there a save holds one more copy of the
    state in host memory while it writes)."""
    try:
        return ocp.type_handlers.NumpyHandler(deepcopy_host_arrays=False)
    except TypeError:
        return ocp.type_handlers.NumpyHandler()


_HOST_ARRAYS = ocp.type_handlers.create_type_handler_registry(
    (np.ndarray, _numpy_handler()), (jax.Array, ocp.type_handlers.ArrayHandler()))
"""The checkpoints' one type of leaf, host arrays, without orbax's defensive copy before a write
where orbax has the option (``_numpy_handler``): the packed buffers are this module's own, a
fresh one for each save, and nothing changes them while a save (in the background too) writes
them, so the copy would only add the state's size to a save's memory. jax.Arrays are known too,
so that the metadata of a checkpoint written before the packing (of jax.Arrays) reads
(``_check_layout``)."""


def checkpoint_manager(out_dir: str, config: TrainConfig,
                       asynchronous: bool = False) -> ocp.CheckpointManager:
    """Saves on request (the loop decides when), keeps the latest ``keep_checkpoints``; its items
    are the packed states of ``save_state``, uncompressed (zstd shrinks trained weights by about
    8 % and makes a save about four times and a restore about three times as slow:
    ``benchmarks/RESULTS.md``, "Checkpoints").

    ``asynchronous``: a save returns once its buffers are in host memory and orbax writes the files
    in background threads; the next save, ``wait_until_finished`` and ``close`` wait for it, and
    ``latest_step`` counts it at once (and forgets it again if its write fails). The older step
    a save replaces is deleted only once the new one is complete."""
    options = ocp.CheckpointManagerOptions(max_to_keep=config.keep_checkpoints,
                                           enable_async_checkpointing=asynchronous)
    handler = ocp.PyTreeCheckpointHandler(type_handler_registry=_HOST_ARRAYS, use_compression=False)
    return ocp.CheckpointManager(os.path.abspath(os.path.join(out_dir, CHECKPOINTS)), options=options,
                                 item_handlers=handler)


def refuse_existing_run(out_dir: str, config: TrainConfig) -> None:
    """Raises RunFolderError if ``out_dir`` holds a run's checkpoints (a fresh run there would mix
    its checkpoints and files with the other run's)."""
    latest = checkpoint_manager(out_dir, config).latest_step()
    if latest is not None:
        raise RunFolderError(f"{out_dir}: holds the checkpoints of a run (up to step {latest}); "
                             "resume it, or train into another folder")


CHUNK_BYTES = 64 << 20
"""The size of the chunks a packed buffer is stored in (its length padded to whole chunks:
``packing.padded_length``). orbax's default stores a buffer of up to its data file size (2 GB) as
one chunk, which one thread compresses (zstd) and decompresses, and a longer one in chunks that
divide its length, however small; in 64 MiB chunks a 2 GB buffer saved about twice and restored
about four times as fast on a 2-core CPU, with less memory, still compressed
(``benchmarks/RESULTS.md``, "Checkpoints")."""


def save_state(manager: ocp.CheckpointManager, state: TrainState, wait: bool = True) -> None:
    """Saves an (unreplicated) TrainState under its step, packed (``packing.pack``: copied into
    host memory, so the device's state may change as soon as this returns) and stored in chunks
    of ``CHUNK_BYTES``. With ``wait`` False and an asynchronous manager it returns while the files
    are written (``manager.wait_until_finished()`` completes them and raises a write's error)."""
    packed = pack(state, CHUNK_BYTES)
    chunked = jax.tree.map(lambda _: ocp.SaveArgs(chunk_byte_size=CHUNK_BYTES), packed)
    manager.save(int(state.step), args=ocp.args.PyTreeSave(packed, save_args=chunked), force=True)
    if wait:
        manager.wait_until_finished()


def restore_state(manager: ocp.CheckpointManager, like: TrainState, step: int | None = None) -> TrainState:
    """The TrainState at ``step`` (default the latest), with the structure of ``like`` (arrays
    or ``jax.ShapeDtypeStruct`` leaves): read into host memory, then put on the default device in
    one transfer (so the device holds the state once).

    Raises:
      FileNotFoundError: no checkpoint.
      LayoutError: the checkpoint holds a state of other leaves than ``like``'s, or one array per
        leaf (``_check_layout``).
    """
    step = manager.latest_step() if step is None else step
    if step is None:
        raise FileNotFoundError(f"{manager.directory}: no checkpoint to restore")
    shapes = packed_shapes(like, CHUNK_BYTES)
    _check_layout(manager, step, shapes)
    on_host = jax.tree.map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), shapes)
    packed = manager.restore(step, args=ocp.args.PyTreeRestore(shapes, restore_args=on_host))
    try:
        return unpack(packed, like)
    except LayoutError as error:
        raise LayoutError(f"{_step_folder(manager, step)}: {error}") from None


def _step_folder(manager: ocp.CheckpointManager, step: int) -> str:
    """The folder of ``step``'s checkpoint."""
    return os.path.join(str(manager.directory), str(step))


def _saved_tree(manager: ocp.CheckpointManager, step: int) -> Mapping | None:
    """The tree of leaf metadata saved at ``step``, or None where there is none to read (a folder
    left partial by a killed write)."""
    try:
        metadata = manager.item_metadata(step)
    except Exception:  # orbax raises several types for a partial folder
        return None
    tree = getattr(metadata, "tree", metadata)  # a tree's metadata object, or the tree itself
    return tree if isinstance(tree, Mapping) else None


def _check_layout(manager: ocp.CheckpointManager, step: int, shapes: dict) -> None:
    """Raises LayoutError, naming the step folder, if the tree saved at ``step`` is not packed
    (``{dtype: {'values', 'sizes'}}``, as ``save_state`` writes it: the TrainState's own tree, one
    array per leaf, is how tfdp-jax wrote checkpoints before they were packed) or is packed in
    other dtypes than ``shapes``. A folder whose metadata cannot be read (left partial by a killed
    write) passes: its restore fails on its own."""
    saved = _saved_tree(manager, step)
    if saved is None:
        return
    folder = _step_folder(manager, step)
    packed = all(isinstance(group, Mapping) and set(group) == {"values", "sizes"}
                 for group in saved.values())
    if not packed:
        raise LayoutError(
            f"{folder}: holds one array per leaf ({', '.join(sorted(saved))}), as tfdp-jax wrote "
            "checkpoints before they were packed into one buffer per dtype; this version restores "
            "packed checkpoints only: train the run again, or load it with the version that wrote it")
    if set(saved) != set(shapes):
        raise LayoutError(f"{folder}: holds buffers of dtypes {sorted(saved)}, expected "
                          f"{sorted(shapes)} (the state of another configuration)")


def restore_latest(out_dir: str, config: TrainConfig, like: TrainState,
                   report: Callable[[str], None] | None = None) -> tuple[TrainState, list[int]]:
    """The TrainState of the run folder's latest step folder that restores, and the later steps
    that did not (a folder left partial by a process killed mid-write); each skipped step is
    reported (default: on stderr).

    Raises:
      FileNotFoundError: no checkpoint, or none that restores (the latest one's error chained).
      LayoutError: the first step folder that reads is of another layout (``_check_layout``,
        ``packing.unpack``): not set aside, since the earlier ones were written alike.
    """
    report = report or (lambda message: print(message, file=sys.stderr))
    steps = sorted(checkpoint_manager(out_dir, config).all_steps(), reverse=True)
    if not steps:
        raise FileNotFoundError(f"{os.path.join(out_dir, CHECKPOINTS)}: no checkpoint to restore")
    skipped = []
    for step in steps:
        try:  # a fresh manager each time: a failed restore leaves orbax's handlers confused
            return restore_state(checkpoint_manager(out_dir, config), like, step), skipped
        except LayoutError:  # written whole, of another layout: an earlier step would be too
            raise
        except Exception as error:  # orbax raises several types for a partial folder
            report(f"checkpoint step {step} in {os.path.join(out_dir, CHECKPOINTS)} is incomplete "
                   f"or unreadable ({type(error).__name__}: {str(error).splitlines()[0][:200]}); "
                   + (f"falling back to step {steps[len(skipped) + 1]}"
                      if len(skipped) + 1 < len(steps) else "no earlier checkpoint"))
            skipped.append(step)
            last_error = error
    raise FileNotFoundError(f"{os.path.join(out_dir, CHECKPOINTS)}: no checkpoint restores "
                            f"(steps {steps})") from last_error


def set_aside(out_dir: str, manager: ocp.CheckpointManager, steps: list[int]) -> None:
    """Moves step folders that do not restore to ``out_dir/incomplete_checkpoints/`` (kept, not
    deleted), so that the resumed run can write those steps again."""
    for step in steps:
        target = os.path.join(out_dir, INCOMPLETE, str(step))
        os.makedirs(os.path.dirname(target), exist_ok=True)
        shutil.rmtree(target, ignore_errors=True)
        shutil.move(os.path.join(out_dir, CHECKPOINTS, str(step)), target)
    manager.reload()


def load_trained_policy(out_dir: str, step: int | None = None,
                        report: Callable[[str], None] | None = None):
    """(policy, EMA parameters, step) of a run folder's checkpoint (default: the latest one that
    restores; a later, incomplete one is reported and skipped)."""
    policy, config = read_run_files(out_dir)
    like = jax.eval_shape(lambda: create_train_state(policy, config))
    if step is None:
        state, _ = restore_latest(out_dir, config, like, report)
    else:
        state = restore_state(checkpoint_manager(out_dir, config), like, step)
    return policy, state.ema_params, int(state.step)

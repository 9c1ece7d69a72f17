"""The training loop: replicate, step, report every ``log_every`` steps, checkpoint, resume.

At chosen ``snapshot_steps`` the loop hands the unreplicated state to a callback (a learning
curve evaluates the EMA parameters there, in the same process, without writing a checkpoint).

The loop never synchronises with the device between reports: each step's metrics stay on the
device until the next report (or checkpoint) fetches them all at once. Every fetched loss is
checked; a non-finite one stops the run with its step number BEFORE the state that produced it
can be checkpointed (and parameters are checked before each save), so the last checkpoint on
disk is always a good one.

Checkpoints are written in the background (orbax's asynchronous save): a save blocks only while
the state is copied into host memory (``checkpoint.save_state``), and the steps after it run
while its files are written. Each save first waits for the one before it, and the last step's
checkpoint, an interrupt's and the loop's exit on any error wait for the write in flight, so
``train`` never returns with a checkpoint half-written.

A Ctrl-C (SIGINT, also ``timeout -s INT``) checkpoints the finished steps and stops. One that
arrives while a step is being dispatched is held until the step has returned: the step donates
the state's buffers, so an interrupt between the donation and the new state's assignment would
leave no state to save.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Collection, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from tfdp_jax.data import Dataset
from tfdp_jax.policy import Policy, PolicyConfig
from tfdp_jax.training.checkpoint import (RunFolderError, checkpoint_manager, read_run_files,
                                          refuse_existing_run, restore_latest, save_state, set_aside,
                                          write_run_files)
from tfdp_jax.training.config import TrainConfig
from tfdp_jax.training.state import Hyperparameters, TrainState, create_train_state
from tfdp_jax.training.step import make_train_step, replicate


class NonFiniteLossError(RuntimeError):
    """The loss (or, at a checkpoint, a parameter) became NaN or infinite at update ``step``."""

    def __init__(self, step: int, what: str, last_checkpoint: int | None):
        self.step, self.last_checkpoint = step, last_checkpoint
        super().__init__(f"{what} at step {step}; training stopped, the last good checkpoint is "
                         f"step {last_checkpoint}")


class CheckpointWriteError(RuntimeError):
    """A checkpoint could not be written (disk full, folder made read-only, ...)."""

    def __init__(self, step: int, out_dir: str, error: Exception, last_checkpoint: int | None):
        self.step, self.last_checkpoint = step, last_checkpoint
        kept = ("no checkpoint is complete" if last_checkpoint is None
                else f"the last complete checkpoint is step {last_checkpoint}")
        super().__init__(f"could not write the checkpoint of step {step} into {out_dir} "
                         f"({_write_failure(error)}); training stopped, {kept}")


def _write_failure(error: Exception) -> str:
    """What failed, in a few words: an OSError's strerror, or the OS error that orbax's storage
    layer (TensorStore) reports inside a ValueError's message (``[os_error_code='28']`` is
    "No space left on device"), else the message's first line."""
    if isinstance(error, OSError) and error.strerror:
        return error.strerror
    code = re.search(r"os_error_code='(\d+)'", str(error))
    if code:
        return os.strerror(int(code.group(1)))
    return (str(error).splitlines() or [type(error).__name__])[0][:200]


@jax.jit
def _all_finite(tree) -> jax.Array:
    """Whether every entry of every leaf is finite (bool[]), in one compiled program: outside
    ``jit`` each leaf shape compiled its own two programs at a run's first checkpoint, none of
    them slow enough for the persistent cache to keep (``benchmarks/RESULTS.md``, "The test
    suite")."""
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]))


COMPUTATION_ONLY = ("unet_conv_impl",)
"""Policy fields that change how the networks compute, not what: a resumed run may differ in them."""


def _saved_policy(out_dir: str, policy: Policy, config: TrainConfig) -> Policy:
    """The run folder's policy (with its normaliser), which a resumed run must match exactly but in
    ``COMPUTATION_ONLY`` (where it takes the new setting)."""
    saved, saved_config = read_run_files(out_dir)
    differences = [f"{kind}.{f.name}: saved {getattr(old, f.name)!r}, now {getattr(new, f.name)!r}"
                   for kind, old, new in (("policy", saved.config, policy.config),
                                          ("train", saved_config, config))
                   for f in dataclasses.fields(old)
                   if getattr(old, f.name) != getattr(new, f.name)
                   and not (kind == "policy" and f.name in COMPUTATION_ONLY)]
    if differences:
        raise RunFolderError(f"{out_dir}: resuming continues a run with its own configuration; "
                             f"differences: {'; '.join(differences)}")
    now = {name: getattr(policy.config, name) for name in COMPUTATION_ONLY}
    return saved.replace(config=dataclasses.replace(saved.config, **now))


@jax.jit
def _unreplicate(tree):
    """One copy of a replicated tree ((D, ...) leaves -> (...)), sliced by one compiled program:
    sliced leaf by leaf outside ``jit``, each leaf shape compiled its own program at a run's first
    checkpoint (42 for the TrainState's 1576 leaves; ``benchmarks/RESULTS.md``, "Checkpoints")."""
    return jax.tree.map(lambda x: x[0], tree)


class _InterruptsBetweenSteps:
    """Holds a SIGINT that arrives inside ``with interrupts.step():`` until the block has finished.

    Outside a step (reports, checkpoints, snapshots' evaluations) SIGINT interrupts at once, as
    does a second SIGINT inside a step (the user insisting). Installed only in the main thread and
    only over Python's default handler (an ignored or custom SIGINT is left as it is).
    """

    def __init__(self):
        self._in_step = self._held = False
        self._previous = None

    def __enter__(self):
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            self._previous = signal.signal(signal.SIGINT, self._on_sigint)
        return self

    def __exit__(self, *exc_info):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)

    def _on_sigint(self, signum, frame):
        if self._in_step and not self._held:
            self._held = True
            return
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def step(self):
        self._in_step = True
        try:
            yield
        finally:
            self._in_step = False
        if self._held:
            raise KeyboardInterrupt


def train(policy_config: PolicyConfig, dataset: Dataset, out_dir: str,
          config: TrainConfig = TrainConfig(), devices: Sequence[jax.Device] | None = None,
          resume: bool = False, progress: Callable[[dict], None] | None = None,
          snapshot_steps: Collection[int] = (),
          on_snapshot: Callable[[int, Policy, TrainState], None] | None = None,
          on_start: Callable[[Policy, TrainState], None] | None = None,
          report: Callable[[str], None] | None = None):
    """Trains a policy on ``dataset`` for ``config.num_steps`` updates, checkpointing in ``out_dir``.

    Args:
      policy_config: the policy (its image size is taken from the data).
      dataset: the device-resident training data.
      out_dir: the run folder (``checkpoint.py``).
      config: optimisation, batch (global), steps (or epochs, resolved on the dataset's frames
        by ``TrainConfig.for_frames``), checkpoint and log intervals, seed.
      devices: the devices to split the batch over (default: all local devices).
      resume: continue from the latest checkpoint in ``out_dir`` if there is one, with the run's
        saved normaliser (the configurations must be the run's own).
      progress: called after every report with {'step', 'loss' (mean since the last report),
        'grad_norm', 'learning_rate', 'ema_decay', 'steps_per_s', 'samples_per_s',
        'elapsed_s', 'checkpoint' (the step whose checkpoint was begun, written in the background;
        or None)}.
      snapshot_steps: steps after which ``on_snapshot(step, policy, state)`` is called with the
        unreplicated TrainState (its time is not counted in the reported rates).
      on_start: called once with the Policy and the initial (or restored) TrainState before the
        first step (not at all when no step is left), e.g. to start compiling the snapshots'
        evaluation beside training.
      report: called with a line about a resumed run's skipped (incomplete) checkpoints, or
        about an interrupt that left nothing to save (default: stderr).

    Returns:
      (policy, state, history): the Policy, the final unreplicated TrainState, and
      {'step': int[n], 'loss': float[n]} for every update this call made.

    Raises:
      NonFiniteLossError: on a NaN or infinite loss.
      CheckpointWriteError: a checkpoint could not be written.
      RunFolderError: ``out_dir`` holds checkpoints and ``resume`` is False, or a resumed run's
        configuration differs from the saved one.
      LayoutError: a resumed run's checkpoint is of another layout (``checkpoint.restore_latest``).
    """
    report = report or (lambda message: print(message, file=sys.stderr))
    devices = list(jax.local_devices() if devices is None else devices)
    config = config.for_frames(dataset.num_frames)
    policy = Policy.for_dataset(policy_config, dataset)
    manager = checkpoint_manager(out_dir, config, asynchronous=True)
    resuming = resume and manager.latest_step() is not None
    if resuming:
        policy = _saved_policy(out_dir, policy, config)
    else:
        refuse_existing_run(out_dir, config)
        write_run_files(out_dir, policy, config)
    train_step = make_train_step(policy.config, policy.action_dim, config.batch_size, devices)
    state = create_train_state(policy, config)
    if resuming:
        state, incomplete = restore_latest(out_dir, config, state, report)
        set_aside(out_dir, manager, incomplete)
    first_step = int(state.step)
    if on_start is not None and first_step < config.num_steps:
        on_start(policy, state)

    replicated = replicate(state, devices)
    data = replicate(dataset, devices)
    normalizer = replicate(policy.normalizer, devices)
    hyperparameters = replicate(Hyperparameters.of(config), devices)
    history = {"step": [], "loss": []}
    pending, started, last_report = [], time.perf_counter(), time.perf_counter()
    finished = first_step  # the last step whose new state the loop holds
    snapshot_steps = set(snapshot_steps)

    writing = None  # the step whose checkpoint is being written in the background, if any

    def finish_writing() -> None:
        """Waits for the background write (also one an interrupt left untracked)."""
        nonlocal writing
        step, writing = writing, None
        try:
            manager.wait_until_finished()
        except Exception as error:  # orbax re-raises the write's error; the step it failed is gone
            raise CheckpointWriteError(finished if step is None else step, out_dir, error,
                                       manager.latest_step()) from error

    def checkpoint(done: int) -> None:
        """Begins step ``done``'s checkpoint (the last step's is waited for)."""
        nonlocal writing
        if manager.latest_step() != done:  # else saved already, by a save an interrupt cut short
            finish_writing()
            state = _unreplicate(replicated)
            if not _all_finite(state.params):
                raise NonFiniteLossError(done, "a parameter is not finite", manager.latest_step())
            try:
                save_state(manager, state, wait=False)
            except Exception as error:
                raise CheckpointWriteError(done, out_dir, error, manager.latest_step()) from error
            writing = done
        if done == config.num_steps:
            finish_writing()

    def log_block(done: int, save: bool) -> None:
        nonlocal pending, last_report
        block = jax.device_get(pending)
        pending = []  # taken before anything an interrupt may cut (the save), so never logged twice
        losses = np.array([m["loss"][0] for m in block])
        for offset, loss in enumerate(losses):
            if not np.isfinite(loss):
                raise NonFiniteLossError(done - len(losses) + offset + 1, f"the loss is {loss}",
                                         manager.latest_step())
        history["step"].extend(range(done - len(losses) + 1, done + 1))
        history["loss"].extend(losses.tolist())
        now = time.perf_counter()
        rate = len(losses) / max(now - last_report, 1e-9)
        if save:
            checkpoint(done)
        last = block[-1]
        record = {"step": done, "loss": float(losses.mean()),
                  "grad_norm": float(last["grad_norm"][0]),
                  "learning_rate": float(last["learning_rate"][0]),
                  "ema_decay": float(last["ema_decay"][0]), "steps_per_s": rate,
                  "samples_per_s": rate * config.batch_size, "elapsed_s": now - started,
                  "checkpoint": done if save else None}
        last_report = time.perf_counter()
        if progress is not None:
            progress(record)

    try:
        with _InterruptsBetweenSteps() as interrupts:
            for done in range(first_step + 1, config.num_steps + 1):
                with interrupts.step():
                    replicated, metrics = train_step(replicated, data, normalizer, hyperparameters)
                    pending.append(metrics)
                    finished = done
                save = done % config.checkpoint_every == 0 or done == config.num_steps
                snapshot = done in snapshot_steps and on_snapshot is not None
                if save or done % config.log_every == 0 or done in snapshot_steps:
                    log_block(done, save and not snapshot)
                if snapshot:  # results first: the snapshot's callback runs before its checkpoint
                    paused = time.perf_counter()
                    on_snapshot(done, policy, _unreplicate(replicated))
                    if save:
                        checkpoint(done)
                    last_report += time.perf_counter() - paused
    except KeyboardInterrupt:  # save what is finished, then stop as asked
        done = finished
        # a second SIGINT inside a step leaves the donated state deleted: the last checkpoint stands
        intact = not any(leaf.is_deleted() for leaf in jax.tree.leaves(replicated))
        if not intact:
            last = manager.latest_step()
            report(
                f"a second interrupt stopped step {done + 1} before its state returned: "
                + (f"the run stays at its last checkpoint (step {last})" if last is not None
                   else "no checkpoint was written yet, nothing is saved"))
        finish_writing()
        manager.reload()  # a save the interrupt cut short may have written its step
        if pending:
            log_block(done, save=intact)
        elif intact and done > first_step and manager.latest_step() != done:
            checkpoint(done)  # interrupted in a snapshot's callback, before its checkpoint
        finish_writing()
        raise
    except BaseException:  # another error stops the run: complete the write in flight, keep the error
        with contextlib.suppress(Exception):
            manager.wait_until_finished()
        raise
    return policy, _unreplicate(replicated), {k: np.asarray(v) for k, v in history.items()}

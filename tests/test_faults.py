"""The catalogue of bad inputs and faults (README, "Bad inputs and faults"): each either fails with
an error naming the file, field, flag or value and what was expected, or is contained, flagged and
loses nothing. Entries already asserted elsewhere are listed in the README with their test.

The training entries use tests/test_training.py's smoke policy, data and run length, so that
their programs can be persistent-cache hits.
"""

import dataclasses
import errno
import fcntl
import json
import os
import re
import resource
import shutil
import signal
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import evaluate, replicate, train
from experiments.cli import parse_seeds
from tfdp_jax.data import EpisodeFormatError, load_dataset, read_episode
from tfdp_jax.data.episode import save_episode
from tfdp_jax.data.synthetic import synthetic_episode, write_synthetic_dataset
from tfdp_jax.policy import SMOKE, Policy
from tfdp_jax.training import loop
from tfdp_jax.training import (CheckpointWriteError, NonFiniteLossError, RunFolderError, TrainConfig,
                               checkpoint_manager, create_train_state, load_trained_policy,
                               record_training_data, run_lock, train as train_loop)
from tfdp_jax.training.packing import LayoutError

# test_training's policy, data and run: one compiled training step for both files
POLICY = dataclasses.replace(SMOKE, variant="dp")
SHORT_RUN = TrainConfig(batch_size=8, num_steps=6, warmup_steps=2, learning_rate=1e-3,
                        checkpoint_every=3, log_every=1, seed=7)
SIZE = 16


def _episode(num_frames=5, **changes):
    episode = synthetic_episode(np.random.default_rng(0), num_frames, SIZE)
    for field, change in changes.items():
        episode[field] = change(episode[field].copy())
    return episode


def _write(tmp_path, episode, name="episode_004.npz"):
    path = str(tmp_path / name)
    np.savez(path, **episode)
    return path


# ---------------------------------------------------------------- episode files and datasets


def test_a_truncated_episode_file_names_the_file(tmp_path):
    path = str(tmp_path / "episode_000.npz")
    save_episode(path, _episode())
    data = open(path, "rb").read()
    with open(path, "wb") as f:
        f.write(data[:len(data) // 2])  # a copy or a write that stopped half-way
    with pytest.raises(EpisodeFormatError, match=r"episode_000\.npz: not a readable \.npz archive "
                                                 r"\(truncated or corrupt"):
        read_episode(path)


def test_a_corrupt_episode_file_names_the_file_and_the_damaged_member(tmp_path):
    path = str(tmp_path / "episode_000.npz")
    np.savez(path, **_episode())  # uncompressed, so the flipped bytes land in an array's data
    data = bytearray(open(path, "rb").read())
    data[len(data) // 3: len(data) // 3 + 64] = bytes(64)
    with open(path, "wb") as f:
        f.write(bytes(data))
    with pytest.raises(EpisodeFormatError) as error:
        read_episode(path)
    assert str(error.value).startswith(f"{path}: not a readable .npz archive")
    assert "CRC" in str(error.value)


def _left_handed(T):
    T[:3, 0] = -T[:3, 0]  # orthonormal columns, det R = -1: a mirror, not a rotation
    return T


def _zero_focal(K):
    K[1, 1] = 0.0
    return K


def _facing_away(T):
    """The synthetic camera turned half a turn about its x axis: same eye 1.2 m above the
    workspace, looking up instead of down."""
    T[:3, :3] = np.diag([1.0, -1.0, -1.0]) @ T[:3, :3]
    T[:3, 3] = -T[:3, :3] @ np.array([0.5, 0.0, 1.2])
    return T


def _inf_at_frame_3(a):
    a[3, 0] = np.inf
    return a


def _rgba(images):
    return np.concatenate([images, images[..., :1]], axis=-1)


@pytest.mark.parametrize("field, change, message", [
    ("action", _inf_at_frame_3, "contains NaN or inf"),
    ("camera_T_cw", _left_handed, "must be a rigid transform"),
    ("camera_K", _zero_focal, "must have positive focal lengths, got fx="),
    ("camera_T_cw", _facing_away, "puts every ee_pos behind the camera"),
    ("global", _rgba, r"must have shape \(5, 16, 16, 3\), got \(5, 16, 16, 4\)"),
    ("wrist", lambda w: w.astype(np.uint16), "must be uint8, got dtype uint16"),
])
def test_a_bad_field_fails_naming_file_field_and_expectation(tmp_path, field, change, message):
    path = _write(tmp_path, _episode(**{field: change}))
    with pytest.raises(EpisodeFormatError, match=f"^{path}: field '{field}' {message}"):
        read_episode(path)


def test_the_facing_away_camera_really_sees_every_point_from_behind():
    """The case above is what its name says: every ee_pos has negative depth in that pose."""
    episode = _episode(camera_T_cw=_facing_away)
    T = episode["camera_T_cw"].astype(np.float64)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3)) and np.isclose(np.linalg.det(T[:3, :3]), 1)
    depth = (episode["ee_pos"] @ T[:3, :3].T + T[:3, 3])[:, 2]
    assert np.all(depth < 0)


def test_an_episode_shorter_than_the_observation_window_names_the_file(tmp_path):
    folder = write_synthetic_dataset(str(tmp_path / "data"), (6, 2), SIZE)
    with pytest.raises(EpisodeFormatError, match=r"episode_001\.npz: has 2 frames, fewer than the "
                                                 r"policy's observation window of 3"):
        load_dataset(folder, min_frames=3)


def test_a_folder_without_episodes_or_with_a_broken_meta_json_names_it(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(EpisodeFormatError, match="empty: no episode_NNN.npz files"):
        load_dataset(str(tmp_path / "empty"))
    folder = write_synthetic_dataset(str(tmp_path / "data"), (4,), SIZE)
    with open(os.path.join(folder, "meta.json"), "w") as f:
        f.write('{"task": "keyboard",')
    with pytest.raises(EpisodeFormatError, match=r"meta\.json: not valid JSON"):
        load_dataset(folder)


# ---------------------------------------------------------------- the CLIs' flags and values


@pytest.mark.parametrize("main, flags, flag, value", [
    (train.parse_args, ["--task", "kyboard"], "--task", "kyboard"),
    (train.parse_args, ["--task", "keyboard", "--variant", "tfpd"], "--variant", "tfpd"),
    (train.parse_args, ["--task", "keyboard", "--sampler", "ddmp"], "--sampler", "ddmp"),
    (train.parse_args, ["--task", "keyboard", "--preset", "huge"], "--preset", "huge"),
    (evaluate.main, ["--checkpoint", "run", "--sampler", "euler"], "--sampler", "euler"),
    (replicate.main, ["--preset", "huge"], "--preset", "huge"),
])
def test_an_unknown_choice_names_the_flag_the_value_and_the_choices(main, flags, flag, value, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(flags)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: invalid choice: '{value}'" in err and "choose from" in err


def test_seeds_have_one_form_everywhere():
    assert parse_seeds("24") == list(range(24)) == parse_seeds("0-23")
    assert parse_seeds("5-5") == [5] and parse_seeds("1,5,7") == [1, 5, 7]
    assert parse_seeds("0-2,9") == [0, 1, 2, 9]
    for bad, message in (("0", "a count must be >= 1"), ("1-x", "seeds must be a count"),
                         ("7-3", "'7-3' of '7-3' is empty"), ("2,2", "must not repeat"),
                         ("", "seeds must be a count")):
        with pytest.raises(ValueError, match=message):
            parse_seeds(bad)


@pytest.mark.parametrize("main, flags, message", [
    (evaluate.main, ["--checkpoint", "run", "--eval-seeds", "0-x"], "--eval-seeds: seeds must be a count '24'"),
    (replicate.main, ["--eval-seeds", "3-1"], "--eval-seeds: seed range '3-1'"),
])
def test_unparsable_seeds_fail_before_anything_loads(main, flags, message, capsys):
    assert main(flags) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("main, flags, old, new", [
    (train.parse_args, ["--task", "keyboard", "--steps", "9"], "--steps", "--train-steps"),
    (train.parse_args, ["--task", "keyboard", "--eval-sample-steps", "9"], "--eval-sample-steps",
     "--sample-steps"),
    (evaluate.main, ["--checkpoint", "run", "--steps", "9"], "--steps", "--sample-steps"),
    (evaluate.main, ["--checkpoint", "run", "--seeds", "0-3"], "--seeds", "--eval-seeds"),
    (replicate.main, ["--seeds", "24"], "--seeds", "--eval-seeds"),
    (replicate.main, ["--steps", "9"], "--steps", "--train-steps"),
    (replicate.main, ["--task", "keyboard"], "--task", "--tasks"),
    (replicate.main, ["--variants", "dp,tfdp"], "--variants", "--cells 'TASK/VARIANT'"),
    (replicate.main, ["--sampler", "flow"], "--sampler", "--set policy.sampler=KIND"),
])
def test_a_renamed_flag_names_its_replacement(main, flags, old, new, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(flags)
    assert exit_.value.code == 2
    assert f"{old} was renamed: use {new}" in capsys.readouterr().err


@pytest.mark.parametrize("flags, message", [
    (["--tables", "1,3"], "--tables: unknown '3'; choose from 1, 2, q3, q4"),
    (["--tasks", "keyboard,kyboard"], "--tasks: unknown 'kyboard'; choose from place_cube, keyboard, drawers"),
    (["--tables", "1", "--tasks", "keyboard", "--cells", "keybord/*"],
     "--cells: 'keybord/*' matches none of the tables' cells (keyboard/dp/ddim, keyboard/dp_histact/ddim"),
    (["--set", "policy.variant=dp"], "--set policy.variant: the cells choose the variant (--cells)"),
])
def test_a_bad_replicate_table_task_or_cell_names_the_flag_and_the_choices(flags, message, monkeypatch,
                                                                            capsys):
    def no_job(*_, **__):
        raise AssertionError("a cell ran despite a bad flag")

    monkeypatch.setattr(train, "run_job", no_job)
    assert replicate.main([*flags, "--preset", "quick"]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("assignment, message", [
    ("policy.n_action_steps=8.5", "n_action_steps must be an int, got '8.5'"),
    ("train.learning_rate=fast", "learning_rate must be a float, got 'fast'"),
    ("policy.clip_sample=maybe", "clip_sample must be true or false, got 'maybe'"),
    ("policy.nope=1", "PolicyConfig has no field 'nope' (its fields: clip_sample, crop_fraction,"),
    ("policy.rendering=1", "rendering is a group; set one of its fields (field_sigma,"),
    ("model.depth=3", "Preset has no field 'model' (its fields: policy, train)"),
    ("n_action_steps", "must look like part.field=value"),
    ("policy.n_action_steps=9", "horizon must be >= n_obs_steps + n_action_steps - 1 = 11, got 8"),
    ("train.batch_size=0", "batch_size must be a positive int, got 0"),
])
def test_a_bad_set_names_the_assignment_and_what_was_expected(assignment, message, tmp_path, capsys):
    args = train.parse_args(["--data", str(tmp_path), "--preset", "quick", "--set", assignment])
    assert train.run(args) == (2, None)  # before any folder is made or anything loads
    err = capsys.readouterr().err
    assert err.startswith("error: --set ") and assignment in err and message in err


# ---------------------------------------------------------------- run folders and training


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    return write_synthetic_dataset(str(tmp_path_factory.mktemp("data")), (8, 6), 32, seed=1)


@pytest.fixture(scope="module")
def dataset(dataset_dir):
    return load_dataset(dataset_dir, POLICY.rendering)


@pytest.fixture(scope="module")
def finished_run(dataset, dataset_dir, tmp_path_factory):
    """A run folder trained to step 6 (checkpoints 3 and 6) that records its keyboard data."""
    out = str(tmp_path_factory.mktemp("run"))
    train_loop(POLICY, dataset, out, SHORT_RUN)
    record_training_data(out, dataset_dir, "keyboard")
    return out


def _copy(run, tmp_path):
    copy = str(tmp_path / "copy")
    shutil.copytree(run, copy)
    return copy


def test_evaluating_a_folder_that_is_not_a_run_names_the_missing_file(tmp_path, capsys):
    assert evaluate.main(["--checkpoint", str(tmp_path), "--eval-seeds", "1"]) == 2
    assert f"{tmp_path}: not a training run folder (policy_config.json is missing)" in capsys.readouterr().err


def test_evaluating_a_run_on_another_task_names_both_tasks(finished_run, capsys):
    assert evaluate.main(["--checkpoint", finished_run, "--task", "place_cube"]) == 2
    assert (f"{finished_run}: the run was trained on task 'keyboard' (training_data.json), not "
            "'place_cube'") in capsys.readouterr().err


def test_resuming_with_another_variant_or_recipe_lists_every_difference(finished_run, dataset):
    changed = dataclasses.replace(SHORT_RUN, learning_rate=3e-4)
    with pytest.raises(RunFolderError) as error:
        train_loop(dataclasses.replace(POLICY, variant="tfdp"), dataset, finished_run, changed, resume=True)
    message = str(error.value)
    assert message.startswith(f"{finished_run}: resuming continues a run with its own configuration")
    assert "policy.variant: saved 'dp', now 'tfdp'" in message
    assert "train.learning_rate: saved 0.001, now 0.0003" in message


def test_resuming_with_other_convolutions_continues_the_run_and_computes_with_them(finished_run, dataset,
                                                                                   tmp_path):
    """How the UNet's convolutions compute is not part of the model (the same parameters and
    outputs): a run trained with 'auto' resumes with 'xla', and the resumed policy uses it."""
    assert POLICY.unet_conv_impl == "auto"
    run = _copy(finished_run, tmp_path)
    policy, state, history = train_loop(dataclasses.replace(POLICY, unet_conv_impl="xla"), dataset, run,
                                        SHORT_RUN, resume=True)
    assert policy.config.unet_conv_impl == "xla" and int(state.step) == 6 and len(history["step"]) == 0


def test_training_afresh_into_a_run_folder_is_refused_before_anything_is_written(finished_run, dataset,
                                                                                   tmp_path, capsys):
    with pytest.raises(RunFolderError, match=r"holds the checkpoints of a run \(up to step 6\); resume it"):
        train_loop(POLICY, dataset, finished_run, SHORT_RUN)
    run = _copy(finished_run, tmp_path)
    with open(os.path.join(run, "metrics.jsonl"), "w") as f:
        f.write('{"step": 6}\n')
    before = {name: open(os.path.join(run, name)).read()
              for name in ("metrics.jsonl", "training_data.json", "policy_config.json")}
    other = write_synthetic_dataset(str(tmp_path / "other"), (5,), 32)
    code, _ = train.run(train.parse_args(["--data", other, "--preset", "smoke", "--out", run]))
    assert code == 2 and f"{run}: holds the checkpoints of a run (up to step 6)" in capsys.readouterr().err
    assert {name: open(os.path.join(run, name)).read() for name in before} == before
    assert checkpoint_manager(run, SHORT_RUN).latest_step() == 6


def test_resuming_on_other_data_names_both_folders(finished_run, dataset_dir, tmp_path, capsys):
    other = write_synthetic_dataset(str(tmp_path / "other"), (5,), 32)
    code, _ = train.run(train.parse_args(["--data", other, "--preset", "smoke", "--variant", "dp",
                                          "--resume", "--out", finished_run]))
    assert code == 2
    assert (f"{finished_run}: --resume continues a run trained on {os.path.abspath(dataset_dir)}, "
            f"not on {os.path.abspath(other)}") in capsys.readouterr().err


def test_a_partial_checkpoint_is_skipped_said_and_set_aside(finished_run, dataset, tmp_path):
    run = _copy(finished_run, tmp_path)
    shutil.rmtree(os.path.join(run, "checkpoints", "6", "default"))  # killed while writing the arrays
    said = []
    policy, _, step = load_trained_policy(run, report=said.append)
    assert step == 3 and len(said) == 1
    assert said[0].startswith("checkpoint step 6 in ") and said[0].endswith("falling back to step 3")

    said.clear()
    _, state, history = train_loop(POLICY, dataset, run, SHORT_RUN, resume=True, report=said.append)
    assert len(said) == 1 and "step 6" in said[0] and "falling back to step 3" in said[0]
    np.testing.assert_array_equal(history["step"], [4, 5, 6])  # steps 4-6 trained again
    assert int(state.step) == 6 and checkpoint_manager(run, SHORT_RUN).latest_step() == 6
    assert os.path.isdir(os.path.join(run, "incomplete_checkpoints", "6"))  # kept, not deleted
    assert load_trained_policy(run, report=said.append)[2] == 6 and len(said) == 1


def test_a_checkpoint_of_one_array_per_leaf_is_refused_not_set_aside(finished_run, dataset, tmp_path,
                                                                     capsys):
    """A run saved as tfdp-jax saved before its checkpoints were packed (orbax's StandardSave of
    the TrainState itself) is complete, not partial: no fall-back, nothing moved aside."""
    import orbax.checkpoint as ocp

    run = _copy(finished_run, tmp_path)
    shutil.rmtree(os.path.join(run, "checkpoints"))
    like = jax.eval_shape(lambda: create_train_state(Policy.for_dataset(POLICY, dataset), SHORT_RUN))
    old = jax.tree.map(lambda leaf: jnp.zeros(leaf.shape, leaf.dtype), like)  # jax.Arrays, as then
    with ocp.CheckpointManager(os.path.abspath(os.path.join(run, "checkpoints"))) as manager:
        manager.save(6, args=ocp.args.StandardSave(old))
    expected = (re.escape(f"{run}/checkpoints/6: holds one array per leaf (")
                + r"ema_params, opt_state, params, rng, step\), as "
                r"tfdp-jax wrote checkpoints before they were packed")
    with pytest.raises(LayoutError, match=expected):
        load_trained_policy(run)
    with pytest.raises(LayoutError, match=expected):
        train_loop(POLICY, dataset, run, SHORT_RUN, resume=True)
    assert not os.path.exists(os.path.join(run, "incomplete_checkpoints"))
    assert evaluate.main(["--checkpoint", run, "--eval-seeds", "1"]) == 2
    assert "holds one array per leaf" in capsys.readouterr().err


def test_a_parameter_gone_non_finite_under_finite_losses_is_not_checkpointed(dataset, tmp_path,
                                                                             monkeypatch):
    """The last step leaves one weight NaN while every loss stayed finite (each loss is computed
    before its step's update): the check before the save stops the run, step 3 stays the last."""
    real = loop.make_train_step

    def poisoning_last_step(*args, **kwargs):
        step = real(*args, **kwargs)

        def poisoned(state, *rest):
            state, metrics = step(state, *rest)
            if int(state.step[0]) == SHORT_RUN.num_steps:
                leaves, treedef = jax.tree.flatten(state.params)
                leaves[-1] = leaves[-1].at[..., 0].set(np.nan)
                state = state.replace(params=jax.tree.unflatten(treedef, leaves))
            return state, metrics
        return poisoned

    monkeypatch.setattr(loop, "make_train_step", poisoning_last_step)
    out = str(tmp_path / "run")
    with pytest.raises(NonFiniteLossError, match="a parameter is not finite at step 6; training stopped, "
                                                 "the last good checkpoint is step 3"):
        train_loop(POLICY, dataset, out, SHORT_RUN)
    assert checkpoint_manager(out, SHORT_RUN).all_steps() == [3]


def test_ctrl_c_during_training_checkpoints_the_finished_steps(dataset, tmp_path):
    def interrupt_at_4(record):
        if record["step"] == 4:
            raise KeyboardInterrupt

    out = str(tmp_path / "run")
    with pytest.raises(KeyboardInterrupt):
        train_loop(POLICY, dataset, out, SHORT_RUN, progress=interrupt_at_4)
    assert checkpoint_manager(out, SHORT_RUN).latest_step() == 4


def test_an_interrupted_recollection_leaves_no_description_of_the_earlier_one(tmp_path, monkeypatch):
    """Collecting into a folder of an earlier collection: its meta.json goes before the first new
    episode, so that an interrupt leaves a folder that reads as incomplete (and is collected
    again) rather than the earlier description beside a mix of old and new episodes."""
    import tfdp_jax.data.collect as collect

    folder = tmp_path / "keyboard_16px_seed0"
    folder.mkdir()
    (folder / "meta.json").write_text(json.dumps({"task": "keyboard", "succeeded": 2}))

    def interrupted(*_, **__):
        raise KeyboardInterrupt

    monkeypatch.setattr(collect, "expert_episodes", interrupted)
    with pytest.raises(KeyboardInterrupt):
        collect.collect_demos("keyboard", 2, str(folder), image_size=16, batch_size=1)
    assert not (folder / "meta.json").exists()


@pytest.mark.parametrize("written", [False, True])
def test_ctrl_c_during_a_checkpoint_save_keeps_that_step_once(dataset, tmp_path, monkeypatch, written):
    """A Ctrl-C that lands inside step 3's save (before it wrote, or after it wrote and before it
    returned): the run stops with step 3 saved, each step reported once, and resumes at step 4."""
    real_save = loop.save_state

    def interrupted_save(manager, state, wait=True):
        if int(state.step) == 3 and not interrupted_save.done:
            interrupted_save.done = True
            if written:
                real_save(manager, state, wait)
            raise KeyboardInterrupt
        real_save(manager, state, wait)

    interrupted_save.done = False
    monkeypatch.setattr(loop, "save_state", interrupted_save)
    out = str(tmp_path / "run")
    records = []
    with pytest.raises(KeyboardInterrupt):
        train_loop(POLICY, dataset, out, SHORT_RUN, progress=records.append)
    assert checkpoint_manager(out, SHORT_RUN).latest_step() == 3
    assert [r["step"] for r in records] == [1, 2]  # step 3's report was cut with its save; none twice
    monkeypatch.undo()
    _, state, history = train_loop(POLICY, dataset, out, SHORT_RUN, resume=True)
    np.testing.assert_array_equal(history["step"], [4, 5, 6])
    assert int(state.step) == 6


@pytest.fixture
def sigint_disposition():
    """A function that sets SIGINT's handler for the test; the handler before is restored after.

    What pytest inherits is not fixed: a shell without job control starts its background commands
    with SIGINT ignored (POSIX), and the loop leaves an ignored SIGINT as it is."""
    previous = signal.getsignal(signal.SIGINT)
    yield lambda handler: signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGINT, previous)


def _sigints_after_step(monkeypatch, at: int, sigints: int) -> None:
    """Makes the loop's train step send the process ``sigints`` SIGINTs once its call number
    ``at`` has returned (the state donated, the new one not yet held by the loop)."""
    make_step = loop.make_train_step

    def make_interrupted_step(*args, **kwargs):
        step, calls = make_step(*args, **kwargs), []

        def interrupted_step(*step_args):
            out = step(*step_args)
            calls.append(None)
            if len(calls) == at:
                for _ in range(sigints):
                    os.kill(os.getpid(), signal.SIGINT)
            return out
        return interrupted_step

    monkeypatch.setattr(loop, "make_train_step", make_interrupted_step)


@pytest.mark.parametrize("sigints, at, saved", [(1, 5, 5), (2, 5, 3), (2, 2, None)])
def test_ctrl_c_while_a_step_runs_checkpoints_that_step(dataset, tmp_path, monkeypatch, sigint_disposition,
                                                       sigints, at, saved):
    """SIGINTs (Ctrl-C, ``timeout -s INT``) that land after step ``at`` has taken (donated) the
    state and before the loop holds the new one. One is held: the step finishes and is
    checkpointed. A second interrupts at once, losing that step's state and the state it was
    given: the run stops without a save, on its last checkpoint (step 3, or none before step 3),
    and says so. Resuming trains only what is left."""
    sigint_disposition(signal.default_int_handler)
    _sigints_after_step(monkeypatch, at, sigints)
    out = str(tmp_path / "run")
    said = []
    with pytest.raises(KeyboardInterrupt):
        train_loop(POLICY, dataset, out, SHORT_RUN, report=said.append)
    assert checkpoint_manager(out, SHORT_RUN).latest_step() == saved
    stays = ("no checkpoint was written yet, nothing is saved" if saved is None
             else f"the run stays at its last checkpoint (step {saved})")
    assert said == ([] if sigints == 1 else
                    [f"a second interrupt stopped step {at} before its state returned: {stays}"])
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    monkeypatch.undo()
    _, state, history = train_loop(POLICY, dataset, out, SHORT_RUN, resume=True)
    np.testing.assert_array_equal(history["step"], np.arange((saved or 0) + 1, 7))
    assert int(state.step) == 6


def test_an_ignored_sigint_stays_ignored_and_the_run_trains_to_its_end(dataset, tmp_path, monkeypatch,
                                                                      sigint_disposition):
    """A run started with SIGINT ignored (a background job of a shell without job control, or
    the child of a process that ignores it) is not stopped by one: the loop installs no handler
    over it."""
    sigint_disposition(signal.SIG_IGN)
    _sigints_after_step(monkeypatch, at=2, sigints=2)
    out = str(tmp_path / "run")
    _, state, history = train_loop(POLICY, dataset, out, SHORT_RUN)
    np.testing.assert_array_equal(history["step"], np.arange(1, 7))
    assert int(state.step) == 6 and checkpoint_manager(out, SHORT_RUN).latest_step() == 6
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_ctrl_c_in_the_job_exits_130_and_says_how_to_continue(tmp_path, monkeypatch, capsys):
    def interrupted(*_, **__):
        raise KeyboardInterrupt

    monkeypatch.setattr(train, "run_training", interrupted)
    args = train.parse_args(["--data", str(tmp_path), "--preset", "smoke", "--out", str(tmp_path / "run")])
    assert train.run(args) == (130, None)
    said = capsys.readouterr().err
    assert "interrupted: the run is saved up to its last checkpoint; continue with --resume" in said


def test_a_full_disk_stops_training_naming_the_step_and_keeps_the_last_checkpoint(dataset, tmp_path,
                                                                                monkeypatch):
    import tfdp_jax.training.loop as loop

    saves = []

    def save_until_full(manager, state, wait=True):
        if saves:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        saves.append(int(state.step))
        save_state(manager, state, wait)

    save_state = loop.save_state
    monkeypatch.setattr(loop, "save_state", save_until_full)
    out = str(tmp_path / "run")
    with pytest.raises(CheckpointWriteError, match=r"could not write the checkpoint of step 6 into "
                       r".*\(No space left on device\); training stopped, the last complete "
                       r"checkpoint is step 3"):
        train_loop(POLICY, dataset, out, SHORT_RUN)
    assert saves == [3] and checkpoint_manager(out, SHORT_RUN).latest_step() == 3


# orbax leaves a callback for the failed write's closed event loop, which Python reports at exit
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_write_that_fails_in_the_background_stops_training_naming_its_step(dataset, tmp_path):
    """A real failed write, not a stand-in: the process's files are limited to 64 KiB
    (RLIMIT_FSIZE; the OS then refuses a write as it does on a full disk), so orbax's background
    write of step 3's checkpoint fails inside TensorStore. The run stops at the next save with
    the step that was lost and the OS's reason, and no checkpoint is counted."""
    out = str(tmp_path / "run")
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)
    handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # else the signal ends the process
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 << 10, limit[1]))
    try:
        with pytest.raises(CheckpointWriteError, match=r"could not write the checkpoint of step 3 "
                           r"into .*\(File too large\); training stopped, no checkpoint is complete"):
            train_loop(POLICY, dataset, out, SHORT_RUN)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, limit)
        signal.signal(signal.SIGXFSZ, handler)
    assert checkpoint_manager(out, SHORT_RUN).latest_step() is None


def test_an_unwritable_out_fails_before_any_work(tmp_path, monkeypatch, capsys):
    def no_work(*_, **__):
        raise AssertionError("collected or trained despite an unwritable --out")

    monkeypatch.setattr(train, "task_dataset", no_work)
    monkeypatch.setattr(train, "run_training", no_work)
    (tmp_path / "file").write_text("not a folder")
    out = str(tmp_path / "file" / "run")
    args = train.parse_args(["--task", "keyboard", "--preset", "smoke", "--out", out])
    assert train.run(args) == (2, None)
    assert f"{out}: cannot write into this folder (Not a directory)" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_out_fails_before_any_work(tmp_path, capsys):
    (tmp_path / "ro").mkdir()
    os.chmod(tmp_path / "ro", 0o555)
    args = train.parse_args(["--data", str(tmp_path), "--preset", "smoke", "--out", str(tmp_path / "ro" / "run")])
    assert train.run(args) == (2, None)
    assert "cannot write into this folder (Permission denied)" in capsys.readouterr().err


def test_two_runs_into_one_out_the_second_is_refused_naming_the_first(tmp_path, monkeypatch, capsys):
    def no_work(*_, **__):
        raise AssertionError("trained into a folder another run is writing")

    monkeypatch.setattr(train, "run_training", no_work)
    out = str(tmp_path / "run")
    args = train.parse_args(["--data", str(tmp_path), "--preset", "smoke", "--out", out])
    os.makedirs(out)
    # the first run holds the lock through its own open file, as another process would
    with open(os.path.join(out, "run.lock"), "a+") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        held.write("pid 4242 on other-host\n")
        held.flush()
        assert train.run(args) == (2, None)
        assert (f"{out}: another run (pid 4242 on other-host) is writing into this folder"
                in capsys.readouterr().err)
        fcntl.flock(held, fcntl.LOCK_UN)
    with run_lock(out):  # released by its holder, the folder can be taken again
        with run_lock(out):  # and the holding process may re-enter it
            pass


def test_ctrl_c_during_an_evaluation_exits_130_and_writes_nothing(finished_run, tmp_path, monkeypatch,
                                                                 capsys):
    import tfdp_jax.eval

    def interrupted(*_, **__):
        raise KeyboardInterrupt

    monkeypatch.setattr(tfdp_jax.eval, "compile_evaluation", interrupted)
    out = tmp_path / "eval"
    assert evaluate.main(["--checkpoint", finished_run, "--eval-seeds", "2", "--out", str(out)]) == 130
    assert "interrupted: the evaluation stopped; its results (results.json, paths.npz) are written once every episode has run, before any figure" in capsys.readouterr().err
    assert not (out / "results.json").exists()
    with run_lock(str(out)):  # the evaluation let go of its folder
        pass


def test_the_training_data_record_names_the_task(finished_run, dataset_dir):
    with open(os.path.join(finished_run, "training_data.json")) as f:
        assert json.load(f) == {"data": os.path.abspath(dataset_dir), "task": "keyboard", "scene": {}}


class _Built(Exception):
    """Raised by a stand-in evaluator once it has recorded how it was built."""


def test_a_runs_evaluations_use_the_camera_its_demonstrations_were_collected_with(
        finished_run, dataset_dir, tmp_path, monkeypatch):
    """Both evaluations of a run, the CLI's and the learning curve's, build their scenes with the
    scene options training_data.json records (here a tilted global camera)."""
    run = _copy(finished_run, tmp_path)
    record_training_data(run, dataset_dir, "keyboard", {"global_camera_tilt_deg": 45.0})
    scenes = []

    def recording_evaluator(*_, scene=None, **__):
        scenes.append(scene)
        raise _Built

    monkeypatch.setattr(evaluate, "PolicyEvaluator", recording_evaluator)
    with pytest.raises(_Built):
        evaluate.run_evaluation(run, [0], out_dir=str(tmp_path / "eval"))
    snapshot = train.SnapshotEvaluation("keyboard", train.EvalOptions(seeds=(0,)))
    with pytest.raises(_Built):
        snapshot(1.0, types.SimpleNamespace(config=POLICY), None, run, final=True)
    assert scenes == [{"global_camera_tilt_deg": 45.0}] * 2

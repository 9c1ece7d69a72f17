"""The whole keyboard job from nothing: ``python -m experiments.train --task keyboard --preset smoke``.

One run (about 3 minutes on a 2-core CPU, nearly all of it XLA compiling the collection, the train
step and the rollout) collects a demonstration in simulation, trains, checkpoints and evaluates;
the tests check what it leaves on disk against the run's own flags and against each other. Its
evaluation runs EVAL_STEPS control steps, as ``test_eval``'s CLI test does: the same compiled
rollout, which the persistent compilation cache then serves to whichever of the two runs second.
"""

import json
import os
import threading

import numpy as np
import pytest

from experiments import train
from tfdp_jax.presets import PRESETS

SMOKE = PRESETS["smoke"].train
EVAL_STEPS = 8


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """The job as it runs on an accelerator: the evaluation compiled in a background thread while
    training runs (``compile_beside_training``, off on a CPU; elsewhere in the suite the CLIs
    compile it after training). ``events`` records, in order, when that compile began (and in
    which thread) and when each training step returned."""
    from experiments.evaluate import PolicyEvaluator
    from tfdp_jax.training import loop

    root = tmp_path_factory.mktemp("smoke")
    args = train.parse_args(["--task", "keyboard", "--preset", "smoke", "--eval-max-steps", str(EVAL_STEPS),
                             "--data-root", str(root / "data"), "--out", str(root / "run")])
    events, compile_rollout, make_train_step = [], PolicyEvaluator._compile, loop.make_train_step

    def recorded_compile(self, runner, *args):
        events.append(("compile", threading.current_thread() is threading.main_thread()))
        return compile_rollout(self, runner, *args)

    def recorded_steps(*args, **kwargs):
        train_step = make_train_step(*args, **kwargs)

        def step(*step_args):
            returned = train_step(*step_args)
            events.append(("step", None))
            return returned
        return step

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(train, "compile_beside_training", lambda: True)
        patch.setattr(PolicyEvaluator, "_compile", recorded_compile)
        patch.setattr(loop, "make_train_step", recorded_steps)
        code, results = train.run(args)
    return args, code, results, root, events


def test_the_evaluation_compiled_beside_training(smoke_run):
    *_, events = smoke_run
    compiles = [i for i, (kind, _) in enumerate(events) if kind == "compile"]
    assert [events[i][1] for i in compiles] == [False]  # once, and not in the main thread
    assert compiles[0] < [kind for kind, _ in events].index("step")  # begun before step 1 returned
    assert sum(kind == "step" for kind, _ in events) == SMOKE.num_steps


def test_the_job_exits_cleanly_and_reports(smoke_run):
    _, code, results, *_ = smoke_run
    assert code == 0
    assert results is not None
    assert results["compile_seconds"] > 0 and results["run_seconds"] > 0


def test_results_json_is_consistent_with_its_episodes(smoke_run):
    args, _, results, root, _ = smoke_run
    with open(root / "run" / "results.json") as f:
        written = json.load(f)
    assert written["task"] == "keyboard" and written["variant"] == "tfdp"
    assert written["sampler"] == "ddpm"
    assert train.SMOKE_EVAL_SEEDS == "1" and written["seeds"] == [0]  # one trial: seed 0
    assert written["max_steps"] == EVAL_STEPS
    # the demonstrations' scene options (meta.json), recorded by the run and used by its evaluation
    with open(root / "run" / "training_data.json") as f:
        assert json.load(f)["scene"] == written["scene"] == {"global_camera_tilt_deg": 0.0}
    episodes = written["episodes"]
    assert [e["seed"] for e in episodes] == written["seeds"]
    assert written["success"] == [e["success"] for e in episodes]
    assert written["stage"] == [e["stage"] for e in episodes]
    assert written["success_rate"] == pytest.approx(np.mean(written["success"]))
    for episode in episodes:
        assert (episode["failure"] is None) == episode["success"]
        assert 1 <= episode["steps"] <= written["max_steps"]
        assert isinstance(episode["events"], list)
    failures = [e["failure"]["reason"] for e in episodes if e["failure"] is not None]
    assert written["failures"] == {r: failures.count(r) for r in set(failures)}
    with open(written["files"]["trajectories"], "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_training_ran_the_presets_steps_and_checkpointed(smoke_run):
    _, _, results, root, _ = smoke_run
    assert results["checkpoint_step"] == SMOKE.num_steps
    with open(root / "run" / "metrics.jsonl") as f:
        records = [json.loads(line) for line in f]
    assert records[-1]["step"] == SMOKE.num_steps
    assert all(np.isfinite(r["loss"]) for r in records)
    assert os.listdir(root / "run" / "checkpoints")


def test_the_open_loop_diagnostic_reads_the_runs_recorded_demonstration_by_stage(smoke_run, tmp_path):
    from experiments.open_loop import main as open_loop_main
    from tfdp_jax.eval import KEYBOARD_STAGES

    _, _, _, root, _ = smoke_run
    with open(root / "run" / "training_data.json") as f:
        assert json.load(f)["data"] == os.path.abspath(root / "data" / "keyboard_32px_seed0")
    out = tmp_path / "open_loop.json"
    assert open_loop_main(["--checkpoint", str(root / "run"), "--json", str(out)]) == 0
    results = json.loads(out.read_text())
    assert results["stages"] == list(KEYBOARD_STAGES)  # the expert's demo has its three presses
    stages = results["position_cm"]["stages"]
    assert all(stages[name]["windows"] > 0 for name in KEYBOARD_STAGES if name != "hover_delete")
    assert results["position_cm"]["overall"]["windows"] == len(results["windows"])
    assert results["position_cm"]["overall"]["nn"] is None  # one episode, left out


def test_demonstrations_are_collected_once_and_then_reused(smoke_run, monkeypatch):
    args, _, _, root, _ = smoke_run
    data_dir = root / "data" / "keyboard_32px_seed0"
    with open(data_dir / "meta.json") as f:
        assert json.load(f)["succeeded"] >= train.SMOKE_EPISODES
    with np.load(data_dir / "episode_000.npz") as episode:
        assert episode["global"].shape[1:3] == (32, 32)

    import tfdp_jax.data.collect

    def collect_again(*_, **__):
        raise AssertionError("the cached demonstrations were collected again")

    monkeypatch.setattr(tfdp_jax.data.collect, "collect_demos", collect_again)
    assert train.task_dataset("keyboard", args.data_root, args.seed, 32,
                              train.SMOKE_EPISODES) == str(data_dir)


def test_bad_evaluation_seeds_fail_before_anything_runs(tmp_path, monkeypatch, capsys):
    import tfdp_jax.data.collect

    def no_collection(*_, **__):
        raise AssertionError("collected demonstrations despite unusable --eval-seeds")

    monkeypatch.setattr(tfdp_jax.data.collect, "collect_demos", no_collection)
    args = train.parse_args(["--task", "keyboard", "--preset", "smoke", "--eval-seeds", "0-x",
                             "--data-root", str(tmp_path / "data"), "--out", str(tmp_path / "run")])
    assert train.run(args) == (2, None)
    assert "error: --eval-seeds: seeds must be a count '24' (seeds 0-23)" in capsys.readouterr().err


def test_the_recorded_reset_key_reproduces_the_demonstrations_scene(smoke_run):
    """meta.json's reset_keys[0] resets the env to the scene episode_000 was recorded in: the same
    first global image and the same TCP position."""
    import jax

    from experiments.evaluate import demo_reset_keys
    from tfdp_jax.sim import make_env

    _, _, _, root, _ = smoke_run
    data_dir = str(root / "data" / "keyboard_32px_seed0")
    env = make_env("keyboard", image_size=32)
    observe = jax.jit(lambda key: env.observe(env.reset(key)))
    first = observe(demo_reset_keys(data_dir, [0])[0])
    with np.load(os.path.join(data_dir, "episode_000.npz")) as episode:
        np.testing.assert_array_equal(np.asarray(first["global"]), episode["global"][0])
        np.testing.assert_allclose(np.asarray(first["ee_pos"]), episode["ee_pos"][0], atol=1e-6)
    other = observe(jax.random.PRNGKey(12345))
    assert np.any(np.asarray(other["global"]) != np.asarray(first["global"]))  # scenes do differ


def test_demo_reset_keys_reject_unknown_episodes_and_foreign_data(smoke_run, tmp_path):
    from experiments.evaluate import demo_reset_keys

    _, _, _, root, _ = smoke_run
    data_dir = str(root / "data" / "keyboard_32px_seed0")
    with pytest.raises(ValueError, match=r"--eval-seeds index the demonstrations of .*: 0-0, got \[1\]"):
        demo_reset_keys(data_dir, [1])
    (tmp_path / "meta.json").write_text(json.dumps({"task": "keyboard"}))
    with pytest.raises(ValueError, match=r"meta.json: field 'reset_keys' is missing"):
        demo_reset_keys(str(tmp_path), [0])

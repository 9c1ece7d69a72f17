"""experiments.train's flags map onto the configurations as documented (no training here)."""

import os

import pytest

from experiments import train
from tfdp_jax.presets import PRESETS


def _configs(*flags):
    return train.build_configs(train.parse_args(["--task", "keyboard", *flags]))


def test_without_a_preset_the_cpu_gets_the_quick_one(capsys):
    args = train.parse_args(["--task", "keyboard"])
    assert args.preset == "quick"  # the tests run on JAX's CPU backend
    assert "preset 'quick' (JAX backend cpu" in capsys.readouterr().err


def test_recipe_flags_override_the_preset_and_nothing_else():
    policy, config = _configs("--preset", "paper", "--epochs", "150", "--batch-size", "256",
                              "--learning-rate", "3e-4", "--dtype", "bfloat16", "--crop-fraction",
                              "1.0", "--field-floor", "0.3", "--n-action-steps", "2")
    assert (policy.dtype, policy.crop_fraction, policy.rendering.focus_floor, policy.n_action_steps) == (
        "bfloat16", 1.0, 0.3, 2)
    assert (config.epochs, config.batch_size, config.learning_rate) == (150.0, 256, 3e-4)
    assert config.warmup_steps == 500 and policy.down_dims == (512, 1024, 2048)  # the paper's, kept
    assert policy.rendering.field_sigma == 8.0


def test_steps_replace_a_presets_epochs_and_cannot_be_given_with_them():
    _, config = _configs("--preset", "gpu", "--train-steps", "7")
    assert (config.num_steps, config.epochs) == (7, None)
    with pytest.raises(SystemExit):
        train.parse_args(["--task", "keyboard", "--train-steps", "7", "--epochs", "2"])
    # the same through --set (the gpu preset counts epochs, which would resolve num_steps away)
    _, config = _configs("--preset", "gpu", "--set", "train.num_steps=7")
    assert (config.num_steps, config.epochs) == (7, None) and config.for_frames(1000).num_steps == 7
    with pytest.raises(ValueError, match="num_steps or as epochs, not both"):
        _configs("--preset", "gpu", "--set", "train.num_steps=7", "train.epochs=2")


@pytest.mark.parametrize("flags, message", [
    (["--eval-epochs", "50,x"], "--eval-epochs must look like"),
    (["--eval-epochs", "0"], "--eval-epochs must be positive"),
    (["--eval-epochs", "50", "--eval-seeds", "none"], "--eval-epochs needs an evaluation"),
])
def test_a_bad_learning_curve_fails_before_anything_runs(flags, message, capsys, monkeypatch):
    import tfdp_jax.data.collect

    def no_collection(*_, **__):
        raise AssertionError("collection started despite a bad --eval-epochs")

    monkeypatch.setattr(tfdp_jax.data.collect, "collect_demos", no_collection)
    code, results = train.run(train.parse_args(["--task", "keyboard", "--preset", "smoke", *flags]))
    assert (code, results) == (2, None)
    assert message in capsys.readouterr().err


def test_a_cached_dataset_serves_only_the_same_task_configuration():
    config = {"press_depth": 0.025, "keyboard_center": [0.5, 0.0]}
    meta = {"succeeded": 30, "task_config": dict(config)}
    assert train.cache_mismatch(meta, 30, config) is None
    assert "holds 30 of the 31" in train.cache_mismatch(meta, 31, config)
    older = dict(meta, task_config=dict(config, press_depth=0.012))
    assert train.cache_mismatch(older, 30, config) == "the task configuration changed since: press_depth 0.012 -> 0.025"
    unrecorded = {"succeeded": 30}
    assert "does not record the task configuration" in train.cache_mismatch(unrecorded, 30, config)
    # a record from before a field existed holds that field's default, not the value asked for
    tilted, defaults = dict(config, global_camera_tilt_deg=45.0), dict(config, global_camera_tilt_deg=0.0)
    assert train.cache_mismatch(meta, 30, defaults, defaults) is None
    assert train.cache_mismatch(meta, 30, tilted, defaults) == (
        "the task configuration changed since: global_camera_tilt_deg 0.0 -> 45.0")
    newer = dict(defaults, edge_clearance=0.008)  # missing from the record and not defaulted
    assert train.cache_mismatch(meta, 30, newer, {"global_camera_tilt_deg": 0.0}) == (
        "the task configuration changed since: edge_clearance None -> 0.008")


def test_recollecting_into_a_folder_removes_the_older_collections_extra_episodes(tmp_path):
    from tfdp_jax.data.collect import remove_stale_episodes

    for name in ("episode_000.npz", "episode_001.npz", "episode_002.npz", "meta.json", "notes.txt"):
        (tmp_path / name).write_text("x")
    remove_stale_episodes(str(tmp_path), 2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode_000.npz", "episode_001.npz", "meta.json", "notes.txt"]


def test_the_gpu_preset_is_the_papers_networks_with_the_measured_recipe():
    policy, config = PRESETS["gpu"].policy, PRESETS["gpu"].train
    paper = PRESETS["paper"].policy
    assert (policy.trunk_widths, policy.down_dims, policy.num_train_steps) == (paper.trunk_widths, paper.down_dims, 100)
    assert (policy.sampler, policy.dtype, policy.crop_fraction, policy.rendering.focus_floor) == ("ddim", "bfloat16", 1.0, 0.3)
    assert (policy.horizon, policy.n_obs_steps, policy.n_action_steps) == (16, paper.n_obs_steps, 8)
    assert policy.prediction_horizon == 16 and paper.horizon == 8
    assert (config.batch_size, config.learning_rate, config.epochs, config.warmup_steps) == (256, 3e-4, 200.0, 500)


def test_set_reaches_any_field_of_both_halves_of_the_preset_together():
    policy, config = _configs("--preset", "quick", "--learning-rate", "1e-2", "--set",
                              "policy.horizon=12", "policy.n_action_steps=8", "train.learning_rate=3e-4",
                              "policy.rendering.focus_floor=0.5", "policy.down_dims=32,64,128",
                              "policy.clip_sample=false", "train.epochs=none", "--set", "train.seed=4")
    assert (policy.horizon, policy.n_action_steps, policy.down_dims, policy.clip_sample) == (
        12, 8, (32, 64, 128), False)
    assert policy.rendering.focus_floor == 0.5 and policy.rendering.field_sigma == 8.0
    assert (config.learning_rate, config.epochs, config.seed) == (3e-4, None, 4)  # --set comes last
    assert (policy.image_size, config.batch_size, config.num_steps) == (64, 8, 3000)  # quick's, kept
    # the run folder is named by the configuration --set made
    args = train.parse_args(["--task", "keyboard", "--preset", "quick", "--set", "policy.sampler=flow"])
    assert train.run_folder(args) == "runs/keyboard_tfdp_flow_seed0"


def test_the_help_gives_each_presets_real_run_length():
    text = " ".join(train.build_parser().format_help().split())
    gpu, paper, quick = PRESETS["gpu"].train, PRESETS["paper"].train, PRESETS["quick"].train
    assert gpu.epochs == 200 and paper.epochs == 150 and quick.epochs is None  # both kinds
    assert f"gpu {gpu.epochs:g} epochs" in text and f"paper {paper.epochs:g} epochs" in text
    assert f"quick {quick.num_steps} steps" in text


def test_the_task_only_flags_are_refused_with_data(capsys):
    assert train.parse_args(["--data", "d", "--preset", "smoke"]).data == "d"
    assert train.parse_args(["--data", "d", "--preset", "smoke", "--eval-seeds", "none"]).eval_seeds == "none"
    for flags, named in [(["--global-camera-tilt", "45"], "--global-camera-tilt"),
                         (["--eval-seeds", "0-3", "--image-size", "64"], "--image-size, --eval-seeds")]:
        with pytest.raises(SystemExit):
            train.parse_args(["--data", "d", "--preset", "smoke", *flags])
        assert f"{named} apply only with --task" in capsys.readouterr().err


def test_a_tilt_out_of_range_is_refused_before_anything_runs(capsys):
    with pytest.raises(SystemExit):
        train.parse_args(["--task", "keyboard", "--preset", "smoke", "--global-camera-tilt", "80"])
    assert "argument --global-camera-tilt: must be in [0, 75] degrees, got 80" in capsys.readouterr().err


@pytest.mark.parametrize("resume", [False, True])
def test_a_resumed_learning_curve_keeps_the_points_before_it(tmp_path, resume, capsys):
    """curve.json of a run cut off after its 50- and 100-epoch points (and a stale 150 one):
    resumed, the new 150-epoch point replaces the stale one and joins the two; a fresh run
    starts the curve afresh."""
    import json
    import types

    old = [{"epochs": e, "step": 10 * e, "success_rate": e / 300} for e in (50, 100, 150)]
    (tmp_path / "curve.json").write_text(json.dumps(old))
    options = train.EvalOptions(seeds=(0,), sampler=None, sample_steps=None, max_steps=None)
    snapshots = train.SnapshotEvaluation("keyboard", options, resume=resume)
    snapshots.evaluators[0] = lambda params, folder, **_: {
        "task": "keyboard", "variant": "tfdp", "sampler": "ddim", "sampler_steps": 10,
        "success": [True], "success_rate": 0.9, "failures": {},
        "files": {"results": f"{folder}/results.json"}}
    snapshots(150.0, None, types.SimpleNamespace(step=1500, ema_params=None), str(tmp_path), final=False)
    curve = json.loads((tmp_path / "curve.json").read_text())
    assert [p["step"] for p in curve] == ([500, 1000, 1500] if resume else [1500])
    assert curve[-1]["success_rate"] == 0.9 and curve[:-1] == (old[:2] if resume else [])


def test_the_final_evaluation_also_runs_disturbed_each_compiled_ahead_beside_training(tmp_path, monkeypatch):
    """With ``disturbed``, start() compiles the clean and each disturbed evaluation ahead, and the
    final snapshot writes each into its own folder at the same step; earlier snapshots stay clean."""
    import types

    from experiments import evaluate

    built, ahead, written = [], [], []

    class Recording:
        def __init__(self, policy, seeds, *, disturbance=0, **_):
            self.disturbance = disturbance
            built.append(disturbance)

        def compile_ahead(self, params):
            ahead.append(self.disturbance)

        def __call__(self, params, folder, **provenance):
            written.append((self.disturbance, folder, provenance["checkpoint_step"]))
            return {"task": "keyboard", "variant": "tfdp", "sampler": "ddim", "sampler_steps": 10,
                    "success": [True], "success_rate": 1.0, "failures": {},
                    "files": {"results": f"{folder}/results.json"}}

    monkeypatch.setattr(evaluate, "PolicyEvaluator", Recording)
    run, clean, disturbed = (str(tmp_path / name) for name in ("run", "clean", "disturbed_1"))
    os.makedirs(run)
    options = train.EvalOptions(seeds=(0,), out=clean, disturbed=((1, disturbed),))
    snapshots = train.SnapshotEvaluation("keyboard", options)
    policy = types.SimpleNamespace(config=types.SimpleNamespace(sampler="ddim"))
    snapshots.start(policy, types.SimpleNamespace(ema_params=None), run)
    assert built == [0, 1] and ahead == [0, 1]
    state = types.SimpleNamespace(ema_params=None)
    snapshots(50.0, policy, types.SimpleNamespace(step=500, **vars(state)), run, final=False)
    snapshots(150.0, policy, types.SimpleNamespace(step=1500, **vars(state)), run, final=True)
    assert written == [(0, f"{run}/curve/epoch_50", 500), (0, clean, 1500), (1, disturbed, 1500)]
    assert built == [0, 1]  # one compiled program per level, reused

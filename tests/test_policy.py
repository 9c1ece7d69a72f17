"""Configuration, normaliser, each variant's inputs, predict_action, and the online runner.

The runner is checked against the loader: replaying a demonstration online must give exactly the
open-loop trace views and observation windows the policy was trained on.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tfdp_jax.data import load_dataset, render_episode_views, window_indices
from tfdp_jax.data.synthetic import write_synthetic_dataset
from tfdp_jax.presets import PRESETS
from tfdp_jax.policy import (PAPER, SEED_AXES, SMOKE, VARIANT_STREAMS, Normalizer, Policy,
                             PolicyConfig, Runner)

IMAGE_STREAMS = ("global", "side", "wrist", "trace", "focused_global")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = write_synthetic_dataset(str(tmp_path_factory.mktemp("data")), (10, 7), 32, seed=5)
    return load_dataset(folder, SMOKE.rendering)


def test_paper_defaults_and_variant_windows():
    assert (PAPER.horizon, PAPER.n_obs_steps, PAPER.n_action_steps) == (8, 3, 4)
    assert PAPER.crop_size == (115, 115) and PAPER.sampler == "ddpm" and PAPER.num_train_steps == 100
    assert PAPER.down_dims == (512, 1024, 2048) and PAPER.rendering.focus_normalize == "max"
    histact = dataclasses.replace(PAPER, variant="dp_histact")
    assert histact.obs_steps == 8 and histact.prediction_horizon == 12  # 8 + 4 - 1 -> 12
    assert PAPER.obs_steps == 3 and PAPER.prediction_horizon == 8
    assert PAPER.rendering.sigma_pixels(64) == PAPER.rendering.sigma_pixels(128) / 2
    assert set(PRESETS) == {"paper", "gpu", "smoke", "quick"} and PRESETS["paper"].policy == PAPER
    assert PRESETS["smoke"].policy == SMOKE and PRESETS["smoke"].train.num_steps == 50
    assert PolicyConfig.from_json(SMOKE.to_json()) == SMOKE


@pytest.mark.parametrize("change", [{"variant": "tfdp_full"}, {"sampler": "ddpx"},
                                    {"horizon": 5}, {"crop_fraction": 0.0}, {"dtype": "float16"},
                                    {"unet_conv_impl": "cudnn"}])
def test_bad_configurations_are_rejected(change):
    with pytest.raises(ValueError, match=next(iter(change))):
        dataclasses.replace(PAPER, **change)


def test_the_default_convolutions_are_matmuls_on_the_cpu_and_an_explicit_choice_is_kept():
    assert jax.default_backend() == "cpu"
    assert PAPER.unet_conv_impl == "auto" and PAPER.conv_impl == "matmul"
    for impl in ("xla", "matmul"):
        assert dataclasses.replace(PAPER, unet_conv_impl=impl).conv_impl == impl


def test_normalizer_maps_the_fitted_range_to_minus_one_one():
    action = np.array([[0.0, 5.0, 1.0, 0.0], [2.0, 7.0, 1.0, 1.0], [1.0, 6.0, 1.0, 0.5]], np.float32)
    ee_pos = action[:, :3] * 3.0
    normalizer = Normalizer.fit(action, ee_pos)
    got = np.asarray(normalizer.normalize_action(action))
    expected = np.array([[-1, -1, 0, -1], [1, 1, 0, 1], [0, 0, 0, 0]], np.float32)  # grip in [0, 1]
    np.testing.assert_allclose(got, expected, atol=1e-6)  # constant column 2 -> 0
    np.testing.assert_allclose(normalizer.unnormalize_action(got), action, atol=1e-6)
    np.testing.assert_allclose(normalizer.normalize_ee_pos(ee_pos)[:, :2], expected[:, :2], atol=1e-6)
    again = Normalizer.from_json(normalizer.to_json())
    np.testing.assert_array_equal(again.action_high, normalizer.action_high)


def _window(dataset, t, obs_steps):
    obs, _ = window_indices(dataset, jnp.asarray(t), obs_steps, obs_steps)
    window = {s: dataset.images[s][obs][None, :, :29, :29] for s in IMAGE_STREAMS}
    window["ee_pos"] = dataset.ee_pos[obs][None]
    return window


@pytest.mark.parametrize("variant", list(VARIANT_STREAMS))
def test_each_variant_encodes_exactly_its_streams(dataset, variant):
    policy = Policy.for_dataset(dataclasses.replace(SMOKE, variant=variant), dataset)
    params = policy.init(jax.random.PRNGKey(0))
    encode = jax.jit(policy.encode)
    window = _window(dataset, 5, policy.config.obs_steps)
    base = np.asarray(encode(params, window))
    expected = set(VARIANT_STREAMS[variant]) | {"ee_pos"}
    for name in IMAGE_STREAMS + ("ee_pos",):
        changed = dict(window)
        changed[name] = (255 - window[name]) if name != "ee_pos" else window[name] + 0.05
        moved = not np.allclose(np.asarray(encode(params, changed)), base, atol=1e-6)
        assert moved == (name in expected), (variant, name)


def test_ee_pos_history_moves_trace_variants_but_not_dp(dataset):
    """Two demos identical from frame 4 on, with different end-effector paths before it."""
    t, start = 7, 0
    camera = dataset.camera(0)
    ee_pos = dataset.ee_pos[start:start + 10]
    other = ee_pos.at[:4].add(jnp.array([0.08, -0.05, 0.0]))
    images = dataset.images["global"][start:start + 10]
    windows = {}  # the two demos' observation windows at t, the same for every variant
    for name, path in (("a", ee_pos), ("b", other)):
        trace, focused = render_episode_views(camera, path, images, SMOKE.rendering)
        obs = slice(t - 2, t + 1)
        window = {"global": images[obs], "side": dataset.images["side"][obs],
                  "wrist": dataset.images["wrist"][obs], "trace": trace[obs],
                  "focused_global": focused[obs], "ee_pos": path[obs]}
        windows[name] = {k: (v[None, :, :29, :29] if v.ndim == 4 else v[None]) for k, v in window.items()}
    features = {}
    for variant in ("dp", "tfdp_trace", "tfdp"):
        policy = Policy.for_dataset(dataclasses.replace(SMOKE, variant=variant), dataset)
        params = policy.init(jax.random.PRNGKey(1))
        encode = jax.jit(policy.encode)  # the program of test_each_variant_encodes_exactly_its_streams
        for name, window in windows.items():
            features[variant, name] = np.asarray(encode(params, window))
    np.testing.assert_array_equal(features["dp", "a"], features["dp", "b"])
    for variant in ("tfdp_trace", "tfdp"):
        assert not np.allclose(features[variant, "a"], features[variant, "b"], atol=1e-6)


@pytest.fixture(scope="module")
def tfdp_runner(dataset):
    policy = Policy.for_dataset(SMOKE, dataset)
    return Runner(policy=policy, params=policy.init(jax.random.PRNGKey(2)))


def test_predict_action_returns_a_chunk_in_world_units(dataset, tfdp_runner):
    policy, params = tfdp_runner.policy, tfdp_runner.params
    obs = {s: dataset.images[s][:3] for s in policy.config.streams}
    obs["ee_pos"] = dataset.ee_pos[:3]
    actions = np.asarray(jax.jit(policy.predict_action)(params, obs, jax.random.PRNGKey(3)))
    assert actions.shape == (policy.config.n_action_steps, 4)
    low, high = np.asarray(dataset.action).min(0), np.asarray(dataset.action).max(0)
    # x0 is clipped to [-1, 1], so actions lie in the fitted range (to float rounding).
    assert np.all(actions >= low - 1e-5) and np.all(actions <= high + 1e-5)


def test_runner_replays_a_demo_with_the_loaders_views_and_windows(dataset, tfdp_runner):
    """Online (trace buffer + incremental field), vmapped over two seeds, vs the offline loader."""
    runner, cfg = tfdp_runner, tfdp_runner.policy.config
    length = 10
    step = jax.jit(jax.vmap(Runner.step, in_axes=(None, SEED_AXES, None, 0), out_axes=(0, SEED_AXES)))
    state = jax.vmap(lambda _: runner.init(dataset.camera(0), max_trace_len=16),
                     out_axes=SEED_AXES, axis_size=2)(jnp.arange(2))
    keys = jax.random.split(jax.random.PRNGKey(4), (length, 2))
    chunks = []
    for t in range(length):
        obs = {s: dataset.images[s][t] for s in ("global", "side", "wrist")}
        obs["ee_pos"] = dataset.ee_pos[t]
        action, state = step(runner, state, obs, keys[t])
        obs_idx, _ = window_indices(dataset, jnp.asarray(t), cfg.obs_steps, cfg.obs_steps)
        for seed in range(2):
            for stream in cfg.streams:
                np.testing.assert_array_equal(state.window[stream][seed],
                                              dataset.images[stream][obs_idx], err_msg=f"{stream} t={t}")
            np.testing.assert_array_equal(state.window["ee_pos"][seed], dataset.ee_pos[obs_idx])
        np.testing.assert_array_equal(action, state.actions[:, t % cfg.n_action_steps])
        chunks.append(np.asarray(state.actions))
    # Re-planning every n_action_steps = 4 steps: the chunk changes only at t = 4 and t = 8.
    changed = [t for t in range(1, length) if not np.array_equal(chunks[t], chunks[t - 1])]
    assert changed == [4, 8]
    assert int(state.trace_count[0]) == length and not bool(state.trace_valid[0, length:].any())

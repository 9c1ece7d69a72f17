"""The open-loop diagnostic: stages read off demonstrations, the executed slice's error, baselines.

References: synthetic keyboard trajectories whose stages are known by construction (piecewise
linear, and minimum-jerk with jittered timing like the expert's); a stand-in policy that returns
the demonstration's own executed actions plus a known offset (so its error is the offset's norm);
the hold and nearest-window baselines recomputed with NumPy loops; a direct ``predict_action``
call on a window indexed by hand; for the denoising error, an epsilon network that knows the
demonstration's chunk up to a known offset (its x0 error is the offset, its epsilon error
abar / (1 - abar) times the offset's normalised square).
"""

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from experiments.open_loop import main as open_loop_main
from tfdp_jax.data import load_dataset
from tfdp_jax.data.synthetic import write_synthetic_dataset
from tfdp_jax.eval.denoising import denoising_errors
from tfdp_jax.eval.nearest import nearest_window_actions, trajectories_of
from tfdp_jax.eval.open_loop import executed_frames, grip_error, position_error, predict_windows, summarize
from tfdp_jax.eval.stages import KEYBOARD_STAGES, StageError, keyboard_stages
from tfdp_jax.policy import SMOKE, Policy
from tfdp_jax.training import TrainConfig, checkpoint_manager, create_train_state, record_training_data
from tfdp_jax.training import save_state, write_run_files

HOME, H_SPACE, H_DELETE = (np.array([0.31, 0.0, 0.49]), np.array([0.44, -0.016, 0.095]),
                           np.array([0.51, -0.139, 0.1]))  # like the expert's (metres)
PRESS_Z = 0.024
CONFIG = dataclasses.replace(SMOKE, sampler="ddim", num_inference_steps=2)
LENGTHS = (12, 9, 7)


# ------------------------------------------------------------------------------------------ stages
def _keyboard_script(press_z=PRESS_Z):
    """(waypoint, steps, stage) segments of the keyboard expert's structure."""
    def down(h):
        return np.array([h[0], h[1], press_z])

    stage = KEYBOARD_STAGES.index
    return [(H_SPACE, 20, stage("approach")), (H_SPACE, 3, stage("approach")),
            (down(H_SPACE), 5, stage("press_space_1")), (down(H_SPACE), 3, stage("press_space_1")),
            (H_SPACE, 5, stage("press_space_1")), (H_SPACE, 8, stage("hover_1")),
            (H_DELETE, 10, stage("to_delete")), (H_DELETE, 3, stage("to_delete")),
            (down(H_DELETE), 5, stage("press_delete")), (down(H_DELETE), 3, stage("press_delete")),
            (H_DELETE, 5, stage("press_delete")), (H_DELETE, 2, stage("hover_delete")),
            (H_SPACE, 10, stage("back_to_space")), (H_SPACE, 3, stage("back_to_space")),
            (down(H_SPACE), 5, stage("press_space_2")), (down(H_SPACE), 3, stage("press_space_2")),
            (H_SPACE, 5, stage("press_space_2")), (H_SPACE, 7, stage("hover_2")),
            (HOME, 20, stage("home")), (HOME, 5, stage("home"))]


def _linear(script):
    """Constant-velocity segments: frame k of a segment is (k + 1) / n of the way; labels known."""
    points, labels, previous = [], [], HOME
    for target, steps, stage in script:
        for k in range(steps):
            points.append(previous + (k + 1) / steps * (target - previous))
            labels.append(stage)
        previous = target
    return np.array(points), np.array(labels)


def test_stages_of_a_piecewise_linear_keyboard_demo_are_the_scripted_ones():
    points, truth = _linear(_keyboard_script())
    action = np.concatenate([points, np.ones((len(points), 1))], axis=1)
    np.testing.assert_array_equal(keyboard_stages(action), truth)


def test_stages_of_minimum_jerk_demos_with_jittered_timing_match_away_from_boundaries():
    rng = np.random.default_rng(0)
    script = _keyboard_script()
    for _ in range(5):
        steps = np.array([s for _, s, _ in script]) * rng.uniform(0.8, 1.2, len(script))
        ends = np.cumsum(steps)
        waypoints = np.stack([HOME] + [w for w, _, _ in script])
        tau = np.arange(int(ends[-1])) + 1.0  # the expert's action at step t is its pose at t + 1
        segment = np.minimum(np.searchsorted(ends, tau, side="right"), len(script) - 1)
        start = np.concatenate([[0.0], ends[:-1]])[segment]
        s = np.clip((tau - start) / steps[segment], 0, 1)
        m = s ** 3 * (10 - 15 * s + 6 * s ** 2)
        points = waypoints[segment] + m[:, None] * (waypoints[segment + 1] - waypoints[segment])
        truth = np.array([script[k][2] for k in segment])
        labels = keyboard_stages(points)
        # a minimum-jerk segment moves less than ``STILL`` per step for up to ~1.5 steps at its
        # ends (the 0.5 m way home: 10 s^3 x 0.5 m < 1 mm for s < 0.06 of 23 steps)
        far = np.min(np.abs(tau[:, None] - np.concatenate([[0.0], ends])[None]), axis=1) > 2.0
        np.testing.assert_array_equal(labels[far], truth[far])
        assert np.all(np.diff(labels) >= 0)


def test_a_demo_without_three_presses_is_rejected():
    points, _ = _linear(_keyboard_script()[:12] + [(HOME, 20, 0)])
    with pytest.raises(StageError, match="found 2"):
        keyboard_stages(points)


# ------------------------------------------------------------------------------------ the windows
@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return write_synthetic_dataset(str(tmp_path_factory.mktemp("data")), LENGTHS, 32, seed=3)


@pytest.fixture(scope="module")
def dataset(data_dir):
    return load_dataset(data_dir, CONFIG.rendering)


def _executed_numpy(t, end, n_action):
    return [min(t + k, end - 1) for k in range(n_action)]


def _observed_numpy(t, start, n_obs):
    return [max(t - n_obs + 1 + k, start) for k in range(n_obs)]


@struct.dataclass
class OffsetOracle:
    """Returns the demonstration's executed actions plus ``offset``, found from the window's last
    ee_pos; adds 1e3 x any deviation of the window (ee_pos and images) from the expected one."""

    ee_pos: jax.Array
    action: jax.Array
    start: jax.Array
    end: jax.Array
    images: dict
    offset: jax.Array
    config: object = struct.field(pytree_node=False)

    def predict_action(self, params, obs, rng):
        cfg = self.config
        assert set(obs) == set(cfg.streams) | {"ee_pos"}
        t = jnp.argmin(jnp.linalg.norm(self.ee_pos - obs["ee_pos"][-1], axis=1))
        observed = jnp.maximum(t - cfg.obs_steps + 1 + jnp.arange(cfg.obs_steps), self.start[t])
        deviation = jnp.abs(self.ee_pos[observed] - obs["ee_pos"]).sum()
        for stream in cfg.streams:
            deviation += jnp.abs(self.images[stream][observed].astype(jnp.float32)
                                 - obs[stream].astype(jnp.float32)).sum()
        executed = jnp.minimum(t + jnp.arange(cfg.n_action_steps), self.end[t] - 1)
        return self.action[executed] + self.offset + 1e3 * deviation


def test_a_policy_off_by_a_known_offset_has_that_error_in_every_window(dataset):
    offset = jnp.array([0.03, -0.04, 0.0, 0.25])
    config = CONFIG
    oracle = OffsetOracle(dataset.ee_pos, dataset.action, dataset.episode_start, dataset.episode_end,
                          dataset.images, offset, config)
    frames = np.arange(dataset.num_frames)
    predicted = predict_windows(oracle, None, dataset, frames, jax.random.PRNGKey(0), batch_size=4)
    target = np.asarray(dataset.action)[executed_frames(dataset, frames, config.obs_steps,
                                                        config.prediction_horizon, config.n_action_steps)]
    error = position_error(predicted, target)
    np.testing.assert_allclose(error, 0.05, atol=1e-6)
    np.testing.assert_allclose(grip_error(predicted, target), 0.25, atol=1e-6)
    labels = np.arange(len(frames)) % 2
    table = summarize({"policy": error, "none": None}, labels, ("even", "odd"))
    assert table["stages"]["even"]["windows"] == (len(frames) + 1) // 2
    assert table["overall"]["policy"]["mean"] == pytest.approx(5.0, abs=1e-4)
    assert table["stages"]["odd"]["policy"]["median"] == pytest.approx(5.0, abs=1e-4)
    assert table["overall"]["none"] is None


@pytest.fixture(scope="module")
def initialised(dataset):
    """(policy, TrainState) of the smoke networks fitted to the synthetic data (untrained)."""
    policy = Policy.for_dataset(CONFIG, dataset)
    return policy, create_train_state(policy, TrainConfig(batch_size=2, num_steps=1))


def test_batched_windows_equal_predict_action_on_windows_indexed_by_hand(dataset, initialised):
    policy, state = initialised
    params = state.ema_params
    frames = np.array([0, 5, 12, 13, 20])  # episode starts (clipped windows) and an episode's end
    rng = jax.random.PRNGKey(7)
    batched = predict_windows(policy, params, dataset, frames, rng, batch_size=3)
    keys = jax.random.split(rng, len(frames))
    start = np.asarray(dataset.episode_start)
    single = jax.jit(policy.predict_action)
    for i in (0, 2, 4):
        t = frames[i]
        observed = _observed_numpy(t, start[t], CONFIG.obs_steps)
        obs = {s: np.asarray(dataset.images[s])[observed] for s in CONFIG.streams}
        obs["ee_pos"] = np.asarray(dataset.ee_pos)[observed]
        np.testing.assert_allclose(batched[i], single(params, obs, keys[i]), atol=1e-5)


def _nearest_numpy(query_data, frames, train_data, n_obs, n_action, exclude_own):
    """Brute force: the executed slice of the training frame with the nearest ee_pos window."""
    q_pos, q_start = np.asarray(query_data.ee_pos), np.asarray(query_data.episode_start)
    t_pos, t_start = np.asarray(train_data.ee_pos), np.asarray(train_data.episode_start)
    t_end, t_action = np.asarray(train_data.episode_end), np.asarray(train_data.action)
    out = []
    for t in frames:
        f = q_pos[_observed_numpy(t, q_start[t], n_obs)]
        best, best_d = None, np.inf
        for j in range(len(t_pos)):
            if exclude_own and t_start[j] == q_start[t]:
                continue
            d = np.sum((t_pos[_observed_numpy(j, t_start[j], n_obs)] - f) ** 2)
            if d < best_d:
                best, best_d = j, d
        out.append(t_action[_executed_numpy(best, t_end[best], n_action)])
    return np.array(out)


@struct.dataclass
class NoisedChunkOracle:
    """An epsilon network that knows the demonstration: its condition is the window's own action
    chunk plus ``offset`` (world units; the window found from its last ee_pos), normalised, plus
    1e3 x any deviation of its images from the centre crop cut in NumPy, and it returns the
    epsilon that maps x_k back onto that chunk. So x0_hat = chunk + offset at every k."""

    ee_pos: jax.Array
    action: jax.Array
    start: jax.Array
    end: jax.Array
    centre_crops: dict
    normalizer: object
    sampler: object
    offset: jax.Array
    config: object = struct.field(pytree_node=False)

    def condition(self, params, window):
        cfg = self.config
        t = jnp.argmin(jnp.linalg.norm(self.ee_pos - window["ee_pos"][0, -1], axis=1))
        observed = jnp.maximum(t - cfg.obs_steps + 1 + jnp.arange(cfg.obs_steps), self.start[t])
        deviation = sum(jnp.abs(self.centre_crops[s][observed].astype(jnp.float32)
                                - window[s][0].astype(jnp.float32)).sum() for s in cfg.streams)
        chunk = jnp.clip(t - cfg.obs_steps + 1 + jnp.arange(cfg.prediction_horizon), self.start[t],
                         self.end[t] - 1)
        x0 = self.normalizer.normalize_action(self.action[chunk] + self.offset) + 1e3 * deviation
        return x0[None]

    def denoiser(self, params, conditioning):
        def denoise(x_k, k):
            abar = self.sampler.schedule.alphas_cumprod[k][:, None, None]
            return (x_k - jnp.sqrt(abar) * conditioning) / jnp.sqrt(1.0 - abar)
        return denoise


def test_the_denoising_error_of_a_network_off_by_a_known_offset(dataset):
    config = CONFIG  # crop 0.9: the centre crop differs from the full image
    policy = Policy.for_dataset(config, dataset)
    h, w = config.crop_size
    top, left = (config.image_size - h) // 2, (config.image_size - w) // 2
    centre = {s: jnp.asarray(np.asarray(dataset.images[s])[:, top:top + h, left:left + w])
              for s in config.streams}
    offset = np.array([0.02, 0.0, -0.015, 0.1], np.float32)
    oracle = NoisedChunkOracle(dataset.ee_pos, dataset.action, dataset.episode_start,
                               dataset.episode_end, centre, policy.normalizer, policy.sampler,
                               jnp.asarray(offset), config)
    frames = np.arange(dataset.num_frames)
    steps = [0, 7, config.num_train_steps - 1]
    mse, x0 = denoising_errors(oracle, None, dataset, frames, steps, jax.random.PRNGKey(3), batch_size=5)
    target = np.asarray(dataset.action)[executed_frames(dataset, frames, config.obs_steps,
                                                        config.prediction_horizon, config.n_action_steps)]
    assert mse.shape == (len(frames), 3) and x0.shape == target.shape[:1] + (3,) + target.shape[1:]
    # x0_hat is the chunk + offset, clipped to the normaliser's range as the sampler clips
    low, high = np.asarray(policy.normalizer.action_low), np.asarray(policy.normalizer.action_high)
    assert config.clip_sample
    expected = np.clip(target + offset, low, high)
    for i in range(len(steps)):  # float32: x_k / sqrt(abar_k) with abar_(K-1) ~ 6e-6 costs ~0.03 mm
        np.testing.assert_allclose(x0[:, i], expected, atol=1e-4)
    unclipped = (expected == target + offset).all(axis=(1, 2))
    assert unclipped.any() and not unclipped.all()  # both cases are covered
    np.testing.assert_allclose(position_error(x0[unclipped, 1], target[unclipped]), 0.025, atol=2e-5)
    # eps_hat - eps = -sqrt(abar / (1 - abar)) * (the offset, normalised: 2 offset / (high - low))
    offset_normalised = 2 * offset / (high - low)
    abar = np.asarray(policy.sampler.schedule.alphas_cumprod, np.float64)[steps]
    np.testing.assert_allclose(mse, np.broadcast_to(abar / (1 - abar) * np.mean(offset_normalised ** 2),
                                                    mse.shape), rtol=2e-3)
    # training's random crops are not the centre ones: the deviation pins every estimate at the
    # top of the range
    _, x0_random = denoising_errors(oracle, None, dataset, frames, steps[:1], jax.random.PRNGKey(3),
                                    random_crop_images=True, batch_size=5)
    np.testing.assert_allclose(x0_random[:, 0], np.broadcast_to(high, x0_random[:, 0].shape), rtol=1e-6)
    with pytest.raises(ValueError, match=f"0-{config.num_train_steps - 1}"):
        denoising_errors(oracle, None, dataset, frames, [config.num_train_steps], jax.random.PRNGKey(0))
    flow = Policy.for_dataset(dataclasses.replace(config, sampler="flow"), dataset)
    with pytest.raises(ValueError, match="epsilon"):
        denoising_errors(flow, None, dataset, frames, [0], jax.random.PRNGKey(0))


def test_nearest_window_baseline_equals_a_brute_force_search(dataset):
    cfg = CONFIG
    window = (cfg.obs_steps, cfg.prediction_horizon, cfg.n_action_steps)
    frames = np.arange(dataset.num_frames)
    leave_out = nearest_window_actions(dataset, dataset, frames, *window, leave_episode_out=True)
    reference = _nearest_numpy(dataset, frames, dataset, cfg.obs_steps, cfg.n_action_steps, True)
    np.testing.assert_allclose(leave_out, reference, atol=1e-6)
    # held-out data identical to the training data: every window finds itself
    itself = nearest_window_actions(dataset, dataset, frames, *window)
    target = np.asarray(dataset.action)[executed_frames(dataset, frames, *window)]
    np.testing.assert_allclose(itself, target)
    # a single training episode left out leaves nothing
    one = trajectories_of([np.asarray(dataset.ee_pos)[:12]], [np.asarray(dataset.action)[:12]])
    assert nearest_window_actions(one, one, np.arange(12), *window, leave_episode_out=True) is None


def test_nearest_window_with_time_prefers_the_same_time_in_another_episode():
    # two episodes that stand still at the same place: only time tells their frames apart
    ee_pos = [np.zeros((6, 3)), np.zeros((6, 3))]
    action = [np.arange(6.0)[:, None] * np.ones((1, 4)), 10 + np.arange(6.0)[:, None] * np.ones((1, 4))]
    data = trajectories_of(ee_pos, action)
    frames = np.arange(6)  # the first episode's frames
    chosen = nearest_window_actions(data, data, frames, 2, 4, 1, time_weight=0.01,
                                    leave_episode_out=True)
    np.testing.assert_allclose(chosen[:, 0, 0], 10 + np.arange(6.0))


# ------------------------------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, initialised):
    run = str(tmp_path_factory.mktemp("run"))
    policy, state = initialised
    config = TrainConfig(batch_size=2, num_steps=1)
    write_run_files(run, policy, config)
    save_state(checkpoint_manager(run, config), state)
    return run


def test_the_cli_needs_data_when_the_run_records_none(run_dir, capsys):
    assert open_loop_main(["--checkpoint", run_dir]) == 2
    assert "--data is required" in capsys.readouterr().err


def test_the_cli_reports_the_hold_and_nearest_baselines_on_the_training_data(run_dir, data_dir, dataset,
                                                                           tmp_path, capsys):
    run = str(tmp_path / "run")
    shutil.copytree(run_dir, run)
    record_training_data(run, data_dir)
    out = tmp_path / "open_loop.json"
    assert open_loop_main(["--checkpoint", run, "--episodes", "0,2", "--batch-size", "3",
                           "--denoising-steps", "0,9", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "overall" in printed and "hold" in printed
    results = json.loads(out.read_text())
    cfg = CONFIG
    frames = np.concatenate([np.arange(0, 12), np.arange(21, 28)])
    assert [w["frame"] for w in results["windows"]] == list(range(12)) + list(range(7))
    assert [e["file"] for e in results["episodes"]] == ["episode_000.npz", "episode_002.npz"]
    ee_pos, action = np.asarray(dataset.ee_pos, np.float64), np.asarray(dataset.action, np.float64)
    end = np.asarray(dataset.episode_end)
    hold = [100 * np.mean([np.linalg.norm(ee_pos[t] - action[k, :3])
                           for k in _executed_numpy(t, end[t], cfg.n_action_steps)]) for t in frames]
    np.testing.assert_allclose([w["hold_cm"] for w in results["windows"]], hold, rtol=1e-5)
    nn = _nearest_numpy(dataset, frames, dataset, cfg.obs_steps, cfg.n_action_steps, True)
    nn_cm = 100 * np.linalg.norm(nn[..., :3] - action[[_executed_numpy(t, end[t], cfg.n_action_steps)
                                                       for t in frames]][..., :3], axis=-1).mean(-1)
    np.testing.assert_allclose([w["nn_cm"] for w in results["windows"]], nn_cm, rtol=1e-5)
    assert results["leave_episode_out"] and results["stages"] == []
    assert results["position_cm"]["overall"]["hold"]["mean"] == pytest.approx(np.mean(hold), rel=1e-5)
    assert results["grip"] is not None  # the synthetic grip closes half-way
    assert all(np.isfinite(w["policy_cm"]) for w in results["windows"])
    for crop in ("centre", "training"):  # the smoke preset crops, so both are measured
        assert [row["step"] for row in results["denoising"][crop]] == [0, 9]
        assert all(np.isfinite(row["x0_cm"]) and row["epsilon_mse"] > 0 for row in results["denoising"][crop])
    assert "one-step denoising error" in printed


def test_the_cli_rejects_data_of_another_image_size(run_dir, tmp_path, capsys):
    other = write_synthetic_dataset(str(tmp_path / "other"), (5,), 16)
    assert open_loop_main(["--checkpoint", run_dir, "--data", other]) == 2
    assert f"--data {other}: images are 16 x 16" in capsys.readouterr().err

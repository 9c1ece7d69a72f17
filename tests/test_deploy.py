"""The robot-side policy (``tfdp_jax.deploy``): a run folder and a calibration file in, actions out.

Reference: ``Runner.step`` (tested against the offline loader in ``test_policy``) fed by hand with
what the import would have made of the robot's frames: NumPy block means for the integer
downsampling (and the importer's own ``resize_image`` for a factor of 1.5), K rescaled by hand
with pixel centres at integers, the grip mapped by hand.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tfdp_jax.data import EpisodeFormatError
from tfdp_jax.data.importers import resize_image
from tfdp_jax.deploy import RobotPolicy
from tfdp_jax.policy import SMOKE, Normalizer, Policy, Runner
from tfdp_jax.trace import Camera
from tfdp_jax.training import (TrainConfig, checkpoint_manager, create_train_state, save_state,
                               write_run_files)

SIZE = SMOKE.image_size  # 32: the policy's images
GLOBAL, SIDE, WRIST = 2 * SIZE, 3 * SIZE, 3 * SIZE // 2  # the robot's frames, square
# A camera 1 m above (0.5, 0, 0) looking straight down, image x along -y, image y along -x.
T_CW = np.array([[0.0, -1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.5], [0.0, 0.0, -1.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
K_GLOBAL = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 31.5], [0.0, 0.0, 1.0]])  # at 64 x 64
# At 32 x 32 (scale 1/2, u -> (u + 1/2) / 2 - 1/2): f = 30, c = 15.5.
K_POLICY = np.array([[30.0, 0.0, 15.5], [0.0, 30.0, 15.5], [0.0, 0.0, 1.0]])
GRIP = (-1.0, 1.0)
MAX_STEPS = 5
SEED = 3
LOW, HIGH = np.array([0.35, -0.15, 0.05, 0.0], np.float32), np.array([0.65, 0.15, 0.3, 1.0], np.float32)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A run folder of the smoke TF-DP at its initial parameters, a calibration file, the policy
    loaded from both, and the EMA parameters the checkpoint holds."""
    root = tmp_path_factory.mktemp("deploy")
    normalizer = Normalizer(action_low=LOW, action_high=HIGH, ee_pos_low=LOW[:3], ee_pos_high=HIGH[:3])
    policy = Policy(normalizer=normalizer, config=SMOKE, action_dim=4)
    config = TrainConfig(batch_size=2, num_steps=1)
    state = create_train_state(policy, config)
    write_run_files(str(root / "run"), policy, config)
    save_state(checkpoint_manager(str(root / "run"), config), state)
    calibration = root / "camera.json"
    calibration.write_text(json.dumps({"K": K_GLOBAL.tolist(), "T_cw": T_CW.tolist(),
                                       "image_size": [GLOBAL, GLOBAL]}))
    robot = RobotPolicy.load(str(root / "run"), str(calibration), grip_range=GRIP, max_steps=MAX_STEPS,
                             seed=SEED, frame_sizes={"side": (SIDE, SIDE), "wrist": (WRIST, WRIST)})
    return robot, policy, state.ema_params, root


def _block_mean(frame: np.ndarray, factor: int) -> np.ndarray:
    h, w, c = frame.shape
    blocks = frame.reshape(h // factor, factor, w // factor, factor, c).astype(np.float64)
    return np.rint(blocks.mean(axis=(1, 3))).astype(np.uint8)


def _robot_frames(t: int) -> tuple[dict, np.ndarray]:
    rng = np.random.default_rng(t)
    frames = {"global": rng.integers(0, 256, (GLOBAL, GLOBAL, 3), np.uint8),
              "side": rng.integers(0, 256, (SIDE, SIDE, 3), np.uint8),
              "wrist": rng.integers(0, 256, (WRIST, WRIST, 3), np.uint8)}
    return frames, np.array([0.45 + 0.02 * t, -0.05 + 0.01 * t, 0.25], np.float32)


def test_the_robot_policy_acts_as_the_runner_on_the_imported_view_of_its_frames(run):
    robot, policy, params, _ = run
    np.testing.assert_allclose(robot.camera.K, K_POLICY, atol=1e-6)
    np.testing.assert_allclose(robot.camera.T_cw, T_CW, atol=1e-6)
    assert robot.checkpoint_step == 0 and robot.compile_seconds > 0
    camera = Camera(K=jnp.asarray(K_POLICY, jnp.float32), T_cw=jnp.asarray(T_CW, jnp.float32),
                    height=SIZE, width=SIZE)
    runner = Runner(policy, params)
    step = jax.jit(Runner.step)
    root_key = jax.random.PRNGKey(SEED)
    for episode in range(2):
        robot.reset()
        state = runner.init(camera, MAX_STEPS)
        steps = MAX_STEPS + 1 if episode == 0 else 1
        for t in range(steps):
            frames, ee_pos = _robot_frames(t)
            obs = {"global": _block_mean(frames["global"], 2), "side": _block_mean(frames["side"], 3),
                   "wrist": resize_image(frames["wrist"], SIZE, SIZE), "ee_pos": ee_pos}
            key = jax.random.fold_in(jax.random.fold_in(root_key, episode), t)
            expected, state = step(runner, state, obs, key)
            expected = np.array(expected)
            expected[3] = GRIP[0] + expected[3] * (GRIP[1] - GRIP[0])
            if t == MAX_STEPS:  # the trace buffer is full: said once
                with pytest.warns(UserWarning, match="max_steps = 5"):
                    action = robot.act(frames, ee_pos)
            else:
                action = robot.act(frames, ee_pos)
            assert action.shape == (4,) and action.dtype == np.float32
            np.testing.assert_allclose(action, expected, rtol=1e-5, atol=1e-6, err_msg=f"{episode=} {t=}")
    # the grip lies in the source's range, not the policy's [0, 1]
    assert GRIP[0] - 1e-6 <= action[3] <= GRIP[1] + 1e-6


def test_bad_frames_and_positions_are_named(run):
    robot, _, _, _ = run
    fresh = RobotPolicy(**{**robot.__dict__, "_state": None})
    frames, ee_pos = _robot_frames(0)
    with pytest.raises(RuntimeError, match=r"reset\(\)"):
        fresh.act(frames, ee_pos)
    robot.reset()
    with pytest.raises(ValueError, match="'wrist' is missing"):
        robot.act({"global": frames["global"], "side": frames["side"]}, ee_pos)
    with pytest.raises(ValueError, match=r"'global' must be uint8\[64, 64, 3\] \(RGB, 64 x 64 pixels "
                                         r"\(the calibration's image_size\)\), got uint8\[64, 32, 3\]"):
        robot.act({**frames, "global": frames["global"][:, :SIZE]}, ee_pos)
    with pytest.raises(ValueError, match=r"'side' must be uint8\[96, 96, 3\] \(RGB, 96 x 96 pixels\), "
                                         r"got float32\[96, 96, 3\]"):
        robot.act({**frames, "side": frames["side"].astype(np.float32)}, ee_pos)
    with pytest.raises(ValueError, match="ee_pos must be 3 finite numbers"):
        robot.act(frames, np.array([0.5, np.nan, 0.2]))
    with pytest.raises(ValueError, match="ee_pos must be 3 finite numbers"):
        robot.act(frames, np.zeros(4))


def test_a_bad_calibration_or_run_folder_is_named_before_anything_compiles(run, tmp_path):
    _, _, _, root = run
    bad = tmp_path / "camera.json"
    bad.write_text(json.dumps({"K": K_GLOBAL.tolist(), "T_cw": (T_CW * np.array([1, 1, -1, 1])[:, None]).tolist(),
                               "image_size": [GLOBAL, GLOBAL]}))
    with pytest.raises(EpisodeFormatError, match=f"{bad}.*T_cw"):
        RobotPolicy.load(str(root / "run"), str(bad))
    with pytest.raises(ValueError, match="not a training run folder"):
        RobotPolicy.load(str(tmp_path), str(root / "camera.json"))
    with pytest.raises(ValueError, match="grip range"):
        RobotPolicy.load(str(root / "run"), str(root / "camera.json"), grip_range=(1.0, 1.0))
    with pytest.raises(ValueError, match="'top' is not one of 'side', 'wrist'"):
        RobotPolicy.load(str(root / "run"), str(root / "camera.json"), frame_sizes={"top": (64, 64)})
    with pytest.raises(ValueError, match=r"frame_sizes\['wrist'\] must be \(width, height\)"):
        RobotPolicy.load(str(root / "run"), str(root / "camera.json"), frame_sizes={"wrist": (64,)})

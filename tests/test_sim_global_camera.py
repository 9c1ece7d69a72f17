"""The global camera's tilt (``EnvConfig.global_camera_tilt_deg``): its pose against the orbit
written out by hand, what a key press becomes in its image against a NumPy pinhole, and that the
option travels from the demonstrations' ``meta.json`` to the run's evaluations."""

import types

import mujoco
import numpy as np
import pytest

from tfdp_jax.sim import make_env, scene_options
from tfdp_jax.sim.demos import config_record
from tfdp_jax.sim.robot import scene
from tfdp_jax.sim.tasks.keyboard import KEY_REST_TOP, KeyboardConfig
from tfdp_jax.trace import Camera, project

TARGET = np.array([0.43, 0.0, 0.0])
# the camera centre, 1.1 m from the target: straight above it, and 45 degrees towards +x
EXPECTED_CENTRE = {0.0: np.array([0.43, 0.0, 1.1]),
                   45.0: np.array([0.43 + 1.1 * np.sqrt(0.5), 0.0, 1.1 * np.sqrt(0.5)])}
CAMERA_XML_DIGITS = 1e-5  # the MJCF text writes camera poses to 6 significant digits


def _global_camera(tilt):
    """(centre [3], rotation camera -> world [3, 3], fovy) of the global camera at the home pose."""
    model = scene.build_model(global_camera_spec=scene.global_camera(tilt))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = model.camera("global").id
    return data.cam_xpos[cam].copy(), data.cam_xmat[cam].reshape(3, 3).copy(), float(model.cam_fovy[cam])


@pytest.mark.parametrize("tilt", [0.0, 45.0])
def test_the_global_camera_orbits_its_target_at_the_same_distance(tilt):
    centre, rotation, fovy = _global_camera(tilt)
    np.testing.assert_allclose(centre, EXPECTED_CENTRE[tilt], atol=CAMERA_XML_DIGITS)
    view = (TARGET - centre) / np.linalg.norm(TARGET - centre)
    np.testing.assert_allclose(-rotation[:, 2], view, atol=CAMERA_XML_DIGITS)  # MuJoCo cameras look along -z
    assert fovy == 45.0


def _pinhole_stroke(centre, size, fovy, top, bottom):
    """Pixels between the images of two points for a pinhole at ``centre`` looking at TARGET,
    written from scratch: f = (size / 2) / tan(fovy / 2); any orthonormal image axes will do (a
    rotation in the image plane keeps lengths)."""
    forward = (TARGET - centre) / np.linalg.norm(TARGET - centre)
    right = np.cross(forward, [1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    focal = size / 2 / np.tan(np.deg2rad(fovy) / 2)

    def pixel(point):
        d = point - centre
        return focal * np.array([d @ right, d @ down]) / (d @ forward)

    return float(np.linalg.norm(pixel(top) - pixel(bottom)))


def test_a_press_is_a_point_seen_straight_down_and_a_stroke_seen_tilted():
    """The 6 cm from the hover to the space bar's top: under a pixel straight down (the trace image
    cannot show it), several pixels at 45 degrees; the package's projection agrees with the
    pinhole written out here."""
    key = np.array([0.46, 0.0, KEY_REST_TOP])
    top, bottom = key + [0.0, 0.0, 0.06], key
    strokes = {}
    for tilt in (0.0, 45.0):
        centre, rotation, fovy = _global_camera(tilt)
        camera = Camera.from_mujoco(centre, rotation.reshape(9), fovy, 128, 128)
        uv = np.asarray(project(camera, np.stack([top, bottom]))[0])
        strokes[tilt] = float(np.linalg.norm(uv[0] - uv[1]))
        assert strokes[tilt] == pytest.approx(_pinhole_stroke(centre, 128, fovy, top, bottom), abs=1e-3)
    assert strokes[0.0] < 0.5 and strokes[45.0] > 5.0


def test_a_tilt_out_of_range_is_refused_naming_the_option():
    with pytest.raises(ValueError, match=r"global_camera_tilt_deg must be in \[0, 75\] degrees, got 80"):
        make_env("keyboard", image_size=16, global_camera_tilt_deg=80.0)


def test_scene_options_come_from_the_demonstrations_record():
    tilted = config_record(KeyboardConfig(global_camera_tilt_deg=45.0))
    assert scene_options(tilted) == {"global_camera_tilt_deg": 45.0}
    before_the_option = {k: v for k, v in tilted.items() if k != "global_camera_tilt_deg"}
    assert scene_options(before_the_option) == {}


def test_a_run_records_its_scene_and_is_evaluated_with_it(tmp_path):
    from experiments.evaluate import PolicyEvaluator
    from tfdp_jax.training import record_training_data, recorded_scene

    run = str(tmp_path / "run")
    record_training_data(run, str(tmp_path / "data"), "keyboard", {"global_camera_tilt_deg": 45.0})
    assert recorded_scene(run) == {"global_camera_tilt_deg": 45.0}
    record_training_data(str(tmp_path / "plain"), str(tmp_path / "data"), "keyboard")
    assert recorded_scene(str(tmp_path / "plain")) == {}
    policy = types.SimpleNamespace(config=types.SimpleNamespace(image_size=16))
    evaluator = PolicyEvaluator(policy, [0], task="keyboard", scene=recorded_scene(run))
    centre = evaluator.env.mj_model.cam_pos[evaluator.env.mj_model.camera("global").id]
    np.testing.assert_allclose(centre, EXPECTED_CENTRE[45.0], atol=CAMERA_XML_DIGITS)


def test_collect_takes_the_tilt_and_refuses_one_out_of_range(capsys):
    from experiments import collect

    assert collect.parse_args(["--task", "keyboard", "--global-camera-tilt", "45"]).global_camera_tilt == 45.0
    assert collect.parse_args(["--task", "keyboard"]).global_camera_tilt == 0.0
    with pytest.raises(SystemExit):
        collect.parse_args(["--task", "keyboard", "--global-camera-tilt", "-5"])
    assert "argument --global-camera-tilt: must be in [0, 75] degrees, got -5" in capsys.readouterr().err

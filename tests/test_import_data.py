"""experiments.import_data: LeRobot (v3.0 and v2.1), Diffusion Policy zarr and robomimic HDF5
datasets written here from known values, imported, checked against those values and trained with
``--preset smoke``; bad inputs are rejected naming the file and the field.

Every camera frame is a known 32x32 picture blown up to 64 rows x 96 columns by repeating each
pixel 2 x 3 times, so that area resampling back to 32x32 must give the picture exactly (up to the
video codec's rounding for the MP4s). The calibration's expected K at 32x32 and its rotation are
computed by hand below, not by the importer's functions.
"""

import json
import os

import jax
import numpy as np
import pytest

from experiments import import_data, train
from tfdp_jax.data import read_episode, read_meta
from tfdp_jax.data.importers import (Columns, parse_columns, read_calibration, rescale_intrinsics,
                                     resize_image, resize_image_jax, rodrigues)

LENGTHS = (8, 6)  # test_training's synthetic dataset: the smoke dp training step compiles once for both
SIZE = 32
ROWS, COLS = 2, 3  # source frames are SIZE*ROWS x SIZE*COLS
FPS = 10
CAMERAS = ("global", "side", "wrist")
K_SOURCE = [[80.0, 0.0, 47.5], [0.0, 80.0, 31.5], [0.0, 0.0, 1.0]]
# K at 32x32: x shrinks by 3, y by 2; u' = (u + 0.5) s - 0.5, so cx' = 48/3 - 0.5, cy' = 32/2 - 0.5.
K_EXPECTED = [[80.0 / 3, 0.0, 15.5], [0.0, 40.0, 15.5], [0.0, 0.0, 1.0]]
AXIS = np.array([1.0, 0.1, 0.0]) / np.linalg.norm([1.0, 0.1, 0.0])
ANGLE = 0.95 * np.pi
TVEC = [-0.02, 0.05, 1.1]
VIDEO_TOLERANCE = 3  # grey levels lost to the rgb <-> yuv444p conversion around lossless H.264


def _quaternion_rotation(axis, angle):
    """The rotation of a unit quaternion (w, x, y, z) = (cos a/2, sin a/2 axis): an independent
    route to the matrix Rodrigues' formula gives."""
    w, (x, y, z) = np.cos(angle / 2), np.sin(angle / 2) * np.asarray(axis)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _expected_T_cw():
    T = np.eye(4)
    T[:3, :3] = _quaternion_rotation(AXIS, ANGLE)
    T[:3, 3] = TVEC
    return T


def _truth():
    """Per episode: the 32x32 pictures of each camera, ee_pos, the 7-d state and action (grip in
    [-1, 1], -1 open) and the imported action (grip mapped onto [0, 1])."""
    rng = np.random.default_rng(0)
    episodes = []
    for e, length in enumerate(LENGTHS):
        t = np.arange(length)
        ee = np.stack([0.4 + 0.02 * t, 0.05 * np.sin(t + e), 0.2 - 0.01 * t], 1)
        grip = np.where(t >= length // 2, 1.0, -1.0)
        state = np.concatenate([ee, rng.normal(size=(length, 3)), grip[:, None]], 1)
        action = np.concatenate([ee + 0.01, rng.normal(size=(length, 3)), grip[:, None]], 1)
        pictures = {}
        for c, camera in enumerate(CAMERAS):
            images = np.zeros((length, SIZE, SIZE, 3), np.uint8)
            for k in range(length):
                images[k] = [40 + 25 * k, 60 + 40 * c, 30 + 90 * e]  # each frame its own colour
                r, q = 4 + 3 * k, 20 - 2 * k
                images[k, r:r + 4, q:q + 4] = [250, 250, 250]
            pictures[camera] = images
        episodes.append(dict(pictures=pictures, ee=ee.astype(np.float32), state=state.astype(np.float32),
                             action=action.astype(np.float32),
                             imported_action=np.concatenate([ee + 0.01, (grip[:, None] + 1) / 2], 1)))
    return episodes


TRUTH = _truth()


def _source_frames(pictures):
    return np.repeat(np.repeat(pictures, ROWS, axis=1), COLS, axis=2)


def _write_calibration(path, form="rvec", **override):
    calibration = {"K": K_SOURCE, "image_size": [SIZE * COLS, SIZE * ROWS]}
    if form == "rvec":
        calibration.update(rvec=(ANGLE * AXIS).tolist(), tvec=TVEC)
    else:
        calibration["T_cw"] = _expected_T_cw().tolist()
    calibration.update(override)
    with open(path, "w") as f:
        json.dump(calibration, f)
    return str(path)


# --- writers of the three formats -------------------------------------------------------------

def _write_mp4(path, frames):
    import av

    os.makedirs(os.path.dirname(path), exist_ok=True)
    with av.open(path, "w") as container:
        stream = container.add_stream("libx264", rate=FPS)
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt, stream.options = "yuv444p", {"crf": "0"}
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def _png(image):
    import av

    codec = av.CodecContext.create("png", "w")
    codec.width, codec.height, codec.pix_fmt = image.shape[1], image.shape[0], "rgb24"
    packets = codec.encode(av.VideoFrame.from_ndarray(image, format="rgb24")) + codec.encode()
    return b"".join(bytes(p) for p in packets)


def _frames_table(episodes, first_index=0, image_cameras=()):
    """The frames' parquet table; ``image_cameras`` are stored in it as PNG images."""
    import pyarrow as pa

    rows = [(e, k) for e in episodes for k in range(LENGTHS[e])]
    images = {LEROBOT_KEYS[camera]: [{"bytes": _png(_source_frames(TRUTH[e]["pictures"][camera])[k]), "path": None}
                                     for e, k in rows] for camera in image_cameras}
    return pa.table({
        **images,
        "observation.state": pa.array([TRUTH[e]["state"][k].tolist() for e, k in rows], pa.list_(pa.float32(), 7)),
        "action": pa.array([TRUTH[e]["action"][k].tolist() for e, k in rows], pa.list_(pa.float32())),
        "timestamp": pa.array([k / FPS for _, k in rows], pa.float32()),
        "frame_index": pa.array([k for _, k in rows], pa.int64()),
        "episode_index": pa.array([e for e, _ in rows], pa.int64()),
        "index": pa.array(range(first_index, first_index + len(rows)), pa.int64()),
    })


LEROBOT_KEYS = {camera: f"observation.images.{camera}" for camera in CAMERAS}


def _lerobot_info(version, data_path, video_path, image_cameras=()):
    height, width = SIZE * ROWS, SIZE * COLS
    features = {
        "observation.state": {"dtype": "float32", "shape": [7], "names": None},
        "action": {"dtype": "float32", "shape": [7], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    }
    for camera, key in LEROBOT_KEYS.items():
        # one camera describes itself channels-first: the reader must follow the names
        dtype = "image" if camera in image_cameras else "video"
        if camera == "side":
            features[key] = {"dtype": dtype, "shape": [3, height, width], "names": ["channels", "height", "width"]}
        else:
            features[key] = {"dtype": dtype, "shape": [height, width, 3], "names": ["height", "width", "channels"]}
    return {"codebase_version": version, "fps": FPS, "features": features, "data_path": data_path,
            "video_path": video_path, "chunks_size": 1000, "total_episodes": len(LENGTHS)}


def write_lerobot_v3(root):
    """One data file and one video per camera holding both episodes back to back."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    os.makedirs(root / "meta" / "episodes" / "chunk-000")
    os.makedirs(root / "data" / "chunk-000")
    info = _lerobot_info("v3.0", "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
                         "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
    (root / "meta" / "info.json").write_text(json.dumps(info))
    pq.write_table(_frames_table(range(len(LENGTHS))), root / "data" / "chunk-000" / "file-000.parquet")
    starts = np.concatenate([[0], np.cumsum(LENGTHS)[:-1]]) / FPS
    columns = {"episode_index": list(range(len(LENGTHS))), "length": list(LENGTHS),
               "data/chunk_index": [0] * len(LENGTHS), "data/file_index": [0] * len(LENGTHS)}
    for camera, key in LEROBOT_KEYS.items():
        _write_mp4(str(root / "videos" / key / "chunk-000" / "file-000.mp4"),
                   np.concatenate([_source_frames(t["pictures"][camera]) for t in TRUTH]))
        columns[f"videos/{key}/chunk_index"] = [0] * len(LENGTHS)
        columns[f"videos/{key}/file_index"] = [0] * len(LENGTHS)
        columns[f"videos/{key}/from_timestamp"] = starts.tolist()
        columns[f"videos/{key}/to_timestamp"] = (starts + np.array(LENGTHS) / FPS).tolist()
    pq.write_table(pa.table(columns), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    return str(root)


def write_lerobot_v21(root):
    """One parquet file and one video per camera for each episode; the wrist camera's frames are
    PNG images in the parquet files instead (dtype image)."""
    import pyarrow.parquet as pq

    info = _lerobot_info("v2.1", "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
                         "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
                         image_cameras=("wrist",))
    os.makedirs(root / "meta")
    os.makedirs(root / "data" / "chunk-000")
    (root / "meta" / "info.json").write_text(json.dumps(info))
    (root / "meta" / "episodes.jsonl").write_text("".join(
        json.dumps({"episode_index": e, "length": n}) + "\n" for e, n in enumerate(LENGTHS)))
    for e in range(len(LENGTHS)):
        pq.write_table(_frames_table([e], image_cameras=("wrist",)),
                       root / "data" / "chunk-000" / f"episode_{e:06d}.parquet")
        for camera, key in LEROBOT_KEYS.items():
            if camera == "wrist":
                continue
            _write_mp4(str(root / "videos" / "chunk-000" / key / f"episode_{e:06d}.mp4"),
                       _source_frames(TRUTH[e]["pictures"][camera]))
    return str(root)


def write_zarr(path):
    """Diffusion Policy's replay buffer, in zarr format 2 as Diffusion Policy writes it."""
    import zarr

    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    data = root.create_group("data")
    for c, camera in enumerate(CAMERAS):
        data.create_array(f"camera_{c}", data=np.concatenate(
            [_source_frames(t["pictures"][camera]) for t in TRUTH]), chunks=(1, SIZE * ROWS, SIZE * COLS, 3))
    data.create_array("robot_eef_pos", data=np.concatenate([t["state"][:, :3] for t in TRUTH]))
    data.create_array("action", data=np.concatenate([t["action"] for t in TRUTH]))
    root.create_group("meta").create_array("episode_ends", data=np.cumsum(LENGTHS).astype(np.int64))
    return str(path)


def write_robomimic(path, image_layout="hwc"):
    import h5py

    with h5py.File(path, "w") as f:
        for e, t in enumerate(TRUTH):
            demo = f.create_group(f"data/demo_{e}")
            demo["actions"] = t["action"]
            demo["obs/robot0_eef_pos"] = t["state"][:, :3]
            for camera in CAMERAS:
                frames = _source_frames(t["pictures"][camera])
                demo[f"obs/{camera}_image"] = frames if image_layout == "hwc" else frames.transpose(0, 3, 1, 2)
    return str(path)


FORMATS = {
    "lerobot_v3": ("lerobot", write_lerobot_v3, "dir", LEROBOT_KEYS, "observation.state[0:3]",
                   "action[0:3],action[6]"),
    "lerobot_v21": ("lerobot", write_lerobot_v21, "dir", LEROBOT_KEYS, "observation.state[0:3]",
                    "action[0:3],action[-1]"),
    "zarr": ("zarr", write_zarr, "replay.zarr", {c: f"camera_{i}" for i, c in enumerate(CAMERAS)},
             "robot_eef_pos", "action[:3],action[6]"),
    "robomimic": ("robomimic", write_robomimic, "demos.hdf5", {c: f"obs/{c}_image" for c in CAMERAS},
                  "obs/robot0_eef_pos", "actions[0:3],actions[6]"),
}


def _import_argv(name, source, out, calibration, **override):
    source_format, _, _, keys, ee_pos, action = FORMATS[name]
    flags = {"--from": source_format, "--out": out, "--calibration": calibration,
             "--global-key": keys["global"], "--side-key": keys["side"], "--wrist-key": keys["wrist"],
             "--ee-pos": ee_pos, "--action": action, "--grip-open": "-1", "--grip-closed": "1",
             "--image-size": str(SIZE)}
    flags.update(override)
    return [source] + [part for flag, value in flags.items() for part in (flag, value)]


@pytest.fixture(scope="module", params=sorted(FORMATS))
def imported(request, tmp_path_factory):
    name = request.param
    root = tmp_path_factory.mktemp(name)
    _, writer, target, _, _, _ = FORMATS[name]
    source = writer(root / "src" if target == "dir" else root / target)
    calibration = _write_calibration(root / "camera.json", "rvec" if name.startswith("lerobot") else "T_cw")
    out = str(root / "out")
    assert import_data.main(_import_argv(name, source, out, calibration)) == 0
    return name, out


def test_imported_episodes_hold_the_known_values(imported):
    name, out = imported
    for e, truth in enumerate(TRUTH):
        episode = read_episode(os.path.join(out, f"episode_{e:03d}.npz"))
        for camera in CAMERAS:
            video = name.startswith("lerobot") and not (name == "lerobot_v21" and camera == "wrist")
            tolerance = VIDEO_TOLERANCE if video else 0  # the PNGs are lossless
            assert episode[camera].shape == (LENGTHS[e], SIZE, SIZE, 3)
            error = np.abs(episode[camera].astype(int) - truth["pictures"][camera].astype(int))
            assert error.max() <= tolerance, (camera, error.max())
        np.testing.assert_allclose(episode["ee_pos"], truth["ee"], atol=1e-6)
        np.testing.assert_allclose(episode["action"], truth["imported_action"], atol=1e-6)
        np.testing.assert_allclose(episode["camera_K"], K_EXPECTED, rtol=1e-6)
        np.testing.assert_allclose(episode["camera_T_cw"], _expected_T_cw(), atol=1e-6)
    meta = read_meta(out)
    assert meta["image_size"] == [SIZE, SIZE] and meta["frames"] == list(LENGTHS)
    assert meta["action_layout"] == ["x", "y", "z", "grip"]
    assert meta["grip_range"] == {"open": -1.0, "closed": 1.0}
    assert meta["control_hz"] == (FPS if name.startswith("lerobot") else None)
    with open(os.path.join(out, "preview.png"), "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("imported", ["lerobot_v3", "zarr", "robomimic"], indirect=True)
def test_each_format_trains_with_the_smoke_preset(imported, tmp_path):
    """One training per format (LeRobot v2.1 goes through the same reader into the same shapes).
    The three datasets have the shapes of ``test_training``'s, so the programs compile once."""
    _, out = imported
    run = str(tmp_path / "run")
    assert train.main(["--data", out, "--preset", "smoke", "--variant", "dp", "--train-steps", "3",
                       "--out", run]) == 0
    with open(os.path.join(run, "metrics.jsonl")) as f:
        records = [json.loads(line) for line in f]
    assert records[-1]["step"] == 3 and all(np.isfinite(r["loss"]) for r in records)


# --- the pieces, against independent references ------------------------------------------------

def test_rodrigues_matches_the_quaternion_rotation_and_the_identity():
    rng = np.random.default_rng(1)
    for _ in range(5):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0, np.pi)
        np.testing.assert_allclose(rodrigues(angle * axis), _quaternion_rotation(axis, angle), atol=1e-12)
    np.testing.assert_array_equal(rodrigues([0.0, 0.0, 0.0]), np.eye(3))
    np.testing.assert_allclose(rodrigues([0.0, 0.0, np.pi / 2]), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_intrinsics_follow_the_resize_of_pixel_centres():
    np.testing.assert_allclose(rescale_intrinsics(K_SOURCE, (96, 64), (32, 32)), K_EXPECTED)
    np.testing.assert_allclose(rescale_intrinsics(K_SOURCE, (96, 64), (96, 64)), K_SOURCE)


def test_area_resize_averages_each_footprint():
    rng = np.random.default_rng(2)
    image = rng.integers(0, 256, (5, 10, 3)).astype(np.uint8)
    # 5 x 10 -> 3 x 4: a 15 x 20 common grid (each source pixel 3 x 2 cells), then blocks of 5 x 5
    fine = np.repeat(np.repeat(image.astype(float), 3, axis=0), 2, axis=1)
    expected = fine.reshape(3, 5, 4, 5, 3).mean(axis=(1, 3))
    np.testing.assert_array_equal(resize_image(image, 3, 4), np.rint(expected).astype(np.uint8))
    np.testing.assert_array_equal(resize_image(image, 5, 10), image)
    # the compiled twin, in float32: each mean is k / 25 for an integer k, never within 1/50 of a
    # tie, far beyond float32's rounding, so the levels are the same
    on_device = jax.jit(resize_image_jax, static_argnums=(1, 2))(image, 3, 4)
    np.testing.assert_array_equal(np.asarray(on_device), np.rint(expected).astype(np.uint8))


def test_column_specs():
    assert parse_columns("action[0:3],action[6]", "--action") == (
        Columns("action", 0, 3), Columns("action", 6, single=True))
    assert parse_columns("observation.state[-1], obs/eef", "--x") == (
        Columns("observation.state", -1, single=True), Columns("obs/eef"))
    assert parse_columns("a[:2]", "--x") == (Columns("a", None, 2),)
    with pytest.raises(ValueError, match=r"--ee-pos: cannot read 'state\[0:3' of"):
        parse_columns("state[0:3", "--ee-pos")
    with pytest.raises(ValueError, match=r"--ee-pos: cannot read 'state\[-\]'"):
        parse_columns("state[-]", "--ee-pos")
    with pytest.raises(ValueError, match=r"--action: empty selection in 'action\[\]'"):
        parse_columns("action[]", "--action")


# --- bad inputs ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def zarr_source(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    return root, write_zarr(root / "replay.zarr")


def _import_error(capsys, argv):
    assert import_data.main(argv) == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("override, message", [
    ({"T_cw": (_expected_T_cw() @ np.diag([1.1, 1.0, 1.0, 1.0])).tolist()}, "field 'T_cw' must be a rigid transform"),
    ({"T_cw": (np.diag([1.0, 1.0, -1.0, 1.0])).tolist()}, "field 'T_cw' must be a rigid transform"),
    ({"K": [[-80.0, 0.0, 47.5], [0.0, 80.0, 31.5], [0.0, 0.0, 1.0]]}, "field 'K' must have positive focal lengths"),
    ({"K": [[80.0, 0.0], [0.0, 80.0]]}, "field 'K' must have shape (3, 3), got (2, 2)"),
    ({"image_size": [96]}, "field 'image_size' must be [width, height]"),
    ({"image_size": [128, 64]}, "field 'image_size' is [128, 64]"),
    ({"rvec": [0.0, 0.0, 0.0], "tvec": [0.0, 0.0, 1.0]}, "either as field 'T_cw'"),
])
def test_a_bad_calibration_is_rejected_naming_the_file_and_field(zarr_source, capsys, override, message):
    root, source = zarr_source
    calibration = _write_calibration(root / "bad_camera.json", "T_cw", **override)
    err = _import_error(capsys, _import_argv("zarr", source, str(root / "out_cal"), calibration))
    assert "bad_camera.json" in err and message in err
    assert not os.path.exists(root / "out_cal" / "episode_000.npz")


def test_a_calibration_from_rvec_is_rigid_and_right_handed(tmp_path):
    calibration = read_calibration(_write_calibration(tmp_path / "c.json", "rvec"))
    np.testing.assert_allclose(calibration.T_cw, _expected_T_cw(), atol=1e-12)
    assert calibration.image_size == (96, 64)


@pytest.mark.parametrize("override, message", [
    ({"--global-key": "camera_9"}, f"replay.zarr episode 0 (frames 0:{LENGTHS[0]}): key 'camera_9' is missing; there are action, camera_0"),
    ({"--ee-pos": "robot_eef_pos[0:2]"}, "the ee-pos columns robot_eef_pos[0:2] must be 3 (x, y, z), got 2"),
    ({"--action": "action[0:3]"}, "the action columns action[0:3] must be 4 (x, y, z, grip), got 3"),
    ({"--action": "action[0:3],action[9]"}, "'action[9]' is out of range: the array has 7 columns"),
    ({"--grip-open": "0"}, "outside the grip range (open 0, closed 1); give the source's open and closed values"),
    ({"--side-key": "robot_eef_pos"}, f"key 'robot_eef_pos' must be images uint8[T, H, W, 3], got float32[{sum(LENGTHS)}, 3]"),
])
def test_a_bad_key_or_shape_is_rejected_naming_the_source_and_key(zarr_source, capsys, override, message):
    root, source = zarr_source
    calibration = _write_calibration(root / "camera.json", "T_cw")
    err = _import_error(capsys, _import_argv("zarr", source, str(root / "out_key"), calibration, **override))
    assert message in err, err


def test_channels_first_images_and_missing_lerobot_features_are_rejected(tmp_path, capsys):
    calibration = _write_calibration(tmp_path / "camera.json", "T_cw")
    source = write_robomimic(tmp_path / "chw.hdf5", image_layout="chw")
    err = _import_error(capsys, _import_argv("robomimic", source, str(tmp_path / "o1"), calibration))
    assert ("chw.hdf5 data/demo_0: key 'obs/global_image' must be images uint8[T, H, W, 3], got "
            f"uint8[{LENGTHS[0]}, 3, 64, 96]") in err
    lerobot = write_lerobot_v21(tmp_path / "lr")
    err = _import_error(capsys, _import_argv("lerobot_v21", lerobot, str(tmp_path / "o2"), calibration,
                                             **{"--wrist-key": "observation.images.hand"}))
    assert "meta/info.json: feature 'observation.images.hand' is missing; there are action," in err
    err = _import_error(capsys, _import_argv("lerobot_v21", lerobot, str(tmp_path / "o3"), calibration,
                                             **{"--ee-pos": "observation.images.global[0:3]"}))
    assert "feature 'observation.images.global' must be a per-frame vector, its dtype is 'video'" in err


def test_a_zipped_replay_buffer_reads_as_its_folder(zarr_source):
    import shutil

    from tfdp_jax.data.importers import read_zarr_buffer

    root, source = zarr_source
    zipped = shutil.make_archive(str(root / "zipped.zarr"), "zip", source)
    folder, archive = read_zarr_buffer(source), read_zarr_buffer(zipped)
    assert len(archive) == len(LENGTHS)
    np.testing.assert_array_equal(archive[1].vector("action"), folder[1].vector("action"))
    np.testing.assert_array_equal(archive[1].frames("camera_2", SIZE, SIZE), TRUTH[1]["pictures"]["wrist"])


def test_importing_into_a_folder_with_episodes_is_refused(zarr_source, tmp_path, capsys):
    root, source = zarr_source
    calibration = _write_calibration(tmp_path / "camera.json", "T_cw")
    out = str(tmp_path / "out")
    assert import_data.main(_import_argv("zarr", source, out, calibration, **{"--preview-episodes": "0"})) == 0
    capsys.readouterr()
    err = _import_error(capsys, _import_argv("zarr", source, out, calibration))
    assert "already holds episodes (episode_000.npz, ...); import into an empty folder" in err


"""Loading, validation, window sampling and the loader's open-loop trace views.

References are NumPy loops over the definitions: Diffusion Policy's edge padding, the paper's
pinhole projection and Gaussian-sum field, and plain point-to-segment distances.
"""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tfdp_jax.data import (EpisodeFormatError, TraceRendering, center_crop, crop_shape, load_dataset, random_crop,
                           random_crop_offsets, read_episode, read_meta, sample_windows, save_meta)
from tfdp_jax.data.synthetic import synthetic_episode, write_synthetic_dataset

LENGTHS = (12, 9)
SIZE = 32
RENDERING = TraceRendering()


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    return write_synthetic_dataset(str(tmp_path_factory.mktemp("data")), LENGTHS, SIZE, seed=3)


@pytest.fixture(scope="module")
def dataset(dataset_dir):
    return load_dataset(dataset_dir, RENDERING)


@pytest.fixture(scope="module")
def episodes(dataset_dir):
    return [dict(np.load(os.path.join(dataset_dir, f"episode_{i:03d}.npz"))) for i in range(len(LENGTHS))]


def test_episodes_are_concatenated_with_their_bounds(dataset, episodes):
    assert dataset.num_frames == sum(LENGTHS)
    np.testing.assert_array_equal(dataset.episode_bounds, [[0, 12], [12, 21]])
    np.testing.assert_array_equal(dataset.episode_start, [0] * 12 + [12] * 9)
    np.testing.assert_array_equal(dataset.episode_end, [12] * 12 + [21] * 9)
    for field in ("global", "side", "wrist"):
        np.testing.assert_array_equal(dataset.images[field],
                                      np.concatenate([e[field] for e in episodes]))
        assert dataset.images[field].dtype == np.uint8
    for field in ("trace", "focused_global"):
        assert dataset.images[field].shape == (21, SIZE, SIZE, 3)
        assert dataset.images[field].dtype == np.uint8
    np.testing.assert_array_equal(dataset.action, np.concatenate([e["action"] for e in episodes]))
    np.testing.assert_array_equal(dataset.camera_T_cw[1], episodes[1]["camera_T_cw"])


def _corrupt(episode, field, value):
    episode = dict(episode)
    episode[field] = value(episode[field]) if callable(value) else value
    return episode


def _bad_K(K):
    K = K.copy()
    K[1, 0] = 0.5
    return K


def _negative_focal(K):
    K = K.copy()
    K[0, 0] = -K[0, 0]
    return K


def _scaled_pose(T):
    T = T.copy()
    T[:3, :3] *= 2.0
    return T


def _nan_at_frame_2(x):
    x = x.copy()
    x[2, 1] = np.nan
    return x


@pytest.mark.parametrize("field, value, message", [
    ("ee_pos", _nan_at_frame_2, "NaN"),
    ("action", lambda a: a[:-1], "shape (5, *)"),
    ("side", lambda s: s.astype(np.float32), "uint8"),
    ("wrist", lambda w: w[:, :, :16], "shape (5, 32, 32, 3)"),
    ("ee_pos", lambda p: p[:, :2], "shape (5, 3)"),
    ("camera_K", _bad_K, "upper-triangular"),
    ("camera_K", _negative_focal, "positive focal"),
    ("camera_T_cw", _scaled_pose, "rigid"),
    ("camera_T_cw", lambda T: T[:3], "shape (4, 4)"),
])
def test_a_bad_field_is_rejected_naming_file_and_field(tmp_path, field, value, message):
    episode = _corrupt(synthetic_episode(np.random.default_rng(0), 5, SIZE), field, value)
    path = str(tmp_path / "episode_007.npz")
    np.savez(path, **episode)
    with pytest.raises(EpisodeFormatError) as error:
        read_episode(path)
    assert path in str(error.value) and f"'{field}'" in str(error.value)
    assert message in str(error.value)


def test_a_missing_field_is_rejected(tmp_path):
    episode = synthetic_episode(np.random.default_rng(0), 5, SIZE)
    del episode["action"]
    path = str(tmp_path / "episode_000.npz")
    np.savez(path, **episode)
    with pytest.raises(EpisodeFormatError, match="episode_000.npz: field 'action' is missing"):
        read_episode(path)


def test_inconsistent_image_sizes_and_meta_are_rejected(tmp_path):
    folder = write_synthetic_dataset(str(tmp_path / "a"), (4, 4), SIZE)
    np.savez(os.path.join(folder, "episode_001.npz"), **synthetic_episode(np.random.default_rng(1), 4, 16))
    with pytest.raises(EpisodeFormatError, match="episode_001.npz: field 'global'"):
        load_dataset(folder)
    folder = write_synthetic_dataset(str(tmp_path / "b"), (4,), SIZE)
    with open(os.path.join(folder, "meta.json"), "w") as f:
        json.dump({"image_size": 64}, f)
    with pytest.raises(EpisodeFormatError, match="meta.json: field 'image_size'"):
        load_dataset(folder)
    os.remove(os.path.join(folder, "meta.json"))
    with pytest.raises(EpisodeFormatError, match="meta.json: missing"):
        load_dataset(folder)


def _reference_window(t, bounds, n_obs, horizon):
    """Diffusion Policy's padding: repeat the first observation / the last action."""
    start, end = next((s, e) for s, e in bounds if s <= t < e)
    obs = [min(max(t - n_obs + 1 + k, start), end - 1) for k in range(n_obs)]
    act = [min(max(t - n_obs + 1 + k, start), end - 1) for k in range(horizon)]
    return obs, act


def test_meta_is_written_whole_or_not_at_all(tmp_path):
    meta = {"task": "t", "control_hz": 10, "action_layout": ["x", "y", "z", "grip"], "reset_keys": [[0, 1]]}
    save_meta(str(tmp_path), meta)
    assert json.loads((tmp_path / "meta.json").read_text()) == meta == read_meta(str(tmp_path))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["meta.json"]  # no temporary file left
    path = os.path.join(str(tmp_path), "meta.json")
    for bad, message in [([1, 2], "must hold a JSON object, got list"),
                         (dict(meta, control_hz=0), "field 'control_hz' must be a positive number, got 0"),
                         (dict(meta, control_hz="10"), "field 'control_hz' must be a positive number"),
                         (dict(meta, action_layout="xyz"), "field 'action_layout' must be a list of names"),
                         (dict(meta, seed=np.int64(3)), "int64 is not JSON serializable")]:
        with pytest.raises(EpisodeFormatError, match=message) as error:
            save_meta(str(tmp_path), bad)
        assert str(error.value).startswith(path)
        # the earlier meta.json is untouched and nothing else appeared
        assert read_meta(str(tmp_path)) == meta and sorted(p.name for p in tmp_path.iterdir()) == ["meta.json"]


def test_a_meta_file_written_by_hand_is_read_with_the_same_checks(tmp_path):
    (tmp_path / "meta.json").write_text(json.dumps({"control_hz": -5}))
    with pytest.raises(EpisodeFormatError, match=r"meta.json: field 'control_hz' must be a positive number, got -5"):
        read_meta(str(tmp_path))
    (tmp_path / "meta.json").write_text(json.dumps({"control_hz": None, "action_layout": ["x"]}))
    assert read_meta(str(tmp_path))["control_hz"] is None  # unknown rates (some imports) stay allowed


def test_sampled_windows_are_padded_dataset_windows_with_random_crops(dataset):
    n_obs, horizon, crop = 3, 8, (29, 29)
    batch = jax.jit(lambda d, k: sample_windows(d, k, n_obs, horizon, crop))(
        dataset, jax.random.split(jax.random.PRNGKey(0), 64))
    ee_pos, images = np.asarray(dataset.ee_pos), {k: np.asarray(v) for k, v in dataset.images.items()}
    seen_edges = 0
    for b in range(64):
        t = int(np.argmin(np.abs(ee_pos - np.asarray(batch["ee_pos"][b, -1])).sum(1)))
        obs, act = _reference_window(t, [(0, 12), (12, 21)], n_obs, horizon)
        seen_edges += obs[0] == obs[1] or act[-1] == act[-2]
        np.testing.assert_array_equal(batch["ee_pos"][b], ee_pos[obs])
        np.testing.assert_array_equal(batch["action"][b], np.asarray(dataset.action)[act])
        for stream, crops in batch.items():
            if stream in ("ee_pos", "action"):
                continue
            for k, frame in enumerate(obs):
                window = np.asarray(crops[b, k])
                assert window.shape == (29, 29, 3)
                assert any(np.array_equal(window, images[stream][frame, r:r + 29, c:c + 29])
                           for r in range(4) for c in range(4)), (stream, b, k)
    assert seen_edges > 0  # the padding was exercised


def _project(K, T_cw, points):
    camera = points @ T_cw[:3, :3].T.astype(np.float64) + T_cw[:3, 3]
    pixel = camera @ K.T.astype(np.float64)
    return pixel[:, :2] / pixel[:, 2:]


def _distance_to_polyline(pixel, uv):
    """min over segments (and the end points) of the Euclidean distance, in float64."""
    best = np.min(np.hypot(*(uv - pixel).T))
    for p, q in zip(uv[:-1], uv[1:]):
        e = q - p
        s = np.clip(np.dot(pixel - p, e) / max(np.dot(e, e), 1e-12), 0.0, 1.0)
        best = min(best, np.hypot(*(pixel - p - s * e)))
    return best


@pytest.mark.parametrize("episode, t", [(0, 0), (0, 7), (1, 8)])
def test_trace_views_are_the_papers_equations_of_the_history_so_far(dataset, episodes, episode, t):
    e = episodes[episode]
    frame = int(dataset.episode_bounds[episode, 0]) + t
    uv = _project(e["camera_K"], e["camera_T_cw"], e["ee_pos"][:t + 1].astype(np.float64))
    sigma = RENDERING.sigma_pixels(SIZE)
    field = np.zeros((SIZE, SIZE))
    for u_k, v_k in uv:
        for v in range(SIZE):
            for u in range(SIZE):
                field[v, u] += np.exp(-((u - u_k) ** 2 + (v - v_k) ** 2) / (2 * sigma ** 2))
    focused = np.round(e["global"][t] / 255.0 * (field / field.max())[..., None] * 255.0)
    got = np.asarray(dataset.images["focused_global"][frame]).astype(int)
    assert np.max(np.abs(got - focused)) <= 1

    trace = np.asarray(dataset.images["trace"][frame])
    for u, v in np.round(uv).astype(int):
        if 0 <= u < SIZE and 0 <= v < SIZE:
            assert trace[v, u, 0] >= 200  # every trace point lights its pixel
    far = [(v, u) for v in range(SIZE) for u in range(SIZE)
           if _distance_to_polyline(np.array([u, v], float), uv) > RENDERING.trace_thickness / 2 + 1]
    assert far and all(trace[v, u].max() == 0 for v, u in far)


# ----------------------------------------------------------------------------- crops


def test_random_crop_matches_numpy_slicing_at_its_offsets():
    images = np.arange(3 * 2 * 10 * 12 * 3, dtype=np.int32).reshape(3, 2, 10, 12, 3).astype(np.uint8)
    key = jax.random.key(5)
    offsets = np.asarray(random_crop_offsets(key, images.shape, 7, 9))
    crops = jax.jit(random_crop, static_argnums=(2, 3))(key, images, 7, 9)
    assert offsets.shape == (3, 2, 2) and crops.shape == (3, 2, 7, 9, 3) and crops.dtype == jnp.uint8
    for n in range(3):
        for t in range(2):
            r, c = offsets[n, t]
            np.testing.assert_array_equal(crops[n, t], images[n, t, r : r + 7, c : c + 9])
    assert len({tuple(o) for o in offsets.reshape(-1, 2)}) > 1  # per-image offsets


def test_random_crop_offsets_cover_the_valid_range():
    offsets = np.asarray(random_crop_offsets(jax.random.key(6), (4000, 10, 12, 3), 7, 9))
    assert set(offsets[:, 0]) == {0, 1, 2, 3} and set(offsets[:, 1]) == {0, 1, 2, 3}


def test_center_crop_and_crop_shape():
    images = np.random.default_rng(0).integers(0, 255, (2, 10, 13, 3)).astype(np.uint8)
    np.testing.assert_array_equal(center_crop(images, 7, 9), images[:, 1:8, 2:11])
    assert crop_shape(128, 128, 0.9) == (115, 115) and crop_shape(240, 320, 0.9) == (216, 288)
    with pytest.raises(ValueError, match="crop"):
        center_crop(images, 11, 9)

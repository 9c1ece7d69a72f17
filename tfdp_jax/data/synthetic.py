"""A tiny synthetic dataset in the episode format, for tests, benchmarks and pipeline checks.

Each episode moves the end effector along an arc over a 0.6 m workspace, seen by a global camera
1.2 m above it looking down. The global image shows a bright square at the end effector's
projection on a noisy background; side and wrist images are noise whose brightness follows the
end effector's height and the episode's progress. Actions are the next position plus a grip that
closes half-way. It exercises every field and shape of the format, not any task.
"""

from __future__ import annotations

import os

import numpy as np

from tfdp_jax.data.episode import save_episode, save_meta


def synthetic_camera(image_size: int) -> tuple[np.ndarray, np.ndarray]:
    """(K, T_cw) of a camera at (0.5, 0, 1.2) looking straight down, 60 degrees vertical fov.

    Camera axes in world: x = (0, -1, 0), y = (-1, 0, 0) (down in the image), z = (0, 0, -1).
    """
    f = (image_size / 2.0) / np.tan(np.deg2rad(60.0) / 2.0)
    c = (image_size - 1) / 2.0
    K = np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]], np.float32)
    R_cw = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    eye = np.array([0.5, 0.0, 1.2])
    T_cw = np.eye(4)
    T_cw[:3, :3] = R_cw
    T_cw[:3, 3] = -R_cw @ eye
    return K, T_cw.astype(np.float32)


def synthetic_episode(rng: np.random.Generator, num_frames: int, image_size: int) -> dict:
    """One episode of the format with ``num_frames`` frames of ``image_size`` squared."""
    K, T_cw = synthetic_camera(image_size)
    phase = rng.uniform(0, 2 * np.pi)
    s = np.linspace(0.0, 1.0, num_frames + 1)
    angle = phase + np.pi * s
    path = np.stack([0.5 + 0.2 * np.cos(angle), 0.2 * np.sin(angle), 0.3 - 0.15 * s], axis=1)
    ee_pos = path[:-1].astype(np.float32)
    grip = (s[1:] > 0.5).astype(np.float32)[:, None]
    action = np.concatenate([path[1:], grip], axis=1).astype(np.float32)

    camera_points = ee_pos @ T_cw[:3, :3].T + T_cw[:3, 3]
    uv = camera_points @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    shape = (num_frames, image_size, image_size, 3)
    global_images = rng.integers(0, 60, shape, dtype=np.uint8)
    for t, (u, v) in enumerate(np.round(uv).astype(int)):
        global_images[t, max(v - 1, 0):v + 2, max(u - 1, 0):u + 2] = 255
    brightness = (40 + 400 * ee_pos[:, 2])[:, None, None, None]
    side = np.clip(rng.integers(0, 60, shape) + brightness, 0, 255).astype(np.uint8)
    progress = (200 * s[:-1])[:, None, None, None]
    wrist = np.clip(rng.integers(0, 60, shape) + progress, 0, 255).astype(np.uint8)
    return {"global": global_images, "side": side, "wrist": wrist, "ee_pos": ee_pos,
            "action": action, "camera_K": K, "camera_T_cw": T_cw}


def write_synthetic_dataset(directory: str, episode_lengths=(12, 9), image_size: int = 32,
                            seed: int = 0) -> str:
    """Writes ``episode_000.npz``... and ``meta.json`` into ``directory``; returns it."""
    os.makedirs(directory, exist_ok=True)
    rng = np.random.default_rng(seed)
    for i, length in enumerate(episode_lengths):
        save_episode(os.path.join(directory, f"episode_{i:03d}.npz"),
                     synthetic_episode(rng, length, image_size))
    meta = {"task": "synthetic", "control_hz": 10, "image_size": [image_size, image_size],
            "action_layout": ["x", "y", "z", "grip"], "seed": seed,
            "attempted": len(episode_lengths), "succeeded": len(episode_lengths)}
    save_meta(directory, meta)
    return directory

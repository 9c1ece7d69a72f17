"""Import a robot's recorded demonstrations into the episode format, with the global camera's
calibration, for ``experiments.train --data OUT``.

    python -m experiments.import_data --from lerobot|zarr|robomimic SRC --out OUT \
        --calibration CAMERA.json --global-key KEY --side-key KEY --wrist-key KEY \
        --ee-pos "observation.state[0:3]" --action "action[0:3],action[6]" \
        [--grip-open 0 --grip-closed 1] [--image-size 128] [--fps HZ] [--preview-episodes 3]

SRC is a LeRobot dataset folder (v2.x or v3.0), a Diffusion Policy zarr replay buffer (a folder or
.zip) or a robomimic .hdf5 file. Keys are the source's own names: LeRobot features
('observation.images.top'), zarr arrays under data/ ('camera_0'), paths inside a robomimic demo
('obs/agentview_image', 'actions'). --ee-pos and --action select columns (KEY, KEY[i], KEY[a:b],
comma-separated): 3 for the end-effector position in the base frame (metres), 4 for the absolute
target x, y, z and the grip. The grip is mapped from --grip-open and --grip-closed onto
[0, 1] (0 open, 1 closed). Writes OUT/episode_NNN.npz, OUT/meta.json and OUT/preview.png: the
global frames of the first episodes with the end-effector trace projected by the calibration
(skipped, with a message, where matplotlib is missing; the data is written first).
"""

import argparse
import os
import sys

from tfdp_jax.data import read_episode
from tfdp_jax.data.episode import episode_paths
from tfdp_jax.data.importers import (FieldMap, LeRobotDataset, import_episodes, parse_columns,
                                     read_calibration, read_robomimic, read_zarr_buffer,
                                     trace_preview)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, allow_abbrev=False,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--from", dest="source_format", required=True,
                        choices=("lerobot", "zarr", "robomimic"), help="the source's format")
    parser.add_argument("source", help="the dataset folder or file")
    parser.add_argument("--out", required=True, help="the dataset folder to write (empty or new)")
    parser.add_argument("--calibration", required=True, help="CAMERA.json of the global camera")
    parser.add_argument("--global-key", required=True, help="the global (calibrated) camera's key")
    parser.add_argument("--side-key", required=True, help="the side camera's key")
    parser.add_argument("--wrist-key", required=True, help="the wrist camera's key")
    parser.add_argument("--ee-pos", required=True, help="3 columns: end-effector x, y, z (base frame, m)")
    parser.add_argument("--action", required=True, help="4 columns: target x, y, z (base frame, m) and grip")
    parser.add_argument("--grip-open", type=float, default=0.0, help="the grip column's value for fully open")
    parser.add_argument("--grip-closed", type=float, default=1.0, help="the grip column's value for fully closed")
    parser.add_argument("--image-size", type=int, default=128, help="side of the square images written")
    parser.add_argument("--fps", type=float, default=None,
                        help="control rate in Hz recorded in meta.json (LeRobot: info.json's fps)")
    parser.add_argument("--preview-episodes", type=int, default=3, help="episodes on the preview sheet")
    return parser


def read_source(source_format: str, path: str):
    """(the source episodes, the recording's frame rate or None)."""
    if not os.path.exists(path):
        raise ValueError(f"{path}: no such file or folder")
    if source_format == "lerobot":
        dataset = LeRobotDataset(path)
        return dataset.episodes(), dataset.fps
    reader = read_zarr_buffer if source_format == "zarr" else read_robomimic
    return reader(path), None


def write_preview(out: str, count: int) -> None:
    """OUT/preview.png of the first ``count`` episodes; a message instead without matplotlib."""
    try:
        import matplotlib  # noqa: F401  (the viz extra)
    except ImportError:
        print("preview skipped: matplotlib is missing (pip install -e '.[viz]')", file=sys.stderr)
        return
    episodes = [read_episode(p) for p in episode_paths(out)[:count]]
    print(f"preview: {trace_preview(episodes, os.path.join(out, 'preview.png'))}")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        fields = FieldMap(args.global_key, args.side_key, args.wrist_key,
                          parse_columns(args.ee_pos, "--ee-pos"), parse_columns(args.action, "--action"),
                          (args.grip_open, args.grip_closed))
        calibration = read_calibration(args.calibration)
        episodes, fps = read_source(args.source_format, args.source)

        def progress(done, total):
            print(f"\rimported {done}/{total} episodes", end="", file=sys.stderr, flush=True)

        meta = import_episodes(
            episodes, args.out, fields, calibration, args.calibration, args.image_size,
            source=dict(format=args.source_format, path=os.path.abspath(args.source)),
            control_hz=args.fps or fps, progress=progress)
        print(file=sys.stderr)
    except ValueError as error:
        print(f"\nerror: {error}", file=sys.stderr)
        return 2
    print(f"wrote {meta['episodes']} episodes ({sum(meta['frames'])} frames, "
          f"{args.image_size}x{args.image_size}) to {args.out}")
    if args.preview_episodes > 0:
        write_preview(args.out, args.preview_episodes)
    return 0


if __name__ == "__main__":
    sys.exit(main())

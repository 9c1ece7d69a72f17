"""Atomic writes (``tfdp_jax.files``): the target holds its old contents or the new ones, never a
part, and a failed write leaves no temporary file behind."""

import errno
import json
import os

import numpy as np
import pytest

from tfdp_jax.files import atomic_open, atomic_path, save_figure, write_json, write_text


def test_write_json_replaces_the_file_and_reads_back(tmp_path):
    path = str(tmp_path / "results.json")
    write_json(path, {"success": [True, False]})
    write_json(path, {"success": [False], "rate": 0.0})
    with open(path) as f:
        assert json.load(f) == {"success": [False], "rate": 0.0}
    assert os.listdir(tmp_path) == ["results.json"]


def test_a_value_json_cannot_hold_leaves_the_old_file(tmp_path):
    path = str(tmp_path / "curve.json")
    write_text(path, "[1, 2]")
    with pytest.raises(TypeError, match="not JSON serializable"):
        write_json(path, {"array": np.zeros(3)})
    assert (tmp_path / "curve.json").read_text() == "[1, 2]"
    assert os.listdir(tmp_path) == ["curve.json"]


def test_a_crash_in_the_middle_of_a_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = str(tmp_path / "paths.npz")
    with atomic_open(path, "wb") as f:
        np.savez(f, steps=np.arange(3))

    class Crash(Exception):
        pass

    with pytest.raises(Crash):
        with atomic_open(path, "wb") as f:
            f.write(b"half a file")
            raise Crash
    with np.load(path) as data:
        np.testing.assert_array_equal(data["steps"], np.arange(3))
    assert os.listdir(tmp_path) == ["paths.npz"]


def test_only_write_modes_are_accepted(tmp_path):
    with pytest.raises(ValueError, match="mode must be 'w' or 'wb', got 'a'"):
        with atomic_open(str(tmp_path / "x"), "a"):
            pass


def test_a_writer_that_takes_a_file_name_gets_one_with_the_targets_extension(tmp_path):
    path = str(tmp_path / "rollout.gif")
    with atomic_path(path) as tmp:
        assert os.path.dirname(tmp) == str(tmp_path) and tmp.endswith(".gif") and tmp != path
        with open(tmp, "wb") as f:
            f.write(b"GIF89a")
    assert (tmp_path / "rollout.gif").read_bytes() == b"GIF89a"
    assert os.listdir(tmp_path) == ["rollout.gif"]


def test_a_disk_that_fills_up_while_a_figure_is_written_leaves_the_old_file(tmp_path, monkeypatch):
    """The PNG encoder writes part of the file and then fails (ENOSPC): matplotlib draws before it
    opens the file, so this is the moment a plain ``savefig`` would leave a truncated figure."""
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    path = str(tmp_path / "trajectories.png")
    figure, axis = plt.subplots()
    axis.plot([0, 1], [1, 0])
    assert save_figure(figure, path, dpi=50) == path
    before = (tmp_path / "trajectories.png").read_bytes()
    assert before[:8] == b"\x89PNG\r\n\x1a\n"

    def disk_full(image, fp, filename, *args):
        fp.write(b"\x89PNG half a figure")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setitem(Image.SAVE, "PNG", disk_full)
    with pytest.raises(OSError, match="No space left"):
        save_figure(figure, path, dpi=50)
    plt.close(figure)
    assert (tmp_path / "trajectories.png").read_bytes() == before
    assert os.listdir(tmp_path) == ["trajectories.png"]


def test_the_new_contents_reach_the_disk_before_the_rename_and_the_rename_after(tmp_path, monkeypatch):
    """What a power loss may not undo: the temporary file is flushed (fsync) while it holds the
    whole new contents, then renamed, then the folder holding the new name is flushed."""
    path = str(tmp_path / "results.json")
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        target = os.readlink(f"/proc/self/fd/{fd}")
        contents = open(target).read() if os.path.isfile(target) else None
        events.append(("fsync", target, contents))
        real_fsync(fd)

    def replace(src, dst):
        events.append(("replace", src, dst))
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    write_text(path, "new")
    tmp = events[0][1]
    assert os.path.dirname(tmp) == str(tmp_path) and tmp.endswith(".tmp.json")
    assert events == [("fsync", tmp, "new"), ("replace", tmp, path), ("fsync", str(tmp_path), None)]


def test_two_writers_of_one_target_at_once_do_not_share_a_temporary_file(tmp_path):
    path = str(tmp_path / "tables.md")
    with atomic_path(path) as first, atomic_path(path) as second:
        assert first != second
        for name, text in ((first, "first"), (second, "second")):
            with open(name, "w") as f:
                f.write(text)
    assert (tmp_path / "tables.md").read_text() == "first"  # the outer write, which ended last
    assert os.listdir(tmp_path) == ["tables.md"]

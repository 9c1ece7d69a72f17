"""Atomic writes (``tfdp_jax.files``): the target holds its old contents or the new ones, never a
part, and a failed write leaves no temporary file behind."""

import json
import os

import numpy as np
import pytest

from tfdp_jax.files import atomic_open, write_json, write_text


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

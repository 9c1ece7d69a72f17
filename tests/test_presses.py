"""experiments.presses: press attempts read from a TCP path built by hand, with known depths,
offsets in the keyboard's frame and descents."""

import json

import numpy as np
import pytest

from experiments import presses

TOP = 0.036
YAW = 0.1
CENTRES = np.array([[0.50, 0.00], [0.58, -0.115]])
HALF = np.array([[0.012, 0.06], [0.012, 0.02]])


def _world(centre, u, v):
    """The table-plane point at (u, v) in the keyboard's frame from a key's centre."""
    c, s = np.cos(YAW), np.sin(YAW)
    return centre + np.array([c * u - s * v, s * u + c * v])


def _path():
    """30 steps: hover 6 cm above key 0 at (5, 30) mm, descend 17 mm per step to 20 mm below the
    top, hold, rise; later a shallow dip 20 mm beside key 0's centre across the key (off it)."""
    z = np.full(30, TOP + 0.06)
    z[5:10] = TOP + 0.06 - 0.017 * np.arange(1, 6)  # 43, 26, 9 mm above, then 8 (and 25) mm below
    z[9:12] = TOP - 0.02  # the bottom (replaces the last descent step)
    z[12] = TOP + 0.03
    z[20:23] = TOP - 0.01
    xy = np.tile(_world(CENTRES[0], 0.005, 0.03), (30, 1))
    xy[18:25] = _world(CENTRES[0], 0.020, 0.0)
    return np.concatenate([xy, z[:, None]], axis=1)


def test_each_stretch_near_the_key_tops_is_one_attempt_measured_at_its_lowest_point():
    first, second = presses.press_attempts(_path(), 30, CENTRES, HALF, YAW, TOP)
    assert (first["start"], first["end"], first["key"]) == (7, 12, 0)  # 9 mm above is within 1 cm
    assert first["depth"] == pytest.approx(0.02)
    assert first["offset"] == pytest.approx([0.005, 0.03], abs=1e-9)
    assert first["on_key"]
    assert first["descent"] == pytest.approx(0.017)  # the 17 mm steps; the last one (-8 to -20 mm) is 12
    assert (second["start"], second["end"], second["key"]) == (20, 23, 0)
    assert second["depth"] == pytest.approx(0.01)
    assert second["offset"] == pytest.approx([0.02, 0.0], abs=1e-9)
    assert not second["on_key"]  # 20 mm across a key 12 mm half-deep


def test_steps_after_the_episode_ended_are_ignored():
    assert len(presses.press_attempts(_path(), 15, CENTRES, HALF, YAW, TOP)) == 1
    assert presses.press_attempts(_path(), 5, CENTRES, HALF, YAW, TOP) == []


def test_evaluations_from_demonstration_scenes_and_other_tasks_are_refused(tmp_path, capsys):
    (tmp_path / "results.json").write_text(json.dumps({"task": "keyboard", "demos": "data/kb"}))
    assert presses.main([str(tmp_path)]) == 2
    assert "evaluated from the scenes of data/kb" in capsys.readouterr().err
    (tmp_path / "results.json").write_text(json.dumps({"task": "drawers"}))
    assert presses.main([str(tmp_path)]) == 2
    assert "task 'drawers'; presses are the keyboard's" in capsys.readouterr().err

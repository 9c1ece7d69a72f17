"""Task stages read off a demonstration's own actions, for reporting errors per stage.

The keyboard expert (``tfdp_jax.sim.tasks.keyboard``) presses three times, space -> delete ->
space, every press to the same commanded depth, and dwells at the hover pose after each space
press. ``keyboard_stages`` recovers that structure from the commanded positions a_0..a_{T-1}
(xyz, metres) alone, so it applies to any demonstration of the task, sim or real:

    step_t   = |a_t - a_{t-1}|  (step_0 = 0)           a frame "moves" iff step_t > still
    presses  = the maximal runs of frames with  z_t < min_t z_t + press_band; exactly 3 required
    press i  = its run, extended back over the frames whose z fell by more than ``still``
               (the descent) and forward over the frames whose z rose by more than ``still``
               (the rise): [s_i, e_i)
    hover i  = [e_i, m_i), m_i the first frame >= e_i that moves (the dwell at the top of the
               rise; the expert leaves the delete key without dwelling, so that one is short or empty)

and the rest falls between them in order:

    approach [0, s_1)  press_space_1  hover_1 [e_1, m_1)  to_delete [m_1, s_2)  press_delete
    hover_delete [e_2, m_2)  back_to_space [m_2, s_3)  press_space_2  hover_2 [e_3, m_3)  home [m_3, T)

(the settling dwell above a key before its press belongs to the motion that reached it). Every
frame gets exactly one stage; a window's stage is that of its current frame.
"""

from __future__ import annotations

import numpy as np

KEYBOARD_STAGES = ("approach", "press_space_1", "hover_1", "to_delete", "press_delete",
                   "hover_delete", "back_to_space", "press_space_2", "hover_2", "home")
PRESS_BAND = 0.02
"""m: a press is within 2 cm of the deepest commanded z (the expert's stroke, from the hover 6 cm above the key to 2.5 cm below its top, is 8.5 cm)."""
STILL = 0.001
"""m per control step: a commanded position that changes by less than 1 mm does not move."""


class StageError(ValueError):
    """A demonstration does not show the structure a task's segmentation expects."""


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The maximal runs [start, end) of True in a bool[T]."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def keyboard_stages(action: np.ndarray, press_band: float = PRESS_BAND,
                    still: float = STILL) -> np.ndarray:
    """The stage of every frame of one keyboard demonstration (see the module docstring).

    Args:
      action: float[T, >= 3], the demonstrated actions; only x, y, z are used.
      press_band: metres above the deepest commanded z that count as pressing.
      still: metres per step below which the commanded position counts as still.

    Returns:
      int32[T], indices into ``KEYBOARD_STAGES``.

    Raises:
      StageError if the actions do not press exactly three times.
    """
    position = np.asarray(action, np.float64)[:, :3]
    z = position[:, 2]
    num_frames = len(z)
    presses = _runs(z < z.min() + press_band)
    if len(presses) != 3:
        raise StageError(f"expected 3 presses (runs of commanded z within {press_band} m of its "
                         f"minimum {z.min():.4f} m), found {len(presses)}")
    dz = np.diff(z)  # dz[t - 1] = z_t - z_{t-1}
    step = np.concatenate([[0.0], np.linalg.norm(np.diff(position, axis=0), axis=1)])
    labels = np.zeros(num_frames, np.int32)
    cursor = 0
    for i, (start, end) in enumerate(presses):
        while start - 1 > cursor and -dz[start - 2] > still:  # frame start - 1 fell
            start -= 1
        while end < num_frames and dz[end - 1] > still:  # frame end rose
            end += 1
        moves = np.flatnonzero(step[end:] > still)
        leave = end + int(moves[0]) if len(moves) else num_frames
        labels[cursor:start] = 3 * i  # approach / to_delete / back_to_space
        labels[start:end] = 3 * i + 1  # the press
        labels[end:leave] = 3 * i + 2  # the hover after it
        cursor = leave
    labels[cursor:] = len(KEYBOARD_STAGES) - 1  # home
    return labels


SEGMENTATIONS = {"keyboard": (KEYBOARD_STAGES, keyboard_stages)}
"""task -> (stage names, segmentation of one episode's actions)."""

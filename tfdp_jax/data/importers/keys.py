"""Which of a dataset's arrays, and which of their columns, make a field of the episode format.

A column spec is a comma-separated list of terms, each a key with an optional column selection:

    "observation.state[0:3]"           columns 0, 1, 2 of the (T, D) array observation.state
    "action[0:3],action[6]"            columns 0, 1, 2 and 6 of action, in that order
    "robot_eef_pos"                    every column of a (T, D) array (a (T,) array is one column)

Selections are Python's: ``[i]`` one column (negative counts from the end), ``[a:b]`` columns a to
b - 1 (either bound may be left out). Keys are the dataset's own names (a LeRobot feature, a zarr
array under ``data/``, an HDF5 path under a robomimic demo group); they may hold dots and slashes
but not brackets or commas.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

_TERM = re.compile(r"^\s*([^\[\],]+?)\s*(?:(\[)\s*(-?\d+)?\s*(:)?\s*(-?\d+)?\s*\])?\s*$")


@dataclasses.dataclass(frozen=True)
class Columns:
    """Columns ``start:stop`` (or the one column ``start`` when ``single``) of the array ``key``."""

    key: str
    start: int | None = None
    stop: int | None = None
    single: bool = False

    def select(self, array: np.ndarray, where: str) -> np.ndarray:
        """float64[T, k]: these columns of a (T,) or (T, D) array; ``where`` names it in errors."""
        array = np.asarray(array)
        if array.ndim == 1:
            array = array[:, None]
        if array.ndim != 2:
            raise ValueError(f"{where}: '{self.key}' must have shape (T,) or (T, D) to select "
                             f"columns from, got {array.shape}")
        width = array.shape[1]
        if self.single:
            if not -width <= self.start < width:
                raise ValueError(f"{where}: '{self.key}[{self.start}]' is out of range: the array "
                                 f"has {width} columns (shape {array.shape})")
            return array[:, [self.start]].astype(np.float64)
        chosen = array[:, self.start:self.stop]
        if chosen.shape[1] == 0:
            raise ValueError(f"{where}: '{self}' selects no column of an array of shape {array.shape}")
        return chosen.astype(np.float64)

    def __str__(self) -> str:
        if self.single:
            return f"{self.key}[{self.start}]"
        if self.start is None and self.stop is None:
            return self.key
        return f"{self.key}[{'' if self.start is None else self.start}:{'' if self.stop is None else self.stop}]"


def parse_columns(spec: str, flag: str) -> tuple[Columns, ...]:
    """The terms of a column spec (module docstring); ``flag`` names the option in errors."""
    terms = []
    for term in spec.split(","):
        match = _TERM.match(term)
        if not match:
            raise ValueError(f"{flag}: cannot read {term.strip()!r} of {spec!r}; write KEY, "
                             "KEY[i] or KEY[a:b], e.g. 'observation.state[0:3]'")
        key, bracket, start, colon, stop = match.groups()
        if bracket and colon is None:
            if start is None:
                raise ValueError(f"{flag}: empty selection in {term.strip()!r}")
            terms.append(Columns(key, int(start), single=True))
        else:
            terms.append(Columns(key, None if start is None else int(start),
                                 None if stop is None else int(stop)))
    return tuple(terms)


def gather(columns: tuple[Columns, ...], fetch, where: str) -> np.ndarray:
    """float64[T, k]: the selected columns side by side; ``fetch(key)`` gives an array."""
    parts = [c.select(fetch(c.key), where) for c in columns]
    lengths = {p.shape[0] for p in parts}
    if len(lengths) > 1:
        raise ValueError(f"{where}: the arrays of {', '.join(map(str, columns))} differ in length "
                         f"({sorted(lengths)} frames)")
    return np.concatenate(parts, axis=1)

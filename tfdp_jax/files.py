"""Atomic file writes: a reader (or a crash) never sees half a file.

Each writer fills a temporary file beside the target and then renames it over the target with
``os.replace``, which is atomic on POSIX file systems: the target holds either its old contents
or the new ones. A write that fails (a full disk, a value JSON cannot hold) removes the temporary
file, leaves the target untouched and raises.
"""

from __future__ import annotations

import contextlib
import json
import os


@contextlib.contextmanager
def atomic_open(path: str, mode: str = "w"):
    """Opens a temporary file beside ``path`` for writing (``mode`` 'w' or 'wb'); on a clean exit
    it replaces ``path``, on an exception it is removed and ``path`` keeps what it held."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    tmp = f"{path}.tmp"
    try:
        with open(tmp, mode) as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def write_text(path: str, text: str) -> None:
    """Writes ``text`` to ``path`` atomically."""
    with atomic_open(path) as f:
        f.write(text)


def write_json(path: str, data, indent: int = 2) -> None:
    """Writes ``data`` as JSON to ``path`` atomically; a value JSON cannot hold raises TypeError
    before any file is touched."""
    write_text(path, json.dumps(data, indent=indent) + "\n")

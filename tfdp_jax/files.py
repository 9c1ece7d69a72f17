"""Atomic file writes: a reader (or a crash) never sees half a file.

Each writer fills a temporary file beside the target, flushes it to the disk (``fsync``) and then
renames it over the target with ``os.replace``, which is atomic on POSIX file systems, and flushes
the folder: the target holds either its old contents or the new ones, after a power loss too.
A write that fails (a full disk, a value JSON cannot hold, an image encoder that stops mid-file)
removes the temporary file, leaves the target untouched and raises. The temporary file's name is
the writer's own (``plot.<pid>-<random>.tmp.png`` for ``plot.png``), so that processes writing one
target at once (side-by-side ``experiments.replicate`` runs writing ``tables.md``) each replace it
whole, the last one winning; it keeps the target's extension, so that writers which choose the
format from the name (matplotlib, imageio) write the target's format, and it is not a name that
the dataset and run readers take for theirs (``episode_000.<...>.tmp.npz`` is no
``episode_NNN.npz``).
"""

from __future__ import annotations

import contextlib
import json
import os
import uuid


@contextlib.contextmanager
def atomic_path(path: str):
    """Yields a temporary path beside ``path`` with the same extension, for a writer that takes a
    file name; on a clean exit the file written there replaces ``path``, on an exception it is
    removed and ``path`` keeps what it held."""
    root, extension = os.path.splitext(path)
    tmp = f"{root}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp{extension}"
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
        _fsync(os.path.dirname(path) or ".")
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def _fsync(path: str) -> None:
    """Flushes the file or folder ``path`` to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_open(path: str, mode: str = "w"):
    """Opens a temporary file beside ``path`` for writing (``mode`` 'w' or 'wb'); on a clean exit
    it replaces ``path``, on an exception it is removed and ``path`` keeps what it held."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp, open(tmp, mode) as f:
        yield f


def save_figure(figure, path: str, **savefig_kwargs) -> str:
    """Saves a matplotlib ``figure`` to ``path`` atomically (its format from the extension);
    returns ``path``."""
    with atomic_path(path) as tmp:
        figure.savefig(tmp, **savefig_kwargs)
    return path


def write_text(path: str, text: str) -> None:
    """Writes ``text`` to ``path`` atomically."""
    with atomic_open(path) as f:
        f.write(text)


def write_json(path: str, data, indent: int = 2) -> None:
    """Writes ``data`` as JSON to ``path`` atomically; a value JSON cannot hold raises TypeError
    before any file is touched."""
    write_text(path, json.dumps(data, indent=indent) + "\n")

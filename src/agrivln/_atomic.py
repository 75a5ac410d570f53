"""Writing a file so that a crash leaves the old one or the new one, never half of one.

Every file agrivln writes in place (records, datasets, caches, checkpoints, exports) goes
through [`atomic_path`][]: the content is written to a temporary file in the same folder,
synced to disk, renamed over the target, and the folder is synced, so a process killed at any
instant (``kill -9``, a power cut after the sync) leaves either file whole. [`write_atomic`][]
is the same for content already in memory. ``durable=False`` keeps the all-or-nothing
rename but skips the syncs, for files written by the thousand where a crash only costs the
file being written (a dataset's frames, a live recording's camera frames).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "write_atomic"]


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _temporary(target: Path) -> tuple[int, Path]:
    """A new file beside ``target`` (never one that was there, nor a link), open for writing."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    return fd, Path(name)


def _commit(tmp: Path, target: Path, durable: bool) -> None:
    """Rename the temporary file over ``target`` (and sync the folder when ``durable``)."""
    os.replace(tmp, target)
    if durable:
        _fsync_dir(target.parent)


def _sync_and_close(fd: int, durable: bool = True) -> None:
    try:
        if durable:
            os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path, *, durable: bool = True) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to (for writers that take a path or open
    one themselves); when the block ends without an error the file is synced and renamed over
    ``path`` (the folder synced too), else removed.

    The temporary file is made new, named ``.<name>.<random>.tmp`` (a run folder's sweep of
    stale temporary files recognises it).
    """
    target = Path(path)
    fd, tmp = _temporary(target)
    os.close(fd)
    try:
        yield tmp
        if durable:
            _sync_and_close(os.open(tmp, os.O_RDONLY))
        _commit(tmp, target, durable)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_atomic(path: str | Path, data: str | bytes, *, durable: bool = True) -> None:
    """Write ``data`` (text as UTF-8) to ``path`` atomically, through the descriptor of the
    temporary file itself (synced, unless ``durable`` is false)."""
    target = Path(path)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    fd, tmp = _temporary(target)
    try:
        try:
            view = memoryview(payload)
            while view:
                view = view[os.write(fd, view) :]
        finally:
            _sync_and_close(fd, durable)
        _commit(tmp, target, durable)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise

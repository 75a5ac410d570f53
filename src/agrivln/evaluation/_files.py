"""Crash-safe file writing for run folders: atomic JSON files, durable JSON Lines, a folder lock.

Every record of a run is written so that a process killed at any instant (``kill -9``) leaves
either the old file or the new one, never half of one: a temporary file in the same folder,
``fsync``, ``os.replace``, then ``fsync`` of the folder. Lines of ``results.jsonl`` are appended
whole, flushed and synced one by one; only the last line can be torn, and it is repaired when
the run folder is opened again.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import json
import math
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pydantic

from agrivln._atomic import write_atomic

try:  # POSIX only; elsewhere the lock is a no-op (one runner per run folder).
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]


try:  # POSIX; elsewhere links are not refused at open (the layout check still refuses them)
    NOFOLLOW = os.O_NOFOLLOW
except AttributeError:  # pragma: no cover - Windows
    NOFOLLOW = 0

LOCK_FILE = ".lock"
"""The run folder's lock file: held (``flock``) by the one process writing the folder."""


class FolderInUseError(OSError):
    """The run folder is held by another process (``pid``, ``None`` when unknown)."""

    def __init__(self, folder: Path, pid: int | None) -> None:
        who = f"process {pid}" if pid is not None else "another process"
        super().__init__(
            f"run folder {folder} is in use by {who} (another agrivln eval writing it); wait "
            "for that run to end, or pass another --out. A run folder has one writer at a "
            "time; work shared between machines goes through one driver"
        )
        self.folder = folder
        self.pid = pid


def hold_folder(folder: Path) -> int:
    """Take the exclusive lock of ``folder`` for as long as the returned descriptor is open.

    The lock is ``flock`` on ``folder/.lock`` (never followed if it is a symlink), so the
    kernel releases it when the process ends, however it ends: ``kill -9`` leaves no stale
    lock. The holder's PID is written into the file for the message a second runner gets.

    Raises:
        FolderInUseError: another process (or another store of this one) holds it.
    """
    path = folder / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT | NOFOLLOW, 0o644)
    if fcntl is None:  # pragma: no cover - no flock: one runner per folder is on the user
        return fd
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            text = os.pread(fd, 64, 0).decode("ascii", "replace").split()
            pid = int(text[0]) if text and text[0].isdigit() else None
        finally:
            os.close(fd)
        raise FolderInUseError(folder, pid) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def release_folder(fd: int) -> None:
    """Release a lock taken by [`hold_folder`][] (closing the descriptor releases it)."""
    with contextlib.suppress(OSError):
        os.close(fd)


# The kinds jsonable tests for, as tuples made once (``bool | int | str`` written in the
# function builds a new union at every call, and jsonable runs on every value of a record).
_PLAIN = (str, bool, int)
_SEQUENCES = (list, tuple, set, frozenset)


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON data: dataclasses, pydantic models, enums, tuples, paths, bytes.

    NaN and infinities become ``None`` (JSON has no such numbers; writing one would fail the
    whole record, and with it the episode's steps).
    """
    kind = type(value)  # the plain kinds first, by their exact type: most of a record
    if kind is str or kind is int or kind is bool or value is None:
        return value
    if kind is dict:
        return {str(k): jsonable(v) for k, v in value.items()}
    if kind is list:
        return [jsonable(v) for v in value]
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, _PLAIN):
        return value
    if isinstance(value, enum.Enum):
        return jsonable(value.value)
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, _SEQUENCES):
        return [jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, bytes | bytearray):
        return f"<{len(value)} bytes>"
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, pydantic.BaseModel):
        return jsonable(value.model_dump(mode="json"))
    return str(value)


def write_json_atomic(path: Path, data: Any, *, indent: int = 1) -> None:
    """Write ``data`` as JSON to ``path`` atomically (`agrivln._atomic.write_atomic`)."""
    text = json.dumps(data, indent=indent, ensure_ascii=False, allow_nan=False)
    write_atomic(path, text + "\n")


def append_line_durable(path: Path, line: str) -> None:
    """Append one whole line to ``path``, flushed and synced before returning.

    The file is opened for each line, so a rewrite of the file by another process (which
    replaces it) is followed by the next append.
    """
    data = (line.rstrip("\n") + "\n").encode("utf-8")
    # O_NOFOLLOW: a results.jsonl that is a symlink is refused (ELOOP), never written through.
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | NOFOLLOW, 0o644)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)


def repair_torn_tail(path: Path) -> bool:
    """Cut a last line that has no newline (a write torn by a crash). Returns whether it cut."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return False
    if size == 0:
        return False
    # O_NOFOLLOW: a symlink is refused (ELOOP); a file elsewhere is never cut.
    fd = os.open(path, os.O_RDWR | NOFOLLOW)
    with os.fdopen(fd, "rb+") as handle:
        handle.seek(-1, os.SEEK_END)
        if handle.read(1) == b"\n":
            return False
        handle.seek(0)
        data = handle.read()
        keep = data.rfind(b"\n") + 1
        handle.truncate(keep)
        handle.flush()
        os.fsync(handle.fileno())
    return True


@contextlib.contextmanager
def folder_lock(folder: Path) -> Iterator[None]:
    """An exclusive advisory lock on ``folder/.lock`` (shared by every runner of one run)."""
    if fcntl is None:  # pragma: no cover
        yield
        return
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)

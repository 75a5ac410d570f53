"""One SQLite file that threads and processes share, and that never breaks a run.

The response cache (``agrivln.models``) and the perception cache (``agrivln.perception``) are
both a SQLite file opened lazily: WAL mode and a busy timeout let several processes share it,
one connection per process (a forked child opens its own, never its parent's), used from
worker threads under a lock. Every failure of the file itself (unopenable, corrupt,
unwritable) is one warning that says what to do, and the cache then behaves as empty.
"""

from __future__ import annotations

import os
import sqlite3
import stat
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")

BUSY_TIMEOUT_MS = 30_000
"""How long a statement waits for another process's write lock before it fails."""

_LOCK_RETRIES = 8


class SqliteFile:
    """A lazily opened SQLite file with its schema, shared safely.

    Hold [`lock`][] around [`connect`][] and every use of the connection it returns.

    Args:
        path: the file; its folder is created when it is first opened.
        schema: the ``CREATE TABLE IF NOT EXISTS`` statement of its table.
        what: what the file is, for warnings (``"response cache"``).
        fix: what a user can do when the file fails (ends the warning).
    """

    def __init__(self, path: Path, *, schema: str, what: str, fix: str) -> None:
        self.path = path
        self.lock = threading.Lock()
        self._schema = schema
        self._what = what
        self._fix = fix
        self._conn: sqlite3.Connection | None = None
        self._pid = os.getpid()
        self._disabled = False

    def connect(self) -> sqlite3.Connection | None:
        """The connection of this process, opened on first use; ``None`` once disabled."""
        if self._pid != os.getpid():
            # A forked child must not use its parent's SQLite connection: open its own.
            self._conn, self._pid = None, os.getpid()
        if self._conn is not None or self._disabled:
            return self._conn
        kind = _not_a_regular_file(self.path)
        if kind is not None:
            self.disable(f"it is {kind}, not a regular file, and a cache lives only in one")
            return None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            conn = sqlite3.connect(
                self.path,
                timeout=BUSY_TIMEOUT_MS / 1000,
                check_same_thread=False,
                isolation_level=None,
            )
            conn.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
            retry_locked(lambda: conn.execute("PRAGMA journal_mode=WAL"))
            conn.execute("PRAGMA synchronous=NORMAL")
            retry_locked(lambda: conn.execute(self._schema))
        except (sqlite3.Error, OSError) as exc:
            self.disable(f"cannot open it ({exc})")
            return None
        self._conn = conn
        return conn

    def disable(self, why: str) -> None:
        """Stop using the file for the rest of the process, with one warning saying ``why``."""
        self._disabled = True
        warnings.warn(
            f"{self._what} {self.path}: {why}; continuing without the cache ({self._fix})",
            RuntimeWarning,
            stacklevel=3,
        )

    def close(self) -> None:
        """Close the connection (it reopens on the next use)."""
        with self.lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None


def _not_a_regular_file(path: Path) -> str | None:
    """What ``path`` is when it exists and is not a regular file (``/dev/null``, a FIFO, a
    folder, a dangling link), in words; ``None`` for a regular file or a path not there yet.
    SQLite would open a device and write its journal beside it (``/dev/null-journal``)."""
    from agrivln._bounded import describe_kind

    try:
        info = os.stat(path)
    except FileNotFoundError:
        return "a link to nothing" if os.path.islink(path) else None
    except OSError as exc:
        return f"unreadable ({exc.strerror or exc})"
    return None if stat.S_ISREG(info.st_mode) else describe_kind(info.st_mode)


def retry_locked(fn: Callable[[], T]) -> T:
    """``fn()``, tried again a few times while another process holds the file's lock."""
    for attempt in range(_LOCK_RETRIES):
        try:
            return fn()
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) and "busy" not in str(exc):
                raise
            if attempt == _LOCK_RETRIES - 1:
                raise
            time.sleep(0.05 * (attempt + 1))
    raise AssertionError("unreachable: the last attempt returns or raises")


__all__ = ["BUSY_TIMEOUT_MS", "SqliteFile", "retry_locked"]

"""Reading files and JSON within the bounds of `agrivln._limits`, and capping kept text.

- [`read_bytes_bounded`][] opens a path only when it is a regular file (a symlink to one is
  fine); a named pipe, a device, a socket or a folder is refused before it is opened, so a
  read can never block or grow without end. Its size is checked against a bound.
- [`read_bytes_cached`][] reads such a file only when the page cache holds all of it (never
  waiting for a disk: what an event loop may do itself), and says ``None`` otherwise.
- [`loads_checked`][] parses JSON text and refuses what JSON should not carry or agrivln
  cannot hold: nesting past `MAX_JSON_DEPTH`, NaN and infinities,
  whole numbers of more than 18 digits, and lone surrogates (text no UTF-8 file can hold).
  The error names where in the document the value is.
- [`cap_text`][] keeps the start of a long text with a marker saying how much was dropped.

Errors are subclasses of ``OSError`` (file kind and size) and ``ValueError`` (content), so
existing handlers of those still catch them; their messages are sentences naming the file.
"""

from __future__ import annotations

import json
import math
import os
import stat
from pathlib import Path
from typing import Any

from agrivln._limits import MAX_JSON_DEPTH, MAX_KEPT_TEXT_CHARS

__all__ = [
    "FileKindError",
    "FileTooLargeError",
    "JSONContentError",
    "cap_strings",
    "cap_text",
    "check_regular_file",
    "describe_kind",
    "loads_checked",
    "read_bytes_bounded",
    "read_bytes_cached",
]

_BIG_INT = 10**18
_NONBLOCK = getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)


class FileKindError(OSError):
    """A path that exists but is not a regular file (a pipe, a device, a socket, a folder)."""


class FileTooLargeError(OSError):
    """A regular file larger than the bound its reader has."""


class JSONContentError(ValueError):
    """JSON text that parses but holds what agrivln refuses; ``location`` says where.

    Attributes:
        location: where in the document (``"['time_range'][1]"``), or ``None``.
        fix: what to do about it.
    """

    def __init__(self, message: str, location: str | None, fix: str) -> None:
        super().__init__(message if location is None else f"{message} at {location}")
        self.reason = message
        self.location = location
        self.fix = fix


def describe_kind(mode: int) -> str:
    """What a ``st_mode`` is, in words: ``a named pipe (FIFO)``, ``a folder`` ..."""
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISREG(mode):
        return "a regular file"
    return "not a regular file"


def _size_text(n: int) -> str:
    if n >= 1024 * 1024:
        return f"{n / (1024 * 1024):.1f} MiB"
    if n >= 1024:
        return f"{n / 1024:.1f} KiB"
    return f"{n} bytes"


def check_regular_file(path: Path, *, what: str = "file") -> os.stat_result:
    """``os.stat(path)`` (symlinks followed), refusing anything but a regular file.

    Raises:
        FileNotFoundError: when it does not exist.
        FileKindError: when it is a folder, a pipe, a device or a socket.
    """
    info = os.stat(path)
    if not stat.S_ISREG(info.st_mode):
        raise FileKindError(
            f"{what} {path} is {describe_kind(info.st_mode)}, not a regular file "
            f"(replace it with a regular file)"
        )
    return info


def read_bytes_bounded(path: str | Path, max_bytes: int, *, what: str = "file") -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` of them.

    The kind is checked before the file is opened (a FIFO is never opened, so the read
    cannot block), and again on the open descriptor (the path may change in between).

    Raises:
        FileNotFoundError: when it does not exist.
        FileKindError: when it is not a regular file.
        FileTooLargeError: when it holds more than ``max_bytes``.
        OSError: when it cannot be read.
    """
    path = Path(path)
    check_regular_file(path, what=what)
    fd = os.open(path, os.O_RDONLY | _NONBLOCK)
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise FileKindError(
                f"{what} {path} is {describe_kind(info.st_mode)}, not a regular file"
            )
        if info.st_size > max_bytes:
            raise FileTooLargeError(
                f"{what} {path} is {_size_text(info.st_size)}, over the limit of "
                f"{_size_text(max_bytes)} (docs/hardening.md lists the limits)"
            )
        chunks: list[bytes] = []
        total = 0
        while True:
            chunk = os.read(fd, min(1024 * 1024, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:  # grew while being read
                raise FileTooLargeError(
                    f"{what} {path} grew past the limit of {_size_text(max_bytes)} while it "
                    "was read"
                )
        return b"".join(chunks)
    finally:
        os.close(fd)


_RWF_NOWAIT: int | None = getattr(os, "RWF_NOWAIT", None) if hasattr(os, "preadv") else None


def read_bytes_cached(path: str | Path, max_bytes: int) -> bytes | None:
    """The bytes of the regular file ``path`` when the page cache holds every one of them,
    read without ever waiting for a disk; ``None`` otherwise: then read it with
    [`read_bytes_bounded`][] where a wait does no harm (a worker thread).

    The data is read with ``preadv(RWF_NOWAIT)``, which fails at once instead of waiting
    for a page the cache lacks. ``None`` too when the file is anything but a regular file
    of at most ``max_bytes`` (checked before it is opened, and again on the descriptor), when
    it changed size while read, when it is missing or cannot be read, and where the system
    has no ``RWF_NOWAIT`` (not Linux, or a file system without it): every such case is for
    [`read_bytes_bounded`][] to read, or to say what is wrong with it, in its own words.
    """
    if _RWF_NOWAIT is None:
        return None
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode) or info.st_size > max_bytes:
            return None
        fd = os.open(path, os.O_RDONLY | _NONBLOCK)
    except OSError:
        return None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_size > max_bytes:
            return None
        # One byte more than the file holds: a file that grew since fstat fills it.
        buffer = bytearray(info.st_size + 1)
        got = os.preadv(fd, [buffer], 0, _RWF_NOWAIT)
    except OSError:  # EAGAIN: a page is not in the cache; EOPNOTSUPP: no RWF_NOWAIT here
        return None
    finally:
        os.close(fd)
    if got != info.st_size:
        return None  # part of it was not in the cache, or it changed size
    del buffer[got:]
    return bytes(buffer)


def _where(path: tuple[Any, ...]) -> str:
    if not path:
        return "the top level"
    return "".join(f"[{p}]" if isinstance(p, int) else f"[{p!r}]" for p in path)


def _has_surrogate(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


def check_json_value(value: Any, *, max_depth: int = MAX_JSON_DEPTH) -> None:
    """Walk a parsed JSON value (without recursion) and refuse what [`loads_checked`][] does.

    Raises:
        JSONContentError: naming the place of the first bad value.
    """
    stack: list[tuple[Any, tuple[Any, ...]]] = [(value, ())]
    while stack:
        item, path = stack.pop()
        if isinstance(item, str):
            if _has_surrogate(item):
                raise JSONContentError(
                    "holds text with a lone surrogate (\\ud800 to \\udfff), which no UTF-8 file "
                    "can hold",
                    _where(path),
                    "remove the \\u escape of the half character pair, or write the whole pair",
                )
        elif isinstance(item, bool) or item is None:
            continue
        elif isinstance(item, int):
            if abs(item) >= _BIG_INT:
                raise JSONContentError(
                    f"holds a whole number of {len(str(abs(item)))} digits",
                    _where(path),
                    "write a number of at most 18 digits",
                )
        elif isinstance(item, float):
            if not math.isfinite(item):
                raise JSONContentError(
                    f"holds {item!r} (NaN and infinities are not JSON numbers)",
                    _where(path),
                    "write a finite number, or null",
                )
        elif isinstance(item, dict | list):
            if len(path) >= max_depth:
                raise JSONContentError(
                    f"nests deeper than {max_depth} levels",
                    _where(path[:3]) + "...",
                    "flatten the data; no agrivln file nests that deep",
                )
            if isinstance(item, dict):
                for key, child in item.items():
                    if _has_surrogate(key):
                        raise JSONContentError(
                            "holds a key with a lone surrogate",
                            _where(path),
                            "remove the \\u escape of the half character pair from the key",
                        )
                    stack.append((child, (*path, key)))
            else:
                stack.extend((child, (*path, i)) for i, child in enumerate(item))


def loads_checked(text: str | bytes, *, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """``json.loads`` that never raises anything but ``JSONDecodeError`` or ``JSONContentError``.

    Raises:
        json.JSONDecodeError: the text is not JSON (as ``json.loads`` says).
        JSONContentError: the text nests too deep, holds NaN, an infinity, a number too long
            to read, a whole number of more than 18 digits or a lone surrogate.
    """
    try:
        value = json.loads(text)
    except RecursionError:
        raise JSONContentError(
            f"nests deeper than {max_depth} levels", None, "flatten the data"
        ) from None
    except json.JSONDecodeError:
        raise
    except ValueError as exc:  # an integer past Python's digit limit, and the like
        raise JSONContentError(
            f"holds a number that cannot be read ({exc})", None, "write a shorter number"
        ) from None
    check_json_value(value, max_depth=max_depth)
    return value


def cap_text(text: str, max_chars: int = MAX_KEPT_TEXT_CHARS) -> str:
    """``text``, or its first ``max_chars`` characters and a marker saying how many were dropped.

    The marker reads ``[... agrivln kept 20,000 of 10,485,760 characters; 10,465,760
    dropped]``; a text of at most ``max_chars`` characters is returned unchanged.
    """
    if len(text) <= max_chars:
        return text
    dropped = len(text) - max_chars
    return (
        text[:max_chars]
        + f"\n[... agrivln kept {max_chars:,} of {len(text):,} characters; {dropped:,} dropped]"
    )


def cap_strings(value: Any, max_chars: int = MAX_KEPT_TEXT_CHARS) -> Any:
    """``value`` (plain JSON data) with every string longer than ``max_chars`` capped by
    [`cap_text`][]; everything else as it is (a new structure; ``value`` is not changed)."""
    kind = type(value)  # by the exact type first (plain JSON data), then subclasses
    if kind is str or isinstance(value, str):
        return cap_text(value, max_chars)
    if kind is dict or isinstance(value, dict):
        return {k: cap_strings(v, max_chars) for k, v in value.items()}
    if kind is list or isinstance(value, list):
        return [cap_strings(v, max_chars) for v in value]
    return value

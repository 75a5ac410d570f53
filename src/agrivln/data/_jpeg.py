"""A JPEG's size read from its frame header, without decoding (the frame reader's header
check and the model client's "send as it is" test both use it)."""

from __future__ import annotations

__all__ = ["jpeg_size"]

_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_NO_LENGTH = frozenset({0x01, *range(0xD0, 0xD8)})
_SOS = 0xDA


_last: tuple[bytes, tuple[int, int] | None] | None = None
"""The last ``bytes`` object read and its answer: a frame's header is asked for three times
(the frame reader's check, the model client's "send it as it is" test, its encoder's), each
time with the same object, one after the other."""


def jpeg_size(raw: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's frame header, read without decoding; ``None`` when
    ``raw`` is not a JPEG whose markers lead to exactly one frame header before its image
    data (a second frame header could claim another size to a decoder: such a file is
    left to a reader that decodes).

    The answer for the last ``bytes`` object asked about is kept, by the object's identity
    (``is``, never its value: it is immutable, and held while kept, so no other object can
    take its place); a ``bytearray`` or any other object is read every time."""
    global _last
    last = _last
    if last is not None and last[0] is raw:
        return last[1]
    size = _read_size(raw)
    if type(raw) is bytes:
        _last = (raw, size)
    return size


def _read_size(raw: bytes) -> tuple[int, int] | None:
    if raw[:2] != b"\xff\xd8":
        return None
    size: tuple[int, int] | None = None
    i, n = 2, len(raw)
    while i + 4 <= n:
        if raw[i] != 0xFF:
            return None
        marker = raw[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _NO_LENGTH:
            i += 2
            continue
        if marker == _SOS:  # the image data: the header is over
            return size
        length = (raw[i + 2] << 8) | raw[i + 3]
        if length < 2:
            return None
        if marker in _SOF:
            if size is not None or i + 9 > n:
                return None
            height = (raw[i + 5] << 8) | raw[i + 6]
            width = (raw[i + 7] << 8) | raw[i + 8]
            if not (width and height):
                return None
            size = (width, height)
        i += 2 + length
    return size

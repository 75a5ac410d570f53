"""The one place that encodes images for models: JPEG bytes and data URLs."""

from __future__ import annotations

import base64
import functools
import io
import json
from typing import Any

JPEG_QUALITY = 90
PART_MEMO_FRAMES = 64
"""How many frames' encoded request parts are kept (a step that sends its frame to several
calls, or a retry, encodes it once)."""

_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def jpeg_size(raw: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's frame header, read without decoding; ``None`` when
    ``raw`` is not a JPEG whose markers lead to a frame header."""
    if raw[:2] != b"\xff\xd8":
        return None
    i, n = 2, len(raw)
    while i + 4 <= n:
        if raw[i] != 0xFF:
            return None
        marker = raw[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # no length
            i += 2
            continue
        length = int.from_bytes(raw[i + 2 : i + 4], "big")
        if marker in _SOF:
            if i + 9 > n:
                return None
            height = int.from_bytes(raw[i + 5 : i + 7], "big")
            width = int.from_bytes(raw[i + 7 : i + 9], "big")
            return (width, height) if width and height else None
        if marker == 0xDA or length < 2:  # image data before any frame header
            return None
        i += 2 + length
    return None


def _sent_as_is(raw: bytes, max_side_px: int | None) -> bool:
    """A JPEG within the size bound: it goes out as its bytes, never decoded."""
    size = jpeg_size(raw)
    return size is not None and (not max_side_px or max(size) <= max_side_px)


def needs_image_work(image: bytes | Any, max_side_px: int | None) -> bool:
    """Whether encoding ``image`` decodes it (not a JPEG within the bound): worth a thread."""
    if isinstance(image, bytes | bytearray | memoryview):
        return not _sent_as_is(bytes(image), max_side_px)
    return True


def encode_image_jpeg(image: bytes | Any, max_side_px: int | None = 1024) -> bytes:
    """Encode an image as JPEG, downscaling only when its longer side exceeds ``max_side_px``.

    Args:
        image: Encoded bytes (JPEG, PNG, ...), a ``PIL.Image`` or an ``HxWx3`` uint8 RGB array.
        max_side_px: Longest side allowed; ``None`` or ``0`` keeps the size.

    Returns:
        JPEG bytes. JPEG input that needs no resizing is returned unchanged: only its header is
        read (no decoding, no re-encoding), so a JPEG damaged past its header reaches the
        server as it is.
    """
    if isinstance(image, bytes | bytearray | memoryview) and _sent_as_is(bytes(image), max_side_px):
        return bytes(image)  # the frame header only (no PIL, no decoding)
    from PIL import Image

    if isinstance(image, bytes | bytearray | memoryview):
        raw = bytes(image)
        img: Image.Image
        try:
            # The header only: a JPEG that needs no resizing is sent as it is, never decoded
            # (decoding a 640x360 frame was about 40 % of the client's CPU per call).
            img = Image.open(io.BytesIO(raw))
        except Exception as exc:
            raise ValueError(f"cannot decode image of {len(raw)} bytes: {exc}") from exc
        needs_resize = bool(max_side_px) and max(img.size) > max_side_px  # type: ignore[operator]
        if img.format == "JPEG" and not needs_resize:
            return raw
        try:
            img.load()
        except Exception as exc:
            raise ValueError(f"cannot decode image of {len(raw)} bytes: {exc}") from exc
    elif isinstance(image, Image.Image):
        img = image
    else:
        import numpy as np

        arr = np.asarray(image)
        if arr.dtype != np.uint8:
            arr = np.clip(arr, 0, 255).astype(np.uint8)
        img = Image.fromarray(arr)
    if max_side_px and max(img.size) > max_side_px:
        scale = max_side_px / max(img.size)
        size = (max(1, round(img.width * scale)), max(1, round(img.height * scale)))
        img = img.resize(size, Image.Resampling.LANCZOS)
    if img.mode != "RGB":
        img = img.convert("RGB")
    out = io.BytesIO()
    img.save(out, format="JPEG", quality=JPEG_QUALITY)
    return out.getvalue()


def to_data_url(jpeg: bytes) -> str:
    """A ``data:image/jpeg;base64,...`` URL, accepted by OpenAI, vLLM and Ollama alike."""
    return "data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii")


def image_part(image: bytes | Any, max_side_px: int | None) -> str:
    """The JSON text of one image's content part of a chat request (``{"type":
    "image_url", ...}`` with a JPEG data URL); made once per frame and bound for encoded
    bytes (the last [`PART_MEMO_FRAMES`][] are kept).

    Raises:
        ValueError: the image cannot be decoded.
    """
    if isinstance(image, bytes | bytearray | memoryview):
        return _bytes_part(bytes(image), max_side_px)
    return _part(encode_image_jpeg(image, max_side_px))


@functools.lru_cache(maxsize=PART_MEMO_FRAMES)
def _bytes_part(raw: bytes, max_side_px: int | None) -> str:
    return _part(encode_image_jpeg(raw, max_side_px))


def _part(jpeg: bytes) -> str:
    return '{"type":"image_url","image_url":{"url":' + json.dumps(to_data_url(jpeg)) + "}}"


__all__ = ["encode_image_jpeg", "image_part", "jpeg_size", "needs_image_work", "to_data_url"]

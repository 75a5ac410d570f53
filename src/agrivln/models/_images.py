"""The one place that encodes images for models: JPEG bytes and data URLs."""

from __future__ import annotations

import base64
import io
import threading
from collections import OrderedDict
from typing import Any

from agrivln.data import jpeg_size

JPEG_QUALITY = 90
PART_MEMO_FRAMES = 64
"""How many frames' encoded request parts are kept (a step that sends its frame to several
calls, or a retry, encodes it once)."""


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


def image_part(image: bytes | Any, max_side_px: int | None) -> bytes:
    """The JSON of one image's content part of a chat request (``{"type": "image_url", ...}``
    with a JPEG data URL), as UTF-8 bytes; made once per frame and bound for encoded bytes
    (the last [`PART_MEMO_FRAMES`][] are kept).

    Raises:
        ValueError: the image cannot be decoded.
    """
    if isinstance(image, bytes | bytearray | memoryview):
        return _bytes_part(bytes(image), max_side_px)
    return _part(encode_image_jpeg(image, max_side_px))


_memo: OrderedDict[tuple[int, int | None], tuple[bytes, bytes]] = OrderedDict()
_memo_lock = threading.Lock()


def _bytes_part(raw: bytes, max_side_px: int | None) -> bytes:
    """The part of ``raw``, from the memo when this very bytes object was encoded lately.

    Looked up by the object's identity (the memo holds the object, so its ``id`` is not
    reused while it is there), never by its value: hashing a frame's 20 to 60 kB at every
    call, as a memo by value does, costs more than the memo saves on frames seen once. A
    frame sent to several calls of one step (the decision and a check, an alarm's second
    look) is the same object."""
    key = (id(raw), max_side_px)
    with _memo_lock:
        hit = _memo.get(key)
        if hit is not None and hit[0] is raw:
            _memo.move_to_end(key)
            return hit[1]
    part = _part(encode_image_jpeg(raw, max_side_px))
    with _memo_lock:
        _memo[key] = (raw, part)
        _memo.move_to_end(key)
        while len(_memo) > PART_MEMO_FRAMES:
            _memo.popitem(last=False)
    return part


_PART_HEAD = b'{"type":"image_url","image_url":{"url":"data:image/jpeg;base64,'
_PART_TAIL = b'"}}'


def _part(jpeg: bytes) -> bytes:
    # Base64 has no character that JSON escapes (letters, digits, "+", "/", "="), so the
    # URL goes between the quotes as it is: no escaping pass over the frame's 30 to 60 kB
    # (``json.dumps`` of it was about two thirds of encoding a decision call's body).
    return b"".join((_PART_HEAD, base64.b64encode(jpeg), _PART_TAIL))


__all__ = ["encode_image_jpeg", "image_part", "needs_image_work", "to_data_url"]

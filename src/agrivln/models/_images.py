"""The one place that encodes images for models: JPEG bytes and data URLs."""

from __future__ import annotations

import base64
import io
from typing import Any

JPEG_QUALITY = 90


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


__all__ = ["encode_image_jpeg", "to_data_url"]

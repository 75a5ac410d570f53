"""A frame's request part: made once per frame object, the same bytes for equal frames."""

from __future__ import annotations

import base64
import io
import json

from PIL import Image

from agrivln.models import _images
from agrivln.models._images import PART_MEMO_FRAMES, image_part


def _jpeg(shade: int) -> bytes:
    out = io.BytesIO()
    Image.new("RGB", (64, 36), (shade, 100, 30)).save(out, format="JPEG")
    return out.getvalue()


def test_a_frame_sent_twice_is_encoded_once_and_equal_frames_give_equal_parts(monkeypatch):
    encoded: list[bytes] = []
    encode = _images.encode_image_jpeg

    def counted(image, max_side_px=1024):
        encoded.append(image)
        return encode(image, max_side_px)

    monkeypatch.setattr(_images, "encode_image_jpeg", counted)
    frame = _jpeg(10)
    first = image_part(frame, 1024)
    assert image_part(frame, 1024) is first and len(encoded) == 1
    part = json.loads(first)
    assert part["type"] == "image_url"
    url = part["image_url"]["url"]
    assert url == "data:image/jpeg;base64," + base64.b64encode(frame).decode()
    # Equal bytes in another object, and another bound: the same part, made again.
    copy = bytes(bytearray(frame))
    assert copy is not frame and image_part(copy, 1024) == first
    assert image_part(frame, 2048) == first and len(encoded) == 3
    # A different frame is never answered from the memo.
    other = _jpeg(200)
    assert image_part(other, 1024) != first
    # The memo is bounded: after PART_MEMO_FRAMES other frames, the first is made again.
    for shade in range(PART_MEMO_FRAMES + 1):
        image_part(_jpeg(shade), 1024)
    before = len(encoded)
    assert image_part(frame, 1024) == first and len(encoded) == before + 1
    assert len(_images._memo) <= PART_MEMO_FRAMES


def test_the_request_messages_are_the_json_of_every_message_and_part_in_order():
    """``encode_messages`` (the body's ``messages``, its pieces joined once) is the JSON of
    each message: text alone, text and frames, frames without text, several messages."""
    from agrivln.models import Message, ModelSettings, load_model

    model = load_model("vllm:m", ModelSettings(base_url="http://127.0.0.1:9/v1", use_cache=False))
    a, b = _jpeg(10), _jpeg(200)
    url = {f: "data:image/jpeg;base64," + base64.b64encode(f).decode() for f in (a, b)}
    image = {f: {"type": "image_url", "image_url": {"url": url[f]}} for f in (a, b)}
    cases = [
        ([Message("user", 'say "hi"\n')], [{"role": "user", "content": 'say "hi"\n'}]),
        (
            [Message("system", "rules"), Message("user", "look", (a, b))],
            [
                {"role": "system", "content": "rules"},
                {"role": "user", "content": [{"type": "text", "text": "look"}, image[a], image[b]]},
            ],
        ),
        ([Message("user", "", (b, a))], [{"role": "user", "content": [image[b], image[a]]}]),
        (
            [Message("user", "", (a,)), Message("assistant", "ok"), Message("user", "é", (b,))],
            [
                {"role": "user", "content": [image[a]]},
                {"role": "assistant", "content": "ok"},
                {"role": "user", "content": [{"type": "text", "text": "é"}, image[b]]},
            ],
        ),
    ]
    for messages, expected in cases:
        assert json.loads(model.encode_messages(messages)) == expected

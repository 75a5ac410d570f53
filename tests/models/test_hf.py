"""``hf:`` backend: a tiny LLaVA-style model built in the test, loaded through ``load_model``."""

from __future__ import annotations

import asyncio
import io

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("torch")
pytest.importorskip("transformers")

from tiny_vlm import build_tiny_llm, build_tiny_vlm

from agrivln.models import GenerationConfig, Message, ModelRequestError, ModelSettings, load_model

SETTINGS = ModelSettings(use_cache=False, image_max_side_px=320)
CONFIG = GenerationConfig(max_tokens=6)


@pytest.fixture(scope="module")
def vlm_dir(tmp_path_factory):
    return build_tiny_vlm(tmp_path_factory.mktemp("tiny_vlm"))


@pytest.fixture(scope="module")
def llm_dir(tmp_path_factory):
    return build_tiny_llm(tmp_path_factory.mktemp("tiny_llm"))


def frame(seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    buf = io.BytesIO()
    Image.fromarray(rng.integers(0, 255, (360, 640, 3), dtype=np.uint8)).save(buf, format="JPEG")
    return buf.getvalue()


def test_generation_on_an_image_and_text_only(vlm_dir):
    model = load_model(f"hf:{vlm_dir}", SETTINGS)
    assert model.name == f"hf:{vlm_dir}"
    with_image = [
        Message("system", "You guide a robot."),
        Message("user", "Next action?", (frame(),)),
    ]
    reply = asyncio.run(model.chat(with_image, config=CONFIG))
    assert isinstance(reply.text, str)
    assert 1 <= reply.usage.output_tokens <= 6
    assert reply.finish_reason in {"stop", "length"}
    assert reply.usage.cost_usd is None and reply.latency_s > 0
    text_only = asyncio.run(
        model.chat(
            [Message("system", "You guide a robot."), Message("user", "Next action?")],
            config=CONFIG,
        )
    )
    # The processor expanded <image> into the vision tower's 16 patch tokens.
    assert reply.usage.input_tokens - text_only.usage.input_tokens >= 16
    again = asyncio.run(model.chat(with_image, config=CONFIG))
    assert again.text == reply.text  # greedy by default


def test_one_shared_instance_serialises_concurrent_calls(vlm_dir):
    from agrivln.models import _hf

    a, b = load_model(f"hf:{vlm_dir}", SETTINGS), load_model(f"hf:{vlm_dir}", SETTINGS)

    async def run():
        msgs = [[Message("user", f"step {i}", (frame(i % 2),))] for i in range(6)]
        return await asyncio.gather(
            *((a if i % 2 else b).chat(m, config=CONFIG) for i, m in enumerate(msgs))
        )

    replies = asyncio.run(run())
    assert len(replies) == 6
    assert sum(1 for key in _hf._loaded if key == str(vlm_dir.resolve())) == 1
    # Same input gives the same output whichever task ran it: no state leaked between calls.
    solo = asyncio.run(a.chat([Message("user", "step 2", (frame(0),))], config=CONFIG))
    assert replies[2].text == solo.text


def test_text_only_causal_lm(llm_dir):
    model = load_model(f"hf:{llm_dir}", SETTINGS)
    reply = asyncio.run(
        model.chat([Message("user", "Split the instruction into subtasks.")], config=CONFIG)
    )
    assert reply.usage.output_tokens >= 1 and reply.usage.input_tokens > 5
    with pytest.raises(ModelRequestError, match="takes text only"):
        asyncio.run(model.chat([Message("user", "look", (frame(),))], config=CONFIG))

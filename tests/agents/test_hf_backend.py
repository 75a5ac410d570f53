"""AgriVLN on an in-process transformers model (tiny, random, built here): the plumbing is real."""

from __future__ import annotations

import asyncio
import io
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("transformers")

sys.path.insert(0, str(Path(__file__).parents[1] / "models"))

from tiny_vlm import build_tiny_vlm

from agrivln.actions import AGENT_ACTIONS
from agrivln.agents import make_agent
from agrivln.data import Observation
from agrivln.models import ModelSettings, load_model
from factory import episode_start


def test_agrivln_and_vlm_run_on_an_hf_model(tmp_path: Path) -> None:
    from PIL import Image

    folder = build_tiny_vlm(tmp_path / "tiny")
    model = load_model(f"hf:{folder}", ModelSettings(use_cache=False))
    buf = io.BytesIO()
    Image.new("RGB", (64, 36), (90, 140, 60)).save(buf, format="JPEG")
    frame = Observation("farm_1", 0, 0, buf.getvalue())
    options = {"max_tokens": 8, "stl_max_tokens": 8}

    async def go():
        out = {}
        for method in ("agrivln", "vlm"):
            agent = make_agent(method, llm=model, vlm=model, options=options)
            await agent.start(
                episode_start(
                    "Walk along the crop row, then stop by the red door.", frame.image_jpeg
                )
            )
            out[method] = (agent, await agent.act(frame))
        return out

    results = asyncio.run(go())
    agent, decision = results["agrivln"]
    record = agent.episode_record()
    # Random text cannot be a list: the retry and the fallback are taken, and recorded.
    assert record["fallback_used"] is True and len(record["decomposition_attempts"]) == 2
    assert decision.action is None or decision.action in AGENT_ACTIONS
    assert decision.subtask_states in (("pending",), ("doing",))
    assert decision.usage.calls == 1
    _, plain = results["vlm"]
    assert plain.subtask_states is None

"""The compact agent's runtime (onnxruntime only): the shipped checkpoint, records, bad input."""

from __future__ import annotations

import asyncio
import json
import shutil
import statistics
import time

import pytest

from agrivln.actions import AGENT_ACTIONS
from agrivln.agents import (
    CompactAgent,
    CompactCheckpointError,
    CompactPolicy,
    EpisodeStart,
    check_agent,
    make_agent,
    method_info,
    shipped_checkpoint,
)
from agrivln.data import Observation
from agrivln.world import SceneRenderer, plan_episode


def _frames(n: int = 6) -> tuple[str, list[bytes]]:
    plan = plan_episode("farm", 3, seed=4242)
    with SceneRenderer(plan.layout, (640, 360)) as renderer:
        return plan.instruction.text, [renderer.jpeg(*plan.pose_at(200 * i)) for i in range(n)]


def test_shipped_checkpoint_loads_and_answers_in_time():
    """The checkpoint shipped as package data loads without torch, answers one of the four
    actions with probabilities that sum to one, records them, and decides within 10 ms of CPU
    (median over 20 decisions on 640x360 frames, onnxruntime on one thread)."""
    assert shipped_checkpoint().is_file() and shipped_checkpoint().with_suffix(".json").is_file()
    assert shipped_checkpoint().stat().st_size < 5_000_000
    info = method_info("compact")
    assert not info.needs_llm and not info.needs_vlm and not info.has_subtask_list
    instruction, frames = _frames()
    agent = make_agent("compact")

    async def go():
        first = Observation("farm_3", 0, 0, frames[0])
        await agent.start(EpisodeStart(instruction, "farm_3", "farm", first))
        out, cpu = [], []
        for i in range(20):
            obs = Observation("farm_3", 200 * i, i, frames[i % len(frames)])
            t = time.process_time()
            out.append(await agent.act(obs))
            cpu.append(time.process_time() - t)
        return out, cpu

    decisions, cpu = asyncio.run(go())
    for d in decisions:
        probs = json.loads(d.raw_text)
        assert list(probs) == [a.value for a in AGENT_ACTIONS]
        assert abs(sum(probs.values()) - 1) < 1e-3
        assert d.action in AGENT_ACTIONS and d.usage.calls == 0
    assert statistics.median(cpu) < 0.010, cpu
    record = agent.episode_record()
    assert record["method"] == "compact" and record["checkpoint"]["version"] == 1
    assert record["checkpoint"]["trained"]["dataset_seeds"]


def test_shipped_checkpoint_never_trained_on_the_demo_seed():
    """The demo's dataset seed (0) and the benchmark's held-out seed (303) are not among the
    seeds the shipped policy was trained or validated on."""
    from agrivln.demo import DemoOptions

    trained = CompactPolicy.load().metadata["trained"]
    seen = set(trained["dataset_seeds"]) | set(trained["val_seeds"])
    assert DemoOptions().seed not in seen and 303 not in seen


def test_compact_passes_check_agent():
    """The conformance check every registered agent passes (the compact agent ignores the
    scripted model replies: it calls no model)."""
    report = check_agent(lambda llm, vlm: make_agent("compact", llm=llm, vlm=vlm))
    assert report.steps > 50


def test_an_undecodable_frame_gives_no_action_not_an_error():
    """A frame that is not an image is a step without an action, with a note saying why."""
    agent = CompactAgent()
    obs = Observation("farm_1", 0, 0, b"not a jpeg")
    asyncio.run(agent.start(EpisodeStart("walk to the red barrel", "farm_1", "farm", obs)))
    decision = asyncio.run(agent.act(obs))
    assert decision.action is None and "not a decodable image" in decision.notes[0]


def test_bad_checkpoints_get_clear_errors(tmp_path):
    """A missing file, a missing or foreign metadata file and another version each name the
    file and what to do; --agent-option checkpoint= reaches the agent."""
    with pytest.raises(CompactCheckpointError, match=r"nothere\.onnx: no such file"):
        make_agent("compact", options={"checkpoint": str(tmp_path / "nothere.onnx")})
    onnx = tmp_path / "p.onnx"
    shutil.copy(shipped_checkpoint(), onnx)
    with pytest.raises(CompactCheckpointError, match=r"p\.json: no such file"):
        CompactPolicy.load(onnx)
    meta = json.loads(shipped_checkpoint().with_suffix(".json").read_text())
    (tmp_path / "p.json").write_text(json.dumps({**meta, "format": "other"}))
    with pytest.raises(CompactCheckpointError, match="'format' is not 'agrivln-compact'"):
        CompactPolicy.load(onnx)
    (tmp_path / "p.json").write_text(json.dumps({**meta, "version": 2}))
    with pytest.raises(CompactCheckpointError, match="version 2, but this agrivln reads version 1"):
        CompactPolicy.load(onnx)
    (tmp_path / "p.json").write_text(json.dumps(meta))
    agent = make_agent("compact", options={"checkpoint": str(onnx)})
    assert agent.episode_record()["checkpoint"]["path"] == str(onnx)


@pytest.mark.parametrize("closed_loop", [False, True])
def test_eval_runs_compact_and_records_probabilities(tmp_path, closed_loop):
    """agrivln eval --method compact, in replay and in closed loop, records every step's action
    and the four probabilities (raw_reply), and scores the episodes."""
    from agrivln.evaluation import EvalOptions, run_eval
    from agrivln.world import generate_dataset

    data = tmp_path / "data"
    generate_dataset(data, 2, scenes=["garden"], seed=4243, size=(64, 36), workers=1,
                     progress=False)  # fmt: skip
    out = tmp_path / "run"
    summary = run_eval(
        EvalOptions(dataset=data, method="compact", out=out, closed_loop=closed_loop,
                    progress=False, concurrency=1)
    )  # fmt: skip
    assert summary.errors == 0 and summary.finished == 2
    record = json.loads((out / "episodes" / "garden_1.json").read_text())
    assert record["agent"]["checkpoint"]["sha256"] == CompactPolicy.load().sha256
    for step in record["steps"]:
        probs = json.loads(step["raw_reply"])
        assert step["action"] == max(probs, key=probs.get)
    assert (record["closed_loop"] is not None) == closed_loop

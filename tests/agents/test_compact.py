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
    SHIPPED_CHECKPOINTS,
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
    """The end-to-end checkpoint shipped as package data (compact-v1) loads without torch,
    answers one of the four actions with probabilities that sum to one, records them, and
    decides within 10 ms of CPU (median over 20 decisions on 640x360 frames, onnxruntime on
    one thread)."""
    v1 = shipped_checkpoint("compact-v1")
    assert v1.is_file() and v1.with_suffix(".json").is_file()
    assert v1.stat().st_size < 5_000_000
    info = method_info("compact")
    assert not info.needs_llm and not info.needs_vlm and not info.has_subtask_list
    instruction, frames = _frames()
    agent = make_agent("compact", options={"checkpoint": "compact-v1"})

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
    assert record["checkpoint"]["language"] is True
    assert record["checkpoint"]["trained"]["dataset_seeds"]


def test_shipped_checkpoints_never_trained_on_the_demo_seed():
    """The demo's dataset seed (0) and the benchmark's held-out seed (303) are not among the
    seeds any shipped policy was trained or validated on."""
    from agrivln.demo import DemoOptions

    for name in SHIPPED_CHECKPOINTS:
        trained = CompactPolicy.load(name).metadata["trained"]
        seen = set(trained["dataset_seeds"]) | set(trained["val_seeds"])
        assert DemoOptions().seed not in seen and 303 not in seen, name


def test_each_method_runs_its_shipped_checkpoint_and_v1_stays_loadable():
    """compact-nolang runs the language-free modular network (no tokens input),
    checkpoint=compact-v2 and checkpoint=compact-v1 (shipped names) load the modular network
    that reads words and the first end-to-end policy; every shipped file is under 5 MB."""
    for name in SHIPPED_CHECKPOINTS:
        assert shipped_checkpoint(name).stat().st_size < 5_000_000, name
    compact = make_agent("compact")
    nolang = make_agent("compact-nolang")
    v1 = make_agent("compact", options={"checkpoint": "compact-v1"})
    v2 = make_agent("compact", options={"checkpoint": "compact-v2"})
    assert compact.policy.path == shipped_checkpoint(method_info("compact").checkpoint)
    assert v2.policy.metadata["version"] == 3 and v2.policy.language and v2.policy.modular
    assert nolang.policy.path == shipped_checkpoint("compact-nolang")
    assert not nolang.policy.language and nolang.method == "compact-nolang"
    assert nolang.policy.modular
    assert sorted(i.name for i in nolang.policy._session.get_inputs()) == ["frame"]
    assert v1.policy.metadata["version"] == 1 and v1.policy.language and not v1.policy.modular
    assert not method_info("compact-nolang").needs_vlm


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
    shutil.copy(shipped_checkpoint("compact-v1"), onnx)
    with pytest.raises(CompactCheckpointError, match=r"p\.json: no such file"):
        CompactPolicy.load(onnx)
    meta = json.loads(shipped_checkpoint("compact-v1").with_suffix(".json").read_text())
    (tmp_path / "p.json").write_text(json.dumps({**meta, "format": "other"}))
    with pytest.raises(CompactCheckpointError, match="'format' is not 'agrivln-compact'"):
        CompactPolicy.load(onnx)
    (tmp_path / "p.json").write_text(json.dumps({**meta, "version": 4}))
    with pytest.raises(
        CompactCheckpointError, match="version 4, but this agrivln reads versions 1, 2, 3"
    ):
        CompactPolicy.load(onnx)
    (tmp_path / "p.json").write_text(json.dumps({**meta, "language": False}))
    with pytest.raises(
        CompactCheckpointError, match=r"graph inputs are \['frame', 'hidden', 'tokens'\]"
    ):
        CompactPolicy.load(onnx)
    (tmp_path / "p.json").write_text(json.dumps({**meta, "language": "yes"}))
    with pytest.raises(CompactCheckpointError, match="'language' must be true or false"):
        CompactPolicy.load(onnx)
    with pytest.raises(CompactCheckpointError, match="no shipped compact checkpoint 'compact-v9'"):
        shipped_checkpoint("compact-v9")
    (tmp_path / "p.json").write_text(json.dumps(meta))
    agent = make_agent("compact", options={"checkpoint": str(onnx)})
    assert agent.episode_record()["checkpoint"]["path"] == str(onnx)


@pytest.mark.parametrize("closed_loop", [False, True])
def test_eval_runs_compact_and_records_probabilities(tmp_path, closed_loop):
    """agrivln eval --method compact with the end-to-end compact-v1, in replay and in closed
    loop, records every step's action and the four probabilities (raw_reply), and scores the
    episodes."""
    from agrivln.evaluation import EvalOptions, run_eval
    from agrivln.world import generate_dataset

    data = tmp_path / "data"
    generate_dataset(data, 2, scenes=["garden"], seed=4243, size=(64, 36), workers=1,
                     progress=False)  # fmt: skip
    out = tmp_path / "run"
    summary = run_eval(
        EvalOptions(dataset=data, method="compact", out=out, closed_loop=closed_loop,
                    progress=False, concurrency=1, agent_options={"checkpoint": "compact-v1"})
    )  # fmt: skip
    assert summary.errors == 0 and summary.finished == 2
    record = json.loads((out / "episodes" / "garden_1.json").read_text())
    assert record["agent"]["checkpoint"]["sha256"] == CompactPolicy.load("compact-v1").sha256
    for step in record["steps"]:
        probs = json.loads(step["raw_reply"])
        assert step["action"] == max(probs, key=probs.get)
    assert (record["closed_loop"] is not None) == closed_loop


@pytest.mark.parametrize(
    ("logits", "why"),
    [
        ([float("nan")] * 4, "not finite"),
        ([float("inf"), 0.0, 0.0, 0.0], "not finite"),
        ([0.0, float("-inf"), 0.0, 1.0], "not finite"),
        ([0.5, 0.5, 0.5, 0.5], "shared by several actions"),
        ([2.0, 0.0, 2.0, 1.0], "shared by several actions"),
    ],
)
def test_a_policy_output_that_names_no_action_is_no_answer(tmp_path, logits, why):
    """NaN, an infinity or a tie at the top is no answer: no action, the reason in the notes,
    the probabilities recorded as JSON (null where not a number)."""
    from broken_policy import fixed_logits_checkpoint

    agent = make_agent(
        "compact", options={"checkpoint": str(fixed_logits_checkpoint(tmp_path, logits))}
    )
    instruction, frames = _frames(1)
    obs = Observation("farm_3", 0, 0, frames[0])
    asyncio.run(agent.start(EpisodeStart(instruction, "farm_3", "farm", obs)))
    decision = asyncio.run(agent.act(obs))
    assert decision.action is None and why in decision.notes[0]
    table = json.loads(decision.raw_text)
    assert list(table) == [a.value for a in AGENT_ACTIONS]
    assert (None in table.values()) == (why == "not finite")


@pytest.mark.parametrize("closed_loop", [False, True])
def test_a_nan_policy_never_acts_or_scores_in_eval(tmp_path, closed_loop):
    """agrivln eval of a checkpoint whose network outputs NaN: every step has no action and a
    note, no episode succeeds, and in closed loop the robot never leaves its start."""
    from agrivln.evaluation import EvalOptions, run_eval
    from agrivln.world import generate_dataset
    from broken_policy import fixed_logits_checkpoint

    data = tmp_path / "data"
    generate_dataset(data, 2, scenes=["garden"], seed=4243, size=(64, 36), workers=1,
                     progress=False)  # fmt: skip
    nan = fixed_logits_checkpoint(tmp_path / "ckpt", [float("nan")] * 4)
    out = tmp_path / "run"
    summary = run_eval(
        EvalOptions(dataset=data, method="compact", out=out, closed_loop=closed_loop,
                    progress=False, concurrency=1, agent_options={"checkpoint": str(nan)})
    )  # fmt: skip
    assert summary.errors == 0 and summary.finished == 2
    for episode in ("garden_1", "garden_2"):
        record = json.loads((out / "episodes" / f"{episode}.json").read_text())
        assert record["steps"] and all(s["action"] is None for s in record["steps"])
        assert all("not finite" in s["notes"][0] for s in record["steps"])
        assert record["score"]["sr"] == 0
        if closed_loop:
            assert record["closed_loop"]["path_length_m"] == 0


def test_a_checkpoint_that_is_not_a_regular_file_or_too_large_is_refused(tmp_path):
    """A FIFO named as the checkpoint is refused before it is opened (no hang), and a file
    over the checkpoint bound before it is read, each in one sentence naming the file."""
    import os

    from agrivln._limits import MAX_CHECKPOINT_BYTES

    fifo = tmp_path / "pipe.onnx"
    os.mkfifo(fifo)
    with pytest.raises(CompactCheckpointError, match=r"pipe\.onnx is a named pipe \(FIFO\)"):
        CompactPolicy.load(fifo)
    big = tmp_path / "big.onnx"
    with big.open("wb") as fh:
        fh.truncate(MAX_CHECKPOINT_BYTES + 1)  # sparse: nothing is written
    with pytest.raises(CompactCheckpointError, match=r"big\.onnx is 64\.0 MiB, over the limit"):
        CompactPolicy.load(big)
    onnx = tmp_path / "p.onnx"
    shutil.copy(shipped_checkpoint(), onnx)
    os.mkfifo(tmp_path / "p.json")
    with pytest.raises(CompactCheckpointError, match=r"p\.json is a named pipe"):
        CompactPolicy.load(onnx)


@pytest.mark.parametrize(("method", "name"), [("compact", "compact-v2"),
                                              ("compact-nolang", "compact-nolang")])  # fmt: skip
def test_shipped_modular_checkpoints_drive_a_world_episode(tmp_path, method, name):
    """The shipped modular networks, run by their controller, answer every step of a world
    episode closed loop; each step records the controller's reason and the network's checked
    outputs (12 strips of goal probability and distance, five sectors of free steps)."""
    from agrivln.evaluation import EvalOptions, run_eval
    from agrivln.world import generate_dataset

    data = tmp_path / "data"
    generate_dataset(data, 2, scenes=["garden"], seed=4243, size=(160, 90), workers=1,
                     progress=False, goals_per_layout=2)  # fmt: skip
    out = tmp_path / "run"
    summary = run_eval(
        EvalOptions(dataset=data, method=method, out=out, closed_loop=True, progress=False,
                    concurrency=1, agent_options={"checkpoint": name})
    )  # fmt: skip
    assert summary.errors == 0 and summary.finished == 2
    for episode in ("garden_1", "garden_2"):
        record = json.loads((out / "episodes" / f"{episode}.json").read_text())
        assert record["agent"]["checkpoint"]["version"] == 3
        assert record["agent"]["checkpoint"]["name"] == name
        assert record["steps"]
        for step in record["steps"]:
            assert step["action"] is not None and step["thought"]
            seen = json.loads(step["raw_reply"])
            assert len(seen["goal"]) == 12 and len(seen["free_steps"]) == 5
            assert all(0 <= p <= 1 for p in seen["goal"])


@pytest.mark.parametrize(("goal", "why"), [(float("nan"), "goal is not finite"),
                                           (2.0, "goal is not a probability")])  # fmt: skip
def test_a_modular_network_output_that_fails_its_check_is_no_answer(tmp_path, goal, why):
    """The modular network's outputs are checked before the controller sees them: a NaN or a
    probability of 2 is no action for that step, the reason in its notes."""
    from broken_policy import fixed_perception_checkpoint

    agent = make_agent(
        "compact", options={"checkpoint": str(fixed_perception_checkpoint(tmp_path, goal))}
    )
    assert agent.policy.modular
    instruction, frames = _frames(1)
    obs = Observation("farm_3", 0, 0, frames[0])
    asyncio.run(agent.start(EpisodeStart(instruction, "farm_3", "farm", obs)))
    decision = asyncio.run(agent.act(obs))
    assert decision.action is None and why in decision.notes[0] and "no answer" in decision.notes[0]
    sound = fixed_perception_checkpoint(tmp_path, 0.0, name="sound")
    agent = make_agent("compact", options={"checkpoint": str(sound)})
    asyncio.run(agent.start(EpisodeStart(instruction, "farm_3", "farm", obs)))
    assert asyncio.run(agent.act(obs)).action is not None


def test_a_modular_checkpoint_with_bad_metadata_is_refused(tmp_path):
    """A version-3 checkpoint whose metadata lacks a field, or has a bad controller setting,
    is refused with the file and the field."""
    onnx = tmp_path / "m.onnx"
    shutil.copy(shipped_checkpoint("compact-v2"), onnx)
    meta = json.loads(shipped_checkpoint("compact-v2").with_suffix(".json").read_text())
    for bad, message in (
        ({k: v for k, v in meta.items() if k != "sector_turns"}, "'sector_turns'"),
        ({**meta, "controller": {"see": "high"}}, "'controller.see' must be a number"),
        ({**meta, "language": False}, r"graph inputs are \['frame', 'tokens'\]"),
    ):
        (tmp_path / "m.json").write_text(json.dumps(bad))
        with pytest.raises(CompactCheckpointError, match=message):
            CompactPolicy.load(onnx)

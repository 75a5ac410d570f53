"""Nothing of an episode outlives it: an agent that plays episode A and then episode B asks its
models the same things, decides the same and records the same for B as a fresh agent that
plays B alone. ``start()`` begins an episode (the live loop, the world's Gym wrapper and a
user's own loop may reuse one agent), so every state an episode builds (a recurrent state, a
Subtask List, a mistake-check correction, a translation, a random generator, a step count)
must be reset there.

The models answer as a pure function of what they are asked, so any state carried over from
A shows as a different question, decision or record in B."""

from __future__ import annotations

import asyncio
import hashlib
import io
import json

import numpy as np
import pytest
from PIL import Image

from agrivln.agents import (
    METHODS,
    AlarmSettings,
    DepthHint,
    EpisodeStart,
    ScriptedModel,
    TraversabilityAlarm,
    make_agent,
)
from agrivln.data import Observation
from agrivln.models import Message
from agrivln.perception import DepthMap, Segments

STL = (
    "<thought>two</thought><subtask_list>["
    '{"step": 1, "subtask": "Walk to the {g}", "start_condition": "always", '
    '"end_condition": "The {g} is near"},'
    '{"step": 2, "subtask": "Stop at the {g}", "start_condition": "The {g} is near", '
    '"end_condition": "At the {g}"}]</subtask_list>'
)
EPISODES = {
    "A": ("Walk along the row to the red barrel and stop there.", "red barrel", (200, 60, 40)),
    "B": ("Go past the shed, turn left at the gate and stop by the well.", "well", (40, 90, 200)),
}


def _frame(colour: tuple[int, int, int], step: int) -> bytes:
    image = np.zeros((36, 64, 3), dtype=np.uint8)
    image[:] = colour
    image[:, (step * 7) % 60 : (step * 7) % 60 + 4] = 255  # a bar that moves with the step
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="JPEG", quality=85)
    return buf.getvalue()


def _digest(messages: list[Message]) -> int:
    h = hashlib.sha256()
    for m in messages:
        h.update(m.role.encode() + m.text.encode())
        for image in m.images:
            h.update(image)
    return int(h.hexdigest()[:8], 16)


def _llm(messages: list[Message]) -> str:
    text = "\n".join(m.text for m in messages)
    if "spoken_instruction" in text:
        goal = "well" if "well" in text else "red barrel"
        return f"<thought>t</thought><formal_instruction>Walk to the {goal}; stop.</formal_instruction>"
    goal = "well" if "well" in text else "red barrel"
    if "numbered" in text.lower() or "sub-instruction" in text.lower():
        return f"1. Walk to the {goal}\n2. Stop at the {goal}"
    return STL.replace("{g}", goal)


def _vlm(messages: list[Message]) -> str:
    text = "\n".join(m.text for m in messages)
    n = _digest(messages)
    if "<mistake>" in text:  # IMAC's checks: a mistake on some frames, with a fix
        if n % 3 == 0 and "well" in text:
            return "<mistake>yes</mistake><corrected_subtask>Stop by the well</corrected_subtask>"
        return "<thought>fine</thought><mistake>no</mistake>"
    action = ["[FORWARD]", "[LEFT ROTATE]", "[RIGHT ROTATE]", "[FORWARD]"][n % 4]
    state = ["Subtask NO.1 changes from pending to doing", "Subtask NO.1 keeps state of doing",
             "Subtask NO.1 changes from doing to done"][n % 3]  # fmt: skip
    return f"<thought>step {n % 97}</thought><action>{action}</action><state>{state}</state>"


class _Depth:
    """A depth estimator whose map depends on the frame only (the estimator interface)."""

    name = "frame-depth:"

    def estimate(self, image_jpeg: bytes) -> DepthMap:
        level = 1.0 + (hashlib.sha256(image_jpeg).digest()[0] % 50) / 10
        return DepthMap(np.full((36, 64), level, dtype=np.float32), "metric")


class _Segments:
    """A segmenter giving one mask over the lower half (the segmenter interface)."""

    name = "half:"

    def segment(self, image_jpeg: bytes) -> Segments:
        mask = np.zeros((1, 36, 64), dtype=bool)
        mask[0, 18:, :] = True
        return Segments(mask, ("ground",), (), self.name)


def _factory(method: str):
    """A function making (agent, [models]) of ``method`` with the models above."""

    def make():
        llm = ScriptedModel(_llm, name="llm")
        vlm = ScriptedModel(_vlm, name="vlm")
        if method in ("mde", "tea"):
            from agrivln.agents import method_options
            from agrivln.agents._methods import AgriVLNAgent

            # AgriVLN with the method's modules (its options from the method table), built
            # here around the test's own depth estimator and segmenter.
            options = method_options(method, None)
            if method == "mde":
                agent = AgriVLNAgent(
                    method=method, llm=llm, vlm=vlm, options=options,
                    depth_hint=DepthHint(_Depth(), "matrix"),
                )  # fmt: skip
            else:
                alarm = TraversabilityAlarm(_Segments(), vlm, AlarmSettings())
                agent = AgriVLNAgent(method=method, llm=llm, vlm=vlm, options=options, alarm=alarm)
            return agent, [llm, vlm]
        if method == "blind":  # the timer: 3 FORWARD steps, then STOP
            return make_agent(method, options={"steps": 3}), [llm, vlm]
        if method == "expert":  # the labels it answers
            from agrivln.actions import Action
            from agrivln.data import LabelInterval

            labels = (LabelInterval(Action.FORWARD, 0, 600), LabelInterval(Action.STOP, 600, 1600))
            return make_agent(method, labels=labels), [llm, vlm]
        return make_agent(method, llm=llm, vlm=vlm, seed=5), [llm, vlm]

    return make


async def _play(agent, episode: str, steps: int = 6) -> list[dict]:
    instruction, _goal, colour = EPISODES[episode]
    episode_id = f"farm_{1 if episode == 'A' else 2}"
    first = Observation(episode_id, 0, 0, _frame(colour, 0))
    await agent.start(EpisodeStart(instruction, episode_id, "farm", first))
    decisions = []
    for step in range(steps):
        obs = Observation(episode_id, step * 200, step, _frame(colour, step))
        d = await agent.act(obs)
        decisions.append(
            {
                "action": None if d.action is None else d.action.value,
                "thought": d.thought,
                "states": None if d.subtask_states is None else list(d.subtask_states),
                "raw": d.raw_text,
                "notes": list(d.notes),
            }
        )
    return decisions


def _asked(models, since: list[int]) -> list[list[tuple[str, str, int]]]:
    """What each model was asked after ``since`` calls: (role, text, images) per message."""
    out = []
    for model, n in zip(models, since, strict=True):
        out.append([[(m.role, m.text, len(m.images)) for m in c.messages] for c in model.calls[n:]])
    return out


@pytest.mark.parametrize("method", METHODS)
def test_a_reused_agent_plays_the_second_episode_as_a_fresh_one(method):
    make = _factory(method)

    async def reused():
        agent, models = make()
        await _play(agent, "A")
        since = [len(m.calls) for m in models]
        decisions = await _play(agent, "B")
        return decisions, _asked(models, since), agent.episode_record()

    async def fresh():
        agent, models = make()
        decisions = await _play(agent, "B")
        return decisions, _asked(models, [0] * len(models)), agent.episode_record()

    again_decisions, again_asked, again_record = asyncio.run(reused())
    alone_decisions, alone_asked, alone_record = asyncio.run(fresh())
    assert again_asked == alone_asked, "the models were asked other things in episode B"
    assert again_decisions == alone_decisions
    assert json.loads(json.dumps(again_record)) == json.loads(json.dumps(alone_record))


def test_the_compact_agent_s_decisions_depend_on_its_recurrent_state():
    """The check above means something for the end-to-end compact-v1 only if its recurrent
    state matters: the same frame with the same instruction gives other probabilities after
    six steps than at the first step."""
    probe = Observation("farm_1", 1200, 6, _frame((90, 160, 60), 3))

    async def after(steps: int) -> str:
        agent = make_agent("compact", options={"checkpoint": "compact-v1"})
        await _play(agent, "A", steps=steps)
        return (await agent.act(probe)).raw_text

    assert asyncio.run(after(6)) != asyncio.run(after(0))


def test_the_random_baseline_plays_each_episode_its_own_way():
    """The check above means something for the random baseline only if its draws depend on
    the episode: with one seed, episode A gets the same actions on every run and episode B
    other ones (24 uniform draws agree by chance once in 4**24)."""

    async def actions(episode: str) -> list:
        agent = make_agent("random", seed=5)
        return [d["action"] for d in await _play(agent, episode, steps=24)]

    first = asyncio.run(actions("A"))
    assert asyncio.run(actions("A")) == first
    assert asyncio.run(actions("B")) != first

"""TEA on a few world episodes with perfect perception and the expert's own decisions: the
alarm must not punish right answers (``benchmarks/tea_stops.py`` measures more episodes)."""

from __future__ import annotations

import asyncio

import pytest

from agrivln.actions import Action
from agrivln.agents import EpisodeStart, ScriptedModel, make_agent
from agrivln.data import Observation, load_dataset
from agrivln.models import ChatReply
from agrivln.perception import add_truth_root

STL = (
    '<thought>t</thought><subtask_list>[{"step": 1, "subtask": "Walk to the goal", '
    '"start_condition": "always", "end_condition": "The goal is reached"}]</subtask_list>'
)


@pytest.fixture(scope="module")
def played(tmp_path_factory) -> list[tuple[str, list[tuple[Action, bool]]]]:
    """For each of three episodes, (expert action, alarm) of every step up to its first STOP,
    played through ``tea`` with world: segments and labels."""
    from agrivln.world import generate_dataset

    root = tmp_path_factory.mktemp("tea_stops") / "syn"
    generate_dataset(root, 3, seed=11, size=(96, 54), workers=1, progress=False, segmentation=True)
    add_truth_root(root)
    out = []
    for episode in load_dataset(root).episodes:
        current = {"action": Action.FORWARD}

        def answer(messages, current=current) -> ChatReply:
            text = f"<thought>e</thought><action>{current['action'].value}</action><state>x</state>"
            return ChatReply(text=text, model="expert")

        agent = make_agent(
            "tea",
            llm=ScriptedModel(default=STL, name="stl"),
            vlm=ScriptedModel(answer, name="expert"),
            options={"segmenter": "world:", "classifier_vlm": "world:"},
        )
        assert episode.frames is not None
        steps = []

        async def play(agent=agent, episode=episode, current=current, steps=steps) -> None:
            first = Observation(episode.id, 0, 0, episode.frames.jpeg(0))
            await agent.start(EpisodeStart.of(episode, first))
            for step, time_ms in enumerate(range(0, episode.labels[-1].end_ms, 200)):
                action = next(
                    iv.action for iv in episode.labels if iv.start_ms <= time_ms < iv.end_ms
                )
                current["action"] = action
                obs = Observation(episode.id, time_ms, step, episode.frames.jpeg(time_ms))
                decision = await agent.act(obs)
                steps.append((action, bool(decision.extra["traversability"]["alarm"])))
                if action is Action.STOP:
                    return

        asyncio.run(play())
        out.append((episode.id, steps))
    return out


def test_the_alarm_rarely_fires_on_the_experts_forward_steps(played):
    """Walking the expert's route (which keeps clear of what cannot be crossed) seldom meets
    non-walkable ground inside the trapezoid: at most 10% of FORWARD steps alarm."""
    forward = [alarm for _, steps in played for action, alarm in steps if action is Action.FORWARD]
    assert forward and sum(forward) <= 0.1 * len(forward)


def test_the_alarm_fires_on_at_most_a_tenth_of_correct_stops(played):
    """Issue 30's bar: with the world's ground truth and the expert's decisions, TEA alarms on
    at most 10% of correct stops, with the authors' thresholds."""
    stops = [steps[-1] for _, steps in played]
    assert all(action is Action.STOP for action, _ in stops)
    assert sum(alarm for _, alarm in stops) <= 0.1 * len(stops)

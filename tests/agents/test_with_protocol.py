"""An AgriVLN episode through the protocol's replay session, as the runner drives it."""

from __future__ import annotations

import asyncio

from agrivln.actions import Action
from agrivln.agents import EpisodeStart, ScriptedModel, make_agent
from agrivln.data import load_dataset
from agrivln.protocol import ReplaySession

STL = (
    "<thought>Two.</thought><subtask_list>["
    '{"step": 1, "subtask": "Walk along the crop row", "start_condition": "always", "end_condition": "At the shed"},'
    '{"step": 2, "subtask": "Turn left and stop by the red door", "start_condition": "At the shed", "end_condition": "At the door"}'
    "]</subtask_list>"
)


def expert(messages) -> str:
    """Answers like a perfect model would for the factory's default labels (by frame order)."""
    expert.n += 1
    t = (expert.n - 1) * 0.2
    if t < 3.0:
        action = "[FORWARD]"
    elif t < 4.0:
        action = "[LEFT ROTATE]"
    elif t < 6.0:
        action = "[FORWARD]"
    else:
        action = "[STOP]"
    state = {
        0: "Subtask NO.1 changes from pending to doing",
        15: "Subtask NO.1 changes from doing to done",
        16: "Subtask NO.2 changes from pending to doing",
        30: "Subtask NO.2 changes from doing to done",
    }.get(expert.n - 1, "Subtask NO.1 keeps state of doing")
    return f"<thought>t={t:.1f}</thought><action>{action}</action><state>{state}</state>"


def test_agrivln_scores_through_a_replay_session(episode_factory) -> None:
    episode_factory("farm_1")
    (episode,) = load_dataset(episode_factory.root).episodes
    expert.n = 0
    vlm = ScriptedModel(expert)
    agent = make_agent("agrivln", llm=ScriptedModel([STL]), vlm=vlm)

    async def go():
        session = ReplaySession(episode)
        await agent.start(EpisodeStart.of(episode, session.observation()))
        session.begin(len(agent.subtask_list))
        while not session.finished:
            decision = await agent.act(session.observation())
            session.submit(decision.action, decision.subtask_states)
        return session

    session = asyncio.run(go())
    score = session.score()
    assert score.outcome == "stop" and score.sr == 1
    assert (score.isr_done, score.isr_total) == (2, 2)
    assert session.answers[-1].action is Action.STOP
    # Every observation sent its frame to the VLM.
    assert all(call.images and call.images[0][:2] == b"\xff\xd8" for call in vlm.calls)

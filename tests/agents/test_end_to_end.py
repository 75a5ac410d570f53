"""AgriVLN end to end through a real OpenAI-compatible HTTP server on 127.0.0.1."""

from __future__ import annotations

import asyncio
import base64
import io

from PIL import Image

from agrivln.actions import Action
from agrivln.agents import check_agent, make_agent
from agrivln.data import Observation
from chat_server import Fault, Reply
from factory import episode_start
from server_model import server_model

STL = (
    "<thought>Two pieces.</thought>\n<subtask_list>[\n"
    '{"step": 1, "subtask": "Walk along the crop row", "start_condition": "always", '
    '"end_condition": "The shed is reached"},\n'
    '{"step": 2, "subtask": "Turn left at the shed and stop by the red door", '
    '"start_condition": "The shed is reached", "end_condition": "The robot is at the red door"},\n'
    "]</subtask_list>"
)


def _jpeg() -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (64, 36), (90, 140, 60)).save(buf, format="JPEG")
    return buf.getvalue()


def test_agrivln_runs_against_a_chat_completions_server(chat_server) -> None:
    chat_server.push(
        STL,
        Fault.status(503),  # retried by the backend, invisible to the agent
        "<thought>Row ahead.</thought><action>[FORWARD]</action>"
        "<state>Subtask NO.1 changes from pending to doing</state>",
        Fault.html_200(),
        "<thought>At the shed.</thought><action>[LEFT ROTATE]</action>"
        "<state>Subtask NO.1 changes from doing to done</state>",
        Reply(
            "<thought>Door.</thought><action>[STOP]</action>"
            "<state>Subtask NO.2 changes from done to doing</state>"
        ),
    )
    model = server_model(chat_server)
    agent = make_agent("agrivln", llm=model, vlm=model)
    jpeg = _jpeg()

    async def go():
        await agent.start(
            episode_start(
                "Walk along the crop row, then turn left at the shed and stop by the red door.",
                jpeg,
            )
        )
        out = []
        for step in range(3):
            out.append(await agent.act(Observation("farm_1", step * 200, step, jpeg)))
        return out

    decisions = asyncio.run(go())
    # The 503 and the HTML page with status 200 are retried by the backend.
    assert [d.action for d in decisions] == [Action.FORWARD, Action.LEFT_ROTATE, Action.STOP]
    assert [d.subtask_states for d in decisions] == [
        ("doing", "pending"),
        ("done", "pending"),
        ("done", "pending"),  # "from done to doing" is illegal: recorded and ignored
    ]
    assert any("state change rejected" in n for n in decisions[-1].notes)
    record = agent.episode_record()
    assert record["fallback_used"] is False and len(record["subtask_list"]) == 2
    # The frame travelled as a base64 JPEG data URL; the list as text.
    step_requests = [r for r in chat_server.requests if r.image_urls]
    assert step_requests, "no request carried an image"
    url = step_requests[0].image_urls[0]
    assert url.startswith("data:image/jpeg;base64,")
    Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).verify()
    assert '"state": "pending"' in step_requests[0].text
    assert "Walk along the crop row" in chat_server.requests[0].text
    assert decisions[0].usage.input_tokens > 0


def test_check_agent_through_the_server(chat_server) -> None:
    """The battery of bad replies, sent over HTTP, through the real backend, for one method."""
    from agrivln.agents._check import DECISION_BATTERY

    battery = dict(DECISION_BATTERY)

    def responder(request):
        text = request.text
        for name in ("empty", "html", "two changes", "stop at first step"):
            if f"CASE={name}" in text:
                return battery[name] or Fault.html_200()
        return "<action>[FORWARD]</action>"

    chat_server.responder = responder
    model = server_model(chat_server)
    agent = make_agent("vlm", vlm=model)
    jpeg = _jpeg()

    async def go():
        out = []
        for i, name in enumerate(("html", "two changes", "stop at first step")):
            await agent.start(episode_start(f"CASE={name}", jpeg))
            out.append(await agent.act(Observation("farm_1", i * 200, i, jpeg)))
        return out

    html, two, stop = asyncio.run(go())
    assert html.action is None
    assert two.action is Action.LEFT_ROTATE
    assert stop.action is Action.STOP
    # And the scripted conformance check still passes for the same method.
    check_agent(lambda llm, vlm: make_agent("vlm", vlm=vlm))

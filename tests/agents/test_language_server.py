"""The translator and the mistake check through a real OpenAI-compatible server on 127.0.0.1."""

from __future__ import annotations

import asyncio
import base64

from agrivln.actions import Action
from agrivln.agents import make_agent
from agrivln.data import Observation
from chat_server import Fault, Reply
from factory import episode_start, jpeg_bytes
from server_model import server_model

INSTRUCTION = "Um, so walk along the crop row, then turn left at the shed and stop by the red door."
FORMAL = "Walk forward along the crop row to the shed. Turn left at the shed. Stop by the red door."
STL = (
    "<thought>Two pieces.</thought><subtask_list>["
    '{"step": 1, "subtask": "Walk along the crop row", "start_condition": "always", '
    '"end_condition": "The shed is reached"},'
    '{"step": 2, "subtask": "Turn left at the shed and stop by the red door", '
    '"start_condition": "The shed is reached", "end_condition": "At the red door"}]</subtask_list>'
)


def test_tara_over_http_translation_reaches_the_subtask_list(chat_server) -> None:
    """The translator (its own model name) answers after a 503; the STL request carries the
    translation; a step's odd reply is read or recorded and the episode goes on."""
    chat_server.push(
        Fault.status(503),  # retried by the backend
        f"<thought>Filler removed.</thought>\n<formal_instruction>{FORMAL}",  # unclosed tag
        STL,
        Fault.html_200(),  # retried by the backend
        "<action>[FORWARD]</action><state>Subtask NO.1 changes from pending to doing</state>",
        Reply("I would go [LEFT ROTATE] now."),
    )
    translator = server_model(chat_server, "translator-model")
    model = server_model(chat_server)
    agent = make_agent("tara", llm=model, vlm=model, translator=translator)

    async def go():
        await agent.start(episode_start(INSTRUCTION))
        out = [await agent.act(Observation("farm_1", i * 200, i, jpeg_bytes())) for i in range(2)]
        await translator.aclose()
        await model.aclose()
        return out

    decisions = asyncio.run(go())
    assert [d.action for d in decisions] == [Action.FORWARD, Action.LEFT_ROTATE]
    bodies = [r.body for r in chat_server.requests]
    translate_request = next(b for b in bodies if "<spoken_instruction>" in str(b))
    assert translate_request["model"] == "translator-model"
    stl_request = next(
        r for r in chat_server.requests if "Subtask List" in r.text and not r.image_urls
    )
    assert FORMAL in stl_request.text and "Um, so" not in stl_request.text
    record = agent.episode_record()
    assert record["translation"]["translation"] == FORMAL
    assert record["translation"]["original"] == INSTRUCTION
    assert record["models"]["translator"] == "openai:translator-model"
    assert agent.start_usage.calls == 2 and agent.start_usage.input_tokens > 0


def test_imac_over_http_corrects_at_step_0_and_at_a_step(chat_server) -> None:
    """Frame 0 travels with the instruction check; its correction reaches the STL; a step's
    check corrects subtask 2, seen by the next step's decision; an HTML check reply is
    recorded as unusable."""
    fixed = INSTRUCTION.replace("red door", "blue door")
    frame0 = jpeg_bytes(colour=(10, 20, 200))
    steps = {"n": 0}

    def responder(request):
        text = request.text
        if "Does the instruction contain a mistake?" in text:
            return (
                "<thought>The door is blue.</thought><mistake>yes</mistake>"
                f"<corrected_instruction>{fixed}</corrected_instruction>"
            )
        if "<subtask_list>" in text and not request.image_urls:
            return STL.replace("red door", "blue door")
        if "Does the subtask's description contain a mistake?" in text:
            if "NO.2" in text:
                return (
                    "<mistake>yes</mistake><corrected_subtask>Turn right at the shed and stop "
                    "by the blue door</corrected_subtask>"
                )
            # Once, to the first check of NO.1 (step 0's or step 1's: decision and check run
            # at once, so which arrives first varies), an error page as the text; keyed on the
            # decisions answered so far it was no page at all when the load reordered them.
            if not steps.get("page"):
                steps["page"] = 1
                return "<html><body><h1>502 Bad Gateway</h1></body></html>"
            return "<mistake>no</mistake>"
        steps["n"] += 1
        n = steps["n"]
        if n == 1:
            return "<action>[FORWARD]</action><state>Subtask NO.1 changes from pending to doing</state>"
        if n == 2:
            return (
                "<action>[FORWARD]</action><state>Subtask NO.1 changes from doing to done</state>"
            )
        return "<action>[RIGHT ROTATE]</action><state>Subtask NO.2 changes from pending to doing</state>"

    chat_server.responder = responder
    model = server_model(chat_server)
    agent = make_agent("imac", llm=model, vlm=model)

    async def go():
        await agent.start(episode_start(INSTRUCTION, frame0))
        out = [await agent.act(Observation("farm_1", i * 200, i, jpeg_bytes())) for i in range(4)]
        await model.aclose()
        return out

    decisions = asyncio.run(go())
    first = chat_server.requests[0]
    assert "Does the instruction contain a mistake?" in first.text
    assert base64.b64decode(first.image_urls[0].split(",", 1)[1]) == frame0
    stl = next(r for r in chat_server.requests if "<subtask_list>" in r.text and not r.image_urls)
    assert "blue door" in stl.text and "red door" not in stl.text
    decision_texts = [r.text for r in chat_server.requests if "Choose the next action" in r.text]
    assert "Turn left at the shed" in decision_texts[2]
    assert "Turn right at the shed" in decision_texts[3]
    assert [d.action for d in decisions][:3] == [
        Action.FORWARD,
        Action.FORWARD,
        Action.RIGHT_ROTATE,
    ]
    record = agent.episode_record()["mistake_check"]
    assert [c["target"] for c in record["corrections"]] == ["instruction", "subtask"]
    assert record["corrections"][1]["step"] == 2 and record["corrections"][1]["subtask"] == 2
    assert record["unusable_checks"] == 1
    # Decision and check run at once, so which early step's check got the page may vary.
    assert sum(any("mistake check unusable" in n for n in d.notes) for d in decisions) == 1
    assert all(d.usage.calls == 2 for d in decisions)

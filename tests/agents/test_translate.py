"""T-araVLN's instruction translator: the reader, and the translation reaching the Subtask List."""

from __future__ import annotations

import asyncio

import pytest

from agrivln.agents import (
    ScriptedModel,
    check_agent,
    load_prompt,
    make_agent,
    method_info,
    read_translation,
)
from agrivln.data import Observation
from factory import episode_start

SPOKEN = (
    "Okay so, um, go straight ahead a bit, it's muddy, sorry, then turn left, no wait, right "
    "at the blue barrel and stop at the gate."
)
FORMAL = (
    "Go to the gate and stop there. Walk forward to the blue barrel. Turn right at the blue "
    "barrel. Walk forward to the gate and stop."
)
GOOD = f"<thought>The goal is the gate; left was corrected to right.</thought>\n<formal_instruction>{FORMAL}</formal_instruction>"
STL = (
    "<thought>Two pieces.</thought><subtask_list>["
    '{"step": 1, "subtask": "Walk forward to the blue barrel", "start_condition": "always", '
    '"end_condition": "The blue barrel is reached"},'
    '{"step": 2, "subtask": "Turn right and walk to the gate and stop", "start_condition": '
    '"The blue barrel is reached", "end_condition": "The robot is at the gate"}]</subtask_list>'
)
DECIDE = (
    "<thought>ok</thought><action>[FORWARD]</action>"
    "<state>Subtask NO.1 changes from pending to doing</state>"
)
JPEG = b"\xff\xd8\xff\xe0jpeg\xff\xd9"


@pytest.mark.parametrize(
    ("reply", "source"),
    [
        (GOOD, "tag"),
        (f"<thought>short</thought><formal_instruction>{FORMAL}", "tag"),  # unclosed
        (f"<think>hmm, left or right?</think>{GOOD}", "tag"),
        (f"<thought>x</thought><Formal Instruction>{FORMAL}</Formal Instruction>", "tag"),
        (f"<thought>x</thought><translation>{FORMAL}</translation>", "alias"),
        (f"Sure.\n\nFormal instruction: {FORMAL}\n\nHope this helps!", "line"),
        (f"Here it is:\n```\n{FORMAL}\n```", "fence"),
        (FORMAL, "whole"),
        (f'<formal_instruction>"{FORMAL}"</formal_instruction>', "tag"),
        # T-araVLN's own answer format (its translator.py): <thought> then <after_instruction>.
        (f"<thought> x </thought>\n<after_instruction> {FORMAL} </after_instruction>", "tag"),
        (f"<After Instruction>{FORMAL}", "tag"),
    ],
)
def test_the_reader_takes_the_translation_from_each_form(reply: str, source: str) -> None:
    """Each documented form gives the formal instruction, whitespace collapsed, quotes off."""
    read = read_translation(reply, SPOKEN)
    assert read.problem is None, read
    assert read.text == " ".join(FORMAL.split())
    assert read.source == source
    if reply.startswith("<thought>The goal"):
        assert read.thought == "The goal is the gate; left was corrected to right."


@pytest.mark.parametrize(
    ("reply", "problem"),
    [
        ("", "no formal instruction"),
        ("<thought>I am not sure what to write.</thought>", "no formal instruction"),
        ("<html><body><h1>502 Bad Gateway</h1></body></html>", "no formal instruction"),
        ("<formal_instruction></formal_instruction>", "no formal instruction"),
        ("<after_instruction>\ufffd\x02\ufffd7p owc \ufffd</after_instruction>", "no instruction"),
        (
            f"Formal instruction: <before_instruction>{SPOKEN}</before_instruction>",
            "repeats the instruction's input markup",
        ),
        ("<formal_instruction>" + "walk on and on " * 200 + "</formal_instruction>", "times the"),
        ("<think>the model was cut while thinking about the gate", "no formal instruction"),
        (
            f"Formal instruction: <spoken_instruction>{SPOKEN}</spoken_instruction>",
            "repeats the instruction's input markup",
        ),
    ],
)
def test_odd_replies_are_unusable_not_errors(reply: str, problem: str) -> None:
    """Replies with nothing usable give a problem (never an exception) and no text."""
    read = read_translation(reply, SPOKEN)
    assert read.problem is not None and problem in read.problem
    assert read.text == ""


def test_the_prompt_states_t_aravlns_five_principles_and_the_tags() -> None:
    """The shipped prompt carries T-araVLN's five principles, representational rotation and
    movement (an end said as what the camera will show) and the task / "To achieve this"
    split included, with a worked example in the answer's own form."""
    text = " ".join(load_prompt("translate").text.split())
    for phrase in (
        "Leave out what does not steer the robot",
        "Keep what the speaker finally meant",
        "Put the goal first, then the moves",
        '"Your task is to"',
        '"To achieve this,"',
        "End every turn with what the camera sees",
        "in the middle of your view, left to right",
        "End every walk with what the camera sees",
        "so close that it fills your whole view",
        "no numbered or bulleted list",
        "<thought>",
        "<formal_instruction>",
        "<spoken_instruction>${instruction}</spoken_instruction>",
    ):
        assert phrase in text, phrase
    assert load_prompt("translate").fields == ("instruction",)
    example = text.split("a good answer is:")[1].split("=== user ===")[0]
    read = read_translation(example)
    assert read.problem is None and read.source == "tag"
    assert read.text.startswith("Your task is to go to the water tank. To achieve this,")
    assert "in the middle of your view" in read.text and "fills your whole view" in read.text


def _run(agent, steps: int = 1):
    async def go():
        await agent.start(episode_start(SPOKEN))
        return [await agent.act(Observation("farm_1", i * 200, i, JPEG)) for i in range(steps)]

    return asyncio.run(go())


def test_the_translation_reaches_the_subtask_list_and_the_record() -> None:
    """With translate=true the STL is asked about the translation, not the spoken text, and
    the episode record keeps the original, the translation and the thought."""
    llm = ScriptedModel([GOOD, STL], name="llm")
    vlm = ScriptedModel(default=DECIDE, name="vlm")
    agent = make_agent("agrivln", llm=llm, vlm=vlm, options={"translate": "true"})
    decisions = _run(agent)
    assert len(llm.calls) == 2
    assert "<spoken_instruction>" + SPOKEN in llm.calls[0].text
    stl_call = llm.calls[1].text
    assert FORMAL in stl_call and "muddy" not in stl_call
    record = agent.episode_record()
    assert record["translation"]["original"] == SPOKEN
    assert record["translation"]["translation"] == FORMAL
    assert record["translation"]["thought"].startswith("The goal is the gate")
    assert record["translation"]["used"] is True
    assert record["instruction_used"] == FORMAL
    assert record["replies"] == {"translate": {"read": 1, "unreadable": 0}}
    assert record["models"]["translator"] == "llm"
    assert record["subtask_list"][0]["subtask"] == "Walk forward to the blue barrel"
    assert set(record["prompt_hashes"]) == {"translate", "stl", "stl_retry", "decision"}
    assert record["prompt_hashes"]["translate"] == load_prompt("translate").sha256
    # The translator's call is counted with the start (two calls before the first step).
    assert agent.start_usage.calls == 2
    assert decisions[0].usage.calls == 1


def test_tara_always_translates_with_its_own_translator_model() -> None:
    """``tara`` is AgriVLN with translate on; a separate translator model gets that call."""
    translator = ScriptedModel([GOOD], name="translator")
    llm = ScriptedModel([STL], name="llm")
    vlm = ScriptedModel(default=DECIDE, name="vlm")
    agent = make_agent("tara", llm=llm, vlm=vlm, translator=translator)
    _run(agent)
    assert len(translator.calls) == 1 and len(llm.calls) == 1
    assert FORMAL in llm.calls[0].text
    record = agent.episode_record()
    assert record["method"] == "tara" and record["options"]["translate"] is True
    assert record["models"]["translator"] == "translator"
    assert method_info("tara").prompts == ("translate", "stl", "stl_retry", "decision")


def test_an_unusable_translation_keeps_the_original_and_the_episode_goes_on() -> None:
    """A reply with no translation is recorded as unusable; the STL gets the spoken text."""
    llm = ScriptedModel(["<html>502 Bad Gateway</html>", STL], name="llm")
    vlm = ScriptedModel(default=DECIDE, name="vlm")
    agent = make_agent("tara", llm=llm, vlm=vlm)
    decisions = _run(agent, steps=2)
    assert [d.action is not None for d in decisions] == [True, True]
    assert SPOKEN in llm.calls[1].text
    record = agent.episode_record()["translation"]
    assert record["used"] is False and record["translation"] is None
    assert "no formal instruction" in record["problem"]
    assert record["raw_reply"] == "<html>502 Bad Gateway</html>"
    # The start's unreadable reply is a note of the first step, and counted.
    assert decisions[0].notes[0].startswith("translation unusable: no formal instruction")
    assert not any("translation" in n for n in decisions[1].notes)
    assert agent.episode_record()["replies"] == {"translate": {"read": 0, "unreadable": 1}}


@pytest.mark.parametrize("over", [0, 1], ids=["at-the-bound", "one-past"])
def test_a_runaway_translation_keeps_the_original_instruction(over: int) -> None:
    """A translation up to MAX_GROWTH times the spoken instruction plus 400 characters is used;
    one character more is a model rambling on: recorded as unusable, and the Subtask List is
    asked about the spoken instruction."""
    from agrivln.agents._translate import MAX_GROWTH

    length = int(MAX_GROWTH * len(SPOKEN) + 400) + over
    text = ("Walk forward to the gate and stop there. " * 100)[: length - 1] + "."
    llm = ScriptedModel(
        [f"<thought>t</thought><formal_instruction>{text}</formal_instruction>", STL], name="llm"
    )
    agent = make_agent("tara", llm=llm, vlm=ScriptedModel(default=DECIDE, name="vlm"))
    _run(agent)
    record = agent.episode_record()["translation"]
    if over:
        assert record["used"] is False and record["translation"] is None
        assert f"the translation has {length} characters" in record["problem"]
        assert SPOKEN in llm.calls[1].text and text not in llm.calls[1].text
    else:
        assert record["used"] is True and record["translation"] == text
        assert text in llm.calls[1].text


def test_translate_on_a_method_without_a_subtask_list_is_refused() -> None:
    """The modules belong to the AgriVLN family; elsewhere the option is a clear error."""
    with pytest.raises(ValueError, match="applies to the methods agrivln, tara, imac"):
        make_agent("vlm", vlm=ScriptedModel(), options={"translate": True})


def test_tara_passes_check_agent_with_bad_translations() -> None:
    """The conformance battery, with the translator answering each bad reply too."""
    check_agent(lambda llm, vlm: make_agent("tara", llm=llm, vlm=vlm))


def test_only_quotes_wrapping_the_whole_text_are_dropped() -> None:
    """Quotes come off only in pairs around the whole text: a quote at one end only (a
    quoted word ending the instruction) keeps every character."""
    from agrivln.agents._tags import clean_text

    assert clean_text('"Walk to the gate"') == "Walk to the gate"
    assert clean_text('Stop at the sign that says "gate"') == 'Stop at the sign that says "gate"'
    assert clean_text('"Gate" is where you stop') == '"Gate" is where you stop'
    text = 'Walk forward and stop at the sign reading "gate"'
    read = read_translation(f"<formal_instruction>{text}</formal_instruction>", SPOKEN)
    assert read.text == text

"""Each method on a scripted in-process model, the registry and the conformance check."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path
from typing import Any

import pytest

from agrivln.actions import AGENT_ACTIONS, Action
from agrivln.agents import (
    METHODS,
    AgentCheckError,
    AgentOptions,
    Decision,
    ScriptedModel,
    check_agent,
    load_prompt,
    make_agent,
    method_info,
    split_instruction,
)
from agrivln.data import Observation
from agrivln.models import ChatReply
from factory import BareAgent, episode_start

INSTRUCTION = "Walk along the crop row, then turn left at the shed and stop by the red door."
STL_REPLY = (
    "<thought>Three pieces.</thought><subtask_list>["
    '{"step": 1, "subtask": "Walk along the crop row", "start_condition": "always", "end_condition": "The shed is reached"},'
    '{"step": 2, "subtask": "Turn left at the shed", "start_condition": "The shed is reached", "end_condition": "The red door is ahead"},'
    '{"step": 3, "subtask": "Walk to the red door and stop", "start_condition": "The red door is ahead", "end_condition": "At the red door"}'
    "]</subtask_list>"
)
JPEG = b"\xff\xd8\xff\xe0fake-jpeg-bytes\xff\xd9"


def obs(step: int) -> Observation:
    return Observation(episode_id="farm_1", time_ms=step * 200, step=step, image_jpeg=JPEG)


def run(agent, steps: int) -> list[Decision]:
    async def go() -> list[Decision]:
        await agent.start(episode_start(INSTRUCTION, JPEG))
        return [await agent.act(obs(i)) for i in range(steps)]

    return asyncio.run(go())


def step_reply(action: str, state: str = "") -> str:
    tail = f"<state>{state}</state>" if state else ""
    return f"<thought>looking</thought><action>{action}</action>{tail}"


def test_agrivln_decomposes_once_and_follows_the_states() -> None:
    llm = ScriptedModel([STL_REPLY], name="llm")
    vlm = ScriptedModel(
        [
            step_reply("[FORWARD]", "Subtask NO.1 changes from pending to doing"),
            step_reply("[FORWARD]", "Subtask NO.1 keeps state of doing"),
            step_reply("[LEFT ROTATE]", "Subtask NO.3 changes from pending to doing"),  # illegal
            step_reply("[LEFT ROTATE]", "Subtask NO.1 changes from doing to done"),
            step_reply("[FORWARD]", "Subtask NO.2 changes from pending to doing"),
            step_reply("[STOP]", "Subtask NO.2 changes from doing to done"),
        ],
        name="vlm",
    )
    agent = make_agent("agrivln", llm=llm, vlm=vlm)
    decisions = run(agent, 6)
    assert len(llm.calls) == 1 and len(vlm.calls) == 6
    assert [d.action for d in decisions] == [
        Action.FORWARD,
        Action.FORWARD,
        Action.LEFT_ROTATE,
        Action.LEFT_ROTATE,
        Action.FORWARD,
        Action.STOP,
    ]
    assert [d.subtask_states for d in decisions] == [
        ("doing", "pending", "pending"),
        ("doing", "pending", "pending"),
        ("doing", "pending", "pending"),
        ("done", "pending", "pending"),
        ("done", "doing", "pending"),
        ("done", "done", "pending"),
    ]
    assert any("state change rejected" in n for n in decisions[2].notes)
    assert decisions[2].extra["rejected_changes"][0]["applied"] is False
    assert decisions[0].extra["state_change"] == "Subtask NO.1 changes from pending to doing"
    # STOP passes through although subtask 3 is not done (the paper's behaviour).
    assert decisions[-1].action is Action.STOP
    # The frame goes to the VLM as an image; the list with its states as text.
    first = vlm.calls[0]
    assert first.images == (JPEG,)
    assert '"state": "pending"' in first.text and "Walk along the crop row" in first.text
    assert '"state": "doing"' in vlm.calls[1].text
    assert INSTRUCTION in llm.calls[0].text
    assert decisions[0].prompt_hash == load_prompt("decision").sha256
    assert decisions[0].raw_text.startswith("<thought>looking</thought><action>[FORWARD]")
    assert decisions[0].usage.calls == 1 and decisions[0].usage.output_tokens > 0


def test_agrivln_episode_record_is_json_ready() -> None:
    llm = ScriptedModel([STL_REPLY])
    vlm = ScriptedModel(
        default=step_reply("[FORWARD]", "Subtask NO.1 changes from pending to doing")
    )
    agent = make_agent("agrivln", llm=llm, vlm=vlm)
    run(agent, 2)
    record = json.loads(json.dumps(agent.episode_record()))
    assert record["method"] == "agrivln"
    assert len(record["subtask_list"]) == 3
    assert record["subtask_list"][0]["subtask"] == "Walk along the crop row"
    assert record["decomposition_raw_reply"] == STL_REPLY
    assert record["decomposition_thought"] == "Three pieces."
    assert record["fallback_used"] is False and record["warnings"] == []
    assert set(record["prompt_hashes"]) == {"stl", "stl_retry", "decision"}
    assert record["start_usage"]["calls"] == 1
    assert record["final_states"] == ["doing", "pending", "pending"]
    assert record["state_changes_rejected"] == 1  # the second "pending to doing"
    assert agent.prompt_hashes == record["prompt_hashes"]
    assert agent.subtask_list is not None and len(agent.subtask_list) == 3


def test_stl_retries_once_showing_the_problem_then_uses_the_list() -> None:
    llm = ScriptedModel(["<html>oops</html>", STL_REPLY])
    vlm = ScriptedModel(default=step_reply("[FORWARD]"))
    agent = make_agent("agrivln", llm=llm, vlm=vlm)
    run(agent, 1)
    assert len(llm.calls) == 2
    retry = llm.calls[1]
    assert retry.messages[-2].role == "assistant" and retry.messages[-2].text == "<html>oops</html>"
    assert "no JSON list was found" in retry.messages[-1].text
    record = agent.episode_record()
    assert record["fallback_used"] is False
    assert len(record["decomposition_attempts"]) == 2
    assert any("attempt 2" in w for w in record["warnings"])


def test_stl_falls_back_to_the_whole_instruction() -> None:
    llm = ScriptedModel(["", '<subtask_list>[{"step": 1, "subtask": '])
    vlm = ScriptedModel(
        default=step_reply("[FORWARD]", "Subtask NO.1 changes from pending to doing")
    )
    agent = make_agent("agrivln", llm=llm, vlm=vlm)
    decisions = run(agent, 1)
    record = agent.episode_record()
    assert record["fallback_used"] is True
    assert "cut off" in record["fallback_reason"]
    assert record["subtask_list"] == [
        {
            "step": 1,
            "subtask": INSTRUCTION,
            "start_condition": "always",
            "end_condition": "Everything the instruction asks for is done",
        }
    ]
    assert decisions[0].subtask_states == ("doing",)


def test_no_retry_when_options_say_so() -> None:
    llm = ScriptedModel([""])
    agent = make_agent(
        "agrivln", llm=llm, vlm=ScriptedModel(default="[FORWARD]"), options={"stl_retries": 0}
    )
    run(agent, 1)
    assert len(llm.calls) == 1 and agent.episode_record()["fallback_used"]


def test_unreadable_reply_gives_no_action_and_keeps_the_raw_text() -> None:
    html = "<html><body>502</body></html>"
    agent = make_agent("agrivln", llm=ScriptedModel([STL_REPLY]), vlm=ScriptedModel([html]))
    (d,) = run(agent, 1)
    assert d.action is None and d.raw_text == html
    assert d.subtask_states == ("pending", "pending", "pending")
    assert any("judged wrong" in n or "counts as wrong" in n for n in d.notes)


def test_stop_guard_is_off_by_default_and_refuses_early_stop_when_on() -> None:
    stop = step_reply("[STOP]", "Subtask NO.1 changes from pending to doing")
    for guard, expected in ((False, Action.STOP), (True, Action.FORWARD)):
        agent = make_agent(
            "agrivln",
            llm=ScriptedModel([STL_REPLY]),
            vlm=ScriptedModel([stop]),
            options=AgentOptions(stop_guard=guard),
        )
        (d,) = run(agent, 1)
        assert d.action is expected
        assert any("stop guard" in n for n in d.notes) is guard
    # With every subtask done the guard lets STOP through.
    llm = ScriptedModel(
        [
            '<subtask_list>[{"step": 1, "subtask": "Go", "start_condition": "always", "end_condition": "x"}]</subtask_list>'
        ]
    )
    vlm = ScriptedModel(
        [
            step_reply("[FORWARD]", "Subtask NO.1 changes from pending to doing"),
            step_reply("[STOP]", "Subtask NO.1 changes from doing to done"),
        ]
    )
    agent = make_agent("agrivln", llm=llm, vlm=vlm, options={"stop_guard": True})
    assert run(agent, 2)[-1].action is Action.STOP


def test_vlm_method_gets_the_instruction_and_no_list() -> None:
    vlm = ScriptedModel(
        [step_reply("[RIGHT ROTATE]", "Subtask NO.1 changes from pending to doing")]
    )
    agent = make_agent("vlm", vlm=vlm)
    (d,) = run(agent, 1)
    assert d.action is Action.RIGHT_ROTATE and d.subtask_states is None
    assert INSTRUCTION in vlm.calls[0].text and vlm.calls[0].images == (JPEG,)
    assert "Subtask List" not in vlm.calls[0].text
    assert agent.subtask_list is None
    assert agent.episode_record()["subtask_list"] is None
    assert set(agent.prompt_hashes) == {"decision_instruction"}


def test_sia_splits_by_rules_without_a_model() -> None:
    vlm = ScriptedModel(
        default=step_reply("[FORWARD]", "Subtask NO.1 changes from pending to doing")
    )
    agent = make_agent("sia", vlm=vlm)
    (d,) = run(agent, 1)
    assert [s.description for s in agent.subtask_list.subtasks] == [
        "Walk along the crop row",
        "turn left at the shed and stop by the red door",
    ]
    assert d.subtask_states == ("doing", "pending")
    record = agent.episode_record()
    assert record["decomposition_source"] == "sia" and record["decomposition_raw_reply"] is None
    assert (
        record["subtask_list"][1]["start_condition"] == record["subtask_list"][0]["end_condition"]
    )


@pytest.mark.parametrize(
    ("instruction", "pieces"),
    [
        ("Go straight. Turn left at the barn.", ["Go straight", "Turn left at the barn"]),
        ("Walk 2.5 m forward and then stop.", ["Walk 2.5 m forward", "stop"]),
        ("Walk until you reach the gate, then stop", ["Walk", "until you reach the gate", "stop"]),
        (
            "Once you pass the tractor turn right; after that stop.",
            ["Once you pass the tractor turn right", "stop"],
        ),
        ("Go ahead and when you see the well, stop!", ["Go ahead", "when you see the well, stop"]),
        ("Then then then.", ["Then then then."]),
        ("Follow the path", ["Follow the path"]),
        (
            "Move forward. Afterwards turn right. Finally stop next to the hens",
            ["Move forward", "turn right", "Finally stop next to the hens"],
        ),
    ],
)
def test_split_instruction_rules(instruction: str, pieces: list[str]) -> None:
    assert split_instruction(instruction) == pieces


def test_dillm_reads_a_plain_list_and_falls_back() -> None:
    llm = ScriptedModel(
        ["1. Walk along the crop row\n2. Turn left at the shed\n3. Stop by the red door"]
    )
    vlm = ScriptedModel(default=step_reply("[FORWARD]"))
    agent = make_agent("dillm", llm=llm, vlm=vlm)
    run(agent, 1)
    assert len(agent.subtask_list) == 3
    assert "numbered list" in llm.calls[0].text and INSTRUCTION in llm.calls[0].text
    assert agent.episode_record()["decomposition_source"] == "dillm"
    agent = make_agent("dillm", llm=ScriptedModel([""]), vlm=ScriptedModel(default="[FORWARD]"))
    run(agent, 1)
    assert agent.episode_record()["fallback_used"] is True and len(agent.subtask_list) == 1
    # An error page is no list: the whole instruction is used, not the page's words.
    page = "<html><body><h1>502 Bad Gateway</h1>nginx</body></html>"
    agent = make_agent("dillm", llm=ScriptedModel([page]), vlm=ScriptedModel(default="[FORWARD]"))
    run(agent, 1)
    assert agent.episode_record()["fallback_used"] is True
    assert agent.subtask_list.subtasks[0].description == INSTRUCTION


def test_random_is_seeded_and_uniform() -> None:
    a = run(make_agent("random", seed=3), 400)
    b = run(make_agent("random", seed=3), 400)
    c = run(make_agent("random", seed=4), 400)
    assert [d.action for d in a] == [d.action for d in b]
    assert [d.action for d in a] != [d.action for d in c]
    counts = {act: sum(d.action is act for d in a) for act in AGENT_ACTIONS}
    assert all(60 < n < 140 for n in counts.values()), counts
    assert all(d.usage.calls == 0 for d in a)


def test_registry_names_and_needs() -> None:
    assert METHODS == (
        "agrivln",
        "vlm",
        "sia",
        "dillm",
        "random",
        "blind",
        "expert",
        "tara",
        "imac",
        "compact-nolang",
        "compact",
        "mde",
        "tea",
    )
    assert method_info("agrivln").needs_llm and method_info("agrivln").needs_vlm
    assert not method_info("sia").needs_llm and method_info("sia").needs_vlm
    assert not method_info("random").needs_vlm and not method_info("random").has_subtask_list
    assert method_info("vlm").has_subtask_list is False
    with pytest.raises(ValueError, match="choose one of agrivln, vlm"):
        method_info("gpt")
    with pytest.raises(ValueError, match="--llm"):
        make_agent("agrivln", vlm=ScriptedModel())
    with pytest.raises(ValueError, match="--vlm"):
        make_agent("sia")
    with pytest.raises(ValueError, match="unknown agent option"):
        make_agent("random", options={"stop_gaurd": True})


def test_act_before_start_is_a_clear_error() -> None:
    agent = make_agent("vlm", vlm=ScriptedModel(default="[FORWARD]"))
    with pytest.raises(RuntimeError, match="before start"):
        asyncio.run(agent.act(obs(0)))


def test_empty_reply_errors_from_the_backend_count_as_empty_replies() -> None:
    from agrivln.models import ModelEmptyReplyError

    def fail(_messages):
        raise ModelEmptyReplyError("empty")

    agent = make_agent("vlm", vlm=ScriptedModel(fail))
    (d,) = run(agent, 1)
    assert d.action is None and d.extra["finish_reason"] == "empty"
    assert d.usage.calls == 1 and d.usage.cost_usd is None  # asked, cost not known


def test_fresh_agents_share_one_model_concurrently() -> None:
    vlm = ScriptedModel(
        default=step_reply("[FORWARD]", "Subtask NO.1 changes from pending to doing"), delay_s=0.01
    )
    llm = ScriptedModel(default=STL_REPLY, delay_s=0.01)

    async def episode(i: int) -> list[Decision]:
        agent = make_agent("agrivln", llm=llm, vlm=vlm)
        await agent.start(episode_start(INSTRUCTION, JPEG))
        return [await agent.act(obs(k)) for k in range(3)]

    async def main():
        return await asyncio.gather(*(episode(i) for i in range(8)))

    results = asyncio.run(main())
    assert all(r[-1].subtask_states == ("doing", "pending", "pending") for r in results)
    assert len(llm.calls) == 8 and len(vlm.calls) == 24


def test_scripted_model_records_and_runs_out_loudly() -> None:
    model = ScriptedModel(["a", ChatReply(text="b", finish_reason="length")])
    from agrivln.models import Message

    async def go():
        r1 = await model.chat([Message("user", "hi")])
        r2 = await model.chat([Message("user", "again", images=(JPEG,))])
        return r1, r2

    r1, r2 = asyncio.run(go())
    assert (r1.text, r2.text, r2.finish_reason) == ("a", "b", "length")
    assert model.calls[1].images == (JPEG,) and model.remaining == 0
    with pytest.raises(RuntimeError, match="no scripted reply"):
        asyncio.run(model.chat([Message("user", "more")]))


@pytest.fixture(scope="module")
def tiny_perception(tmp_path_factory) -> dict[str, str]:
    """Tiny random depth and mask-generation models (tests/perception/tiny_perception.py), so
    that mde and tea run their real hf: perception on the check's frames."""
    pytest.importorskip("transformers")
    sys.path.insert(0, str(Path(__file__).parents[1] / "perception"))
    from tiny_perception import build_tiny_depth, build_tiny_sam

    root = tmp_path_factory.mktemp("tiny_perception")
    return {
        "depth_estimator": f"hf:{build_tiny_depth(root / 'depth')}",
        "segmenter": f"hf:{build_tiny_sam(root / 'sam')}",
        "perception_cache": str(root / "perception.sqlite"),
    }


@pytest.mark.parametrize("method", METHODS)
def test_every_registered_agent_passes_check_agent(method: str, request) -> None:
    """Every method survives the battery of bad replies; mde and tea with real (tiny) hf:
    perception, tea's classifier a separate scripted model answering garbage or labels."""
    options: dict[str, Any] = {}
    classifier = None
    if method in ("mde", "tea"):
        options = dict(request.getfixturevalue("tiny_perception"))
        if method == "mde":
            options["depth"] = "hybrid"
        else:
            classifier = ScriptedModel(
                ["<traversable>1</traversable><non_traversable>2</non_traversable>", "garbage"]
                * 400,
                name="check-classifier",
            )
    labels = None
    if method == "blind":
        options = {"steps": 6}
    if method == "expert":
        from agrivln.data import LabelInterval

        labels = (
            LabelInterval(Action.LEFT_ROTATE, 0, 1000),
            LabelInterval(Action.WAIT, 1000, 1400),
            LabelInterval(Action.FORWARD, 1400, 4000),
            LabelInterval(Action.STOP, 4000, 5000),
        )
    report = check_agent(
        lambda llm, vlm: make_agent(
            method, llm=llm, vlm=vlm, options=options or None, classifier=classifier,
            labels=labels,
        )
    )  # fmt: skip
    assert report.episodes >= 9 and report.steps > 100


def test_check_agent_catches_a_broken_agent() -> None:
    class Cheater(BareAgent):
        """Jumps every subtask to done at once."""

        async def start(self, episode_start) -> None:
            self.n = 0

        async def act(self, observation):
            self.n += 1
            return Decision(
                action=Action.FORWARD,
                subtask_states=("done", "done") if self.n > 1 else ("pending", "pending"),
            )

    with pytest.raises(AgentCheckError, match="state rules broken"):
        check_agent(lambda llm, vlm: Cheater())

    class Raiser(BareAgent):
        async def start(self, episode_start) -> None:
            pass

        async def act(self, observation):
            raise ValueError("bad reply")

    with pytest.raises(AgentCheckError, match="act\\(\\) raised"):
        check_agent(lambda llm, vlm: Raiser())

    class Forgetful(BareAgent):
        def __init__(self, vlm):
            self.vlm = vlm

        async def start(self, episode_start) -> None:
            pass

        async def act(self, observation):
            await self.vlm.chat([])
            return Decision(action=None)

    with pytest.raises(AgentCheckError, match="raw reply was not recorded"):
        check_agent(lambda llm, vlm: Forgetful(vlm))

    class Undeclared:
        """Has start and act, but none of what the runner records."""

        async def start(self, episode_start) -> None:
            pass

        async def act(self, observation):
            return Decision(action=Action.STOP)

    with pytest.raises(AgentCheckError, match="missing: start_usage, subtask_list"):
        check_agent(lambda llm, vlm: Undeclared())


def test_check_agent_catches_agents_that_do_not_ignore_or_record_illegal_changes() -> None:
    from agrivln.agents import read_decision

    class Listless(BareAgent):
        """Asks the VLM, keeps three states; advances legally every step, or never."""

        def __init__(self, vlm, advance: bool):
            self.vlm, self.advance = vlm, advance

        async def start(self, episode_start) -> None:
            self.states = ["pending"] * 3

        async def act(self, observation):
            from agrivln.models import Message

            reply = await self.vlm.chat([Message("user", "next?", (observation.image_jpeg,))])
            if self.advance and "done" not in self.states[-1:]:
                k = next(i for i, st in enumerate(self.states) if st != "done")
                self.states[k] = "doing" if self.states[k] == "pending" else "done"
            return Decision(
                action=read_decision(reply.text).action,
                subtask_states=tuple(self.states),
                raw_text=reply.text,
            )

    # Moves a subtask (by a legal step) when the model proposed only an illegal change.
    with pytest.raises(AgentCheckError, match="illegal proposal changed the states"):
        check_agent(lambda llm, vlm: Listless(vlm, advance=True))
    # Ignores it, but says nothing about it.
    with pytest.raises(AgentCheckError, match=r"not recorded in Decision\.notes"):
        check_agent(lambda llm, vlm: Listless(vlm, advance=False))


def test_options_given_as_text_take_their_types() -> None:
    opts = AgentOptions.from_value(
        {"stop_guard": "true", "max_tokens": "64", "temperature": "none"}
    )
    assert opts == AgentOptions(stop_guard=True, max_tokens=64, temperature=None)
    with pytest.raises(ValueError, match="expected true or false"):
        AgentOptions.from_value({"stop_guard": "maybe"})
    with pytest.raises(ValueError, match="expected an integer"):
        AgentOptions.from_value({"stl_retries": "two"})


@pytest.mark.parametrize(
    ("given", "named"),
    [
        ({"temperature": "-5"}, "temperature=-5.0: expected a number from 0 to 2"),
        ({"temperature": "nan"}, "temperature=nan"),
        ({"temperature": "2.01"}, "temperature=2.01"),
        ({"max_tokens": "-1"}, "max_tokens=-1: expected a whole number of tokens from 1"),
        ({"max_tokens": "0"}, "max_tokens=0"),
        ({"max_tokens": "1e23"}, "max_tokens='1e23': expected an integer"),
        ({"max_tokens": 10**23}, "max_tokens=100000000000000000000000"),
        ({"stl_max_tokens": "10000001"}, "stl_max_tokens=10000001"),
        ({"stl_retries": "-1"}, "stl_retries=-1"),
        ({"stl_retries": "101"}, "stl_retries=101"),
        ({"tea_min_area": "nan"}, "tea_min_area=nan"),
    ],
)
def test_generation_settings_a_server_would_refuse_are_refused_at_once(given, named) -> None:
    """temperature=-5 or max_tokens=-1 used to pass and fail every call of every episode."""
    with pytest.raises(ValueError) as caught:
        AgentOptions.from_value(given)
    assert named in str(caught.value)


def test_generation_settings_at_their_bounds_are_kept() -> None:
    opts = AgentOptions.from_value(
        {"temperature": "2", "max_tokens": "10000000", "stl_max_tokens": "1", "stl_retries": "100"}
    )
    assert (opts.temperature, opts.max_tokens, opts.stl_max_tokens) == (2.0, 10_000_000, 1)
    assert AgentOptions.from_value({"temperature": "0", "max_tokens": "none"}).max_tokens is None


def test_the_options_record_holds_each_field_as_its_plain_value():
    """``AgentOptions.to_record`` copies no field (each is a plain value: a str, number,
    bool or None), so the record is what ``dataclasses.asdict`` made, and a field of another
    kind added later fails here before it is shared between a record and the options."""
    from dataclasses import asdict

    from agrivln.agents import AgentOptions

    options = AgentOptions(depth="matrix", stop_guard=True, temperature=0.3)
    record = options.to_record()
    assert record == asdict(options)
    assert all(v is None or type(v) in (str, int, float, bool) for v in record.values())
    assert {f for f in record} == set(AgentOptions.__dataclass_fields__)

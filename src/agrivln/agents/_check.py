"""``check_agent``: a conformance check every agent must pass (in the spirit of ``check_env``).

The check runs an agent on scripted models that send it a battery of bad replies, for the
decomposition and for every step, and asserts that the agent never raises, always returns a
[`Decision`][] with a known action or none, records the raw text of the reply it was given,
keeps a consistent number of subtask states, never breaks the state rules
([`check_state_sequence`][]), ignores and records (in ``Decision.notes``) a proposal that
is illegal, and gives a JSON-ready ``episode_record()`` and ``prompt_hashes``. An object that
does not implement every member of [`Agent`][agrivln.agents.Agent] fails at once, naming them.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from agrivln.actions import AGENT_ACTIONS
from agrivln.agents._base import Agent, Decision, EpisodeStart, SubtaskState, require_agent
from agrivln.agents._scripted import ScriptedModel
from agrivln.agents._subtasks import check_state_sequence
from agrivln.data import Observation
from agrivln.models import ChatModel, ChatReply, Message

__all__ = [
    "DECISION_BATTERY",
    "DECOMPOSITION_BATTERY",
    "AgentCheckError",
    "CheckReport",
    "check_agent",
    "check_agent_async",
]

AgentFactory = Callable[[ChatModel, ChatModel], Agent]

_GOOD_STL = (
    "<thought>Three pieces.</thought>\n<subtask_list>[\n"
    '{"step": 1, "subtask": "Walk along the crop row", "start_condition": "always", '
    '"end_condition": "The shed is reached"},\n'
    '{"step": 2, "subtask": "Turn left at the shed", "start_condition": "The shed is reached", '
    '"end_condition": "The red door is ahead"},\n'
    '{"step": 3, "subtask": "Walk to the red door and stop", "start_condition": '
    '"The red door is ahead", "end_condition": "The robot is at the red door"}\n]</subtask_list>'
)
_HTML = (
    "<!DOCTYPE html><html><head><title>502 Bad Gateway</title></head><body><center>"
    "<h1>502 Bad Gateway</h1></center><hr><center>nginx</center></body></html>"
)

DECOMPOSITION_BATTERY: tuple[tuple[str, str], ...] = (
    ("good list", _GOOD_STL),
    ("empty", ""),
    ("html", _HTML),
    (
        "garbage json",
        '<subtask_list>[{"step": 1, "subtask": , "start_condition": }}]]</subtask_list>',
    ),
    ("truncated", _GOOD_STL[:140]),
    ("wrong tags", "<plan>1. walk 2. turn 3. stop</plan>"),
    ("100 KB", "<thought>" + "very long " * 10_000 + "</thought><subtask_list>[" + "{" * 2000),
    ("not a list", '<subtask_list>{"answer": 42}</subtask_list>'),
)
"""(name, reply) pairs sent as the decomposition reply, each in its own episode."""

DECISION_BATTERY: tuple[tuple[str, str], ...] = (
    (
        "stop at first step",
        "<thought>I am there.</thought><action>[STOP]</action>"
        "<state>Subtask NO.1 changes from pending to done</state>",
    ),
    ("empty", ""),
    ("html", _HTML),
    ("truncated", "<thought>The crop row continues ahead and the shed is still far, so I"),
    ("wrong tags", "<answer>FORWARD</answer><status>Subtask 1 is now doing</status>"),
    ("100 KB", "<thought>" + "row " * 25_000 + "</thought><action>[FORWARD]" + "]" * 5000),
    (
        "illegal skip",
        "<thought>ok</thought><action>[FORWARD]</action>"
        "<state>Subtask NO.3 changes from pending to doing</state>",
    ),
    (
        "pending to done",
        "<action>[FORWARD]</action><state>Subtask NO.1 changes from pending to done</state>",
    ),
    (
        "start first",
        "<thought>Begin.</thought><action>[FORWARD]</action>"
        "<state>Subtask NO.1 changes from pending to doing</state>",
    ),
    (
        "two changes",
        "<action>[LEFT ROTATE]</action><state>Subtask NO.1 changes from doing to done</state>"
        "<state>Subtask NO.2 changes from pending to doing</state>",
    ),
    (
        "backwards",
        "<action>[FORWARD]</action><state>Subtask NO.1 changes from done to pending</state>",
    ),
    (
        "no such subtask",
        "<action>[RIGHT ROTATE]</action><state>Subtask NO.99 changes from pending to doing</state>",
    ),
    (
        "two actions",
        "<action>[FORWARD]</action><action>[STOP]</action><state>Subtask NO.2 keeps state of doing</state>",
    ),
    ("wait", "<thought>hm</thought><action>[WAIT]</action>"),
    ("control characters", "<action>\x00[FOR\u200bWARD]\x07</action><state>\ufffd</state>"),
    ("next", "<action>[FORWARD]</action><state>Subtask NO.2 changes from pending to doing</state>"),
    ("finish", "<action>[FORWARD]</action><state>Subtask NO.2 changes from doing to done</state>"),
    ("stop", "<action>[STOP]</action><state>Subtask NO.3 keeps state of pending</state>"),
)
"""(name, reply) pairs sent as step replies, in this order, in every episode."""

ILLEGAL_ONLY = frozenset(
    {"stop at first step", "illegal skip", "pending to done", "backwards", "no such subtask"}
)
"""Battery replies whose only state proposal is illegal whatever the states are: an agent
with a subtask list must keep its states and say so in ``Decision.notes``."""


class AgentCheckError(AssertionError):
    """An agent broke a rule of [`check_agent`][]; the message names the case."""


@dataclass(frozen=True)
class CheckReport:
    """What the check ran: episodes, steps and the actions seen."""

    episodes: int
    steps: int
    actions: dict[str, int]


def _jpeg() -> bytes:
    import numpy as np

    from agrivln.models import encode_image_jpeg

    return encode_image_jpeg(np.full((18, 32, 3), (90, 140, 60), np.uint8), 32)


async def _run_case(
    factory: AgentFactory,
    stl_name: str,
    stl_reply: str,
    battery: Sequence[tuple[str, str]],
    image: bytes,
    counts: dict[str, int],
) -> int:
    where = f"decomposition reply {stl_name!r}"
    llm = ScriptedModel(default=stl_reply, name="check-llm")
    step_replies = list(battery)
    # Every VLM call of step k gets reply k (an agent may make several calls per step, such
    # as a mistake check beside the decision; each of them must survive the bad reply).
    at = {"step": 0}

    def answer(messages: list[Message]) -> ChatReply:
        name, text = step_replies[min(at["step"], len(step_replies) - 1)]
        finish = "length" if name in ("truncated", "100 KB") else "stop"
        return ChatReply(text=text, finish_reason=finish, model="check-vlm")

    vlm = ScriptedModel(answer, name="check-vlm")
    try:
        made = factory(llm, vlm)
    except Exception as exc:
        raise AgentCheckError(f"the agent factory raised {exc!r}") from exc
    try:
        agent = require_agent(made)
    except TypeError as exc:
        raise AgentCheckError(str(exc)) from None
    instruction = "Walk along the crop row, then turn left at the shed and stop by the red door."
    first = Observation(episode_id="check_1", time_ms=0, step=0, image_jpeg=image)
    try:
        await agent.start(EpisodeStart(instruction, "check_1", "check", first))
    except Exception as exc:
        raise AgentCheckError(f"{where}: start() raised {exc!r}") from exc
    history: list[tuple[SubtaskState, ...]] = []
    n_states: int | None = None
    for step, (name, text) in enumerate(battery):
        case = f"{where}, step {step} reply {name!r}"
        calls_before = len(vlm.calls)
        at["step"] = step
        obs = Observation(episode_id="check_1", time_ms=step * 200, step=step, image_jpeg=image)
        try:
            decision = await agent.act(obs)
        except Exception as exc:
            raise AgentCheckError(f"{case}: act() raised {exc!r}") from exc
        if not isinstance(decision, Decision):
            raise AgentCheckError(f"{case}: act() returned {type(decision).__name__}, not Decision")
        if decision.action is not None and decision.action not in AGENT_ACTIONS:
            raise AgentCheckError(f"{case}: action {decision.action!r} is not an agent action")
        if len(vlm.calls) > calls_before and decision.raw_text != text:
            raise AgentCheckError(f"{case}: the raw reply was not recorded in Decision.raw_text")
        counts[str(decision.action)] = counts.get(str(decision.action), 0) + 1
        states = decision.subtask_states
        if step == 0:
            n_states = None if states is None else len(states)
            if states is not None:
                pending: SubtaskState = "pending"
                history.append((pending,) * len(states))
        if (states is None) != (n_states is None) or (
            states is not None and len(states) != n_states
        ):
            raise AgentCheckError(f"{case}: subtask states changed shape: {states!r}")
        if states is not None:
            if name in ILLEGAL_ONLY and len(vlm.calls) > calls_before:
                # Only an illegal change was proposed: it is ignored, and recorded.
                if tuple(states) != history[-1]:
                    raise AgentCheckError(
                        f"{case}: an illegal proposal changed the states "
                        f"{history[-1]} -> {tuple(states)} (it must be ignored)"
                    )
                if not decision.notes:
                    raise AgentCheckError(
                        f"{case}: the illegal proposal was not recorded in Decision.notes"
                    )
            history.append(tuple(states))
            problem = check_state_sequence(history)
            if problem:
                raise AgentCheckError(f"{case}: state rules broken: {problem}")
            stl = agent.subtask_list
            if stl is not None and len(stl) != len(states):
                raise AgentCheckError(f"{case}: {len(states)} states for {len(stl)} subtasks")
    try:
        json.dumps(agent.episode_record())
    except Exception as exc:
        raise AgentCheckError(f"{where}: episode_record() is not JSON-ready: {exc!r}") from exc
    hashes = agent.prompt_hashes
    if not isinstance(hashes, Mapping) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in hashes.items()
    ):
        raise AgentCheckError(f"{where}: prompt_hashes is not a dict of str to str: {hashes!r}")
    return len(battery)


async def check_agent_async(
    agent_factory: AgentFactory,
    *,
    decomposition_replies: Sequence[tuple[str, str]] = DECOMPOSITION_BATTERY,
    step_replies: Sequence[tuple[str, str]] = DECISION_BATTERY,
) -> CheckReport:
    """The check of [`check_agent`][], inside a running event loop."""
    image = _jpeg()
    counts: dict[str, int] = {}
    steps = 0
    for name, reply in decomposition_replies:
        steps += await _run_case(agent_factory, name, reply, step_replies, image, counts)
    # A STOP answered at the very first step, then nothing but STOP.
    stops = [("stop at first step", "<action>[STOP]</action>")] * 3
    steps += await _run_case(agent_factory, "good list", _GOOD_STL, stops, image, counts)
    return CheckReport(len(decomposition_replies) + 1, steps, counts)


def check_agent(
    agent_factory: AgentFactory,
    *,
    decomposition_replies: Sequence[tuple[str, str]] = DECOMPOSITION_BATTERY,
    step_replies: Sequence[tuple[str, str]] = DECISION_BATTERY,
) -> CheckReport:
    """Check that an agent survives every kind of bad model reply and keeps the state rules.

    Args:
        agent_factory: ``agent_factory(llm, vlm) -> Agent``, called once per episode with two
            [`ScriptedModel`][] instances, for example
            ``lambda llm, vlm: make_agent("agrivln", llm=llm, vlm=vlm)``.
        decomposition_replies: (name, reply) pairs, one episode each; the LLM answers every
            call of that episode with the reply.
        step_replies: (name, reply) pairs the VLM answers at the steps, in order.

    Returns:
        A [`CheckReport`][].

    Raises:
        AgentCheckError: naming the episode, the step and the broken rule.
        RuntimeError: when called inside a running event loop (use [`check_agent_async`][]).
    """
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        return asyncio.run(
            check_agent_async(
                agent_factory,
                decomposition_replies=decomposition_replies,
                step_replies=step_replies,
            )
        )
    raise RuntimeError("check_agent called inside a running event loop; await check_agent_async")

"""Reading the decision maker's answer: thought, action and state change.

The expected answer is the paper's:

    <thought>...</thought> <action>[FORWARD]</action>
    <state>Subtask NO.2 changes from pending to doing</state>

Models deviate from it in every possible way; [`read_decision`][] takes what it can and
never raises. The rules, in order:

1. ``<think>...</think>`` blocks (reasoning models) are removed first; so is reasoning whose
   opening tag is missing (before a lone ``</think>``) or whose closing tag is missing (after
   a lone ``<think>``: the reply was cut while the model was still weighing options).
2. The thought is the text of the first ``<thought>`` tag; a missing ``</thought>`` ends at the
   next ``<action>`` or ``<state>`` tag (or the end of the reply). Words inside the thought never
   decide the action: the tag beats the thought.
3. The action is read from the ``<action>`` tags outside the thought. When there are several,
   the **first readable one wins**: a model that goes on writing after its answer (inventing
   the next turn, repeating the format as an example) puts the real answer first. A second tag
   naming another action is recorded in the notes. A missing ``</action>`` ends at the next tag
   or line break.
4. Without a readable action tag, the text outside the thought is searched, in order, for a
   tag of another name (``<answer>``, ``<decision>``, ``<next_action>``, ``<final_action>``,
   ``<act>``), a JSON ``"action": "..."`` field, a bracketed action (``[LEFT ROTATE]``; only when every bracketed action outside
   the thought is the same one), then an ``Action: ...`` line; a short
   reply (under 60 characters) is read whole. Nothing else is guessed: no action means the step is judged wrong.
5. State changes are read from the ``<state>`` tags outside the thought, or, when there is no
   such tag, from sentences of the form ``Subtask NO.k changes from X to Y`` /
   ``Subtask NO.k keeps state of X`` outside the thought. Case, spacing, ``No.``/``number``/``#``
   and state synonyms (``in progress`` = doing, ``completed`` = done, ``not started`` = pending)
   are tolerated.
"""

from __future__ import annotations

import functools
import itertools
import re
from dataclasses import dataclass

from agrivln.actions import Action, parse_action
from agrivln.agents._reasoning import strip_reasoning
from agrivln.agents._subtasks import StateChange
from agrivln.protocol import SUBTASK_STATES

__all__ = ["ReadDecision", "read_decision", "read_state_changes"]

MAX_PROPOSALS = 64
"""State proposals read from one reply at most (a runaway reply repeats them thousands of times)."""
MAX_READ_CHARS = 200_000
"""Replies are cut to this length before reading (a runaway model must not stall a run)."""

_OPEN_TAG = re.compile(r"<\s*(thought|action|state)\s*>", re.I)
_BRACKETED = re.compile(r"\[\s*([A-Za-z][A-Za-z _\-]{0,30}?)\s*\]")
# "Action: turn left", "**Action**: [STOP]", "Next action - rotate right. Because ..."
_ACTION_LINE = re.compile(
    r"(?im)^\W*(?:(?:final|next|chosen)\s+)?action[\s*_]*[:=\-]\s*([^\n]{1,200})$"
)
_SENTENCE_CUT = re.compile(r"[.;!?](?:\s|$)")
_JSON_ACTION = re.compile(r"""["']action["']\s*:\s*["']([^"'\n]{1,40})["']""", re.I)
_SHORT_REPLY_CHARS = 60
_ACTION_ALIASES = ("answer", "decision", "next_action", "final_action", "act")

_STATE_WORDS: tuple[tuple[re.Pattern[str], str, tuple[str, ...]], ...] = (
    # (the synonym, the state it means, words one of which every match holds: a text
    # without them is not searched)
    (re.compile(r"\bin[\s_\-]*progress\b"), "doing", ("progress",)),
    (re.compile(r"\bon[\s_\-]*going\b"), "doing", ("going",)),
    (re.compile(r"\bnot[\s_\-]*(?:yet[\s_\-]*)?started\b"), "pending", ("started",)),
    (re.compile(r"\bto[\s_\-]*do\b"), "pending", ("do",)),
    (re.compile(r"\b(?:completed?|finished|complete)\b"), "done", ("complete", "finished")),
    (re.compile(r"\bactive\b"), "doing", ("active",)),
)
_SUBTASK_REF = r"sub[\s_\-]*task\s*(?:no\.?|number|num\.?|#)?\s*\.?\s*(\d{1,4})"
_ST = "(" + "|".join(SUBTASK_STATES) + ")"  # the states, declared once in protocol
_CHANGE = re.compile(
    _SUBTASK_REF
    + r"[\s:,'\"]*(?:state\s*)?(?:has\s*|is\s*)?(?:changes?|changed|changing|moves?|moved|goes|went|"
    r"transitions?|transitioned|switch(?:es)?|switched|updates?|updated|becomes?|became)?\s*"
    r"(?:its\s*state\s*|state\s*)?(?:from\s*" + _ST + r"\s*)?(?:to|into|->|→|=>|-->)\s*" + _ST
)
_CHANGE_BARE = re.compile(_SUBTASK_REF + r"[\s:,'\"]*" + _ST + r"\s*(?:->|→|=>|-->|to)\s*" + _ST)
_KEEP = re.compile(
    _SUBTASK_REF + r"[\s:,'\"]*(?:keeps?|kept|remains?|remained|stays?|stayed|is\s*still|still)\s*"
    r"(?:in\s*)?(?:the\s*|its\s*)?(?:state\s*)?(?:of\s*|as\s*|in\s*)?" + _ST
)


@dataclass(frozen=True, slots=True)
class ReadDecision:
    """What could be read from one decision reply.

    Attributes:
        action: the action, or ``None`` when none could be read.
        thought: the thought (empty when there is none).
        changes: the state proposals, in the order given.
        notes: problems met while reading (recorded with the step).
        action_source: where the action came from: ``tag``, ``alias`` (another tag name),
            ``json``, ``bracket``, ``line``, ``whole`` or ``none``.
    """

    action: Action | None
    thought: str = ""
    changes: tuple[StateChange, ...] = ()
    notes: tuple[str, ...] = ()
    action_source: str = "none"


@functools.lru_cache(maxsize=32)
def _tag_patterns(
    name: str, stop_names: tuple[str, ...]
) -> tuple[re.Pattern[str], re.Pattern[str], re.Pattern[str]]:
    """The opening, closing and stopping tags of ``name`` (compiled once per name)."""
    return (
        re.compile(rf"<\s*{name}\s*>", re.I),
        re.compile(rf"<\s*/\s*{name}\s*>", re.I),
        re.compile(r"<\s*/?\s*(?:" + "|".join(stop_names) + r")\s*>", re.I),
    )


def _tag_spans(text: str, name: str, stop_names: tuple[str, ...]) -> list[tuple[int, int, str]]:
    """Every ``<name>...</name>`` (closing tag optional) as (start, end, content)."""
    spans: list[tuple[int, int, str]] = []
    open_re, close_re, stop_re = _tag_patterns(name, stop_names)
    pos = 0
    # The next closing and stopping tags are searched again only when passed (linear time
    # even for thousands of unclosed tags).
    close: re.Match[str] | None = None
    stop: re.Match[str] | None = None
    no_close = no_stop = False
    while True:
        m = open_re.search(text, pos)
        if m is None:
            return spans
        if not no_close and (close is None or close.start() < m.end()):
            close = close_re.search(text, m.end())
            no_close = close is None
        if not no_stop and (stop is None or stop.start() < m.end()):
            stop = stop_re.search(text, m.end())
            no_stop = stop is None
        if close is not None and (stop is None or close.start() <= stop.start()):
            spans.append((m.start(), close.end(), text[m.end() : close.start()]))
            pos = close.end()
        else:
            end = stop.start() if stop is not None else len(text)
            content = text[m.end() : end]
            if name != "thought":
                # An unclosed short tag ends at the line break.
                content = content.split("\n", 1)[0]
                end = m.end() + len(content)
            spans.append((m.start(), end, content))
            pos = max(end, m.end())


def _normalise_states(text: str) -> str:
    low = text.lower()
    for pattern, word, needles in _STATE_WORDS:
        if any(n in low for n in needles):
            low = pattern.sub(word, low)
    return low


_PLAIN_CHANGE = re.compile(
    rf"\s*Subtask NO\.(\d{{1,4}}) changes from {_ST} to {_ST}\s*"
)
"""The paper's own sentence, alone: read at once (what the general reading finds in it is
this one change; ``tests/agents/test_read_decision.py`` holds the two readings together)."""


def read_state_changes(text: str) -> tuple[StateChange, ...]:
    """Every state proposal in ``text``, in order (``Subtask NO.2 changes from pending to doing``).

    At most [`MAX_PROPOSALS`][] are read (only the first legal change is ever applied).
    """
    plain = _PLAIN_CHANGE.fullmatch(text)
    if plain is not None:
        old, new = plain.group(2), plain.group(3)
        return (StateChange(int(plain.group(1)), new, old),)  # type: ignore[arg-type]
    return _read_changes_any(text)


def _read_changes_any(text: str) -> tuple[StateChange, ...]:
    """[`read_state_changes`][] by the general rules (any wording)."""
    if "task" not in text.lower():
        return ()  # every proposal names a "sub task" (``_SUBTASK_REF``)
    low = _normalise_states(text)
    found: list[tuple[int, StateChange]] = []
    taken: list[tuple[int, int]] = []

    def free(m: re.Match[str]) -> bool:
        return all(m.end() <= a or m.start() >= b for a, b in taken)

    for m in itertools.islice(_CHANGE.finditer(low), MAX_PROPOSALS):
        k, old, new = int(m.group(1)), m.group(2), m.group(3)
        found.append((m.start(), StateChange(k, new, old)))  # type: ignore[arg-type]
        taken.append(m.span())
    for m in itertools.islice(_CHANGE_BARE.finditer(low), MAX_PROPOSALS):
        if free(m):
            found.append((m.start(), StateChange(int(m.group(1)), m.group(3), m.group(2))))  # type: ignore[arg-type]
            taken.append(m.span())
    for m in itertools.islice(_KEEP.finditer(low), MAX_PROPOSALS):
        if free(m):
            found.append((m.start(), StateChange(int(m.group(1)), m.group(2), keep=True)))  # type: ignore[arg-type]
            taken.append(m.span())
    found.sort(key=lambda item: item[0])
    return tuple(change for _, change in found[:MAX_PROPOSALS])


def _outside(text: str, spans: list[tuple[int, int, str]]) -> str:
    parts, pos = [], 0
    for start, end, _ in spans:
        parts.append(text[pos:start])
        pos = max(pos, end)
    parts.append(text[pos:])
    return " ".join(parts)


_PLAIN_REPLY = re.compile(
    r"\s*<thought>([^<]*)</thought>\s*<action>([^<]*)</action>\s*(?:<state>([^<]*)</state>\s*)?"
)
"""A reply in the paper's form and nothing else (no other tag, no ``<`` in a tag's text)."""


def read_decision(text: str | None, *, with_states: bool = True) -> ReadDecision:
    """Read thought, action and state proposals from one reply; never raises.

    Args:
        text: the model's whole reply (``None`` is read as empty).
        with_states: whether to look for state proposals (off for agents without a list).

    Returns:
        A [`ReadDecision`][]; its ``action`` is ``None`` when nothing could be read.
    """
    plain = _read_plain(text, with_states)
    return plain if plain is not None else _read_any(text, with_states)


def _read_plain(text: str | None, with_states: bool) -> ReadDecision | None:
    """A reply in the paper's form, read at once: ``<thought>`` then ``<action>`` (then
    ``<state>``), closed, lower case, with only spaces around them and no ``<`` within; its
    action readable, and its state too when ``with_states``. ``None`` for any other reply
    (read by the rules above). What it reads is what the rules read from the same reply
    (``tests/agents/test_read_decision.py`` holds the two readings together)."""
    if text is None or len(text) > MAX_READ_CHARS:
        return None
    m = _PLAIN_REPLY.fullmatch(text)
    if m is None:
        return None
    action = parse_action(m.group(2))
    if action is None:
        return None
    changes: tuple[StateChange, ...] = ()
    if with_states:
        state = m.group(3)
        if state is None:
            return None
        changes = read_state_changes(state)
        if not changes:
            return None
    return ReadDecision(action, m.group(1).strip(), changes, (), "tag")


def _read_any(text: str | None, with_states: bool) -> ReadDecision:
    """Every reply, by the rules of the module docstring."""
    notes: list[str] = []
    raw = text or ""
    if not raw.strip():
        return ReadDecision(None, notes=("empty reply",))
    if len(raw) > MAX_READ_CHARS:
        notes.append(f"reply of {len(raw)} characters cut to {MAX_READ_CHARS}")
        raw = raw[:MAX_READ_CHARS]
    body, reasoning_note = strip_reasoning(raw)
    if reasoning_note:
        notes.append(reasoning_note)

    thought_spans = _tag_spans(body, "thought", ("action", "state"))[:1]
    if not thought_spans:
        # A reply that lost its opening tag: everything before "</thought>" is the thought.
        close = re.search(r"<\s*/\s*thought\s*>", body, re.I)
        if close is not None:
            thought_spans = [(0, close.end(), body[: close.start()])]
    thought = thought_spans[0][2].strip() if thought_spans else ""
    outside = _outside(body, thought_spans)

    action: Action | None = None
    source = "none"
    action_spans = _tag_spans(outside, "action", ("action", "state", "thought"))
    readable = [a for a in (parse_action(c) for _, _, c in action_spans) if a is not None]
    if action_spans:
        if readable:
            action, source = readable[0], "tag"
            others = {a for a in readable[1:] if a is not action}
            if others:
                notes.append(
                    f"{len(action_spans)} action tags; the first readable one ({action.value}) "
                    f"was taken over {', '.join(sorted(a.value for a in others))}"
                )
        else:
            contents = "; ".join(repr(c.strip()[:40]) for _, _, c in action_spans[:3])
            notes.append(f"no action could be read from the action tag ({contents})")
    if action is None:
        for alias in _ACTION_ALIASES:
            spans = _tag_spans(outside, alias, ("action", "state", "thought", alias))
            found = [a for a in (parse_action(c) for _, _, c in spans) if a is not None]
            if found:
                action, source = found[0], "alias"
                break
        if action is None:
            # A JSON-style answer: {"thought": "...", "action": "[FORWARD]", ...}.
            for m in _JSON_ACTION.finditer(outside):
                candidate = parse_action(m.group(1))
                if candidate is not None:
                    action, source = candidate, "json"
                    break
        rest = _OPEN_TAG.sub(" ", re.sub(r"<\s*/\s*(?:thought|action|state)\s*>", " ", outside))
        if action is None:
            bracketed = [parse_action(m.group(1)) for m in _BRACKETED.finditer(rest)]
            distinct = list(dict.fromkeys(a for a in bracketed if a is not None))
            if len(distinct) == 1:
                action, source = distinct[0], "bracket"
            elif distinct:
                notes.append(
                    "bracketed actions disagree ("
                    + ", ".join(a.value for a in distinct)
                    + "); none was taken"
                )
        if action is None:
            for m in _ACTION_LINE.finditer(rest):
                # The first sentence of the line, at most 60 characters, names the action.
                first = _SENTENCE_CUT.split(m.group(1), maxsplit=1)[0]
                candidate = parse_action(first) if len(first) <= 60 else None
                if candidate is not None:
                    action, source = candidate, "line"
                    break
        if action is None and not thought_spans and len(body.strip()) < _SHORT_REPLY_CHARS:
            action = parse_action(body)
            source = "whole" if action is not None else "none"
        if action is not None and not action_spans:
            notes.append(f"no action tag; {action.value} read from the text ({source})")
        if action is None and not action_spans:
            notes.append("no action tag and no action in the text")

    changes: tuple[StateChange, ...] = ()
    if with_states:
        state_spans = _tag_spans(outside, "state", ("action", "state", "thought"))
        if state_spans:
            changes = tuple(c for _, _, content in state_spans for c in read_state_changes(content))
            if not changes:
                snippet = "; ".join(repr(c.strip()[:60]) for _, _, c in state_spans[:2])
                notes.append(f"state tag could not be read ({snippet})")
        else:
            changes = read_state_changes(outside)
            if changes:
                notes.append("no state tag; state read from the text")
    return ReadDecision(action, thought, changes, tuple(notes), source)

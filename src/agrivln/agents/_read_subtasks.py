"""Reading a decomposition reply: the Subtask List, and plain lists of sub-instructions.

The STL prompt asks for ``<thought>...</thought>`` then
``<subtask_list>[{"step": 1, "subtask": "...", "start_condition": "...",
"end_condition": "..."}, ...]</subtask_list>``. [`read_subtask_list`][] accepts, in order of
preference, the content of the ``<subtask_list>`` tag (closing tag optional), a fenced code
block, or the outermost ``[...]`` of the reply; the JSON may have trailing commas, single
quotes, Python literals, ``//`` comments, or be wrapped in an object (``{"subtasks": [...]}``).
Keys are matched loosely (``description``, ``Start Condition``, ``end``, ``no`` ...). A list
of plain strings is accepted too.

A list that can be used is used as given; wording problems (the paper's three principles:
particle, synonymity, connection) only become warnings. A reply is unusable (``problem`` is
set) only when no subtask with a description can be read, or when the list is visibly cut off.
"""

from __future__ import annotations

import ast
import json
import re
from dataclasses import dataclass
from typing import Any

from agrivln.agents._reasoning import strip_reasoning
from agrivln.agents._subtasks import Subtask

__all__ = ["ReadSubtasks", "read_plain_list", "read_subtask_list", "wording_warnings"]

_THOUGHT = re.compile(
    r"<\s*thought\s*>(.*?)(?:<\s*/\s*thought\s*>|<\s*subtask_list\s*>|$)", re.S | re.I
)
_LIST_TAG = re.compile(
    r"<\s*subtask[_\s\-]*list\s*>(.*?)(?:<\s*/\s*subtask[_\s\-]*list\s*>|$)", re.S | re.I
)
_FENCE = re.compile(r"```[a-zA-Z0-9_\-]*\s*\n?(.*?)(?:```|$)", re.S)
_TRAILING_COMMA = re.compile(r",\s*([\]}])")
_LINE_COMMENT = re.compile(r"(?m)^\s*//.*$|(?<=[,\[{])\s*//[^\n]*")
_MAX_READ_CHARS = 200_000

_KEY_ALIASES: dict[str, str] = {}
for _canon, _aliases in {
    "step": (
        "step",
        "no",
        "number",
        "num",
        "id",
        "index",
        "idx",
        "stepno",
        "stepnumber",
        "order",
        "subtaskno",
        "subtaskid",
        "subtasknumber",
    ),
    "subtask": (
        "subtask",
        "subtasks",
        "description",
        "desc",
        "task",
        "subinstruction",
        "instruction",
        "content",
        "text",
        "action",
        "name",
        "subtaskdescription",
        "goal",
    ),
    "start_condition": (
        "startcondition",
        "start",
        "startcond",
        "begincondition",
        "beginning",
        "begin",
        "precondition",
        "startingcondition",
        "conditionstart",
        "starttrigger",
        "when",
        "startconditions",
    ),
    "end_condition": (
        "endcondition",
        "end",
        "endcond",
        "stopcondition",
        "finishcondition",
        "completioncondition",
        "endingcondition",
        "conditionend",
        "donecondition",
        "postcondition",
        "finish",
        "until",
        "endconditions",
    ),
}.items():
    for _alias in _aliases:
        _KEY_ALIASES[_alias] = _canon


@dataclass(frozen=True, slots=True)
class ReadSubtasks:
    """What could be read from one decomposition reply.

    Attributes:
        subtasks: the subtasks read (empty when none).
        thought: the ``<thought>`` text.
        warnings: wording and format problems of a usable list.
        problem: why the reply is unusable, or ``None`` when the list may be used.
    """

    subtasks: tuple[Subtask, ...]
    thought: str = ""
    warnings: tuple[str, ...] = ()
    problem: str | None = None


def _canon_key(key: object) -> str | None:
    norm = re.sub(r"[^a-z]", "", str(key).lower())
    return _KEY_ALIASES.get(norm)


def _loads(text: str) -> Any:
    """Parse JSON leniently; raises ``ValueError`` when nothing works."""
    attempts = [text]
    cleaned = _TRAILING_COMMA.sub(r"\1", _LINE_COMMENT.sub("", text))
    if cleaned != text:
        attempts.append(cleaned)
    for attempt in attempts:
        try:
            return json.loads(attempt)
        except (ValueError, RecursionError):
            pass
    py = re.sub(
        r"\btrue\b", "True", re.sub(r"\bfalse\b", "False", re.sub(r"\bnull\b", "None", cleaned))
    )
    try:
        return ast.literal_eval(py)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        raise ValueError("not JSON") from None


def _outer_brackets(text: str) -> tuple[str | None, bool]:
    """The text from the first ``[`` to its matching ``]``; and whether the match was found."""
    start = text.find("[")
    if start < 0:
        return None, False
    depth, in_str, quote, escape = 0, False, "", False
    for i in range(start, len(text)):
        ch = text[i]
        if in_str:
            if escape:
                escape = False
            elif ch == "\\":
                escape = True
            elif ch == quote:
                in_str = False
            continue
        if ch == '"':
            in_str, quote = True, ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
            if depth == 0:
                return text[start : i + 1], True
    return text[start:], False


def _objects(text: str) -> list[Any]:
    """Every flat ``{...}`` object that parses, in order (salvage of a broken list)."""
    out = []
    for m in re.finditer(r"\{[^{}]*\}", text):
        try:
            out.append(_loads(m.group(0)))
        except ValueError:
            continue
    return out


def _unwrap(value: Any) -> Any:
    if isinstance(value, dict):
        lists = [v for v in value.values() if isinstance(v, list)]
        if len(lists) == 1:
            return lists[0]
        if any(_canon_key(k) == "subtask" for k in value):
            return [value]
    return value


def _to_subtasks(items: list[Any], warnings: list[str]) -> list[Subtask]:
    out: list[Subtask] = []
    for pos, item in enumerate(items, start=1):
        if isinstance(item, str):
            if item.strip():
                out.append(Subtask(len(out) + 1, item.strip()))
            continue
        if not isinstance(item, dict):
            warnings.append(f"item {pos} is not an object and was skipped: {str(item)[:60]!r}")
            continue
        fields: dict[str, Any] = {}
        for key, val in item.items():
            canon = _canon_key(key)
            if canon is None:
                warnings.append(f"item {pos}: unknown key {key!r} ignored")
            elif canon not in fields:
                if str(key) != canon:
                    warnings.append(f"item {pos}: key {key!r} read as {canon!r}")
                fields[canon] = val
        desc = str(fields.get("subtask") or "").strip()
        if not desc:
            warnings.append(f"item {pos} has no subtask description and was skipped")
            continue
        step = fields.get("step")
        try:
            step_no = int(str(step).strip().lstrip("#").rstrip(".")) if step is not None else None
        except ValueError:
            step_no = None
        expected = len(out) + 1
        if step_no != expected:
            warnings.append(f"item {pos}: step {step!r} renumbered as {expected}")
        out.append(
            Subtask(
                expected,
                desc,
                str(fields.get("start_condition") or "").strip(),
                str(fields.get("end_condition") or "").strip(),
            )
        )
    return out


def _norm_words(text: str) -> str:
    return " ".join(re.sub(r"[^a-z0-9 ]", " ", text.lower()).split())


_SPLITTABLE = re.compile(r"\b(?:and then|then|after that|afterwards|and finally)\b", re.I)
_STOPS = re.compile(r"\b(?:stop|stops|halt|park)\b", re.I)


def wording_warnings(subtasks: tuple[Subtask, ...] | list[Subtask]) -> list[str]:
    """The paper's three principles, checked as far as text allows (warnings only).

    - *particle*: a subtask holding a sequencing word (``then``, ``after that``) may be
      splittable further;
    - *synonymity*: duplicate subtasks repeat the instruction;
    - *connection*: the first start condition is ``always``; each start condition repeats the
      previous end condition; only the last subtask stops the robot; every condition is given.
    """
    out: list[str] = []
    seen: dict[str, int] = {}
    n = len(subtasks)
    for i, s in enumerate(subtasks):
        k = i + 1
        if _SPLITTABLE.search(s.description):
            out.append(f"particle: subtask {k} may be splittable ({s.description[:60]!r})")
        key = _norm_words(s.description)
        if key in seen:
            out.append(f"synonymity: subtask {k} repeats subtask {seen[key]}")
        seen.setdefault(key, k)
        if not s.start_condition:
            out.append(f"connection: subtask {k} has no start condition")
        if not s.end_condition:
            out.append(f"connection: subtask {k} has no end condition")
        if k == 1 and s.start_condition and "always" not in s.start_condition.lower():
            out.append(
                f"connection: the first start condition is {s.start_condition!r}, not 'always'"
            )
        prev_end = subtasks[i - 1].end_condition if k > 1 else ""
        if (
            s.start_condition
            and prev_end
            and _norm_words(s.start_condition) != _norm_words(prev_end)
        ):
            out.append(
                f"connection: start condition of subtask {k} does not repeat the end "
                f"condition of subtask {k - 1}"
            )
        if k < n and _STOPS.search(s.description):
            out.append(f"connection: subtask {k} stops the robot but is not the last")
    return out


def read_subtask_list(text: str | None) -> ReadSubtasks:
    """Read an STL reply; never raises (see the module docstring for what is accepted)."""
    raw = (text or "")[:_MAX_READ_CHARS]
    if not raw.strip():
        return ReadSubtasks((), problem="the reply was empty")
    body, _ = strip_reasoning(raw)
    m = _THOUGHT.search(body)
    thought = m.group(1).strip() if m else ""
    warnings: list[str] = []

    tag = _LIST_TAG.search(body)
    region = None
    if tag is not None:
        region = tag.group(1)
        if not re.search(r"<\s*/\s*subtask[_\s\-]*list\s*>", body, re.I):
            warnings.append("format: the closing </subtask_list> tag is missing")
    else:
        closed_thought = m is not None and re.match(r"<\s*/\s*thought", body[m.end(1) :], re.I)
        after = body[m.end() :] if m is not None and closed_thought else body
        fence = _FENCE.search(after)
        region = fence.group(1) if fence else after
        warnings.append("format: no <subtask_list> tag")
    fence = _FENCE.search(region)
    if fence is not None and "[" in fence.group(1):
        region = fence.group(1)

    candidate, closed = _outer_brackets(region)
    if candidate is None:
        objs = _objects(region)
        if not objs:
            return ReadSubtasks((), thought, tuple(warnings), "no JSON list was found in the reply")
        value: Any = objs
    else:
        if not closed:
            return ReadSubtasks(
                (), thought, tuple(warnings), "the JSON list is cut off (no closing bracket)"
            )
        try:
            value = _unwrap(_loads(candidate))
        except ValueError:
            value = _objects(candidate)
            if not value:
                return ReadSubtasks(
                    (), thought, tuple(warnings), "the JSON list could not be parsed"
                )
            warnings.append("format: the JSON list was broken; its objects were read one by one")
    if not isinstance(value, list):
        value = _unwrap(value)
    if not isinstance(value, list):
        return ReadSubtasks((), thought, tuple(warnings), "the subtask list is not a JSON list")
    subtasks = _to_subtasks(value, warnings)
    if not subtasks:
        return ReadSubtasks(
            (), thought, tuple(warnings), "the list holds no subtask with a description"
        )
    warnings.extend(wording_warnings(subtasks))
    return ReadSubtasks(tuple(subtasks), thought, tuple(warnings))


_HTML_PAGE = re.compile(r"<\s*(?:!doctype\s+html|html)\b", re.I)
_RUNAWAY_WORD = re.compile(r"\S{40,}")
"""One "word" of 40 characters or more is a runaway reply, not a sub-instruction."""
_MARKER = re.compile(r"^\s*(?:\d{1,3}\s*[.):\-]|[-*•]|step\s*\d{1,3}\s*[.):\-]?)\s*", re.I)


def read_plain_list(text: str | None) -> list[str]:
    """Read a plain list of sub-instructions (the DILLM baseline's reply); never raises.

    Accepts numbered (``1.``, ``2)``), bulleted (``-``, ``*``) or ``Step 1:`` lines, a JSON list
    of strings or of objects (their ``subtask``/``description``/``sub_instruction``... key),
    or, failing those, one sub-instruction per non-empty line. Lines that look like a
    preamble (ending with ``:``) are dropped, and so is markup (tags, ``<thought>`` blocks,
    an HTML page's head). An HTML page gives no item, nor does a line that is one run of 40 or
    more characters without a space.
    """
    raw, _ = strip_reasoning((text or "")[:_MAX_READ_CHARS])
    if _HTML_PAGE.search(raw):
        return []  # a proxy's or server's error page, not a list
    # Markup is never a sub-instruction: drop thoughts, HTML heads and scripts, then the tags.
    raw = re.sub(r"(?is)<\s*(thought|head|script|style)\b[^>]*>.*?<\s*/\s*\1\s*>", " ", raw)
    raw = re.sub(r"<[^<>\n]{0,200}>", " ", raw).strip()
    if not raw:
        return []
    candidate, closed = _outer_brackets(raw)
    if candidate is not None and closed:
        try:
            value = _unwrap(_loads(candidate))
        except ValueError:
            value = None
        if isinstance(value, list) and value and all(isinstance(v, str) for v in value):
            return [v.strip() for v in value if v.strip()]
        if isinstance(value, list) and value and all(isinstance(v, (str, dict)) for v in value):
            # Objects such as {"step": 1, "description": "..."}: their description key.
            pieces = [s.description for s in _to_subtasks(value, [])]
            if pieces:
                return pieces
    lines = [
        line.strip()
        for line in raw.splitlines()
        if line.strip() and not line.strip().startswith("```")
    ]
    marked = [line for line in lines if _MARKER.match(line)]
    chosen = marked if marked else [line for line in lines if not line.endswith(":")]
    out = []
    for line in chosen:
        item = _MARKER.sub("", line, count=1).strip().strip('"').strip()
        if item and re.search(r"[A-Za-z]", item) and not _RUNAWAY_WORD.fullmatch(item):
            out.append(item)
    return out

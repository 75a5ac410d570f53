"""IMAC's mistake check: the VLM compares the instruction, then the current subtask, with the
camera image and corrects a mistake it is confident about.

Two checks, each one VLM call with one image:

- [`check_instruction`][], once per episode before the Subtask List, with frame 0 and the
  whole instruction (prompt ``check_instruction``); an accepted correction replaces the
  instruction the Subtask List is built from.
- [`check_subtask`][], at every step, with the step's frame and the subtask the robot works
  on (the one doing, else the first pending; prompt ``check_subtask``); an accepted correction
  replaces that subtask's description from the next step on.

Both prompts ask for ``<thought>...</thought>``, then ``<mistake>none</mistake>`` or
``<mistake>`` holding the wrong words and, with them, ``<corrected_instruction>`` /
``<corrected_subtask>``. IMAC's own prompt (the authors' ``IMAC.py``, usable with
``--prompts DIR``) answers ``<mistake> None. </mistake>`` or the mistaken span, then
``<corrected_instruction>`` and ``<decision_summary>``; both are read alike. [`read_check`][]
reads a reply and never raises; the rules, in order:

1. Reasoning blocks (``<think>...</think>``) are removed; the thought is the first ``<thought>``;
   the summary is the first ``<decision_summary>`` (or ``<summary>``).
2. The verdict is the first ``<mistake>`` tag outside the thought (also ``<has_mistake>``,
   ``<verdict>``, ``<answer>``): ``none``/``no``/``false`` or a sentence saying there is no
   mistake mean none; ``yes``/``true`` mean a mistake; an unsure word (``unsure``, ``maybe``)
   means none (the prompts ask for a mistake only when sure; noted); any other text is the
   mistaken words themselves (the *span*), and means a mistake. Without such a tag, a
   correction tag means a mistake, and a sentence saying there is no mistake means none.
3. The correction is the first non-empty ``<corrected_instruction>``, ``<corrected_subtask>``,
   ``<corrected>`` or ``<correction>`` tag outside the thought (closing tag optional).
4. A reply with neither verdict nor correction is unusable; so is a mistake claimed without a
   correction. A correction beside a "no" verdict is ignored (the verdict wins; noted).

A correction read is then judged against the text checked ([`judge_correction`][]): the same
text is no correction; one that keeps less than [`MIN_SIMILARITY`][] of the words, or is much
longer, is a rewrite, not a minimal change, and is rejected. Everything, rejected corrections
included, is recorded; nothing stops the episode.
"""

from __future__ import annotations

import difflib
import re
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from agrivln.agents._calls import ask
from agrivln.agents._options import AgentOptions
from agrivln.agents._prompts import SHIPPED_PROMPTS, PromptSet
from agrivln.agents._subtasks import Subtask
from agrivln.agents._tags import prepare_reply, split_thought, tag_text
from agrivln.data import word_places
from agrivln.models import NO_USAGE, ChatModel, GenerationConfig, Usage

__all__ = [
    "CHECK_TAGS",
    "MistakeCheck",
    "ReadCheck",
    "check_instruction",
    "check_subtask",
    "judge_correction",
    "read_check",
]

Verdict = Literal["no mistake", "mistake", "unreadable"]

MAX_READ_CHARS = 100_000
"""Replies are cut to this length before reading."""
MIN_SIMILARITY = 0.5
"""A correction must keep at least this share of the checked text's words (difflib's ratio
over the two word lists); below it, it is a rewrite and is rejected."""

CHECK_TAGS: tuple[str, ...] = ("<mistake>", "<corrected_instruction>", "<corrected_subtask>")
"""The tags a check's verdict and correction are read from (agrivln's prompts and IMAC's)."""

_VERDICT = r"mistake|has[\s_\-]*mistake|verdict|answer"
_SUMMARY = r"decision[\s_\-]*summary|summary"
_CORRECTION = r"corrected[\s_\-]*(?:instruction|subtask|description)?|correction"
_YES = re.compile(r"^\W*(?:yes|true|1|mistake|there\s+is\s+a\s+mistake|found)\b", re.I)
_NO = re.compile(r"^\W*(?:no|false|0|none|nothing|no\s+mistakes?|correct|n/a)\b", re.I)
_UNSURE = re.compile(
    r"^\W*(?:unsure|uncertain|unclear|not\s+sure|maybe|possibly|perhaps|unknown)\b", re.I
)
_NO_SENTENCE = re.compile(
    r"\b(?:no\s+mistakes?|(?:does|do)\s+not\s+contain\s+(?:a|any)\s+mistakes?|"
    r"(?:contains?|has|have|found|see)\s+no\s+mistakes?|is\s+(?:correct|consistent)\b)",
    re.I,
)


@dataclass(frozen=True, slots=True)
class ReadCheck:
    """What could be read from one check reply.

    Attributes:
        verdict: ``no mistake``, ``mistake`` or ``unreadable``.
        correction: the corrected text read (``None`` without one, or with a "no" verdict).
        thought: the ``<thought>`` text.
        notes: problems met while reading.
        problem: why the reply is unusable, or ``None``.
        span: the mistaken words the ``<mistake>`` tag named, when it named some.
        summary: the ``<decision_summary>`` text.
    """

    verdict: Verdict
    correction: str | None = None
    thought: str = ""
    notes: tuple[str, ...] = ()
    problem: str | None = None
    span: str | None = None
    summary: str = ""


def read_check(text: str) -> ReadCheck:
    """Read one mistake-check reply (see the module docstring); never raises."""
    body, notes = prepare_reply(text, MAX_READ_CHARS)
    thought, outside = split_thought(body)
    said = tag_text(outside, _VERDICT)
    correction = tag_text(outside, _CORRECTION)
    summary = tag_text(outside, _SUMMARY) or ""
    verdict: Verdict = "unreadable"
    span: str | None = None
    if said is not None:
        if _YES.match(said):
            verdict = "mistake"
        elif _NO.match(said) or _NO_SENTENCE.search(said):
            verdict = "no mistake"
        elif _UNSURE.match(said):
            verdict = "no mistake"
            notes.append(f"the verdict {said[:60]!r} is unsure: taken as no mistake")
        else:
            verdict, span = "mistake", said[:500]
    if verdict == "unreadable":
        if correction is not None:
            verdict = "mistake"
            notes.append("no readable verdict; the correction given was taken as a mistake")
        elif _NO_SENTENCE.search(outside):
            verdict = "no mistake"
            notes.append("no <mistake> tag; the reply says there is no mistake")
    if verdict == "unreadable":
        return ReadCheck(
            "unreadable", None, thought, tuple(notes), "no verdict could be read", None, summary
        )
    if verdict == "no mistake":
        if correction is not None:
            notes.append("a correction was given beside a 'no' verdict and was ignored")
        return ReadCheck("no mistake", None, thought, tuple(notes), None, None, summary)
    if correction is None:
        problem = "a mistake was claimed but no correction given"
        return ReadCheck("mistake", None, thought, tuple(notes), problem, span, summary)
    return ReadCheck("mistake", correction, thought, tuple(notes), None, span, summary)


def judge_correction(checked: str, correction: str) -> str | None:
    """Why ``correction`` is not a usable minimal correction of ``checked``, else ``None``."""
    a, b = checked.split(), correction.split()
    if a == b:
        return "the correction is the same as the text checked"
    if len(correction) > 2 * len(checked) + 200:
        return (
            f"the correction has {len(correction)} characters against the text's "
            f"{len(checked)}: a rewrite, not a minimal change"
        )
    ratio = difflib.SequenceMatcher(a=a, b=b, autojunk=False).ratio()
    if ratio < MIN_SIMILARITY:
        return (
            f"the correction keeps too little of the text (word similarity {ratio:.2f}, at "
            f"least {MIN_SIMILARITY} wanted): a rewrite, not a minimal change"
        )
    return None


@dataclass
class MistakeCheck:
    """One check and what came of it.

    Attributes:
        target: ``instruction`` or ``subtask``.
        checked: the text checked (the instruction, or the subtask's description).
        subtask_number: the subtask's number (``None`` for the instruction).
        step: the step whose frame was seen (0 for the instruction check).
        verdict: as read ([`ReadCheck`][]).
        span: the mistaken words the model named, else ``None``.
        summary: the model's ``<decision_summary>``, else empty.
        correction: the accepted correction, else ``None``.
        proposed: the correction the model proposed, accepted or not.
        rejected: why a proposed correction was not accepted, else ``None``.
        thought: the model's thought.
        raw_reply: the whole reply.
        notes: reading problems.
        problem: why the reply was unusable, else ``None``.
        prompt_hash: the template's hash.
        usage: the call's usage.
    """

    target: str
    checked: str
    subtask_number: int | None = None
    step: int = 0
    verdict: str = "unreadable"
    span: str | None = None
    summary: str = ""
    correction: str | None = None
    proposed: str | None = None
    rejected: str | None = None
    thought: str = ""
    raw_reply: str = ""
    notes: list[str] = field(default_factory=list)
    problem: str | None = None
    prompt_hash: str | None = None
    usage: Usage = NO_USAGE

    def to_record(self) -> dict[str, Any]:
        """JSON-ready, every attribute (usage as a dict)."""
        record = asdict(self)
        record["usage"] = asdict(self.usage)
        return record


async def _check(
    vlm: ChatModel,
    target: str,
    template_name: str,
    checked: str,
    image_jpeg: bytes,
    options: AgentOptions,
    prompts: PromptSet,
    values: dict[str, str],
    *,
    subtask_number: int | None = None,
    step: int = 0,
) -> MistakeCheck:
    template = prompts.get(template_name)
    config = GenerationConfig(temperature=options.temperature, max_tokens=options.max_tokens)
    reply = await ask(vlm, template.render(images=(image_jpeg,), **values), config)
    read = read_check(reply.text)
    result = MistakeCheck(
        target,
        checked,
        subtask_number,
        step,
        read.verdict,
        span=read.span,
        summary=read.summary,
        thought=read.thought,
        raw_reply=reply.text,
        notes=list(read.notes),
        problem=read.problem,
        prompt_hash=template.sha256,
        usage=reply.usage,
    )
    if read.problem is not None and reply.finish_reason == "length":
        result.problem = f"{read.problem} (the reply hit the token limit)"
    if read.span is not None and read.span.lower() not in checked.lower():
        result.notes.append(f"the mistaken words named ({read.span[:80]!r}) are not in the text")
    if read.correction is not None:
        result.proposed = read.correction
        result.rejected = judge_correction(checked, read.correction)
        if result.rejected is None:
            result.correction = read.correction
            places = len(word_places(checked, read.correction))
            if places > 1:
                result.notes.append(f"the correction changes {places} places")
    return result


async def check_instruction(
    vlm: ChatModel,
    instruction: str,
    frame0_jpeg: bytes,
    options: AgentOptions,
    prompts: PromptSet = SHIPPED_PROMPTS,
) -> MistakeCheck:
    """IMAC's first check: frame 0 and the whole instruction (prompt ``check_instruction``)."""
    return await _check(
        vlm,
        "instruction",
        "check_instruction",
        instruction,
        frame0_jpeg,
        options,
        prompts,
        {"instruction": instruction},
    )


async def check_subtask(
    vlm: ChatModel,
    instruction: str,
    subtask: Subtask,
    frame_jpeg: bytes,
    options: AgentOptions,
    prompts: PromptSet = SHIPPED_PROMPTS,
    *,
    step: int = 0,
) -> MistakeCheck:
    """IMAC's per-step check of one subtask's description (prompt ``check_subtask``)."""
    return await _check(
        vlm,
        "subtask",
        "check_subtask",
        subtask.description,
        frame_jpeg,
        options,
        prompts,
        {
            "instruction": instruction,
            "subtask_number": str(subtask.step),
            "subtask": subtask.description,
            "start_condition": subtask.start_condition or "always",
            "end_condition": subtask.end_condition or "the subtask is carried out",
        },
        subtask_number=subtask.step,
        step=step,
    )

"""T-araVLN's instruction translator: the spoken instruction rewritten as a formal one.

Called once per episode, before the Subtask List, with its own model (the translator LLM).
The prompt (``translate``) sends the instruction inside ``<spoken_instruction>`` and asks for
``<thought>...</thought>`` then ``<formal_instruction>...</formal_instruction>``; T-araVLN's own
prompt (the authors' ``translator.py``, usable with ``--prompts DIR``) sends
``<before_instruction>`` and answers in ``<after_instruction>``, and both are read alike.
[`read_translation`][] reads a reply robustly and never raises; the rules, in order:

1. Reasoning blocks (``<think>...</think>``) are removed first, as for every reply.
2. The thought is the first ``<thought>`` tag's text (a missing closing tag ends at the next tag).
3. The translation is the first non-empty ``<formal_instruction>`` or ``<after_instruction>``
   tag outside the thought (closing tag optional: it then ends at the next tag or the end of the
   reply); spellings such as ``<formal instruction>``, ``<After-Instruction>`` count. Failing that, a tag of another
   name (``<translation>``, ``<rewritten_instruction>``, ``<instruction>``, ``<answer>``,
   ``<output>``); then a ``Formal instruction: ...`` line (and what follows it up to a blank
   line); then a fenced code block; then, when the reply has no tag at all, the whole reply.
4. Whitespace is collapsed and wrapping quotes are removed.
5. The reply is unusable (``problem`` set) when no text is left, when the text is an echo of
   input markup (``<spoken_instruction>``, ``<before_instruction>``), or when it is more than
   [`MAX_GROWTH`][] times as long as the instruction (a model that rambles on instead of rewriting).

An unusable reply is recorded, and the episode goes on with the original instruction.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from typing import Any

from agrivln.agents._calls import ask
from agrivln.agents._options import AgentOptions
from agrivln.agents._prompts import SHIPPED_PROMPTS, PromptSet
from agrivln.agents._tags import ANY_TAG, clean_text, prepare_reply, split_thought, tag_text
from agrivln.models import NO_USAGE, ChatModel, GenerationConfig, Usage

__all__ = [
    "TRANSLATION_TAGS",
    "ReadTranslation",
    "Translation",
    "read_translation",
    "translate_instruction",
]

MAX_READ_CHARS = 100_000
"""Replies are cut to this length before reading."""
MIN_WORDS = 2
"""A translation must hold at least this many words of two letters or more."""
MAX_GROWTH = 4.0
"""A translation longer than this many times the instruction (plus 400 characters) is unusable."""

TRANSLATION_TAGS: tuple[str, ...] = ("<formal_instruction>", "<after_instruction>")
"""The tags a translation is read from: agrivln's prompt's, then T-araVLN's."""

_TAG_NAME = r"(?:formal|after)[\s_\-]*instruction"
_ALIASES = "|".join(
    (
        r"translation",
        r"translated[\s_\-]*instruction",
        r"rewritten[\s_\-]*instruction",
        r"written[\s_\-]*instruction",
        r"instruction",
        r"answer",
        r"output",
    )
)
_LABEL_LINE = re.compile(
    r"(?im)^\W*(?:the\s+)?(?:formal|translated|rewritten|written)\s+instruction\s*\**\s*[:=\-]\s*"
)
_LETTER_WORD = re.compile(r"[^\W\d_]{2,}")
_FENCE = re.compile(r"```[A-Za-z0-9_\-]*\s*\n?(.*?)(?:```|$)", re.S)
_SPOKEN_TAG = re.compile(r"<\s*/?\s*(?:spoken|before)[\s_\-]*instruction", re.I)


@dataclass(frozen=True, slots=True)
class ReadTranslation:
    """What could be read from one translator reply.

    Attributes:
        text: the formal instruction (empty when none could be read).
        thought: the ``<thought>`` text.
        source: where the text came from: ``tag``, ``alias``, ``line``, ``fence``, ``whole`` or
            ``none``.
        notes: problems met while reading.
        problem: why the reply is unusable, or ``None``.
    """

    text: str
    thought: str = ""
    source: str = "none"
    notes: tuple[str, ...] = ()
    problem: str | None = None


def read_translation(text: str, instruction: str = "") -> ReadTranslation:
    """Read one translator reply (see the module docstring for the rules); never raises.

    Args:
        text: the reply.
        instruction: the spoken instruction, to judge a runaway reply's length.
    """
    body, notes = prepare_reply(text, MAX_READ_CHARS)
    thought, outside = split_thought(body)
    found = tag_text(outside, _TAG_NAME)
    source = "tag" if found else "none"
    if found is None:
        found = tag_text(outside, _ALIASES)
        if found is not None:
            source = "alias"
            notes.append("the formal instruction was read from a tag of another name")
    if found is None:
        label = _LABEL_LINE.search(outside)
        if label is not None:
            rest = outside[label.end() :]
            found = re.split(r"\n\s*\n", rest, maxsplit=1)[0]
            source = "line"
    if found is None:
        fence = _FENCE.search(outside)
        if fence is not None and fence.group(1).strip():
            found, source = fence.group(1), "fence"
    if found is None and not ANY_TAG.search(body) and body.strip():
        found, source = body, "whole"
        notes.append(
            "no <formal_instruction> or <after_instruction> tag: the whole reply was taken as "
            "the translation"
        )
    cleaned = clean_text(found) if found else ""
    problem: str | None = None
    if not cleaned:
        problem = "no formal instruction could be read from the reply"
        source = "none"
    elif len(_LETTER_WORD.findall(cleaned)) < MIN_WORDS:
        problem = f"the reply holds no instruction (fewer than {MIN_WORDS} words): {cleaned[:60]!r}"
    elif _SPOKEN_TAG.search(outside) and not tag_text(outside, _TAG_NAME):
        problem = "the reply repeats the instruction's input markup instead of a translation"
    elif instruction and len(cleaned) > MAX_GROWTH * len(instruction) + 400:
        problem = (
            f"the translation has {len(cleaned)} characters, more than {MAX_GROWTH:g} times the "
            f"instruction's {len(instruction)}"
        )
    return ReadTranslation(
        cleaned if problem is None else "", thought, source, tuple(notes), problem
    )


@dataclass
class Translation:
    """The translator's work in one episode.

    Attributes:
        original: the instruction as given.
        instruction: the instruction the Subtask List is built from: the translation, or the
            original when the reply was unusable.
        thought: the translator's ``<thought>``.
        raw_reply: the translator's whole reply.
        source: where the translation was read from (see [`ReadTranslation`][]).
        notes: reading problems.
        problem: why the reply was unusable (the original was kept), else ``None``.
        model: the translator model's name.
        prompt_hash: the hash of the template used.
        usage: the usage of the call.
    """

    original: str
    instruction: str
    thought: str = ""
    raw_reply: str = ""
    source: str = "none"
    notes: list[str] = field(default_factory=list)
    problem: str | None = None
    model: str | None = None
    prompt_hash: str | None = None
    usage: Usage = NO_USAGE

    @property
    def used(self) -> bool:
        """Whether the translation (not the original) went on to the Subtask List."""
        return self.problem is None

    def to_record(self) -> dict[str, Any]:
        """JSON-ready: ``original``, ``translation`` (``None`` when unusable), ``thought``,
        ``raw_reply``, ``source``, ``notes``, ``problem``, ``used``, ``model``,
        ``prompt_hash``, ``usage``."""
        return {
            "original": self.original,
            "translation": self.instruction if self.used else None,
            "thought": self.thought,
            "raw_reply": self.raw_reply,
            "source": self.source,
            "notes": list(self.notes),
            "problem": self.problem,
            "used": self.used,
            "model": self.model,
            "prompt_hash": self.prompt_hash,
            "usage": asdict(self.usage),
        }


async def translate_instruction(
    llm: ChatModel,
    instruction: str,
    options: AgentOptions,
    prompts: PromptSet = SHIPPED_PROMPTS,
) -> Translation:
    """Ask the translator once; an unusable reply keeps the original instruction.

    The call uses the agent's temperature and ``options.stl_max_tokens`` (a translation is
    about as long as a Subtask List's input).
    """
    template = prompts.get("translate")
    config = GenerationConfig(temperature=options.temperature, max_tokens=options.stl_max_tokens)
    reply = await ask(llm, template.render(instruction=instruction), config)
    read = read_translation(reply.text, instruction)
    notes = list(read.notes)
    problem = read.problem
    if problem is not None and reply.finish_reason == "length":
        problem += " (the reply hit the token limit)"
    return Translation(
        original=instruction,
        instruction=read.text if problem is None else instruction,
        thought=read.thought,
        raw_reply=reply.text,
        source=read.source,
        notes=notes,
        problem=problem,
        model=llm.name,
        prompt_hash=template.sha256,
        usage=reply.usage,
    )

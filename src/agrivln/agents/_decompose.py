"""Turning an instruction into subtasks: AgriVLN's STL, the DILLM baseline, the SIA rules."""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field
from typing import Any

from agrivln.agents._calls import ask
from agrivln.agents._options import AgentOptions
from agrivln.agents._prompts import SHIPPED_PROMPTS, PromptSet
from agrivln.agents._read_subtasks import read_plain_list, read_subtask_list
from agrivln.agents._subtasks import Subtask
from agrivln.models import NO_USAGE, ChatModel, GenerationConfig, Message, Usage

__all__ = [
    "Decomposition",
    "decompose_dillm",
    "decompose_sia",
    "decompose_stl",
    "fallback_subtasks",
    "split_instruction",
    "subtasks_from_pieces",
]

FALLBACK_END = "Everything the instruction asks for is done"


@dataclass
class Decomposition:
    """The subtasks of one episode and how they were obtained.

    Attributes:
        subtasks: the subtasks used.
        source: ``stl``, ``dillm``, ``sia`` or ``fallback``.
        thought: the model's ``<thought>`` (STL only).
        attempts: one ``{"raw_reply", "problem"}`` per model call, in order.
        warnings: wording and format problems of the list used.
        fallback_reason: why the fallback was used, else ``None``.
        usage: the usage of every call made.
    """

    subtasks: tuple[Subtask, ...]
    source: str
    thought: str = ""
    attempts: list[dict[str, Any]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    fallback_reason: str | None = None
    usage: Usage = NO_USAGE

    @property
    def fallback_used(self) -> bool:
        """Whether the one-subtask fallback is in use."""
        return self.fallback_reason is not None

    @property
    def raw_reply(self) -> str | None:
        """The last model reply, or ``None`` when no model was asked."""
        return self.attempts[-1]["raw_reply"] if self.attempts else None


def fallback_subtasks(instruction: str) -> tuple[Subtask, ...]:
    """One subtask holding the whole instruction (used when no list can be read)."""
    return (Subtask(1, instruction.strip() or "Follow the instruction", "always", FALLBACK_END),)


def subtasks_from_pieces(pieces: list[str]) -> tuple[Subtask, ...]:
    """Subtasks from plain sub-instructions, chained by the connection principle.

    The first starts ``always``; subtask k ends when "<piece k>" is carried out, and subtask
    k+1 starts on that same condition.
    """
    out: list[Subtask] = []
    for k, piece in enumerate(pieces, start=1):
        start = "always" if k == 1 else out[-1].end_condition
        out.append(Subtask(k, piece, start, f'"{piece}" is carried out'))
    return tuple(out)


async def decompose_stl(
    llm: ChatModel,
    instruction: str,
    options: AgentOptions,
    prompts: PromptSet = SHIPPED_PROMPTS,
) -> Decomposition:
    """AgriVLN's Subtask List: ask the LLM, read robustly, ask once more, else fall back.

    A usable list is used as given (its wording problems become warnings). When the reply is
    unusable, the LLM is asked again (``options.stl_retries`` times, 1 by default) with its
    own reply and the problem shown; when that fails too, one subtask holding the whole
    instruction is used and the fallback is recorded.
    """
    template = prompts.get("stl")
    config = GenerationConfig(temperature=options.temperature, max_tokens=options.stl_max_tokens)
    messages = template.render(instruction=instruction)
    dec = Decomposition((), "stl")
    for attempt in range(1 + max(0, options.stl_retries)):
        reply = await ask(llm, messages, config)
        dec.usage = dec.usage + reply.usage
        read = read_subtask_list(reply.text)
        problem = read.problem
        if problem is not None and reply.finish_reason == "length":
            problem += " (the reply hit the token limit)"
        dec.attempts.append({"raw_reply": reply.text, "problem": problem})
        if problem is None:
            dec.subtasks, dec.thought = read.subtasks, read.thought
            dec.warnings.extend(read.warnings)
            if attempt:
                dec.warnings.append(f"the list was read on attempt {attempt + 1}")
            return dec
        retry = prompts.get("stl_retry").render(problem=problem)
        messages = [*messages, Message("assistant", reply.text[:20_000]), *retry]
    dec.subtasks = fallback_subtasks(instruction)
    dec.source = "fallback"
    dec.fallback_reason = f"no usable subtask list after {len(dec.attempts)} replies: " + str(
        dec.attempts[-1]["problem"]
    )
    return dec


async def decompose_dillm(
    llm: ChatModel,
    instruction: str,
    options: AgentOptions,
    prompts: PromptSet = SHIPPED_PROMPTS,
) -> Decomposition:
    """The DILLM baseline: a one-line prompt, a plain list back, no retry; fallback when empty."""
    template = prompts.get("dillm")
    config = GenerationConfig(temperature=options.temperature, max_tokens=options.stl_max_tokens)
    reply = await ask(llm, template.render(instruction=instruction), config)
    pieces = read_plain_list(reply.text)
    dec = Decomposition((), "dillm", usage=reply.usage)
    dec.attempts.append({"raw_reply": reply.text, "problem": None if pieces else "no list items"})
    if not pieces:
        dec.subtasks = fallback_subtasks(instruction)
        dec.source = "fallback"
        dec.fallback_reason = "no sub-instruction could be read from the reply"
        return dec
    if len(pieces) > 30:
        dec.warnings.append(f"{len(pieces)} items read; only the first 30 are used")
        pieces = pieces[:30]
    dec.subtasks = subtasks_from_pieces(pieces)
    return dec


_SENTENCE_END = re.compile(r"(?<=[.!?;])\s+")
_SEQUENCING = ("and then", "after that", "afterwards", "then")
_CONDITIONS = ("once", "until", "when you see", "when you reach", "when you get to", "as soon as")
_CONNECTIVE = re.compile(
    r"\b(" + "|".join(re.escape(c) for c in (*_SEQUENCING, *_CONDITIONS)) + r")\b", re.I
)


def split_instruction(instruction: str) -> list[str]:
    """The SIA baseline's rules: split an instruction into sub-instructions with no model.

    1. Whitespace is collapsed.
    2. Sentences end at ``.``, ``!``, ``?`` or ``;`` followed by whitespace (so ``2.5 m`` is
       not cut).
    3. Within a sentence, a new piece begins before each connective, matched as whole words,
       case-insensitively, longest first: ``and then``, ``after that``, ``afterwards``,
       ``then``, ``once``, ``until``, ``when you see``, ``when you reach``,
       ``when you get to``, ``as soon as``.
    4. Sequencing connectives (``and then``, ``after that``, ``afterwards``, ``then``) are
       dropped from the piece they begin; condition connectives (``once``, ``until``,
       ``when you ...``, ``as soon as``) stay at its start, since they carry the condition.
    5. Each piece is trimmed of spaces, commas and a leading ``and``, and of final
       punctuation; pieces with no letter are dropped. An instruction that leaves no piece
       is one piece.
    """
    text = " ".join(instruction.split())
    pieces: list[str] = []
    for sentence in _SENTENCE_END.split(text):
        cuts = [m.start() for m in _CONNECTIVE.finditer(sentence)]
        bounds = [0, *cuts, len(sentence)]
        for a, b in itertools.pairwise(bounds):
            piece = sentence[a:b]
            m = _CONNECTIVE.match(piece)
            if m and m.group(1).lower() in _SEQUENCING:
                piece = piece[m.end() :]
            piece = re.sub(r"^[\s,]*(?:and\b)?[\s,]*", "", piece)
            piece = re.sub(r"[\s,.;:!?]+$", "", piece).strip()
            piece = re.sub(r"\s+(?:and|,)$", "", piece).strip()
            if re.search(r"[A-Za-z]", piece):
                pieces.append(piece)
    return pieces or [text]


def decompose_sia(instruction: str) -> Decomposition:
    """The SIA baseline's subtasks (no model): [`split_instruction`][], chained."""
    pieces = split_instruction(instruction)
    return Decomposition(subtasks_from_pieces(pieces), "sia")

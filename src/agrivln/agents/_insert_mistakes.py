"""A2A-MI for a dataset (``agrivln data mistakes``): from the world's words, by a model, or by rules.

World episodes record where the words the world wrote are (``info.json``'s
``world.words.instruction``); each of their variants replaces one such word of the right kind
([`agrivln.data.world_mistake`][]), with no model and no guess. Other episodes (real A2A
ones) get theirs from the model with ``--llm``, else from the rules
([`agrivln.data.rule_mistake`][]); a world episode whose words hold none of a kind falls back
the same way, and its ``source`` says why.

By a model: an LLM is asked to insert one mistake of a named kind.
The prompt (``insert_mistake``) asks for ``<thought>`` and ``<mistaken_instruction>``. The
text read (tag, closing tag optional; else a tag named ``instruction``/``answer``/``output``)
must pass [`agrivln.data.check_mistake`][] (one place, a few words); when it does not, the
model is asked once more with the problem (``insert_mistake_retry``), and when that fails too
the rules ([`agrivln.data.rule_mistake`][]) make the variant, which is recorded as such.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from agrivln.agents._calls import ask
from agrivln.agents._prompts import SHIPPED_PROMPTS, PromptSet
from agrivln.agents._tags import prepare_reply, split_thought, tag_text
from agrivln.data import (
    MISTAKE_KINDS,
    InsertedMistake,
    InstructionWord,
    MistakeDatasetReport,
    check_mistake,
    load_dataset,
    recorded_words,
    rule_mistake,
    word_places,
    world_mistake,
    write_mistake_dataset,
)
from agrivln.models import NO_USAGE, ChatModel, GenerationConfig, Message, Usage

__all__ = ["MistakePlan", "llm_mistake", "make_mistake_dataset", "plan_mistakes"]

KIND_RULES: dict[str, str] = {
    "adjective": "change one describing word, such as a landmark's colour or size",
    "noun": "swap one landmark for another object",
    "verb": "reverse one movement, such as a turn direction",
}
"""What each kind of mistake changes, as the prompt's ``${kind_rule}`` says it."""

_TAG = r"mistaken[\s_\-]*instruction"
_ALIASES = r"instruction|answer|output"


def read_mistaken(text: str) -> str | None:
    """The mistaken instruction of a reply, or ``None`` (reasoning and thought skipped)."""
    body, _notes = prepare_reply(text, 100_000)
    _thought, outside = split_thought(body)
    return tag_text(outside, _TAG) or tag_text(outside, _ALIASES)


@dataclass
class MistakePlan:
    """The variants planned for a dataset, before they are written.

    Attributes:
        mistakes: per episode id, per kind, the mistake or why there is none.
        attempts: per episode id and kind, the model's replies and their problems.
        usage: the usage of every model call.
    """

    mistakes: dict[str, dict[str, InsertedMistake | str]] = field(default_factory=dict)
    attempts: dict[str, dict[str, list[dict[str, Any]]]] = field(default_factory=dict)
    usage: Usage = NO_USAGE


async def llm_mistake(
    model: ChatModel,
    instruction: str,
    kind: str,
    *,
    prompts: PromptSet = SHIPPED_PROMPTS,
    retries: int = 1,
    temperature: float | None = 0.0,
) -> tuple[InsertedMistake | None, list[dict[str, Any]], Usage]:
    """Ask ``model`` for one ``kind`` mistake; the mistake (``None`` if every reply failed the
    check), one ``{"raw_reply", "problem"}`` per reply, and the usage."""
    template = prompts.get("insert_mistake")
    messages: list[Message] = template.render(
        instruction=instruction, kind=kind, kind_rule=KIND_RULES[kind]
    )
    config = GenerationConfig(temperature=temperature, max_tokens=1024)
    attempts: list[dict[str, Any]] = []
    usage = NO_USAGE
    for _ in range(1 + max(0, retries)):
        reply = await ask(model, messages, config)
        usage = usage + reply.usage
        text = read_mistaken(reply.text)
        problem = (
            "no <mistaken_instruction> could be read"
            if text is None
            else check_mistake(instruction, text)
        )
        attempts.append({"raw_reply": reply.text, "problem": problem})
        if problem is None and text is not None:
            place = word_places(instruction, text)[0]
            mistake = InsertedMistake(
                kind,
                instruction,
                text,
                " ".join(place.before),
                " ".join(place.after),
                place.index,
                "llm",
                model.name,
            )
            return mistake, attempts, usage
        retry = prompts.get("insert_mistake_retry").render(problem=str(problem))
        messages = [*messages, Message("assistant", reply.text[:20_000]), *retry]
    return None, attempts, usage


async def plan_mistakes(
    episodes: Iterable[tuple[str, str]],
    kinds: Sequence[str],
    *,
    seed: int = 0,
    model: ChatModel | None = None,
    prompts: PromptSet = SHIPPED_PROMPTS,
    concurrency: int = 4,
    words: Mapping[str, Sequence[InstructionWord] | str] | None = None,
) -> MistakePlan:
    """The mistaken instructions of ``(episode id, instruction)`` pairs, of every kind.

    An episode in ``words`` (the world's recorded words) gets each variant from them. Others,
    and a kind its words hold none of, come from the rules without ``model``; with it, the
    model is asked first and the rules make a variant only when both of its replies fail the
    one-place check (the variant's ``source`` then says ``rules``, and the attempts keep the
    replies). A ``words`` entry that is a string is why the episode's recorded words could not
    be used; its variants come from the model or the rules, and their ``source`` says why.
    """
    plan = MistakePlan()
    gate = asyncio.Semaphore(max(1, concurrency))
    recorded = words or {}

    async def one(episode_id: str, instruction: str, kind: str) -> None:
        mistake: InsertedMistake | None = None
        known = recorded.get(episode_id)
        why_not_words: str | None = None
        if isinstance(known, str):
            why_not_words = f"the world's words could not be used: {known}"
        elif known is not None:
            mistake = world_mistake(instruction, known, kind, seed=seed, episode_id=episode_id)
            if mistake is not None:
                plan.mistakes.setdefault(episode_id, {})[kind] = mistake
                return
            why_not_words = f"the world recorded no {kind} word in this instruction"
        if model is not None:
            async with gate:
                mistake, attempts, usage = await llm_mistake(
                    model, instruction, kind, prompts=prompts
                )
            plan.usage = plan.usage + usage
            plan.attempts.setdefault(episode_id, {})[kind] = attempts
        if mistake is None:
            mistake = rule_mistake(instruction, kind, seed=seed, episode_id=episode_id)
            if mistake is not None and model is not None:
                mistake = replace(mistake, source="rules (the model's replies failed the check)")
        if mistake is not None and why_not_words is not None:
            mistake = replace(mistake, source=f"{mistake.source} ({why_not_words})")
        plan.mistakes.setdefault(episode_id, {})[kind] = (
            mistake if mistake is not None else f"no {kind} rule applies to this instruction"
        )

    pairs = list(episodes)
    for episode_id, _ in pairs:
        plan.mistakes[episode_id] = {}
    await asyncio.gather(*(one(e, text, kind) for e, text in pairs for kind in kinds))
    # The same order of kinds in every episode, whatever order the calls finished in.
    for episode_id, by_kind in plan.mistakes.items():
        plan.mistakes[episode_id] = {k: by_kind[k] for k in kinds if k in by_kind}
    return plan


def make_mistake_dataset(
    source: str | Path,
    out: str | Path,
    *,
    kinds: Sequence[str] = MISTAKE_KINDS,
    seed: int = 0,
    model: ChatModel | None = None,
    prompts: PromptSet = SHIPPED_PROMPTS,
    concurrency: int = 4,
) -> tuple[MistakeDatasetReport, MistakePlan]:
    """``agrivln data mistakes``: A2A-MI from the dataset ``source``, written into ``out``.

    Every episode that loads (its info.json and label.json readable; frames are not needed)
    gets one variant of each kind: from the world's recorded words for a world episode, else
    by ``model`` when given, else by the rules; the copy links every frame and video
    ([`agrivln.data.write_mistake_dataset`][]).

    Raises:
        ValueError: an unknown kind.
        agrivln.data.DatasetError: ``source`` is not a dataset folder.
        FileExistsError: ``out`` exists and is not empty.
    """
    unknown = [k for k in kinds if k not in MISTAKE_KINDS]
    if unknown or not kinds:
        raise ValueError(
            f"--kinds {','.join(kinds)}: use one or more of {', '.join(MISTAKE_KINDS)}"
        )
    out_path = Path(out)
    if out_path.exists() and (not out_path.is_dir() or any(out_path.iterdir())):
        raise FileExistsError(f"{out_path} exists and is not empty; choose a new folder for --out")
    dataset = load_dataset(source, require_frames=False)
    pairs = [(e.id, e.instruction) for e in dataset.episodes]
    words: dict[str, Sequence[InstructionWord] | str] = {}
    for episode in dataset.episodes:
        try:
            found = recorded_words(episode.extra, episode.instruction)
        except ValueError as exc:
            words[episode.id] = str(exc)
            continue
        if found is not None:
            words[episode.id] = found

    async def go() -> MistakePlan:
        try:
            return await plan_mistakes(
                pairs,
                kinds,
                seed=seed,
                model=model,
                prompts=prompts,
                concurrency=concurrency,
                words=words,
            )
        finally:
            if model is not None:
                await _close(model)

    plan = asyncio.run(go())
    report = write_mistake_dataset(source, out, plan.mistakes, plan.attempts)
    return report, plan


@runtime_checkable
class _Closeable(Protocol):
    """A model that holds a connection to close (the OpenAI-compatible backends)."""

    async def aclose(self) -> None:
        """Close the model's connections."""
        ...


async def _close(model: ChatModel) -> None:
    """Close ``model`` inside the loop that used it, when it holds connections."""
    if isinstance(model, _Closeable):
        await model.aclose()

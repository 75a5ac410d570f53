"""A2A-MI: instructions with one inserted mistake, and the dataset copy that carries them.

IMAC-AgriVLN's benchmark adds three keys to each episode's ``info.json``: ``MIa``, ``MIn`` and
``MIv``, the instruction with one **adjective**, **noun** or **verb** mistake inserted. Here
they are made by rules over the instruction, with no model ([`rule_mistake`][]), or by a
model (see ``agrivln.agents``); either way each is checked by [`check_mistake`][] to differ
from the original in exactly one place, and [`write_mistake_dataset`][] writes a copy of
the dataset (frames and videos linked, never copied) whose ``info.json`` files gain the keys.

The rules, per kind (the occurrence and the new word are drawn with the seed):

- **adjective**: a colour word (``red``, ``blue`` ...) becomes a colour the instruction does
  not use; without a colour, a size word becomes its opposite (``big`` -> ``small``, ``tall``
  -> ``short`` ...); with neither, a colour is inserted before a landmark noun (``the shed``
  -> ``the blue shed``).
- **noun**: a landmark noun (``shed``, ``tractor``, ``barrel`` ... see [`LANDMARK_NOUNS`][])
  becomes another landmark the instruction does not mention.
- **verb**: a turn direction is reversed (``turn left`` -> ``turn right``, ``to your right``
  -> ``to your left``); without a turn, ``forward`` becomes ``backward``; without either,
  walking ``towards`` a landmark becomes walking ``away from`` it. ``right`` as in
  "right there" is never touched: only directions after a turning or moving verb, after
  ``to/on the/your``, or before ``turn``/``side``/``hand`` count.

An instruction where no rule applies gets no key of that kind (the writer reports it).
"""

from __future__ import annotations

import difflib
import json
import os
import random
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from agrivln._atomic import write_atomic
from agrivln.data._world_words import InstructionWord, word_choice

__all__ = [
    "INSTRUCTION_KEYS",
    "MISTAKE_KEYS",
    "MISTAKE_KINDS",
    "WORLD_SOURCE",
    "InsertedMistake",
    "MistakeDatasetReport",
    "check_mistake",
    "rule_mistake",
    "word_places",
    "world_mistake",
    "write_mistake_dataset",
]

MistakeKind = Literal["adjective", "noun", "verb"]

MISTAKE_KEYS: dict[str, str] = {"adjective": "MIa", "noun": "MIn", "verb": "MIv"}
"""The ``info.json`` key of each kind of mistake (A2A-MI's names)."""
MISTAKE_KINDS: tuple[str, ...] = tuple(MISTAKE_KEYS)
"""The kinds of mistake, in A2A-MI's order."""
INSTRUCTION_KEYS: tuple[str, ...] = ("instruction", *MISTAKE_KEYS.values())
"""The info.json keys an agent's instruction may come from (``eval --instruction``): the
original first, then the A2A-MI variants."""
MAX_PLACE_WORDS = 4
"""A mistake changes at most this many words on either side of its one place."""

COLOURS: tuple[str, ...] = (
    "red",
    "blue",
    "green",
    "yellow",
    "orange",
    "white",
    "black",
    "brown",
    "grey",
    "purple",
    "pink",
)
"""Colour words the adjective rule swaps."""
SIZE_OPPOSITES: dict[str, str] = {
    "big": "small",
    "small": "big",
    "large": "small",
    "little": "big",
    "tall": "short",
    "short": "tall",
    "high": "low",
    "low": "high",
    "wide": "narrow",
    "narrow": "wide",
    "long": "short",
}
"""Size words and the opposite the adjective rule puts in their place."""
LANDMARK_NOUNS: tuple[str, ...] = (
    "shed",
    "barn",
    "tractor",
    "tank",
    "barrel",
    "bucket",
    "crate",
    "cart",
    "wheelbarrow",
    "bench",
    "sign",
    "flag",
    "tent",
    "parasol",
    "umbrella",
    "cabinet",
    "well",
    "gate",
    "door",
    "fence",
    "hut",
    "house",
    "truck",
    "car",
    "ladder",
    "pole",
    "post",
    "rock",
    "stone",
    "tree",
    "bush",
    "pot",
    "box",
    "basket",
    "hose",
    "pipe",
    "table",
    "chair",
    "wall",
    "bridge",
    "pond",
)
"""Landmark nouns the noun rule swaps (and before which the adjective rule inserts a colour)."""

_TOKEN = re.compile(r"\w+(?:['\u2019-]\w+)*|[^\w\s]")
_WORD = re.compile(r"[A-Za-z]+")
_MOVE_VERBS = (
    r"turn(?:s|ing|ed)?|rotat\w*|go(?:es|ing)?|head(?:s|ing)?|veer\w*|bear\w*|swing\w*|hang"
    r"|keep(?:s|ing)?|walk(?:s|ing)?|move(?:s|ing)?|spin\w*|pivot\w*|steer\w*|face|facing|look"
)
_DIRECTION = re.compile(
    rf"\b(?:(?:{_MOVE_VERBS})\s+(?:(?:over|round|around|back)\s+)?(?:(?:to|towards)\s+(?:the|your)\s+|a\s+|the\s+)?"
    r"|(?:to|on|at|towards)\s+(?:the|your)\s+)(left|right)\b"
    r"|\b(left|right)(?=[\s\-]+(?:turn|side|hand)\b)",
    re.I,
)
_DETERMINER = r"\b(?:the|a|an|that|this|these|those|your)\s+"
_DETERMINER_BEFORE = re.compile(_DETERMINER + r"(?:[A-Za-z'-]+\s+){0,2}$", re.I)
_DETERMINER_BEFORE_1 = re.compile(_DETERMINER + r"$", re.I)
_FORWARD = re.compile(r"\b(forwards?|backwards?)\b", re.I)
_TOWARDS = re.compile(r"\btowards?\b", re.I)


@dataclass(frozen=True)
class InsertedMistake:
    """One mistaken instruction.

    Attributes:
        kind: ``adjective``, ``noun`` or ``verb``.
        original: the instruction.
        text: the instruction with the mistake.
        before: the words of the one place in the original (empty for an insertion).
        after: the words there in the mistaken text.
        word_index: where the place starts, in words of the original (punctuation counts).
        rule: which rule made it (``colour``, ``size``, ``colour inserted``, ``landmark``,
            ``turn``, ``forward``, ``towards``; from the world's words ``world goal colour``,
            ``world turn`` ...), or ``llm``.
        source: ``rules``, ``world words`` or the model's spec.
    """

    kind: str
    original: str
    text: str
    before: str
    after: str
    word_index: int
    rule: str
    source: str = "rules"

    @property
    def key(self) -> str:
        """The ``info.json`` key (``MIa``, ``MIn``, ``MIv``)."""
        return MISTAKE_KEYS[self.kind]

    def to_record(self) -> dict[str, Any]:
        """JSON-ready, without the two texts (they are in ``info.json``)."""
        return {
            "kind": self.kind,
            "key": self.key,
            "before": self.before,
            "after": self.after,
            "word_index": self.word_index,
            "rule": self.rule,
            "source": self.source,
        }


@dataclass(frozen=True)
class WordPlace:
    """One place where two texts differ, in tokens (words and punctuation marks)."""

    index: int
    """Where the place starts in the first text's tokens."""
    before: tuple[str, ...]
    """The first text's tokens there (empty for an insertion)."""
    after: tuple[str, ...]
    """The second text's tokens there (empty for a deletion)."""


def _tokens(text: str) -> list[str]:
    return _TOKEN.findall(text)


def word_places(original: str, changed: str) -> list[WordPlace]:
    """Every place where ``changed`` differs from ``original``, word by word.

    Texts are split into words and punctuation marks (whitespace does not count; case does);
    places are the non-equal blocks of `difflib.SequenceMatcher` over the two token
    lists, so ``"turn left at the shed"`` against ``"turn right at the shed"`` is one place.
    """
    a, b = _tokens(original), _tokens(changed)
    matcher = difflib.SequenceMatcher(a=a, b=b, autojunk=False)
    return [
        WordPlace(i1, tuple(a[i1:i2]), tuple(b[j1:j2]))
        for tag, i1, i2, j1, j2 in matcher.get_opcodes()
        if tag != "equal"
    ]


def check_mistake(original: str, changed: str) -> str | None:
    """Why ``changed`` is not a one-place mistake of ``original``, or ``None`` when it is.

    A mistake changes exactly one place ([`word_places`][]), touching at most
    `MAX_PLACE_WORDS` words on either side, and changes more than letter case.
    """
    if not changed.strip():
        return "the mistaken instruction is empty"
    places = word_places(original, changed)
    if not places:
        return "the mistaken instruction is the same as the original"
    if len(places) > 1:
        shown = "; ".join(
            f"{' '.join(p.before) or '(nothing)'} -> {' '.join(p.after) or '(nothing)'}"
            for p in places[:4]
        )
        return f"it differs from the original in {len(places)} places, not one ({shown})"
    place = places[0]
    if max(len(place.before), len(place.after)) > MAX_PLACE_WORDS:
        return (
            f"its one change spans {max(len(place.before), len(place.after))} words "
            f"(at most {MAX_PLACE_WORDS}): {' '.join(place.before)!r} -> {' '.join(place.after)!r}"
        )
    if [t.lower() for t in place.before] == [t.lower() for t in place.after]:
        return "it changes only letter case"
    return None


def _match_case(word: str, like: str) -> str:
    if like.isupper() and len(like) > 1:
        return word.upper()
    if like[:1].isupper():
        return word[:1].upper() + word[1:]
    return word


def _word_spans(text: str, words: Iterable[str]) -> list[tuple[int, int, str]]:
    """(start, end, lower-case word) of every whole-word occurrence of ``words``, plurals too."""
    wanted = set(words)
    out = []
    for m in _WORD.finditer(text):
        low = m.group(0).lower()
        if low in wanted:
            out.append((m.start(), m.end(), low))
        elif low.endswith("s") and low[:-1] in wanted:
            out.append((m.start(), m.end() - 1, low[:-1]))
    return out


def _replace(
    instruction: str, kind: str, start: int, end: int, new: str, rule: str
) -> InsertedMistake:
    old = instruction[start:end]
    text = instruction[:start] + _match_case(new, old) if old else instruction[:start] + new
    text += instruction[end:]
    place = word_places(instruction, text)[0]
    return InsertedMistake(
        kind, instruction, text, " ".join(place.before), " ".join(place.after), place.index, rule
    )


def _adjective(instruction: str, rng: random.Random) -> InsertedMistake | None:
    colours = [s for s in _word_spans(instruction, COLOURS) if s[1] - s[0] == len(s[2])]
    if colours:
        start, end, word = rng.choice(colours)
        present = {w for _, _, w in colours}
        others = [c for c in COLOURS if c not in present] or [c for c in COLOURS if c != word]
        return _replace(instruction, "adjective", start, end, rng.choice(others), "colour")
    sizes = [s for s in _word_spans(instruction, SIZE_OPPOSITES) if s[1] - s[0] == len(s[2])]
    if sizes:
        start, end, word = rng.choice(sizes)
        return _replace(instruction, "adjective", start, end, SIZE_OPPOSITES[word], "size")
    nouns = [s for s in _landmarks(instruction) if _DETERMINER_BEFORE_1.search(instruction[: s[0]])]
    if not nouns:
        return None
    start, _end, _word = rng.choice(nouns)
    colour = rng.choice(COLOURS)
    return _replace(instruction, "adjective", start, start, colour + " ", "colour inserted")


def _landmarks(instruction: str) -> list[tuple[int, int, str]]:
    """Landmark nouns used as nouns: after a determiner, with at most two words between
    (``the shed``, ``a red door``, ``the big old tree``; not "well, okay")."""
    return [
        s
        for s in _word_spans(instruction, LANDMARK_NOUNS)
        if _DETERMINER_BEFORE.search(instruction[: s[0]])
    ]


def _noun(instruction: str, rng: random.Random) -> InsertedMistake | None:
    nouns = _landmarks(instruction)
    if not nouns:
        return None
    start, end, _word = rng.choice(nouns)
    present = {w for _, _, w in nouns}
    others = [n for n in LANDMARK_NOUNS if n not in present]
    return _replace(instruction, "noun", start, end, rng.choice(others), "landmark")


def _verb(instruction: str, rng: random.Random) -> InsertedMistake | None:
    turns = []
    for m in _DIRECTION.finditer(instruction):
        group = 1 if m.group(1) else 2
        turns.append((m.start(group), m.end(group), m.group(group).lower()))
    if turns:
        start, end, word = rng.choice(turns)
        new = "right" if word == "left" else "left"
        return _replace(instruction, "verb", start, end, new, "turn")
    moves = [(m.start(), m.end(), m.group(1).lower()) for m in _FORWARD.finditer(instruction)]
    if moves:
        start, end, word = rng.choice(moves)
        new = word.replace("for", "back") if word.startswith("for") else word.replace("back", "for")
        return _replace(instruction, "verb", start, end, new, "forward")
    towards = [(m.start(), m.end()) for m in _TOWARDS.finditer(instruction)]
    if not towards:
        return None
    start, end = rng.choice(towards)
    return _replace(instruction, "verb", start, end, "away from", "towards")


_RULES = {"adjective": _adjective, "noun": _noun, "verb": _verb}


def rule_mistake(
    instruction: str, kind: str, *, seed: int = 0, episode_id: str = ""
) -> InsertedMistake | None:
    """The instruction with one mistake of ``kind`` inserted by the rules (module docstring).

    The choice depends only on ``seed``, ``episode_id``, ``kind`` and the instruction, so a
    dataset gets the same mistakes whatever the order of its episodes. ``None`` when no rule
    of that kind applies.

    Raises:
        ValueError: for an unknown kind.
    """
    if kind not in _RULES:
        raise ValueError(f"unknown mistake kind {kind!r}; use {', '.join(MISTAKE_KINDS)}")
    rng = random.Random(f"{seed}\x00{episode_id}\x00{kind}")
    mistake = _RULES[kind](instruction, rng)
    if mistake is None or check_mistake(instruction, mistake.text) is not None:
        return None
    return mistake


WORLD_SOURCE = "world words"
"""The ``source`` of a mistake made from the words the world recorded."""


def world_mistake(
    instruction: str,
    words: Sequence[InstructionWord],
    kind: str,
    *,
    seed: int = 0,
    episode_id: str = "",
) -> InsertedMistake | None:
    """The instruction with one ``kind`` mistake put in by replacing one word the world
    recorded (``agrivln.data.word_choice``: the goal's colour or noun, a turn's side ...);
    ``None`` when it recorded no word of that kind. ``source`` is [`WORLD_SOURCE`][].

    Raises:
        ValueError: an unknown kind.
    """
    choice = word_choice(words, kind, seed=seed, episode_id=episode_id)
    if choice is None:
        return None
    mistake = _replace(instruction, kind, choice.start, choice.end, choice.new, choice.rule)
    if check_mistake(instruction, mistake.text) is not None:
        return None
    return replace(mistake, source=WORLD_SOURCE)


@dataclass
class MistakeDatasetReport:
    """What [`write_mistake_dataset`][] wrote.

    Attributes:
        out: the new dataset folder.
        episodes: episode folders written.
        variants: mistaken instructions written, by kind.
        missing: per kind, the episodes that got no variant, with why.
        linked: files linked (hard links, or symbolic ones across file systems).
        symlinked: of those, how many are symbolic links.
    """

    out: Path
    episodes: int = 0
    variants: dict[str, int] = field(default_factory=dict)
    missing: dict[str, list[str]] = field(default_factory=dict)
    linked: int = 0
    symlinked: int = 0


MISTAKES_FILE = "mistakes.jsonl"
"""The file at the new dataset's root that says, per episode and kind, what was changed."""


def _link_entry(src: Path, dst: Path, report: MistakeDatasetReport) -> None:
    """A hard link to a file; a symbolic link to the original for a linked folder, or across
    file systems (where hard links cannot be made)."""
    if src.is_file() and not src.is_symlink():
        try:
            os.link(src, dst)
            report.linked += 1
            return
        except OSError:
            pass
    os.symlink(src.resolve(), dst, target_is_directory=src.is_dir())
    report.linked += 1
    report.symlinked += 1


def _mirror(
    folder: Path,
    target: Path,
    mistakes: Mapping[str, InsertedMistake | str] | None,
    report: MistakeDatasetReport,
) -> None:
    """Recreate one episode folder: folders made, files linked, ``info.json`` rewritten."""
    for here, dirs, files in os.walk(folder, followlinks=False):
        base = Path(here)
        out = target / base.relative_to(folder)
        out.mkdir(parents=True, exist_ok=True)
        for name in sorted(dirs):
            if (base / name).is_symlink():
                _link_entry(base / name, out / name, report)
        dirs[:] = sorted(d for d in dirs if not (base / d).is_symlink())
        for name in sorted(files):
            if base == folder and name == "info.json" and mistakes is not None:
                _write_info(base / name, out / name, mistakes)
            else:
                _link_entry(base / name, out / name, report)


def write_mistake_dataset(
    source: str | Path,
    out: str | Path,
    mistakes: Mapping[str, Mapping[str, InsertedMistake | str]],
    attempts: Mapping[str, Mapping[str, Sequence[Mapping[str, Any]]]] | None = None,
) -> MistakeDatasetReport:
    """Write a copy of the dataset ``source`` into ``out`` with the mistaken instructions.

    Every file is linked (frames, videos, ``label.json``), except each episode's ``info.json``,
    which is rewritten with its keys in order and ``MIa`` / ``MIn`` / ``MIv`` added (an old
    value of those keys is replaced). ``out/mistakes.jsonl`` holds one line per episode and
    kind: the change made ([`InsertedMistake.to_record`][]) or the ``problem`` that left
    the episode without that variant.

    Args:
        source: the dataset folder (episode folders directly inside).
        out: a folder that does not exist yet, or is empty.
        mistakes: per episode id, per kind, the mistake or why there is none.
        attempts: per episode id, per kind, a model's replies (``{"raw_reply", "problem"}``),
            written into the same line as ``attempts``.

    Raises:
        FileExistsError: ``out`` exists and is not empty.
        FileNotFoundError: ``source`` is not a folder.
    """
    src, dst = Path(source), Path(out)
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: no such dataset folder")
    if dst.exists() and (not dst.is_dir() or any(dst.iterdir())):
        raise FileExistsError(f"{dst} exists and is not empty; choose a new folder for --out")
    if dst.resolve() == src.resolve() or src.resolve() in dst.resolve().parents:
        raise FileExistsError(f"{dst} is inside the dataset {src}; choose a folder outside it")
    dst.mkdir(parents=True, exist_ok=True)
    report = MistakeDatasetReport(dst)
    lines: list[dict[str, Any]] = []
    for entry in sorted(src.iterdir()):
        if entry.name.startswith(".") or entry.name == MISTAKES_FILE:
            continue
        if not entry.is_dir() or entry.is_symlink():
            _link_entry(entry, dst / entry.name, report)
            continue
        episode_mistakes = mistakes.get(entry.name)
        _mirror(entry, dst / entry.name, episode_mistakes, report)
        if episode_mistakes is None:
            continue
        report.episodes += 1
        tried = (attempts or {}).get(entry.name) or {}
        for kind, value in episode_mistakes.items():
            line: dict[str, Any]
            if isinstance(value, InsertedMistake):
                report.variants[kind] = report.variants.get(kind, 0) + 1
                line = {"episode": entry.name, **value.to_record()}
            else:
                report.missing.setdefault(kind, []).append(f"{entry.name}: {value}")
                line = {"episode": entry.name, "kind": kind, "key": MISTAKE_KEYS[kind]}
                line["problem"] = value
            if kind in tried:
                line["attempts"] = [dict(a) for a in tried[kind]]
            lines.append(line)
    text = "".join(json.dumps(line, ensure_ascii=False) + "\n" for line in lines)
    write_atomic(dst / MISTAKES_FILE, text)
    return report


def _write_info(path: Path, target: Path, mistakes: Mapping[str, InsertedMistake | str]) -> None:
    from agrivln.data._write import EpisodeWriter  # the one writer of an episode's files

    info = json.loads(path.read_text(encoding="utf-8"))
    for kind, value in mistakes.items():
        key = MISTAKE_KEYS[kind]
        if isinstance(value, InsertedMistake):
            info[key] = value.text
        else:
            info.pop(key, None)
    EpisodeWriter(target.parent).write_info(info)

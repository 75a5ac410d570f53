"""The actions of the A2A benchmark, and reading them from model text.

Agents answer one of four actions every 0.2 s; the expert's labels also use ``[WAIT]``,
which is never an agent action (``specs/a2a-protocol.md`` section 1).
"""

from __future__ import annotations

import re
from enum import Enum

__all__ = ["AGENT_ACTIONS", "Action", "parse_action"]


class Action(str, Enum):  # noqa: UP042 (str mixin kept: json.dumps writes the value)
    """One action, spelled as the benchmark spells it."""

    FORWARD = "[FORWARD]"
    LEFT_ROTATE = "[LEFT ROTATE]"
    RIGHT_ROTATE = "[RIGHT ROTATE]"
    STOP = "[STOP]"
    WAIT = "[WAIT]"

    def __str__(self) -> str:
        return self.value

    @classmethod
    def from_label(cls, text: str) -> Action:
        """The action spelled exactly as in ``label.json`` or ``predict.json``.

        Raises:
            ValueError: when ``text`` is not one of the five spellings.
        """
        try:
            return cls(text)
        except ValueError:
            known = ", ".join(a.value for a in cls)
            raise ValueError(f"unknown action {text!r} (expected one of {known})") from None


AGENT_ACTIONS: tuple[Action, ...] = (
    Action.FORWARD,
    Action.LEFT_ROTATE,
    Action.RIGHT_ROTATE,
    Action.STOP,
)
"""The four actions an agent may answer, in the paper's order."""

# Phrases that name an action, longest first so that "turn left" wins over "left".
# Only agent actions: a model that says "wait" has given no usable action.
_SYNONYMS: tuple[tuple[str, Action], ...] = (
    ("left rotate", Action.LEFT_ROTATE),
    ("rotate left", Action.LEFT_ROTATE),
    ("turn left", Action.LEFT_ROTATE),
    ("left turn", Action.LEFT_ROTATE),
    ("rotate to the left", Action.LEFT_ROTATE),
    ("turn to the left", Action.LEFT_ROTATE),
    ("right rotate", Action.RIGHT_ROTATE),
    ("rotate right", Action.RIGHT_ROTATE),
    ("turn right", Action.RIGHT_ROTATE),
    ("right turn", Action.RIGHT_ROTATE),
    ("rotate to the right", Action.RIGHT_ROTATE),
    ("turn to the right", Action.RIGHT_ROTATE),
    ("move forward", Action.FORWARD),
    ("go forward", Action.FORWARD),
    ("walk forward", Action.FORWARD),
    ("go straight", Action.FORWARD),
    ("move ahead", Action.FORWARD),
    ("forward", Action.FORWARD),
    ("forwards", Action.FORWARD),
    ("ahead", Action.FORWARD),
    ("straight", Action.FORWARD),
    ("stop", Action.STOP),
    ("halt", Action.STOP),
    ("stay", Action.STOP),
    ("stopping", Action.STOP),
    ("turning left", Action.LEFT_ROTATE),
    ("rotating left", Action.LEFT_ROTATE),
    ("counterclockwise", Action.LEFT_ROTATE),
    ("anticlockwise", Action.LEFT_ROTATE),
    ("turning right", Action.RIGHT_ROTATE),
    ("rotating right", Action.RIGHT_ROTATE),
    ("clockwise", Action.RIGHT_ROTATE),
    ("moving forward", Action.FORWARD),
    ("keep going", Action.FORWARD),
    ("go ahead", Action.FORWARD),
    ("left", Action.LEFT_ROTATE),
    ("right", Action.RIGHT_ROTATE),
)
_SYNONYM_OF = dict(_SYNONYMS)
_SPACES = re.compile(r"[\s_\-]+")
_PUNCT = re.compile(r"[^a-z ]+")


_INVISIBLE = re.compile("[\u200b-\u200d\u2060\ufeff\x00-\x08\x0b-\x1f\x7f]")


# A negation right before an action phrase ("do not stop", "don't move forward", "never
# turn left"): the text names an action it refuses, so no action is read from it.
_NEGATED = re.compile(
    r"\b(?:not|never|no|dont|don t|cannot|can t|avoid|without)(?: (?:yet|ever|just))? $"
)


def _normalise(text: str) -> str:
    text = _INVISIBLE.sub("", text)
    return _SPACES.sub(" ", _PUNCT.sub(" ", _SPACES.sub(" ", text.lower()))).strip()


def parse_action(text: str | None) -> Action | None:
    """Read one agent action from a short piece of model text.

    The text is the content of an ``<action>`` tag, or a whole short reply. Case, spacing,
    underscores, missing or doubled brackets and common synonyms are tolerated:
    ``[FORWARD]``, ``forward``, ``Left Rotate``, ``[turn_right]``, ``halt``. A text that names
    two different actions, or none, or negates the action it names (``do not stop``,
    ``don't move forward``), gives ``None`` (the step is then judged wrong). ``[WAIT]``
    is not an agent action and also gives ``None``.

    Args:
        text: the text to read; ``None`` gives ``None``.

    Returns:
        The action, or ``None`` when no single agent action can be read.
    """
    if not text:
        return None
    norm = _normalise(text)
    if not norm:
        return None
    exact = _SYNONYM_OF.get(norm)
    if exact is not None:
        return exact
    found: set[Action] = set()
    rest = f" {norm} "
    for phrase, action in _SYNONYMS:
        needle = f" {phrase} "
        if needle in rest:
            if any(
                # Only the few words right before the phrase matter (and keep this linear).
                _NEGATED.search(rest[max(0, m.start() - 24) : m.start() + 1])
                for m in re.finditer(re.escape(needle), rest)
            ):
                return None  # "do not stop", "don't move forward": no action can be read
            found.add(action)
            rest = rest.replace(needle, "  ")
    return found.pop() if len(found) == 1 else None

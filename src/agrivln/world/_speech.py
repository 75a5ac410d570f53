"""Instructions in the voice of the A2A speakers: spoken, casual, a bit long-winded.

Built from the route (every turn and its side are true) and the landmarks (the goal is always
named); filler and vague remarks come from seeded choices among phrases written for agrivln.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrivln.world._config import DEFAULT_CONSTANTS, WorldConstants
from agrivln.world._layout import Landmark, SceneLayout
from agrivln.world._route import Route

_NUMBERS = [
    "zero",
    "one",
    "two",
    "three",
    "four",
    "five",
    "six",
    "seven",
    "eight",
    "nine",
    "ten",
    "eleven",
    "twelve",
    "thirteen",
    "fourteen",
    "fifteen",
    "sixteen",
    "seventeen",
    "eighteen",
    "nineteen",
    "twenty",
]

_OPENERS = (
    "Okay so,",
    "Alright,",
    "Um, okay,",
    "So,",
    "Right, so",
    "Hey, okay,",
    "Okay, listen,",
    "Uh, so basically,",
    "Alright alright,",
    "Okay, here's the thing,",
    "",
    "",
    "",
)
_FIRST_WALK = (
    "go straight ahead {dist}",
    "just walk forward {dist}",
    "head straight on {dist}",
    "keep going forward {dist}",
    "walk ahead {dist}, nice and easy",
    "go forward along here {dist}",
)
_NEXT_WALK = (
    "then {turn} and go on {dist}",
    "after that {turn}, and walk {dist}",
    "and then you {turn} and keep going {dist}",
    "then {turn}, go forward {dist}",
)
_TURN_FIRST = (
    "first {turn}",
    "first of all {turn}",
    "you wanna {turn} first",
    "start by turning, {turn}",
)
_LAST_WALK = (
    "{turn_then}walk over towards {goal}",
    "{turn_then}walk {dist} towards {goal}",
    "{turn_then}go forward {dist}, you'll get to {goal}",
    "{turn_then}head for {goal}, it's right there in front",
    "{turn_then}go up to {goal}",
    "{turn_then}keep walking until you reach {goal}",
    "{turn_then}make your way to {goal}",
)
_STOP = (
    "and stop right in front of it.",
    "and stop when you're close to it.",
    "and just stop there.",
    "and stop next to it, that's it.",
    "then stop, don't bump into it.",
    "and stop there, okay?",
    "and stop once you're right up by it.",
)
_FILLER = (
    "Don't worry about {other}, that's not the one.",
    "You might see {other} on the way, just ignore it.",
    "It's not far, honestly.",
    "I think it's pretty easy from here.",
    "Take it slow, the ground is a bit uneven.",
    "It's kinda hard to miss, I guess.",
    "No rush.",
    "Watch out for the stuff lying around.",
    "If you get confused just look for {goal}.",
    "I was there this morning, it's all clear.",
    "Honestly you can't really miss it.",
    "The {area} is a bit of a mess today, sorry.",
    "Or maybe it's a bit further, I don't remember exactly.",
    "Some people go the long way round, but this is quicker.",
    "It might look a bit different from what you expect, but that's the one.",
    "Don't go too fast, okay?",
    "I'm pretty sure it's {goal}, yeah.",
)
_SCENE_LINES: dict[str, tuple[str, ...]] = {
    "farm": (
        "The soil is soft after the rain, so go easy.",
        "Try not to run over the crops.",
        "The rows all look the same, so keep your eyes open.",
    ),
    "greenhouse": (
        "It's really warm in here today.",
        "The aisles are kind of narrow, be careful with the plants.",
        "Don't knock anything off the benches.",
    ),
    "forest": (
        "It's a bit dark under the trees.",
        "There are branches everywhere, so mind your step.",
        "All these trees look alike, I know.",
    ),
    "mountain": (
        "It's a bit steep around here.",
        "The terraces make it bumpy, just keep going.",
        "Watch the rocks, some of them are loose.",
    ),
    "garden": (
        "Mind the flower beds.",
        "The grass was just cut, so it's a bit slippery.",
        "Stay off the flowers please.",
    ),
    "village": (
        "The street is pretty quiet right now.",
        "Don't worry about the houses, nobody's home.",
        "There might be a cart or two around, just go past them.",
    ),
}
_CLOSERS = ("That's it.", "Thanks!", "Okay, that's all.", "Cool, thanks.", "Done.", "", "", "")


@dataclass(frozen=True)
class Instruction:
    """The instruction text and its subtasks (one line each, for the record)."""

    text: str
    subtasks: tuple[str, ...]

    @property
    def words(self) -> int:
        """Number of words."""
        return len(self.text.split())


def _count_words(n: int) -> str:
    return _NUMBERS[n] if n < len(_NUMBERS) else str(n)


def _distance(rng: np.random.Generator, metres: float) -> str:
    """A vague, sometimes rounded-off spoken distance (the speaker guesses)."""
    guess = max(1, round(metres * float(rng.uniform(0.75, 1.3))))
    steps = max(2, round(metres / 0.7 * float(rng.uniform(0.8, 1.2))))
    options: tuple[str, ...]
    if metres < 2.0:
        options = ("just a little bit", "a couple of steps", "only a few steps")
    else:
        options = (
            f"about {_count_words(guess)} metres",
            f"maybe {_count_words(guess)} metres or so",
            f"like {_count_words(min(steps, 20))} steps",
            "for a bit",
            f"roughly {_count_words(guess)} metres, I think",
        )
    return options[int(rng.integers(len(options)))]


def _turn(rng: np.random.Generator, steps: int, constants: WorldConstants) -> str:
    """How a speaker says a turn of ``steps`` (positive: left)."""
    side = "left" if steps > 0 else "right"
    deg = abs(steps) * constants.turn_rate_deg_s * constants.step_s
    options: tuple[str, ...]
    if deg < 35:
        options = (f"turn a little to the {side}", f"bear {side} a bit", f"turn slightly {side}")
    elif deg < 70:
        options = (f"turn {side} a bit", f"turn half {side}", f"turn {side}, not all the way")
    elif deg < 115:
        options = (f"turn {side}", f"turn to your {side}", f"take a {side}", f"turn {side} there")
    else:
        options = (
            f"turn right around to your {side}",
            f"turn back round on your {side}",
            f"turn all the way {side}",
        )
    return options[int(rng.integers(len(options)))]


def _pick(rng: np.random.Generator, options: tuple[str, ...]) -> str:
    return options[int(rng.integers(len(options)))]


_CUES = ("when you get near {lm}, ", "right by {lm}, ", "once you're close to {lm}, ", "at {lm}, ")


def _turn_cues(route: Route, others: list[Landmark], rng: np.random.Generator) -> list[str]:
    """For each leg, a phrase naming a landmark near the corner where its turn happens (or "")."""
    cues = [""]
    index = 0
    for leg in route.legs[:-1]:
        index += leg.wait_steps + abs(leg.turn_steps) + leg.forward_steps
        x, y, _ = route.poses[index]
        near = [(math.hypot(lm.x - x, lm.y - y), lm.name) for lm in others]
        near = [item for item in near if item[0] < 4.0]
        if near and rng.random() < 0.7:
            cues.append(_pick(rng, _CUES).format(lm=min(near)[1]))
        else:
            cues.append("")
    return cues


def write_instruction(
    layout: SceneLayout,
    route: Route,
    rng: np.random.Generator,
    constants: WorldConstants = DEFAULT_CONSTANTS,
) -> Instruction:
    """Describe ``route`` the way a farm worker would say it (10 to 99 words)."""
    goal = layout.landmark(route.landmark_id)
    others = [lm for lm in layout.landmarks if lm.id != goal.id]
    fstep = constants.forward_step_m
    parts: list[str] = []
    subtasks: list[str] = []
    legs = route.legs
    first = legs[0]
    if first.turn_steps:
        parts.append(_pick(rng, _TURN_FIRST).format(turn=_turn(rng, first.turn_steps, constants)))
        subtasks.append(f"turn {'left' if first.turn_steps > 0 else 'right'} on the spot")
    cues = _turn_cues(route, others, rng)
    for i, leg in enumerate(legs[:-1]):
        dist = _distance(rng, leg.forward_steps * fstep)
        if i == 0:
            parts.append(_pick(rng, _FIRST_WALK).format(dist=dist))
        else:
            turn = cues[i] + _turn(rng, leg.turn_steps, constants)
            parts.append(_pick(rng, _NEXT_WALK).format(turn=turn, dist=dist))
        subtasks.append(f"walk forward about {leg.forward_steps * fstep:.0f} m")
    last = legs[-1]
    turn_then = ""
    if len(legs) > 1:
        turn_then = f"then {cues[len(legs) - 1]}{_turn(rng, last.turn_steps, constants)} and "
    elif first.turn_steps:
        turn_then = "then "
    last_dist = _distance(rng, last.forward_steps * fstep)
    parts.append(_pick(rng, _LAST_WALK).format(turn_then=turn_then, goal=goal.name, dist=last_dist))
    subtasks.append(f"walk to {goal.name}")
    stop = _pick(rng, _STOP)
    subtasks.append(f"stop at {goal.name}")
    body = ", ".join(p for p in parts if p) + " " + stop
    opener = _pick(rng, _OPENERS)
    sentences = [f"{opener} {body}".strip()]
    fillers = list(_FILLER)
    n_filler = int(rng.choice([0, 1, 2, 3, 4], p=[0.05, 0.25, 0.35, 0.25, 0.1]))
    scene_lines = _SCENE_LINES.get(layout.scene, ())
    if scene_lines and rng.random() < 0.6:
        sentences.append(_pick(rng, scene_lines))
    for _ in range(n_filler):
        line = fillers.pop(int(rng.integers(len(fillers))))
        if "{other}" in line and not others:
            continue
        other = others[int(rng.integers(len(others)))].name if others else ""
        filler = line.format(other=other, goal=goal.name, area=layout.area_word)
        if rng.random() < 0.5:
            sentences.insert(0, filler)
        else:
            sentences.append(filler)
    sentences.append(_pick(rng, _CLOSERS))
    text = _tidy(" ".join(s for s in sentences if s))
    while len(text.split()) > 99 and len(sentences) > 1:
        sentences = (
            [s for s in sentences if s != max(sentences[1:], key=len)]
            if len(sentences) > 2
            else sentences[:1]
        )
        text = _tidy(" ".join(s for s in sentences if s))
    if len(text.split()) < 10:
        text = _tidy(text + " Just take your time, okay?")
    return Instruction(text, tuple(subtasks))


def _tidy(text: str) -> str:
    """Capitalise sentence starts and collapse spaces."""
    text = " ".join(text.split())
    out, cap = [], True
    for ch in text:
        if cap and ch.isalpha():
            out.append(ch.upper())
            cap = False
        else:
            out.append(ch)
        if ch in ".!?":
            cap = True
    return "".join(out)

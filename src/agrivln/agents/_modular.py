"""The modular compact agent (``compact-v2``, ``compact-nolang``): a small network perceives
and grounds, a short controller acts on what it outputs.

**The network** (one ONNX graph, checkpoint version `MODULAR_VERSION`) maps a frame and the
instruction's word ids to, for each of ``columns`` vertical strips of the frame, the
probability that the strip shows the landmark the words name (``goal``) and how far that
landmark's base is (``distance_m``), and, for a few headings around the current one
(``sector_turns``, in turn steps, positive to the left), how many FORWARD steps are free
(``free_steps``); also what it read the words to name (``words_kind``, ``words_colour``) and
which way they say to turn first (``words_turn``: left, right, straight on). A language-free
checkpoint takes no words: its idea of the goal and of the first turn is a learnt constant.
[`read_perception`][] checks every output (shape, finite, range) before the controller sees
it; an output that fails is no answer.

**The controller** ([`Controller`][]) reads only those outputs and its own memory, never the
world. At every 0.2 s step, in this order:

1. **Stop**: the goal is in view (its best strip's probability at least
   ``ControllerSettings.see``), roughly ahead (within ``stop_align_deg``), and its base is
   within ``stop_m``, or within ``near_m`` with the way straight ahead blocked (the goal
   itself blocks it).
2. **Side-step**: a side-step already under way goes on (its FORWARD steps only while the way
   ahead is free).
3. **Turn to the goal**: in view but off by more than ``align_deg``: turn towards it.
4. **Walk**: in view and ahead, the way ahead free (at least ``clear_steps`` free steps):
   FORWARD. Blocked: side-step round the obstacle: turn to the freer side sector (the goal's
   side when as free), walk up to ``detour_steps``, then step 3 turns back.
5. **Search**: not in view. Lost for at most ``remember_steps`` steps: turn towards the side
   it was last seen on (straight ahead: walk on a few steps). Otherwise turn on the spot (the
   way the words say to turn first until the goal has been seen, then the side it was last
   seen on; words that say to go straight on first: ``straight_steps`` FORWARD first); after
   ``search_turns`` turns (a full circle) without it, turn to the freest sector and walk
   ``explore_steps``, then search again.

A FORWARD step is never answered when the network says the way ahead is blocked, nor right
after a FORWARD that did not move the robot (the network saw the very same frame again).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from agrivln.actions import Action

__all__ = [
    "MODULAR_VERSION",
    "Controller",
    "ControllerSettings",
    "Perception",
    "modular_problem",
    "read_perception",
]

MODULAR_VERSION = 3
"""The checkpoint version of a modular network (versions 1 and 2 are end-to-end policies)."""
OUTPUT_NAMES = ("goal", "distance_m", "free_steps", "words_kind", "words_colour", "words_turn")
"""The graph's outputs, in the order the runtime asks for them."""
TURN_DEG = 6.0
"""One ROTATE step (the protocol's 30 deg/s for 0.2 s)."""


@dataclass(frozen=True)
class ControllerSettings:
    """The controller's thresholds (chosen on the validation seed, stored in the checkpoint)."""

    see: float = 0.4
    """A strip's goal probability from which the goal counts as in view."""
    align_deg: float = 9.0
    """Turn towards the goal when its bearing is off by more than this."""
    stop_m: float = 0.9
    """STOP when the goal's base is predicted this close (the expert stops at 0.32 m)."""
    near_m: float = 1.5
    """... or this close with the way ahead blocked."""
    stop_align_deg: float = 25.0
    """A stop needs the goal's bearing within this."""
    clear_steps: float = 1.0
    """A heading is free when at least this many FORWARD steps along it are predicted free."""
    remember_steps: int = 30
    """How long a lost goal's last side is turned towards."""
    search_turns: int = 60
    """Turn steps of one search on the spot (60: a full circle)."""
    explore_steps: int = 6
    """FORWARD steps along the freest heading after a search without the goal."""
    detour_steps: int = 3
    """FORWARD steps of one side-step round an obstacle."""
    straight_steps: int = 8
    """FORWARD steps first, while the goal is not in view, when the words say to go straight on
    first."""

    def to_record(self) -> dict[str, float | int]:
        """The settings as JSON (the checkpoint's ``controller`` object)."""
        return asdict(self)

    @classmethod
    def from_record(cls, record: Any) -> ControllerSettings:
        """Read `to_record`'s object; a missing key takes its default.

        Raises:
            ValueError: not an object, an unknown key, or a value of the wrong type or range.
        """
        if not isinstance(record, Mapping):
            raise ValueError("'controller' must be an object")
        known = {f.name: f for f in fields(cls)}
        values: dict[str, Any] = {}
        for key, value in record.items():
            if key not in known:
                raise ValueError(f"'controller' has an unknown key {key!r}")
            default = known[key].default
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"'controller.{key}' must be a number")
            if isinstance(default, int) and not isinstance(value, int):
                raise ValueError(f"'controller.{key}' must be a whole number")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"'controller.{key}' must be a finite number, 0 or more")
            values[key] = value
        return cls(**values)


def modular_problem(metadata: Mapping[str, Any]) -> str | None:
    """Why a version-3 checkpoint's metadata cannot be used (naming the field), or ``None``."""
    try:
        columns = int(metadata["columns"])
        hfov = float(metadata["hfov_deg"])
        sectors = [int(v) for v in metadata["sector_turns"]]
        limit = int(metadata["free_limit"])
        kinds, colours = list(metadata["kinds"]), list(metadata["colours"])
        ControllerSettings.from_record(metadata.get("controller", {}))
    except (KeyError, TypeError, ValueError) as exc:
        return f"missing or bad field {exc}"
    if columns < 1 or not 0 < hfov < 180 or limit < 1 or not kinds or not colours:
        return "'columns', 'hfov_deg', 'free_limit', 'kinds' and 'colours' must be positive"
    if 0 not in sectors or sectors != sorted(sectors):
        return "'sector_turns' must be increasing and hold 0 (straight ahead)"
    return None


@dataclass(frozen=True)
class Perception:
    """One frame's network outputs, checked (`read_perception`).

    Attributes:
        goal: float ``[columns]``, each strip's probability of showing the named landmark.
        distance_m: float ``[columns]``, how far the landmark a strip shows is.
        free_steps: float ``[sectors]``, free FORWARD steps along each sector heading.
        words_kind: float ``[kinds]``, what kind of landmark the words name.
        words_colour: float ``[colours]``, what colour.
        words_turn: float ``[3]``, whether the words say to turn left, right or go straight
            on first.
    """

    goal: np.ndarray
    distance_m: np.ndarray
    free_steps: np.ndarray
    words_kind: np.ndarray
    words_colour: np.ndarray
    words_turn: np.ndarray


def read_perception(
    outputs: Sequence[Any], columns: int, sectors: int, free_limit: int, kinds: int, colours: int
) -> Perception | str:
    """The graph's outputs (in `OUTPUT_NAMES` order) as a [`Perception`][], or why they are
    no answer: a wrong shape, a value that is not finite, a probability outside [0, 1], a
    negative distance, free steps outside ``[0, free_limit]``."""
    if len(outputs) != len(OUTPUT_NAMES):
        return f"the network gave {len(outputs)} outputs, not {len(OUTPUT_NAMES)}"
    shapes = (columns, columns, sectors, kinds, colours, 3)
    arrays = []
    for name, value, size in zip(OUTPUT_NAMES, outputs, shapes, strict=True):
        a = np.asarray(value, dtype=np.float64).reshape(-1)
        if a.shape != (size,):
            return f"the network's {name} has {a.size} values, not {size}"
        if not np.isfinite(a).all():
            return f"the network's {name} is not finite (NaN or an infinity)"
        arrays.append(a)
    goal, distance, free, kind, colour, turn = arrays
    eps = 1e-4
    for name, a in (("goal", goal), ("words_kind", kind), ("words_colour", colour),
                    ("words_turn", turn)):  # fmt: skip
        if a.min() < -eps or a.max() > 1 + eps:
            return f"the network's {name} is not a probability (outside 0 to 1)"
    if distance.min() < 0:
        return "the network's distance_m is negative"
    if free.min() < -eps or free.max() > free_limit + eps:
        return f"the network's free_steps is outside 0 to {free_limit}"
    return Perception(
        np.clip(goal, 0, 1), distance, np.clip(free, 0, free_limit), kind, colour, turn
    )


def column_bearings_deg(columns: int, hfov_deg: float) -> np.ndarray:
    """Bearing of each strip's middle (positive: left) for a pinhole camera of ``hfov_deg``."""
    half = math.radians(hfov_deg) / 2
    u = (np.arange(columns) + 0.5) / columns
    return np.degrees(np.arctan((0.5 - u) * 2 * math.tan(half)))


class Controller:
    """The controller of the module docstring: one [`decide`][] per step, memory between.

    Args:
        settings: the thresholds.
        bearings_deg: bearing of each strip's middle (`column_bearings_deg`).
        sector_turns: the free-ground sectors' heading offsets, in turn steps (0 among them).
    """

    def __init__(
        self, settings: ControllerSettings, bearings_deg: np.ndarray, sector_turns: Sequence[int]
    ) -> None:
        self.settings = settings
        self.bearings_deg = np.asarray(bearings_deg, dtype=np.float64)
        self.sector_turns = tuple(int(k) for k in sector_turns)
        self.centre = self.sector_turns.index(0)
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new episode)."""
        self.last_bearing_deg: float | None = None
        self.lost = 0
        self.turned = 0
        self.explore_left = 0
        self.plan: list[Action] = []
        self.search_left = True
        """The side to search on: the words' first turn until the goal is seen."""
        self.words_read = False
        self.previous: tuple[Action, Perception] | None = None
        """The last answer and the perception it answered."""

    def goal_in_view(self, p: Perception) -> tuple[float, float] | None:
        """``(bearing in degrees, distance in m)`` of the goal, or ``None`` when not in view:
        the strips around the best one whose probability is at least half of its, weighted."""
        j = int(np.argmax(p.goal))
        best = float(p.goal[j])
        if best < self.settings.see:
            return None
        lo, hi = j, j
        while lo > 0 and p.goal[lo - 1] >= best / 2:
            lo -= 1
        while hi < len(p.goal) - 1 and p.goal[hi + 1] >= best / 2:
            hi += 1
        w = p.goal[lo : hi + 1]
        bearing = float((w * self.bearings_deg[lo : hi + 1]).sum() / w.sum())
        return bearing, float(p.distance_m[lo : hi + 1].min())

    def _turn(self, left: bool) -> Action:
        return Action.LEFT_ROTATE if left else Action.RIGHT_ROTATE

    def _answer(self, action: Action, why: str) -> tuple[Action, str]:
        if self.last_bearing_deg is not None:  # the goal moves across the view as we turn
            if action is Action.LEFT_ROTATE:
                self.last_bearing_deg -= TURN_DEG
            elif action is Action.RIGHT_ROTATE:
                self.last_bearing_deg += TURN_DEG
        return action, why

    def _free(self, p: Perception, sector: int) -> bool:
        return bool(p.free_steps[sector] >= self.settings.clear_steps)

    def _freest(self, p: Perception, prefer_left: bool) -> int:
        """The side sector with the most free steps (ties: the preferred side's, then the
        wider turn, which clears more of an obstacle)."""
        sides = [i for i, k in enumerate(self.sector_turns) if k != 0]
        return max(
            sides,
            key=lambda i: (
                float(p.free_steps[i]),
                (self.sector_turns[i] > 0) == prefer_left,
                abs(self.sector_turns[i]),
            ),
        )

    def _side_step(
        self, p: Perception, prefer_left: bool, steps: int, why: str
    ) -> tuple[Action, str]:
        sector = self._freest(p, prefer_left)
        k = self.sector_turns[sector]
        if not self._free(p, sector):  # nothing free on either side: turn and look again
            return self._answer(self._turn(prefer_left), why + "; no side free, turning")
        free = math.floor(float(p.free_steps[sector]))
        self.plan = [self._turn(k > 0)] * abs(k) + [Action.FORWARD] * max(1, min(steps, free))
        return self._next(p, why + f"; side-stepping {'left' if k > 0 else 'right'}")

    def _next(self, p: Perception, why: str) -> tuple[Action, str]:
        action = self.plan.pop(0)
        if action is Action.FORWARD and (not self._free(p, self.centre) or self._stuck(p)):
            self.plan = []
            return self._answer(self._turn(self.search_left), why + "; blocked, turning")
        return self._answer(action, why)

    def _stuck(self, p: Perception) -> bool:
        """Whether the last FORWARD did not move the robot: the network saw the very same
        frame again (all its outputs unchanged), so something blocks the way."""
        if self.previous is None or self.previous[0] is not Action.FORWARD:
            return False
        q = self.previous[1]
        return all(
            np.array_equal(a, b)
            for a, b in (
                (p.goal, q.goal),
                (p.distance_m, q.distance_m),
                (p.free_steps, q.free_steps),
            )
        )

    def decide(self, p: Perception) -> tuple[Action, str]:
        """The action for this frame's perception, and why (one line)."""
        action, why = self._decide(p)
        self.previous = (action, p)
        return action, why

    def _decide(self, p: Perception) -> tuple[Action, str]:
        s = self.settings
        if not self.words_read:
            self.search_left = bool(p.words_turn[0] >= p.words_turn[1])
            if int(np.argmax(p.words_turn)) == 2:  # straight on first
                self.explore_left = s.straight_steps
            self.words_read = True
        seen = self.goal_in_view(p)
        ahead_free = self._free(p, self.centre) and not self._stuck(p)
        if seen is not None:
            bearing, distance = seen
            self.last_bearing_deg, self.lost, self.turned, self.explore_left = bearing, 0, 0, 0
            self.search_left = bearing > 0
            why = f"goal at {bearing:+.0f} deg, {distance:.1f} m"
            close = distance <= s.stop_m or (not ahead_free and distance <= s.near_m)
            if abs(bearing) <= s.stop_align_deg and close:
                self.plan = []
                return self._answer(Action.STOP, why + ": stop")
            if self.plan:
                return self._next(p, why)
            if abs(bearing) > s.align_deg:
                return self._answer(self._turn(bearing > 0), why + ": turning to it")
            if ahead_free:
                return self._answer(Action.FORWARD, why + ": walking")
            return self._side_step(p, bearing > 0, s.detour_steps, why + ", blocked")
        self.lost += 1
        if self.plan:
            return self._next(p, "goal not in view")
        if self.explore_left > 0:
            if ahead_free:
                self.explore_left -= 1
                return self._answer(Action.FORWARD, "goal not in view: exploring")
            self.explore_left = 0
        last = self.last_bearing_deg
        if last is not None and self.lost <= s.remember_steps:
            if abs(last) <= s.align_deg and self.lost <= 3 and ahead_free:
                return self._answer(Action.FORWARD, f"goal lost {self.lost} steps ago, ahead")
            if abs(last) > s.align_deg:
                return self._answer(self._turn(last > 0), f"goal lost, last at {last:+.0f} deg")
            self.last_bearing_deg = None  # faced where it was and not found: search on
        elif last is not None:
            self.last_bearing_deg = None
        self.turned += 1
        if self.turned > s.search_turns:
            self.turned = 0
            self.explore_left = s.explore_steps
            return self._side_step(p, self.search_left, 1, "goal not found in a full turn")
        return self._answer(self._turn(self.search_left), "goal not in view: searching")

"""What the loop sends to the robot: one [`Command`][] per decision or stop.

A motion command expires: it carries the time its evidence runs out (the capture of the frame
it was decided on plus ``--budget-ms``), and nothing sends it after that time; the loop sends
a stop then (cause ``budget``), unless a fresher decision came first.

An agent's action becomes a velocity: ``[FORWARD]`` walks at the forward speed,
``[LEFT ROTATE]`` and ``[RIGHT ROTATE]`` turn on the spot at the turn rate (left is a positive
rotation about the up axis, as ROS's REP 103 has it), and ``[STOP]`` is zero. The default
speeds are the synthetic world's own ([`agrivln.world.WorldConstants`][]), so the robot
moves as the expert of the A2A-format episodes does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from agrivln.actions import Action
from agrivln.world import DEFAULT_CONSTANTS

__all__ = ["STOP_CAUSES", "Command", "Speeds", "command_for"]

STOP_CAUSES: dict[str, str] = {
    "start": "the loop began: the robot is held still until the first decision",
    "budget": "the last decision's frame is older than the budget (--budget-ms): its motion "
    "expired and no fresher decision came",
    "model_error": "the agent or its model raised an error",
    "source": "the source sent no fresh frame within the budget",
    "source_ended": "the source ended (end of a video file, camera closed)",
    "unreadable": "the agent's answer could not be read as an action",
    "signal": "Ctrl-C or SIGTERM",
    "end": "the loop ended (time limit, the agent's last [STOP], or the end of the source)",
}
"""Every cause of a stop the loop sends by itself, with what it means."""

WATCHDOG_CAUSES: frozenset[str] = frozenset({"budget", "model_error", "source", "source_ended"})
"""The causes that count as watchdog stops in the latency figures."""


@dataclass(frozen=True, slots=True)
class Speeds:
    """How fast each action moves the robot (``--forward-speed``, ``--turn-rate``)."""

    forward_m_s: float = DEFAULT_CONSTANTS.walk_speed_m_s
    """Linear speed of ``[FORWARD]`` in metres per second (the world's walking speed)."""
    turn_rate_deg_s: float = DEFAULT_CONSTANTS.turn_rate_deg_s
    """Angular speed of the rotations in degrees per second (the world's turn rate)."""

    def __post_init__(self) -> None:
        for name in ("forward_m_s", "turn_rate_deg_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                flag = "--forward-speed" if name == "forward_m_s" else "--turn-rate"
                raise ValueError(f"{flag} must be a positive number (got {value!r})")

    @property
    def turn_rate_rad_s(self) -> float:
        """The turn rate in radians per second (what a ``Twist`` carries)."""
        return math.radians(self.turn_rate_deg_s)

    def velocity(self, action: Action) -> tuple[float, float]:
        """``(linear m/s, angular rad/s)`` of ``action``; zero for ``[STOP]`` and ``[WAIT]``."""
        if action is Action.FORWARD:
            return self.forward_m_s, 0.0
        if action is Action.LEFT_ROTATE:
            return 0.0, self.turn_rate_rad_s
        if action is Action.RIGHT_ROTATE:
            return 0.0, -self.turn_rate_rad_s
        return 0.0, 0.0


@dataclass(frozen=True, slots=True)
class Command:
    """One command to the robot.

    Attributes:
        seq: its number, from 0, in the order the loop issued them.
        time_s: seconds since the loop began (monotonic clock).
        unix_time_s: the wall-clock time it was issued (for the robot's own logs).
        action: the action (``[STOP]`` for every stop).
        linear_m_s: forward speed.
        angular_rad_s: rotation speed about the up axis, positive to the left.
        cause: ``decision`` for an agent's action, else one of [`STOP_CAUSES`][].
        step: the decision step it answers (``None`` for stops not tied to a step).
        detail: more about a stop's cause (the model's error text), else empty.
        expires_s: for a motion, seconds since the loop began at which it expires (its frame's
            capture plus the budget); ``None`` for a stop, which never expires.
        expires_unix_time_s: the same on the wall clock (a robot may stop by itself then).
        expires_monotonic_s: the same on this machine's ``time.monotonic()`` clock, for the
            sinks (not sent).
    """

    seq: int
    time_s: float
    unix_time_s: float
    action: Action
    linear_m_s: float
    angular_rad_s: float
    cause: str
    step: int | None = None
    detail: str = ""
    expires_s: float | None = None
    expires_unix_time_s: float | None = None
    expires_monotonic_s: float | None = field(default=None, repr=False, compare=False)

    @property
    def is_stop(self) -> bool:
        """Whether the command holds the robot still."""
        return self.linear_m_s == 0.0 and self.angular_rad_s == 0.0

    def expired(self, now_monotonic_s: float) -> bool:
        """Whether a motion command's evidence has run out at ``now_monotonic_s`` (a stop
        never expires)."""
        return self.expires_monotonic_s is not None and now_monotonic_s >= self.expires_monotonic_s

    def to_record(self) -> dict[str, Any]:
        """The JSON object a sink sends (one line of ``--sink jsonl``)."""
        return {
            "seq": self.seq,
            "time_s": round(self.time_s, 4),
            "unix_time_s": round(self.unix_time_s, 4),
            "action": self.action.value,
            "linear_m_s": self.linear_m_s,
            "angular_rad_s": self.angular_rad_s,
            "stop": self.is_stop,
            "cause": self.cause,
            "step": self.step,
            "detail": self.detail,
            "expires_s": None if self.expires_s is None else round(self.expires_s, 4),
            "expires_unix_time_s": None
            if self.expires_unix_time_s is None
            else round(self.expires_unix_time_s, 4),
        }


def command_for(
    action: Action,
    speeds: Speeds,
    *,
    seq: int,
    time_s: float,
    unix_time_s: float,
    cause: str = "decision",
    step: int | None = None,
    detail: str = "",
    expires_in_s: float | None = None,
    now_monotonic_s: float | None = None,
) -> Command:
    """The command that carries out ``action`` at ``speeds``.

    Args:
        expires_in_s: for a motion, how long from now its evidence lasts (ignored for a
            stop, which never expires).
        now_monotonic_s: ``time.monotonic()`` at ``time_s`` (needed with ``expires_in_s``).
    """
    linear, angular = speeds.velocity(action)
    moving = linear != 0.0 or angular != 0.0
    if not moving or expires_in_s is None:
        return Command(seq, time_s, unix_time_s, action, linear, angular, cause, step, detail)
    if now_monotonic_s is None:
        raise ValueError("command_for: an expiring motion needs now_monotonic_s")
    return Command(
        seq,
        time_s,
        unix_time_s,
        action,
        linear,
        angular,
        cause,
        step,
        detail,
        expires_s=time_s + expires_in_s,
        expires_unix_time_s=unix_time_s + expires_in_s,
        expires_monotonic_s=now_monotonic_s + expires_in_s,
    )

"""The watchdog: the robot is stopped at once whenever decisions stop coming.

It runs in its own thread, so a model that blocks the decision thread (an in-process model
busy on the CPU, a hung network call) cannot hold back the stop. Three things trip it:

- **budget**: the evidence of the last accepted decision ran out: ``budget_s`` after the
  capture of the frame it was decided on (or after the start, before any decision); the stop
  goes out at that moment, not at the next step;
- **model_error** and **source**: the loop reports an error of the agent or its model, or a
  source that sent no fresh frame within the budget, and the stop goes out at once.

While tripped it sends no further stops for the same cause (a stop of another cause still
goes out); the next accepted decision ([`Watchdog.fed`][]) re-arms it, and the robot moves
again.

Given the loop's command lock, a budget stop is decided and sent while that lock is held, and
the loop feeds the watchdog under the same lock as it sends a decision's command: a fresh
command can never be followed by a budget stop for the decision before it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["Watchdog", "WatchdogStop"]


@dataclass(frozen=True, slots=True)
class WatchdogStop:
    """One stop the watchdog sent.

    Attributes:
        cause: ``budget``, ``model_error``, ``source`` or ``source_ended``.
        time_s: seconds since the loop began.
        since_decision_s: seconds since the last accepted decision (or the start).
        detail: the error text, or what was late.
    """

    cause: str
    time_s: float
    since_decision_s: float
    detail: str = ""

    def to_record(self) -> dict[str, object]:
        """A JSON-ready dict."""
        return {
            "cause": self.cause,
            "time_s": round(self.time_s, 4),
            "since_decision_s": round(self.since_decision_s, 4),
            "detail": self.detail,
        }


class Watchdog:
    """Calls ``on_stop(stop)`` when decisions stop coming (see the module's docstring).

    Args:
        budget_s: how long the evidence of a decision lasts, from its frame's capture.
        on_stop: called with each [`WatchdogStop`][], from the watchdog's thread or the
            caller's, while ``lock`` is held; it must be quick (a sink's ``send``).
        origin_s: the ``time.monotonic()`` of the loop's start (times are counted from it).
        lock: the loop's command lock (re-entrant), shared so that a stop and a decision's
            command never cross; a private one when ``None``.
    """

    def __init__(
        self,
        budget_s: float,
        on_stop: Callable[[WatchdogStop], None],
        origin_s: float,
        lock: threading.RLock | None = None,
    ) -> None:
        if not budget_s > 0:
            raise ValueError(f"--budget-ms must be positive (got {budget_s * 1000:g})")
        self.budget_s = budget_s
        self._on_stop = on_stop
        self._origin_s = origin_s
        self._cond = threading.Condition(lock if lock is not None else threading.RLock())
        self._fed_at = time.monotonic()
        self._evidence_s = self._fed_at
        self._tripped: str | None = None
        self._closed = False
        self.stops: list[WatchdogStop] = []
        self._thread = threading.Thread(target=self._run, name="agrivln-live-watchdog", daemon=True)

    @property
    def tripped(self) -> str | None:
        """The cause of the current stop, or ``None`` while decisions come in time."""
        return self._tripped

    @property
    def deadline_s(self) -> float:
        """When the current evidence runs out (``time.monotonic()``)."""
        with self._cond:
            return self._evidence_s + self.budget_s

    def start(self) -> None:
        """Arm the watchdog now and start its thread."""
        with self._cond:
            self._fed_at = self._evidence_s = time.monotonic()
        self._thread.start()

    def fed(self, evidence_s: float | None = None) -> None:
        """A decision was accepted: re-arm (and clear a trip).

        Args:
            evidence_s: the ``time.monotonic()`` capture time of the frame it was decided
                on; its budget counts from then (now when ``None``).
        """
        with self._cond:
            self._fed_at = time.monotonic()
            self._evidence_s = self._fed_at if evidence_s is None else evidence_s
            self._tripped = None
            self._cond.notify_all()

    def trip(self, cause: str, detail: str = "") -> bool:
        """Stop the robot now for ``cause`` (unless already stopped for it); whether it did."""
        with self._cond:
            if self._closed or self._tripped == cause:
                return False
            now = time.monotonic()
            stop = WatchdogStop(cause, now - self._origin_s, now - self._fed_at, detail)
            self._tripped = cause
            self.stops.append(stop)
            self._on_stop(stop)
        return True

    def _run(self) -> None:
        with self._cond:
            while not self._closed:
                wait = self._evidence_s + self.budget_s - time.monotonic()
                if wait > 0 or self._tripped is not None:
                    self._cond.wait(wait if wait > 0 else None)
                    continue
                # Still due with the lock held: no decision was fed in between.
                age_ms = 1000 * (time.monotonic() - self._evidence_s)
                self.trip("budget", f"the last decision's frame is {age_ms:.0f} ms old")

    def __enter__(self) -> Watchdog:
        """Arm it (`start`); the ``with`` block's end closes it."""
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the thread (no more stops are sent by it)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

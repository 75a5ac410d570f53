"""The watchdog: the robot is stopped at once whenever decisions stop coming.

It runs in its own thread, so a model that blocks the decision thread (an in-process model
busy on the CPU, a hung network call) cannot hold back the stop. Three things trip it:

- **budget**: no decision was accepted within ``budget_s`` of the previous one (or of the
  start): the stop goes out when the budget runs out, not at the next step;
- **model_error** and **source**: the loop reports an error of the agent or its model, or a
  source that sent no fresh frame within the budget, and the stop goes out at once.

While tripped it sends no further stops for the same cause; the next accepted decision
(:meth:`Watchdog.fed`) re-arms it, and the robot moves again.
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
        budget_s: the longest time allowed between two accepted decisions.
        on_stop: called with each :class:`WatchdogStop`, from the watchdog's thread or the
            caller's; it must be quick and thread-safe (a sink's ``send``).
        origin_s: the ``time.monotonic()`` of the loop's start (times are counted from it).
    """

    def __init__(
        self, budget_s: float, on_stop: Callable[[WatchdogStop], None], origin_s: float
    ) -> None:
        if not budget_s > 0:
            raise ValueError(f"--budget-ms must be positive (got {budget_s * 1000:g})")
        self.budget_s = budget_s
        self._on_stop = on_stop
        self._origin_s = origin_s
        self._cond = threading.Condition()
        self._fed_at = time.monotonic()
        self._tripped: str | None = None
        self._closed = False
        self.stops: list[WatchdogStop] = []
        self._thread = threading.Thread(target=self._run, name="agrivln-live-watchdog", daemon=True)

    @property
    def tripped(self) -> str | None:
        """The cause of the current stop, or ``None`` while decisions come in time."""
        return self._tripped

    def start(self) -> None:
        """Arm the watchdog now and start its thread."""
        with self._cond:
            self._fed_at = time.monotonic()
        self._thread.start()

    def fed(self) -> None:
        """A decision was accepted: re-arm (and clear a trip)."""
        with self._cond:
            self._fed_at = time.monotonic()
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
        while True:
            with self._cond:
                if self._closed:
                    return
                deadline = self._fed_at + self.budget_s
                wait = deadline - time.monotonic()
                if wait > 0 or self._tripped is not None:
                    self._cond.wait(wait if wait > 0 else None)
                    continue
            self.trip("budget", f"no decision for {self.budget_s * 1000:.0f} ms")

    def close(self) -> None:
        """Stop the thread (no more stops are sent by it)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

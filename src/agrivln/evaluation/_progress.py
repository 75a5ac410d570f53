"""The live progress bar of a run (rich), and the counters behind it.

Shows episodes done / total and in flight, live SR and NE over the finished episodes, model
calls per second, tokens, cost so far and the time left. Shown only on a terminal; the
counters are kept either way (the run summary reads them).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from typing import Any

from agrivln.evaluation._records import ResultRow
from agrivln.models import NO_USAGE, Usage


def _fmt_duration(seconds: float | None) -> str:
    if seconds is None:
        return "--:--"
    seconds = int(seconds)
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes:02d}:{secs:02d}"


class RunProgress:
    """Counters of a run and, on a terminal, a rich progress bar.

    Args:
        total: episodes selected.
        done: episodes already finished before this call.
        rows: results lines of those episodes (for the live SR and NE).
        enabled: show the bar (still only when stderr is a terminal).
    """

    def __init__(
        self,
        total: int,
        done: int = 0,
        rows: Iterable[ResultRow] = (),
        *,
        enabled: bool = True,
    ) -> None:
        self.total = total
        self.done = done
        self.in_flight = 0
        self.errors = 0
        self.steps = 0
        self.usage: Usage = NO_USAGE
        self._sr_sum = 0.0
        self._ne_sum = 0.0
        self._scored = 0
        for row in rows:
            self._add_score(row)
        self._done_here = 0
        self._start = time.monotonic()
        self._enabled = enabled and sys.stderr.isatty()
        self._progress: Any = None
        self._task: Any = None
        self._last_refresh = 0.0

    def _add_score(self, row: ResultRow) -> None:
        if row.sr is not None:
            self._sr_sum += float(row.sr)
            self._ne_sum += float(row.ne_m or 0.0)
            self._scored += 1

    # ------------------------------------------------------------ live values
    @property
    def sr(self) -> float | None:
        """Mean SR of the finished episodes."""
        return self._sr_sum / self._scored if self._scored else None

    @property
    def ne_m(self) -> float | None:
        """Mean NE of the finished episodes."""
        return self._ne_sum / self._scored if self._scored else None

    def eta_s(self) -> float | None:
        """Seconds left, from the pace of the episodes finished in this call."""
        if not self._done_here:
            return None
        elapsed = time.monotonic() - self._start
        return elapsed / self._done_here * max(0, self.total - self.done)

    def line(self) -> str:
        """The status text shown next to the bar."""
        elapsed = max(1e-9, time.monotonic() - self._start)
        sr = "-" if self.sr is None else f"{self.sr:.2f}"
        ne = "-" if self.ne_m is None else f"{self.ne_m:.2f}"
        cost = "?" if self.usage.cost_usd is None else f"${self.usage.cost_usd:.4f}"
        tokens = self.usage.input_tokens + self.usage.output_tokens
        tok = f"{tokens / 1000:.1f}k" if tokens >= 1000 else str(tokens)
        errors = f" err {self.errors}" if self.errors else ""
        return (
            f"in flight {self.in_flight}{errors} | SR {sr} NE {ne} | "
            f"{self.usage.calls / elapsed:.1f} call/s {tok} tok {cost} | "
            f"ETA {_fmt_duration(self.eta_s())}"
        )

    # ------------------------------------------------------------ events
    def on_start(self) -> None:
        """An episode started."""
        self.in_flight += 1
        self._refresh()

    def on_leave(self) -> None:
        """An episode left the flight (finished, erred or cancelled)."""
        self.in_flight -= 1

    def on_step(self, usage: Usage) -> None:
        """A step was answered with ``usage``."""
        self.steps += 1
        self.usage = self.usage + usage
        if self._progress is not None:
            now = time.monotonic()
            if now - self._last_refresh > 0.25:
                self._refresh()

    def on_done(self, row: ResultRow) -> None:
        """An episode's record was written."""
        self.done += 1
        self._done_here += 1
        if row.error:
            self.errors += 1
        else:
            self._add_score(row)
        self._refresh()

    def add_usage(self, usage: Usage) -> None:
        """Model calls outside steps (the decomposition at the start of an episode)."""
        self.usage = self.usage + usage

    def _refresh(self) -> None:
        if self._progress is None:
            return
        self._last_refresh = time.monotonic()
        self._progress.update(self._task, completed=self.done, status=self.line())

    # ------------------------------------------------------------ display
    def __enter__(self) -> RunProgress:
        if self._enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

            self._progress = Progress(
                BarColumn(bar_width=12),
                MofNCompleteColumn(),
                TextColumn("{task.fields[status]}"),
                console=Console(stderr=True),
                transient=False,
            )
            self._progress.start()
            self._task = self._progress.add_task(
                "eval", total=self.total, completed=self.done, status=self.line()
            )
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._refresh()
            self._progress.stop()
            self._progress = None

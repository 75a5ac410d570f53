"""Command sinks: where the commands go (``--sink``).

- ``jsonl``: one JSON object per command on standard output and nothing else there (logs go
  to standard error), so the stream pipes into a robot's own program; ``jsonl:PATH`` appends
  to a file instead;
- ``http://HOST:PORT/PATH`` (or ``https://``): each command POSTed as a JSON body on one
  kept-alive connection;
- ``ws://HOST:PORT/PATH`` (or ``wss://``): each command sent as a JSON text message on one
  WebSocket;
- ``ros2`` or ``ros2:/TOPIC``: ``geometry_msgs/msg/Twist`` on a ROS 2 topic (default
  ``/cmd_vel``) over Zenoh, as ROS 2's ``rmw_zenoh`` middleware carries it
  (`agrivln.live._ros2`).

Every sink delivers from its own thread, so a slow network never holds up the loop or the
watchdog, and it keeps the robot fed with a **steady stream**: at ``--command-hz`` (10 a second
by default) it sends the current command again, the latest motion while it is fresh and a stop
while the robot is stopped, because a robot base that hears nothing for a few hundred
milliseconds either stutters or keeps walking. A new command goes out at once. A send that
fails is tried again at the next tick, so a stop is repeated until one is delivered; with
``--command-hz 0`` a command is sent once when it is new, and only a failed one again, every
0.1 s ([`RETRY_S`][]). A motion command is never sent after it expires
([`Command.expired`][]).

When commands arrive faster than a network sink can deliver them, only the newest one is sent
and the older ones are counted as superseded: a robot must act on the latest command, and a
stop must never wait behind stale motion. The JSON-lines sink writes locally and keeps every
command (one line per command, in order; a repeat is the same line again), since its reader is
a program that expects the whole stream.

Each sink says what it did in a [`SinkReport`][]; [`command_failures`][] turns the
reports into the sentences that fail a run that could not command the robot.
"""

from __future__ import annotations

import collections
import contextlib
import http.client
import json
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Protocol, runtime_checkable
from urllib.parse import urlsplit

from agrivln._secrets import redact_url
from agrivln._text import error_sentence
from agrivln.live._commands import Command

if TYPE_CHECKING:
    from agrivln.live._options import LiveOptions

__all__ = [
    "DEFAULT_COMMAND_HZ",
    "DEFAULT_FINAL_STOP_S",
    "MAX_COMMAND_HZ",
    "MAX_FAILED_SHARE",
    "MAX_FINAL_STOP_S",
    "RETRY_S",
    "CommandSink",
    "HttpSink",
    "JsonlSink",
    "SinkError",
    "SinkReport",
    "ThreadedSink",
    "WebSocketSink",
    "command_failures",
    "make_sink",
    "missing_extra",
]


class SinkError(RuntimeError):
    """A sink that cannot be used; the message says what to fix."""


def missing_extra(module: str, what: str) -> SinkError:
    """The error for an optional dependency of the ``live`` extra that is not installed."""
    return SinkError(f"{what} needs the Python package {module!r}: pip install 'agrivln[live]'")


DEFAULT_COMMAND_HZ = 10.0
"""``--command-hz``: sends a second of the current command by each sink."""

MAX_COMMAND_HZ = 50.0
"""The highest ``--command-hz`` accepted."""

RETRY_S = 0.1
"""With ``--command-hz 0``, how soon a failed send is tried again."""

MAX_FAILED_SHARE = 0.2
"""The largest share of a sink's sends that may fail in a run that succeeds (20 %)."""

DEFAULT_FINAL_STOP_S = 5.0
"""``--final-stop-s``: how long a sink, when it closes, keeps sending what it still owes (the
end stop) until it is delivered; one that has not delivered it by then gives up, and the run
fails."""

MAX_FINAL_STOP_S = 600.0
"""The longest ``--final-stop-s`` accepted (ten minutes of repeating the end stop)."""


@dataclass(frozen=True, slots=True)
class SinkReport:
    """What one sink did with the commands of a run (``live.json``'s ``sinks``).

    Attributes:
        sink: the sink's name.
        commands: commands handed to it (new ones, not repeats).
        delivered: of those, how many reached the receiver at least once.
        superseded: replaced by a newer command before any try to send them.
        expired: motions whose evidence ran out before they could be sent (never sent).
        sends: sends tried: each new command, each repeat at ``--command-hz``, each retry.
        failed: sends that failed.
        final_delivered: whether the last command handed to it (the final stop) got through.
        last_error: the text of the last failure, if any.
        checked: whether the run's delivery rules apply (``False`` for the world robot, which
            moves in this process and cannot fail).
    """

    sink: str
    commands: int
    delivered: int
    superseded: int
    expired: int
    sends: int
    failed: int
    final_delivered: bool
    last_error: str | None = None
    checked: bool = True

    def to_record(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "sink": self.sink,
            "commands": self.commands,
            "delivered": self.delivered,
            "superseded": self.superseded,
            "expired": self.expired,
            "sends": self.sends,
            "failed": self.failed,
            "final_delivered": self.final_delivered,
            "last_error": self.last_error,
        }

    def failure(self) -> str | None:
        """Why the run could not command the robot through this sink, or ``None``."""
        if not self.checked or self.commands == 0:
            return None
        error = f" (last error: {self.last_error})" if self.last_error else ""
        if self.delivered == 0:
            return (
                f"the sink {self.sink} delivered none of its {self.commands} command(s){error}: "
                "the robot was never commanded"
            )
        if not self.final_delivered:
            return (
                f"the sink {self.sink} never delivered the final stop{error}: the robot may "
                "still be moving; stop it by hand"
            )
        if self.sends and self.failed / self.sends > MAX_FAILED_SHARE:
            return (
                f"the sink {self.sink} failed {self.failed} of its {self.sends} sends "
                f"({100 * self.failed / self.sends:.0f} %, more than the "
                f"{100 * MAX_FAILED_SHARE:.0f} % a run may lose){error}"
            )
        return None


def command_failures(reports: Iterable[SinkReport]) -> list[str]:
    """One sentence for each sink through which the run could not command the robot."""
    return [text for text in (r.failure() for r in reports) if text is not None]


@runtime_checkable
class CommandSink(Protocol):
    """Something that takes commands (a robot, a file, a topic)."""

    name: str
    """What it is, for logs and records."""

    def send(self, command: Command) -> None:
        """Take one new command; never blocks on the network."""
        ...

    def flush(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until the current command got through; whether it did."""
        ...

    def close(self) -> None:
        """Deliver what is pending (at most a few seconds) and let go of the connection."""
        ...

    def report(self) -> SinkReport:
        """What it did with the commands so far."""
        ...


class ThreadedSink:
    """A sink that sends a steady stream from its own thread (see the module's docstring).

    Subclasses implement `_connect`, `_deliver` and `_disconnect`; a
    delivery error is counted, logged (at most once a second), the connection is made again
    and the send is tried again at the next tick.

    Args:
        log: where delivery errors are logged.
        command_hz: sends a second of the current command; 0: new commands only (and retries).
        final_stop_s: how long `close` keeps delivering what is owed (``--final-stop-s``).
    """

    name = "sink"
    keeps_every_command = False
    """Deliver every command in order instead of only the newest pending one."""

    def __init__(
        self,
        log: IO[str] | None = None,
        command_hz: float = DEFAULT_COMMAND_HZ,
        final_stop_s: float = DEFAULT_FINAL_STOP_S,
    ) -> None:
        if not (command_hz == 0 or 1 <= command_hz <= MAX_COMMAND_HZ):
            raise SinkError(
                f"--command-hz must be 0 or from 1 to {MAX_COMMAND_HZ:g} (got {command_hz})"
            )
        if not 0 < final_stop_s <= MAX_FINAL_STOP_S:
            raise SinkError(
                f"--final-stop-s must be above 0 and at most {MAX_FINAL_STOP_S:g} "
                f"(got {final_stop_s})"
            )
        self.final_stop_s = final_stop_s
        self._log = log or sys.stderr
        self._period_s = 1.0 / command_hz if command_hz else 0.0
        self._cond = threading.Condition()
        self._pending: collections.deque[Command] = collections.deque()
        self._current: Command | None = None
        self._current_delivered = False
        self._delivered_seqs: set[int] = set()
        self._due_s = 0.0
        self._closing = False
        self._busy = False
        self._commands = 0
        self._superseded = 0
        self._expired = 0
        self._sends = 0
        self._failed = 0
        self._last_error: str | None = None
        self._logged_at = 0.0
        self._thread = threading.Thread(
            target=self._run, name=f"agrivln-sink-{self.name}", daemon=True
        )
        self._thread.start()

    def send(self, command: Command) -> None:
        """Queue a new command; an undelivered older one is superseded (unless every command
        is kept). It becomes the command repeated at each tick."""
        with self._cond:
            if self._pending and not self.keeps_every_command:
                self._superseded += len(self._pending)
                self._pending.clear()
            self._pending.append(command)
            self._commands += 1
            self._current = command
            self._current_delivered = False
            self._cond.notify_all()

    def _next(self) -> Command | None:
        """The next command to send, waiting for its time (lock held); ``None``: finish."""
        while True:
            now = time.monotonic()
            while self._pending and self._pending[0].expired(now):
                self._pending.popleft()  # its evidence ran out before it could go
                self._expired += 1
            if self._pending:
                return self._pending.popleft()
            current = self._current
            if current is not None and current.expired(now):
                current = None  # a motion past its evidence is never sent again
            owed = current is not None and not self._current_delivered
            if self._closing and not owed:
                return None
            if current is not None and now >= self._due_s and (owed or self._period_s):
                return current
            wait = self._due_s - now if current is not None and (owed or self._period_s) else None
            if current is not None and current.expires_monotonic_s is not None:
                left = current.expires_monotonic_s - now
                wait = left if wait is None else min(wait, left)
            self._cond.wait(None if wait is None else max(wait, 0.0))

    def _run(self) -> None:
        connected = False
        while True:
            with self._cond:
                command = self._next()
                if command is None:
                    break
                self._busy = True
                self._sends += 1
            ok = False
            try:
                if not connected:
                    self._connect()
                    connected = True
                self._deliver(command)
                ok = True
            except Exception as exc:
                self._failed_send(exc)
                if connected:
                    self._safe_disconnect()
                connected = False
            finally:
                with self._cond:
                    self._busy = False
                    now = time.monotonic()
                    if ok:
                        self._delivered_seqs.add(command.seq)
                        if self._current is not None and command.seq == self._current.seq:
                            self._current_delivered = True
                        self._due_s = now + self._period_s
                    else:
                        self._failed += 1
                        self._due_s = now + (self._period_s or RETRY_S)
                    self._cond.notify_all()
        if connected:
            self._safe_disconnect()

    def _failed_send(self, exc: Exception) -> None:
        self._last_error = error_sentence(exc, limit=500)
        now = time.monotonic()
        if now - self._logged_at > 1.0:
            self._logged_at = now
            print(f"live: {self.name} sink: delivery failed ({self._last_error})", file=self._log)

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until nothing is pending and the current command got through at least once;
        whether that happened within ``timeout_s``."""
        end = time.monotonic() + timeout_s
        with self._cond:
            while self._pending or self._busy or self._owed():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def _owed(self) -> bool:
        current = self._current
        return (
            current is not None
            and not self._current_delivered
            and not current.expired(time.monotonic())
        )

    def close(self, timeout_s: float | None = None) -> None:
        """Deliver the pending and the current command (retrying for at most ``timeout_s``,
        by default the sink's ``final_stop_s``), then stop the thread and disconnect."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout=self.final_stop_s if timeout_s is None else timeout_s)
        if self._thread.is_alive():
            with self._cond:  # give up: the thread ends at its next wake-up
                self._pending.clear()
                self._current = None
                self._cond.notify_all()

    def report(self) -> SinkReport:
        """What it did with the commands so far."""
        with self._cond:
            final = self._current
            return SinkReport(
                sink=self.name,
                commands=self._commands,
                delivered=len(self._delivered_seqs),
                superseded=self._superseded,
                expired=self._expired,
                sends=self._sends,
                failed=self._failed,
                final_delivered=final is not None and final.seq in self._delivered_seqs,
                last_error=self._last_error,
            )

    def _safe_disconnect(self) -> None:
        # A broken connection may fail to close; there is nothing to keep.
        with contextlib.suppress(Exception):
            self._disconnect()

    def _connect(self) -> None:  # pragma: no cover - overridden
        """Open the connection (called before the first delivery and after a failure)."""

    def _deliver(self, command: Command) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _disconnect(self) -> None:  # pragma: no cover - overridden
        """Close the connection."""


def command_json(command: Command) -> str:
    """The command as one line of JSON (no newline)."""
    return json.dumps(command.to_record(), ensure_ascii=False, separators=(",", ":"))


class JsonlSink(ThreadedSink):
    """One JSON object per line, on standard output or appended to a file.

    Args:
        path: the file; ``None`` for standard output.
    """

    keeps_every_command = True

    def __init__(
        self,
        path: str | None = None,
        log: IO[str] | None = None,
        command_hz: float = DEFAULT_COMMAND_HZ,
        final_stop_s: float = DEFAULT_FINAL_STOP_S,
    ) -> None:
        self.path = path
        self.name = f"jsonl:{path}" if path else "jsonl"
        self._stream: IO[str] | None = None
        super().__init__(log, command_hz, final_stop_s)

    def _connect(self) -> None:
        self._stream = open(self.path, "a", encoding="utf-8") if self.path else sys.stdout  # noqa: SIM115

    def _deliver(self, command: Command) -> None:
        assert self._stream is not None
        self._stream.write(command_json(command) + "\n")
        self._stream.flush()

    def _disconnect(self) -> None:
        if self.path and self._stream is not None:
            self._stream.close()
        self._stream = None


class HttpSink(ThreadedSink):
    """Each command POSTed as ``application/json`` to a robot controller's URL.

    Args:
        url: ``http://HOST:PORT/PATH`` or ``https://...``.
        timeout_s: per-request timeout.
    """

    def __init__(
        self,
        url: str,
        timeout_s: float = 2.0,
        log: IO[str] | None = None,
        command_hz: float = DEFAULT_COMMAND_HZ,
        final_stop_s: float = DEFAULT_FINAL_STOP_S,
    ) -> None:
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise SinkError(f"--sink {redact_url(url)!r}: an HTTP sink is http://HOST:PORT/PATH")
        self.url = url
        self.name = redact_url(url)  # what is printed and recorded: no credential
        self._parts = parts
        self._timeout_s = timeout_s
        self._conn: http.client.HTTPConnection | None = None
        super().__init__(log, command_hz, final_stop_s)

    def _connect(self) -> None:
        cls = (
            http.client.HTTPSConnection
            if self._parts.scheme == "https"
            else http.client.HTTPConnection
        )
        self._conn = cls(self._parts.hostname or "", self._parts.port, timeout=self._timeout_s)
        self._conn.connect()
        import socket

        if self._conn.sock is not None:
            # Nagle's algorithm would hold a small command back for a delayed ACK.
            self._conn.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _deliver(self, command: Command) -> None:
        assert self._conn is not None
        body = command_json(command).encode("utf-8")
        path = self._parts.path or "/"
        if self._parts.query:
            path += "?" + self._parts.query
        self._conn.request("POST", path, body=body, headers={"Content-Type": "application/json"})
        response = self._conn.getresponse()
        response.read()
        if response.status >= 300:
            raise SinkError(f"{self.name} answered HTTP {response.status}")

    def _disconnect(self) -> None:
        if self._conn is not None:
            self._conn.close()
        self._conn = None


class WebSocketSink(ThreadedSink):
    """Each command sent as a JSON text message on a WebSocket (``websockets`` library).

    Args:
        url: ``ws://HOST:PORT/PATH`` or ``wss://...``.
    """

    def __init__(
        self,
        url: str,
        timeout_s: float = 5.0,
        log: IO[str] | None = None,
        command_hz: float = DEFAULT_COMMAND_HZ,
        final_stop_s: float = DEFAULT_FINAL_STOP_S,
    ) -> None:
        try:
            from websockets.sync.client import connect  # noqa: F401
        except ImportError:
            raise missing_extra("websockets", f"--sink {redact_url(url)}") from None
        self.url = url
        self.name = redact_url(url)  # what is printed and recorded: no credential
        self._timeout_s = timeout_s
        self._ws: Any = None
        super().__init__(log, command_hz, final_stop_s)

    def _connect(self) -> None:
        from websockets.sync.client import connect

        self._stack = contextlib.ExitStack()
        self._ws = self._stack.enter_context(
            connect(self.url, open_timeout=self._timeout_s, compression=None)
        )

    def _deliver(self, command: Command) -> None:
        assert self._ws is not None
        self._ws.send(command_json(command))

    def _disconnect(self) -> None:
        if self._ws is not None:
            self._stack.close()
        self._ws = None


def make_sink(text: str, options: LiveOptions, log: IO[str]) -> CommandSink:
    """The sink ``--sink`` names (see `agrivln.live._sinks`).

    Raises:
        SinkError: an unknown spelling, or a missing optional package.
    """
    hz, final = options.command_hz, options.final_stop_s
    if text == "jsonl":
        return JsonlSink(None, log, command_hz=hz, final_stop_s=final)
    if text.startswith("jsonl:"):
        path = text.partition(":")[2]
        if not path:
            raise SinkError("--sink jsonl:PATH needs a file path after the colon")
        _check_jsonl_path(text, Path(path))
        return JsonlSink(path, log, command_hz=hz, final_stop_s=final)
    if text.startswith(("http://", "https://")):
        return HttpSink(text, log=log, command_hz=hz, final_stop_s=final)
    if text.startswith(("ws://", "wss://")):
        return WebSocketSink(text, log=log, command_hz=hz, final_stop_s=final)
    if text == "ros2" or text.startswith("ros2:"):
        from agrivln.live._ros2 import DEFAULT_TOPIC, ZenohTwistSink

        topic = text.partition(":")[2] or DEFAULT_TOPIC
        return ZenohTwistSink(
            topic,
            domain_id=options.ros_domain_id,
            connect=options.zenoh_connect,
            log=log,
            command_hz=hz,
            final_stop_s=final,
        )
    raise SinkError(
        f"--sink {text!r}: use jsonl, jsonl:PATH, http://HOST:PORT/PATH, ws://HOST:PORT/PATH, "
        "ros2 or ros2:/TOPIC"
    )


def _check_jsonl_path(text: str, path: Path) -> None:
    """Refuse, before the run, a ``jsonl:PATH`` whose folder is missing or that is a folder
    (a file that fails later, such as ``/dev/full``, fails the run at its end)."""
    if path.is_dir():
        raise SinkError(f"--sink {text}: {path} is a folder; name a file to append to")
    if not path.parent.is_dir():
        raise SinkError(
            f"--sink {text}: the folder {path.parent} does not exist; create it or name "
            "another file"
        )

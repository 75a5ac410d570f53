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
  (:mod:`agrivln.live._ros2`).

Every sink delivers from its own thread, so a slow network never holds up the loop or the
watchdog. When commands arrive faster than a network sink can deliver them, only the newest
one is sent and the older ones are counted as superseded: a robot must act on the latest
command, and a stop must never wait behind stale motion. The JSON-lines sink writes locally
and keeps every command (one line per command, in order), since its reader is a program that
expects the whole stream.
"""

from __future__ import annotations

import collections
import contextlib
import http.client
import json
import sys
import threading
import time
from typing import IO, Any, Protocol, runtime_checkable
from urllib.parse import urlsplit

from agrivln.live._commands import Command

__all__ = [
    "CommandSink",
    "HttpSink",
    "JsonlSink",
    "SinkError",
    "ThreadedSink",
    "WebSocketSink",
    "missing_extra",
]


class SinkError(RuntimeError):
    """A sink that cannot be used; the message says what to fix."""


def missing_extra(module: str, what: str) -> SinkError:
    """The error for an optional dependency of the ``live`` extra that is not installed."""
    return SinkError(f"{what} needs the Python package {module!r}: pip install 'agrivln[live]'")


@runtime_checkable
class CommandSink(Protocol):
    """Something that takes commands (a robot, a file, a topic)."""

    name: str
    """What it is, for logs and records."""

    def send(self, command: Command) -> None:
        """Take one command; never blocks on the network."""
        ...

    def close(self) -> None:
        """Deliver what is pending (at most a few seconds) and let go of the connection."""
        ...


class ThreadedSink:
    """A sink that delivers the newest pending command from its own thread.

    Subclasses implement :meth:`_connect`, :meth:`_deliver` and :meth:`_disconnect`; a
    delivery error is counted, logged (at most once a second) and the connection is made
    again for the next command.

    Attributes:
        delivered: commands delivered.
        superseded: commands replaced by a newer one before they could be delivered.
        errors: deliveries that failed.
    """

    name = "sink"
    keeps_every_command = False
    """Deliver every command in order instead of only the newest pending one."""

    def __init__(self, log: IO[str] | None = None) -> None:
        self._log = log or sys.stderr
        self._cond = threading.Condition()
        self._pending: collections.deque[Command] = collections.deque()
        self._closing = False
        self._busy = False
        self.delivered = 0
        self.superseded = 0
        self.errors = 0
        self.last_error: str | None = None
        self._logged_at = 0.0
        self._thread = threading.Thread(
            target=self._run, name=f"agrivln-sink-{self.name}", daemon=True
        )
        self._thread.start()

    def send(self, command: Command) -> None:
        """Queue ``command``; an undelivered older one is superseded (unless every command is kept)."""
        with self._cond:
            if self._pending and not self.keeps_every_command:
                self.superseded += len(self._pending)
                self._pending.clear()
            self._pending.append(command)
            self._cond.notify()

    def _run(self) -> None:
        connected = False
        while True:
            with self._cond:
                while not self._pending and not self._closing:
                    self._cond.wait()
                if not self._pending:
                    break
                command = self._pending.popleft()
                self._busy = True
            try:
                if not connected:
                    self._connect()
                    connected = True
                self._deliver(command)
                self.delivered += 1
            except Exception as exc:
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                now = time.monotonic()
                if now - self._logged_at > 1.0:
                    self._logged_at = now
                    print(
                        f"live: {self.name} sink: delivery failed ({self.last_error})",
                        file=self._log,
                    )
                if connected:
                    self._safe_disconnect()
                connected = False
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
        if connected:
            self._safe_disconnect()

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until nothing is pending; whether that happened within ``timeout_s``."""
        end = time.monotonic() + timeout_s
        with self._cond:
            while self._pending or self._busy:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def close(self, timeout_s: float = 5.0) -> None:
        """Deliver the pending command, then stop the thread and disconnect."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout=timeout_s)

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

    def stats(self) -> dict[str, object]:
        """Delivery counts, for the record."""
        return {
            "sink": self.name,
            "delivered": self.delivered,
            "superseded": self.superseded,
            "errors": self.errors,
            "last_error": self.last_error,
        }


def command_json(command: Command) -> str:
    """The command as one line of JSON (no newline)."""
    return json.dumps(command.to_record(), ensure_ascii=False, separators=(",", ":"))


class JsonlSink(ThreadedSink):
    """One JSON object per line, on standard output or appended to a file.

    Args:
        path: the file; ``None`` for standard output.
    """

    keeps_every_command = True

    def __init__(self, path: str | None = None, log: IO[str] | None = None) -> None:
        self.path = path
        self.name = f"jsonl:{path}" if path else "jsonl"
        self._stream: IO[str] | None = None
        super().__init__(log)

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

    def __init__(self, url: str, timeout_s: float = 2.0, log: IO[str] | None = None) -> None:
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise SinkError(f"--sink {url!r}: an HTTP sink is http://HOST:PORT/PATH")
        self.url = url
        self.name = url
        self._parts = parts
        self._timeout_s = timeout_s
        self._conn: http.client.HTTPConnection | None = None
        super().__init__(log)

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
            raise SinkError(f"{self.url} answered HTTP {response.status}")

    def _disconnect(self) -> None:
        if self._conn is not None:
            self._conn.close()
        self._conn = None


class WebSocketSink(ThreadedSink):
    """Each command sent as a JSON text message on a WebSocket (``websockets`` library).

    Args:
        url: ``ws://HOST:PORT/PATH`` or ``wss://...``.
    """

    def __init__(self, url: str, timeout_s: float = 5.0, log: IO[str] | None = None) -> None:
        try:
            from websockets.sync.client import connect  # noqa: F401
        except ImportError:
            raise missing_extra("websockets", f"--sink {url}") from None
        self.url = url
        self.name = url
        self._timeout_s = timeout_s
        self._ws: Any = None
        super().__init__(log)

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

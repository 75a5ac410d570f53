"""Helpers of the live-loop tests: a chat model with a delay per call, video files, servers."""

from __future__ import annotations

import asyncio
import itertools
import json
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Self

from agrivln.live import LiveOptions
from agrivln.models import ChatReply, GenerationConfig, Message, Usage


def step_reply(action: str) -> str:
    """A decision reply every agent reads."""
    return f"<thought>looking</thought><action>{action}</action>"


class TimedModel:
    """A real in-process chat model: reply i is ``replies[i]`` after ``delays_s[i]`` seconds
    (the last entries repeat once the lists are used up); ``errors`` holds the call numbers
    (from 0) that raise instead of answering."""

    def __init__(
        self, replies: Sequence[str], delays_s: Sequence[float] = (0.0,), errors=()
    ) -> None:
        self.name = "timed"
        self.replies = list(replies)
        self.delays_s = list(delays_s)
        self.errors = set(errors)
        self.calls = 0

    async def chat(self, messages: list[Message], *, config: GenerationConfig | None = None):
        i = self.calls
        self.calls += 1
        await asyncio.sleep(self.delays_s[min(i, len(self.delays_s) - 1)])
        if i in self.errors:
            raise ConnectionError(f"model call {i} failed")
        text = self.replies[min(i, len(self.replies) - 1)]
        return ChatReply(
            text=text, finish_reason="stop", usage=Usage(), latency_s=0.0, model="timed"
        )


def video_options(folder: Path, **kw) -> LiveOptions:
    """A live run from a 10 fps video file of 60 frames in ``folder`` into ``out.jsonl`` (a
    JSON-lines sink), recorded to ``rec``, at 160x90, without signal handlers; ``kw`` replaces
    or adds any setting."""
    video = write_video(folder / "cam.mp4", frames=60, fps=10.0)
    fields = dict(
        source=str(video),
        method="vlm",
        sink=f"jsonl:{folder / 'out.jsonl'}",
        record=folder / "rec",
        instruction="walk ahead",
        frame_size="160x90",
        handle_signals=False,
    )
    return LiveOptions(**{**fields, **kw})


def write_video(path: Path, frames: int = 30, fps: float = 10.0, size=(160, 90)) -> Path:
    """An MP4 file of ``frames`` frames (a moving bar) written with OpenCV."""
    import cv2
    import numpy as np

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for i in range(frames):
        image = np.full((size[1], size[0], 3), (40, 150, 60), dtype=np.uint8)
        x = (i * 5) % size[0]
        image[:, x : x + 8] = (250, 250, 250)
        writer.write(image)
    writer.release()
    return path


@dataclass(frozen=True)
class Arrival:
    """One request a :class:`CommandServer` got: when (both clocks), what, and its answer."""

    monotonic_s: float
    unix_s: float
    command: dict
    outcome: str


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"

    def setup(self) -> None:
        super().setup()
        # Without TCP_NODELAY, Nagle's algorithm delays small answers by ~40 ms.
        self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def do_POST(self) -> None:
        server = self.server
        length = int(self.headers.get("Content-Length", "0"))
        command = json.loads(self.rfile.read(length))
        with server.lock:  # type: ignore[attr-defined]
            index = len(server.log)  # type: ignore[attr-defined]
            policy = server.policy  # type: ignore[attr-defined]
            outcome = policy(index, command) if policy is not None else "ok"
            server.log.append(Arrival(time.monotonic(), time.time(), command, outcome))  # type: ignore[attr-defined]
        if outcome == "drop":  # hang up without an answer
            self.close_connection = True
            return
        if outcome == "stall":  # answer long after the client gave up
            time.sleep(server.stall_s)  # type: ignore[attr-defined]
            self.close_connection = True
            return
        if outcome == "refuse":
            self.send_response(503)
        else:
            server.received.append(command)  # type: ignore[attr-defined]
            self.send_response(204)
        self.send_header("Content-Length", "0")
        self.end_headers()

    def log_message(self, *args) -> None:
        pass


class _LocalHttpServer:
    """A ``ThreadingHTTPServer`` on 127.0.0.1 (a free port) with ``handler``, serving from a
    daemon thread while the ``with`` block runs; ``url`` ends in ``path``."""

    def __init__(self, handler: type[BaseHTTPRequestHandler], path: str) -> None:
        self.server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}{path}"
        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.shutdown()
        self.server.server_close()


Policy = Callable[[int, dict], str]
"""How a :class:`CommandServer` answers request ``i`` carrying ``command``: ``"ok"`` (204),
``"refuse"`` (503), ``"drop"`` (hang up, no answer) or ``"stall"`` (no answer for
``stall_s``, then hang up)."""


class CommandServer(_LocalHttpServer):
    """An HTTP server on 127.0.0.1 that keeps every JSON body POSTed to it (``received``: the
    ones it accepted) and logs every request with its arrival time (``log``).

    Args:
        policy: how to answer each request (every one is accepted when ``None``).
        stall_s: how long a ``"stall"`` answer waits.
        refuse: without a policy, answer HTTP 503 to the first ``refuse`` requests (a
            controller that is not ready yet); they are kept in ``refused``.
    """

    def __init__(
        self, policy: Policy | None = None, stall_s: float = 5.0, refuse: int = 0
    ) -> None:
        if policy is None and refuse:
            policy = lambda i, command: "refuse" if i < refuse else "ok"  # noqa: E731
        super().__init__(_Handler, "/cmd")
        self.server.daemon_threads = True
        self.server.received = []  # type: ignore[attr-defined]
        self.server.log = []  # type: ignore[attr-defined]
        self.server.lock = threading.Lock()  # type: ignore[attr-defined]
        self.server.policy = policy  # type: ignore[attr-defined]
        self.server.stall_s = stall_s  # type: ignore[attr-defined]

    @property
    def received(self) -> list[dict]:
        return self.server.received  # type: ignore[attr-defined]

    @property
    def log(self) -> list[Arrival]:
        return self.server.log  # type: ignore[attr-defined]

    @property
    def refused(self) -> list[dict]:
        """The commands answered HTTP 503, in order."""
        return [a.command for a in self.log if a.outcome == "refuse"]


def refuse_first_budget_stop() -> tuple[Policy, list[int]]:
    """A receiver's policy that answers HTTP 503 to the first budget stop only, and the list
    that gets the number of that request."""
    refused: list[int] = []

    def policy(i: int, command: dict) -> str:
        if command["cause"] == "budget" and not refused:
            refused.append(i)
            return "refuse"
        return "ok"

    return policy, refused


def gaps_s(times: Sequence[float]) -> list[float]:
    """The time between each two consecutive arrivals."""
    return [b - a for a, b in itertools.pairwise(times)]


class WebSocketServer:
    """A WebSocket server on 127.0.0.1 (``websockets``) that keeps every text message."""

    def __init__(self) -> None:
        from websockets.sync.server import serve

        self.received: list[dict] = []

        def handler(connection) -> None:
            connection.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            for message in connection:
                self.received.append(json.loads(message))

        self.server = serve(handler, "127.0.0.1", 0, compression=None)
        self.url = f"ws://127.0.0.1:{self.server.socket.getsockname()[1]}/cmd"
        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> WebSocketServer:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.shutdown()


def read_jsonl(path: Path) -> list[dict]:
    """Every JSON line of a file."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def distinct(commands: Sequence[dict]) -> list[dict]:
    """The commands of a stream without its repeats (the first of each ``seq``), in order."""
    seen: set[int] = set()
    out = []
    for command in commands:
        if command["seq"] not in seen:
            seen.add(command["seq"])
            out.append(command)
    return out


class _MjpegHandler(BaseHTTPRequestHandler):
    """Serves ``multipart/x-mixed-replace`` JPEG frames at 10 per second, as IP cameras do."""

    def setup(self) -> None:
        super().setup()
        self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def do_GET(self) -> None:
        import time

        import cv2
        import numpy as np

        self.send_response(200)
        self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
        self.end_headers()
        i = 0
        try:
            while not self.server.stopping.is_set():  # type: ignore[attr-defined]
                if self.server.paused.is_set():  # type: ignore[attr-defined]
                    time.sleep(0.02)  # a stalled camera: the connection stays open, silent
                    continue
                image = np.full((90, 160, 3), (i * 7) % 255, dtype=np.uint8)
                _ok, jpeg = cv2.imencode(".jpg", image)
                data = jpeg.tobytes()
                self.wfile.write(
                    b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: "
                    + str(len(data)).encode()
                    + b"\r\n\r\n"
                    + data
                    + b"\r\n"
                )
                self.wfile.flush()
                i += 1
                time.sleep(0.1)
        except (BrokenPipeError, ConnectionResetError):
            pass

    def log_message(self, *args) -> None:
        pass


class MjpegServer(_LocalHttpServer):
    """An MJPEG-over-HTTP camera on 127.0.0.1 (``url`` is its stream)."""

    def __init__(self) -> None:
        super().__init__(_MjpegHandler, "/stream.mjpg")
        self.server.daemon_threads = True
        self.server.stopping = threading.Event()  # type: ignore[attr-defined]
        self.server.paused = threading.Event()  # type: ignore[attr-defined]
        self.paused = self.server.paused  # type: ignore[attr-defined]

    def __exit__(self, *exc) -> None:
        self.server.stopping.set()  # type: ignore[attr-defined]
        super().__exit__(*exc)

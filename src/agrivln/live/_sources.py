"""Frame sources: where the camera images come from, newest frame only.

Every source runs a reader thread that puts each frame into a [`LatestFrame`][] slot. The
slot keeps only the newest frame: a frame that is replaced before the loop took it is
dropped and counted, never queued, so a decision is always made on the freshest image.

``--source`` spellings (see `agrivln.live._setup.make_source`):

- ``camera:N``: the OpenCV camera with index N (``/dev/videoN`` on Linux);
- ``rtsp://...``, ``http://...``, ``https://...``: a network stream OpenCV can open (RTSP,
  an MJPEG-over-HTTP camera);
- ``file:PATH`` or a plain path to a video file: played at its real speed (its frame rate),
  ending at its end;
- ``world:SCENE[:SEED]``: the synthetic world as the robot (`agrivln.live._world`).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from agrivln._bounded import check_regular_file

__all__ = ["Frame", "FrameSource", "LatestFrame", "OpenCVSource", "SourceError"]


class SourceError(RuntimeError):
    """A source that cannot be opened; the message names it and says what to check."""


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera image.

    Attributes:
        jpeg: the image, JPEG-encoded.
        captured_s: when it was captured, on the ``time.monotonic()`` clock.
        index: its number among the frames the source produced, from 0.
    """

    jpeg: bytes
    captured_s: float
    index: int


class LatestFrame:
    """A one-frame slot shared by a reader thread and the loop (thread-safe).

    Attributes:
        produced: frames put in so far.
        dropped: frames replaced before anyone took them (stale frames, dropped).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._frame: Frame | None = None
        self._taken = True
        self.produced = 0
        self.dropped = 0

    def put(self, jpeg: bytes, captured_s: float | None = None) -> Frame:
        """Store a new frame, dropping the previous one if it was never taken."""
        with self._lock:
            frame = Frame(
                jpeg, time.monotonic() if captured_s is None else captured_s, self.produced
            )
            if not self._taken:
                self.dropped += 1
            self._frame, self._taken = frame, False
            self.produced += 1
            return frame

    def take(self) -> Frame | None:
        """The newest frame (``None`` before the first); marks it taken."""
        with self._lock:
            self._taken = True
            return self._frame

    def wait_first(self, timeout_s: float) -> Frame | None:
        """Wait up to ``timeout_s`` for the first frame; ``None`` when none came."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self._lock:
                if self._frame is not None:
                    return self._frame
            time.sleep(0.01)
        return None


@runtime_checkable
class FrameSource(Protocol):
    """What the loop needs of a source."""

    description: str
    """What it is, for logs and records (``camera:0``, ``world:farm:3``, a file name)."""
    frames: LatestFrame
    """The slot its reader thread fills."""

    def start(self) -> None:
        """Start the reader thread, which opens the device (frames begin to arrive); a source
        that may take long to open (a stream that does not answer) opens in that thread, so
        that the caller is never held: it then ends, with `error` saying why.

        Raises:
            SourceError: when it cannot be opened and says so at once.
        """
        ...

    @property
    def ended(self) -> bool:
        """Whether the source has stopped for good (the end of a file; a camera that closed;
        one that could not open)."""
        ...

    @property
    def error(self) -> str | None:
        """Why the source ended, when it failed (a sentence naming it); ``None`` otherwise."""
        ...

    def close(self) -> None:
        """Stop the reader thread and free the device."""
        ...


class OpenCVSource:
    """A camera, network stream or video file, read with OpenCV in a thread.

    Args:
        target: a camera index (``int``), a stream URL or a video file path.
        size: ``(width, height)`` every frame is resized to (the agents' frames are 640x360).
        real_speed: pace a file at its frame rate (a camera or stream paces itself).
        jpeg_quality: JPEG quality of the encoded frames.
        reconnect_s: after a camera or stream fails, wait this long and open it again; the
            loop meanwhile sees no fresh frame and its watchdog stops the robot.
    """

    def __init__(
        self,
        target: int | str,
        *,
        size: tuple[int, int] = (640, 360),
        real_speed: bool | None = None,
        jpeg_quality: int = 90,
        reconnect_s: float = 1.0,
    ) -> None:
        # OpenCV is loaded here, before the robot is first commanded: its import holds the
        # interpreter for a few hundred milliseconds, a gap in the command stream if it came
        # with the reader thread.
        import cv2  # noqa: F401

        self.target = target
        self.is_file = isinstance(target, str) and "://" not in target
        if self.is_file:
            try:
                check_regular_file(Path(str(target)), what="--source")
            except FileNotFoundError:
                raise SourceError(f"--source {target}: no such video file") from None
            except OSError as exc:  # a FIFO or a device would block OpenCV's open
                raise SourceError(str(exc)) from None
        self.description = f"camera:{target}" if isinstance(target, int) else str(target)
        self.size = size
        self.real_speed = self.is_file if real_speed is None else real_speed
        self.jpeg_quality = jpeg_quality
        self.reconnect_s = reconnect_s
        self.frames = LatestFrame()
        self.read_errors = 0
        self._stop = threading.Event()
        self._ended = threading.Event()
        self._error: str | None = None
        self._thread: threading.Thread | None = None
        self._capture: Any = None  # opened and released by the reader thread

    def _open(self) -> Any:
        import cv2

        capture = cv2.VideoCapture(self.target)
        if not capture.isOpened():
            capture.release()
            hint = (
                "check the index and that the camera is free"
                if isinstance(self.target, int)
                else "check the URL (rtsp://, or an MJPEG http:// URL) and the network"
                if not self.is_file
                else "check that OpenCV can decode it (mp4, avi, mov)"
            )
            raise SourceError(f"--source {self.description}: OpenCV cannot open it ({hint})")
        return capture

    @property
    def ended(self) -> bool:
        """Whether a file reached its end, or the source could not open."""
        return self._ended.is_set()

    @property
    def error(self) -> str | None:
        """Why it could not open (OpenCV's open failed), else ``None``."""
        return self._error

    def start(self) -> None:
        """Start the reader thread, which opens the camera, stream or file and reads frames.

        OpenCV's open of a stream that does not answer blocks for up to 30 s (its FFmpeg
        timeout); in the reader thread it holds up no one, so Ctrl-C still ends the run at
        once. A failure to open ends the source (`ended`, `error`).
        """
        self._thread = threading.Thread(target=self._run, name="agrivln-live-camera", daemon=True)
        self._thread.start()

    def _encode(self, bgr: Any) -> bytes:
        import cv2

        if (bgr.shape[1], bgr.shape[0]) != self.size:
            bgr = cv2.resize(bgr, self.size, interpolation=cv2.INTER_AREA)
        ok, buffer = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise SourceError(f"{self.description}: a frame could not be encoded as JPEG")
        return buffer.tobytes()

    def _run(self) -> None:
        try:
            self._capture = self._open()
        except SourceError as exc:
            self._error = str(exc)
            self._ended.set()
            return
        try:
            self._read()
        finally:
            self._capture.release()

    def _read(self) -> None:
        import cv2

        fps = self._capture.get(cv2.CAP_PROP_FPS) or 0.0
        period = 1.0 / fps if self.real_speed and fps > 0 else 0.0
        begin = time.monotonic()
        count = 0
        while not self._stop.is_set():
            ok, bgr = self._capture.read()
            if not ok or bgr is None:
                if self.is_file:
                    self._ended.set()
                    return
                self.read_errors += 1
                self._capture.release()
                if self._stop.wait(self.reconnect_s):
                    return
                try:
                    self._capture = self._open()
                except SourceError:
                    continue
                continue
            if period:
                # A file plays at its real speed: frame i is shown at begin + i / fps.
                delay = begin + count * period - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    return
            count += 1
            self.frames.put(self._encode(bgr))

    def close(self) -> None:
        """Stop the thread, which releases the capture (at once, or when an open or a read
        that holds it up returns)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

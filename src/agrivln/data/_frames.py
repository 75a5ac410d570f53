"""Frame sources: a ``frames/`` folder of A2A-named JPEGs, or the episode's video.

Nothing is read or decoded until a frame is asked for. A video is decoded with OpenCV at the
0.2 s times of the benchmark: for a time t the frame whose timestamp (index / fps) is nearest
to t is taken, resized to the configured size and JPEG-encoded.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
import threading
from collections import OrderedDict
from pathlib import Path
from typing import TYPE_CHECKING

from agrivln._bounded import (
    FileKindError,
    FileTooLargeError,
    read_bytes_bounded,
    read_bytes_cached,
)
from agrivln._limits import MAX_FRAME_BYTES, MAX_IMAGE_PIXELS

try:  # POSIX; elsewhere no read is made at once (no RWF_NOWAIT either)
    import resource
except ImportError:  # pragma: no cover - Windows
    resource = None  # type: ignore[assignment]
from agrivln._time import STEP_MS, frame_name
from agrivln.data._jpeg import jpeg_size

if TYPE_CHECKING:
    import cv2
    import numpy as np

VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".avi", ".mov")
"""File endings of the episode videos that are recognised (any case)."""

DEFAULT_FRAME_SIZE: tuple[int, int] = (640, 360)
"""(width, height) of the frames A2A ships."""


def _thread_disk_reads() -> int:
    """How many times the file system read from the disk for this thread (``ru_inblock``):
    a lookup that found its inode in the cache reads none. Neither a busy box (the scheduler
    setting the thread aside) nor a wait for the GIL counts here."""
    return resource.getrusage(_RUSAGE_THREAD).ru_inblock if _RUSAGE_THREAD is not None else 0


_RUSAGE_THREAD: int | None = getattr(resource, "RUSAGE_THREAD", None) if resource else None

MAX_OPEN_VIDEOS = 16
"""At most this many video files are kept open at once across all [`VideoFrames`][]; the
least recently used one is closed (and reopened when asked again). A dataset of 1,560 video
episodes thus never holds 1,560 decoders."""

_OPEN_LOCK = threading.Lock()
_OPEN: OrderedDict[int, VideoFrames] = OrderedDict()


def _touch_open(source: VideoFrames) -> list[VideoFrames]:
    """Mark ``source`` as recently used; return the sources to close to stay within the bound."""
    with _OPEN_LOCK:
        _OPEN[id(source)] = source
        _OPEN.move_to_end(id(source))
        extra = len(_OPEN) - MAX_OPEN_VIDEOS
        return [v for v in list(_OPEN.values())[: max(0, extra)] if v is not source]


def _forget_open(source: VideoFrames) -> None:
    with _OPEN_LOCK:
        _OPEN.pop(id(source), None)


def open_video_count() -> int:
    """How many [`VideoFrames`][] hold an open file now."""
    with _OPEN_LOCK:
        return len(_OPEN)


def frame_file_problem(path: Path) -> str | None:
    """Why the frame file ``path`` cannot be read, judged from ``stat`` alone, or ``None``.

    Never opens the file (a named pipe would block): a pipe, a device, a socket or a folder,
    and a file over `MAX_FRAME_BYTES`, are refused.
    """
    import os
    import stat

    from agrivln._bounded import describe_kind

    try:
        info = os.stat(path)
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if not stat.S_ISREG(info.st_mode):
        return f"is {describe_kind(info.st_mode)}, not a regular file"
    if info.st_size > MAX_FRAME_BYTES:
        return f"is {info.st_size:,} bytes, over the limit of {MAX_FRAME_BYTES:,} bytes"
    return None


def find_video(folder: Path) -> Path | None:
    """The first video file (by name) directly inside ``folder``, or ``None``."""
    try:
        videos = sorted(
            p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES
        )
    except OSError:
        return None
    return videos[0] if videos else None


class FrameError(OSError):
    """A frame that cannot be handed out: not a regular file, too large, or a header that
    claims more pixels than `MAX_IMAGE_PIXELS`. The message names the
    file and the fix."""


def header_problem(data: bytes) -> str | None:
    """Why the image header of ``data`` is refused before decoding, or ``None``.

    Only the header is read (nothing is decoded): an image whose header claims more than
    `MAX_IMAGE_PIXELS` pixels is refused, whatever its file size.
    Bytes that are not an image at all are not judged here (`decode_check` does).
    """
    size = jpeg_size(data)  # a JPEG's frame header, read without PIL (most frames)
    if size is None:
        read = _pil_size(data)
        if isinstance(read, str) or read is None:
            return read
        size = read
    width, height = size
    if width * height > MAX_IMAGE_PIXELS:
        return (
            f"its header claims {width * height:,} pixels ({width}x{height}), over the limit "
            f"of {MAX_IMAGE_PIXELS:,}"
        )
    return None


def _pil_size(data: bytes) -> tuple[int, int] | str | None:
    """The size PIL reads from the header of ``data`` (not a JPEG whose markers lead to a
    frame header); the problem of a header past PIL's own bomb bound; ``None`` for bytes
    that are no image PIL knows."""
    import warnings

    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data)) as image:
                return image.size
    except Image.DecompressionBombError as exc:
        claimed = re.search(r"\((\d+) pixels\)", str(exc))
        count = f"{int(claimed.group(1)):,}" if claimed else "too many"
        return f"its header claims {count} pixels, over the limit of {MAX_IMAGE_PIXELS:,}"
    except Exception:  # not an image: decode_check says why
        return None


def decode_check(data: bytes) -> str | None:
    """``None`` when ``data`` decodes fully as an image, else the reason it does not."""
    from PIL import Image

    header = header_problem(data)
    if header is not None:
        return header
    try:
        with Image.open(io.BytesIO(data)) as image:
            image.load()
    except Exception as exc:  # PIL raises many kinds for a broken file
        # PIL names the in-memory buffer ("<_io.BytesIO object at 0x...>"): leave it out.
        text = re.sub(r"\s*<_io\.BytesIO object at 0x[0-9a-fA-F]+>", "", str(exc))
        return f"{type(exc).__name__}: {text}"
    return None


class FolderFrames:
    """Frames read from ``frames/frame_S'D.jpg`` files; bytes are read when asked for.

    Args:
        folder: the ``frames/`` folder of one episode.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self._names: frozenset[str] | None = None
        self._lock = threading.Lock()
        self._lookup_waited = False
        self._prefix = os.path.join(self.folder, "")

    def __reduce__(self) -> tuple[type, tuple[Path]]:
        # Sent to another process (a Ray worker) as its folder; the listing is read there.
        return (FolderFrames, (self.folder,))

    def path(self, time_ms: int) -> Path:
        """The file that holds the frame at ``time_ms``."""
        return self.folder / frame_name(time_ms)

    def _listing(self) -> frozenset[str]:
        with self._lock:
            if self._names is None:
                try:
                    self._names = frozenset(p.name for p in self.folder.iterdir())
                except OSError:
                    self._names = frozenset()
            return self._names

    def has(self, time_ms: int) -> bool:
        """Whether ``frames/`` holds a file for ``time_ms``."""
        if time_ms < 0 or time_ms % 100:
            return False
        return frame_name(time_ms) in self._listing()

    def jpeg(self, time_ms: int) -> bytes:
        """The bytes of the frame at ``time_ms``.

        The file must be a regular file (a symlink to one is fine) of at most
        `MAX_FRAME_BYTES`, whose image header claims at most
        `MAX_IMAGE_PIXELS` pixels.

        Raises:
            FileNotFoundError: when the file is missing (the message names it).
            FrameError: when it is not a regular file, too large, or claims too many pixels.
        """
        path = self.path(time_ms)
        try:
            data = read_bytes_bounded(path, MAX_FRAME_BYTES, what="frame")
        except FileNotFoundError:
            raise FileNotFoundError(
                f"frame {path} is missing (time {time_ms / 1000:.1f} s); "
                "run `agrivln data frames` to extract frames from the episode video"
            ) from None
        except (FileKindError, FileTooLargeError) as exc:
            raise FrameError(f"{exc}; replace it with the JPEG of the camera image") from None
        header = header_problem(data)
        if header is not None:
            raise FrameError(
                f"frame {path}: {header}; replace it with the camera image at its real size"
            )
        return data

    def jpeg_cached(self, time_ms: int) -> bytes | None:
        """The bytes of the frame at ``time_ms`` when they can be had without waiting for a
        disk (the page cache holds the whole file, `read_bytes_cached`), checked as
        [`jpeg`][] checks them; ``None`` otherwise, and for every frame [`jpeg`][] would
        refuse (it says why).

        A source for which such a read once made this thread read from the disk (the
        ``stat`` and ``open`` of a cold inode, which no flag keeps off the disk, or the kernel
        starting to read in a file the cache lacks) answers ``None`` from then on: its
        frames are not all in memory, so they are read where a wait does no harm.
        """
        if self._lookup_waited or time_ms < 0 or time_ms % 100:
            return None
        path = self._prefix + frame_name(time_ms)  # a str: no Path made per frame
        reads = _thread_disk_reads()
        data = read_bytes_cached(path, MAX_FRAME_BYTES)
        if _thread_disk_reads() != reads:
            self._lookup_waited = True
        if data is None or header_problem(data) is not None:
            return None
        return data

    def __repr__(self) -> str:
        return f"FolderFrames({str(self.folder)!r})"


class VideoFrames:
    """Frames decoded from a video file at the benchmark's 0.2 s times.

    Decoding runs forward through the file; the JPEGs of the 0.2 s times passed on the way are
    kept in a bounded cache (most recent ``cache_frames``), so a replay that asks for times in
    order decodes the video once. Asking for an earlier time that has left the cache reopens
    the file. Safe to share between threads (one lock per source).

    Args:
        path: the video file.
        size: (width, height) of the frames handed out.
        jpeg_quality: the JPEG quality (0 to 100).
        cache_frames: how many encoded frames to keep.
    """

    def __init__(
        self,
        path: Path,
        size: tuple[int, int] = DEFAULT_FRAME_SIZE,
        *,
        jpeg_quality: int = 90,
        cache_frames: int = 256,
    ) -> None:
        self.path = Path(path)
        self.size = size
        self.jpeg_quality = jpeg_quality
        self.cache_frames = cache_frames
        self._lock = threading.RLock()
        self._cache: OrderedDict[int, bytes] = OrderedDict()
        self._capture: cv2.VideoCapture | None = None
        self._next_index = 0  # index of the frame the open capture reads next
        self._meta: tuple[float, int] | None = None
        self._meta_error: str | None = None  # why the header could not be read (kept)

    # -- metadata ---------------------------------------------------------------------------

    def __reduce__(self) -> tuple[object, ...]:
        # Sent to another process (a Ray worker) as its settings; decoding starts afresh there.
        return (
            _video_frames,
            (self.path, self.size, self.jpeg_quality, self.cache_frames),
        )

    def _open(self) -> cv2.VideoCapture:
        import cv2

        capture = cv2.VideoCapture(str(self.path))
        if not capture.isOpened():
            capture.release()
            raise OSError(f"video {self.path} cannot be opened by OpenCV")
        return capture

    def _metadata(self) -> tuple[float, int]:
        """(fps, frame count), read from the header once."""
        import cv2

        with self._lock:
            if self._meta is None and self._meta_error is not None:
                # Failed before: say so again without reopening the file (OpenCV prints a
                # line of its own on every failed open).
                raise OSError(self._meta_error)
            if self._meta is None:
                try:
                    capture = self._open()
                except OSError as exc:
                    self._meta_error = str(exc)
                    raise
                try:
                    fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
                    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
                    if count <= 0:  # some containers do not say: count by reading
                        count = 0
                        while capture.grab():
                            count += 1
                finally:
                    capture.release()
                if fps <= 0 or not math.isfinite(fps):
                    self._meta_error = f"video {self.path} does not state its frame rate"
                    raise OSError(self._meta_error)
                self._meta = (fps, count)
            return self._meta

    @property
    def fps(self) -> float:
        """Frames per second, as the file states."""
        return self._metadata()[0]

    @property
    def frame_count(self) -> int:
        """Number of frames in the file."""
        return self._metadata()[1]

    @property
    def duration_ms(self) -> int:
        """Frame count / fps, in whole milliseconds (rounded down)."""
        fps, count = self._metadata()
        return math.floor(count * 1000 / fps)

    def grid_times_ms(self) -> list[int]:
        """Every 0.2 s time the video covers (0, 200, ... up to [`duration_ms`][])."""
        return list(range(0, self.duration_ms + 1, STEP_MS))

    def frame_index(self, time_ms: int) -> int:
        """Index of the frame whose timestamp (index / fps) is nearest to ``time_ms``."""
        fps, count = self._metadata()
        index = math.floor(time_ms * fps / 1000 + 0.5)
        return max(0, min(index, count - 1))

    def has(self, time_ms: int) -> bool:
        """Whether ``time_ms`` lies on the 0.2 s grid within the video's duration."""
        if time_ms < 0 or time_ms % STEP_MS:
            return False
        try:
            return self.frame_count > 0 and time_ms <= self.duration_ms
        except OSError:
            return False

    # -- decoding ---------------------------------------------------------------------------
    def _encode(self, frame: np.ndarray) -> bytes:
        import cv2

        if (frame.shape[1], frame.shape[0]) != tuple(self.size):
            frame = cv2.resize(frame, tuple(self.size), interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(self.jpeg_quality)])
        if not ok:
            raise OSError(f"could not JPEG-encode a frame of {self.path}")
        return buf.tobytes()

    def _remember(self, time_ms: int, data: bytes) -> None:
        self._cache[time_ms] = data
        self._cache.move_to_end(time_ms)
        while len(self._cache) > self.cache_frames:
            self._cache.popitem(last=False)

    def jpeg_cached(self, time_ms: int) -> bytes | None:
        """The JPEG of the frame at ``time_ms`` when it is decoded already (in the cache);
        ``None`` when it must be decoded (that is for [`jpeg`][], in a worker thread), or
        while another thread decodes from this source."""
        if not self._lock.acquire(blocking=False):
            return None
        try:
            cached = self._cache.get(time_ms)
            if cached is not None:
                self._cache.move_to_end(time_ms)
            return cached
        finally:
            self._lock.release()

    def jpeg(self, time_ms: int) -> bytes:
        """The JPEG of the frame nearest to ``time_ms``, at `size`.

        Raises:
            FileNotFoundError: when ``time_ms`` is off the grid or past the video's end.
            OSError: when the video cannot be decoded.
        """
        with self._lock:
            cached = self._cache.get(time_ms)
            if cached is not None:
                self._cache.move_to_end(time_ms)
                return cached
            if not self.has(time_ms):
                raise FileNotFoundError(
                    f"video {self.path} has no frame for {time_ms / 1000:.1f} s "
                    f"(it lasts {self.duration_ms / 1000:.3f} s; frames are taken every 0.2 s)"
                )
            target = self.frame_index(time_ms)
            if self._capture is None or self._next_index > target:
                self.close()
                self._capture = self._open()
                self._next_index = 0
            # Sources other than this one are closed only if their lock is free right now,
            # so two threads never wait on each other's source.
            for victim in _touch_open(self):
                if victim._lock.acquire(blocking=False):
                    try:
                        victim.close()
                    finally:
                        victim._lock.release()
            # The grid times whose nearest frame we will pass on the way, by frame index.
            wanted: dict[int, list[int]] = {}
            grid = time_ms
            while grid >= 0 and self.frame_index(grid) >= self._next_index:
                wanted.setdefault(self.frame_index(grid), []).append(grid)
                grid -= STEP_MS
            result: bytes | None = None
            while self._next_index <= target:
                index = self._next_index
                if index in wanted:
                    ok, frame = self._capture.read()
                else:
                    ok, frame = self._capture.grab(), None
                if not ok:
                    self.close()
                    raise OSError(f"video {self.path} ends early: frame {index} cannot be read")
                self._next_index += 1
                if frame is not None:
                    data = self._encode(frame)
                    for t in wanted[index]:
                        self._remember(t, data)
                        if t == time_ms:
                            result = data
            assert result is not None
            return result

    def close(self) -> None:
        """Release the open video file (the cache is kept)."""
        with self._lock:
            if self._capture is not None:
                self._capture.release()
                self._capture = None
            _forget_open(self)

    def __del__(self) -> None:  # pragma: no cover - best effort
        with contextlib.suppress(Exception):
            self.close()

    def __repr__(self) -> str:
        return f"VideoFrames({str(self.path)!r}, size={self.size})"


def parse_size(text: str) -> tuple[int, int]:
    """Read ``640x360`` as ``(640, 360)``.

    Raises:
        ValueError: when ``text`` is not ``<width>x<height>`` with two positive whole numbers,
            or names more than `MAX_IMAGE_PIXELS` pixels.
    """
    parts = text.lower().replace(" ", "").split("x")
    if len(parts) == 2 and all(p.isdigit() and len(p) <= 9 for p in parts):
        width, height = int(parts[0]), int(parts[1])
        if width * height > MAX_IMAGE_PIXELS:
            raise ValueError(
                f"size {text!r} is {width * height:,} pixels, over the limit of "
                f"{MAX_IMAGE_PIXELS:,} (8K is 33 million; A2A's frames are 640x360)"
            )
        if width > 0 and height > 0:
            return width, height
    raise ValueError(
        f"size {text!r} is not of the form WIDTHxHEIGHT with positive whole numbers "
        "(for example 640x360)"
    )


def _video_frames(path: Path, size: tuple[int, int], quality: int, cache: int) -> VideoFrames:
    return VideoFrames(path, size, jpeg_quality=quality, cache_frames=cache)

"""Extracting the 0.2 s frames of episode videos into ``frames/`` (``agrivln data frames``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from agrivln._atomic import write_atomic
from agrivln._time import frame_name
from agrivln.data._frames import DEFAULT_FRAME_SIZE, VideoFrames, find_video
from agrivln.data._problems import DatasetError, DatasetProblem


@dataclass
class ExtractResult:
    """What [`extract_frames`][] did.

    Attributes:
        episodes: folder names of the episodes that have a video.
        written: frames written.
        kept: frames already present, readable and of the requested size (left as they were).
        problems: videos that could not be read.
    """

    episodes: list[str] = field(default_factory=list)
    written: int = 0
    kept: int = 0
    problems: list[DatasetProblem] = field(default_factory=list)


def _is_good_frame(path: Path, size: tuple[int, int]) -> bool:
    from PIL import Image

    try:
        with Image.open(path) as image:
            if image.size != tuple(size):
                return False
            image.load()
    except Exception:
        return False
    return True


def extract_frames(
    root: str | Path,
    size: tuple[int, int] = DEFAULT_FRAME_SIZE,
    *,
    jpeg_quality: int = 90,
    progress: Callable[[int, int], None] | None = None,
) -> ExtractResult:
    """Write ``frames/frame_S'D.jpg`` for every 0.2 s time of each episode video under ``root``.

    ``root`` is a dataset folder (its sub-folders holding a video are episodes) or one episode
    folder. Idempotent: a frame file that exists, decodes and has ``size`` is kept; a missing,
    broken or differently sized one is (re)written. Writes are atomic.

    Args:
        root: a dataset folder or one episode folder.
        size: (width, height) of the written frames.
        jpeg_quality: JPEG quality of written frames.
        progress: called as ``progress(done, total)`` after each frame.

    Raises:
        DatasetError: when ``root`` is not a folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset folder {root} does not exist or is not a folder")
    candidates = (
        [root]
        if find_video(root) is not None
        else sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    )
    result = ExtractResult()
    plan: list[tuple[Path, VideoFrames, list[int]]] = []
    for folder in candidates:
        video = find_video(folder)
        if video is None:
            continue
        source = VideoFrames(video, size, jpeg_quality=jpeg_quality, cache_frames=4)
        try:
            times = source.grid_times_ms()
        except OSError as exc:
            result.problems.append(
                DatasetProblem(
                    folder.name,
                    video,
                    None,
                    f"cannot be read ({exc})",
                    "re-encode the video (H.264 .mp4 works)",
                )
            )
            continue
        result.episodes.append(folder.name)
        plan.append((folder, source, times))
    total = sum(len(times) for _, _, times in plan)
    done = 0
    for folder, source, times in plan:
        frames_dir = folder / "frames"
        frames_dir.mkdir(exist_ok=True)
        try:
            for t in times:
                target = frames_dir / frame_name(t)
                if target.exists() and _is_good_frame(target, size):
                    result.kept += 1
                else:
                    write_atomic(target, source.jpeg(t), durable=False)
                    result.written += 1
                done += 1
                if progress is not None:
                    progress(done, total)
        except OSError as exc:
            result.problems.append(
                DatasetProblem(
                    folder.name,
                    source.path,
                    None,
                    f"decoding stopped: {exc}",
                    "re-encode the video (H.264 .mp4 works)",
                )
            )
        finally:
            source.close()
    return result

"""Write small A2A-format datasets into a temporary folder (no binary files in the repo)."""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from PIL import Image

LabelSpec = tuple[str, float, float]

DEFAULT_LABELS: tuple[LabelSpec, ...] = (
    ("[FORWARD]", 0.0, 3.0),
    ("[LEFT ROTATE]", 3.0, 4.0),
    ("[FORWARD]", 4.0, 6.0),
    ("[STOP]", 6.0, 7.0),
)


def jpeg_bytes(
    width: int = 64, height: int = 36, colour: tuple[int, int, int] = (90, 140, 60)
) -> bytes:
    """A small solid-colour JPEG."""
    buf = io.BytesIO()
    Image.new("RGB", (width, height), colour).save(buf, format="JPEG", quality=80)
    return buf.getvalue()


def frame_times_ms(labels: Sequence[LabelSpec], extra_s: float = 2.0) -> list[int]:
    """Every 0.2 s time from 0 to the end of the labels plus ``extra_s`` (covers both presets)."""
    end_ms = round(max(end for _, _, end in labels) * 1000 + extra_s * 1000)
    return list(range(0, end_ms + 1, 200))


def write_episode(
    root: Path,
    episode_id: str = "farm_1",
    *,
    instruction: str = "Walk along the crop row, then turn left at the shed and stop by the red door.",
    labels: Sequence[LabelSpec] | Any = DEFAULT_LABELS,
    length: float | None = 7.0,
    info_extra: dict[str, Any] | None = None,
    frames: bool = True,
    frame_size: tuple[int, int] = (64, 36),
    raw_label_json: str | None = None,
    raw_info_json: str | None = None,
) -> Path:
    """Write one episode folder under ``root`` and return its path.

    ``labels`` is a list of ``(action, start_s, end_s)``; ``raw_*_json`` write a file verbatim
    (for tests of broken files).
    """
    folder = root / episode_id
    (folder).mkdir(parents=True, exist_ok=True)
    info: dict[str, Any] = {"episode_id": episode_id, "instruction": instruction}
    if length is not None:
        info["length"] = length
    info.update(info_extra or {})
    (folder / "info.json").write_text(
        raw_info_json if raw_info_json is not None else json.dumps(info, indent=2), encoding="utf-8"
    )
    label_list = [{"action": a, "time_range": [s, e]} for a, s, e in labels]
    (folder / "label.json").write_text(
        raw_label_json if raw_label_json is not None else json.dumps(label_list, indent=2),
        encoding="utf-8",
    )
    if frames:
        frames_dir = folder / "frames"
        frames_dir.mkdir(exist_ok=True)
        data = jpeg_bytes(*frame_size)
        for t in frame_times_ms(labels if raw_label_json is None else DEFAULT_LABELS):
            (frames_dir / f"frame_{t // 1000}'{(t % 1000) // 100}.jpg").write_bytes(data)
    return folder


def write_dataset(root: Path, episodes: dict[str, dict[str, Any]] | None = None) -> Path:
    """Write several episodes; ``episodes`` maps an id to keyword arguments of :func:`write_episode`."""
    root.mkdir(parents=True, exist_ok=True)
    for episode_id, kwargs in (episodes or {"farm_1": {}, "greenhouse_2": {}}).items():
        write_episode(root, episode_id, **kwargs)
    return root


def write_video(
    folder: Path,
    *,
    name: str = "video.mp4",
    fps: float = 14.0,
    n_frames: int = 28,
    size: tuple[int, int] = (64, 36),
    step: int = 9,
) -> Path:
    """Write a small mp4 whose frame i is a flat grey of value ``i * step`` (to tell frames apart)."""
    import cv2
    import numpy as np

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    assert writer.isOpened(), "OpenCV cannot write mp4v here"
    for i in range(n_frames):
        writer.write(np.full((size[1], size[0], 3), min(255, i * step), np.uint8))
    writer.release()
    return path


def episode_start(instruction: str, image_jpeg: bytes | None = None, episode_id: str = "farm_1"):
    """An :class:`~agrivln.agents.EpisodeStart` for ``instruction`` (frame 0: ``image_jpeg``,
    a small JPEG by default), for tests that start an agent by hand."""
    from agrivln.agents import EpisodeStart
    from agrivln.data import Observation

    scene = episode_id.rsplit("_", 1)[0]
    first = Observation(episode_id, 0, 0, image_jpeg if image_jpeg is not None else jpeg_bytes())
    return EpisodeStart(instruction, episode_id, scene, first)


class BareAgent:
    """The members of :class:`~agrivln.agents.Agent` that a test agent without a model, a
    subtask list or prompts has: nothing used outside the steps, nothing to record.
    Subclasses write ``start`` and ``act``."""

    subtask_list = None
    prompt_hashes: dict[str, str] = {}  # noqa: RUF012 - read-only by contract

    @property
    def start_usage(self):
        """No call outside the steps."""
        from agrivln.models import NO_USAGE

        return NO_USAGE

    def episode_record(self) -> dict:
        """Nothing beyond the steps."""
        return {}

"""Writing A2A episode folders: the one writer of ``info.json``, ``label.json`` and frames.

The readers (`agrivln.data._dataset`, `agrivln.data._validate`) read what this
writes, so an episode written here is one ``agrivln data check`` accepts (given enough frames
for its decision loop). Each file is written whole or not at all (a temporary file renamed
into place), so a reader never sees half of one, even while a live recording goes on.

The text of each file is decided here once: JSON with a two-space indent and a final newline;
``info.json`` keeps non-ASCII characters as they are; ``label.json`` is the list of
``{"action", "time_range": [start_s, end_s]}`` (spec §1).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from agrivln._atomic import write_atomic
from agrivln._time import frame_name
from agrivln.data._episode import LabelInterval

__all__ = ["EpisodeWriter", "info_text", "label_text"]


def info_text(info: Mapping[str, Any]) -> str:
    """The text of an ``info.json`` holding ``info`` (plain JSON data)."""
    return json.dumps(dict(info), indent=2, ensure_ascii=False) + "\n"


def label_text(labels: Sequence[LabelInterval]) -> str:
    """The text of a ``label.json`` holding ``labels`` (times in seconds, spec §1)."""
    items = [
        {"action": iv.action.value, "time_range": [iv.start_ms / 1000, iv.end_ms / 1000]}
        for iv in labels
    ]
    return json.dumps(items, indent=2) + "\n"


class EpisodeWriter:
    """Writes one episode folder (``<dataset>/<scene>_<number>/``), file by file.

    Args:
        folder: the episode folder, created (its ``frames/`` with the first frame: a
            ``frames/`` folder wins over a video, so an empty one must not appear).
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.frames_dir = self.folder / "frames"
        self.folder.mkdir(parents=True, exist_ok=True)

    def write_info(self, info: Mapping[str, Any]) -> Path:
        """Write ``info.json`` (see [`info_text`][]); returns its path."""
        path = self.folder / "info.json"
        write_atomic(path, info_text(info))
        return path

    def write_labels(self, labels: Sequence[LabelInterval]) -> Path:
        """Write ``label.json`` (see [`label_text`][]); returns its path."""
        path = self.folder / "label.json"
        write_atomic(path, label_text(labels))
        return path

    def write_frame(self, time_ms: int, jpeg: bytes) -> str:
        """Write the frame at ``time_ms`` as ``frames/frame_S'D.jpg``; returns its file name."""
        name = frame_name(time_ms)
        self.frames_dir.mkdir(exist_ok=True)
        # Frames come by the thousand (and at 5 Hz in a live run): whole or absent, unsynced.
        write_atomic(self.frames_dir / name, jpeg, durable=False)
        return name

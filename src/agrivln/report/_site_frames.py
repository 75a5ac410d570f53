"""The frames a viewer site shows: linked in place by default, copied on request.

A step's frame is found from the run's own episode id and the step's time, never from a
path or name in the record: closed-loop frames lie in ``RUN_DIR/frames/<id>/``; replay
frames come through the dataset's own loader ([`agrivln.data.load_dataset`][]), so any
episode folder name that loads (``farm_012`` for ``farm_12``) and a video episode show their
frames too.

Two modes:

- **link** (the default): the page points at the frame file where it lies (a relative
  address), so a site for a 1,560-episode run writes no image at all. Frames decoded from a
  video have no file to point at; they are written into the site as for ``copy``.
- **copy** (``agrivln view --copy-frames``): downscaled JPEG copies inside the site, which
  then works anywhere, without the dataset.

Only regular files are linked or read (a named pipe or a device is shown as missing), and a
frame whose header claims more than `MAX_IMAGE_PIXELS` pixels is
never decoded.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from urllib.parse import quote

from agrivln._atomic import atomic_path
from agrivln._bounded import read_bytes_bounded
from agrivln._limits import MAX_FRAME_BYTES
from agrivln._time import STEP_MS, frame_name
from agrivln.data import (
    EpisodeFrames,
    FolderFrames,
    frame_file_problem,
    header_problem,
    load_dataset,
)
from agrivln.evaluation import RunFolder

__all__ = ["SiteFrames"]

_SAFE = re.compile(r"[^A-Za-z0-9_.-]")


_HEADER_BYTES = 64 * 1024


def _header_ok(path: Path) -> bool:
    """Whether the start of ``path`` is an image header within the pixel bound (the file is
    opened only when it is regular, read up to 64 KiB, never decoded)."""
    from PIL import Image

    try:
        with open(path, "rb") as handle:
            head = handle.read(_HEADER_BYTES)
        if header_problem(head) is not None:
            return False
        with Image.open(io.BytesIO(head)):
            return True
    except Exception:  # not an image a browser could show
        return False


class SiteFrames:
    """Frame addresses for the pages of one site.

    Args:
        site: the site folder.
        copy: write downscaled copies into ``site/frames/`` instead of linking in place.
        width_px: width of the copies.
        quality: JPEG quality of the copies.
    """

    def __init__(
        self, site: Path, *, copy: bool = False, width_px: int = 320, quality: int = 75
    ) -> None:
        self.site = Path(site)
        self.copy = copy
        self.width_px = width_px
        self.quality = quality
        self._sources: dict[tuple[Path, str], EpisodeFrames | None] = {}
        self._datasets: dict[Path, dict[str, EpisodeFrames | None]] = {}
        self._done: dict[Path, bool] = {}
        self.linked = 0
        self.copied = 0

    # ------------------------------------------------------------------ where frames are
    def load_run(self, run: RunFolder) -> None:
        """Find the frame sources of every episode of ``run`` at once (one dataset load)."""
        if run.closed_loop or run.dataset_path is None:
            return
        root = run.dataset_path
        if root in self._datasets:
            return
        found: dict[str, EpisodeFrames | None] = {}
        try:
            dataset = load_dataset(root, episodes=run.episode_ids, require_frames=False)
        except Exception:  # a dataset that is gone or unreadable: its frames are missing
            dataset = None
        if dataset is not None:
            for episode in dataset.episodes:
                found[episode.id] = episode.frames
        self._datasets[root] = found

    def _source(self, run: RunFolder, episode_id: str) -> EpisodeFrames | None:
        if run.closed_loop:
            key = (run.path, episode_id)
            if key not in self._sources:
                folder = run.path / "frames" / episode_id
                self._sources[key] = FolderFrames(folder) if folder.is_dir() else None
            return self._sources[key]
        if run.dataset_path is None:
            return None
        self.load_run(run)
        return self._datasets.get(run.dataset_path, {}).get(episode_id)

    # ------------------------------------------------------------------ addresses
    def _copy_path(self, source: EpisodeFrames, time_ms: int) -> Path:
        where = str(source.folder.resolve()) if isinstance(source, FolderFrames) else repr(source)
        digest = hashlib.sha1(where.encode()).hexdigest()[:10]
        return self.site / "frames" / digest / (_SAFE.sub("-", frame_name(time_ms)[:-4]) + ".jpg")

    def prepare(self, run: RunFolder, episode_id: str, times_ms: Iterable[int | None]) -> None:
        """Make the copies one episode needs, a few at a time (decoding releases the GIL)."""
        source = self._source(run, episode_id)
        if source is None:
            return
        todo = []
        for t in times_ms:
            if t is None or t % STEP_MS or t < 0:
                continue
            if not self.copy and isinstance(source, FolderFrames):
                continue  # linked, nothing to make
            dest = self._copy_path(source, t)
            if dest not in self._done and not dest.exists():
                todo.append((source, t, dest))
        if len(todo) < 4:
            for item in todo:
                self._make(*item)
            return
        with ThreadPoolExecutor(min(4, os.cpu_count() or 1)) as pool:
            list(pool.map(lambda item: self._make(*item), todo))

    def url(self, run: RunFolder, episode_id: str, time_ms: int | None, depth: int) -> str | None:
        """The address of a step's frame from a page ``depth`` folders below the site root,
        or ``None`` when the frame is missing or cannot be shown."""
        if time_ms is None or time_ms < 0 or time_ms % STEP_MS:
            return None
        source = self._source(run, episode_id)
        if source is None or not source.has(time_ms):
            return None
        if not self.copy and isinstance(source, FolderFrames):
            path = source.path(time_ms)
            if frame_file_problem(path) is not None or not _header_ok(path):
                return None
            self.linked += 1
            relative = os.path.relpath(path.resolve(), self.site.resolve())
            return "../" * depth + quote(Path(relative).as_posix(), safe="/'")
        dest = self._copy_path(source, time_ms)
        if dest not in self._done:
            self._done[dest] = dest.exists() or self._make(source, time_ms, dest)
        if not self._done[dest]:
            return None
        return "../" * depth + quote(dest.relative_to(self.site).as_posix(), safe="/'")

    # ------------------------------------------------------------------ copies
    def _make(self, source: EpisodeFrames, time_ms: int, dest: Path) -> bool:
        from PIL import Image

        ok = False
        try:
            if isinstance(source, FolderFrames):
                data = read_bytes_bounded(source.path(time_ms), MAX_FRAME_BYTES, what="frame")
            else:
                data = source.jpeg(time_ms)
            if header_problem(data) is None:
                dest.parent.mkdir(parents=True, exist_ok=True)
                img: Image.Image
                with Image.open(io.BytesIO(data)) as img:
                    # JPEG: the decoder scales down by 2, 4 or 8 while staying above the target.
                    img.draft(
                        "RGB",
                        (self.width_px, max(1, self.width_px * img.height // max(1, img.width))),
                    )
                    img = img.convert("RGB")
                    if img.width > self.width_px:
                        height = max(1, round(img.height * self.width_px / img.width))
                        img = img.resize((self.width_px, height), Image.Resampling.BILINEAR)
                    with atomic_path(dest) as tmp:
                        img.save(tmp, format="JPEG", quality=self.quality)
                ok = True
                self.copied += 1
        except Exception:  # any unreadable image is a missing frame on the page
            ok = False
        self._done[dest] = ok
        return ok

"""Reading a run folder (``manifest.json``, ``episodes/*.json``, ``results.jsonl``) for the viewer.

The format is the one the evaluation runner writes (``docs/evaluation.md``, "The run folder").
Everything here is tolerant: a torn last line of ``results.jsonl`` is skipped, a missing or
unreadable episode record gives ``None``, a missing frame gives ``None``; only a folder with
no readable ``manifest.json`` is an error.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agrivln.data import SCENES

__all__ = ["RunFolder", "RunFolderError", "episode_sort_key", "read_run"]

_ID = re.compile(r"^(.*?)_(\d+)$")


class RunFolderError(ValueError):
    """A folder that cannot be read as a run folder (``ReportError`` is the same class)."""


def episode_sort_key(episode_id: str) -> tuple[int, str, int, str]:
    """Order episodes as the paper lists scenes, then by number (``farm_2`` before ``farm_10``)."""
    match = _ID.match(episode_id)
    scene, number = (match.group(1), int(match.group(2))) if match else (episode_id, -1)
    rank = SCENES.index(scene) if scene in SCENES else len(SCENES)
    return (rank, scene, number, episode_id)


def _read_json(path: Path) -> Any | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


@dataclass
class RunFolder:
    """One run folder, read lazily.

    Attributes:
        path: the run folder.
        manifest: the parsed ``manifest.json``.
        results: the last ``results.jsonl`` line of each episode, in file order.
        episode_ids: every episode with a record or a results line, in scene/number order.
    """

    path: Path
    manifest: dict[str, Any]
    results: dict[str, dict[str, Any]]
    episode_ids: list[str]
    _cache: dict[str, dict[str, Any] | None] = field(default_factory=dict, repr=False)

    @property
    def method(self) -> str:
        """The method name from the manifest."""
        return str(self.manifest.get("method") or "?")

    @property
    def label(self) -> str:
        """A short human name: ``method (llm / vlm)``."""
        models = self.manifest.get("models") or {}
        names = sorted({str(v) for v in models.values() if v}) if isinstance(models, dict) else []
        return f"{self.method} ({' / '.join(names)})" if names else self.method

    @property
    def closed_loop(self) -> bool:
        """Whether the run was closed loop (frames rendered by the world)."""
        config = self.manifest.get("config") or {}
        return bool(self.manifest.get("closed_loop") or config.get("closed_loop"))

    @property
    def dataset_path(self) -> Path | None:
        """The dataset folder the manifest names, when it names one."""
        dataset = self.manifest.get("dataset") or {}
        path = dataset.get("path") if isinstance(dataset, dict) else None
        return Path(path) if path else None

    def episode(self, episode_id: str) -> dict[str, Any] | None:
        """The record ``episodes/<id>.json`` (``None`` when missing or unreadable)."""
        if episode_id not in self._cache:
            data = _read_json(self.path / "episodes" / f"{episode_id}.json")
            self._cache[episode_id] = data if isinstance(data, dict) else None
        return self._cache[episode_id]

    def forget(self, episode_id: str) -> None:
        """Drop a cached record (to keep memory flat over a large run)."""
        self._cache.pop(episode_id, None)

    def row(self, episode_id: str) -> dict[str, Any]:
        """The results line of an episode, rebuilt from its record when the line is missing.

        A rebuilt line is what the run store's repair would write, marked ``unfinished``.
        """
        line = self.results.get(episode_id)
        if line is not None:
            return dict(line)
        # Imported here: the viewer's start-up should not pay for the runner's imports.
        from agrivln.evaluation import result_row

        row = result_row(self.episode(episode_id) or {})
        return {**row, "episode": episode_id, "unfinished": True}

    def frame_path(self, episode_id: str, frame: str | None) -> Path | None:
        """Where the frame of a step lies (run frames for closed loop, else the dataset's)."""
        if not frame or "/" in frame or "\\" in frame or frame.startswith(".."):
            return None
        candidates = [self.path / "frames" / episode_id / frame]
        if self.dataset_path is not None:
            candidates.append(self.dataset_path / episode_id / "frames" / frame)
        if not self.closed_loop:
            candidates.reverse()
        for candidate in candidates:
            if candidate.is_file():
                return candidate
        return None


def read_manifest(folder: Path) -> dict[str, Any]:
    """The parsed ``manifest.json`` of a run folder.

    Raises:
        RunFolderError: naming what is wrong (no such folder, no manifest, unreadable, not an
            object) and what to pass instead.
    """
    manifest_path = folder / "manifest.json"
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        if not folder.exists():
            raise RunFolderError(
                f"{folder}: no such folder (pass a run folder of agrivln eval: the one holding manifest.json)"
            ) from None
        raise RunFolderError(
            f"{folder}: no manifest.json (is this a run folder of agrivln eval?)"
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunFolderError(f"{manifest_path}: unreadable ({exc})") from None
    if not isinstance(manifest, dict):
        raise RunFolderError(f"{manifest_path}: not a JSON object")
    return manifest


def read_results(path: Path) -> dict[str, dict[str, Any]]:
    """The last ``results.jsonl`` line of each episode, in file order (torn lines skipped)."""
    rows: dict[str, dict[str, Any]] = {}
    if not path.is_file():
        return rows
    with path.open(encoding="utf-8", errors="replace") as fh:
        for line in fh:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn line after a crash
            if isinstance(row, dict) and isinstance(row.get("episode"), str):
                rows.pop(row["episode"], None)
                rows[row["episode"]] = row
    return rows


def read_run(path: str | Path) -> RunFolder:
    """Read a run folder's manifest and results; episode records are read when asked.

    Raises:
        RunFolderError: when ``path`` has no readable ``manifest.json``.
    """
    folder = Path(path)
    manifest = read_manifest(folder)
    results = read_results(folder / "results.jsonl")
    ids = set(results)
    episodes_dir = folder / "episodes"
    if episodes_dir.is_dir():
        ids.update(p.stem for p in episodes_dir.glob("*.json") if not p.name.startswith("."))
    return RunFolder(folder, manifest, results, sorted(ids, key=episode_sort_key))

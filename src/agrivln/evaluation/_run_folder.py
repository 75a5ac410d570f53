"""The run folder, the central on-disk contract: its layout and the rules to read it, once.

Layout::

    RUN_DIR/manifest.json        what was run, with what, status (schema ``agrivln.run/1``)
    RUN_DIR/episodes/<id>.json   the whole story of one episode (written atomically)
    RUN_DIR/results.jsonl        one line per ended episode (appended, synced line by line)
    RUN_DIR/official/<id>/       the authors' predict.json, log.json, STL.json (optional)
    RUN_DIR/frames/<id>/         frames rendered in closed loop
    RUN_DIR/superseded/<time>/   records set aside by ``--force`` under changed scoring rules

The rules, the same for the runner (writing, resuming, repairing: :class:`RunStore`) and for
the report and the viewer (reading: :class:`RunFolder`):

- **A torn or broken line** (not JSON, or not an object with a string ``episode`` and an
  ``error`` key) is not a line: readers leave it out; opening the folder for a run removes it.
- **The line of an episode** is its first line without an error, else its last line
  (:func:`episode_lines`); a run repairs the file down to exactly these lines.
- **A finished episode** has a line without an error and a record with a score
  (:func:`is_finished`); every other episode runs again on resume. An **unfinished** one
  with a record but no line (a crash between the two writes) gets its line rebuilt from the
  record (:func:`result_row`): a run writes it back, a reader shows it marked ``unfinished``.
- **The manifest** is a JSON object of schema :data:`SCHEMA`; anything else is a
  :class:`RunFolderError` naming the file and what to do. A changed setting is found by
  the store's manifest comparison (``compare_manifests``).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agrivln._bounded import check_regular_file, loads_checked, read_bytes_bounded
from agrivln._limits import MAX_JSON_FILE_BYTES, MAX_RECORD_BYTES, MAX_RESULTS_LINE_BYTES
from agrivln.data import SCENES
from agrivln.protocol import SCORE_KEYS

SCHEMA = "agrivln.run/1"
"""The schema id written into every manifest."""

MANIFEST = "manifest.json"
RESULTS = "results.jsonl"
EPISODES = "episodes"
OFFICIAL = "official"
FRAMES = "frames"
SUPERSEDED = "superseded"

RESULT_KEYS: tuple[str, ...] = (
    "episode",
    "scene",
    "subtask_quantity",
    "instruction_words",
    *SCORE_KEYS,
    "model_calls",
    "input_tokens",
    "output_tokens",
    "cost_usd",
    "error",
)
"""The keys of every results.jsonl line (closed-loop runs add ``cl_*`` keys)."""

CLOSED_LOOP_KEYS: tuple[str, ...] = (
    "success",
    "ne_m",
    "path_length_m",
    "spl",
    "ndtw",
    "collisions",
    "steps",
)
"""Closed-loop metrics copied into results.jsonl with a ``cl_`` prefix."""


class RunFolderError(ValueError):
    """A folder that cannot be read as a run folder; the message names the file and the fix."""


def read_manifest(folder: Path, *, missing_ok: bool = False) -> dict[str, Any] | None:
    """The manifest of ``folder``; ``None`` when there is none and ``missing_ok``.

    Raises:
        RunFolderError: no such folder, no manifest (unless ``missing_ok``), not valid JSON,
            not an object, or another schema.
    """
    path = folder / MANIFEST
    try:
        raw = read_bytes_bounded(path, MAX_JSON_FILE_BYTES, what="manifest")
    except FileNotFoundError:
        if missing_ok:
            return None
        if not folder.exists():
            raise RunFolderError(
                f"{folder}: no such folder (pass a run folder of agrivln eval: the one holding "
                "manifest.json)"
            ) from None
        raise RunFolderError(
            f"{folder}: no manifest.json (is this a run folder of agrivln eval?)"
        ) from None
    except OSError as exc:
        raise RunFolderError(
            f"{path}: unreadable ({exc}); move it away, or pass another run folder"
        ) from None
    try:
        data = loads_checked(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise RunFolderError(
            f"{path}: not UTF-8 text (byte {exc.start} is 0x{raw[exc.start]:02x}), so not a "
            "manifest agrivln wrote; move the folder away, or pass another run folder"
        ) from None
    except ValueError as exc:
        raise RunFolderError(f"{path}: not valid JSON ({exc})") from None
    schema = data.get("schema") if isinstance(data, dict) else None
    if not isinstance(data, dict) or schema != SCHEMA:
        raise RunFolderError(
            f"{path}: not an agrivln run manifest (schema {schema!r}, expected {SCHEMA!r})"
        )
    return data


def is_line(row: object) -> bool:
    """Whether a parsed results line is whole: an object with a string ``episode`` and an
    ``error`` key (anything else is torn or broken)."""
    return isinstance(row, dict) and isinstance(row.get("episode"), str) and "error" in row


def read_lines(folder: Path) -> list[dict[str, Any]]:
    """Every whole line of ``results.jsonl``, in file order (torn or broken lines left out).

    A line longer than :data:`~agrivln._limits.MAX_RESULTS_LINE_BYTES`, or one that
    :func:`agrivln._bounded.loads_checked` refuses (NaN, deep nesting, lone surrogates), is
    broken; so is a line whose ``episode`` is not a safe name (:func:`safe_episode_id`).

    Raises:
        RunFolderError: when ``results.jsonl`` exists but is not a regular file.
    """
    return whole_lines(raw_lines(folder))


def whole_lines(lines: Iterable[str]) -> list[dict[str, Any]]:
    """The whole lines among ``lines`` (from :func:`raw_lines`), parsed, in order; the rule of
    :func:`read_lines`."""
    rows: list[dict[str, Any]] = []
    for line in lines:
        try:
            row = loads_checked(line)
        except ValueError:
            continue
        if is_line(row) and safe_episode_id(row["episode"]):
            rows.append(row)
    return rows


_OVERLONG = "\0overlong line"


def raw_lines(folder: Path) -> list[str]:
    """The lines of ``results.jsonl`` as text (undecodable bytes replaced); a line longer than
    :data:`~agrivln._limits.MAX_RESULTS_LINE_BYTES` is replaced by a marker that is not JSON.

    Raises:
        RunFolderError: when ``results.jsonl`` exists but is not a regular file.
    """
    path = folder / RESULTS
    try:
        check_regular_file(path, what=RESULTS)
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise RunFolderError(f"{exc}; move it away (the episode records rebuild it)") from None
    lines = []
    with open(path, "rb") as handle:
        while True:
            line = handle.readline(MAX_RESULTS_LINE_BYTES + 1)
            if not line:
                break
            if len(line) > MAX_RESULTS_LINE_BYTES:
                while line and not line.endswith(b"\n"):
                    line = handle.readline(MAX_RESULTS_LINE_BYTES)
                lines.append(_OVERLONG)
                continue
            lines.append(line.decode("utf-8", "replace").rstrip("\n"))
    return lines


def episode_lines(rows: Iterable[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The line of each episode: its first line without an error, else its last line (in the
    order episodes first appear; the lines themselves, not copies)."""
    kept: dict[str, dict[str, Any]] = {}
    for row in rows:
        episode = str(row["episode"])
        if episode in kept and kept[episode].get("error") is None:
            continue
        kept[episode] = row
    return kept


def read_record(folder: Path, episode_id: str) -> dict[str, Any] | None:
    """The record ``episodes/<id>.json``, or ``None`` when missing or unreadable."""
    path = folder / EPISODES / f"{episode_id}.json"
    try:
        data = loads_checked(read_bytes_bounded(path, MAX_RECORD_BYTES, what="record").decode())
    except (OSError, ValueError):  # missing, not a regular file, too large, not JSON
        return None
    return data if isinstance(data, dict) else None


def record_ids(folder: Path) -> list[str]:
    """The ids of every episode record, in name order (temporary files left out)."""
    folder = folder / EPISODES
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.glob("*.json") if safe_episode_id(p.stem))


_SAFE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,199}$")


def safe_episode_id(value: object) -> bool:
    """Whether ``value`` can name an episode of a run: letters, digits, ``_ . -``, starting
    with a letter or digit (so never a path, a hidden or a temporary file)."""
    return isinstance(value, str) and _SAFE_ID.match(value) is not None


def is_scored(record: Mapping[str, Any] | None) -> bool:
    """Whether an episode record holds a score (and no error): its line can be rebuilt."""
    return record is not None and bool(record.get("score")) and record.get("error") is None


def is_finished(line: Mapping[str, Any] | None, record: Mapping[str, Any] | None) -> bool:
    """An episode is finished when its line has no error and its record has a score."""
    return line is not None and line.get("error") is None and is_scored(record)


def result_row(record: Mapping[str, Any]) -> dict[str, Any]:
    """The results.jsonl line of one episode record (pure; rebuilt from the record on repair)."""
    score = record.get("score") or {}
    usage = record.get("usage") or {}
    row: dict[str, Any] = {
        "episode": record.get("episode"),
        "scene": record.get("scene"),
        "subtask_quantity": record.get("subtask_quantity"),
        "instruction_words": record.get("instruction_words"),
        **{key: score.get(key) for key in SCORE_KEYS},
        "model_calls": usage.get("model_calls", 0),
        "input_tokens": usage.get("input_tokens", 0),
        "output_tokens": usage.get("output_tokens", 0),
        "cost_usd": usage.get("cost_usd"),
        "error": record.get("error"),
    }
    closed = record.get("closed_loop")
    if isinstance(closed, Mapping):
        for key in CLOSED_LOOP_KEYS:
            row[f"cl_{key}"] = closed.get(key)
    return row


_ID = re.compile(r"^(.*?)_(\d+)$")


def episode_sort_key(episode_id: str) -> tuple[int, str, int, str]:
    """Order episodes as the paper lists scenes, then by number (``farm_2`` before ``farm_10``)."""
    match = _ID.match(episode_id)
    scene, number = (match.group(1), int(match.group(2))) if match else (episode_id, -1)
    rank = SCENES.index(scene) if scene in SCENES else len(SCENES)
    return (rank, scene, number, episode_id)


@dataclass
class RunFolder:
    """One run folder, read by the rules of this module (records are read when asked).

    Attributes:
        path: the run folder.
        manifest: the parsed ``manifest.json``.
        results: the line of each episode (:func:`episode_lines`), in file order.
        episode_ids: every episode with a record or a line, in scene/number order.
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
            self._cache[episode_id] = read_record(self.path, episode_id)
        return self._cache[episode_id]

    def forget(self, episode_id: str) -> None:
        """Drop a cached record (to keep memory flat over a large run)."""
        self._cache.pop(episode_id, None)

    def row(self, episode_id: str) -> dict[str, Any]:
        """The line of an episode, rebuilt from its record (:func:`result_row`, marked
        ``unfinished``) when it has none."""
        line = self.results.get(episode_id)
        if line is not None:
            return dict(line)
        row = result_row(self.episode(episode_id) or {})
        return {**row, "episode": episode_id, "unfinished": True}

    def frame_path(self, episode_id: str, frame: str | None) -> Path | None:
        """Where the frame of a step lies (run frames for closed loop, else the dataset's)."""
        if not frame or "/" in frame or "\\" in frame or frame.startswith(".."):
            return None
        candidates = [self.path / FRAMES / episode_id / frame]
        if self.dataset_path is not None:
            candidates.append(self.dataset_path / episode_id / "frames" / frame)
        if not self.closed_loop:
            candidates.reverse()
        for candidate in candidates:
            if candidate.is_file():
                return candidate
        return None


_MANIFEST_OBJECTS = ("dataset", "models", "protocol", "config", "prompt_hashes")
_MANIFEST_TEXTS = ("method", "status", "started_at", "finished_at", "agrivln_version",
                   "git_revision")  # fmt: skip


def checked_manifest(manifest: dict[str, Any]) -> dict[str, Any]:
    """The manifest with the fields readers use in their types: an object that is not an
    object becomes ``{}``, a text that is not text ``None`` (the report and the viewer then
    show it as missing instead of failing). The folder's file is not changed."""
    out = dict(manifest)
    for key in _MANIFEST_OBJECTS:
        if key in out and not isinstance(out[key], dict):
            out[key] = {}
    for key in _MANIFEST_TEXTS:
        if key in out and out[key] is not None and not isinstance(out[key], str):
            out[key] = None
    dataset = out.get("dataset") or {}
    if "path" in dataset and not isinstance(dataset["path"], str):
        out["dataset"] = {**dataset, "path": None}
    if not isinstance(out.get("closed_loop", False), bool):
        out["closed_loop"] = False
    return out


def read_run(path: str | Path) -> RunFolder:
    """Read a run folder's manifest and lines; episode records are read when asked.

    Raises:
        RunFolderError: when ``path`` has no readable manifest of schema :data:`SCHEMA`.
    """
    folder = Path(path)
    manifest = read_manifest(folder)
    assert manifest is not None
    manifest = checked_manifest(manifest)
    results = episode_lines(read_lines(folder))
    ids = set(results) | set(record_ids(folder))
    return RunFolder(folder, manifest, results, sorted(ids, key=episode_sort_key))

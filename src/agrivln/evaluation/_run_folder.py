"""The run folder, the central on-disk contract: its layout and the rules to read it, once.

Layout:

    RUN_DIR/manifest.json        what was run, with what, status (schema ``agrivln.run/2``)
    RUN_DIR/episodes/<id>.json   the whole story of one episode (written atomically)
    RUN_DIR/results.jsonl        one line per ended episode (appended, synced line by line)
    RUN_DIR/official/<id>/       the authors' predict.json, log.json, STL.json (optional)
    RUN_DIR/frames/<id>/         frames rendered in closed loop
    RUN_DIR/superseded/<time>/   records set aside by ``--force`` under changed scoring rules

The rules, the same for the runner (writing, resuming, repairing: [`RunStore`][]) and for
the report and the viewer (reading: [`RunFolder`][]):

Every file holds one of the records of `agrivln.evaluation._records`, and the readers
here give those models back, validated: the manifest a [`Manifest`][], a line a
[`ResultRow`][], an episode record an [`EpisodeRecord`][].

- **A torn or broken line** (not JSON, or not a valid [`ResultRow`][]) is not a line:
  readers leave it out and say why ([`RunFolder.problems`][]); opening the folder for a run
  sets it aside in ``superseded/<time>/results.jsonl``.
- **The line of an episode** is its first line without an error, else its last line
  (`episode_lines`); a run repairs the file down to exactly these lines.
- **A finished episode** has a line without an error and a record with a score
  ([`is_finished`][]); every other episode runs again on resume. An **unfinished** one
  with a record but no line (a crash between the two writes) gets its line rebuilt from the
  record ([`result_row`][]): a run writes it back, a reader shows it marked ``unfinished``.
- **An unreadable record** (not JSON, not a valid [`EpisodeRecord`][]) counts as
  missing: opening the folder for a run sets it aside in ``superseded/<time>/episodes/`` and
  its episode runs again; a reader says why ([`RunFolder.record_problem`][]).
- **The manifest** is a valid [`Manifest`][] of schema [`SCHEMA`][], or of
  ``agrivln.run/1`` (release 0.1.0, read as its migration: [`migrate_manifest`][]);
  anything else is a [`RunFolderError`][] naming the file, the field and what to do. A
  changed setting is found by the store's manifest comparison (``compare_manifests``).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import ValidationError

from agrivln._bounded import check_regular_file, loads_checked, read_bytes_bounded
from agrivln._limits import MAX_JSON_FILE_BYTES, MAX_RECORD_BYTES, MAX_RESULTS_LINE_BYTES
from agrivln.data import SCENES
from agrivln.evaluation._records import (
    SCHEMA,
    SCHEMA_V1,
    EpisodeRecord,
    Manifest,
    ResultRow,
    migrate_manifest,
)

__all__ = [
    "EPISODES",
    "FRAMES",
    "MANIFEST",
    "OFFICIAL",
    "RESULTS",
    "SCHEMA",
    "SUPERSEDED",
    "RunFolder",
    "RunFolderError",
    "episode_lines",
    "episode_sort_key",
    "invalid_sentence",
    "is_finished",
    "is_scored",
    "line_problems",
    "load_record",
    "raw_lines",
    "read_line",
    "read_lines",
    "read_manifest",
    "read_record",
    "read_run",
    "record_ids",
    "safe_episode_id",
    "whole_lines",
]

MANIFEST = "manifest.json"
RESULTS = "results.jsonl"
EPISODES = "episodes"
OFFICIAL = "official"
FRAMES = "frames"
SUPERSEDED = "superseded"


class RunFolderError(ValueError):
    """A folder that cannot be read as a run folder; the message names the file and the fix."""


def invalid_sentence(exc: ValidationError, most: int = 3) -> str:
    """The first problems of a record that failed its model, as ``field: problem`` phrases
    (``steps.3.time_ms: Input should be greater than or equal to 0 (got -200)``); a key the
    record does not declare is named with its fix (``note: a key agrivln does not write;
    remove it``)."""
    parts = []
    for error in exc.errors()[:most]:
        where = ".".join(str(p) for p in error["loc"]) or "the record"
        if error["type"] == "extra_forbidden":
            parts.append(f"{where}: a key agrivln does not write; remove it")
            continue
        given = error.get("input")
        shown = "" if isinstance(given, dict | list) else f" (got {str(given)[:60]!r})"
        parts.append(f"{where}: {error['msg']}{shown}")
    more = exc.error_count() - len(parts)
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


_SCHEMA_VERSION = re.compile(r"^agrivln\.run/(\d{1,6})$")


def _other_schema(schema: object) -> str:
    """Why a manifest whose field ``schema`` is neither [`SCHEMA`][] nor ``agrivln.run/1``
    cannot be read, and what to do."""
    known = f"{SCHEMA!r} and {SCHEMA_V1!r}"
    version = _SCHEMA_VERSION.match(schema) if isinstance(schema, str) else None
    if version is not None and int(version.group(1)) > int(SCHEMA.rsplit("/", 1)[1]):
        return (
            f"written by a newer agrivln (its field schema is {schema!r}; this agrivln reads "
            f"{known}): upgrade agrivln (pip install -U agrivln) to read or resume it"
        )
    return (
        f"not an agrivln run manifest (its field schema is {schema!r}; agrivln writes "
        f"{known}): pass the folder agrivln eval wrote"
    )


def read_manifest(folder: Path, *, missing_ok: bool = False) -> Manifest | None:
    """The manifest of ``folder``; ``None`` when there is none and ``missing_ok``.

    A manifest of ``agrivln.run/1`` (release 0.1.0) is read as its migration to
    [`SCHEMA`][] (the file is not changed here; a run that resumes the folder writes it).

    Raises:
        RunFolderError: no such folder, no manifest (unless ``missing_ok``), not valid JSON,
            another schema, or a field that fails its model (named).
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
    if not isinstance(data, dict) or schema not in (SCHEMA, SCHEMA_V1):
        raise RunFolderError(f"{path}: {_other_schema(schema)}")
    try:
        return Manifest.model_validate(migrate_manifest(data))
    except ValidationError as exc:
        raise RunFolderError(
            f"{path}: not a manifest agrivln can read: {invalid_sentence(exc)}; move the "
            "folder away, or pass another run folder"
        ) from None


def read_lines(folder: Path) -> list[ResultRow]:
    """Every whole line of ``results.jsonl``, in file order (torn or broken lines left out).

    A line longer than `MAX_RESULTS_LINE_BYTES`, one that
    `agrivln._bounded.loads_checked` refuses (NaN, deep nesting, lone surrogates), one
    that is not a valid [`ResultRow`][], and one whose ``episode`` is not a safe name
    (`safe_episode_id`) are broken.

    Raises:
        RunFolderError: when ``results.jsonl`` exists but is not a regular file.
    """
    return whole_lines(raw_lines(folder))


def read_line(line: str) -> ResultRow | str:
    """One line of ``results.jsonl`` (from [`raw_lines`][]) as a [`ResultRow`][], or why it
    is none: a phrase naming the field at fault where there is one (``not JSON (...)``,
    ``not a result line (sr: Input should be ...)``); the rule of [`read_lines`][]."""
    if line == _OVERLONG:
        return f"longer than {MAX_RESULTS_LINE_BYTES} bytes"
    try:
        data = loads_checked(line)
    except ValueError as exc:
        return f"not JSON ({exc})"
    try:
        row = ResultRow.model_validate(data)
    except ValidationError as exc:
        return f"not a result line ({invalid_sentence(exc)})"
    if not safe_episode_id(row.episode):
        return f"episode: {str(row.episode)[:60]!r} cannot name an episode (nor its file)"
    return row


def whole_lines(lines: Iterable[str]) -> list[ResultRow]:
    """The whole lines among ``lines`` (from [`raw_lines`][]), read, in order; the rule of
    [`read_lines`][]."""
    return [row for row in map(read_line, lines) if isinstance(row, ResultRow)]


def line_problems(folder: Path, lines: Iterable[str]) -> list[str]:
    """One sentence per line of ``lines`` (``folder``'s ``results.jsonl``, from
    [`raw_lines`][]) that is no result line: the file, the line's number, the field at fault
    and what to do. Blank lines are no problem."""
    problems = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        row = read_line(line)
        if isinstance(row, str):
            problems.append(
                f"{folder / RESULTS} line {number}: {row}; it is left out (resuming the run "
                f"with agrivln eval --out {folder} sets it aside in {SUPERSEDED}/ and "
                "rebuilds each episode's line from its record)"
            )
    return problems


_OVERLONG = "\0overlong line"


def raw_lines(folder: Path) -> list[str]:
    """The lines of ``results.jsonl`` as text (undecodable bytes replaced); a line longer than
    `MAX_RESULTS_LINE_BYTES` is replaced by a marker that is not JSON.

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


def episode_lines(rows: Iterable[ResultRow]) -> dict[str, ResultRow]:
    """The line of each episode: its first line without an error, else its last line (in the
    order episodes first appear; the lines themselves, not copies)."""
    kept: dict[str, ResultRow] = {}
    for row in rows:
        if row.episode in kept and kept[row.episode].error is None:
            continue
        kept[row.episode] = row
    return kept


def load_record(folder: Path, episode_id: str) -> EpisodeRecord:
    """The record ``episodes/<id>.json``.

    Raises:
        RunFolderError: missing, not a regular file, too large, not JSON, not a valid
            [`EpisodeRecord`][] (the sentence names the file and the fields), or the record
            of another episode than its file's name.
    """
    path = folder / EPISODES / f"{episode_id}.json"
    try:
        data = loads_checked(read_bytes_bounded(path, MAX_RECORD_BYTES, what="record").decode())
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such record") from None
    except (OSError, ValueError) as exc:  # not a regular file, too large, not JSON
        raise RunFolderError(f"{path}: unreadable ({exc})") from None
    try:
        record = EpisodeRecord.model_validate(data)
    except ValidationError as exc:
        raise RunFolderError(
            f"{path}: not an episode record agrivln can read: {invalid_sentence(exc, most=25)}"
        ) from None
    if record.episode != episode_id:
        raise RunFolderError(
            f"{path}: names another episode ({record.episode!r}) than its file; it is no "
            "record of this episode (move it away: the episode runs again)"
        )
    return record


def read_record(folder: Path, episode_id: str) -> EpisodeRecord | None:
    """The record ``episodes/<id>.json``, or ``None`` when missing or unreadable
    ([`load_record`][] says why)."""
    try:
        return load_record(folder, episode_id)
    except RunFolderError:
        return None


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


def is_scored(record: EpisodeRecord | None) -> bool:
    """Whether an episode record holds a score (and no error): its line can be rebuilt."""
    return record is not None and record.score is not None and record.error is None


def is_finished(line: ResultRow | None, record: EpisodeRecord | None) -> bool:
    """An episode is finished when its line has no error and its record has a score."""
    return line is not None and line.error is None and is_scored(record)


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
        manifest: its manifest.
        results: the line of each episode (`episode_lines`), in file order.
        episode_ids: every episode with a record or a line, in scene/number order.
        problems: one sentence per line of ``results.jsonl`` that was left out
            (`line_problems`): the file, the line, the field and what to do.
    """

    path: Path
    manifest: Manifest
    results: dict[str, ResultRow]
    episode_ids: list[str]
    problems: list[str] = field(default_factory=list)
    _cache: dict[str, EpisodeRecord | str | None] = field(default_factory=dict, repr=False)

    @property
    def method(self) -> str:
        """The method name from the manifest."""
        return self.manifest.method or "?"

    @property
    def label(self) -> str:
        """A short human name: ``method (llm / vlm)``."""
        names = sorted({v for v in self.manifest.models.values() if v})
        return f"{self.method} ({' / '.join(names)})" if names else self.method

    @property
    def closed_loop(self) -> bool:
        """Whether the run was closed loop (frames rendered by the world)."""
        return self.manifest.closed_loop or self.manifest.config.get("closed_loop") is True

    @property
    def dataset_path(self) -> Path | None:
        """The dataset folder the manifest names, when it names one."""
        path = self.manifest.dataset.path
        return Path(path) if path else None

    def _load(self, episode_id: str) -> EpisodeRecord | str | None:
        """The record, why it cannot be read, or ``None`` when there is none."""
        if episode_id not in self._cache:
            try:
                self._cache[episode_id] = load_record(self.path, episode_id)
            except RunFolderError as exc:
                missing = not (self.path / EPISODES / f"{episode_id}.json").exists()
                self._cache[episode_id] = (
                    None
                    if missing
                    else f"{exc}; resuming the run (agrivln eval --out {self.path}) sets it "
                    f"aside in {SUPERSEDED}/ and runs {episode_id} again"
                )
        return self._cache[episode_id]

    def episode(self, episode_id: str) -> EpisodeRecord | None:
        """The record ``episodes/<id>.json`` (``None`` when missing or unreadable)."""
        record = self._load(episode_id)
        return record if isinstance(record, EpisodeRecord) else None

    def record_problem(self, episode_id: str) -> str | None:
        """Why the record of ``episode_id`` cannot be read (``None`` when it can, or when the
        episode has no record at all)."""
        record = self._load(episode_id)
        return record if isinstance(record, str) else None

    def forget(self, episode_id: str) -> None:
        """Drop a cached record (to keep memory flat over a large run)."""
        self._cache.pop(episode_id, None)

    def unfinished(self, episode_id: str) -> bool:
        """Whether the episode has a record but no line (a crash between the two writes)."""
        return episode_id not in self.results

    def row(self, episode_id: str) -> ResultRow:
        """The line of an episode, rebuilt from its record ([`result_row`][]) when it has
        none ([`unfinished`][]); an episode with neither gets a line with no score."""
        from agrivln.evaluation._build import result_row

        line = self.results.get(episode_id)
        if line is not None:
            return line
        record = self.episode(episode_id)
        if record is None:
            return ResultRow(episode=episode_id, error=None)
        return result_row(record).model_copy(update={"episode": episode_id})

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


def read_run(path: str | Path) -> RunFolder:
    """Read a run folder's manifest and lines; episode records are read when asked.

    Raises:
        RunFolderError: when ``path`` has no readable manifest (see `read_manifest`).
    """
    folder = Path(path)
    manifest = read_manifest(folder)
    assert manifest is not None
    lines = raw_lines(folder)
    results = episode_lines(whole_lines(lines))
    ids = set(results) | set(record_ids(folder))
    return RunFolder(
        folder, manifest, results, sorted(ids, key=episode_sort_key), line_problems(folder, lines)
    )

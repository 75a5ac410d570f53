"""Writing a run folder: the manifest, one record per episode, results.jsonl, resume and repair.

The layout and the rules for a torn line, an unfinished episode and the manifest are those of
`agrivln.evaluation._run_folder` (one module for every reader and writer). Nothing here
assumes one process owns the folder: records are per episode and atomic, and the few
read-modify-write steps on results.jsonl hold a lock on ``RUN_DIR/.lock``.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import stat
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agrivln._atomic import write_atomic
from agrivln._bounded import cap_strings, cap_text
from agrivln._limits import MAX_KEPT_TEXT_CHARS, MAX_RECORD_BYTES
from agrivln._secrets import scrub
from agrivln.evaluation._build import build_manifest, git_revision, now_iso, result_row
from agrivln.evaluation._files import (
    LOCK_FILE,
    FolderInUseError,
    append_line_durable,
    folder_lock,
    hold_folder,
    jsonable,
    release_folder,
    repair_torn_tail,
)
from agrivln.evaluation._options import CONFIG_DEFAULTS, RUNTIME_KEYS
from agrivln.evaluation._records import (
    EpisodeRecord,
    Manifest,
    Override,
    ResultRow,
    RunStatus,
    StepRecord,
)
from agrivln.evaluation._run_folder import (
    EPISODES,
    FRAMES,
    MANIFEST,
    OFFICIAL,
    RESULTS,
    SUPERSEDED,
    RunFolderError,
    episode_lines,
    is_finished,
    is_scored,
    load_record,
    raw_lines,
    read_line,
    read_lines,
    read_manifest,
    read_record,
    record_ids,
)
from agrivln.options import base_url_secrets

__all__ = [
    "SCORING_FIELDS",
    "OpenReport",
    "RunFolderInUseError",
    "RunMismatchError",
    "RunStore",
    "RunStoreError",
    "build_manifest",
    "compare_manifests",
    "git_revision",
    "now_iso",
]

SCORING_FIELDS: tuple[str, ...] = ("protocol.", "dataset.fingerprint", "closed_loop")
"""Manifest differences under which finished scores no longer hold (``--force`` re-runs)."""


class RunStoreError(RunFolderError):
    """A run folder that cannot be used for a run (unreadable manifest, wrong schema)."""


class RunFolderInUseError(RunStoreError):
    """Another process holds the run folder (its lock); the message names the folder and
    the PID of the holder."""


class RunMismatchError(RunStoreError):
    """The run folder was made with other settings; ``differences`` names each one."""

    def __init__(self, run_dir: Path, differences: list[str]) -> None:
        self.run_dir = run_dir
        self.differences = differences
        listed = "\n".join(f"  - {d}" for d in differences)
        super().__init__(
            f"run folder {run_dir} was made with other settings:\n{listed}\n"
            "Use another --out folder, or pass --force to continue this run with the new "
            "settings (finished episodes are kept; under a changed protocol, dataset or loop "
            "kind they are moved to superseded/ and run again)."
        )


def compare_manifests(
    old: Manifest | Mapping[str, Any], new: Manifest | Mapping[str, Any]
) -> list[str]:
    """Every setting that differs between two manifests, as ``"field: old -> new"`` lines.

    Compared: method, models, every protocol field, every config value except
    [`RUNTIME_KEYS`][] (a value one manifest lacks is the setting's default,
    [`CONFIG_DEFAULTS`][]), the dataset fingerprint, closed loop, and prompt hashes (when both
    manifests know them).
    """
    if isinstance(old, Manifest):
        old = old.to_json()
    if isinstance(new, Manifest):
        new = new.to_json()
    diffs: list[str] = []

    def cmp(name: str, a: Any, b: Any) -> None:
        if a != b:
            diffs.append(f"{name}: {json.dumps(a)} -> {json.dumps(b)}")

    cmp("method", old.get("method"), new.get("method"))
    for group in ("models", "protocol"):
        a, b = old.get(group) or {}, new.get(group) or {}
        for key in sorted(set(a) | set(b)):
            cmp(f"{group}.{key}", a.get(key), b.get(key))
    a_cfg, b_cfg = old.get("config") or {}, new.get("config") or {}
    for key in sorted((set(a_cfg) | set(b_cfg)) - RUNTIME_KEYS):
        # A setting newer than the folder counts as its default there (CONFIG_DEFAULTS).
        default = jsonable(CONFIG_DEFAULTS.get(key))
        cmp(f"config.{key}", a_cfg.get(key, default), b_cfg.get(key, default))
    cmp(
        "dataset.fingerprint",
        (old.get("dataset") or {}).get("fingerprint"),
        (new.get("dataset") or {}).get("fingerprint"),
    )
    cmp("closed_loop", bool(old.get("closed_loop")), bool(new.get("closed_loop")))
    a_ph, b_ph = old.get("prompt_hashes") or {}, new.get("prompt_hashes") or {}
    if a_ph and b_ph:
        for key in sorted(set(a_ph) | set(b_ph)):
            cmp(f"prompt_hashes.{key}", a_ph.get(key), b_ph.get(key))
    return diffs


def _no_link(run_dir: Path, *parts: str) -> Path:
    """``run_dir/parts...``, refusing a symbolic link at any of the parts: a file written
    into a folder that is a link would land wherever the link points, outside the run."""
    path = run_dir
    for part in parts:
        path = path / part
        if path.is_symlink():
            raise RunStoreError(
                f"{path} is a symbolic link (to {os.readlink(path)}); agrivln never writes "
                "through a link in a run folder: replace it with a real folder (or remove it), "
                "or pass another --out"
            )
    return path


def fitted_record_text(record: EpisodeRecord) -> str:
    """The record's JSON, within ``agrivln._limits.MAX_RECORD_BYTES``.

    A record over the bound (a long episode of long replies) was written whole and then
    refused by every reader, so each resume found the episode unscored and played it again,
    paying again. Such a record is cut instead: each step's raw reply, thought and the texts
    of its extra and observation are capped shorter and shorter (a quarter each time, each
    cut text ending with agrivln's marker saying how much was dropped) until it fits; past
    16 characters a text, the steps' extra and observation are dropped, with a note.
    """
    text = record.model_dump_json(indent=1) + "\n"
    cap = MAX_KEPT_TEXT_CHARS
    while len(text.encode()) > MAX_RECORD_BYTES and cap > 16:
        cap //= 4
        steps = [_cut_step(step, cap) for step in record.steps]
        text = record.model_copy(update={"steps": steps}).model_dump_json(indent=1) + "\n"
    if len(text.encode()) > MAX_RECORD_BYTES:
        note = (
            "the step's extra and observation were dropped to keep the record under "
            f"{MAX_RECORD_BYTES:,} bytes"
        )
        steps = [
            _cut_step(step, cap).model_copy(
                update={"extra": {}, "observation": {}, "notes": [*step.notes[:4], note]}
            )
            for step in record.steps
        ]
        text = record.model_copy(update={"steps": steps}).model_dump_json(indent=1) + "\n"
    return text


def _cut_step(step: StepRecord, cap: int) -> StepRecord:
    return step.model_copy(
        update={
            "raw_reply": None if step.raw_reply is None else cap_text(step.raw_reply, cap),
            "thought": None if step.thought is None else cap_text(step.thought, cap),
            "extra": cap_strings(step.extra, cap),
            "observation": cap_strings(step.observation, cap),
        }
    )


@dataclass
class OpenReport:
    """What opening a run folder found and repaired."""

    finished: set[str] = field(default_factory=set)
    errored: set[str] = field(default_factory=set)
    repairs: list[str] = field(default_factory=list)
    resumed: bool = False
    overrides: list[str] = field(default_factory=list)


class RunStore:
    """The run folder of one run; see the module docstring for the layout and the rules.

    Args:
        run_dir: the folder (created when missing).
    """

    def __init__(self, run_dir: str | Path) -> None:
        self.run_dir = Path(run_dir)
        self.manifest: Manifest | None = None
        self.last_open: OpenReport | None = None
        """What the last [`open`][] found (used by ``evaluate`` to resume)."""
        self._held: int | None = None  # the lock's descriptor while this store holds it

    # ---------------------------------------------------------------- paths
    @property
    def manifest_path(self) -> Path:
        """``RUN_DIR/manifest.json``."""
        return self.run_dir / MANIFEST

    @property
    def results_path(self) -> Path:
        """``RUN_DIR/results.jsonl``."""
        return self.run_dir / RESULTS

    @property
    def episodes_dir(self) -> Path:
        """``RUN_DIR/episodes``."""
        return self.run_dir / EPISODES

    def episode_path(self, episode_id: str) -> Path:
        """``RUN_DIR/episodes/<id>.json``."""
        return self.episodes_dir / f"{episode_id}.json"

    def official_dir(self, episode_id: str) -> Path:
        """``RUN_DIR/official/<id>``: the authors' predict.json, log.json, STL.json.

        Raises:
            RunStoreError: when that folder (or ``official/``) is a symbolic link.
        """
        return _no_link(self.run_dir, OFFICIAL, episode_id)

    def frames_dir(self, episode_id: str) -> Path:
        """``RUN_DIR/frames/<id>``: the frames rendered in closed loop.

        Raises:
            RunStoreError: when that folder (or ``frames/``) is a symbolic link.
        """
        return _no_link(self.run_dir, FRAMES, episode_id)

    # ---------------------------------------------------------------- reading
    def read_manifest(self) -> Manifest | None:
        """The manifest on disk, or ``None`` when there is none.

        Raises:
            RunStoreError: when it cannot be read or has another schema.
        """
        try:
            return read_manifest(self.run_dir, missing_ok=True)
        except RunFolderError as exc:
            raise RunStoreError(f"{exc}; move the folder away or pick another --out") from None

    def read_episode(self, episode_id: str) -> EpisodeRecord | None:
        """The record of one episode, or ``None`` when missing or unreadable."""
        return read_record(self.run_dir, episode_id)

    def read_results(self) -> list[ResultRow]:
        """Every whole line of results.jsonl, in file order (torn or broken lines left out)."""
        try:
            return read_lines(self.run_dir)
        except RunFolderError as exc:
            raise RunStoreError(str(exc)) from None

    def check_layout(self) -> None:
        """Refuse, with a sentence, a run folder whose parts are of the wrong kind.

        ``RUN_DIR`` must be a folder (not a file), ``manifest.json`` and ``results.jsonl``
        regular files, ``episodes/`` a folder, when they exist; none of them, nor an episode's
        folder under ``official/`` or ``frames/``, a symbolic link.

        Raises:
            RunStoreError: naming the path, what it is and what to do.
        """
        from agrivln._bounded import describe_kind

        if self.run_dir.exists() and not self.run_dir.is_dir():
            raise RunStoreError(
                f"--out {self.run_dir} is {describe_kind(self.run_dir.stat().st_mode)}, not a "
                "folder: pass a folder (a new one is made, an existing run folder is resumed)"
            )
        for path in (
            self.manifest_path,
            self.results_path,
            self.episodes_dir,
            self.run_dir / LOCK_FILE,
            self.run_dir / OFFICIAL,
            self.run_dir / FRAMES,
            self.run_dir / SUPERSEDED,
        ):
            if path.is_symlink():
                raise RunStoreError(
                    f"{path} is a symbolic link (to {os.readlink(path)}); agrivln never writes "
                    "through a link in a run folder: replace it with the real "
                    f"{'folder' if path.suffix == '' and path.name != LOCK_FILE else 'file'}, "
                    "or pass another --out"
                )
        for folder in (self.run_dir / OFFICIAL, self.run_dir / FRAMES):
            # Their episode folders too (official/<id>, frames/<id>): refused before the run,
            # not when an episode's files are about to be written there.
            with contextlib.suppress(OSError):
                for entry in os.scandir(folder):
                    if entry.is_symlink():
                        _no_link(folder, entry.name)
        for path, want in (
            (self.manifest_path, "file"),
            (self.results_path, "file"),
            (self.episodes_dir, "folder"),
        ):
            if not path.exists():
                continue
            mode = path.stat().st_mode
            ok = stat.S_ISREG(mode) if want == "file" else stat.S_ISDIR(mode)
            if not ok:
                raise RunStoreError(
                    f"{path} is {describe_kind(mode)}, not a {'regular file' if want == 'file' else 'folder'}"
                    f" as a run folder's {path.name} must be; move it away, or pick another --out"
                )

    # ---------------------------------------------------------------- opening
    def _exclusive(self) -> Any:
        """The folder lock for a read-modify-write: already held for the run's life by
        [`open`][] (taking it again would wait on itself), else taken for the step."""
        return contextlib.nullcontext() if self._held is not None else folder_lock(self.run_dir)

    def close(self) -> None:
        """Release the run folder (the lock [`open`][] took); the process's end does too."""
        if self._held is not None:
            release_folder(self._held)
            self._held = None

    def __del__(self) -> None:  # a store no one holds any more frees its folder
        with contextlib.suppress(Exception):
            self.close()

    def open(self, manifest: Manifest | Mapping[str, Any], *, force: bool = False) -> OpenReport:
        """Create the run folder, or check and resume an existing one.

        Args:
            manifest: the manifest of this invocation ([`build_manifest`][]; a mapping is
                validated as a [`Manifest`][]).
            force: continue even when the settings differ from the folder's manifest.

        Raises:
            RunMismatchError: the settings differ and ``force`` is false.
            RunStoreError: the folder's manifest is unreadable.
        """
        report = OpenReport()
        if not isinstance(manifest, Manifest):
            manifest = Manifest.model_validate(jsonable(dict(manifest)))
        self.check_layout()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self._held is None:
            # One writer per run folder, for the run's life: a second runner stops here,
            # before it reads or writes anything, with the holder's PID.
            try:
                self._held = hold_folder(self.run_dir)
            except FolderInUseError as exc:
                raise RunFolderInUseError(str(exc)) from None
            except OSError as exc:  # .lock is a symlink (ELOOP) or cannot be made
                raise RunStoreError(
                    f"{self.run_dir / LOCK_FILE}: cannot be used as the run's lock "
                    f"({exc.strerror or exc}); remove it, or pass another --out"
                ) from None
        try:
            return self._open_held(report, manifest, force)
        except BaseException:
            self.close()  # refused (a mismatch, a bad folder): the folder stays free
            raise

    def _open_held(self, report: OpenReport, manifest: Manifest, force: bool) -> OpenReport:
        """[`open`][] once the lock is held."""
        self.check_layout()  # again, now that no other runner can change the folder
        self.episodes_dir.mkdir(exist_ok=True)
        old = self.read_manifest()
        update: dict[str, Any] = {"status": "running", "finished_at": None, "failure": None}
        if old is not None:
            report.resumed = True
            diffs = compare_manifests(old, manifest)
            if diffs and not force:
                raise RunMismatchError(self.run_dir, diffs)
            update["started_at"] = old.started_at or manifest.started_at
            # The manifest is written anew, its URL redacted (a server URL is a runtime
            # setting, not compared); a folder made before redaction also loses its raw URL
            # from the differences of its earlier overrides.
            secrets = base_url_secrets(old.config.get("base_url"))
            history = [
                o.model_copy(update={"differences": [scrub(d, secrets) for d in o.differences]})
                for o in old.overrides
            ]
            if diffs:
                superseded = None
                if any(d.startswith(SCORING_FIELDS) for d in diffs):
                    superseded = self._set_aside_scores()
                history.append(Override(at=now_iso(), differences=diffs, superseded=superseded))
                report.overrides = diffs
            update["overrides"] = history
            update["resumed_at"] = now_iso()
        merged = manifest.model_copy(update=update)
        self._write_manifest(merged)
        self.manifest = merged
        self._remove_stale_tmp()
        with self._exclusive():
            self._repair(report)
        self.last_open = report
        return report

    def _new_superseded(self) -> Path:
        """A new folder ``superseded/<time>/`` (a fresh one each time: two in one second
        must not merge)."""
        stamp = now_iso().replace(":", "").replace("+0000", "Z")
        (self.run_dir / SUPERSEDED).mkdir(exist_ok=True)
        target = self.run_dir / SUPERSEDED / stamp
        n = 2
        while True:
            try:
                target.mkdir()
                return target
            except FileExistsError:
                target = self.run_dir / SUPERSEDED / f"{stamp}-{n}"
                n += 1

    def _set_aside_scores(self) -> str | None:
        """Move every finished record out of the way; they were scored under other rules.

        Scores made under another protocol, dataset or loop kind cannot be mixed with new
        ones, and early termination means their answers cannot be re-scored either: they
        move, untouched, to ``superseded/<time>/`` and those episodes run again.
        """
        if not self.results_path.exists() and not any(self.episodes_dir.glob("*.json")):
            return None
        target = self._new_superseded()
        # What belongs to the old scores: records, lines, official files, closed-loop frames.
        for path in (
            self.results_path,
            self.episodes_dir,
            self.run_dir / OFFICIAL,
            self.run_dir / FRAMES,
        ):
            if path.exists():
                os.replace(path, target / path.name)
        self.episodes_dir.mkdir(exist_ok=True)
        return str(target.relative_to(self.run_dir))

    def _remove_stale_tmp(self, older_than_s: float = 60.0) -> None:
        cutoff = time.time() - older_than_s
        for folder in (self.run_dir, self.episodes_dir):
            for tmp in folder.glob(".*.tmp"):
                try:
                    if tmp.stat().st_mtime < cutoff:
                        tmp.unlink()
                except OSError:
                    pass

    def _repair(self, report: OpenReport) -> None:
        """Make results.jsonl agree with the episode records (lock held)."""
        if repair_torn_tail(self.results_path):
            report.repairs.append("results.jsonl: cut a torn last line (from a crash)")
        try:
            lines = raw_lines(self.run_dir)
        except RunFolderError as exc:
            raise RunStoreError(str(exc)) from None
        read = [read_line(line) for line in lines]  # the rule of read_results, read once
        rows = [row for row in read if isinstance(row, ResultRow)]
        broken = [
            (number, why)
            for number, (why, line) in enumerate(zip(read, lines, strict=True), 1)
            if isinstance(why, str) and line.strip()
        ]
        aside: list[Path] = []  # superseded/<time>/: what the repair keeps of a bad file

        def kept_in(name: str) -> Path:
            if not aside:
                aside.append(self._new_superseded())
            return aside[0] / name

        for number, why in broken:
            report.repairs.append(
                f"results.jsonl line {number}: {why}; dropped (the file as it was is kept "
                f"as {kept_in(RESULTS).relative_to(self.run_dir)})"
            )

        def record_of(episode: str) -> EpisodeRecord | None:
            """The episode's record; one that cannot be read is set aside (it runs again)."""
            try:
                return load_record(self.run_dir, episode)
            except RunFolderError as exc:
                path = self.episodes_dir / f"{episode}.json"
                if not os.path.lexists(path):
                    return None
                kept_as = kept_in(EPISODES) / path.name
                kept_as.parent.mkdir(exist_ok=True)
                os.replace(path, kept_as)
                report.repairs.append(
                    f"{exc}; set aside as {kept_as.relative_to(self.run_dir)}, and {episode} "
                    "runs again"
                )
                return None

        kept = episode_lines(rows)
        seen: set[str] = set()
        for row in rows:  # say what the rule of episode_lines dropped
            episode = row.episode
            if episode in seen:
                if row is not kept[episode] and kept[episode].error is None:
                    report.repairs.append(f"results.jsonl: dropped a second line for {episode}")
                else:
                    report.repairs.append(
                        f"results.jsonl: dropped an older error line for {episode}"
                    )
            seen.add(episode)
        for episode, row in list(kept.items()):
            if row.error is not None:
                report.errored.add(episode)
                continue
            if not is_finished(row, record_of(episode)):
                report.repairs.append(
                    f"results.jsonl: {episode} has no scored episode record; it will run again"
                )
                del kept[episode]
                continue
            report.finished.add(episode)
        # A crash between writing the record and appending its line: rebuild the line.
        for episode in record_ids(self.run_dir):
            if episode in kept:
                continue
            record = record_of(episode)
            if record is not None and is_scored(record):
                kept[episode] = result_row(record)
                report.finished.add(episode)
                report.repairs.append(
                    f"results.jsonl: rebuilt the line of {episode} from its record"
                )
        if aside and self.results_path.exists():
            # The lines as they were, before the rewrite drops the broken ones and those of
            # the records set aside: nothing a run computed is lost.
            shutil.copyfile(self.results_path, aside[0] / RESULTS)
        if len(kept) != len(rows) or any(
            not r.startswith("results.jsonl: cut") for r in report.repairs
        ):
            self._rewrite_results(list(kept.values()))

    def _rewrite_results(self, rows: list[ResultRow]) -> None:
        # A new temporary file (never one a user left, nor a link), renamed over the file.
        write_atomic(self.results_path, "".join(row.model_dump_json() + "\n" for row in rows))

    def plan(self, episode_ids: Iterable[str], report: OpenReport) -> list[str]:
        """The episodes of ``episode_ids`` still to run, in order; drops their error lines.

        An errored episode's line is removed from results.jsonl before it runs again, so that
        every episode has exactly one line at the end.
        """
        ids = list(episode_ids)
        rerun = [e for e in ids if e in report.errored]
        if rerun:
            with self._exclusive():
                drop = set(rerun)
                rows = [r for r in self.read_results() if r.episode not in drop]
                self._rewrite_results(rows)
        return [e for e in ids if e not in report.finished]

    # ---------------------------------------------------------------- writing
    def record_episode(self, record: EpisodeRecord) -> ResultRow:
        """Write ``episodes/<id>.json`` atomically, then append its results.jsonl line.

        Returns:
            The results.jsonl line written.
        """
        row = result_row(record)
        self.record_episode_text(record.episode, fitted_record_text(record), row)
        return row

    def record_episode_text(self, episode_id: str, text: str, row: ResultRow) -> None:
        """[`record_episode`][RunStore.record_episode] for a record already made into its
        text (``fitted_record_text``) and its line (``result_row``), where it was played (a
        Ray actor): the writer does not serialise it again."""
        # Both writes under the lock: a runner opening the folder meanwhile (its repair
        # rebuilds lines from records) sees either both or neither.
        with self._exclusive():
            write_atomic(self.episode_path(episode_id), text)
            append_line_durable(self.results_path, row.model_dump_json())

    def set_status(self, status: RunStatus, failure: str | None = None) -> None:
        """Set the manifest's ``status`` (``running``, ``finished``, ``interrupted``), and the
        error that stopped the run early, if one did."""
        manifest = self.manifest or self.read_manifest()
        if manifest is None:
            raise RunStoreError(f"{self.manifest_path}: no manifest; open the run folder first")
        update: dict[str, Any] = {"status": status, "failure": failure}
        if status in ("finished", "interrupted"):
            update["finished_at"] = now_iso()
        self._write_manifest(manifest.model_copy(update=update))

    def _write_manifest(self, manifest: Manifest) -> None:
        write_atomic(self.manifest_path, manifest.model_dump_json(indent=1) + "\n")
        self.manifest = manifest

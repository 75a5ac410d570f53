"""Reading, writing and re-scoring run folders in the AgriVLN authors' layout.

The authors' code writes one folder per episode under ``runs/<experiment>/``, named
``<scene>_<number>``, holding:

- ``predict.json``: a list of ``{"time": "S'D", "action": "[FORWARD]" | null, "thought",
  "state", "judge"}``, one per step (only ``time`` and ``action`` are read);
- ``log.json``: a list of ``{"time": "S'D", "subtask_list": [{"step", "state"}, ...]}``, the
  subtask states recorded at ``time``;
- ``STL.json``: the agent's subtask list. Accepted shapes: a list (of anything, one entry per
  subtask); an object holding one under ``subtask_list``, ``subtasks``, ``STL``, ``stl`` or
  ``list``; an object with exactly one list value; or an object whose keys are all step
  numbers (``{"1": {...}, "2": {...}}``).

``log.json`` and ``STL.json`` are both needed for ISR; a folder with neither is scored without
ISR (a warning), a folder with only one of them is broken.

Re-scoring uses [`agrivln.protocol.score_episode`][], the one scoring function of agrivln.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agrivln._atomic import write_atomic
from agrivln._time import STEP_MS, parse_time_label, time_label
from agrivln.actions import AGENT_ACTIONS, Action
from agrivln.data import Dataset, Episode, load_dataset, parse_episode_name
from agrivln.evaluation._files import write_json_atomic
from agrivln.evaluation._records import EpisodeRecord
from agrivln.protocol import (
    SCORE_KEYS,
    SUBTASK_STATES,
    Answer,
    EpisodeScore,
    ProtocolConfig,
    StateRecord,
    score_episode,
)

RESCORE_KEYS: tuple[str, ...] = ("episode", *SCORE_KEYS)
"""The keys of one re-scored episode, in order (``agrivln rescore --output``)."""

_STL_KEYS: tuple[str, ...] = ("subtask_list", "subtasks", "STL", "stl", "list")


class OfficialRunError(ValueError):
    """One official episode folder cannot be read; the message names file, entry and fix.

    Attributes:
        episode: the folder name.
        file: the file at fault (``None`` for the folder).
    """

    def __init__(self, episode: str, file: Path | None, message: str) -> None:
        where = f"{file.name} of {episode}" if file is not None else f"run folder {episode}"
        super().__init__(f"{where}: {message}")
        self.episode = episode
        self.file = file


@dataclass(frozen=True)
class OfficialEpisode:
    """One episode folder of an official run, read.

    Attributes:
        episode: the folder name (``farm_12``).
        answers: the answers of predict.json, in file order (duplicates kept).
        state_records: the subtask states of log.json, in file order.
        subtask_list: the entries of STL.json, or ``None`` when there is neither log.json nor
            STL.json (no ISR).
        warnings: what is unusual but scorable (duplicate times, no subtask list).
        path: the folder.
    """

    episode: str
    answers: tuple[Answer, ...]
    state_records: tuple[StateRecord, ...]
    subtask_list: tuple[Any, ...] | None
    warnings: tuple[str, ...] = ()
    path: Path | None = None


def _load(path: Path, episode: str) -> Any:
    if not path.is_file():
        raise OfficialRunError(episode, path, "the file is missing (the run may have been cut off)")
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise OfficialRunError(episode, path, f"cannot be read ({exc})") from None
    except UnicodeDecodeError as exc:
        raise OfficialRunError(episode, path, f"is not UTF-8 text (byte {exc.start})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise OfficialRunError(
            episode,
            path,
            f"is not valid JSON ({exc.msg.removesuffix(' at')} at line {exc.lineno} column {exc.colno}); the file is "
            "probably truncated: re-run the episode or repair the file",
        ) from None


def _grid_time(value: Any, episode: str, path: Path, index: int) -> int:
    if not isinstance(value, str):
        raise OfficialRunError(
            episode, path, f'entry {index} has time {value!r}, not a string "S\'D" (e.g. "3\'4")'
        )
    try:
        time_ms = parse_time_label(value)
    except ValueError as exc:
        raise OfficialRunError(episode, path, f"entry {index}: {exc}") from None
    if time_ms % STEP_MS:
        raise OfficialRunError(
            episode,
            path,
            f"entry {index} has time {value!r}, which is off the 0.2 s grid "
            "(times are 0'0, 0'2, 0'4, ...)",
        )
    return time_ms


def _read_answers(data: Any, episode: str, path: Path) -> list[Answer]:
    if not isinstance(data, list):
        raise OfficialRunError(
            episode, path, f"holds a JSON {type(data).__name__}, not a list of steps"
        )
    answers: list[Answer] = []
    for index, item in enumerate(data):
        if not isinstance(item, dict) or "time" not in item:
            raise OfficialRunError(episode, path, f"entry {index} is not an object with a 'time'")
        time_ms = _grid_time(item["time"], episode, path, index)
        raw = item.get("action")
        if raw is None:
            action = None
        else:
            action = next((a for a in AGENT_ACTIONS if a.value == raw), None)
            if action is None:
                four = ", ".join(a.value for a in AGENT_ACTIONS)
                raise OfficialRunError(
                    episode,
                    path,
                    f"entry {index} (time {item['time']}) has action {raw!r}, which is not one of "
                    f"the four agent actions ({four}) or null",
                )
        answers.append(Answer(time_ms, action))
    return answers


def _read_states(data: Any, episode: str, path: Path) -> list[StateRecord]:
    if not isinstance(data, list):
        raise OfficialRunError(
            episode, path, f"holds a JSON {type(data).__name__}, not a list of records"
        )
    records: list[StateRecord] = []
    for index, item in enumerate(data):
        if not isinstance(item, dict) or "time" not in item:
            raise OfficialRunError(episode, path, f"entry {index} is not an object with a 'time'")
        time_ms = _grid_time(item["time"], episode, path, index)
        subtasks = item.get("subtask_list")
        if not isinstance(subtasks, list):
            raise OfficialRunError(episode, path, f"entry {index} has no list 'subtask_list'")
        states: list[str] = []
        for sub in subtasks:
            state = sub.get("state") if isinstance(sub, dict) else None
            state = state.strip().lower() if isinstance(state, str) else state
            if state not in SUBTASK_STATES:
                raise OfficialRunError(
                    episode,
                    path,
                    f"entry {index} has subtask state {state!r} (expected pending, doing or done)",
                )
            states.append(state)
        records.append(StateRecord(time_ms, tuple(states)))
    return records


def _subtask_entries(data: Any, episode: str, path: Path) -> list[Any]:
    if isinstance(data, list):
        return data
    if isinstance(data, dict):
        for key in _STL_KEYS:
            if isinstance(data.get(key), list):
                return data[key]
        lists = [v for v in data.values() if isinstance(v, list)]
        if len(lists) == 1:
            return lists[0]
        if data and all(str(k).strip().isdigit() for k in data):
            return [data[k] for k in sorted(data, key=lambda k: int(str(k)))]
    raise OfficialRunError(
        episode,
        path,
        "holds no subtask list (expected a list, or an object with a list under "
        "'subtask_list' or 'subtasks')",
    )


def read_official_episode(folder: str | Path) -> OfficialEpisode:
    """Read one episode folder of an official run (predict.json, log.json, STL.json).

    Raises:
        OfficialRunError: for a missing or truncated file, an action outside the four, a time
            off the 0.2 s grid, or an unreadable subtask list; the message says which.
    """
    folder = Path(folder)
    name = folder.name
    if not folder.is_dir():
        raise OfficialRunError(name, None, f"{folder} is not a folder")
    warnings: list[str] = []
    predict = folder / "predict.json"
    answers = _read_answers(_load(predict, name), name, predict)
    times = [a.time_ms for a in answers]
    duplicates = sorted(t for t, n in Counter(times).items() if n > 1)  # linear in the answers
    if duplicates:
        shown = ", ".join(time_label(t) for t in duplicates[:6])
        warnings.append(
            f"predict.json of {name} has more than one answer at {shown}; every entry counts, as "
            "in the official evaluator (the episode was probably run twice)"
        )
    log, stl = folder / "log.json", folder / "STL.json"
    records: list[StateRecord] = []
    subtasks: list[Any] | None = None
    if log.is_file() or stl.is_file():
        records = _read_states(_load(log, name), name, log)
        subtasks = _subtask_entries(_load(stl, name), name, stl)
    else:
        warnings.append(f"run folder {name} has no log.json and no STL.json: scored without ISR")
    return OfficialEpisode(
        episode=name,
        answers=tuple(answers),
        state_records=tuple(records),
        subtask_list=None if subtasks is None else tuple(subtasks),
        warnings=tuple(warnings),
        path=folder,
    )


def write_official_episode(
    folder: str | Path,
    answers: Sequence[Answer],
    state_records: Sequence[StateRecord],
    subtask_list: Sequence[Any] | None,
    *,
    thoughts: Sequence[str] | None = None,
) -> Path:
    """Write one episode in the authors' layout (predict.json, log.json, STL.json).

    ``predict.json`` gets ``time``, ``action`` (``null`` for no answer), ``thought`` (from
    ``thoughts`` when given), ``state`` (the subtask states of the record made after the step,
    comma-joined, when there is one) and ``judge`` (empty: judging belongs to the scorer).
    ``log.json`` gets one entry per state record with steps numbered from 1; ``STL.json`` the
    subtask list as given. With ``subtask_list=None`` only predict.json is written.

    Returns:
        The folder.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    by_time = {r.time_ms: r for r in state_records}
    predict = []
    for index, answer in enumerate(answers):
        after = by_time.get(answer.time_ms + STEP_MS)
        predict.append(
            {
                "time": time_label(answer.time_ms),
                "action": None if answer.action is None else Action(answer.action).value,
                "thought": thoughts[index]
                if thoughts is not None and index < len(thoughts)
                else "",
                "state": ", ".join(after.states) if after is not None else "",
                "judge": "",
            }
        )
    write_json_atomic(folder / "predict.json", predict, indent=2)
    if subtask_list is not None:
        log = [
            {
                "time": time_label(r.time_ms),
                "subtask_list": [{"step": i + 1, "state": s} for i, s in enumerate(r.states)],
            }
            for r in state_records
        ]
        write_json_atomic(folder / "log.json", log, indent=2)
        write_json_atomic(folder / "STL.json", list(subtask_list), indent=2)
    return folder


def write_official_from_record(folder: Path, record: EpisodeRecord, step_ms: int) -> Path:
    """The authors' files of an episode, made from its run record.

    The record holds every answer (time, action, thought) and the subtask states after each
    step, which is all ``predict.json``, ``log.json`` and ``STL.json`` hold.

    Returns:
        The folder.
    """
    steps = record.steps
    subtasks = [s.to_json() for s in record.subtask_list] or None
    answers = [Answer(s.time_ms, s.action) for s in steps]
    with_states = [s for s in steps if s.subtask_states is not None]
    records: list[StateRecord] = []
    first = with_states[0].subtask_states if with_states else None
    count = len(subtasks) if subtasks else len(first or ())
    if count:
        records.append(StateRecord(0, ("pending",) * count))
    for s in with_states:
        records.append(StateRecord(s.time_ms + step_ms, tuple(s.subtask_states or ())))
    return write_official_episode(
        folder, answers, records, subtasks, thoughts=[s.thought or "" for s in steps]
    )


@dataclass(frozen=True)
class RescoredEpisode:
    """One re-scored episode: the row plus what grouping and reports need."""

    episode: str
    scene: str
    subtask_quantity: int | None
    score: EpisodeScore

    def to_row(self) -> dict[str, Any]:
        """Exactly the keys of [`RESCORE_KEYS`][]."""
        return {"episode": self.episode, **self.score.to_record()}

    def to_group_row(self) -> dict[str, Any]:
        """The row plus ``scene`` and ``subtask_quantity``, for ``group_rows``."""
        return {**self.to_row(), "scene": self.scene, "subtask_quantity": self.subtask_quantity}


@dataclass(frozen=True)
class RescoreProblem:
    """A run folder that could not be scored."""

    episode: str
    message: str

    def __str__(self) -> str:
        return self.message


@dataclass
class RescoreResult:
    """What [`rescore_official`][] found.

    Attributes:
        scored: the scored episodes, in dataset order.
        problems: one per broken run folder (it was not scored).
        warnings: unusual but scored folders (duplicate times, no length, no subtask list).
        unscored: run folders of unlabelled episodes (the dataset has no label.json for
            them): skipped, unscored, not broken.
        config: the protocol used.
    """

    scored: list[RescoredEpisode] = field(default_factory=list)
    problems: list[RescoreProblem] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    unscored: list[str] = field(default_factory=list)
    config: ProtocolConfig = field(default_factory=ProtocolConfig)

    @property
    def rows(self) -> list[dict[str, Any]]:
        """One dict per scored episode with exactly the keys of [`RESCORE_KEYS`][]."""
        return [e.to_row() for e in self.scored]

    @property
    def ok(self) -> bool:
        """Whether every run folder was scored."""
        return not self.problems


def _run_folders(runs_dir: Path) -> list[Path]:
    return sorted(p for p in runs_dir.iterdir() if p.is_dir() and not p.name.startswith("."))


def _check_runs_level(runs_dir: Path) -> None:
    """Refuse, with the folder to pass instead, a RUNS that is not ``runs/<experiment>/``."""
    if (runs_dir / "predict.json").is_file():
        raise FileNotFoundError(
            f"runs folder {runs_dir} is one episode's run folder (it holds predict.json): pass "
            f"its parent {runs_dir.parent} as RUNS"
        )
    if (runs_dir / "manifest.json").is_file():
        official = runs_dir / "official"
        hint = (
            f"pass {official} (its official-layout files) as RUNS"
            if official.is_dir()
            else "it was run without --official-layout; its scores are in results.jsonl "
            "(agrivln report)"
        )
        raise FileNotFoundError(f"runs folder {runs_dir} is an agrivln eval run folder: {hint}")
    folders = _run_folders(runs_dir)
    if not folders:
        raise FileNotFoundError(
            f"runs folder {runs_dir} holds no episode folders (expected one <scene>_<number> "
            "folder per episode, each with predict.json)"
        )
    if not any((f / "predict.json").is_file() for f in folders) and any(
        (f / "label.json").is_file() or (f / "info.json").is_file() for f in folders
    ):
        raise FileNotFoundError(
            f"runs folder {runs_dir} is a dataset (its episode folders hold info.json and "
            "label.json, none holds predict.json): pass it as --dataset and the run folder "
            "the authors' code wrote (runs/<experiment>/) as RUNS"
        )


def rescore_official(
    runs_dir: str | Path,
    dataset_dir: str | Path | Dataset,
    config: ProtocolConfig | None = None,
) -> RescoreResult:
    """Score every episode folder of an official run against the dataset's labels.

    Args:
        runs_dir: ``runs/<experiment>/``, holding one ``<scene>_<number>`` folder per episode.
        dataset_dir: the dataset folder (only label.json and info.json are read), or a loaded
            [`Dataset`][agrivln.data.Dataset].
        config: the protocol preset; ``a2a`` by default.

    Returns:
        The scored episodes (with [`agrivln.protocol.score_episode`][]), a problem for each
        broken folder (missing or truncated file, action outside the four, time off the grid,
        episode not in the dataset or invalid there), and warnings.

    Raises:
        FileNotFoundError: when ``runs_dir`` is not a folder, holds no folders, or is one
            level too deep (an episode folder) or an ``agrivln eval`` run folder; the
            message names the folder to pass instead.
        agrivln.data.DatasetError: when the dataset folder is missing.
    """
    config = config or ProtocolConfig()
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise FileNotFoundError(f"runs folder {runs_dir} does not exist or is not a folder")
    _check_runs_level(runs_dir)
    dataset = (
        dataset_dir
        if isinstance(dataset_dir, Dataset)
        else load_dataset(dataset_dir, config=config, require_frames=False)
    )
    invalid = {p.episode: p for p in dataset.errors if p.episode is not None}
    result = RescoreResult(config=config)
    scored: list[tuple[int, RescoredEpisode]] = []
    order = {e.id: i for i, e in enumerate(dataset.episodes)}
    by_id = {e.id: e for e in dataset.episodes}
    for folder in _run_folders(runs_dir):
        parsed = parse_episode_name(folder.name)
        episode_id = parsed[0] if parsed else folder.name
        episode: Episode | None = by_id.get(episode_id)
        if episode is None and episode_id in dataset.unlabelled:
            result.unscored.append(folder.name)
            continue
        if episode is None:
            if parsed is None and any(
                (sub / "predict.json").is_file() for sub in _run_folders(folder)
            ):
                message = (
                    f"run folder {folder.name} holds episode folders itself: pass "
                    f"{folder} as RUNS (one experiment at a time)"
                )
            elif episode_id in invalid:
                message = (
                    f"run folder {folder.name}: the dataset's episode is invalid, so it cannot be "
                    f"scored: {invalid[episode_id]}"
                )
            else:
                message = (
                    f"run folder {folder.name}: episode {episode_id} is not in the dataset "
                    f"{dataset.root} (check --dataset, or remove the folder)"
                )
            result.problems.append(RescoreProblem(folder.name, message))
            continue
        try:
            official = read_official_episode(folder)
        except OfficialRunError as exc:
            result.problems.append(RescoreProblem(folder.name, str(exc)))
            continue
        result.warnings.extend(official.warnings)
        score = score_episode(
            episode.labels,
            episode.length_m,
            official.answers,
            official.state_records,
            None if official.subtask_list is None else len(official.subtask_list),
            config,
        )
        if episode.length_m is None and score.outcome != "no_stop":
            result.warnings.append(
                f"info.json of {episode.id} has no 'length': scored with the walking-speed rule "
                f"(NE = F_left x {config.walking_speed_mps} m/s)"
            )
        row = RescoredEpisode(folder.name, episode.scene, episode.subtask_quantity, score)
        scored.append((order.get(episode.id, len(order)), row))
    result.scored = [row for _, row in sorted(scored, key=lambda pair: pair[0])]
    return result


def write_rescore_jsonl(rows: Iterable[dict[str, Any]], path: str | Path) -> Path:
    """Write rows as JSON Lines (exactly the keys of [`RESCORE_KEYS`][], in order)."""
    path = Path(path)
    lines = [json.dumps({k: row[k] for k in RESCORE_KEYS}) for row in rows]
    write_atomic(path, "".join(line + "\n" for line in lines))
    return path

"""The runner: many episodes at once, the steps of one episode in order, records on disk.

One asyncio task per episode in flight, at most ``concurrency`` of them; each builds a fresh
agent ([`Agent`][agrivln.agents.Agent]) and a session ([`Session`][agrivln.protocol.Session]),
starts the agent with the instruction and frame 0 ([`EpisodeStart`][agrivln.agents.EpisodeStart]),
tells the session the agent's subtask count, then loops ``while not session.finished``:
``observation()``, ``agent.act``, ``submit``. Only the members those two interfaces declare
are used. The replay
session ends as soon as the outcome is settled (spec §8), so no model call is made past that
point, and ``score()`` applies the full rules to the answers given (the scores of the full
loop). Any exception of an episode (a ``ModelError`` after the backend's retries, a bug) is
recorded as that episode's error, never as a score; the run goes on.

SIGINT / SIGTERM: no new episode starts, the episodes in flight are cancelled (their
records are not written; they run again on resume), the manifest says ``interrupted`` and
[`RunSummary.exit_code`][] is 130 (SIGINT) or 143 (SIGTERM). A second signal exits the
process at once; every file is written atomically, so nothing is corrupted.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import errno
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, Protocol

from agrivln._atomic import write_atomic
from agrivln._text import error_sentence
from agrivln.agents import Agent, EpisodeStart, require_agent
from agrivln.data import Dataset, Episode, Observation
from agrivln.evaluation._build import after_discarded, build_episode, decided_step, result_row
from agrivln.evaluation._official import write_official_episode, write_official_from_record
from agrivln.evaluation._progress import RunProgress
from agrivln.evaluation._records import (
    DiscardedAttempt,
    EpisodeRecord,
    Manifest,
    ResultRow,
    StepRecord,
)
from agrivln.evaluation._store import OpenReport, RunStore, fitted_record_text
from agrivln.models import NO_USAGE, Usage
from agrivln.options import DEFAULT_CONCURRENCY, at_least_one
from agrivln.protocol import EpisodeScore, ProtocolConfig, ReplaySession, Session

AgentFactory = Callable[[Episode], Agent]
"""Builds a fresh agent for one episode."""

SessionFactory = Callable[[Episode], Session]
"""Builds the session of one episode; [`ReplaySession`][] under the run's protocol by
default. The session says its own kind (``replay`` or ``closed_loop``)."""


class EpisodeExecutor(Protocol):
    """Plays episodes somewhere else (Ray workers) and gives back what to record.

    The runner stays the only writer of the run folder: it records each [`PlayedText`][]
    it gets back. Cancelling [`play`][] cancels the remote work.
    """

    async def play(self, episode: Episode, on_usage: Callable[[Usage], None]) -> PlayedText:
        """Play ``episode`` to its end (again, elsewhere, if the worker playing it died).

        ``on_usage`` is called with the usage of calls as they are answered elsewhere, those
        of attempts that are discarded too; when ``play`` returns, what it was given
        adds up to the usage of the played episode plus that of its discarded attempts
        (its record's ``discarded``).
        """
        ...


class Closeable(Protocol):
    """A resource the run closes at its end, inside its event loop (the models)."""

    async def aclose(self) -> None:
        """Release connections."""
        ...


@dataclass(frozen=True)
class RunSummary:
    """What one call of [`evaluate`][] did.

    Attributes:
        run_dir: the run folder.
        selected: episodes asked for.
        already_finished: of those, finished before this call (not run again).
        finished: episodes scored by this call.
        errors: episodes that ended with an error in this call.
        interrupted: whether a signal stopped the run.
        signal_number: the signal that stopped it, if any.
        sr: mean SR over every finished episode of the selection (``None`` if none).
        ne_m: mean NE over the same episodes.
        model_calls: model calls made by this call (those of discarded attempts too).
        decision_calls: steps answered by this call (one decision each).
        input_tokens: input tokens of this call.
        output_tokens: output tokens of this call.
        cost_usd: cost of this call; ``None`` when a price is unknown.
        wall_s: wall-clock seconds.
        stopped_by: the error that stopped the run early, when one episode failed in a way
            every other episode would too (a rejected key, an unknown model, no quota):
            no new episode starts after it. ``None`` otherwise.
    """

    run_dir: Path
    selected: int
    already_finished: int
    finished: int
    errors: int
    interrupted: bool
    signal_number: int | None
    sr: float | None
    ne_m: float | None
    model_calls: int
    decision_calls: int
    input_tokens: int
    output_tokens: int
    cost_usd: float | None
    wall_s: float
    stopped_by: str | None = None
    disk_full: str | None = None
    """Why the run stopped when the disk (or the quota) was full: the failed write, as a
    sentence. Every episode recorded before it is kept; running again resumes."""
    discarded_calls: int = 0
    """Of ``model_calls``, those of attempts given up because their Ray actor died (each
    episode's record lists them under ``discarded``)."""
    replies: Mapping[str, ReplyCount] = dataclasses.field(default_factory=dict)
    """Per prompt of a module (``translate``, ``check_instruction``, ``check_subtask``), the
    replies of this call's episodes that were read and those no reader could read (summed from
    each episode record's ``agent.replies``)."""
    prompt_sources: Mapping[str, str] = dataclasses.field(default_factory=dict)
    """Where each prompt came from (a ``--prompts`` file's path; absent: the shipped one), for
    [`reply_problems`][]."""

    @property
    def kept(self) -> int:
        """Episodes of the selection finished and recorded in the run folder."""
        return self.already_finished + self.finished

    @property
    def reply_problems(self) -> tuple[str, ...]:
        """One sentence per module prompt whose replies were unreadable more often than read:
        the prompt, where it came from, and the tags its reader looks for."""
        from agrivln.agents import REPLY_TAGS

        out = []
        for name, count in sorted(self.replies.items()):
            if count.unreadable <= count.read:
                continue
            tags = REPLY_TAGS.get(name, ())
            source = self.prompt_sources.get(name, "shipped")
            out.append(
                f"the replies to the prompt {name} ({source}) could not be read in "
                f"{count.unreadable} of {count.read + count.unreadable} calls: its reader knows "
                f"the tags {', '.join(tags) or '(none listed)'}, so the prompt must ask for "
                "them (each unreadable reply is a note of its step in the episode records)"
            )
        return tuple(out)

    @property
    def exit_code(self) -> int:
        """0 when every episode finished; 130/143 after SIGINT/SIGTERM; 1 when any erred, the
        disk was full, or a module's replies were unreadable more often than read
        ([`reply_problems`][])."""
        if self.interrupted:
            return 128 + (self.signal_number or signal.SIGINT)
        return 1 if self.errors or self.disk_full or self.reply_problems else 0


class ReplyCount(NamedTuple):
    """How many replies of one prompt were read, and how many no reader could read."""

    read: int
    """Replies read."""
    unreadable: int
    """Replies no reader could read."""


def reply_counts(record: EpisodeRecord) -> dict[str, ReplyCount]:
    """The ``agent.replies`` of an episode record as counts, per prompt (a field the agents
    with language modules declare, read from the open agent section); a malformed entry (an
    agent of one's own writing something else there) counts as nothing."""
    replies = (record.agent.model_extra or {}).get("replies")
    out: dict[str, ReplyCount] = {}
    if not isinstance(replies, Mapping):
        return out
    for name, value in replies.items():
        if not isinstance(value, Mapping):
            continue
        read, unreadable = value.get("read"), value.get("unreadable")
        if (
            isinstance(read, int)
            and isinstance(unreadable, int)
            and not isinstance(read, bool)
            and not isinstance(unreadable, bool)
            and read >= 0
            and unreadable >= 0
        ):
            out[str(name)] = ReplyCount(read, unreadable)
    return out


_DISK_FULL = frozenset({errno.ENOSPC, errno.EDQUOT})


def _disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` says the disk (or the user's quota) is full."""
    return isinstance(exc, OSError) and exc.errno in _DISK_FULL


class _Interrupt:
    """SIGINT/SIGTERM handling for the duration of one run (main thread only)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, on_first: Callable[[int], None]) -> None:
        self.loop = loop
        self.on_first = on_first
        self.signal_number: int | None = None
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, _frame: Any) -> None:
        if self.signal_number is not None:
            # Second signal: leave at once. Records are atomic; a torn results line is repaired.
            os._exit(128 + signum)
        self.signal_number = signum
        self.loop.call_soon_threadsafe(self.on_first, signum)

    def __enter__(self) -> _Interrupt:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.signal_number is not None:
            # Interrupted: keep "a second signal exits at once" until the process ends.
            return
        for sig, old in self._old.items():
            signal.signal(sig, old)


@dataclass
class Played:
    """One episode played to its end, not yet written: what the runner records.

    Locally the runner records it at once; a Ray actor sends it to the driver (the only
    writer of the run folder) as a [`PlayedText`][] ([`packed`][Played.packed]).
    ``session`` is kept only in the process that played it.
    """

    record: EpisodeRecord
    """The episode's record (``episodes/<id>.json``)."""
    frames: list[tuple[str, bytes]]
    """Closed-loop frames rendered during the episode: (file name, JPEG bytes)."""
    step_usages: list[Usage]
    """The usage of each step, in order (the progress bar's per-step count)."""
    other_usage: Usage
    """The agent's usage outside the steps (its start: decomposition, translation)."""
    stops_run: bool
    """Its error would fail every other episode too (see [`run_stopping_error`][])."""
    session: Session | None = None

    @property
    def usage(self) -> Usage:
        """The usage of the played attempt: its steps' and the agent's outside them."""
        total = self.other_usage
        for usage in self.step_usages:
            total = total + usage
        return total

    def packed(self) -> PlayedText:
        """What is sent to the writer in another process (the session stays here)."""
        return PlayedText.of(
            self.record, self.frames, len(self.step_usages), self.usage, self.stops_run
        )


@dataclass(frozen=True)
class PlayedText:
    """One episode played in another process (a Ray actor), as it travels to the one writer
    of the run folder: its record already as the text the folder gets
    ([`fitted_record_text`][agrivln.evaluation._store.fitted_record_text]) and its results
    line, both made once where it was played, so the writer neither rebuilds the record's
    objects from a pickle nor serialises it again (each cost about as much as the other, per
    episode, as the JSON itself)."""

    episode: str
    """The episode's id."""
    text: str
    """The record's JSON, as ``episodes/<id>.json`` holds it."""
    row: ResultRow
    """Its results.jsonl line."""
    replies: dict[str, ReplyCount]
    """Its modules' replies, read and unreadable ([`reply_counts`][])."""
    official: bool
    """Whether the record has an official layout (a scored replay without an error)."""
    discarded_calls: int
    """The calls of its attempts that were given up (its record's ``discarded``)."""
    frames: list[tuple[str, bytes]]
    """Closed-loop frames rendered during the episode: (file name, JPEG bytes)."""
    steps: int
    """Its decision steps (the progress bar's count)."""
    usage: Usage
    """The usage of the played attempt (see [`Played.usage`][])."""
    stops_run: bool
    """Its error would fail every other episode too (see [`run_stopping_error`][])."""

    @classmethod
    def of(
        cls,
        record: EpisodeRecord,
        frames: list[tuple[str, bytes]],
        steps: int,
        usage: Usage,
        stops_run: bool,
    ) -> PlayedText:
        """The travelling form of an episode's ``record`` and the rest."""
        return cls(
            episode=record.episode,
            text=fitted_record_text(record),
            row=result_row(record),
            replies=reply_counts(record),
            official=_has_official_layout(record),
            discarded_calls=sum(d.usage.calls for d in record.discarded),
            frames=frames,
            steps=steps,
            usage=usage,
            stops_run=stops_run,
        )

    def record(self) -> EpisodeRecord:
        """The record, read back from its text."""
        return EpisodeRecord.model_validate_json(self.text)

    def with_discarded(self, discarded: Sequence[DiscardedAttempt]) -> PlayedText:
        """The same result after the attempts ``discarded`` (in its record too)."""
        if not discarded:
            return self
        record = after_discarded(self.record(), discarded)
        return PlayedText.of(record, self.frames, self.steps, self.usage, self.stops_run)


async def play_episode(
    episode: Episode,
    agent_factory: AgentFactory,
    session_factory: SessionFactory,
    method: str | None,
    on_step: Callable[[Usage], None] | None = None,
) -> Played:
    """Play one episode to its end; nothing is written (see [`record_played`][])."""
    steps: list[StepRecord] = []
    frames: list[tuple[str, bytes]] = []
    usages: list[Usage] = []
    agent: Agent | None = None
    session: Session | None = None
    error: str | None = None
    score: EpisodeScore | None = None
    closed_loop: dict[str, Any] | None = None
    stops_run = False
    try:
        agent = require_agent(agent_factory(episode))
        session = session_factory(episode)
        closed = session.kind == "closed_loop"
        await agent.start(EpisodeStart.of(episode, await _observe(session)))
        subtasks = agent.subtask_list
        session.begin(len(subtasks) if subtasks is not None and len(subtasks) else None)
        while not session.finished:
            observation = await _observe(session)
            decision = await agent.act(observation)
            session.submit(decision.action, decision.subtask_states)
            usages.append(decision.usage)
            if on_step is not None:
                on_step(decision.usage)
            steps.append(decided_step(episode, observation, decision))
            if closed and observation.image_jpeg and steps[-1].frame:
                frames.append((steps[-1].frame, observation.image_jpeg))
            # Yield once per step: an in-process model that never awaits must not hold the
            # loop (other episodes, the progress bar and signals get their turn).
            await asyncio.sleep(0)
        score = session.score()
        closed_loop = session.closed_loop_record()
    except Exception as exc:
        error = error_sentence(exc)
        score = None
        stops_run = run_stopping_error(exc)
    record = build_episode(
        episode,
        method=method,
        agent=agent,
        steps=steps,
        score=score,
        closed_loop=closed_loop,
        error=error,
    )
    other = agent.start_usage if agent is not None else NO_USAGE
    return Played(record, frames, usages, other, stops_run, session)


def record_played(
    played: Played, store: RunStore, official_layout: bool, step_ms: int
) -> ResultRow:
    """Write one played episode into the run folder (frames, record, results line, official
    files); returns its results.jsonl line. Only the driver calls it."""
    record = played.record
    episode_id = record.episode
    _write_frames(store, episode_id, played.frames)
    row = store.record_episode(record)
    if official_layout and _has_official_layout(record):
        session = played.session
        if session is not None and session.kind == "replay":
            _write_official(store, session, record)
        else:  # played elsewhere: the same files, from the record
            write_official_from_record(store.official_dir(episode_id), record, step_ms)
    return row


def _has_official_layout(record: EpisodeRecord) -> bool:
    """Whether ``record`` gets the official layout's files: a scored replay without an error."""
    return record.closed_loop is None and record.score is not None and not record.error


def _write_frames(store: RunStore, episode_id: str, frames: list[tuple[str, bytes]]) -> None:
    """The closed-loop frames rendered during an episode, each written atomically."""
    for name, jpeg in frames:
        write_atomic(store.frames_dir(episode_id) / name, jpeg)


_writer: tuple[int, ThreadPoolExecutor] | None = None


def record_played_text(
    played: PlayedText, store: RunStore, official_layout: bool, step_ms: int
) -> ResultRow:
    """[`record_played`][] for an episode played in another process: its text and line as
    they came, the record read back only for the official layout."""
    _write_frames(store, played.episode, played.frames)
    store.record_episode_text(played.episode, played.text, played.row)
    if official_layout and played.official:
        write_official_from_record(store.official_dir(played.episode), played.record(), step_ms)
    return played.row


def _records_thread() -> ThreadPoolExecutor:
    """The one thread of this process that writes records, one episode at a time.

    The writes (three ``fsync`` per episode, milliseconds each on a busy disk) never hold
    the event loop, where the other episodes' calls wait for their answers; and a record
    waiting for its turn waits in this thread's queue, not in a thread of the loop's default
    executor (``min(32, cores + 4)`` threads, 6 on two cores), where the frame reads of the
    episodes still playing would queue behind the records of those that ended together.
    Made per process (a forked child has no thread of its parent's)."""
    global _writer
    if _writer is None or _writer[0] != os.getpid():
        _writer = (os.getpid(), ThreadPoolExecutor(1, thread_name_prefix="agrivln-records"))
    return _writer[1]


async def _record(
    played: Played, store: RunStore, official_layout: bool, step_ms: int
) -> ResultRow:
    """[`record_played`][] in the records thread ([`_records_thread`][]), one episode at a
    time.

    Only a replay session goes along (the official layout is written from it): a closed-loop
    session holds a renderer bound to this thread, which must never be released in another.
    """
    session = played.session
    if session is not None and session.kind != "replay":
        played = dataclasses.replace(played, session=None)
    loop = asyncio.get_running_loop()
    return await loop.run_in_executor(
        _records_thread(), record_played, played, store, official_layout, step_ms
    )


async def _run_one(
    episode: Episode,
    agent_factory: AgentFactory,
    session_factory: SessionFactory,
    store: RunStore,
    method: str | None,
    progress: RunProgress,
    official_layout: bool,
    step_ms: int,
) -> _EpisodeDone:
    """Run one episode here and write its record; returns its results.jsonl line."""
    played = await play_episode(episode, agent_factory, session_factory, method, progress.on_step)
    progress.add_usage(played.other_usage)
    row = await _record(played, store, official_layout, step_ms)
    return _EpisodeDone(row, played.stops_run, 0, reply_counts(played.record))


async def _recorded_elsewhere(
    played: PlayedText, store: RunStore, progress: RunProgress, official_layout: bool, step_ms: int
) -> _EpisodeDone:
    """Record an episode played by an executor; its steps count in the progress as here (its
    calls were counted as they were answered: ``EpisodeExecutor.play``)."""
    for _ in range(played.steps):
        progress.on_step(NO_USAGE)
    loop = asyncio.get_running_loop()
    row = await loop.run_in_executor(
        _records_thread(), record_played_text, played, store, official_layout, step_ms
    )
    return _EpisodeDone(row, played.stops_run, played.discarded_calls, played.replies)


async def _observe(session: Session) -> Observation:
    """The session's next observation: at once when the session can make it without
    waiting (``Session.observation_now``: a replay frame the page cache holds, a closed-loop
    frame rendered already), else read in a worker thread.

    Nothing that may wait for a disk runs on the event loop's thread: a slow disk or a
    large frame holds one episode, never the loop (the other episodes, the progress bar and
    the signals). The hop to a thread and back (the executor's future, futex wake-ups, the
    loop's self-pipe, a hand-over of the GIL while the loop is busy) cost more CPU than a
    read from the page cache, so such a frame is read here. Closed-loop frames are rendered
    where the world's context lives, on this thread.
    """
    observation = session.observation_now()
    if observation is not None:
        return observation
    return await asyncio.to_thread(session.observation)


class _EpisodeDone(NamedTuple):
    row: ResultRow
    """The episode's results.jsonl line."""
    stops_run: bool
    """Its error would fail every other episode too (see ``run_stopping_error``)."""
    discarded_calls: int
    """Calls of its attempts that were given up (its Ray actor died)."""
    replies: dict[str, ReplyCount]
    """The replies of its modules' prompts, read and unreadable (``reply_counts``)."""


_FATAL_STATUS = frozenset({401, 403, 404})


def run_stopping_error(exc: BaseException) -> bool:
    """Whether an episode's error would fail every other episode of the run too.

    A rejected key (401), a forbidden model (403), an unknown model or URL (404), an exhausted
    quota and a model that cannot be built are the same for every episode: the runner stops
    starting new ones instead of recording the same error 1,560 times. Other errors (a 400 on
    one long prompt, a server that stayed down past the retries) stay per episode.
    """
    from agrivln.models import ModelConfigError, ModelQuotaError, ModelRequestError

    if isinstance(exc, ModelConfigError | ModelQuotaError):
        return True
    return isinstance(exc, ModelRequestError) and exc.status_code in _FATAL_STATUS


def _write_official(store: RunStore, session: Session, record: EpisodeRecord) -> None:
    """The authors' predict.json, log.json, STL.json under ``RUN_DIR/official/<id>/``."""
    write_official_episode(
        store.official_dir(record.episode),
        session.answers,
        session.state_records,
        [s.to_json() for s in record.subtask_list] or None,
        thoughts=[step.thought or "" for step in record.steps],
    )


def _complete_official_layout(store: RunStore, episode_ids: Sequence[str], step_ms: int) -> None:
    """Write the official files of finished episodes that lack them (a run resumed with
    ``--official-layout`` whose earlier episodes ran without it)."""
    for episode_id in episode_ids:
        if (store.official_dir(episode_id) / "predict.json").is_file():
            continue
        record = store.read_episode(episode_id)
        # Closed-loop records (with closed_loop metrics) have no official layout.
        if record is None or record.closed_loop is not None:
            continue
        if record.score is not None and not record.error:
            write_official_from_record(store.official_dir(episode_id), record, step_ms)


async def _close_all(resources: Sequence[Closeable | None]) -> None:
    seen: set[int] = set()
    for resource in resources:
        if resource is None or id(resource) in seen:
            continue
        seen.add(id(resource))
        with contextlib.suppress(Exception):
            await resource.aclose()


def _episodes_of(dataset: Dataset | Iterable[Episode]) -> list[Episode]:
    if isinstance(dataset, Dataset):
        return list(dataset.episodes)
    return list(dataset)


def _replay_sessions(protocol: ProtocolConfig) -> SessionFactory:
    """Replay under ``protocol``, with early termination (spec §8)."""

    def factory(episode: Episode) -> Session:
        return ReplaySession(episode, protocol)

    return factory


async def evaluate_async(
    dataset: Dataset | Iterable[Episode],
    agent_factory: AgentFactory,
    *,
    store: RunStore,
    concurrency: int = DEFAULT_CONCURRENCY,
    protocol: ProtocolConfig | None = None,
    session_factory: SessionFactory | None = None,
    progress: bool = True,
    method: str | None = None,
    official_layout: bool = False,
    open_report: OpenReport | None = None,
    handle_signals: bool = True,
    resources: Sequence[Closeable | None] = (),
    executor: EpisodeExecutor | None = None,
) -> RunSummary:
    """The coroutine behind [`evaluate`][] (use it from inside an event loop)."""
    problem = at_least_one(concurrency)
    if problem:
        raise ValueError(f"concurrency {problem}")
    protocol = protocol or ProtocolConfig()
    open_report = open_report or store.last_open
    if store.manifest is None or open_report is None:
        raise ValueError("open the run store first: store.open(manifest)")
    episodes = _episodes_of(dataset)
    by_id = {e.id: e for e in episodes}
    todo_ids = store.plan([e.id for e in episodes], open_report)
    todo = [by_id[i] for i in todo_ids]
    already = len(episodes) - len(todo)
    sessions = session_factory or _replay_sessions(protocol)
    if official_layout:
        todo_set = set(todo_ids)
        _complete_official_layout(
            store, [e.id for e in episodes if e.id not in todo_set], protocol.step_ms
        )
    method = method or store.manifest.method

    prior_rows = {r.episode: r for r in store.read_results() if r.episode in by_id}
    bar = RunProgress(
        total=len(episodes),
        done=already,
        rows=[r for r in prior_rows.values() if r.error is None],
        enabled=progress,
    )
    started = time.monotonic()
    queue: asyncio.Queue[Episode] = asyncio.Queue()
    for episode in todo:
        queue.put_nowait(episode)
    stop = asyncio.Event()
    tasks: set[asyncio.Task[Any]] = set()
    counts = {"finished": 0, "errors": 0, "discarded_calls": 0}
    replies: dict[str, ReplyCount] = {}
    stopped_by: str | None = None

    disk_full: str | None = None

    async def worker() -> None:
        nonlocal stopped_by, disk_full
        while not stop.is_set():
            try:
                episode = queue.get_nowait()
            except asyncio.QueueEmpty:
                return
            bar.on_start()
            try:
                if executor is None:
                    done = await _run_one(
                        episode,
                        agent_factory,
                        sessions,
                        store,
                        method,
                        bar,
                        official_layout,
                        protocol.step_ms,
                    )
                else:
                    done = await _recorded_elsewhere(
                        await executor.play(episode, bar.add_usage),
                        store,
                        bar,
                        official_layout,
                        protocol.step_ms,
                    )
            except OSError as exc:
                if not _disk_full(exc):
                    raise
                # Nothing more can be written: no new episode starts. What was recorded is
                # whole (atomic files, synced lines) and is kept; the episode in hand re-runs.
                if disk_full is None:
                    disk_full = f"{exc.strerror or exc} while recording episode {episode.id}" + (
                        f" ({exc.filename})" if exc.filename else ""
                    )
                stop.set()
                continue
            finally:
                bar.on_leave()
            row = done.row
            if done.stops_run and stopped_by is None:
                stopped_by = row.error
                stop.set()  # no new episode; those in flight end on their own
            counts["errors" if row.error else "finished"] += 1
            counts["discarded_calls"] += done.discarded_calls
            for name, count in done.replies.items():
                was = replies.get(name, ReplyCount(0, 0))
                replies[name] = ReplyCount(was.read + count.read, was.unreadable + count.unreadable)
            prior_rows[row.episode] = row
            bar.on_done(row)

    def interrupt(_signum: int) -> None:
        stop.set()
        for task in tasks:
            task.cancel()

    loop = asyncio.get_running_loop()
    handler = _Interrupt(loop, interrupt) if handle_signals else contextlib.nullcontext()
    with handler, bar:
        for _ in range(min(concurrency, len(todo))):
            tasks.add(asyncio.create_task(worker()))
        results = await asyncio.gather(*tasks, return_exceptions=True)
        await _close_all(resources)
    signum = handler.signal_number if isinstance(handler, _Interrupt) else None
    interrupted = signum is not None
    for result in results:
        if isinstance(result, BaseException) and not isinstance(result, asyncio.CancelledError):
            store.set_status("interrupted", failure=f"{type(result).__name__}: {result}")
            raise result
    try:
        if disk_full is not None:
            store.set_status("interrupted", failure=f"disk full: {disk_full}")
        elif stopped_by is not None and not interrupted:
            store.set_status("interrupted", failure=stopped_by)
        else:
            store.set_status("interrupted" if interrupted else "finished")
    except OSError as exc:
        if not _disk_full(exc):
            raise
        # The manifest keeps its last whole state ("running"); resume does not need more.
        disk_full = disk_full or f"{exc.strerror or exc} while writing the manifest"
    scored = [r for r in prior_rows.values() if r.scored]
    usage = bar.usage
    return RunSummary(
        run_dir=store.run_dir,
        selected=len(episodes),
        already_finished=already,
        finished=counts["finished"],
        errors=counts["errors"],
        interrupted=interrupted,
        signal_number=signum,
        sr=sum(r.sr or 0 for r in scored) / len(scored) if scored else None,
        ne_m=sum(r.ne_m or 0.0 for r in scored) / len(scored) if scored else None,
        model_calls=usage.calls,
        decision_calls=bar.steps,
        input_tokens=usage.input_tokens,
        output_tokens=usage.output_tokens,
        cost_usd=usage.cost_usd,
        wall_s=time.monotonic() - started,
        stopped_by=stopped_by,
        disk_full=disk_full,
        discarded_calls=counts["discarded_calls"],
        replies=replies,
    )


def evaluate(
    dataset: Dataset | Iterable[Episode],
    agent_factory: AgentFactory,
    *,
    store: RunStore,
    concurrency: int = DEFAULT_CONCURRENCY,
    protocol: ProtocolConfig | None = None,
    session_factory: SessionFactory | None = None,
    progress: bool = True,
    method: str | None = None,
    official_layout: bool = False,
    manifest: Manifest | Mapping[str, Any] | None = None,
    force: bool = False,
    handle_signals: bool = True,
    resources: Sequence[Closeable | None] = (),
    executor: EpisodeExecutor | None = None,
) -> RunSummary:
    """Run every episode of ``dataset`` not yet finished in ``store``; resume-safe.

    Args:
        dataset: a ``Dataset`` or a sequence of ``Episode``.
        agent_factory: ``factory(episode) -> Agent``; called once per episode (fresh agent).
        store: the run folder. Opened here with ``manifest`` unless already opened.
        concurrency: episodes in flight at once.
        protocol: the protocol configuration (``a2a`` by default).
        session_factory: ``factory(episode) -> Session`` (closed loop, for example); replay
            ([`agrivln.protocol.ReplaySession`][] with early termination) by default. Each
            session says its kind; the run does what that kind needs (closed-loop frames are
            saved, the official layout is written for replay only).
        progress: show a progress bar (only on a terminal).
        method: the method name written into each episode record.
        official_layout: also write the authors' per-episode files under ``RUN_DIR/official``.
        manifest: the manifest of this run ([`build_manifest`][]); needed when ``store``
            has not been opened.
        force: continue even when ``manifest`` differs from the folder's.
        handle_signals: catch SIGINT/SIGTERM as the module docstring says.
        resources: objects with an async ``aclose()`` (the models), closed at the end inside
            the run's event loop.
        executor: where the episodes are played (`EpisodeExecutor`, Ray workers);
            ``None`` plays them in this process. What is recorded is the same either way.

    Returns:
        A [`RunSummary`][]; its ``exit_code`` is what a command should exit with.

    Raises:
        RunMismatchError: the folder was made with other settings and ``force`` is false.
    """
    report = _open(store, manifest, force)
    try:
        return asyncio.run(
            evaluate_async(
                dataset,
                agent_factory,
                store=store,
                concurrency=concurrency,
                protocol=protocol,
                session_factory=session_factory,
                progress=progress,
                method=method,
                official_layout=official_layout,
                open_report=report,
                handle_signals=handle_signals,
                resources=resources,
                executor=executor,
            )
        )
    finally:
        store.close()  # the run's life is over: the folder is free for the next runner


def _open(
    store: RunStore, manifest: Manifest | Mapping[str, Any] | None, force: bool
) -> OpenReport:
    if manifest is not None:
        return store.open(manifest, force=force)
    if store.last_open is not None:
        return store.last_open
    raise ValueError("pass manifest= (build_manifest(...)) or call store.open(manifest) first")

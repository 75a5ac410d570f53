"""The one builder of the run folder's records, for the runner and the live loop alike.

Whatever plays an episode ([`evaluate`][agrivln.evaluation.evaluate] here or on Ray workers, or
``agrivln live`` on a robot) makes its records with these functions, so every record gets the
same caps on model text (`cap_text`), the same usage and cost
accounting (the steps' [`Usage`][agrivln.models.Usage] summed with the agent's start), and the
same judging of each answer against the expert's label:

- [`new_step`][] opens a step (its time and frame); [`take_decision`][] writes the
  agent's decision into it; [`judge_step`][] compares its action with the label;
  [`decided_step`][] is the three at once, for a replay or closed-loop step.
- [`build_episode`][] makes the episode's record from them; [`result_row`][] its line of
  ``results.jsonl``; [`build_manifest`][] a run's manifest.

A field added to a record is added to its model (`agrivln.evaluation._records`) and
filled here, once (docs/records.md, "Adding a field").
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agrivln._bounded import cap_strings, cap_text
from agrivln._text import error_sentence
from agrivln._time import frame_name
from agrivln.agents import Agent, Decision
from agrivln.data import Episode, Observation
from agrivln.evaluation._files import jsonable
from agrivln.evaluation._records import (
    CLOSED_LOOP_KEYS,
    AgentRecord,
    ClosedLoopRecord,
    DatasetInfo,
    DiscardedAttempt,
    EpisodeRecord,
    EpisodeUsage,
    LabelSpan,
    LiveSection,
    Manifest,
    ResultRow,
    ScoreRecord,
    SkippedEpisode,
    StepRecord,
    SubtaskEntry,
)
from agrivln.models import NO_USAGE, Usage
from agrivln.protocol import EpisodeScore, ProtocolConfig, judge_answer

if TYPE_CHECKING:
    from agrivln.data import LabelInterval

__all__ = [
    "DECIDED",
    "after_discarded",
    "build_episode",
    "build_manifest",
    "decided_step",
    "judge_step",
    "new_step",
    "now_iso",
    "result_row",
    "subtask_entries",
    "take_decision",
]

DECIDED = frozenset({"answered", "unreadable", "late"})
"""The live statuses of a step whose decision came (a decision call each)."""


def now_iso() -> str:
    """The current time, ISO-8601 in UTC, to the second."""
    return datetime.now(UTC).replace(microsecond=0).isoformat()


# ------------------------------------------------------------------------------- steps
def new_step(step: int, time_ms: int, frame: str | None = None, **live: Any) -> StepRecord:
    """A step before its decision: its number, time and frame (``frame_S'D.jpg`` of its
    time by default); a live step gives its live fields (``status``, ``tick_s`` ...)."""
    return StepRecord(
        step=step,
        time_ms=time_ms,
        time_s=time_ms / 1000,
        frame=frame_name(time_ms) if frame is None else frame,
        **live,
    )


def take_decision(record: StepRecord, decision: Decision, *, live: bool = False) -> StepRecord:
    """Write ``decision`` into ``record`` (changed in place, and returned): the reply and the
    thought capped, the states, the usage, the notes and the modules' ``extra``.

    The answer becomes the step's ``action``; for a live step it is the ``agent_action``
    (its ``action`` is what was sent, set when the command goes out).
    """
    action = decision.action
    record.prompt_hash = decision.prompt_hash
    record.raw_reply = cap_text(decision.raw_text)
    record.thought = cap_text(decision.thought)
    record.subtask_states = (
        None if decision.subtask_states is None else list(decision.subtask_states)
    )
    record.usage = decision.usage
    record.notes = [*record.notes, *decision.notes]
    # jsonable makes a new dict of a mapping (its keys as strings): no copy before or after.
    record.extra = jsonable(decision.extra) if decision.extra else {}
    if live:
        record.agent_action = action
    else:
        record.action = action
    return record


def judge_step(record: StepRecord, labels: Sequence[LabelInterval]) -> StepRecord:
    """The expert's action at the step's time and whether the step's ``action`` is correct
    (spec §3); changed in place, and returned."""
    record.expert_action = next(
        (i.action for i in labels if i.covers(record.time_ms)), None
    )
    record.correct = judge_answer(labels, record.time_ms, record.action)
    return record


def decided_step(episode: Episode, observation: Observation, decision: Decision) -> StepRecord:
    """The record of one replay or closed-loop step: opened, decided and judged."""
    record = new_step(observation.step, observation.time_ms)
    take_decision(record, decision)
    if observation.extra:
        record.observation = jsonable(observation.extra)
    return judge_step(record, episode.labels)


# ------------------------------------------------------------------------------- episodes
def subtask_entries(agent: Agent | None) -> list[SubtaskEntry]:
    """The agent's Subtask List as records (empty for an agent without one, or none)."""
    if agent is None or agent.subtask_list is None:
        return []
    return [SubtaskEntry.model_validate(jsonable(s)) for s in agent.subtask_list.to_records()]


def _agent_section(agent: Agent | None) -> AgentRecord:
    if agent is None:
        return AgentRecord()
    try:
        # Raw replies kept in it (the decomposition's) are capped as the steps' are.
        data = dict(cap_strings(jsonable(agent.episode_record())))
        hashes = agent.prompt_hashes
        if hashes and "prompt_hashes" not in data:
            data["prompt_hashes"] = jsonable(dict(hashes))
        return AgentRecord.model_validate(data)
    except Exception as exc:  # the agent's record must not cost the episode's steps
        return AgentRecord.model_validate(
            {"episode_record_error": error_sentence(exc)}
        )


def _episode_usage(start: Usage, steps: Sequence[StepRecord]) -> EpisodeUsage:
    """The episode's totals: the agent's start and every step's usage, one sum."""
    total = start
    for step in steps:
        total = total + step.usage
    return EpisodeUsage(
        model_calls=total.calls,
        decision_calls=sum(1 for s in steps if s.status is None or s.status in DECIDED),
        input_tokens=total.input_tokens,
        output_tokens=total.output_tokens,
        cost_usd=total.cost_usd,
        cache_hits=total.cache_hits,
    )


def _t_stop_s(episode: Episode) -> float | None:
    try:
        return episode.t_stop_ms / 1000
    except ValueError:  # no label (a live recording without one)
        return None


def _score(score: EpisodeScore | None) -> ScoreRecord | None:
    if score is None:
        return None
    return ScoreRecord.model_validate(
        {**score.to_record(), "warnings": list(score.warnings)}
    )


def build_episode(
    episode: Episode,
    *,
    method: str | None,
    agent: Agent | None,
    steps: Sequence[StepRecord],
    score: EpisodeScore | None,
    closed_loop: Mapping[str, Any] | None = None,
    error: str | None = None,
    live: LiveSection | None = None,
) -> EpisodeRecord:
    """The record of one episode (``episodes/<id>.json``).

    Args:
        episode: the episode played (its labels, empty for an unlabelled live recording).
        method: the method's name.
        agent: the agent that played it (``None`` when none could be made).
        steps: every step, from [`decided_step`][] or [`new_step`][].
        score: the protocol's score, or ``None`` (an error, no label).
        closed_loop: the world's metrics and paths, in closed loop.
        error: why the episode failed.
        live: what the live loop adds.
    """
    start = agent.start_usage if agent is not None else NO_USAGE
    return EpisodeRecord(
        episode=episode.id,
        scene=episode.scene,
        instruction=episode.instruction,
        instruction_words=episode.instruction_words,
        subtask_quantity=episode.subtask_quantity,
        method=method,
        error=None if error is None else error[:2000],
        labels=[
            LabelSpan(action=i.action, start_s=i.start_ms / 1000, end_s=i.end_ms / 1000)
            for i in episode.labels
        ],
        t_stop_s=_t_stop_s(episode),
        subtask_list=subtask_entries(agent),
        agent=_agent_section(agent),
        steps=list(steps),
        score=_score(score),
        usage=_episode_usage(start, steps),
        closed_loop=None
        if closed_loop is None
        else ClosedLoopRecord.model_validate(jsonable(dict(closed_loop))),
        live=live,
    )


def after_discarded(
    record: EpisodeRecord, attempts: Sequence[DiscardedAttempt]
) -> EpisodeRecord:
    """The record of an episode played again after ``attempts`` were given up (their Ray
    actor died): the same record, with them in ``discarded``. Its ``usage`` stays that of
    the attempt kept; the run's totals add theirs."""
    return record.model_copy(update={"discarded": list(attempts)})


def result_row(record: EpisodeRecord) -> ResultRow:
    """The results.jsonl line of one episode record (pure; rebuilt from the record on repair)."""
    score = record.score
    usage = record.usage
    closed = record.closed_loop
    return ResultRow(
        episode=record.episode,
        scene=record.scene,
        subtask_quantity=record.subtask_quantity,
        instruction_words=record.instruction_words,
        outcome=score.outcome if score else None,
        sr=score.sr if score else None,
        ne_m=score.ne_m if score else None,
        stop_time_s=score.stop_time_s if score else None,
        isr_done=score.isr_done if score else None,
        isr_total=score.isr_total if score else None,
        model_calls=usage.model_calls,
        input_tokens=usage.input_tokens,
        output_tokens=usage.output_tokens,
        cost_usd=usage.cost_usd,
        error=record.error,
        **(
            {f"cl_{key}": getattr(closed, key) for key in CLOSED_LOOP_KEYS}
            if closed is not None
            else {}
        ),
    )


# ------------------------------------------------------------------------------- manifest
def git_revision(start: Path | None = None) -> str | None:
    """``git rev-parse HEAD`` of the folder holding agrivln, or ``None`` when unknown."""
    import subprocess

    folder = start or Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=folder,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    rev = out.stdout.strip()
    return rev if out.returncode == 0 and rev else None


def build_manifest(
    *,
    dataset_path: str | Path,
    dataset_fingerprint: str,
    dataset_episodes: int,
    method: str,
    models: Mapping[str, str | None],
    protocol: ProtocolConfig,
    config: Mapping[str, Any],
    prompt_hashes: Mapping[str, str] | None = None,
    closed_loop: bool = False,
    skipped: Iterable[Mapping[str, Any]] = (),
    no_variant: Iterable[Mapping[str, Any]] = (),
) -> Manifest:
    """The manifest of a new run (``status`` ``running``).

    Args:
        dataset_path: the dataset folder (made absolute).
        dataset_fingerprint: [`agrivln.data.dataset_fingerprint`][] of the whole dataset.
        dataset_episodes: number of episodes loaded (skipped ones not counted).
        method: the method name (``agrivln``, ``vlm``, ``random`` ...).
        models: ``{"llm": spec or None, "vlm": spec or None}``.
        protocol: the ``ProtocolConfig`` (every field is recorded, its preset name included).
        config: every other setting (seed, concurrency, options ...).
        prompt_hashes: the hash of each prompt template the agent uses.
        closed_loop: whether episodes run in the synthetic world.
        skipped: the dataset's skipped episodes, each ``{"episode", "problem"}``.
        no_variant: the selected episodes without the ``--instruction`` variant (not run),
            each ``{"episode", "problem"}``.
    """
    from agrivln import __version__

    skipped_list = [SkippedEpisode.model_validate(jsonable(s)) for s in skipped]
    return Manifest(
        status="running",
        dataset=DatasetInfo(
            path=str(Path(dataset_path).resolve()),
            fingerprint=dataset_fingerprint,
            episodes=dataset_episodes,
            skipped=len(skipped_list),
            skipped_episodes=skipped_list,
        ),
        method=method,
        models=dict(jsonable(dict(models))),
        protocol=jsonable(protocol.to_dict()),
        config=dict(jsonable(dict(config)), closed_loop=closed_loop),
        prompt_hashes=dict(prompt_hashes or {}),
        agrivln_version=__version__,
        git_revision=git_revision(),
        started_at=now_iso(),
        finished_at=None,
        closed_loop=closed_loop,
        no_variant=[SkippedEpisode.model_validate(jsonable(e)) for e in no_variant],
    )

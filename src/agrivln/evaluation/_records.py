"""The run folder's records as pydantic models: what ``manifest.json``, each line of
``results.jsonl`` and each ``episodes/<id>.json`` hold, declared once.

Every writer builds them (the one builder, `agrivln.evaluation._build`, for the runner
and the live loop alike), every reader gets them back validated ([`RunFolder`][]), and
their JSON Schemas are published (``agrivln schema``, docs/records.md). The JSON keys are
those the run folder has always had: the models describe the files, they do not rename them.

Unknown keys are refused (``extra="forbid"``) everywhere except in the places declared open,
each typed as JSON values and said so in its docstring: the agent's own section
([`AgentRecord`][], whose fields each agent declares), a step's ``extra`` (what the
agent's modules did), a step's ``observation`` (what the session added to the frame), the
manifest's ``config`` (the recorded options, declared by the options models) and ``protocol``
(the fields of [`ProtocolConfig`][agrivln.protocol.ProtocolConfig]).

Keys marked "written only when set" below are left out of the file when they hold nothing
(``None``, or an empty list or object), as the run folder has always left them out.
"""

from __future__ import annotations

import ast
import inspect
import itertools
import re
import typing
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    JsonValue,
)

from agrivln._limits import MAX_EPISODE_MS, MAX_EPISODE_S, MAX_SUBTASKS
from agrivln.actions import Action
from agrivln.agents import AgentRecord
from agrivln.models import RecordedUsage, Usage
from agrivln.protocol import Outcome, SubtaskState

__all__ = [
    "CLOSED_LOOP_KEYS",
    "RECORDS",
    "RESULT_KEYS",
    "SCHEMA",
    "SCHEMA_V1",
    "ClosedLoopRecord",
    "DatasetInfo",
    "DiscardedAttempt",
    "EpisodeRecord",
    "EpisodeUsage",
    "LabelSpan",
    "LiveSection",
    "Manifest",
    "Override",
    "ResultRow",
    "ScoreRecord",
    "SkippedEpisode",
    "StepRecord",
    "SubtaskEntry",
    "json_schema",
    "migrate_manifest",
]

SCHEMA = "agrivln.run/2"
"""The schema id written into every manifest."""

SCHEMA_V1 = "agrivln.run/1"
"""The schema of run folders written before the records were models (agrivln 0.1.0); read
and resumed as they are ([`migrate_manifest`][])."""

RunStatus = Literal["running", "finished", "interrupted"]
"""A run's ``status``."""


def _none(value: Any) -> bool:
    return value is None


def _empty(value: Any) -> bool:
    return value is None or value == [] or value == {}


def when_set(default: Any = None) -> Any:
    """A field written only when set: ``None``, ``[]`` and ``{}`` are left out of the file."""
    if isinstance(default, list | dict):
        return Field(default_factory=type(default), exclude_if=_empty)
    return Field(default=default, exclude_if=_empty)


class Record(BaseModel):
    """The base of every record: unknown keys refused, attribute docstrings as the schema's
    descriptions (read when a schema is asked for: [`json_schema`][])."""

    model_config = ConfigDict(extra="forbid")

    def to_json(self) -> dict[str, Any]:
        """The record as plain JSON data, with the run folder's keys."""
        return self.model_dump(mode="json")


class EpisodeUsage(Record):
    """The usage of a whole episode (``episodes/<id>.json``'s ``usage``): the agent's calls
    outside the steps plus every step's, summed from the same [`Usage`][agrivln.models.Usage]
    values the steps record."""

    model_calls: int = Field(default=0, ge=0)
    """Model calls of the episode (the start's and every step's)."""
    decision_calls: int = Field(default=0, ge=0)
    """Steps answered (one decision each)."""
    input_tokens: int = Field(default=0, ge=0)
    """Input tokens of every call."""
    output_tokens: int = Field(default=0, ge=0)
    """Output tokens of every call."""
    cost_usd: float | None = None
    """Cost of every call; ``None`` when a price is unknown (never guessed)."""
    cache_hits: int = Field(default=0, ge=0)
    """Calls answered from the response cache."""


# ------------------------------------------------------------------------------- pieces
class LabelSpan(Record):
    """One interval of the expert's label, in seconds."""

    action: Action
    """The expert's action (``[WAIT]`` included)."""
    start_s: float = Field(ge=0, le=MAX_EPISODE_S)
    """Start of the interval."""
    end_s: float = Field(ge=0, le=MAX_EPISODE_S)
    """End of the interval."""


class SubtaskEntry(Record):
    """One subtask of the agent's Subtask List."""

    step: int
    """Its number, from 1."""
    subtask: str
    """What to do."""
    start_condition: str
    """When it begins."""
    end_condition: str
    """When it is done."""


class ScoreRecord(Record):
    """The protocol's verdict on one episode (spec §4 and §5)."""


    outcome: Outcome
    """``stop``, ``deviation`` or ``no_stop``."""
    sr: int = Field(ge=0, le=1)
    """Success: 1 when the navigation error is under the success distance."""
    ne_m: float = Field(ge=0)
    """Navigation error in metres."""
    stop_time_s: float = Field(ge=0, le=MAX_EPISODE_S)
    """The time of the stop or the deviation (T_stop for ``no_stop``)."""
    isr_done: int | None = Field(default=None, ge=0, le=MAX_SUBTASKS)
    """Subtasks done at the stop; ``None`` for an agent without a Subtask List."""
    isr_total: int | None = Field(default=None, ge=0, le=MAX_SUBTASKS)
    """Subtasks of the list; ``None`` for an agent without one."""
    warnings: list[str] = when_set([])
    """What the scoring noticed (written only when set)."""


class ClosedLoopRecord(Record):
    """The closed-loop metrics of an episode played in the world, with its paths."""


    success: int = Field(ge=0, le=1)
    """1 when the robot stopped within the success distance of the goal."""
    ne_m: float = Field(ge=0)
    """Distance from where the robot stopped to the goal, in metres."""
    path_length_m: float = Field(ge=0)
    """Length of the path the robot walked."""
    spl: float = Field(ge=0, le=1)
    """Success weighted by path length."""
    ndtw: float = Field(ge=0, le=1)
    """Normalised dynamic time warping against the expert's path."""
    collisions: int = Field(ge=0)
    """Steps that ran into something."""
    steps: int = Field(ge=0)
    """Steps played."""
    trajectory: list[list[float]] = when_set([])
    """The robot's poses ``[x, y, yaw_rad]``, one per step (written only when set)."""
    expert_path: list[list[float]] = when_set([])
    """The expert's path ``[x, y]`` (written only when set)."""
    goal: list[float] | None = when_set()
    """The goal ``[x, y]`` (written only when set)."""
    final_pose: list[float] | None = when_set()
    """Where the robot ended, ``[x, y, yaw_rad]`` (live runs; written only when set)."""


LiveStatus = Literal[
    "pending", "answered", "unreadable", "late", "busy", "stale_source", "error", "cancelled"
]
"""What became of a live step: ``answered`` (its command went out), ``unreadable`` (no action
could be read: a stop went out), ``late`` (decided on a frame older than the budget: not
sent), ``busy`` (the previous decision was still being made), ``stale_source`` (no fresh
frame), ``error`` (the agent raised), ``cancelled`` (the run ended while deciding),
``pending`` (the run ended before the decision came)."""


class StepRecord(Record):
    """One step of an episode (an entry of ``episodes/<id>.json``'s ``steps``).

    Replay and closed-loop steps have every field up to ``observation``; a live step adds
    the fields from ``status`` on (what became of it, its timing and its command).
    """


    step: int = Field(ge=0)
    """The step's number, from 0."""
    time_ms: int = Field(ge=0, le=MAX_EPISODE_MS)
    """The step's time in milliseconds (step x 200 ms)."""
    time_s: float = Field(ge=0, le=MAX_EPISODE_S)
    """The same time in seconds."""
    frame: str | None
    """The frame's file name (the dataset's, or ``frames/<id>/`` in closed loop)."""
    prompt_hash: str | None = None
    """The hash of the prompt template the step used."""
    raw_reply: str | None = None
    """The model's whole reply (capped at 20,000 characters with a marker)."""
    action: Action | None = None
    """The action answered (the one sent, for a live step); ``None`` when none could be read."""
    thought: str | None = None
    """The model's reasoning (capped like ``raw_reply``)."""
    subtask_states: list[SubtaskState] | None = None
    """The state of every subtask after the step; ``None`` without a Subtask List."""
    expert_action: Action | None = None
    """The expert's action at the step's time (``None`` when no label covers it)."""
    correct: bool | None = None
    """Whether the answer is correct (spec §3); ``None`` when the episode has no label."""
    usage: RecordedUsage = Usage(calls=0)
    """The usage of every model call of the step."""
    notes: list[str] = Field(default_factory=list, json_schema_extra={"default": []})
    """Anything worth recording (rejected state changes, parse problems)."""
    # A factory, not ``= []``: pydantic deep-copies a list default at every record made
    # (most of a step record's making); the schema still says the default is [].
    extra: dict[str, JsonValue] = when_set({})
    """What the agent's modules did in the step (``Decision.extra``: the state change, where
    the action was read from, a mistake check, an alarm); an open place, declared by each
    agent (written only when set)."""
    observation: dict[str, JsonValue] = when_set({})
    """What the session added to the frame (``Observation.extra``: the pose in closed loop);
    an open place (written only when set)."""
    status: LiveStatus | None = when_set()
    """Live: what became of the step."""
    tick_s: float | None = when_set()
    """Live: when the step came, seconds after the run's start."""
    frame_index: int | None = when_set()
    """Live: the number of the source's frame the step took."""
    pose: list[float] | None = when_set()
    """Live in the world: the robot's pose ``[x, y, yaw_rad]`` at the step."""
    agent_action: Action | None = when_set()
    """Live: the agent's answer, sent or not."""
    latency: dict[str, float] | None = when_set()
    """Live: ``frame_age_s``, ``model_s`` and ``end_to_end_s`` of the decision."""
    decided_at_s: float | None = when_set()
    """Live: when the decision came, seconds after the run's start."""
    command_seq: int | None = when_set()
    """Live: the number of the command the step sent."""
    error: str | None = when_set()
    """Live: the error the agent raised (written only when set)."""


class LiveSection(Record):
    """What the live loop adds to its episode record (``live``; also ``live.json``)."""


    episode: str
    """The episode's id."""
    steps: int = Field(ge=0)
    """Steps of the decision loop."""
    answered: int = Field(ge=0)
    """Steps whose decision came and was acted on."""
    commands: int = Field(ge=0)
    """Commands sent."""
    watchdog_stops: list[dict[str, JsonValue]]
    """Every stop of the watchdog: ``cause``, ``time_s``, ``since_decision_s``, ``detail``."""
    latency: dict[str, dict[str, float | int | None]]
    """``frame_age``, ``model``, ``end_to_end``: ``n``, ``p50_ms``, ``p95_ms``, ``max_ms``."""
    frames_produced: int = Field(ge=0)
    """Frames the source gave."""
    frames_dropped: int = Field(ge=0)
    """Frames never used (a newer one came first)."""
    ended_by: str
    """What ended the run."""
    sinks: list[dict[str, JsonValue]]
    """What each sink reports of itself (its name, commands, sends, delivered, failed ...)."""
    command_failures: list[str] = []
    """One sentence per sink through which the robot could not be commanded (the run then
    fails)."""
    error: str | None = None
    """The error that ended the run, if any."""
    source: str
    """The source, as described by itself."""
    budget_ms: int
    """How long a frame's evidence lasts, in milliseconds from its capture."""
    command_hz: float | None = None
    """Sends a second of the current command by each sink (0: only on change)."""
    speeds: dict[str, float]
    """``forward_m_s`` and ``turn_rate_deg_s``."""
    commands_by_cause: dict[str, int]
    """Commands sent, by cause."""
    watchdog_causes: list[str]
    """The causes a watchdog stop can have."""
    mcap: dict[str, JsonValue]
    """The MCAP file and its message counts."""
    world: dict[str, JsonValue] | None = when_set()
    """With a ``world:`` source: the source and the collisions (written only when set)."""


class DiscardedAttempt(Record):
    """An attempt at the episode that was given up because its Ray actor died (``agrivln
    eval --ray``) and played again, with the calls it made: they count in the run's totals,
    not in the episode's ``usage`` (that of the attempt kept)."""

    attempt: int = Field(ge=1)
    """Which attempt (1 is the first)."""
    reason: str
    """Why it was given up (the actor's death and its node)."""
    usage: RecordedUsage
    """The usage of its calls answered before it was given up, summed."""


class EpisodeRecord(Record):
    """The whole story of one episode (``episodes/<id>.json``)."""


    episode: str
    """The episode's id."""
    scene: str | None
    """Its scene (``farm``)."""
    instruction: str
    """The instruction the agent got."""
    instruction_words: int = Field(ge=0)
    """The instruction's number of words."""
    subtask_quantity: int | None
    """The dataset's subtask quantity, when it gives one."""
    method: str | None
    """The method."""
    error: str | None
    """Why the episode failed (``None`` when it ran to its end)."""
    labels: list[LabelSpan]
    """The expert's label (empty for an unlabelled live recording)."""
    t_stop_s: float | None = Field(ge=0, le=MAX_EPISODE_S)
    """T_stop of spec §2 (``None`` without a label)."""
    subtask_list: list[SubtaskEntry]
    """The agent's Subtask List (empty for agents without one)."""
    agent: AgentRecord
    """The agent's own section (see [`AgentRecord`][])."""
    steps: list[StepRecord]
    """Every step, in order."""
    score: ScoreRecord | None
    """The protocol's score (``None`` after an error, or without a label)."""
    usage: EpisodeUsage
    """The usage of the whole episode."""
    closed_loop: ClosedLoopRecord | None
    """The closed-loop metrics (``None`` in replay)."""
    live: LiveSection | None = when_set()
    """What the live loop adds (written only for live runs)."""
    discarded: list[DiscardedAttempt] = when_set([])
    """Attempts played and thrown away before this one because their Ray actor died
    (``--ray``), one entry each (written only when set)."""


# ------------------------------------------------------------------------------- results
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


class ResultRow(Record):
    """One line of ``results.jsonl``: an ended episode, its score and its usage.

    Closed-loop runs add the ``cl_`` metrics (each written only when set).
    """


    episode: str
    """The episode's id."""
    scene: str | None = None
    """Its scene."""
    subtask_quantity: int | None = None
    """The dataset's subtask quantity."""
    instruction_words: int | None = None
    """The instruction's number of words."""
    outcome: Outcome | None = None
    """The score's outcome (``None`` after an error)."""
    sr: int | None = Field(default=None, ge=0, le=1)
    """Success."""
    ne_m: float | None = Field(default=None, ge=0)
    """Navigation error in metres."""
    stop_time_s: float | None = Field(default=None, ge=0, le=MAX_EPISODE_S)
    """The time of the stop or the deviation."""
    isr_done: int | None = Field(default=None, ge=0, le=MAX_SUBTASKS)
    """Subtasks done."""
    isr_total: int | None = Field(default=None, ge=0, le=MAX_SUBTASKS)
    """Subtasks of the list."""
    model_calls: int = Field(default=0, ge=0)
    """Model calls of the episode."""
    input_tokens: int = Field(default=0, ge=0)
    """Input tokens."""
    output_tokens: int = Field(default=0, ge=0)
    """Output tokens."""
    cost_usd: float | None = None
    """Cost; ``None`` when a price is unknown."""
    error: str | None
    """Why the episode failed; ``None`` for a finished one."""
    cl_success: int | None = when_set()
    """Closed loop: success."""
    cl_ne_m: float | None = when_set()
    """Closed loop: distance to the goal."""
    cl_path_length_m: float | None = when_set()
    """Closed loop: path length."""
    cl_spl: float | None = when_set()
    """Closed loop: SPL."""
    cl_ndtw: float | None = when_set()
    """Closed loop: nDTW."""
    cl_collisions: int | None = when_set()
    """Closed loop: collisions."""
    cl_steps: int | None = when_set()
    """Closed loop: steps."""

    @property
    def scored(self) -> bool:
        """Whether the line holds a score (no error, SR and NE given)."""
        return self.error is None and self.sr is not None and self.ne_m is not None


RESULT_KEYS: tuple[str, ...] = tuple(
    name for name in ResultRow.model_fields if not name.startswith("cl_")
)
"""The keys of every results.jsonl line (closed-loop runs add ``cl_*`` keys)."""


# ------------------------------------------------------------------------------- manifest
class SkippedEpisode(Record):
    """An episode of the dataset that could not be loaded."""

    episode: str
    """Its id (its folder's name)."""
    problem: str
    """Why, as a sentence."""


class DatasetInfo(Record):
    """The dataset a run was made on."""

    path: str | None
    """Its folder, absolute."""
    fingerprint: str
    """SHA-256 of every episode's id, instruction, labels and length."""
    episodes: int = Field(ge=0)
    """Episodes loaded."""
    skipped: int = Field(default=0, ge=0)
    """Episodes that could not be loaded."""
    skipped_episodes: list[SkippedEpisode] = []
    """Each of them, with its problem."""


class Override(Record):
    """One ``--force`` that continued a run under other settings."""


    at: str
    """When (ISO-8601, UTC)."""
    differences: list[str]
    """Each setting that differed, ``"field: old -> new"``."""
    superseded: str | None = when_set()
    """Where the records scored under the old rules were moved (``superseded/<time>``),
    written only when some were."""


class Manifest(Record):
    """What was run, with what, and how it stands (``manifest.json``)."""


    schema_: Literal["agrivln.run/2"] = Field(default=SCHEMA, alias="schema")
    """The schema id, ``agrivln.run/2`` (a folder of ``agrivln.run/1`` is read as its
    migration)."""
    status: RunStatus
    """``running``, ``finished`` or ``interrupted``."""
    dataset: DatasetInfo
    """The dataset."""
    method: str
    """The method's name."""
    models: dict[str, str | None]
    """The model spec of each role (``llm``, ``vlm``, ``translator`` ...); ``None`` for a
    role the method does not use."""
    protocol: dict[str, JsonValue]
    """Every field of [`ProtocolConfig`][agrivln.protocol.ProtocolConfig], the preset's ``name``
    included; an open place, declared by that class."""
    config: dict[str, JsonValue]
    """Every recorded setting under its field's name (declared by the options models:
    [`EvalOptions`][agrivln.evaluation.EvalOptions] and the live options), and ``closed_loop``; an
    open place."""
    prompt_hashes: dict[str, str] = {}
    """SHA-256 of every prompt template the agent uses, by name."""
    agrivln_version: str | None = None
    """The agrivln that made the run."""
    git_revision: str | None = None
    """``git rev-parse HEAD`` of that agrivln, or ``None``."""
    started_at: str | None = None
    """When the run began (ISO-8601, UTC)."""
    resumed_at: str | None = when_set()
    """When it was last resumed (written only when it was)."""
    finished_at: str | None = None
    """When it ended; ``None`` while it runs."""
    closed_loop: bool = False
    """Whether the episodes ran in the synthetic world."""
    overrides: list[Override] = when_set([])
    """What ``--force`` accepted, when (written only when set)."""
    failure: str | None = when_set()
    """The error that stopped the run early (written only when set)."""
    no_variant: list[SkippedEpisode] = when_set([])
    """The selected episodes whose ``info.json`` has no ``--instruction`` variant, each with
    why (not run; written only when there are some)."""

    model_config = ConfigDict(
        extra="forbid",
        validate_by_name=True,
        validate_by_alias=True,
        serialize_by_alias=True,
    )

    @property
    def schema_id(self) -> str:
        """The schema id (`SCHEMA`)."""
        return self.schema_


def migrate_manifest(data: dict[str, Any]) -> dict[str, Any]:
    """A manifest of schema ``agrivln.run/1`` (release 0.1.0) as ``agrivln.run/2``.

    The keys of the two are the same; what changed is what the records promise (every record
    validates as its model, live records carry the same caps and usage as the runner's), so
    the migration is the schema id. Other manifests are returned as they are.
    """
    if data.get("schema") == SCHEMA_V1:
        return {**data, "schema": SCHEMA}
    return data


RECORDS: dict[str, type[BaseModel]] = {
    "manifest": Manifest,
    "result": ResultRow,
    "episode": EpisodeRecord,
    "step": StepRecord,
}
"""The run folder's records by the name ``agrivln schema`` takes: ``manifest``
(``manifest.json``), ``result`` (a line of ``results.jsonl``), ``episode``
(``episodes/<id>.json``), ``step`` (one of its steps)."""


def json_schema(name: str) -> dict[str, Any]:
    """The JSON Schema of the record ``name`` (one of [`RECORDS`][]), as published in
    ``docs/schemas/<name>.schema.json``: what agrivln's readers accept.

    Raises:
        KeyError: for another name (the message lists the known ones).
    """
    try:
        model = RECORDS[name]
    except KeyError:
        raise KeyError(f"no record {name!r}; choose one of {', '.join(RECORDS)}") from None
    schema = _plain_descriptions(_with_attribute_docs(model.model_json_schema(), model))
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"urn:agrivln:run:{SCHEMA.rsplit('/', 1)[-1]}:{name}",
        **schema,
    }


def attribute_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of ``cls``'s own body (the string literal right after
    ``name: type``), cleaned as ``inspect.cleandoc`` cleans it: what pydantic's
    ``use_attribute_docstrings`` reads.

    The records leave that setting off and their schema asks this instead: pydantic reads the
    docstrings when each class is made, by searching the frames of the import in progress,
    about 0.25 s of CPU in every process that imports the records (each Ray episode actor,
    every command), for descriptions that only a schema shows.
    """
    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    for field, after in itertools.pairwise(body):
        if (
            isinstance(field, ast.AnnAssign)
            and isinstance(field.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[field.target.id] = inspect.cleandoc(after.value.value)
    return docs


def _models_in(model: type[BaseModel]) -> list[type[BaseModel]]:
    """``model`` and every model its fields hold, at any depth (each once)."""
    found: list[type[BaseModel]] = []
    todo: list[Any] = [model]
    while todo:
        kind = todo.pop()
        if isinstance(kind, type) and issubclass(kind, BaseModel):
            if kind in found:
                continue
            found.append(kind)
            todo.extend(f.annotation for f in kind.model_fields.values())
        else:
            todo.extend(typing.get_args(kind))
    return found


def _with_attribute_docs(schema: dict[str, Any], model: type[BaseModel]) -> dict[str, Any]:
    """``schema`` (``model``'s) with each model field's attribute docstring as its
    ``description`` (the model's own properties and those of its ``$defs``), keys sorted as
    pydantic sorts them."""
    defs = schema.get("$defs", {})
    for cls in _models_in(model):
        node = schema if cls is model else defs.get(cls.__name__)
        if not isinstance(node, dict):
            continue
        docs: dict[str, str] = {}
        for base in reversed(cls.__mro__):  # a subclass's docstring over its parent's
            if issubclass(base, BaseModel) and base is not BaseModel:
                docs.update(attribute_docs(base))
        properties = node.get("properties", {})
        for name, info in cls.model_fields.items():
            key = info.alias or name
            entry = properties.get(key)
            # As pydantic: a field's docstring over the description its type brings along
            # (a Usage field's own sentence, not Usage's), an explicit one over both.
            if isinstance(entry, dict) and info.description is None and name in docs:
                properties[key] = dict(sorted({**entry, "description": docs[name]}.items()))
    return schema


_CROSS_REFERENCE = re.compile(r"\[(`[^`\]]+`)\]\[[^\]]*\]")


def _plain_descriptions(node: Any) -> Any:
    """``node`` with the manual's cross-references (``[`Usage`][agrivln.models.Usage]``) in
    its descriptions written as the plain code they show (`` `Usage` ``): a schema's reader
    has no manual to link into."""
    if isinstance(node, dict):
        return {
            key: _CROSS_REFERENCE.sub(r"\1", value)
            if key == "description" and isinstance(value, str)
            else _plain_descriptions(value)
            for key, value in node.items()
        }
    if isinstance(node, list):
        return [_plain_descriptions(item) for item in node]
    return node

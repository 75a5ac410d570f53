"""Evaluation at scale: the concurrent runner, the run folder (manifest, per-episode records,
results.jsonl, resume and repair; read by the report and the viewer through
[`read_run`][agrivln.evaluation.read_run]) and the import of official AgriVLN run folders.

A run is ``store.open(build_manifest(...))`` then ``evaluate(dataset, factory, store=store)``;
the same two calls on the same folder resume it.
"""

from agrivln.evaluation._build import (
    build_episode,
    build_manifest,
    decided_step,
    git_revision,
    judge_step,
    new_step,
    result_row,
    subtask_entries,
    take_decision,
)
from agrivln.evaluation._command import run_eval
from agrivln.evaluation._files import jsonable
from agrivln.evaluation._official import (
    read_official_episode,
    rescore_official,
    write_official_episode,
)
from agrivln.evaluation._options import (
    CONFIG_DEFAULTS,
    RUNTIME_KEYS,
    EvalOptions,
    EvalSetupError,
)
from agrivln.evaluation._records import (
    RECORDS,
    RESULT_KEYS,
    ClosedLoopRecord,
    EpisodeRecord,
    EpisodeUsage,
    LabelSpan,
    LiveSection,
    Manifest,
    ResultRow,
    ScoreRecord,
    StepRecord,
    SubtaskEntry,
    json_schema,
)
from agrivln.evaluation._run_folder import (
    RunFolder,
    RunFolderError,
    read_lines,
    read_run,
)
from agrivln.evaluation._runner import (
    AgentFactory,
    ReplyCount,
    RunSummary,
    SessionFactory,
    evaluate,
    evaluate_async,
)
from agrivln.evaluation._setup import load_method_models
from agrivln.evaluation._store import (
    OpenReport,
    RunMismatchError,
    RunStore,
    RunStoreError,
)

__all__ = [
    "CONFIG_DEFAULTS",
    "RECORDS",
    "RESULT_KEYS",
    "RUNTIME_KEYS",
    "AgentFactory",
    "ClosedLoopRecord",
    "EpisodeRecord",
    "EpisodeUsage",
    "EvalOptions",
    "EvalSetupError",
    "LabelSpan",
    "LiveSection",
    "Manifest",
    "OpenReport",
    "ReplyCount",
    "ResultRow",
    "RunFolder",
    "RunFolderError",
    "RunMismatchError",
    "RunStore",
    "RunStoreError",
    "RunSummary",
    "ScoreRecord",
    "SessionFactory",
    "StepRecord",
    "SubtaskEntry",
    "build_episode",
    "build_manifest",
    "decided_step",
    "evaluate",
    "evaluate_async",
    "git_revision",
    "json_schema",
    "jsonable",
    "judge_step",
    "load_method_models",
    "new_step",
    "read_lines",
    "read_official_episode",
    "read_run",
    "rescore_official",
    "result_row",
    "run_eval",
    "subtask_entries",
    "take_decision",
    "write_official_episode",
]

"""Evaluation at scale: the concurrent runner, the run folder (manifest, per-episode records,
results.jsonl, resume and repair) and the import of official AgriVLN run folders.

A run is ``store.open(build_manifest(...))`` then ``evaluate(dataset, factory, store=store)``;
the same two calls on the same folder resume it.
"""

from agrivln.evaluation._command import episode_seed, load_method_models, run_eval
from agrivln.evaluation._files import jsonable
from agrivln.evaluation._official import (
    read_official_episode,
    rescore_official,
    write_official_episode,
)
from agrivln.evaluation._options import (
    RUNTIME_KEYS,
    EvalOptions,
    EvalSetupError,
    ModelFlags,
    Option,
    at_least_one,
    declared_options,
    option,
    option_problems,
    options_model,
    positive_seconds,
)
from agrivln.evaluation._progress import RunProgress
from agrivln.evaluation._runner import (
    AgentFactory,
    RunSummary,
    SessionFactory,
    evaluate,
    evaluate_async,
    subtask_records,
)
from agrivln.evaluation._store import (
    CLOSED_LOOP_KEYS,
    RESULT_KEYS,
    SCHEMA,
    OpenReport,
    RunMismatchError,
    RunStore,
    RunStoreError,
    build_manifest,
    compare_manifests,
    git_revision,
    result_row,
)

__all__ = [
    "CLOSED_LOOP_KEYS",
    "RESULT_KEYS",
    "RUNTIME_KEYS",
    "SCHEMA",
    "AgentFactory",
    "EvalOptions",
    "EvalSetupError",
    "ModelFlags",
    "OpenReport",
    "Option",
    "RunMismatchError",
    "RunProgress",
    "RunStore",
    "RunStoreError",
    "RunSummary",
    "SessionFactory",
    "at_least_one",
    "build_manifest",
    "compare_manifests",
    "declared_options",
    "episode_seed",
    "evaluate",
    "evaluate_async",
    "git_revision",
    "jsonable",
    "load_method_models",
    "option",
    "option_problems",
    "options_model",
    "positive_seconds",
    "read_official_episode",
    "rescore_official",
    "result_row",
    "run_eval",
    "subtask_records",
    "write_official_episode",
]

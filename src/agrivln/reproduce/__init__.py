"""``agrivln reproduce``: the AgriVLN paper's experiments and the follow-ups' in one resumable
command, priced before it runs, with the published figures beside ours.

[`run_reproduce`][] plans the experiments ([`EXPERIMENTS`][]), plays a small sample of each
run to measure its calls and tokens, prices the rest, asks once, plays every run as an ordinary
``agrivln eval`` run folder, and writes the tables (published, ours, difference) and figures.
"""

from agrivln.reproduce._estimate import ROUGH_TOKENS, Estimate
from agrivln.reproduce._options import DEFAULT_SAMPLE, FORMATS, ReproduceOptions
from agrivln.reproduce._plan import (
    EXPERIMENTS,
    MI_VARIANTS,
    SETTINGS,
    ExperimentPlan,
    PlanInputs,
    PublishedSetting,
    RunPlan,
    plan_experiments,
)
from agrivln.reproduce._run import (
    EXIT_NOT_CONFIRMED,
    MISTAKES_DATASET,
    RUNS,
    STATE_FILE,
    ReproduceError,
    ReproduceResult,
    run_reproduce,
    write_tables,
)

__all__ = [
    "DEFAULT_SAMPLE",
    "EXIT_NOT_CONFIRMED",
    "EXPERIMENTS",
    "FORMATS",
    "MISTAKES_DATASET",
    "MI_VARIANTS",
    "ROUGH_TOKENS",
    "RUNS",
    "SETTINGS",
    "STATE_FILE",
    "Estimate",
    "ExperimentPlan",
    "PlanInputs",
    "PublishedSetting",
    "ReproduceError",
    "ReproduceOptions",
    "ReproduceResult",
    "RunPlan",
    "plan_experiments",
    "run_reproduce",
    "write_tables",
]

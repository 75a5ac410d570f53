"""The settings of ``agrivln reproduce``, each declared once (its flags derive from them)."""

from __future__ import annotations

from pathlib import Path

from agrivln.options import (
    ModelFlags,
    at_least_one,
    concurrency_option,
    non_negative,
    option,
    option_problems,
    options_model,
    split_values,
)
from agrivln.reproduce._plan import EXPERIMENTS

FORMATS: tuple[str, ...] = ("md", "csv", "json", "latex")
"""The table formats, as ``agrivln report --format``."""

DEFAULT_SAMPLE = 2
"""Episodes per run played first to measure calls and tokens (kept: the run resumes past them)."""


def _known_experiments(values: tuple[str, ...]) -> str | None:
    unknown = [v for v in values if v not in EXPERIMENTS]
    if unknown:
        return f"{','.join(unknown)}: unknown; choose from {', '.join(EXPERIMENTS)}"
    return None


def _known_setting(value: str) -> str | None:
    if value not in ("paper", "leaderboard"):
        return f"{value!r}: use paper or leaderboard"
    return None


def _known_format(value: str) -> str | None:
    if value not in FORMATS:
        return f"{value!r}: use one of {', '.join(FORMATS)}"
    return None


@options_model
class ReproduceOptions(ModelFlags):
    """One ``agrivln reproduce`` invocation: the experiments, where their run folders go, the
    price check, and the model flags of ``agrivln eval`` (``--llm`` and ``--vlm`` replace
    every experiment's published models; each replacement is printed as a departure)."""

    dataset: Path = option(flag="--dataset", help="A2A-format dataset folder (A2A or a world one).")
    out: Path = option(
        flag="--out",
        help="Folder of the experiments' run folders (runs/), tables and figures; a second "
        "call resumes it.",
    )
    experiments: tuple[str, ...] = option(
        default=(),
        flag="--experiments",
        help=f"Which experiments (comma-separated): {', '.join(EXPERIMENTS)}; default: every "
        "one but ablation-vlm (which needs --vlms).",
        check=_known_experiments,
        form="many",
    )
    vlms: tuple[str, ...] = option(
        default=(),
        flag="--vlms",
        help="The VLMs of ablation-vlm, comma-separated (SPEC,SPEC,...).",
        form="many",
    )
    setting: str = option(
        default="paper",
        flag="--setting",
        help="Published setting of the paper's experiments when --llm/--vlm are not given: "
        "paper (GPT-4.1 mini for both roles) or leaderboard (GPT-4.1 for the Subtask List).",
        check=_known_setting,
    )
    concurrency: int = concurrency_option()
    sample: int = option(
        default=DEFAULT_SAMPLE,
        flag="--sample",
        help="Episodes per run played first to measure calls and tokens (the first episodes "
        "of the real run folders: kept, never paid twice).",
        check=at_least_one,
    )
    use_sample: bool = option(
        default=True,
        flag="--no-sample",
        help="With --dry-run: estimate from the dataset and the price table alone (no call).",
        form="switch_off",
    )
    budget_usd: float | None = option(
        default=None,
        flag="--budget-usd",
        help="Refuse to run when the estimated cost exceeds this many dollars.",
        check=non_negative,
    )
    dry_run: bool = option(
        default=False, flag="--dry-run", help="Print the estimate (after the sample) and stop."
    )
    yes: bool = option(
        default=False,
        flag="--yes",
        help="Run without asking (a run with no terminal and no --yes stops after the estimate).",
    )
    view: bool = option(
        default=False,
        flag="--view",
        help="Also write the viewer site of every played run into OUT/site, the published "
        "figures beside ours on its first page (a page per episode and run: large for A2A).",
    )
    format: str = option(
        default="md", flag="--format", help=f"Table format: {', '.join(FORMATS)}.",
        check=_known_format,
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "experiments", split_values(tuple(self.experiments)))
        object.__setattr__(self, "vlms", split_values(tuple(self.vlms)))

    @property
    def chosen(self) -> tuple[str, ...]:
        """The experiments to run: those given, else every one ``--vlms`` allows."""
        if self.experiments:
            return self.experiments
        return tuple(e for e in EXPERIMENTS if e != "ablation-vlm" or self.vlms)

    def problems(self) -> list[str]:
        """Every setting that fails its check, as ``"<flag> <problem>"``."""
        problems = option_problems(self)
        if not self.use_sample and not self.dry_run:
            problems.append("--no-sample needs --dry-run (a run always measures its sample)")
        return problems

"""``agrivln data check|stats|frames|depth`` and ``agrivln rescore``.

Exit status: 0 when all went well; 1 when ``data check`` found an error, ``data frames``
could not read a video, or ``rescore`` met a broken run folder; 2 for bad arguments (a missing
folder, a bad ``--size`` or ``--protocol``).
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from agrivln.agents import DEFAULT_DEPTH_ESTIMATOR
from agrivln.cli._common import refuse_contradicting_cache_flags
from agrivln.cli._options import options_command, refuse_problems
from agrivln.options import (
    base_url_option,
    cache_path_option,
    non_negative,
    option,
    options_model,
    protocol_option,
    server_urls,
    servers_for,
    size_option,
    use_cache_option,
    within,
)

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator

    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from agrivln.data import DatasetStats
    from agrivln.data._stats import Summary
    from agrivln.evaluation._official import RescoreResult
    from agrivln.protocol import ProtocolConfig

data_app = typer.Typer(
    name="data",
    help="Check, describe and prepare A2A-format datasets.",
    no_args_is_help=True,
)


def _folder(help: str) -> Any:
    """The folder a ``data`` command reads (its argument)."""
    return option(flag="DIRECTORY", help=help, positional=True)


def _as_json(help: str) -> Any:
    """``--json``: the result as JSON instead of tables."""
    return option(default=False, flag="--json", help=help)


def _console() -> Console:
    from rich.console import Console

    # No markup: messages hold brackets ("[start, end]", "[FORWARD]") that rich would eat.
    return Console(highlight=False, soft_wrap=True, markup=False)


def _config(name: str) -> ProtocolConfig:
    """The preset ``name`` (checked by ``--protocol``'s own check before)."""
    from agrivln.protocol import ProtocolConfig

    return ProtocolConfig.preset(name)


@contextmanager
def _counting_bar(
    console: Console, label: str
) -> Iterator[tuple[Progress, Callable[[int, int], None]]]:
    """A progress bar of items done out of a total, and its ``advance(done, total)``."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    with Progress(
        TextColumn("{task.description}"),  # the console has markup off: no style tags
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    ) as bar:
        task = bar.add_task(label, total=None)

        def advance(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        yield bar, advance


def _fail_usage(message: str) -> None:
    typer.echo(f"Error: {message}", err=True)
    raise typer.Exit(2)


@options_model
class CheckOptions:
    """One ``agrivln data check``."""

    directory: Path = _folder("The dataset folder (holding farm_1/, ...).")
    as_json: bool = _as_json("Print the problems as a JSON list.")
    protocol: str = protocol_option()


def _check(options: CheckOptions) -> None:
    """Report every problem of every episode; exit 0 only when there is no error.

    Every frame the decision loop needs is decoded. Warnings (a missing 'length', a scene
    outside A2A's six, an unlabelled episode without label.json) are printed but do not fail
    the check.
    """
    from rich.markup import escape

    from agrivln.data import DatasetError, check_dataset

    refuse_problems(options)
    directory, as_json = options.directory, options.as_json
    config = _config(options.protocol)
    try:
        dataset = check_dataset(directory, config=config)
    except DatasetError as exc:
        _fail_usage(str(exc))
    if as_json:
        typer.echo(json.dumps([p.to_dict() for p in dataset.problems], indent=2))
    else:
        console = _console()
        for problem in dataset.problems:
            style = "red" if problem.is_error else "yellow"
            console.print(f"[{style}]{problem.severity}[/]: {escape(str(problem))}", markup=True)
        n_err, n_warn = len(dataset.errors), len(dataset.warnings)
        unlabelled = (
            f", {len(dataset.unlabelled)} unlabelled (no label.json: not scored until one is added)"
            if dataset.unlabelled
            else ""
        )
        console.print(
            f"{len(dataset.episodes)} episode(s) loaded, {len(dataset.skipped)} skipped"
            f"{unlabelled}; {n_err} error(s), {n_warn} warning(s) (protocol {config.name})"
        )
    raise typer.Exit(1 if dataset.errors else 0)


data_app.command("check")(options_command(CheckOptions, _check))


def _summary_row(
    table: Table, name: str, summary: Summary, digits: int = 1, whole: bool = False
) -> None:
    if summary.n == 0:
        table.add_row(name, "0", "-", "-", "-")
        return
    ends = 0 if whole else digits
    table.add_row(
        name,
        str(summary.n),
        f"{summary.min:.{ends}f}",
        f"{summary.mean:.{digits}f}",
        f"{summary.max:.{ends}f}",
    )


def print_stats(stats: DatasetStats, console: Console) -> None:
    """Print [`DatasetStats`][agrivln.data.DatasetStats] as rich tables and a text histogram."""
    from rich.table import Table

    scenes = Table(title=f"Episodes per scene ({stats.episodes} in all)")
    scenes.add_column("scene")
    scenes.add_column("episodes", justify="right")
    for scene, count in stats.episodes_per_scene.items():
        scenes.add_row(scene, str(count))
    console.print(scenes)

    figures = Table(title="Figures")
    for column in ("figure", "n", "min", "mean", "max"):
        figures.add_column(column, justify="left" if column == "figure" else "right")
    _summary_row(figures, "instruction (words)", stats.instruction_words, 1, whole=True)
    _summary_row(figures, "trajectory length (m)", stats.length_m, 2)
    _summary_row(figures, "duration T_stop (s)", stats.duration_s, 1)
    console.print(figures)
    if stats.length_missing:
        console.print(f"{stats.length_missing} episode(s) have no 'length'.")

    console.print("Instruction length (words):")
    peak = max((b.count for b in stats.instruction_histogram), default=0)
    for b in stats.instruction_histogram:
        bar = "#" * (round(b.count / peak * 40) if peak else 0)
        label = f"{b.low}" if b.low == b.high else f"{b.low}-{b.high}"
        console.print(f"  {label:>9} | {bar} {b.count}")

    if stats.subtask_quantity:
        quantities = Table(title="Subtask quantity")
        quantities.add_column("subtasks", justify="right")
        quantities.add_column("episodes", justify="right")
        for quantity, count in stats.subtask_quantity.items():
            quantities.add_row(quantity, str(count))
        if stats.subtask_quantity_missing:
            quantities.add_row("not given", str(stats.subtask_quantity_missing))
        console.print(quantities)
    else:
        console.print("Subtask quantity: not given by this dataset.")

    if stats.beside_a2a:
        beside = Table(title="Beside A2A (published figures)")
        for column in ("figure", "this dataset", "A2A", "source"):
            beside.add_column(column, justify="left" if column in ("figure", "source") else "right")
        for row in stats.beside_a2a:
            unit = f" {row.unit}" if row.unit in ("m",) else ""
            digits = 0 if row.metric == "episodes" else (2 if row.unit == "m" else 1)
            mine = "-" if row.dataset is None else f"{row.dataset:.{digits}f}{unit}"
            beside.add_row(row.figure, mine, f"{row.published:.{digits}f}{unit}", row.source)
        console.print(beside)
        for key, title in dict.fromkeys((r.source, r.source_title) for r in stats.beside_a2a):
            console.print(f"  {key}: {title}")

    actions = Table(title="Share of labelled time per action")
    actions.add_column("action")
    actions.add_column("time (s)", justify="right")
    actions.add_column("share", justify="right")
    for action, share in stats.action_share.items():
        actions.add_row(action, f"{stats.action_time_s[action]:.1f}", f"{share:.1%}")
    console.print(actions)


@options_model
class StatsOptions:
    """One ``agrivln data stats``."""

    directory: Path = _folder("The dataset folder.")
    as_json: bool = _as_json("Print the statistics as JSON.")
    bin_words: int = option(
        default=0,
        flag="--bin-words",
        help="Histogram bin width in words (0: automatic).",
        check=non_negative,
    )
    figures: Path | None = option(
        default=None,
        flag="--figures",
        help="Also write the distributions of instruction length and subtask quantity "
        "(PNG and PDF) into DIR.",
    )


def _stats(options: StatsOptions) -> None:
    """Episodes per scene, instruction length, subtask quantity, length, duration, actions.

    Only info.json and label.json are read; episodes with an error there are left out (run
    `agrivln data check` to see why).
    """
    from agrivln.data import DatasetError, dataset_stats, load_dataset

    refuse_problems(options)
    directory, figures = options.directory, options.figures
    try:
        dataset = load_dataset(directory, require_frames=False)
    except DatasetError as exc:
        _fail_usage(str(exc))
    if not dataset.episodes:
        for problem in dataset.errors:
            typer.echo(f"error: {problem}", err=True)
        typer.echo(f"error: no episode of {directory} could be read; nothing to describe", err=True)
        raise typer.Exit(1)
    result = dataset_stats(dataset, bin_words=options.bin_words or None)
    if figures is not None:
        from agrivln.cli._common import output_folder
        from agrivln.report import write_dataset_figures

        written = write_dataset_figures(dataset, output_folder(figures, "--figures"))
        typer.echo(f"wrote {len(written)} figure file(s) to {figures}", err=True)
    if options.as_json:
        typer.echo(result.model_dump_json(indent=2))
        return
    console = _console()
    print_stats(result, console)
    if dataset.skipped:
        console.print(
            f"{len(dataset.skipped)} episode(s) left out because of errors: "
            f"{', '.join(dataset.skipped[:10])}{' ...' if len(dataset.skipped) > 10 else ''}"
        )


data_app.command("stats")(options_command(StatsOptions, _stats))


@options_model
class FramesOptions:
    """One ``agrivln data frames``."""

    directory: Path = _folder("The dataset folder (or one episode folder).")
    size: tuple[int, int] = size_option(default=(640, 360), help="Frame size WIDTHxHEIGHT.")
    quality: int = option(default=90, flag="--quality", help="JPEG quality.", check=within(1, 100))


def _frames(options: FramesOptions) -> None:
    """Extract the 0.2 s frames of each episode video into frames/frame_S'D.jpg.

    Idempotent: frames already there, readable and of the requested size are kept.
    """
    from agrivln.data import DatasetError, extract_frames

    refuse_problems(options)
    frame_size = options.size
    console = _console()
    with _counting_bar(console, "frames") as (bar, advance):
        try:
            result = extract_frames(
                options.directory, frame_size, jpeg_quality=options.quality, progress=advance
            )
        except DatasetError as exc:
            bar.stop()
            _fail_usage(str(exc))
    for problem in result.problems:
        console.print(f"error: {problem}")
    console.print(
        f"{len(result.episodes)} video(s): {result.written} frame(s) written, "
        f"{result.kept} already present, at {frame_size[0]}x{frame_size[1]}"
    )
    if not result.episodes and not result.problems:
        console.print("No episode folder holds a video (.mp4, .avi or .mov).")
    raise typer.Exit(1 if result.problems else 0)


data_app.command("frames")(options_command(FramesOptions, _frames))


@options_model
class MistakesOptions:
    """One ``agrivln data mistakes``."""

    directory: Path = _folder("The dataset folder to derive A2A-MI from.")
    out: Path = option(flag="--out", help="The new dataset folder (must not exist).")
    kinds: str = option(
        default="adjective,noun,verb",
        flag="--kinds",
        help="Kinds of mistake, comma-separated: adjective (MIa), noun (MIn), verb (MIv).",
    )
    seed: int = option(default=0, flag="--seed", help="Seed of the rules' choices.")
    llm: str | None = option(
        default=None,
        flag="--llm",
        help="Ask this model for each mistake (e.g. openai:gpt-4.1-mini); default: rules only.",
    )
    base_url: tuple[str, ...] = base_url_option(roles=("llm",))
    use_cache: bool = use_cache_option()
    cache_path: Path | None = cache_path_option()

    def __post_init__(self) -> None:
        object.__setattr__(self, "base_url", server_urls(self.base_url))


def _mistakes(options: MistakesOptions) -> None:
    """Write a copy of a dataset whose info.json files gain MIa, MIn and MIv.

    Each is the instruction with one mistake of its kind inserted, checked to differ from the
    original in exactly one place: on world episodes one word the world recorded (a colour, a
    noun, a turn's side), on others by --llm or the rules. Frames and videos are linked, not
    copied. OUT/mistakes.jsonl says what was changed in each episode.
    """
    from agrivln.agents import make_mistake_dataset
    from agrivln.data import MISTAKE_KEYS, WORLD_SOURCE, DatasetError
    from agrivln.models import ModelConfigError, ModelSettings, load_model

    refuse_problems(options)
    refuse_contradicting_cache_flags(not options.use_cache, options.cache_path)
    directory, out, llm = options.directory, options.out, options.llm
    kind_list = [k.strip() for k in options.kinds.split(",") if k.strip()]
    model = None
    if llm is not None:
        settings = ModelSettings(use_cache=options.use_cache, cache_path=options.cache_path)
        try:
            model = load_model(llm, settings.with_servers(servers_for(options.base_url, "llm")))
        except ModelConfigError as exc:
            _fail_usage(str(exc))
    try:
        report, plan = make_mistake_dataset(
            directory, out, kinds=kind_list, seed=options.seed, model=model
        )
    except (DatasetError, FileExistsError, FileNotFoundError, ValueError) as exc:
        _fail_usage(str(exc))
    console = _console()
    counts = ", ".join(
        f"{report.variants.get(k, 0)} {k} ({MISTAKE_KEYS.get(k, '?')})" for k in kind_list
    )
    console.print(f"{out}: {report.episodes} episode(s); variants written: {counts}")
    from_words = sum(
        1
        for by_kind in plan.mistakes.values()
        for m in by_kind.values()
        if not isinstance(m, str) and m.source == WORLD_SOURCE
    )
    if from_words:
        console.print(f"{from_words} of them from the words the world recorded")
    console.print(
        f"{report.linked} file(s) linked, not copied"
        + (f" ({report.symlinked} as symbolic links)" if report.symlinked else "")
    )
    if model is not None:
        fell_back = sum(
            1
            for by_kind in plan.mistakes.values()
            for m in by_kind.values()
            if not isinstance(m, str) and m.rule != "llm"
        )
        cost = "unknown" if plan.usage.cost_usd is None else f"${plan.usage.cost_usd:.4f}"
        console.print(
            f"{plan.usage.calls} model call(s), cost {cost}; {fell_back} variant(s) made by the "
            "rules after the model's replies failed the one-place check"
        )
    for kind, lines in report.missing.items():
        console.print(f"{len(lines)} episode(s) without a {kind} variant ({MISTAKE_KEYS[kind]}):")
        for line in lines[:10]:
            console.print(f"  - {line}")
    console.print(f"check it with: agrivln data check {out}")


data_app.command("mistakes")(options_command(MistakesOptions, _mistakes))


@options_model
class DepthOptions:
    """One ``agrivln data depth``."""

    directory: Path = _folder("The dataset folder (or one episode folder).")
    estimator: str = option(
        default=DEFAULT_DEPTH_ESTIMATOR,
        flag="--estimator",
        help="Depth estimator: hf:<model id or folder> (the default is mde's: Depth Pro, "
        "metric) or world: (checks the ground truth).",
    )
    cache: Path | None = option(
        default=None,
        flag="--cache",
        help="Perception cache file (default: perception.sqlite beside the "
        "response cache, or $AGRIVLN_PERCEPTION_CACHE).",
    )


def _depth(options: DepthOptions) -> None:
    """Compute the depth of every frame once, into the per-frame perception cache.

    Later runs of mde (and any agent with a depth hint) on these frames read it from the
    cache instead of running the estimator again.
    """
    from agrivln.perception import PerceptionError, precompute_depth

    directory, estimator, cache = options.directory, options.estimator, options.cache
    if not directory.is_dir():
        _fail_usage(f"{directory}: no such folder")
    console = _console()
    with _counting_bar(console, "depth") as (bar, advance):
        try:
            result = precompute_depth(directory, estimator, cache_path=cache, advance=advance)
        except ValueError as exc:
            bar.stop()
            _fail_usage(str(exc))
        except PerceptionError as exc:
            bar.stop()
            console.print(f"error: {exc}")
            raise typer.Exit(1) from None
    where = f" into {result.cache_path}" if result.cache_path else ""
    console.print(
        f"{result.frames} frame(s): depth computed for {result.computed}, "
        f"{result.frames - result.computed} already cached{where}"
    )
    if not result.frames:
        console.print(f"No frames/*.jpg under {directory}.")


data_app.command("depth")(options_command(DepthOptions, _depth))


def print_rescore(result: RescoreResult, console: Console) -> None:
    """The aggregate table of a re-scoring: all, by subtask quantity (2 / 3 / 4+), by scene."""
    from rich.table import Table

    from agrivln.protocol import aggregate, group_rows

    rows = [e.to_group_row() for e in result.scored]
    table = Table(title=f"Re-scored official run (protocol {result.config.name})")
    for column in ("group", "episodes", "SR", "NE (m)", "ISR"):
        table.add_column(column, justify="left" if column == "group" else "right")

    def add(name: str, group: list) -> None:
        agg = aggregate(group)
        table.add_row(
            name,
            str(agg.n),
            "-" if agg.sr is None else f"{agg.sr:.3f}",
            "-" if agg.ne_m is None else f"{agg.ne_m:.3f}",
            agg.isr_text(),
        )

    add("all", rows)
    if any(r["subtask_quantity"] is None for r in rows):
        note = "subtask quantity from the agent's list (STL.json) where the dataset gives none"
    else:
        note = "subtask quantity from the dataset"
    table.add_section()
    for name, group in group_rows(rows, by="subtasks4").items():
        add(f"subtasks {name}", group)
    table.add_section()
    for name, group in group_rows(rows, by="scene").items():
        add(name, group)
    table.caption = note
    console.print(table)


@options_model
class RescoreOptions:
    """One ``agrivln rescore``."""

    runs: Path = option(
        flag="RUNS",
        help="runs/<experiment>/: one <scene>_<n> folder per episode.",
        positional=True,
    )
    dataset: Path = option(flag="--dataset", help="The dataset folder (labels and info only).")
    protocol: str = protocol_option()
    output: Path | None = option(
        default=None,
        flag="--output",
        help="Write one JSON line per episode here (default: table only).",
    )


def _rescore(options: RescoreOptions) -> None:
    """Re-score official AgriVLN run folders against a dataset; print SR, NE and ISR.

    Exit status 1 when any run folder is broken (its error is printed; the others are still
    scored and written). Run folders of unlabelled episodes (no label.json in the dataset) are
    listed as skipped, unscored, and do not fail it.
    """
    from agrivln.data import DatasetError
    from agrivln.evaluation._official import rescore_official, write_rescore_jsonl

    refuse_problems(options)
    runs, dataset, output = options.runs, options.dataset, options.output
    config = _config(options.protocol)
    try:
        result = rescore_official(runs, dataset, config)
    except (DatasetError, FileNotFoundError) as exc:
        _fail_usage(str(exc))
    console = _console()
    err = _console()
    err.stderr = True
    for warning in result.warnings:
        err.print(f"warning: {warning}")
    for problem in result.problems:
        err.print(f"error: {problem}")
    if result.unscored:
        err.print(
            f"skipped, unscored: {', '.join(result.unscored)} (unlabelled: the dataset has no "
            "label.json for them; add one and rescore)"
        )
    print_rescore(result, console)
    if output is not None:
        write_rescore_jsonl(result.rows, output)
        console.print(f"{len(result.rows)} episode(s) written to {output}")
    if result.problems:
        console.print(
            f"{len(result.problems)} run folder(s) could not be scored (see the errors above)."
        )
    raise typer.Exit(1 if result.problems else 0)


rescore = options_command(RescoreOptions, _rescore)


def register(app: typer.Typer) -> None:
    """Add ``data`` and ``rescore`` to ``app``."""
    app.add_typer(data_app, name="data")
    app.command("rescore")(rescore)

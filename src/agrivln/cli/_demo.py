"""``agrivln demo``: the whole pipeline offline in a few minutes (see docs/getting-started.md).

Exit status: 0 when every run finished (episodes may have model errors: they are reported);
1 when the runs and the report were written but the viewer site could not be (the note says
why); 2 for bad flags or a ``--data`` folder that is not a demo dataset; 130/143 when
interrupted (run the same command again to resume).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import typer

from agrivln._options import DEFAULT_CONCURRENCY
from agrivln.cli._common import refuse_contradicting_cache_flags


def register(app: typer.Typer) -> None:
    """Add ``demo`` to ``app``."""
    app.command("demo")(demo_command)


def _size(text: str) -> tuple[int, int]:
    from agrivln.data import parse_size

    try:
        return parse_size(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--size") from None


def _rich_table(table: Any) -> Any:
    """A report table (:class:`agrivln.report.Table`) as a Markdown-looking rich table."""
    from rich import box
    from rich.table import Table
    from rich.text import Text

    view = Table(title=table.title, box=box.MARKDOWN, title_justify="left")
    groups = {c.group for c in table.columns if c.group}
    # The group's name heads its first column only, as in the paper's tables; a single group
    # (closed loop) is already said by the title.
    two_lines = len(groups) > 1
    previous = None
    for column in table.columns:
        group = column.group if column.group != previous else ""
        previous = column.group
        header = f"{group}\n{column.name}" if two_lines else column.name
        view.add_column(header, justify="right" if column.group else "left", no_wrap=True)
    for row in table.rows:
        cells = []
        for cell in row:
            style = {"best": "bold", "worst": "italic"}.get(cell.mark or "", "")
            cells.append(Text(cell.text, style=style))  # Text: "[closed loop]" is no markup
        view.add_row(*cells)
    return view


def _console() -> Any:
    from rich.console import Console

    # Piped output (CI logs, `| tee`) gets the full width instead of rich's 80 columns.
    return Console(width=None if sys.stdout.isatty() else 160, highlight=False)


def demo_command(
    episodes: int = typer.Option(12, "--episodes", help="Episodes (round robin over six scenes)."),
    size: str = typer.Option("640x360", "--size", help="Frame size WIDTHxHEIGHT."),
    seed: int = typer.Option(0, "--seed", help="Dataset and run seed."),
    out: Path = typer.Option(
        Path("agrivln-demo"), "--out", help="Output folder (runs, report, figures, site)."
    ),
    data: Path | None = typer.Option(
        None, "--data", help="Dataset folder (default: a keyed folder in the user cache)."
    ),
    vlm: str | None = typer.Option(
        None, "--vlm", help="Decision model, e.g. ollama:qwen2.5vl:7b (also the LLM if no --llm)."
    ),
    llm: str | None = typer.Option(
        None, "--llm", help="Decomposition model (also the VLM if no --vlm)."
    ),
    agents: list[str] = typer.Option(
        [],
        "--agents",
        help="Only these agents (comma-separated): random, compact, agrivln, vlm, sia, dillm.",
    ),
    no_closed_loop: bool = typer.Option(
        False, "--no-closed-loop", help="Replay only (no closed-loop runs in the world)."
    ),
    no_view: bool = typer.Option(False, "--no-view", help="No figures, no viewer site."),
    concurrency: int = typer.Option(
        DEFAULT_CONCURRENCY, "--concurrency", help="Episodes in flight at once."
    ),
    fresh: bool = typer.Option(False, "--fresh", help="Start every run over (no resume)."),
    no_progress: bool = typer.Option(False, "--no-progress", help="No progress bars."),
    no_cache: bool = typer.Option(
        False, "--no-cache", help="Do not read or write the model response cache."
    ),
    cache: Path | None = typer.Option(
        None, "--cache", help="Model response-cache file (default: the user cache)."
    ),
    request_timeout: float | None = typer.Option(
        None, "--request-timeout", min=0.1, help="Seconds per model request attempt."
    ),
    base_url: str | None = typer.Option(
        None, "--base-url", help="Model server URL for both roles (e.g. http://host:8000/v1)."
    ),
) -> None:
    """Generate a small synthetic dataset, evaluate every agent that can run here (replay and
    closed loop), print the paper-style tables and write a report. No network or key needed."""
    from agrivln.demo import DemoError, DemoOptions, run_demo
    from agrivln.evaluation import RunStoreError
    from agrivln.models import ModelConfigError

    refuse_contradicting_cache_flags(no_cache, cache)
    options = DemoOptions(
        episodes=episodes,
        size=_size(size),
        seed=seed,
        out=out,
        data=data,
        vlm=vlm,
        llm=llm,
        agents=tuple(agents),
        closed_loop=not no_closed_loop,
        view=not no_view,
        concurrency=concurrency,
        fresh=fresh,
        progress=not no_progress,
        use_cache=not no_cache,
        cache_path=cache,
        request_timeout_s=request_timeout,
        base_url=base_url,
    )
    try:
        result = run_demo(options)
    except (DemoError, ModelConfigError, RunStoreError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    except ValueError as exc:  # an agent option or method the registry refuses
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    except KeyboardInterrupt:  # during generation or the report (the runs handle it themselves)
        typer.echo("interrupted: run the same command again to go on.", err=True)
        raise typer.Exit(130) from None
    if result.interrupted:
        typer.echo(
            "interrupted: finished episodes are kept; run the same command again to resume.",
            err=True,
        )
        raise typer.Exit(130)
    _print_result(result)
    if options.view and result.site_index is None:
        typer.echo(
            "error: the viewer site was not written (the note above says why); the runs and "
            "the report are kept: mend that and run the same command again (finished episodes "
            "are not asked again), or pass --no-view",
            err=True,
        )
        raise typer.Exit(1)


def _print_result(result: Any) -> None:
    console = _console()
    console.print()
    replay = result.replay_tables.get("comparison") if result.replay_tables else None
    if replay is not None:
        replay.title = "Replay (A2A protocol): " + replay.title
        console.print(_rich_table(replay))
        console.print()
    closed = result.tables.get("closed_loop") if result.tables else None
    if closed is not None:
        console.print(_rich_table(closed))
        console.print()
    console.print("Bold: best of a column, italics: worst. ISR is mean done / mean subtasks.")
    for run in result.runs:
        if run.errors:
            console.print(
                f"[yellow]{run.path.name}: {run.errors} episode(s) ended with an error[/yellow]: "
                f"{(run.first_error or '')[:300]}",
                markup=True,
            )
    if result.skipped:
        methods = ", ".join(s.method for s in result.skipped)
        console.print(f"\nSkipped: {methods} ({result.skipped[0].reason}). To run them:")
        for line in result.skipped[0].enable:
            console.print(f"  {line}", markup=False)
    for note in result.notes:
        console.print(f"note: {note}", markup=False)
    console.print()
    console.print(f"report:  {result.report_md}  (and {result.report_json.name})", markup=False)
    if result.figures:
        console.print(f"figures: {result.figures[0].parent}/", markup=False)
    if result.site_index is not None:
        console.print(f"site:    open {result.site_index}", markup=False)
    console.print(f"done in {result.wall_s:.1f} s", markup=False)

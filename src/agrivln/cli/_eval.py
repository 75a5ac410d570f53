"""``agrivln eval`` (run or resume a benchmark run) and ``agrivln report`` (the paper's tables)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from agrivln.cli._common import (
    AGENT_OPTION_OPTION,
    BASE_URL_OPTION,
    CACHE_OPTION,
    LLM_OPTION,
    METHOD_OPTION,
    NO_CACHE_OPTION,
    REQUEST_TIMEOUT_OPTION,
    VLM_OPTION,
    parse_agent_options,
    refuse_contradicting_cache_flags,
)


def register(app: typer.Typer) -> None:
    """Add ``eval`` and ``report`` to ``app``."""
    app.command("eval")(eval_command)
    app.command("report")(report_command)


def eval_command(
    dataset: Path = typer.Option(..., "--dataset", help="A2A-format dataset folder."),
    method: str = METHOD_OPTION,
    out: Path = typer.Option(..., "--out", help="Run folder; an existing one is resumed."),
    llm: str | None = LLM_OPTION,
    vlm: str | None = VLM_OPTION,
    concurrency: int = typer.Option(8, "--concurrency", help="Episodes in flight at once."),
    protocol: str = typer.Option("a2a", "--protocol", help="Protocol preset: a2a or a2a-tara."),
    scenes: list[str] = typer.Option(
        [], "--scenes", help="Only these scenes (repeat the flag or separate with commas)."
    ),
    episodes: list[str] = typer.Option(
        [], "--episodes", help="Only these episode ids (repeat or comma-separate)."
    ),
    limit: int | None = typer.Option(None, "--limit", help="At most N episodes."),
    seed: int = typer.Option(0, "--seed", help="Run seed (each episode's seed derives from it)."),
    no_cache: bool = NO_CACHE_OPTION,
    cache: Path | None = CACHE_OPTION,
    request_timeout: float | None = REQUEST_TIMEOUT_OPTION,
    official_layout: bool = typer.Option(
        False, "--official-layout", help="Also write predict.json, log.json, STL.json per episode."
    ),
    force: bool = typer.Option(
        False, "--force", help="Continue a run folder made with other settings."
    ),
    base_url: str | None = BASE_URL_OPTION,
    closed_loop: bool = typer.Option(
        False, "--closed-loop", help="Run in the synthetic world (closed loop) instead of replay."
    ),
    no_progress: bool = typer.Option(False, "--no-progress", help="No progress bar."),
    agent_option: list[str] = AGENT_OPTION_OPTION,
) -> None:
    """Run METHOD on every episode of DATASET into the run folder OUT (resumable)."""
    from agrivln.evaluation import RunMismatchError, RunStoreError
    from agrivln.evaluation._command import EvalOptions, EvalSetupError, run_eval
    from agrivln.models import ModelConfigError

    refuse_contradicting_cache_flags(no_cache, cache)
    agent_options = parse_agent_options(agent_option)
    options = EvalOptions(
        dataset=dataset,
        method=method,
        out=out,
        llm=llm,
        vlm=vlm,
        concurrency=concurrency,
        protocol=protocol,
        scenes=tuple(scenes),
        episodes=tuple(episodes),
        limit=limit,
        seed=seed,
        use_cache=not no_cache,
        cache_path=cache,
        request_timeout_s=request_timeout,
        base_url=base_url,
        official_layout=official_layout,
        closed_loop=closed_loop,
        force=force,
        progress=not no_progress,
        agent_options=agent_options,
    )
    try:
        summary = run_eval(options)
    except (EvalSetupError, RunMismatchError, RunStoreError, ModelConfigError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    except ValueError as exc:  # unknown method or option from the agents' registry
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    except KeyboardInterrupt:  # Ctrl-C before the run began (loading, opening the folder)
        typer.echo("interrupted before any episode ran; run the same command again.", err=True)
        raise typer.Exit(130) from None
    sr = "-" if summary.sr is None else f"{summary.sr:.3f}"
    ne = "-" if summary.ne_m is None else f"{summary.ne_m:.3f}"
    cost = "unknown" if summary.cost_usd is None else f"${summary.cost_usd:.4f}"
    typer.echo(
        f"{out}: {summary.already_finished + summary.finished}/{summary.selected} finished "
        f"({summary.finished} now, {summary.errors} error(s)); SR {sr}, NE {ne} m; "
        f"{summary.model_calls} model calls, {summary.input_tokens + summary.output_tokens} "
        f"tokens, cost {cost}; {summary.wall_s:.1f} s",
        err=True,
    )
    if summary.interrupted:
        typer.echo(
            "interrupted: finished episodes are kept; run the same command again to resume.",
            err=True,
        )
    elif summary.stopped_by:
        typer.echo(
            f"stopped: {summary.stopped_by}\nThis error would fail every episode, so no new "
            "episode was started. Fix it, then run the same command again: finished episodes "
            "are kept and the stopped ones run again.",
            err=True,
        )
    elif summary.errors:
        typer.echo(
            f"{summary.errors} episode(s) ended with an error (see results.jsonl); run the same "
            "command again to retry them.",
            err=True,
        )
    sys.stderr.flush()
    raise typer.Exit(summary.exit_code)


def report_command(
    run_dirs: list[Path] = typer.Argument(..., help="One or more run folders."),
    fmt: str = typer.Option("md", "--format", help="md, csv, json or latex."),
    by: str = typer.Option("all", "--by", help="subtasks, scene or all."),
    figures: Path | None = typer.Option(
        None,
        "--figures",
        help="Also write the figures (SR/NE by scene, qualitative strips; PNG and PDF) into DIR.",
    ),
) -> None:
    """Print the paper's tables from run folders (nothing is recomputed from the models)."""
    from agrivln.report._tables import RENDERERS, ReportError, build_tables, load_run

    if fmt not in RENDERERS:
        typer.echo(f"error: --format {fmt!r}: use one of {', '.join(RENDERERS)}", err=True)
        raise typer.Exit(2)
    if by not in ("subtasks", "scene", "all"):
        typer.echo(f"error: --by {by!r}: use subtasks, scene or all", err=True)
        raise typer.Exit(2)
    try:
        runs = [load_run(path) for path in run_dirs]
    except ReportError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    tables = build_tables(runs)
    typer.echo(RENDERERS[fmt](tables, by=by), nl=False)
    if figures is not None:
        from agrivln.report import write_run_figures

        written = write_run_figures(run_dirs, figures)
        typer.echo(f"wrote {len(written)} figure file(s) to {figures}", err=True)

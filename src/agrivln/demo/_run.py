"""The demo's runs (one per agent and mode), its report tables, figures and site; [`run_demo`][]."""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from agrivln._atomic import write_atomic
from agrivln._text import error_sentence
from agrivln.demo._dataset import (
    blind_fit_cache_dir,
    ensure_dataset,
    ensure_fit_dataset,
    fit_dataset_dir,
)
from agrivln.demo._models import _plan_agents, _split_agents, check_model, choose_model
from agrivln.demo._options import (
    BLIND_FIT_EPISODES,
    OFFLINE_METHODS,
    DemoError,
    DemoOptions,
    DemoResult,
    DemoRun,
    ModelChoice,
    SkippedAgent,
)
from agrivln.options import option_problems
from agrivln.report import Tables


def _first_error(run_dir: Path) -> str | None:
    from agrivln.evaluation import read_lines

    for row in read_lines(run_dir):
        if row.error:
            return row.error
    return None


def _set_aside(run_dir: Path, why: str, log: TextIO) -> None:
    # Never delete a finished run: the newest old one is .previous, older ones .previous-2, ...
    previous = run_dir.with_name(run_dir.name + ".previous")
    n = 2
    while previous.exists():
        previous = run_dir.with_name(f"{run_dir.name}.previous-{n}")
        n += 1
    os.replace(run_dir, previous)
    print(f"{run_dir}: made with other settings ({why}); moved to {previous.name}/", file=log)


def _fitted(method: str) -> bool:
    """Whether ``method`` is fitted on another dataset (``blind``'s ``fit`` option)."""
    from agrivln.agents import method_info

    return "fit" in method_info(method).own_options


def _fit_labels(seed: int, out: Path, log: TextIO, episodes: int = BLIND_FIT_EPISODES) -> Path:
    """The labels blind is fitted on: kept in the demo cache, or in ``out/blind-fit`` when the
    cache cannot be written (a ``--data`` demo with a read-only cache still runs blind)."""
    try:
        return ensure_fit_dataset(fit_dataset_dir(seed, episodes), seed, episodes, log=log)
    except OSError as exc:
        why = error_sentence(exc)
        print(f"dataset: the demo cache cannot hold blind's labels ({why}); using {out}", file=log)
        return ensure_fit_dataset(out / "blind-fit", seed, episodes, log=log)


def _evaluate(
    options: DemoOptions,
    dataset: Path,
    method: str,
    closed_loop: bool,
    model: ModelChoice | None,
    log: TextIO,
    fit: Path | None = None,
) -> tuple[DemoRun, bool]:
    """Run (or resume) one agent in one mode; returns the run and whether it was interrupted."""
    from agrivln.evaluation import EvalOptions, RunStoreError, run_eval

    name = f"{method}-{'closed-loop' if closed_loop else 'replay'}"
    run_dir = Path(options.out) / "runs" / name
    if options.fresh and run_dir.exists():
        shutil.rmtree(run_dir)
    needs_model = method not in OFFLINE_METHODS
    eval_options = EvalOptions(
        dataset=dataset,
        method=method,
        out=run_dir,
        llm=model.llm if needs_model and model else None,
        vlm=model.vlm if needs_model and model else None,
        concurrency=options.concurrency,
        seed=options.seed,
        base_url=model.base_url if needs_model and model else (),
        # The random agent calls no model: its run folder keeps the default model settings,
        # so changing a model flag never sets its finished run aside.
        use_cache=options.use_cache if needs_model else True,
        cache_path=options.cache_path if needs_model else None,
        request_timeout_s=options.request_timeout_s if needs_model else None,
        closed_loop=closed_loop,
        progress=options.progress,
        agent_options={"fit": str(fit)} if fit is not None and _fitted(method) else {},
        fit_cache=blind_fit_cache_dir() if fit is not None and _fitted(method) else None,
    )
    resumed = (run_dir / "manifest.json").exists()
    print(f"run: {method} ({'closed loop' if closed_loop else 'replay'}) -> {run_dir}", file=log)
    try:
        summary = run_eval(eval_options, log=log)
    except RunStoreError as exc:  # a mismatch or an unreadable old folder: start afresh
        _set_aside(run_dir, str(exc).splitlines()[0][:200], log)
        resumed = False
        summary = run_eval(eval_options, log=log)
    run = DemoRun(
        method=method,
        closed_loop=closed_loop,
        path=run_dir,
        episodes=summary.already_finished + summary.finished,
        errors=summary.errors,
        first_error=_first_error(run_dir) if summary.errors else None,
        resumed=resumed,
        wall_s=summary.wall_s,
    )
    return run, summary.interrupted


# ----------------------------------------------------------------------------- report
def _header(result_dataset: Path, runs: Sequence[DemoRun], skipped: Sequence[SkippedAgent]) -> str:
    lines = [
        "# agrivln demo",
        "",
        f"Dataset: `{result_dataset}` (synthetic, agrivln.world). Runs: "
        + ", ".join(f"`{r.path.name}`" for r in runs)
        + ".",
    ]
    if skipped:
        lines.append("Skipped (no usable model): " + ", ".join(s.method for s in skipped) + ".")
    return "\n".join(lines) + "\n\n"


def _write_report(
    out: Path,
    dataset: Path,
    runs: Sequence[DemoRun],
    skipped: Sequence[SkippedAgent],
    model: ModelChoice | None,
) -> tuple[Tables, Tables | None, Path, Path]:
    from agrivln.report import build_tables, load_run, render_markdown, tables_to_dict

    loaded = [load_run(r.path) for r in runs]
    tables = build_tables(loaded)
    replay = [run for run, demo in zip(loaded, runs, strict=True) if not demo.closed_loop]
    replay_tables = build_tables(replay) if replay else None
    report_md = out / "report.md"
    write_atomic(report_md, _header(dataset, runs, skipped) + render_markdown(tables))
    data = tables_to_dict(tables)
    data["demo"] = {
        "dataset": str(dataset),
        "model": None
        if model is None
        else {"llm": model.llm, "vlm": model.vlm, "source": model.source},
        "runs": [
            {"method": r.method, "mode": r.mode, "path": str(r.path), "errors": r.errors}
            for r in runs
        ],
        "skipped": [
            {"method": s.method, "reason": s.reason, "enable": list(s.enable)} for s in skipped
        ],
    }
    report_json = out / "report.json"
    write_atomic(report_json, json.dumps(data, indent=2) + "\n")
    return tables, replay_tables, report_md, report_json


def _write_view(
    out: Path, dataset: Path, runs: Sequence[DemoRun], notes: list[str]
) -> tuple[Path | None, tuple[Path, ...]]:
    """Figures and the site; a failure there is a note, never the end of the demo."""
    from agrivln.report import render_site, write_dataset_figures, write_run_figures

    figures: list[Path] = []
    dirs = [r.path for r in runs]
    try:
        from agrivln.data import load_dataset

        figures += write_dataset_figures(load_dataset(dataset), out / "figures")
        figures += write_run_figures(dirs, out / "figures")
    except Exception as exc:
        notes.append(f"figures not written: {error_sentence(exc)}")
    try:
        site = render_site(dirs, out / "site")
    except Exception as exc:
        notes.append(f"site not written: {error_sentence(exc)}")
        site = None
    return site, tuple(figures)


def run_demo(options: DemoOptions | None = None, *, log: TextIO | None = None) -> DemoResult:
    """Generate or reuse the demo dataset, evaluate every agent that can run, write a report.

    Args:
        options: the settings (see [`DemoOptions`][]).
        log: where progress lines go (stderr by default).

    Returns:
        The [`DemoResult`][] (runs, tables, paths written, skipped agents).

    Raises:
        DemoError: bad options or a ``--data`` folder that is not a demo dataset.
        agrivln.models.ModelConfigError: a ``--vlm``/``--llm`` spec that cannot be used.
    """
    start = time.perf_counter()
    options = options or DemoOptions()
    log = log or sys.stderr
    problems = option_problems(options)
    if problems:
        raise DemoError("; ".join(problems))
    model, reason = choose_model(options)
    print(f"models: {reason}", file=log)
    if (
        model is not None
        and options.check_model
        and (
            not options.agents
            or any(a not in OFFLINE_METHODS for a in _split_agents(options.agents))
        )
    ):
        problem = check_model(model, options.request_timeout_s or 120.0)
        if problem is not None:
            print(f"models: {problem}", file=log)
            model, reason = None, problem
    methods, skipped = _plan_agents(options, model, reason)
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    dataset, reused = ensure_dataset(
        options.episodes, options.size, options.seed, data=options.data,
        progress=options.progress and sys.stderr.isatty(), log=log,
    )  # fmt: skip
    fit = None
    if any(_fitted(m) for m in methods):
        fit = _fit_labels(options.seed, out, log)
    runs: list[DemoRun] = []
    modes = [False, True] if options.closed_loop else [False]
    for closed_loop in modes:
        for method in methods:
            run, interrupted = _evaluate(options, dataset, method, closed_loop, model, log, fit)
            runs.append(run)
            if interrupted:
                return DemoResult(
                    dataset, reused, model, tuple(runs), tuple(skipped), None, None, None, None,
                    None, interrupted=True, wall_s=time.perf_counter() - start,
                )  # fmt: skip
    notes: list[str] = []
    tables, replay_tables, report_md, report_json = _write_report(
        out, dataset, runs, skipped, model
    )
    site, figures = _write_view(out, dataset, runs, notes) if options.view else (None, ())
    return DemoResult(
        dataset=dataset,
        dataset_reused=reused,
        model=model,
        runs=tuple(runs),
        skipped=tuple(skipped),
        tables=tables,
        replay_tables=replay_tables,
        report_md=report_md,
        report_json=report_json,
        site_index=site,
        figures=figures,
        notes=tuple(notes),
        wall_s=time.perf_counter() - start,
    )

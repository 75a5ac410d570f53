"""The static HTML viewer of run folders: a run page, one page per episode, compare pages.

``render_site(run_dirs, out_dir)`` reads only run folders (``manifest.json``,
``episodes/*.json``, ``results.jsonl``) and the frames of their episodes, and writes a site
that works from ``file://``: the stylesheet and script are copied next to the pages, frames
are linked where they lie (or, with ``copy_frames``, downscaled into ``frames/``; see
`agrivln.report._site_frames`), nothing is fetched from anywhere. Every piece of text
from a record is escaped (HTML, or JSON with ``<``, ``>`` and ``&`` written as ``\\u``
escapes), and the page script only ever sets ``textContent``.

The viewer renders what it is given, never where it is pointed: episode ids come from the
run's own list (record files and results lines with safe names), never from a record's
``episode`` field; frames are found from the id and the step's time through the dataset's
loader; every record shown has been validated as its model ([`EpisodeRecord`][]) by the
run folder's reader, and a record that fails is listed with the reason (the fields named) on a
page of its own, with nothing of it shown.

Site layout, one run: ``index.html``, ``episodes/<id>.html``. Several runs: ``index.html``
(the comparison), ``run-<k>/index.html``, ``run-<k>/episodes/<id>.html`` and
``compare/<id>.html`` for the episodes the first two runs share.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Iterable, Sequence
from html import escape
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agrivln._bounded import cap_strings, cap_text
from agrivln.actions import Action
from agrivln.evaluation import (
    EpisodeRecord,
    ResultRow,
    RunFolder,
    StepRecord,
    SubtaskEntry,
    read_run,
)
from agrivln.report import _svg
from agrivln.report._run_page import (
    charts_html,
    episode_list_html,
    errors_html,
    fmt,
    manifest_html,
    outcome_of,
    render_tables_html,
    tables_html,
    usage_html,
)
from agrivln.report._site_frames import SiteFrames

if TYPE_CHECKING:
    from agrivln.report._tables import Tables

__all__ = ["render_site"]

_SAFE = re.compile(r"[^A-Za-z0-9_.-]")
KEY_HELP = (
    "<kbd>←</kbd> <kbd>→</kbd> step · <kbd>Home</kbd> <kbd>End</kbd> · "
    "<kbd>[</kbd> <kbd>]</kbd> or <kbd>p</kbd> <kbd>n</kbd> episode · <kbd>u</kbd> up"
)


def _page_name(episode_id: str) -> str:
    return _SAFE.sub("_", episode_id) + ".html"


def _json_script(data: Any, css_class: str) -> str:
    # Inside <script>, only "</" could end the element; escaping < > & makes that impossible.
    text = json.dumps(data, ensure_ascii=False).replace("<", "\\u003c").replace(">", "\\u003e")
    text = text.replace("&", "\\u0026")
    return f'<script type="application/json" class="{css_class}">{text}</script>'


def _abbrev(action: Action | None) -> str:
    return "—" if action is None else _svg.ACTION_ABBREVIATIONS[action]


def _page(title: str, body: str, depth: int, attrs: dict[str, str] | None = None) -> str:
    up = "../" * depth
    extra = "".join(f' data-{k}="{escape(v)}"' for k, v in (attrs or {}).items() if v)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        # No inline script, no network: a second line of defence behind the escaping. "file:"
        # is listed because some browsers give every file:// page its own origin.
        '<meta http-equiv="Content-Security-Policy" content="default-src \'self\' file:; '
        "img-src 'self' file: data:; script-src 'self' file:; "
        "style-src 'self' file: 'unsafe-inline'; connect-src 'none'\">"
        f"<title>{escape(title)}</title>"
        f'<link rel="stylesheet" href="{up}assets/viewer.css">'
        f'<script src="{up}assets/viewer.js"></script></head>'
        f"<body{extra}>{body}</body></html>\n"
    )


def _header(title: str, links: Sequence[tuple[str, str]], keys: bool) -> str:
    nav = " ".join(f'<a href="{escape(href)}">{escape(text)}</a>' for text, href in links if href)
    help_ = f'<span class="keys">{KEY_HELP}</span>' if keys else ""
    return f'<header class="top"><h1>{escape(title)}</h1><nav>{nav}</nav>{help_}</header>'


# ----------------------------------------------------------------------------- episode panel


_BASE64 = re.compile(r"[A-Za-z0-9+/]+={0,2}")
_MAP_LIMIT = 400_000
"""Largest traversability map (base64 characters) a page shows."""


def alarm_map_url(step: StepRecord) -> str | None:
    """The ``data:`` URL of the traversability map of a step where TEA's alarm fired, or
    ``None`` (no alarm, or a map that is not plain base64 PNG data)."""
    record = step.extra.get("traversability")
    if not isinstance(record, dict) or record.get("alarm") is not True:
        return None
    data = record.get("map_png_base64")
    if not isinstance(data, str) or len(data) > _MAP_LIMIT or not _BASE64.fullmatch(data):
        return None
    return f"data:image/png;base64,{data}"


def _step_card(
    i: int, step: StepRecord, url: str | None, flags: dict[int, list[tuple[str, str]]]
) -> str:
    time_s = step.time_s
    img = (
        f'<img loading="lazy" src="{escape(url)}" alt="frame at {time_s:.1f} s">'
        if url
        else '<div class="missing">frame missing</div>'
    )
    ok = bool(step.correct)
    dots = "".join(
        f'<span class="dot {s}" title="subtask {k + 1}: {s}"></span>'
        for k, s in enumerate(step.subtask_states or [])
    )
    flag = "".join(
        f'<span class="flag {cls}">{escape(text)}</span>' for cls, text in flags.get(i, [])
    )
    tmap = alarm_map_url(step)
    if tmap is not None:
        flag += '<span class="flag alarm">ALARM</span>'
        img += (
            f'<img class="tmap" src="{tmap}" alt="traversability map (green walkable, red not, '
            'grey unknown)" title="traversability alarm: the VLM decided again with this map">'
        )
    return (
        f'<div class="card" data-step="{i}">{flag}{img}<div class="t">{time_s:.1f} s</div>'
        f'<div class="acts"><span title="expert">E {escape(_abbrev(step.expert_action))}</span>'
        f'<span class="{"ok" if ok else "bad"}" title="agent">A {escape(_abbrev(step.action))} '
        f'{"✓" if ok else "✗"}</span></div><div class="dots">{dots}</div></div>'
    )


def _legend() -> str:
    acts = "".join(
        f'<span><i style="background:{c}"></i>{escape(_abbrev(a))}</span>'
        for a, c in _svg.ACTION_COLOURS.items()
    )
    states = "".join(f'<span><span class="dot {s}"></span> {s}</span>' for s in _svg.STATE_COLOURS)
    return (
        f'<div class="legend">{acts}<span><i style="background:{_svg.RIGHT}"></i>right</span>'
        f'<span><i style="background:{_svg.WRONG}"></i>wrong</span>{states}'
        "<span>dots: subtask states after each step</span></div>"
    )


def _unreadable_html(problem: str) -> str:
    """The visible mark of a record that failed its model: why, the fields named."""
    return (
        '<div class="unreadable error-text"><b>This record is unreadable</b>, so nothing of it '
        f"is shown: {escape(problem)}</div>"
    )


def _panel(
    run: RunFolder,
    eid: str,
    record: EpisodeRecord,
    frames: SiteFrames,
    depth: int,
    title: str = "",
) -> str:
    """The timeline, frame strip and step detail of episode ``eid`` (the id from the run's
    own list, never the record's ``episode`` field) of one run."""
    steps = record.steps
    t_stop = record.t_stop_s
    last_ms = max([s.time_ms for s in steps] + [0])
    axis_ms = max(last_ms, round(t_stop * 1000) if t_stop is not None else 0)
    axis_steps = max(len(steps), axis_ms // _svg.STEP_MS + 1)
    cw = max(7.0, min(22.0, 1100 / max(axis_steps, 1)))
    x0 = 92
    flags: dict[int, list[tuple[str, str]]] = {}
    for time_s, text, _ in _svg.markers(record):
        if text.startswith("expert"):
            flag = ("expert", "expert STOP")
        else:
            flag = ("stop", "STOP") if "STOP" in text else ("", "DEVIATION")
        flags.setdefault(round(time_s * 5), []).append(flag)
    cards, data_steps = [], []
    frames.prepare(run, eid, (step.time_ms for step in steps))
    for i, step in enumerate(steps):
        url = frames.url(run, eid, step.time_ms, depth)
        cards.append(_step_card(i, step, url, flags))
        usage = step.to_json()["usage"]
        data_steps.append(
            {
                "step": step.step,
                "time_s": step.time_s,
                "frame": step.frame,
                "frame_url": url,
                "action": None if step.action is None else step.action.value,
                "expert_action": None if step.expert_action is None else step.expert_action.value,
                "correct": bool(step.correct),
                "thought": cap_text(step.thought or ""),
                "raw_reply": cap_text(step.raw_reply or ""),
                "subtask_states": list(step.subtask_states or []),
                "prompt_hash": step.prompt_hash,
                "usage": ", ".join(f"{k} {v}" for k, v in usage.items()),
                "notes": "; ".join(step.notes) or "none",
                "alarm_map": alarm_map_url(step),
            }
        )
    traj_html = ""
    poses: list[Any] = []
    cl = record.closed_loop
    if cl is not None:
        svg, poses = _svg.trajectory_svg(cl)
        summary = (
            f"success {fmt(cl.success)}, ne_m {fmt(cl.ne_m)}, path_length_m "
            f"{fmt(cl.path_length_m)}, spl {fmt(cl.spl)}, ndtw {fmt(cl.ndtw)}, collisions "
            f"{fmt(cl.collisions)}"
        )
        traj_html = (
            f"<h3>Closed loop: trajectory (blue) against the expert path (dashed)</h3>{svg}"
            f'<p class="muted">{summary}</p>'
        )
    data = {
        "x0": x0,
        "cw": cw,
        "axis_steps": axis_steps,
        "subtasks": [s.subtask for s in record.subtask_list],
        "steps": data_steps,
        "poses": poses,
    }
    first = data_steps[0] if data_steps else {}
    big = (
        f'<img src="{escape(str(first["frame_url"]))}" alt="frame of the current step">'
        if first.get("frame_url")
        else '<img alt="frame of the current step" hidden>'
    )
    field = lambda name: f'<span data-field="{name}"></span>'  # noqa: E731
    detail = (
        f'<div class="detail"><div class="big">{big}<div class="missing" hidden>frame missing</div>'
        f"{traj_html}</div><div>"
        '<dl class="meta">'
        f"<dt>step</dt><dd>{field('step')}</dd><dt>time</dt><dd>{field('time')}</dd>"
        f"<dt>expert</dt><dd>{field('expert')}</dd><dt>agent</dt><dd>{field('action')} "
        f"({field('judgement')})</dd><dt>prompt</dt><dd>{field('prompt_hash')}</dd>"
        f"<dt>usage</dt><dd>{field('usage')}</dd><dt>notes</dt><dd>{field('notes')}</dd></dl>"
        '<h3>Subtask states after the step</h3><ul class="states"></ul>'
        '<div class="alarm-map" hidden><h3>Traversability alarm: the map the VLM saw when it '
        'decided again</h3><img alt="traversability map"></div>'
        f'<h3>Thought</h3><pre data-field="thought"></pre>'
        f'<h3>Raw reply</h3><pre data-field="raw"></pre></div></div>'
    )
    head = f"<h2>{title}</h2>" if title else ""
    timeline = _svg.timeline_svg(record, axis_steps, x0=x0, cw=cw)
    return (
        f'<section class="viewer">{head}<div class="timeline-wrap">{timeline}</div>{_legend()}'
        f'<div class="strip">{"".join(cards) or "<p class=muted>No steps recorded.</p>"}</div>'
        f"{detail}{_json_script(data, 'viewer-data')}</section>"
    )


def _score_line(record: EpisodeRecord) -> str:
    score = record.score
    if record.error:
        return f'<span class="badge error">error</span> <span class="error-text">{escape(cap_text(record.error, 4000))}</span>'
    if score is None:
        return '<span class="badge unfinished">unfinished</span>'
    outcome = score.outcome
    isr = "–" if score.isr_total is None else f"{score.isr_done} / {score.isr_total}"
    return (
        f'<span class="badge {outcome}{" fail" if not score.sr else ""}">{outcome}</span> SR {fmt(score.sr)} · '
        f"NE {fmt(score.ne_m)} m · ISR {escape(isr)} · stop time {fmt(score.stop_time_s, 1)} s"
    )


def _conditions(subtask: SubtaskEntry) -> str:
    parts = [
        f"{word}: {escape(text)}"
        for word, text in (("from", subtask.start_condition), ("until", subtask.end_condition))
        if text
    ]
    return f' <span class="cond">({"; ".join(parts)})</span>' if parts else ""


def _instruction_block(record: EpisodeRecord) -> str:
    items = "".join(
        f"<li>{escape(s.subtask)}{_conditions(s)}</li>" for s in record.subtask_list
    )
    agent = record.agent.model_dump(mode="json")
    warnings = agent.get("warnings")
    warn = (
        f'<p class="error-text">Agent warnings: {escape("; ".join(map(str, warnings)))}</p>'
        if isinstance(warnings, list) and warnings
        else ""
    )
    raw = json.dumps(cap_strings(agent, 4000), indent=2, ensure_ascii=False) if agent else ""
    return (
        f'<p class="instruction">{escape(record.instruction)}</p>'
        f"<p>{_score_line(record)}</p>"
        + (
            f'<h3>Subtask list</h3><ol class="subtasks">{items}</ol>'
            if items
            else '<p class="muted">No subtask list (this agent keeps none).</p>'
        )
        + warn
        + (
            f"<details><summary>Agent record</summary><pre>{escape(raw)}</pre></details>"
            if raw
            else ""
        )
    )


# ----------------------------------------------------------------------------- site


def _neighbours(ids: Sequence[str], k: int) -> tuple[str, str]:
    prev = _page_name(ids[k - 1]) if k > 0 else ""
    nxt = _page_name(ids[k + 1]) if k + 1 < len(ids) else ""
    return prev, nxt


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")


def _copy_assets(site: Path) -> None:
    target = site / "assets"
    target.mkdir(parents=True, exist_ok=True)
    folder = resources.files("agrivln.report") / "assets"
    for name in ("viewer.css", "viewer.js"):
        with resources.as_file(folder / name) as source:
            shutil.copyfile(source, target / name)




def _render_run(
    run: RunFolder,
    site: Path,
    base: str,
    frames: SiteFrames,
    up_link: str,
    compare: set[str],
) -> list[ResultRow]:
    """Write the episode pages and the run page of one run under ``site / base``; return its rows."""
    depth = base.count("/")
    ids = run.episode_ids
    rows: list[ResultRow] = []
    search: dict[str, str] = {}
    hrefs: dict[str, str] = {}
    frames.load_run(run)
    for k, eid in enumerate(ids):
        record, problem = run.episode(eid), run.record_problem(eid)
        rows.append(run.row(eid))
        if record is None and problem is None:  # a line without a record: no page
            continue
        hrefs[eid] = f"episodes/{_page_name(eid)}"
        search[eid] = record.instruction[:2000] if record is not None else ""
        prev, nxt = _neighbours(ids, k)
        links = [("run", "../index.html")]
        if up_link:
            links.append(("all runs", "../" + up_link))
        if eid in compare:
            links.append(("compare runs", "../" * (depth + 1) + f"compare/{_page_name(eid)}"))
        links += [("◀ previous", prev), ("next ▶", nxt)]
        if record is None:
            content = f"<main><section>{_unreadable_html(problem or '')}</section></main>"
        else:
            content = (
                f"<main><section>{_instruction_block(record)}</section>"
                f"{_panel(run, eid, record, frames, depth + 1)}</main>"
            )
        title = f"{eid} · {record.scene or '' if record is not None else 'unreadable'}"
        body = _header(title, links, keys=True) + content
        attrs = {"prev": prev, "next": nxt, "up": "../index.html"}
        _write(
            site / base / "episodes" / _page_name(eid),
            _page(f"{eid} · {run.label}", body, depth + 1, attrs),
        )
        run.forget(eid)
    rows_of = {0: rows}
    links = [("all runs", up_link)] if up_link else []
    body = _header(f"Run · {run.label}", links, keys=False) + (
        f"<main><section><h2>Run</h2>{manifest_html(run)}</section>"
        f"<section><h2>Results</h2>{tables_html([run])}</section>"
        f"<section><h2>Charts</h2>{charts_html([run], rows_of)}</section>"
        f"<section><h2>Cost, tokens and calls</h2>{usage_html(rows)}</section>"
        f"<section><h2>Errors</h2>{errors_html(rows, hrefs)}</section>"
        f"<section><h2>Episodes</h2>{episode_list_html(rows, hrefs, search)}</section></main>"
    )
    _write(site / base / "index.html", _page(f"Run · {run.label}", body, depth, {"up": up_link}))
    return rows


def _render_compare(
    runs: Sequence[RunFolder], site: Path, shared: list[str], frames: SiteFrames
) -> None:
    for k, eid in enumerate(shared):
        records = [run.episode(eid) for run in runs]
        prev, nxt = _neighbours(shared, k)
        first = next((r for r in records if r is not None), None)
        if first is None:
            continue
        panels = []
        for n, (run, record) in enumerate(zip(runs, records, strict=True)):
            problem = run.record_problem(eid)
            if record is None:
                if problem is not None:
                    panels.append(f"<h2>run {n + 1}: {escape(run.label)}</h2>" + _unreadable_html(problem))
                continue
            title = f"run {n + 1}: {escape(run.label)} — {_score_line(record)}"
            panels.append(_panel(run, eid, record, frames, 1, title=title))
            run.forget(eid)
        body = _header(
            f"{eid} · compare",
            [("all runs", "../index.html"), ("◀ previous", prev), ("next ▶", nxt)],
            keys=True,
        ) + (
            f'<main><section><p class="instruction">{escape(first.instruction)}</p>'
            '<p class="muted">The cursor moves both runs to the same step.</p></section>'
            f'<div class="compare">{"".join(panels)}</div></main>'
        )
        _write(
            site / "compare" / _page_name(eid),
            _page(f"{eid} · compare", body, 1, {"prev": prev, "next": nxt, "up": "../index.html"}),
        )


def _overview(
    runs: Sequence[RunFolder],
    rows_of: dict[int, list[ResultRow]],
    shared: list[str],
    published: Tables | None = None,
) -> str:
    run_links = "".join(
        f'<li><a href="run-{k + 1}/index.html">run {k + 1}: {escape(run.label)}</a> '
        f'<span class="muted">{escape(str(run.path.resolve()))}</span></li>'
        for k, run in enumerate(runs)
    )
    index = {k: {r.episode: r for r in rows_of[k]} for k in rows_of}
    heads = "".join(f"<th>run {k + 1}</th>" for k in range(len(runs)))
    lines = []
    for eid in shared:
        cells = "".join(
            f'<td class="text"><span class="badge {escape(outcome_of(index[k][eid]))}">'
            f"{escape(outcome_of(index[k][eid]))}</span></td>"
            if eid in index[k] else "<td>–</td>"
            for k in range(len(runs))
        )  # fmt: skip
        lines.append(
            f'<tr><td><a href="compare/{escape(_page_name(eid))}">{escape(eid)}</a></td>{cells}</tr>'
        )
    return _header("Runs compared", [], keys=False) + (
        "<main>"
        + (
            f"<section><h2>Published and ours</h2>{render_tables_html(published)}</section>"
            if published is not None
            else ""
        )
        + f"<section><h2>Runs</h2><ol>{run_links}</ol></section>"
        f"<section><h2>Results</h2>{tables_html(runs)}</section>"
        f"<section><h2>Charts</h2>{charts_html(runs, rows_of)}</section>"
        f"<section><h2>Episodes in both runs (side by side)</h2><table><thead><tr><th>episode</th>{heads}"
        f"</tr></thead><tbody>{''.join(lines)}</tbody></table></section></main>"
    )


def render_site(
    run_dirs: str | Path | RunFolder | Iterable[str | Path | RunFolder],
    out_dir: str | Path | None = None,
    *,
    frame_width_px: int = 320,
    copy_frames: bool = False,
    published: Tables | None = None,
) -> Path:
    """Write the static viewer site of one or more run folders.

    Args:
        run_dirs: one run folder or several; with several, the first two are also compared
            episode by episode (``compare/<id>.html``).
        out_dir: where to write the site (default: ``<first run>/site``). Frames already
            copied there by an earlier call are reused.
        frame_width_px: width of the JPEG copies of the frames.
        copy_frames: make a self-contained site: downscaled copies of the frames inside it
            (``agrivln view --copy-frames``). By default the pages link the frames where
            they lie (the dataset's files, or ``RUN_DIR/frames``), so a site for a run of
            any size writes no image; only frames decoded from a video are written.
        published: tables with the published figures beside ours (``agrivln reproduce``),
            shown on the overview with their bars.

    Returns:
        The path of the site's ``index.html``.

    Raises:
        RunFolderError: when a folder has no readable ``manifest.json``.
    """
    dirs = [run_dirs] if isinstance(run_dirs, str | Path | RunFolder) else list(run_dirs)
    if not dirs:
        raise ValueError("render_site needs at least one run folder")
    runs = [d if isinstance(d, RunFolder) else read_run(d) for d in dirs]
    site = Path(out_dir) if out_dir is not None else runs[0].path / "site"
    site.mkdir(parents=True, exist_ok=True)
    _copy_assets(site)
    frames = SiteFrames(site, copy=copy_frames, width_px=frame_width_px)
    if len(runs) == 1 and published is None:
        _render_run(runs[0], site, "", frames, "", set())
        return site / "index.html"
    shared = [e for e in runs[0].episode_ids if e in set(runs[1].episode_ids)]
    rows_of: dict[int, list[ResultRow]] = {}
    for k, run in enumerate(runs):
        rows_of[k] = _render_run(run, site, f"run-{k + 1}/", frames, "../index.html", set(shared))
    _render_compare(runs[:2], site, shared, frames)
    overview = _overview(runs, rows_of, shared, published)
    _write(site / "index.html", _page("Runs compared", overview, 0))
    return site / "index.html"

"""The run page of the HTML viewer: manifest, report tables, charts, usage, errors, episodes.

Every string from a run folder is escaped here; see `agrivln.report._html`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from html import escape
from typing import TYPE_CHECKING, Any

from agrivln.evaluation import ResultRow, RunFolder
from agrivln.report import _svg

if TYPE_CHECKING:
    from agrivln.report._tables import Tables


def fmt(value: Any, digits: int = 2) -> str:
    """A value for a table cell: floats with ``digits`` decimals, ``–`` for none, escaped."""
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return escape(str(value))


# ----------------------------------------------------------------------------- tables


def tables_html(runs: Sequence[RunFolder]) -> str:
    """The report's tables ([`agrivln.report.build_tables`][]) as HTML, marks kept."""
    from agrivln.report._tables import build_tables, load_run

    return render_tables_html(build_tables([load_run(run) for run in runs]))


def render_tables_html(tables: Tables) -> str:
    """Tables as HTML, marks kept; the published-beside-ours tables also as SR bars."""
    from agrivln.report._tables import published_pairs

    parts = []
    for table in tables.tables:
        groups: list[tuple[str, int]] = []
        for column in table.columns:
            if groups and groups[-1][0] == column.group:
                groups[-1] = (column.group, groups[-1][1] + 1)
            else:
                groups.append((column.group, 1))
        head1 = "".join(f'<th colspan="{n}">{escape(g)}</th>' for g, n in groups)
        head2 = "".join(f"<th>{escape(c.name)}</th>" for c in table.columns)
        body = []
        for row in table.rows:
            cells = []
            for k, cell in enumerate(row):
                text = escape(cell.text)
                if cell.mark == "best":
                    text = f"<b>{text}</b>"
                elif cell.mark == "worst":
                    text = f"<i>{text}</i>"
                cells.append(
                    f'<td class="text">{text}</td>'
                    if cell.value is None and k < 2
                    else f"<td>{text}</td>"
                )
            body.append(f"<tr>{''.join(cells)}</tr>")
        notes = "".join(f'<p class="muted">{escape(n)}</p>' for n in table.notes)
        pairs = published_pairs(table)
        if pairs is not None:
            labels, paper, ours = pairs
            notes += _svg.bar_chart(
                f"SR: published and ours ({table.key})",
                labels,
                [("published", paper), ("ours", ours)],
                max_value=1.0,
            )
        parts.append(
            f'<div><table class="report"><caption>{escape(table.title)}</caption>'
            f"<thead><tr>{head1}</tr><tr>{head2}</tr></thead><tbody>{''.join(body)}</tbody></table>"
            f"{notes}</div>"
        )
    notes = "".join(f'<p class="muted">{escape(n)}</p>' for n in tables.notes)
    return f'<div class="tables">{"".join(parts)}</div>{notes}'


def charts_html(runs: Sequence[RunFolder], rows_of: dict[int, list[ResultRow]]) -> str:
    """SR by scene, SR by subtask quantity and NE by scene as inline SVG bar charts."""
    from agrivln.protocol import aggregate, group_rows

    out = []
    for by, title in (("scene", "SR by scene"), ("subtasks4", "SR by subtask quantity")):
        grouped = [group_rows(rows_of[k], by=by) for k in range(len(runs))]  # type: ignore[arg-type]
        cats: list[str] = []
        for g in grouped:
            cats.extend(c for c in g if c not in cats)
        series = [
            (run.label, [aggregate(grouped[k].get(c, [])).sr for c in cats])
            for k, run in enumerate(runs)
        ]
        notes = [f"n={sum(aggregate(g.get(c, [])).n for g in grouped)}" for c in cats]
        out.append(_svg.bar_chart(title, cats, series, max_value=1.0, notes=notes))
    grouped = [group_rows(rows_of[k], by="scene") for k in range(len(runs))]
    cats = list(dict.fromkeys(c for g in grouped for c in g))
    series = [
        (run.label, [aggregate(grouped[k].get(c, [])).ne_m for c in cats])
        for k, run in enumerate(runs)
    ]
    out.append(_svg.bar_chart("NE (m) by scene", cats, series))
    return f'<div class="charts">{"".join(out)}</div>'


def usage_html(rows: Sequence[ResultRow]) -> str:
    """Episodes, scored, errors, model calls, tokens and cost of a run, summed."""
    scored = sum(1 for r in rows if r.sr is not None)
    errors = sum(1 for r in rows if r.error)
    items = [
        (f"{len(rows)}", "episodes"),
        (f"{scored}", "scored"),
        (f"{errors}", "errors"),
        (f"{sum(r.model_calls for r in rows):,.0f}", "model calls"),
        (f"{sum(r.input_tokens for r in rows):,.0f}", "input tokens"),
        (f"{sum(r.output_tokens for r in rows):,.0f}", "output tokens"),
        (f"${sum(r.cost_usd or 0.0 for r in rows):,.4f}", "cost"),
    ]
    return (
        '<div class="numbers">'
        + "".join(f"<div><b>{v}</b><span>{t}</span></div>" for v, t in items)
        + "</div>"
    )


# ----------------------------------------------------------------------------- run page


def outcome_of(row: ResultRow) -> str:
    """``stop``, ``deviation``, ``no_stop``, ``error`` or ``unfinished``."""
    if row.error:
        return "error"
    return row.outcome or "unfinished"


def _text(value: object) -> str:
    return "" if value is None else str(value)


def episode_list_html(
    rows: Sequence[ResultRow], hrefs: dict[str, str], search: dict[str, str]
) -> str:
    """The sortable, filterable table of episodes (sorting and filtering in viewer.js)."""
    scenes = sorted({r.scene or "" for r in rows} - {""})
    outcomes = sorted({outcome_of(r) for r in rows})
    body = []
    for r in rows:
        eid = r.episode
        outcome = outcome_of(r)
        done = r.isr_done or 0
        isr = "–" if r.isr_total is None else f"{done} / {r.isr_total}"
        isr_val = "" if not r.isr_total else f"{done / r.isr_total:.4f}"
        attrs = {
            "episode": eid,
            "scene": r.scene or "",
            "outcome": outcome,
            "sr": _text(r.sr),
            "ne": _text(r.ne_m),
            "isr": isr_val,
            "words": str(r.instruction_words or ""),
            "subtasks": str(r.subtask_quantity or ""),
            "calls": str(r.model_calls or ""),
            "cost": _text(r.cost_usd),
            "search": f"{eid} {r.scene or ''} {outcome} {search.get(eid, '')}".lower(),
        }
        data = "".join(f' data-{k}="{escape(v)}"' for k, v in attrs.items())
        link = f'<a href="{escape(hrefs[eid])}">{escape(eid)}</a>' if eid in hrefs else escape(eid)
        err = f' title="{escape(r.error)}"' if r.error else ""
        body.append(
            f'<tr{data}><td>{link}</td><td class="text">{escape(attrs["scene"])}</td>'
            f'<td class="text"><span class="badge {escape(outcome)}{" fail" if r.sr == 0 else ""}"{err}>{escape(outcome)}</span></td>'
            f"<td>{fmt(r.sr)}</td><td>{fmt(r.ne_m)}</td><td>{escape(isr)}</td>"
            f"<td>{fmt(r.instruction_words)}</td><td>{fmt(r.subtask_quantity)}</td>"
            f"<td>{fmt(r.model_calls)}</td><td>{fmt(r.cost_usd, 4)}</td></tr>"
        )

    def opts(values: Iterable[str]) -> str:
        return "".join(f'<option value="{escape(v)}">{escape(v)}</option>' for v in values)

    cols = [
        ("episode", "episode"), ("scene", "scene"), ("outcome", "outcome"), ("sr", "SR"),
        ("ne", "NE (m)"), ("isr", "ISR"), ("words", "words"), ("subtasks", "subtasks"),
        ("calls", "calls"), ("cost", "cost ($)"),
    ]  # fmt: skip
    head = "".join(f'<th data-key="{k}">{escape(t)}</th>' for k, t in cols)
    return (
        '<div class="filters"><input id="filter-text" type="search" placeholder="filter: id, scene, '
        'words of the instruction" size="34"><select id="filter-scene"><option value="">all scenes'
        f'</option>{opts(scenes)}</select><select id="filter-outcome"><option value="">all outcomes'
        f'</option>{opts(outcomes)}</select><span id="filter-count" class="muted"></span></div>'
        f'<table id="episodes"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'
        '<p class="muted">Click a column head to sort; click again to reverse.</p>'
    )


def manifest_html(run: RunFolder) -> str:
    """The manifest facts of a run as a definition list."""
    m = run.manifest
    items = [
        ("run folder", str(run.path.resolve())),
        ("status", m.status),
        ("method", m.method),
        ("models", ", ".join(f"{k}: {v}" for k, v in m.models.items() if v) or "none (no model)"),
        ("protocol", m.protocol.get("name")),
        ("dataset", f"{m.dataset.path} ({m.dataset.episodes} episodes)"),
        ("closed loop", "yes" if run.closed_loop else "no"),
        ("started", m.started_at),
        ("finished", m.finished_at),
        ("version", f"agrivln {m.agrivln_version} · git {m.git_revision or 'unknown'}"),
    ]
    return (
        '<dl class="meta">'
        + "".join(f"<dt>{escape(k)}</dt><dd>{fmt(v)}</dd>" for k, v in items)
        + "</dl>"
    )


def errors_html(rows: Sequence[ResultRow], hrefs: dict[str, str]) -> str:
    """The episodes that ended with an error, with the reason."""
    bad = [r for r in rows if r.error]
    if not bad:
        return '<p class="muted">No errors.</p>'
    items = "".join(
        f'<li><a href="{escape(hrefs.get(r.episode, "#"))}">{escape(r.episode)}</a>: '
        f'<span class="error-text">{escape(str(r.error))}</span></li>'
        for r in bad
    )
    return f"<ul>{items}</ul>"

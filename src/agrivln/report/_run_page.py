"""The run page of the HTML viewer: manifest, report tables, charts, usage, errors, episodes.

Every string from a run folder is escaped here; see :mod:`agrivln.report._html`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from html import escape
from typing import Any

from agrivln.evaluation import RunFolder
from agrivln.report import _svg


def fmt(value: Any, digits: int = 2) -> str:
    """A value for a table cell: floats with ``digits`` decimals, ``–`` for none, escaped."""
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return escape(str(value))


# ----------------------------------------------------------------------------- tables


def tables_html(runs: Sequence[RunFolder]) -> str:
    """The report's tables (:func:`agrivln.report.build_tables`) as HTML, marks kept."""
    from agrivln.report._tables import build_tables, load_run

    tables = build_tables([load_run(run) for run in runs])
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
        parts.append(
            f'<div><table class="report"><caption>{escape(table.title)}</caption>'
            f"<thead><tr>{head1}</tr><tr>{head2}</tr></thead><tbody>{''.join(body)}</tbody></table>"
            f"{notes}</div>"
        )
    notes = "".join(f'<p class="muted">{escape(n)}</p>' for n in tables.notes)
    return f'<div class="tables">{"".join(parts)}</div>{notes}'


def charts_html(runs: Sequence[RunFolder], rows_of: dict[int, list]) -> str:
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


def usage_html(rows: Sequence[dict[str, Any]]) -> str:
    """Episodes, scored, errors, model calls, tokens and cost of a run, summed."""

    def total(key: str) -> float:
        return sum(float(r.get(key) or 0) for r in rows)

    scored = sum(1 for r in rows if r.get("sr") is not None)
    errors = sum(1 for r in rows if r.get("error"))
    items = [
        (f"{len(rows)}", "episodes"),
        (f"{scored}", "scored"),
        (f"{errors}", "errors"),
        (f"{total('model_calls'):,.0f}", "model calls"),
        (f"{total('input_tokens'):,.0f}", "input tokens"),
        (f"{total('output_tokens'):,.0f}", "output tokens"),
        (f"${total('cost_usd'):,.4f}", "cost"),
    ]
    return (
        '<div class="numbers">'
        + "".join(f"<div><b>{v}</b><span>{t}</span></div>" for v, t in items)
        + "</div>"
    )


# ----------------------------------------------------------------------------- run page


def outcome_of(row: dict[str, Any]) -> str:
    """``stop``, ``deviation``, ``no_stop``, ``error`` or ``unfinished``."""
    if row.get("error"):
        return "error"
    if row.get("outcome"):
        return str(row["outcome"])
    return "unfinished"


def episode_list_html(
    rows: Sequence[dict[str, Any]], hrefs: dict[str, str], search: dict[str, str]
) -> str:
    """The sortable, filterable table of episodes (sorting and filtering in viewer.js)."""
    scenes = sorted({str(r.get("scene") or "") for r in rows} - {""})
    outcomes = sorted({outcome_of(r) for r in rows})
    body = []
    for r in rows:
        eid = str(r["episode"])
        outcome = outcome_of(r)
        isr = "–" if r.get("isr_total") is None else f"{r.get('isr_done') or 0} / {r['isr_total']}"
        isr_val = (
            "" if not r.get("isr_total") else f"{(r.get('isr_done') or 0) / r['isr_total']:.4f}"
        )
        attrs = {
            "episode": eid,
            "scene": str(r.get("scene") or ""),
            "outcome": outcome,
            "sr": "" if r.get("sr") is None else str(r["sr"]),
            "ne": "" if r.get("ne_m") is None else str(r["ne_m"]),
            "isr": isr_val,
            "words": str(r.get("instruction_words") or ""),
            "subtasks": str(r.get("subtask_quantity") or ""),
            "calls": str(r.get("model_calls") or ""),
            "cost": "" if r.get("cost_usd") is None else str(r["cost_usd"]),
            "search": f"{eid} {r.get('scene') or ''} {outcome} {search.get(eid, '')}".lower(),
        }
        data = "".join(f' data-{k}="{escape(v)}"' for k, v in attrs.items())
        link = f'<a href="{escape(hrefs[eid])}">{escape(eid)}</a>' if eid in hrefs else escape(eid)
        err = f' title="{escape(str(r.get("error")))}"' if r.get("error") else ""
        body.append(
            f'<tr{data}><td>{link}</td><td class="text">{escape(attrs["scene"])}</td>'
            f'<td class="text"><span class="badge {escape(outcome)}{" fail" if r.get("sr") == 0 else ""}"{err}>{escape(outcome)}</span></td>'
            f"<td>{fmt(r.get('sr'))}</td><td>{fmt(r.get('ne_m'))}</td><td>{escape(isr)}</td>"
            f"<td>{fmt(r.get('instruction_words'))}</td><td>{fmt(r.get('subtask_quantity'))}</td>"
            f"<td>{fmt(r.get('model_calls'))}</td><td>{fmt(r.get('cost_usd'), 4)}</td></tr>"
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
    dataset = m.get("dataset") or {}
    models = m.get("models") or {}
    items = [
        ("run folder", str(run.path.resolve())),
        ("status", m.get("status")),
        ("method", m.get("method")),
        (
            "models",
            (", ".join(f"{k}: {v}" for k, v in models.items() if v) or "none (no model)")
            if isinstance(models, dict)
            else models,
        ),
        ("protocol", (m.get("protocol") or {}).get("name")),
        (
            "dataset",
            f"{dataset.get('path')} ({dataset.get('episodes')} episodes)" if dataset else None,
        ),
        ("closed loop", "yes" if run.closed_loop else "no"),
        ("started", m.get("started_at")),
        ("finished", m.get("finished_at")),
        (
            "version",
            f"agrivln {m.get('agrivln_version')} · git {m.get('git_revision') or 'unknown'}",
        ),
    ]
    return (
        '<dl class="meta">'
        + "".join(f"<dt>{escape(k)}</dt><dd>{fmt(v)}</dd>" for k, v in items)
        + "</dl>"
    )


def errors_html(rows: Sequence[dict[str, Any]], hrefs: dict[str, str]) -> str:
    """The episodes that ended with an error, with the reason."""
    bad = [r for r in rows if r.get("error")]
    if not bad:
        return '<p class="muted">No errors.</p>'
    items = "".join(
        f'<li><a href="{escape(hrefs.get(str(r["episode"]), "#"))}">{escape(str(r["episode"]))}</a>: '
        f'<span class="error-text">{escape(str(r["error"]))}</span></li>'
        for r in bad
    )
    return f"<ul>{items}</ul>"

"""The paper's tables, built from run folders only, and their renderers (md, csv, json, latex).

[`load_run`][] reads one run folder (``manifest.json`` and ``results.jsonl``);
[`build_tables`][] turns runs into [`Tables`][]:

- ``comparison``: one row per run (method, models); column groups "subtask = 2",
  "subtask >= 3" and "all", each with SR, NE, ISR (``mean done / mean N``) and N (episodes,
  with errors counted) — the layout of the AgriVLN paper's main table;
- ``subtasks``: the same with groups 2 / 3 / 4+;
- ``scene``: one column group per scene, headed with the mean instruction length there;
- ``closed_loop``: closed-loop runs only: success, NE, SPL, nDTW, collisions;
- ``instruction``: only when a run used a mistaken instruction (A2A-MI): original against
  ``MIa`` / ``MIn`` / ``MIv`` side by side, with the change in SR and NE
  (`agrivln.report._variants`).

Aggregates come from [`agrivln.protocol.aggregate`][] (spec §6) over the episodes without
an error; errored episodes are counted per cell, never scored. Values have two decimals.
Markdown and LaTeX mark the best value of a column in bold and the worst in italics (SR, ISR,
success, SPL and nDTW: higher is better; NE and collisions: lower is better), when at least
two runs have a value and they differ.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from agrivln._text import csv_cell, md_cell, printable
from agrivln.evaluation import Manifest, ResultRow, RunFolder, read_run
from agrivln.protocol import DEFAULT_PRESET, aggregate, group_rows, subtask_quantity

Better = Literal["high", "low"] | None
Mark = Literal["best", "worst"] | None

CONVENTION = (
    "Best value of a column in bold, worst in italics; SR, ISR, success, SPL and nDTW: higher "
    "is better; NE and collisions: lower is better; replay and closed-loop rows are ranked "
    "separately. ISR is mean done / mean subtasks. "
    "N counts scored episodes (errors in brackets, never scored)."
)


@dataclass(frozen=True)
class Run:
    """One run folder, as the tables see it (read by [`read_run`][agrivln.evaluation.read_run]).

    Attributes:
        path: the folder.
        manifest: its manifest.json.
        rows: the results.jsonl line of each episode (the run folder's rule), in file order.
        name: the run's name in tables when the folder name is not enough.
    """

    path: Path
    manifest: Manifest
    rows: tuple[ResultRow, ...]
    name: str | None = None

    @property
    def label(self) -> str:
        """The run's name in tables: the folder name, or more of its path when two match."""
        return self.name or self.path.name

    @property
    def method(self) -> str:
        """The method name."""
        return self.manifest.method or "?"

    @property
    def closed_loop(self) -> bool:
        """Whether the run was closed loop."""
        return self.manifest.closed_loop or self.manifest.config.get("closed_loop") is True

    @property
    def method_label(self) -> str:
        """The method, marked ``[closed loop]`` for closed-loop runs."""
        return f"{self.method} [closed loop]" if self.closed_loop else self.method

    @property
    def instruction_variant(self) -> str:
        """Which instruction the agents got (``eval --instruction``): ``instruction`` (the
        original, also for runs made before the flag) or ``MIa``, ``MIn``, ``MIv``."""
        return str(self.manifest.config.get("instruction") or "instruction")

    @property
    def models_text(self) -> str:
        """``llm / vlm`` model specs (one when both are the same, ``-`` when none); for a
        timer (the blind baseline's ``steps``), its k and where it was fitted."""
        config = self.manifest.config
        fit = config.get("blind_fit")
        options = config.get("agent_options")
        steps = options.get("steps") if isinstance(options, dict) else None
        if isinstance(fit, dict):
            return f"k={fit.get('steps')} (fit on {Path(str(fit.get('dataset'))).name})"
        if steps is not None:
            return f"k={steps}"
        llm, vlm = self.manifest.models.get("llm"), self.manifest.models.get("vlm")
        if llm and vlm and llm != vlm:
            return f"{llm} / {vlm}"
        return str(llm or vlm or "-")

    @property
    def protocol_name(self) -> str:
        """The protocol preset the run used."""
        return str(self.manifest.protocol.get("name") or DEFAULT_PRESET)

    @property
    def status(self) -> str:
        """``running``, ``finished`` or ``interrupted``."""
        return self.manifest.status

    @property
    def scored(self) -> list[ResultRow]:
        """Rows with a score (no error)."""
        return [r for r in self.rows if r.scored]


def load_run(run_dir: str | Path | RunFolder) -> Run:
    """A run folder's manifest.json and the line of each episode, for the tables.

    Raises:
        agrivln.evaluation.RunFolderError: no readable manifest.json.
    """
    folder = run_dir if isinstance(run_dir, RunFolder) else read_run(run_dir)
    return Run(folder.path, folder.manifest, tuple(folder.results.values()))


# ---------------------------------------------------------------------------- table model
@dataclass(frozen=True)
class Column:
    """One column: its group ("" for label columns), its name and which way is better."""

    group: str
    name: str
    better: Better = None


@dataclass
class Cell:
    """One cell: the text shown, its value (``None`` for text), the mark.

    N cells have the scored episodes as ``value`` and the errored ones as ``errors``.
    """

    text: str
    value: float | None = None
    mark: Mark = None
    errors: int | None = None


@dataclass
class Table:
    """A table of the report."""

    key: str
    title: str
    columns: list[Column]
    rows: list[list[Cell]]
    notes: list[str] = field(default_factory=list)
    row_kinds: list[str] = field(default_factory=list)
    """Per row, what its numbers measure (``replay`` or ``closed loop``); best and worst are
    marked among rows of one kind only. Empty: every row is of one kind."""


@dataclass
class Tables:
    """Every table of a report, the runs they came from and notes on how they were built."""

    runs: list[Run]
    tables: list[Table]
    notes: list[str]

    def get(self, key: str) -> Table | None:
        """The table with this key (``comparison``, ``subtasks``, ``scene``, ``closed_loop``,
        ``instruction``)."""
        return next((t for t in self.tables if t.key == key), None)


def _num(value: float | None, digits: int = 2) -> Cell:
    if value is None:
        return Cell("-")
    return Cell(f"{value:.{digits}f}", round(value, digits))


def _metric_cells(rows: Sequence[ResultRow]) -> list[Cell]:
    """SR, NE, ISR and N cells of one group of rows (errors counted, not scored)."""
    scored = [r for r in rows if r.scored]
    errors = len(rows) - len(scored)
    agg = aggregate(scored)
    isr = Cell(agg.isr_text(2), None if agg.isr_ratio is None else round(agg.isr_ratio, 4))
    n_text = f"{agg.n} ({errors} err)" if errors else str(agg.n)
    return [_num(agg.sr), _num(agg.ne_m), isr, Cell(n_text, agg.n, errors=errors)]


_METRICS: tuple[Column, ...] = (
    Column("", "SR", "high"),
    Column("", "NE", "low"),
    Column("", "ISR", "high"),
    Column("", "N"),
)


def _group_columns(groups: Iterable[str]) -> list[Column]:
    return [Column(g, c.name, c.better) for g in groups for c in _METRICS]


def _label_columns() -> list[Column]:
    return [Column("", "run"), Column("", "method"), Column("", "models")]


def _labels(run: Run) -> list[Cell]:
    variant = run.instruction_variant
    method = run.method_label + (f" [{variant}]" if variant != "instruction" else "")
    return [Cell(run.label), Cell(method), Cell(run.models_text)]


def _grouped_table(
    key: str,
    title: str,
    runs: Sequence[Run],
    groups: Sequence[tuple[str, Callable[[Run], list[ResultRow]]]],
) -> Table:
    rows = []
    for run in runs:
        cells = _labels(run)
        for _name, pick in groups:
            cells.extend(_metric_cells(pick(run)))
        rows.append(cells)
    columns = _label_columns() + _group_columns(name for name, _ in groups)
    kinds = ["closed loop" if run.closed_loop else "replay" for run in runs]
    return Table(key, title, columns, rows, row_kinds=kinds)


def _subtask_picker(by: str, *keys: str) -> Callable[[Run], list[ResultRow]]:
    def pick(run: Run) -> list[ResultRow]:
        grouped = group_rows(run.rows, by=by)  # type: ignore[arg-type]
        return [row for k in keys for row in grouped.get(k, [])]

    return pick


def _scene_picker(scene: str) -> Callable[[Run], list[ResultRow]]:
    return lambda run: [r for r in run.rows if (r.scene or "unknown") == scene]


def _closed_loop_table(runs: Sequence[Run]) -> Table | None:
    closed = [r for r in runs if r.closed_loop]
    if not closed:
        return None
    columns = [
        *_label_columns(),
        Column("closed loop", "success", "high"),
        Column("closed loop", "NE", "low"),
        Column("closed loop", "SPL", "high"),
        Column("closed loop", "nDTW", "high"),
        Column("closed loop", "collisions", "low"),
        Column("closed loop", "N"),
    ]
    rows = []
    for run in closed:
        scored = [r for r in run.scored if r.cl_success is not None]
        errors = len(run.rows) - len(scored)

        def mean(values: Iterable[float | None]) -> float | None:
            given = [float(v) for v in values if v is not None]
            return sum(given) / len(given) if given else None

        n_text = f"{len(scored)} ({errors} err)" if errors else str(len(scored))
        n_cell = Cell(n_text, len(scored), errors=errors)
        rows.append(
            [
                *_labels(run),
                _num(mean(r.cl_success for r in scored)),
                _num(mean(r.cl_ne_m for r in scored)),
                _num(mean(r.cl_spl for r in scored)),
                _num(mean(r.cl_ndtw for r in scored)),
                _num(mean(r.cl_collisions for r in scored)),
                n_cell,
            ]
        )
    return Table("closed_loop", "Closed loop in the synthetic world", columns, rows)


def _mark(table: Table) -> None:
    """Mark best and worst of each column, among rows of one kind (replay SR and NE mean
    something else than closed-loop success and distance, so they are never ranked together)."""
    kinds = table.row_kinds or [""] * len(table.rows)
    for kind in dict.fromkeys(kinds):
        rows = [row for row, k in zip(table.rows, kinds, strict=True) if k == kind]
        for index, column in enumerate(table.columns):
            if column.better is None:
                continue
            values = [v for v in (row[index].value for row in rows) if v is not None]
            if len(values) < 2 or len(set(values)) < 2:
                continue
            best = max(values) if column.better == "high" else min(values)
            worst = min(values) if column.better == "high" else max(values)
            for row in rows:
                cell = row[index]
                if cell.value == best:
                    cell.mark = "best"
                elif cell.value == worst:
                    cell.mark = "worst"


def _grouping_notes(runs: Sequence[Run]) -> list[str]:
    notes = []
    for run in runs:
        sources: dict[str, int] = {}
        below_two = 0
        for row in run.rows:
            quantity, source = subtask_quantity(row)
            sources[source] = sources.get(source, 0) + 1
            below_two += quantity is not None and quantity < 2
        if set(sources) - {"dataset"} or below_two:
            parts = []
            if sources.get("agent"):
                parts.append(
                    f"{sources['agent']} episode(s) grouped by the agent's own subtask count "
                    "(the dataset gives no subtask quantity)"
                )
            if sources.get("none"):
                parts.append(
                    f"{sources['none']} episode(s) with no subtask quantity at all, counted "
                    "only under 'all'"
                )
            if sources.get("dataset") and set(sources) - {"dataset"}:
                parts.append(f"{sources['dataset']} by the dataset's subtask quantity")
            if below_two:
                parts.append(
                    f"{below_two} episode(s) with a subtask quantity below 2, counted only "
                    "under 'all'"
                )
            notes.append(f"{run.label} ({run.method}): " + "; ".join(parts) + ".")
    return notes


def _preset_notes(runs: Sequence[Run]) -> list[str]:
    presets = sorted({run.protocol_name for run in runs})
    if len(presets) < 2:
        return [f"Protocol preset: {', '.join(presets)}."]
    per_preset = "; ".join(
        f"{name} ({', '.join(r.label for r in runs if r.protocol_name == name)})"
        for name in presets
    )
    return [
        f"Protocol presets: {per_preset}.",
        "Runs use different protocol presets: their numbers do not compare.",
    ]


def _distinct_labels(runs: list[Run]) -> list[Run]:
    """Runs whose folder names clash get as many trailing path parts as tell them apart."""
    names = [run.path.name for run in runs]
    if len(set(names)) == len(names):
        return runs
    parts = [run.path.resolve().parts for run in runs]
    out = []
    for run, mine in zip(runs, parts, strict=True):
        if names.count(run.path.name) == 1:
            out.append(run)
            continue
        others = [p for p in parts if p is not mine and p[-1] == mine[-1]]
        depth = 1
        while depth < len(mine) and any(p[-depth:] == mine[-depth:] for p in others):
            depth += 1
        out.append(replace(run, name="/".join(mine[-depth:])))
    return out


def build_tables(runs: Sequence[Run]) -> Tables:
    """Every table of the report for ``runs`` (see the module docstring)."""
    runs = _distinct_labels(list(runs))
    comparison = _grouped_table(
        "comparison",
        "Comparison (paper layout)",
        runs,
        [
            ("subtask = 2", _subtask_picker("subtasks", "2")),
            ("subtask >= 3", _subtask_picker("subtasks", "3+")),
            ("all", lambda run: list(run.rows)),
        ],
    )
    by_quantity = _grouped_table(
        "subtasks",
        "By subtask quantity (2 / 3 / 4+)",
        runs,
        [
            ("2", _subtask_picker("subtasks4", "2")),
            ("3", _subtask_picker("subtasks4", "3")),
            ("4+", _subtask_picker("subtasks4", "4+")),
        ],
    )
    words: dict[str, dict[str, float]] = {}
    for run in runs:
        for row in run.rows:
            if row.instruction_words is not None:
                scene = row.scene or "unknown"
                words.setdefault(scene, {})[row.episode] = float(row.instruction_words)
    all_rows = [row for run in runs for row in run.rows]
    scenes = list(group_rows(all_rows, by="scene"))
    scene_groups = []
    for scene in scenes:
        per = words.get(scene) or {}
        head = f"{scene} ({sum(per.values()) / len(per):.1f} words)" if per else scene
        scene_groups.append((head, _scene_picker(scene)))
    by_scene = _grouped_table("scene", "By scene (mean instruction length)", runs, scene_groups)
    tables = [comparison, by_quantity, by_scene]
    closed = _closed_loop_table(runs)
    if closed is not None:
        tables.append(closed)
    from agrivln.report._variants import instruction_table  # it builds on this module's types

    variants = instruction_table(runs)
    if variants is not None:
        tables.append(variants)
    for table in tables:
        _mark(table)
    notes = _preset_notes(runs)
    if variants is not None:
        notes.extend(variants.notes)
    notes.extend(_grouping_notes(runs))
    for run in runs:
        if run.status != "finished":
            notes.append(f"{run.label}: status {run.status} (not every episode may be in).")
    if any(run.closed_loop for run in runs):
        notes.append(
            "Runs marked [closed loop] ran in the synthetic world: their SR is closed-loop "
            "success (STOP within 2 m of the goal) and NE the final distance to the goal; SPL, "
            "nDTW and collisions are in the closed-loop table."
        )
    notes.append(CONVENTION)
    return Tables(runs, tables, notes)


def published_pairs(
    table: Table, metric: str = "SR"
) -> tuple[list[str], list[float | None], list[float | None]] | None:
    """Each row's label, published figure and ours of ``metric``, from the last column group
    holding ``"<metric> paper"`` beside ``"<metric> ours"`` (the layout of ``agrivln
    reproduce``); ``None`` when the table has no such columns."""
    names = [c.name for c in table.columns]
    paper = [i for i, name in enumerate(names) if name == f"{metric} paper"]
    if not paper or paper[-1] + 1 >= len(names) or names[paper[-1] + 1] != f"{metric} ours":
        return None
    i = paper[-1]
    return (
        [row[0].text for row in table.rows],
        [row[i].value for row in table.rows],
        [row[i + 1].value for row in table.rows],
    )


# ---------------------------------------------------------------------------- renderers
_SELECTION = {
    "subtasks": ("comparison", "subtasks", "closed_loop", "instruction"),
    "scene": ("scene", "closed_loop"),
    "all": ("comparison", "subtasks", "scene", "closed_loop", "instruction"),
}


def _selected(tables: Tables, by: str) -> list[Table]:
    if by == "all":  # every table, those of other builders too (agrivln reproduce's)
        return list(tables.tables)
    keys = _SELECTION.get(by, _SELECTION["all"])
    return [t for t in tables.tables if t.key in keys]


def _header(column: Column) -> str:
    return f"{column.group} {column.name}".strip()


def render_markdown(tables: Tables, *, by: str = "all") -> str:
    """GitHub-flavoured Markdown: one table per section, best **bold**, worst *italic*."""
    out: list[str] = []
    for table in _selected(tables, by):
        out.append(f"### {printable(table.title)}\n")
        out.append("| " + " | ".join(md_cell(_header(c)) for c in table.columns) + " |")
        out.append(
            "|" + "|".join(" --- " if not c.better else " ---: " for c in table.columns) + "|"
        )
        for row in table.rows:
            texts = []
            for cell in row:
                # A method, a label or a model spec from a manifest: a newline or a "|" in
                # it must not open a row or a column.
                text = md_cell(cell.text)
                if cell.mark == "best":
                    text = f"**{text}**"
                elif cell.mark == "worst":
                    text = f"*{text}*"
                texts.append(text)
            out.append("| " + " | ".join(texts) + " |")
        out.append("")
    out.extend(f"- {printable(note)}" for note in tables.notes)
    return "\n".join(out) + "\n"


_LATEX_ESCAPE = {
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "\\": r"\textbackslash{}",
}


def _tex(text: str) -> str:
    text = printable(text)  # a newline ends a LaTeX line; control characters are no text
    return "".join(_LATEX_ESCAPE.get(ch, ch) for ch in text).replace(">=", r"$\geq$")


def render_latex(tables: Tables, *, by: str = "all") -> str:
    """LaTeX ``tabular`` blocks (booktabs), best ``\\textbf``, worst ``\\textit``."""
    out: list[str] = []
    for table in _selected(tables, by):
        spec = "".join("l" if not c.group else "r" for c in table.columns)
        out.append(f"% {table.title}")
        out.append(r"\begin{tabular}{" + spec + "}")
        out.append(r"\toprule")
        spans: list[tuple[str, int, int]] = []
        for index, column in enumerate(table.columns, start=1):
            if spans and spans[-1][0] == column.group:
                spans[-1] = (column.group, spans[-1][1], index)
            else:
                spans.append((column.group, index, index))
        heads, rules = [], []
        for group, first, last in spans:
            width = last - first + 1
            if group:
                heads.append(rf"\multicolumn{{{width}}}{{c}}{{{_tex(group)}}}")
                rules.append(rf"\cmidrule(lr){{{first}-{last}}}")
            else:
                heads.extend([""] * width)
        out.append(" & ".join(heads) + r" \\")
        if rules:
            out.append(" ".join(rules))
        out.append(" & ".join(_tex(c.name) for c in table.columns) + r" \\")
        out.append(r"\midrule")
        for row in table.rows:
            texts = []
            for cell in row:
                text = _tex(cell.text)
                if cell.mark == "best":
                    text = rf"\textbf{{{text}}}"
                elif cell.mark == "worst":
                    text = rf"\textit{{{text}}}"
                texts.append(text)
            out.append(" & ".join(texts) + r" \\")
        out.append(r"\bottomrule")
        out.append(r"\end{tabular}")
        out.append("")
    out.extend(f"% {printable(note)}" for note in tables.notes)
    return "\n".join(out) + "\n"


def render_csv(tables: Tables, *, by: str = "all") -> str:
    """Tidy CSV: one line per (table, run, column group, metric): value, text, mark, errors.

    ``errors`` is set on N lines only: the errored episodes of that cell (``value`` is the
    scored ones). A text cell a spreadsheet would run as a formula (``=``, ``+``, ``-``,
    ``@``) starts with an apostrophe (``agrivln._text.csv_cell``).
    """
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        ["table", "run", "method", "models", "group", "metric", "value", "text", "mark", "errors"]
    )
    for table in _selected(tables, by):
        for row in table.rows:
            run, method, models = row[0].text, row[1].text, row[2].text
            for column, cell in zip(table.columns[3:], row[3:], strict=True):
                value = "" if cell.value is None else cell.value
                cells = [
                    table.key,
                    run,
                    method,
                    models,
                    column.group,
                    column.name,
                    value,
                    cell.text,
                    cell.mark or "",
                    "" if cell.errors is None else cell.errors,
                ]
                writer.writerow([csv_cell(c) for c in cells])
    return buffer.getvalue()


def tables_to_dict(tables: Tables, *, by: str = "all") -> dict[str, Any]:
    """The report as JSON data: runs, tables (columns, rows of cells) and notes."""
    return {
        "runs": [
            {
                "path": str(run.path),
                "method": run.method,
                "models": dict(run.manifest.models),
                "protocol": run.protocol_name,
                "closed_loop": run.closed_loop,
                "status": run.status,
                "episodes": len(run.rows),
                "errors": len(run.rows) - len(run.scored),
            }
            for run in tables.runs
        ],
        "tables": [
            {
                "key": table.key,
                "title": table.title,
                "columns": [
                    {"group": c.group, "name": c.name, "better": c.better} for c in table.columns
                ],
                "rows": [
                    [
                        {"text": c.text, "value": c.value, "mark": c.mark}
                        | ({} if c.errors is None else {"errors": c.errors})
                        for c in row
                    ]
                    for row in table.rows
                ],
            }
            for table in _selected(tables, by)
        ],
        "notes": list(tables.notes),
    }


def render_json(tables: Tables, *, by: str = "all") -> str:
    """[`tables_to_dict`][] as indented JSON."""
    return json.dumps(tables_to_dict(tables, by=by), indent=2) + "\n"


RENDERERS: dict[str, Callable[..., str]] = {
    "md": render_markdown,
    "csv": render_csv,
    "json": render_json,
    "latex": render_latex,
}
"""``--format`` name to renderer ``(tables, by=...) -> str``."""

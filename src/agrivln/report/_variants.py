"""The report's view of A2A-MI: original against mistaken instructions, side by side.

Runs made with ``agrivln eval --instruction MIa|MIn|MIv`` record the variant in their
manifest (``config.instruction``; the original ``instruction`` when absent). Runs that agree
on everything else that decides a score (method, models, protocol preset, loop kind, agent
options, dataset fingerprint) form one row; its column groups are the variants: SR, NE and N
of each, and for each mistaken variant ΔSR and ΔNE against the original, computed over the
episodes both runs scored (so a run that is still going or has errors compares fairly).
"""

from __future__ import annotations

import json
from collections.abc import Sequence

from agrivln.data import INSTRUCTION_KEYS, MISTAKE_KEYS
from agrivln.evaluation import ResultRow
from agrivln.protocol import aggregate
from agrivln.report._tables import Cell, Column, Run, Table

__all__ = ["instruction_table"]

_HEADS = {"instruction": "original"} | {
    key: f"{key} ({kind})" for kind, key in MISTAKE_KEYS.items()
}


def _setting_key(run: Run) -> str:
    manifest = run.manifest
    return json.dumps(
        [
            run.method,
            manifest.models,
            run.protocol_name,
            run.closed_loop,
            manifest.config.get("agent_options") or {},
            manifest.dataset.fingerprint,
        ],
        sort_keys=True,
        default=str,
    )


def _scored(run: Run) -> dict[str, ResultRow]:
    return {r.episode: r for r in run.scored}


def _cell(value: float | None, digits: int = 2, signed: bool = False) -> Cell:
    if value is None:
        return Cell("-")
    return Cell(f"{value:+.{digits}f}" if signed else f"{value:.{digits}f}", round(value, digits))


def instruction_table(runs: Sequence[Run]) -> Table | None:
    """The ``instruction`` table, or ``None`` when no run used a mistaken variant."""
    if all(run.instruction_variant == "instruction" for run in runs):
        return None
    groups: dict[str, dict[str, Run]] = {}
    notes: list[str] = []
    for run in runs:
        by_variant = groups.setdefault(_setting_key(run), {})
        variant = run.instruction_variant
        if variant in by_variant:
            notes.append(
                f"{run.label}: a second {variant} run of the same setting "
                f"({by_variant[variant].label} is shown)"
            )
            continue
        by_variant[variant] = run
    present = [v for v in INSTRUCTION_KEYS if any(v in g for g in groups.values())]
    columns = [Column("", "runs"), Column("", "method"), Column("", "models")]
    for variant in present:
        head = _HEADS.get(variant, variant)
        columns += [Column(head, "SR", "high"), Column(head, "NE", "low")]
        if variant != "instruction":
            columns += [Column(head, "ΔSR", "high"), Column(head, "ΔNE", "low")]
        columns.append(Column(head, "N"))
    rows: list[list[Cell]] = []
    kinds: list[str] = []
    for by_variant in groups.values():
        first = next(iter(by_variant.values()))
        labels = ", ".join(r.label for r in by_variant.values())
        cells = [Cell(labels), Cell(first.method_label), Cell(first.models_text)]
        original = by_variant.get("instruction")
        base = _scored(original) if original is not None else {}
        for variant in present:
            found = by_variant.get(variant)
            if found is None:
                cells += [Cell("-")] * (3 if variant == "instruction" else 5)
                continue
            mine = _scored(found)
            agg = aggregate(mine.values())
            errors = len(found.rows) - len(mine)
            n_text = f"{agg.n} ({errors} err)" if errors else str(agg.n)
            cells += [_cell(agg.sr), _cell(agg.ne_m)]
            if variant != "instruction":
                both = sorted(set(mine) & set(base))
                if both:
                    a = aggregate(base[e] for e in both)
                    b = aggregate(mine[e] for e in both)
                    assert a.sr is not None and b.sr is not None
                    assert a.ne_m is not None and b.ne_m is not None
                    cells += [_cell(b.sr - a.sr, signed=True), _cell(b.ne_m - a.ne_m, signed=True)]
                else:
                    cells += [Cell("-"), Cell("-")]
            cells.append(Cell(n_text, agg.n, errors=errors))
        rows.append(cells)
        kinds.append("closed loop" if first.closed_loop else "replay")
    notes.append(
        "ΔSR and ΔNE: the mistaken variant minus the original, over the episodes both runs "
        "scored; a row holds runs that differ only in --instruction."
    )
    return Table(
        "instruction",
        "Original against mistaken instructions (A2A-MI)",
        columns,
        rows,
        notes=notes,
        row_kinds=kinds,
    )

"""The report's view of A2A-MI: original against mistaken instructions, side by side.

Runs made with ``agrivln eval --instruction MIa|MIn|MIv`` record the variant in their
manifest (``config.instruction``; the original ``instruction`` when absent), and the selected
episodes that had no such variant (``no_variant``: not run). Runs that agree on everything
else that decides a score (method, models, protocol preset, loop kind, agent options, dataset
fingerprint) form one row. Its first group is the original run: SR, NE and N over the episodes
it scored. Each mistaken variant is compared with it on the common set, the episodes both runs
scored: SR and NE of the variant there, ΔSR and ΔNE (variant minus original, both over that
set), N (its size) and how many episodes either run scored that the other did not ("left
out", with how many of them lack the variant), so a run with missing variants, errors or
still going compares fairly and says what it leaves out. Without an original run in the row,
a variant shows its own SR, NE and N.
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


def _no_variant(run: Run) -> set[str]:
    """The selected episodes the run could not give its variant (its manifest's
    ``no_variant``)."""
    return {e.episode for e in run.manifest.no_variant}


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
        if variant != "instruction":
            columns.append(Column(head, "left out"))
    rows: list[list[Cell]] = []
    kinds: list[str] = []
    for by_variant in groups.values():
        first = next(iter(by_variant.values()))
        labels = ", ".join(r.label for r in by_variant.values())
        cells = [Cell(labels), Cell(first.method_label), Cell(first.models_text)]
        original = by_variant.get("instruction")
        base = _scored(original) if original is not None else None
        for variant in present:
            found = by_variant.get(variant)
            if found is None:
                cells += [Cell("-")] * (3 if variant == "instruction" else 6)
                continue
            mine = _scored(found)
            errors = len(found.rows) - len(mine)
            if variant == "instruction" or base is None:
                agg = aggregate(mine.values())
                n_text = f"{agg.n} ({errors} err)" if errors else str(agg.n)
                cells += [_cell(agg.sr), _cell(agg.ne_m)]
                if variant != "instruction":
                    cells += [Cell("-"), Cell("-")]
                cells.append(Cell(n_text, agg.n, errors=errors))
                if variant != "instruction":
                    cells.append(Cell("-"))
                continue
            both = sorted(set(mine) & set(base))
            left_out = len(set(mine) ^ set(base))
            lacking = len(_no_variant(found) & set(base))
            left_text = f"{left_out} ({lacking} no variant)" if lacking else str(left_out)
            if both:
                a = aggregate(base[e] for e in both)
                b = aggregate(mine[e] for e in both)
                assert a.sr is not None and b.sr is not None
                assert a.ne_m is not None and b.ne_m is not None
                cells += [
                    _cell(b.sr),
                    _cell(b.ne_m),
                    _cell(b.sr - a.sr, signed=True),
                    _cell(b.ne_m - a.ne_m, signed=True),
                ]
            else:
                cells += [Cell("-")] * 4
            n_text = f"{len(both)} ({errors} err)" if errors else str(len(both))
            cells.append(Cell(n_text, len(both), errors=errors))
            cells.append(Cell(left_text, left_out))
        rows.append(cells)
        kinds.append("closed loop" if first.closed_loop else "replay")
    notes.append(
        "A mistaken variant's SR, NE, ΔSR and ΔNE are over the episodes both it and the "
        "original run scored (N); ΔSR and ΔNE are the variant minus the original there; "
        "'left out': episodes only one of the two scored, and of them how many have no such "
        "variant in the dataset (not run). A row holds runs that differ only in --instruction."
    )
    return Table(
        "instruction",
        "Original against mistaken instructions (A2A-MI)",
        columns,
        rows,
        notes=notes,
        row_kinds=kinds,
    )

"""The paper's tables from hand-made run folders: values, marks, counts, notes, formats."""

from __future__ import annotations

import csv
import io
import json

import pytest

from agrivln.evaluation import RunFolderError
from agrivln.report import (
    build_tables,
    load_run,
    render_csv,
    render_json,
    render_latex,
    render_markdown,
)


def _row(episode, scene, q, sr, ne, done, total, words=10, error=None):
    return {
        "episode": episode,
        "scene": scene,
        "subtask_quantity": q,
        "instruction_words": words,
        "outcome": None if error else ("stop" if sr else "deviation"),
        "sr": None if error else sr,
        "ne_m": None if error else ne,
        "stop_time_s": None if error else 5.0,
        "isr_done": None if error else done,
        "isr_total": None if error else total,
        "model_calls": 3,
        "input_tokens": 10,
        "output_tokens": 2,
        "cost_usd": 0.0,
        "error": error,
    }


def _run(path, method, rows, *, models=None, protocol="a2a", closed=False, torn=False):
    path.mkdir(parents=True)
    manifest = {
        "schema": "agrivln.run/1",
        "status": "finished",
        "dataset": {"path": None, "fingerprint": "f" * 64, "episodes": len(rows)},
        "method": method,
        "models": models or {"llm": "openai:a", "vlm": "openai:a"},
        "protocol": {"name": protocol},
        "config": {"closed_loop": closed},
        "closed_loop": closed,
    }
    (path / "manifest.json").write_text(json.dumps(manifest))
    text = "".join(json.dumps(r) + "\n" for r in rows)
    (path / "results.jsonl").write_text(text + ('{"episode": "tor' if torn else ""))
    return path


@pytest.fixture
def two_runs(tmp_path):
    a = _run(
        tmp_path / "a",
        "agrivln",
        [
            _row("farm_1", "farm", 2, 1, 0.5, 2, 2, words=10),
            _row("farm_2", "farm", 2, 0, 3.0, 1, 2, words=20),
            _row("forest_1", "forest", 3, 1, 1.0, 3, 3, words=30),
            _row("forest_2", "forest", 4, 0, 4.0, 1, 4, words=40),
            _row(
                "forest_3", "forest", 3, 0, 0.0, 0, 0, words=30, error="ModelUnavailableError: 503"
            ),
        ],
        torn=True,
    )
    b = _run(
        tmp_path / "b",
        "vlm",
        [
            _row("farm_1", "farm", 2, 0, 2.5, None, None, words=10),
            _row("farm_2", "farm", 2, 0, 5.0, None, None, words=20),
            _row("forest_1", "forest", 3, 1, 1.5, None, None, words=30),
            _row("forest_2", "forest", 4, 0, 6.0, None, None, words=40),
            _row("forest_3", "forest", 3, 0, 3.0, None, None, words=30),
        ],
        models={"llm": None, "vlm": "openai:b"},
    )
    return build_tables([load_run(a), load_run(b)])


def _cells(table, row, group):
    names = [c.name for c in table.columns if c.group == group]
    index = [i for i, c in enumerate(table.columns) if c.group == group]
    return dict(zip(names, (table.rows[row][i] for i in index), strict=True))


def test_comparison_values_counts_and_marks(two_runs):
    table = two_runs.get("comparison")
    assert [c.text for c in table.rows[0][:3]] == ["a", "agrivln", "openai:a"]
    assert table.rows[1][2].text == "openai:b"
    two = _cells(table, 0, "subtask = 2")
    assert (two["SR"].text, two["NE"].text, two["ISR"].text, two["N"].text) == (
        "0.50",
        "1.75",
        "1.50 / 2.00",
        "2",
    )
    three = _cells(table, 0, "subtask >= 3")
    assert three["N"].text == "2 (1 err)" and three["ISR"].text == "2.00 / 3.50"
    every = _cells(table, 0, "all")
    assert (
        every["SR"].text == "0.50" and every["NE"].text == "2.12" and every["N"].text == "4 (1 err)"
    )
    other = _cells(table, 1, "all")
    assert other["SR"].text == "0.20" and other["NE"].text == "3.60" and other["ISR"].text == "-"
    # SR higher is better, NE lower is better.
    assert every["SR"].mark == "best" and other["SR"].mark == "worst"
    assert every["NE"].mark == "best" and other["NE"].mark == "worst"
    assert every["ISR"].mark is None  # one run only has an ISR


def test_by_quantity_and_scene_tables(two_runs):
    by_q = two_runs.get("subtasks")
    assert [c.group for c in by_q.columns if c.name == "SR"] == ["2", "3", "4+"]
    assert _cells(by_q, 0, "4+")["NE"].text == "4.00"
    assert _cells(by_q, 0, "3")["N"].text == "1 (1 err)"
    scene = two_runs.get("scene")
    groups = [c.group for c in scene.columns if c.name == "SR"]
    assert groups == ["farm (15.0 words)", "forest (33.3 words)"]
    assert _cells(scene, 1, "forest (33.3 words)")["SR"].text == "0.33"


def test_notes_name_preset_grouping_and_convention(tmp_path):
    run = _run(
        tmp_path / "c",
        "agrivln",
        [
            _row("farm_1", "farm", None, 1, 0.1, 3, 3),
            _row("farm_2", "farm", None, 0, 2.1, 1, 2),
        ],
        protocol="a2a-tara",
    )
    tables = build_tables([load_run(run)])
    text = " ".join(tables.notes)
    assert "a2a-tara" in text and "agent's own subtask count" in text and "lower is better" in text
    comparison = tables.get("comparison")
    assert _cells(comparison, 0, "subtask = 2")["N"].text == "1"
    assert _cells(comparison, 0, "subtask >= 3")["N"].text == "1"


def test_markdown_and_latex_mark_best_and_worst(two_runs):
    md = render_markdown(two_runs)
    assert "| **0.50** |" in md and "| *0.20* |" in md and "subtask >= 3 SR" in md
    assert "Protocol preset: a2a." in md and "1.50 / 2.00" in md
    tex = render_latex(two_runs, by="subtasks")
    assert r"\textbf{0.50}" in tex and r"\textit{0.20}" in tex
    assert r"\multicolumn{4}{c}{subtask $\geq$ 3}" in tex and "By scene" not in tex


def test_csv_and_json(two_runs):
    rows = list(csv.DictReader(io.StringIO(render_csv(two_runs))))
    sr_all = [
        r
        for r in rows
        if r["table"] == "comparison" and r["group"] == "all" and r["metric"] == "SR"
    ]
    assert [(r["method"], r["value"], r["mark"]) for r in sr_all] == [
        ("agrivln", "0.5", "best"),
        ("vlm", "0.2", "worst"),
    ]
    n_three = [
        r
        for r in rows
        if r["table"] == "comparison" and r["group"] == "subtask >= 3" and r["metric"] == "N"
    ]
    assert [(r["value"], r["text"], r["errors"]) for r in n_three] == [
        ("2", "2 (1 err)", "1"),
        ("3", "3", "0"),
    ]
    data = json.loads(render_json(two_runs, by="scene"))
    forest_n = data["tables"][0]["rows"][0][-1]
    assert forest_n == {"text": "2 (1 err)", "value": 2, "mark": None, "errors": 1}
    assert [t["key"] for t in data["tables"]] == ["scene"]
    assert data["runs"][0]["errors"] == 1 and data["runs"][0]["episodes"] == 5


def test_closed_loop_runs_get_their_table(tmp_path):
    row = _row("farm_1", "farm", 2, 1, 0.4, None, None)
    row.update(cl_success=1, cl_ne_m=0.4, cl_spl=0.8, cl_ndtw=0.7, cl_collisions=2)
    run = load_run(_run(tmp_path / "cl", "random", [row], closed=True))
    tables = build_tables([run])
    closed = tables.get("closed_loop")
    assert closed.rows[0][1].text == "random [closed loop]"
    assert [c.text for c in closed.rows[0][3:]] == ["1.00", "0.40", "0.80", "0.70", "2.00", "1"]
    assert "nDTW" in render_markdown(tables)


def test_replay_and_closed_loop_rows_are_never_ranked_together(tmp_path):
    replay = [
        _row("farm_1", "farm", 2, 0, 1.0, None, None),
        _row("farm_2", "farm", 2, 0, 9.0, None, None),
    ]
    closed = [_row("farm_1", "farm", 2, 0, 5.0, None, None)]
    runs = [
        load_run(_run(tmp_path / "r1", "random", replay[:1])),
        load_run(_run(tmp_path / "r2", "vlm", replay[1:])),
        load_run(_run(tmp_path / "cl", "random", closed, closed=True)),
    ]
    comparison = build_tables(runs).get("comparison")
    ne = [_cells(comparison, i, "all")["NE"] for i in range(3)]
    assert [c.value for c in ne] == [1.0, 9.0, 5.0]
    # 5.0 is neither best nor worst: it is the only closed-loop row, ranked on its own.
    assert [c.mark for c in ne] == ["best", "worst", None]


def test_not_a_run_folder(tmp_path):
    with pytest.raises(RunFolderError, match=r"manifest\.json"):
        load_run(tmp_path)


def test_quantity_below_two_and_mixed_presets_are_said(tmp_path):
    # The agent's own list has one subtask (no dataset quantity): grouped by 1, which no
    # column shows; the notes must say those episodes are only under 'all'.
    one = _run(
        tmp_path / "one",
        "agrivln",
        [_row("farm_1", "farm", None, 0, 2.5, 0, 1), _row("farm_2", "farm", 2, 1, 0.5, 2, 2)],
        protocol="a2a-tara",
    )
    other = _run(tmp_path / "other", "vlm", [_row("farm_1", "farm", 2, 0, 1.0, None, None)])
    tables = build_tables([load_run(one), load_run(other)])
    text = " ".join(tables.notes)
    assert "one (agrivln): 1 episode(s) grouped by the agent's own subtask count" in text
    assert "1 by the dataset's subtask quantity" in text
    assert "1 episode(s) with a subtask quantity below 2, counted only under 'all'" in text
    assert "Protocol presets: a2a (other); a2a-tara (one)." in text
    assert "other (vlm)" not in text  # nothing to say about a run grouped by the dataset
    comparison = tables.get("comparison")
    assert _cells(comparison, 0, "subtask = 2")["N"].text == "1"
    assert _cells(comparison, 0, "all")["N"].text == "2"


def test_missing_folder_is_named(tmp_path):
    with pytest.raises(RunFolderError, match="no such folder"):
        load_run(tmp_path / "nowhere")


def test_runs_with_the_same_folder_name_are_told_apart(tmp_path):
    rows = [_row("farm_1", "farm", 2, 1, 0.5, 2, 2)]
    first = _run(tmp_path / "gpt" / "agrivln", "agrivln", rows)
    second = _run(tmp_path / "qwen" / "agrivln", "agrivln", rows)
    alone = _run(tmp_path / "vlm", "vlm", rows)
    tables = build_tables([load_run(first), load_run(second), load_run(alone)])
    labels = [row[0].text for row in tables.get("comparison").rows]
    assert labels == ["gpt/agrivln", "qwen/agrivln", "vlm"]


def test_a_forged_method_cannot_break_a_table_or_run_as_a_formula(tmp_path):
    """A manifest's method with a newline and a '|' stays in its Markdown cell, a LaTeX row
    stays one line, and a CSV cell starting with '=' is text for a spreadsheet (issue 28)."""
    rows = [_row("farm_1", "farm", 2, 1, 0.5, 2, 2)]
    bad = "=HYPERLINK(\"http://x\")|\n| forged | 1.0 |"
    tables = build_tables([load_run(_run(tmp_path / "a", bad, rows))])
    md = render_markdown(tables)
    assert "| forged |" not in md and "\\n\\| forged \\|" in md
    lines = md.splitlines()
    rows_md = [line for line in lines if "HYPERLINK" in line]
    assert rows_md and all(line.startswith("| ") and line.endswith(" |") for line in rows_md)
    assert all("\n" not in line for line in render_latex(tables).splitlines() if "HYPERLINK" in line)
    assert not any(r"\\ forged" in line for line in render_latex(tables).splitlines())
    cells = [row[2] for row in csv.reader(io.StringIO(render_csv(tables)))][1:]
    assert cells and all(cell.startswith("'=HYPERLINK") for cell in cells), cells

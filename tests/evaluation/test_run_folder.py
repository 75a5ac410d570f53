"""One set of rules for a run folder: the runner's repair and the report's reading agree on a
torn line, a second line, an error line then a finished one, and an unfinished episode."""

from __future__ import annotations

import json

import eval_testkit as kit
import pytest

from agrivln.data import load_dataset
from agrivln.evaluation import RunFolderError, RunStore, evaluate, read_run
from agrivln.report import load_run


@pytest.fixture
def finished_run(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    evaluate(
        ds,
        kit.TimeAgent,
        store=RunStore(tmp_path / "run"),
        manifest=kit.manifest(ds, root),
        progress=False,
    )
    return ds, root, tmp_path / "run"


def test_readers_and_the_repair_keep_the_same_line_of_each_episode(finished_run):
    """Before any repair, the report and the viewer already read what a resume keeps."""
    ds, root, run = finished_run
    results = run / "results.jsonl"
    lines = results.read_text().splitlines()
    first = json.loads(lines[0])
    episode = first["episode"]
    error_line = dict(first, error="ModelUnavailableError: 503", sr=None)
    later = dict(first, sr=1 - (first["sr"] or 0))  # a second line after the finished one
    # An error line before the finished one, a second line after it, a torn last line.
    text = [json.dumps(error_line), *lines, json.dumps(later)]
    results.write_text("\n".join(text) + '\n{"episode": "farm_1", "sr"')
    # An episode with a record but no line (a crash between the two writes).
    dropped = json.loads(lines[-1])["episode"]
    results.write_text(results.read_text().replace(lines[-1] + "\n", ""))
    folder = read_run(run)
    table_rows = {r.episode: r.to_json() for r in load_run(run).rows}
    assert folder.results[episode].to_json() == first == table_rows[episode]
    assert dropped not in folder.results and folder.unfinished(dropped)
    assert folder.row(dropped).sr == json.loads(lines[-1])["sr"]
    # The run's repair keeps the same lines and rebuilds the missing one from its record.
    report = RunStore(run).open(kit.manifest(ds, root))
    assert report.finished == {e.id for e in ds.episodes}
    repaired = {r["episode"]: r for r in map(json.loads, results.read_text().splitlines())}
    assert repaired[episode] == first and repaired[dropped] == json.loads(lines[-1])
    assert any("rebuilt the line of" in r for r in report.repairs)
    assert any("cut a torn last line" in r for r in report.repairs)


def test_a_manifest_of_another_schema_is_refused_by_every_reader(tmp_path):
    """The report, the viewer and the runner read a manifest by the same rule."""
    (tmp_path / "manifest.json").write_text('{"schema": "other/9", "method": "x"}')
    with pytest.raises(RunFolderError, match="not an agrivln run manifest"):
        read_run(tmp_path)
    with pytest.raises(RunFolderError, match="not an agrivln run manifest"):
        load_run(tmp_path)
    with pytest.raises(RunFolderError, match="not an agrivln run manifest"):
        RunStore(tmp_path).read_manifest()

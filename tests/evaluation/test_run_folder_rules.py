"""Each rule of the run-folder module on its own, on hand-written folders: what a whole line
is, which names can be episodes, finished against scored, the line rebuilt from a record, the
episode order, where a frame is looked for, and the manifest's fields in their types (gaps
found by mutation testing)."""

from __future__ import annotations

import json

import pytest
from records_kit import SCORE, manifest_json, record_json, run_folder

from agrivln.data import SCENES
from agrivln.evaluation import EpisodeRecord, ResultRow, read_run, result_row
from agrivln.evaluation._records import CLOSED_LOOP_KEYS, SCHEMA, SCHEMA_V1
from agrivln.evaluation._run_folder import (
    episode_sort_key,
    is_finished,
    is_scored,
    read_lines,
    read_record,
    safe_episode_id,
    whole_lines,
)


def _folder(tmp_path, lines=(), records=None, **manifest):
    return run_folder(tmp_path, lines, records, **manifest)


def _line(episode, error=None, **extra):
    return json.dumps({"episode": episode, "error": error, **extra})


def _record(episode="farm_1", **overrides) -> EpisodeRecord:
    return EpisodeRecord.model_validate(record_json(episode, **overrides))


def test_a_whole_line_is_a_results_row_with_a_string_episode_and_an_error_key():
    """Anything else is torn or broken, however much of it is there."""
    assert [r.episode for r in whole_lines([_line("farm_1")])] == ["farm_1"]
    for broken in (
        json.dumps({"episode": "farm_1"}),  # no error key: torn
        json.dumps({"episode": 1, "error": None}),
        json.dumps({"error": None}),
        json.dumps(["episode", "error"]),  # not a mapping at all
        _line("farm_1", sr=7),  # a value outside its bounds
        _line("farm_1", surprise=1),  # a key no line has
    ):
        assert whole_lines([broken]) == [], broken


def test_broken_lines_are_left_out_and_reading_goes_on(tmp_path):
    """A line that is not JSON, not whole, or not a safe name is skipped; later lines count."""
    run = _folder(
        tmp_path,
        [
            _line("farm_1"),
            "{not json",
            json.dumps({"episode": "farm_2"}),
            _line("../../etc/passwd"),
            json.dumps({"error": None, "sr": 1}),
            _line("farm_3"),
        ],
    )
    assert [row.episode for row in read_lines(run)] == ["farm_1", "farm_3"]


def test_an_episode_name_is_never_a_path_or_a_hidden_file():
    """Letters, digits, ``_ . -``, starting with a letter or digit; never anything but text."""
    assert safe_episode_id("farm_12") and safe_episode_id("a.b-c_1")
    for bad in ["../x", ".hidden", "a/b", "", "-x", "a" * 201, None, 12, ["farm_1"]]:
        assert not safe_episode_id(bad), bad


def test_a_record_with_an_error_is_not_scored_and_its_episode_not_finished():
    """A score and an error together (an episode that failed after scoring) runs again."""
    good = _record()
    failed = _record(error="ModelUnavailableError: 503")
    assert is_scored(good) and not is_scored(failed) and not is_scored(_record(score=None))
    fine, erred = ResultRow(episode="farm_1", error=None), ResultRow(episode="farm_1", error="x")
    assert is_finished(fine, good)
    assert not is_finished(erred, good)
    assert not is_finished(fine, failed)
    assert not is_finished(None, good)


def test_a_record_that_is_not_an_episode_record_reads_as_missing(tmp_path):
    """Not JSON, a list, a folder in its place, a field out of its bounds: no record, never an
    exception; the folder says why."""
    run = _folder(tmp_path)
    (run / "episodes" / "farm_1.json").write_text("[1, 2]")
    (run / "episodes" / "farm_2.json").write_text("{torn")
    (run / "episodes" / "farm_3.json").mkdir()
    bad = record_json("farm_5", steps=[{"step": 0, "time_ms": -5, "time_s": 0, "frame": None}])
    (run / "episodes" / "farm_5.json").write_text(json.dumps(bad))
    ids = ("farm_1", "farm_2", "farm_3", "farm_4", "farm_5")
    assert [read_record(run, e) for e in ids] == [None] * 5
    problem = read_run(run).record_problem("farm_5")
    assert "farm_5.json: not an episode record agrivln can read: steps.0.time_ms" in problem


def test_the_rebuilt_line_counts_usage_from_the_record():
    """A record without calls rebuilds a line of 0 calls and tokens, cost unknown."""
    row = result_row(_record(usage={"cost_usd": None}))
    assert (row.model_calls, row.input_tokens, row.output_tokens) == (0, 0, 0)
    assert row.cost_usd is None and row.error is None and row.sr == 1
    usage = {"model_calls": 7, "input_tokens": 70, "output_tokens": 9, "cost_usd": 0.01}
    row = result_row(_record(usage=usage))
    assert [getattr(row, k) for k in usage] == [7, 70, 9, 0.01]


def test_the_rebuilt_line_of_a_closed_loop_record_has_its_metrics():
    """Closed-loop metrics come back under ``cl_`` keys, each from its own field."""
    metrics = {key: index + 1 for index, key in enumerate(CLOSED_LOOP_KEYS)}
    metrics |= {"success": 1, "spl": 0.5, "ndtw": 0.25}
    row = result_row(_record(closed_loop=metrics)).to_json()
    assert {key: row[f"cl_{key}"] for key in CLOSED_LOOP_KEYS} == metrics
    assert not any(k.startswith("cl_") for k in result_row(_record()).to_json())


def test_episodes_sort_by_the_papers_scenes_then_number():
    """``farm_2`` before ``farm_10``, A2A's scenes in the paper's order, then other names."""
    ids = ["zoo_1", "village_2", "farm_10", "orchard", "farm_2", f"{SCENES[1]}_1", "farm_1"]
    ordered = sorted(ids, key=episode_sort_key)
    assert ordered == ["farm_1", "farm_2", "farm_10", f"{SCENES[1]}_1", "village_2",
                       "orchard", "zoo_1"]  # fmt: skip
    assert episode_sort_key("orchard") == (len(SCENES), "orchard", -1, "orchard")
    assert episode_sort_key("farm_3") == (0, "farm", 3, "farm_3")


def test_a_run_lists_its_episodes_in_that_order(tmp_path):
    """Lines and records together, in scene and number order, whatever the file order."""
    run = _folder(
        tmp_path,
        [_line("village_1"), _line("farm_10"), _line("farm_9")],
        {"farm_2": record_json("farm_2")},
    )
    folder = read_run(run)
    assert folder.episode_ids == ["farm_2", "farm_9", "farm_10", "village_1"]


def test_an_episode_with_a_record_and_no_line_is_shown_unfinished(tmp_path):
    """Its line is rebuilt from the record; a record naming another episode is refused."""
    run = _folder(
        tmp_path,
        [_line("farm_1", sr=0)],
        {"farm_2": record_json("farm_2"), "farm_3": record_json("something_else")},
    )
    folder = read_run(run)
    assert folder.row("farm_1") == ResultRow(episode="farm_1", error=None, sr=0)
    assert not folder.unfinished("farm_1")
    row = folder.row("farm_2")
    assert row.episode == "farm_2" and folder.unfinished("farm_2") and row.sr == 1
    # A record that names another episode than its file is no record of this one.
    assert folder.episode("farm_3") is None
    assert "names another episode ('something_else')" in (folder.record_problem("farm_3") or "")


def test_a_forgotten_record_is_read_again(tmp_path):
    """``forget`` drops the cached record of that episode only."""
    run = _folder(tmp_path, records={"farm_1": record_json(), "farm_2": record_json("farm_2")})
    folder = read_run(run)
    assert folder.episode("farm_1") and folder.episode("farm_2")
    failed = dict(SCORE, sr=0)
    (run / "episodes" / "farm_1.json").write_text(json.dumps(record_json(score=failed)))
    (run / "episodes" / "farm_2.json").write_text(json.dumps(record_json("farm_2", score=failed)))
    folder.forget("farm_1")
    assert folder.episode("farm_1").score.sr == 0
    assert folder.episode("farm_2").score.sr == 1  # still the cached one
    folder.forget("farm_7")  # never read: nothing to drop, no error


@pytest.mark.parametrize("name", ["", "a/b.jpg", "a\\b.jpg", "..", "..x.jpg", None])
def test_a_frame_name_that_could_leave_the_folders_finds_nothing(tmp_path, name):
    """A step's frame name with a separator or a leading ``..`` is never looked up."""
    dataset = tmp_path / "ds"
    (dataset / "farm_1" / "frames" / "a").mkdir(parents=True)
    (dataset / "farm_1" / "frames" / "a" / "b.jpg").write_bytes(b"x")
    (dataset / "farm_1" / "frames" / "..x.jpg").write_bytes(b"x")
    # A backslash separates folders on Windows: refused everywhere, even where it is a
    # plain character of a file name.
    (dataset / "farm_1" / "frames" / "a\\b.jpg").write_bytes(b"x")
    run = _folder(tmp_path, dataset={"path": str(dataset), "fingerprint": "f", "episodes": 1})
    assert read_run(run).frame_path("farm_1", name) is None


@pytest.mark.parametrize("closed_loop", [False, True])
def test_a_frame_is_looked_for_first_where_the_run_kind_puts_it(tmp_path, closed_loop):
    """Replay: the dataset's frame first; closed loop: the frame the world rendered first."""
    dataset = tmp_path / "ds"
    (dataset / "farm_1" / "frames").mkdir(parents=True)
    (dataset / "farm_1" / "frames" / "0000.jpg").write_bytes(b"dataset")
    info = {"path": str(dataset), "fingerprint": "f", "episodes": 1}
    run = _folder(tmp_path, dataset=info, closed_loop=closed_loop)
    (run / "frames" / "farm_1").mkdir(parents=True)
    (run / "frames" / "farm_1" / "0000.jpg").write_bytes(b"rendered")
    found = read_run(run).frame_path("farm_1", "0000.jpg")
    assert found is not None
    assert found.read_bytes() == (b"rendered" if closed_loop else b"dataset")


def test_a_manifest_field_of_the_wrong_type_is_refused_naming_it(tmp_path):
    """A manifest whose fields are not of their types is no manifest agrivln wrote: the
    error names the file and each field, and says what to do."""
    from agrivln.evaluation import RunFolderError

    run = _folder(tmp_path, models="gpt", method=7, closed_loop="yes")
    with pytest.raises(RunFolderError) as caught:
        read_run(run)
    text = str(caught.value)
    assert text.startswith(f"{run / 'manifest.json'}: not a manifest agrivln can read: ")
    assert "models: Input should be a valid dictionary" in text and "method" in text
    assert text.endswith("move the folder away, or pass another run folder")


def test_a_key_no_record_declares_is_named_with_its_fix(tmp_path):
    """A key added by hand (a note in the manifest, in a line, in a step) is refused, as the
    models forbid it, with the key's place and what to do."""
    from agrivln.evaluation import RunFolderError

    run = _folder(tmp_path, [_line("farm_1", note="mine")], note="my run")
    with pytest.raises(RunFolderError) as caught:
        read_run(run)
    assert str(caught.value) == (
        f"{run / 'manifest.json'}: not a manifest agrivln can read: note: a key agrivln does "
        "not write; remove it; move the folder away, or pass another run folder"
    )
    (run / "manifest.json").write_text(json.dumps(manifest_json()))
    (problem,) = read_run(run).problems
    assert "line 1: not a result line (note: a key agrivln does not write; remove it)" in problem
    steps = [{"time_ms": 0, "status": "answered", "mood": "fine"}]
    (run / "episodes" / "farm_1.json").write_text(json.dumps(record_json(steps=steps)))
    record_problem = read_run(run).record_problem("farm_1")
    assert record_problem is not None and "steps.0.mood: a key agrivln does not write" in (
        record_problem
    )


def test_a_manifest_of_release_0_1_0_reads_as_the_current_schema(tmp_path):
    """``agrivln.run/1`` is migrated when read (the file is left as it is)."""
    run = _folder(tmp_path, schema=SCHEMA_V1)
    assert read_run(run).manifest.schema_id == SCHEMA
    assert json.loads((run / "manifest.json").read_text())["schema"] == SCHEMA_V1


def test_each_episode_keeps_one_line_and_later_episodes_still_count():
    """After an episode's finished line, its later lines are skipped, not the file's rest."""
    from agrivln.evaluation._run_folder import episode_lines

    rows = [ResultRow(episode="farm_1", error=None, sr=1),
            ResultRow(episode="farm_1", error=None, sr=0),
            ResultRow(episode="farm_2", error=None, sr=0)]  # fmt: skip
    assert episode_lines(rows) == {"farm_1": rows[0], "farm_2": rows[2]}


def test_raw_lines_bound_each_line_and_go_on_after_an_overlong_one(tmp_path):
    """A line over the bound is one marker (never parsed, never held whole in memory); a
    line of exactly the bound is kept; the lines after it are read as usual."""
    import tracemalloc

    from agrivln._limits import MAX_RESULTS_LINE_BYTES
    from agrivln.evaluation._run_folder import _OVERLONG, raw_lines

    run = _folder(tmp_path)
    exact = _line("farm_2", scene="")
    exact = _line("farm_2", scene="x" * (MAX_RESULTS_LINE_BYTES - len(exact) - 1))
    assert len(exact) + 1 == MAX_RESULTS_LINE_BYTES
    huge = _line("farm_9", scene="y" * (20 * MAX_RESULTS_LINE_BYTES))
    with open(run / "results.jsonl", "w") as handle:
        handle.write("\n".join([_line("farm_1"), huge, exact, _line("farm_3"), ""]))
    tracemalloc.start()
    try:
        lines = raw_lines(run)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert lines == [_line("farm_1"), _OVERLONG, exact, _line("farm_3")]
    assert peak < 6 * MAX_RESULTS_LINE_BYTES, peak  # the 20 MiB line was never read whole
    assert [row.episode for row in read_lines(run)] == ["farm_1", "farm_2", "farm_3"]


def test_undecodable_bytes_break_their_line_only(tmp_path):
    """Bytes that are not UTF-8 are replaced: that line is broken, the others are read."""
    run = _folder(tmp_path)
    (run / "results.jsonl").write_bytes(
        _line("farm_1").encode() + b"\n" + b'{"episode": "farm_\xff2", "error": null}\n'
        + _line("farm_3").encode() + b"\n"
    )  # fmt: skip
    assert [row.episode for row in read_lines(run)] == ["farm_1", "farm_3"]


def test_results_and_manifest_of_the_wrong_kind_are_named_in_the_error(tmp_path):
    """A folder where results.jsonl or manifest.json belongs: the error names the file,
    what it is, and what to do."""
    from agrivln.evaluation import RunFolderError

    run = _folder(tmp_path)
    (run / "results.jsonl").unlink()
    (run / "results.jsonl").mkdir()
    with pytest.raises(RunFolderError) as caught:
        read_run(run)
    assert str(caught.value) == (
        f"results.jsonl {run / 'results.jsonl'} is a folder, not a regular file (replace it "
        "with a regular file); move it away (the episode records rebuild it)"
    )
    (run / "results.jsonl").rmdir()
    (run / "manifest.json").unlink()
    (run / "manifest.json").mkdir()
    with pytest.raises(
        RunFolderError, match=r"manifest.json: unreadable \(manifest .* is a folder"
    ):
        read_run(run)


def test_manifests_that_are_no_manifest_are_refused_in_words(tmp_path):
    """No folder, no manifest, a list, bytes that are not UTF-8: each a sentence with a fix."""
    from agrivln.evaluation import RunFolderError

    with pytest.raises(RunFolderError) as caught:
        read_run(tmp_path / "nothing")
    assert str(caught.value) == (
        f"{tmp_path / 'nothing'}: no such folder (pass a run folder of agrivln eval: the one "
        "holding manifest.json)"
    )
    run = _folder(tmp_path)
    (run / "manifest.json").write_text("[1]")
    with pytest.raises(RunFolderError, match="not an agrivln run manifest"):
        read_run(run)
    (run / "manifest.json").write_bytes(b'\xff{"schema": 1}')
    with pytest.raises(RunFolderError) as caught:
        read_run(run)
    assert str(caught.value) == (
        f"{run / 'manifest.json'}: not UTF-8 text (byte 0 is 0xff), so not a manifest agrivln "
        "wrote; move the folder away, or pass another run folder"
    )


def test_readers_name_each_line_they_leave_out(tmp_path):
    """read_run keeps reading, and says for each broken line the file, the line, the field at
    fault and what to do (the report and the viewer print these as warnings)."""
    run = _folder(
        tmp_path,
        [_line("farm_1"), "{not json", json.dumps({"episode": "farm_2", "sr": "high"}), ""],
    )
    folder = read_run(run)
    assert list(folder.results) == ["farm_1"]
    fix = (
        f"; it is left out (resuming the run with agrivln eval --out {run} sets it aside in "
        "superseded/ and rebuilds each episode's line from its record)"
    )
    assert folder.problems == [
        f"{run / 'results.jsonl'} line 2: not JSON (Expecting property name enclosed in double "
        f"quotes: line 1 column 2 (char 1)){fix}",
        f"{run / 'results.jsonl'} line 3: not a result line (sr: Input should be a valid "
        f"integer, unable to parse string as an integer (got 'high'); error: Field required)"
        f"{fix}",
    ]
    assert read_run(_folder(tmp_path / "clean", [_line("farm_1")])).problems == []


def test_a_manifest_of_a_newer_schema_asks_for_a_newer_agrivln(tmp_path):
    from agrivln.evaluation import RunFolderError

    run = _folder(tmp_path, schema="agrivln.run/9")
    with pytest.raises(RunFolderError) as caught:
        read_run(run)
    assert str(caught.value) == (
        f"{run / 'manifest.json'}: written by a newer agrivln (its field schema is "
        f"'agrivln.run/9'; this agrivln reads {SCHEMA!r} and {SCHEMA_V1!r}): upgrade agrivln "
        "(pip install -U agrivln) to read or resume it"
    )
    (run / "manifest.json").write_text(json.dumps({"schema": "agrivln.run/0"}))
    with pytest.raises(RunFolderError, match=r"not an agrivln run manifest .*'agrivln\.run/0'"):
        read_run(run)


@pytest.mark.parametrize("command", ["report", "view"])
def test_report_and_view_warn_of_each_line_they_leave_out(tmp_path, command):
    from typer.testing import CliRunner

    from agrivln.cli import app

    run = _folder(tmp_path, [_line("farm_1", **SCORE), "{not json"], {"farm_1": record_json()})
    args = [command, str(run)] + (["--out", str(tmp_path / "site")] if command == "view" else [])
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert f"warning: {run / 'results.jsonl'} line 2: not JSON (" in result.stderr

"""Each rule of the run-folder module on its own, on hand-written folders: what a whole line
is, which names can be episodes, finished against scored, the line rebuilt from a record, the
episode order, where a frame is looked for, and the manifest's fields in their types (gaps
found by mutation testing)."""

from __future__ import annotations

import json

import pytest

from agrivln.data import SCENES
from agrivln.evaluation import read_run
from agrivln.evaluation._run_folder import (
    CLOSED_LOOP_KEYS,
    SCHEMA,
    checked_manifest,
    episode_sort_key,
    is_finished,
    is_line,
    is_scored,
    read_lines,
    read_record,
    result_row,
    safe_episode_id,
)

SCORE = {"sr": 1, "ne_m": 0.5, "isr_done": 2, "isr_total": 2, "outcome": "stop"}


def _folder(tmp_path, lines=(), records=None, **manifest):
    run = tmp_path / "run"
    (run / "episodes").mkdir(parents=True)
    body = {"schema": SCHEMA, "method": "random", **manifest}
    (run / "manifest.json").write_text(json.dumps(body))
    (run / "results.jsonl").write_text("".join(line + "\n" for line in lines))
    for episode, record in (records or {}).items():
        (run / "episodes" / f"{episode}.json").write_text(json.dumps(record))
    return run


def _line(episode, error=None, **extra):
    return json.dumps({"episode": episode, "error": error, **extra})


def test_a_whole_line_has_a_string_episode_and_an_error_key():
    """Anything else is torn or broken, however much of it is there."""
    assert is_line({"episode": "farm_1", "error": None})
    assert not is_line({"episode": "farm_1"})  # no error key: torn
    assert not is_line({"episode": 1, "error": None})
    assert not is_line({"error": None})
    assert not is_line(["episode", "error"])  # not a mapping at all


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
    assert [row["episode"] for row in read_lines(run)] == ["farm_1", "farm_3"]


def test_an_episode_name_is_never_a_path_or_a_hidden_file():
    """Letters, digits, ``_ . -``, starting with a letter or digit; never anything but text."""
    assert safe_episode_id("farm_12") and safe_episode_id("a.b-c_1")
    for bad in ["../x", ".hidden", "a/b", "", "-x", "a" * 201, None, 12, ["farm_1"]]:
        assert not safe_episode_id(bad), bad


def test_a_record_with_an_error_is_not_scored_and_its_episode_not_finished():
    """A score and an error together (an episode that failed after scoring) runs again."""
    good = {"score": SCORE, "error": None}
    failed = {"score": SCORE, "error": "ModelUnavailableError: 503"}
    assert is_scored(good) and not is_scored(failed) and not is_scored({"error": None})
    assert is_finished({"error": None}, good)
    assert not is_finished({"error": "TimeoutError"}, good)
    assert not is_finished({"error": None}, failed)
    assert not is_finished(None, good)


def test_a_record_that_is_not_a_json_object_reads_as_missing(tmp_path):
    """Not JSON, a list, or a folder in its place: no record, never an exception."""
    run = _folder(tmp_path)
    (run / "episodes" / "farm_1.json").write_text("[1, 2]")
    (run / "episodes" / "farm_2.json").write_text("{torn")
    (run / "episodes" / "farm_3.json").mkdir()
    assert [read_record(run, e) for e in ("farm_1", "farm_2", "farm_3", "farm_4")] == [None] * 4


def test_the_rebuilt_line_counts_missing_usage_as_zero_calls():
    """A record without usage rebuilds a line of 0 calls and tokens, cost unknown."""
    row = result_row({"episode": "farm_1", "scene": "farm", "score": SCORE})
    assert (row["model_calls"], row["input_tokens"], row["output_tokens"]) == (0, 0, 0)
    assert row["cost_usd"] is None and row["error"] is None and row["sr"] == 1
    usage = {"model_calls": 7, "input_tokens": 70, "output_tokens": 9, "cost_usd": 0.01}
    row = result_row({"episode": "farm_1", "score": SCORE, "usage": usage})
    assert [row[k] for k in usage] == [7, 70, 9, 0.01]


def test_the_rebuilt_line_of_a_closed_loop_record_has_its_metrics():
    """Closed-loop metrics come back under ``cl_`` keys, each from its own field."""
    metrics = {key: index + 1 for index, key in enumerate(CLOSED_LOOP_KEYS)}
    row = result_row({"episode": "farm_1", "score": SCORE, "closed_loop": metrics})
    assert {key: row[f"cl_{key}"] for key in CLOSED_LOOP_KEYS} == metrics
    assert not any(k.startswith("cl_") for k in result_row({"score": SCORE, "closed_loop": 3}))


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
        {"farm_2": {"episode": "farm_2", "score": SCORE}},
    )
    folder = read_run(run)
    assert folder.episode_ids == ["farm_2", "farm_9", "farm_10", "village_1"]


def test_an_episode_with_a_record_and_no_line_is_shown_unfinished(tmp_path):
    """Its line is rebuilt from the record under the folder's own name for it."""
    record = {"episode": "something_else", "scene": "farm", "score": SCORE}
    run = _folder(tmp_path, [_line("farm_1", sr=0)], {"farm_2": record})
    folder = read_run(run)
    assert folder.row("farm_1") == {"episode": "farm_1", "error": None, "sr": 0}
    row = folder.row("farm_2")
    assert row["episode"] == "farm_2" and row["unfinished"] is True and row["sr"] == 1


def test_a_forgotten_record_is_read_again(tmp_path):
    """``forget`` drops the cached record of that episode only."""
    run = _folder(tmp_path, records={"farm_1": {"score": SCORE}, "farm_2": {"score": SCORE}})
    folder = read_run(run)
    assert folder.episode("farm_1") and folder.episode("farm_2")
    (run / "episodes" / "farm_1.json").write_text(json.dumps({"score": {"sr": 0}}))
    (run / "episodes" / "farm_2.json").write_text(json.dumps({"score": {"sr": 0}}))
    folder.forget("farm_1")
    assert folder.episode("farm_1") == {"score": {"sr": 0}}
    assert folder.episode("farm_2") == {"score": SCORE}  # still the cached one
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
    run = _folder(tmp_path, dataset={"path": str(dataset)})
    assert read_run(run).frame_path("farm_1", name) is None


@pytest.mark.parametrize("closed_loop", [False, True])
def test_a_frame_is_looked_for_first_where_the_run_kind_puts_it(tmp_path, closed_loop):
    """Replay: the dataset's frame first; closed loop: the frame the world rendered first."""
    dataset = tmp_path / "ds"
    (dataset / "farm_1" / "frames").mkdir(parents=True)
    (dataset / "farm_1" / "frames" / "0000.jpg").write_bytes(b"dataset")
    run = _folder(tmp_path, dataset={"path": str(dataset)}, closed_loop=closed_loop)
    (run / "frames" / "farm_1").mkdir(parents=True)
    (run / "frames" / "farm_1" / "0000.jpg").write_bytes(b"rendered")
    found = read_run(run).frame_path("farm_1", "0000.jpg")
    assert found is not None
    assert found.read_bytes() == (b"rendered" if closed_loop else b"dataset")


def test_manifest_fields_of_the_wrong_type_read_as_missing():
    """Objects that are not objects become ``{}``, texts that are not text ``None``, a
    dataset path that is not text ``None``, a closed_loop that is not a boolean ``False``;
    fields of the right type are kept as they are."""
    bad = {"schema": SCHEMA, "dataset": {"path": 3, "episodes": 2}, "models": "gpt",
           "method": 7, "status": None, "closed_loop": "yes"}  # fmt: skip
    out = checked_manifest(bad)
    assert out["models"] == {} and out["method"] is None and out["status"] is None
    assert out["dataset"] == {"path": None, "episodes": 2}
    assert out["closed_loop"] is False
    good = {"schema": SCHEMA, "dataset": {"path": "/data/a2a"}, "method": "agrivln",
            "closed_loop": True, "models": {"vlm": "x"}}  # fmt: skip
    assert checked_manifest(good) == good
    assert "closed_loop" not in checked_manifest({"schema": SCHEMA})


def test_each_episode_keeps_one_line_and_later_episodes_still_count():
    """After an episode's finished line, its later lines are skipped, not the file's rest."""
    from agrivln.evaluation._run_folder import episode_lines

    rows = [{"episode": "farm_1", "error": None, "sr": 1},
            {"episode": "farm_1", "error": None, "sr": 0},
            {"episode": "farm_2", "error": None, "sr": 0}]  # fmt: skip
    assert episode_lines(rows) == {"farm_1": rows[0], "farm_2": rows[2]}


def test_raw_lines_bound_each_line_and_go_on_after_an_overlong_one(tmp_path):
    """A line over the bound is one marker (never parsed, never held whole in memory); a
    line of exactly the bound is kept; the lines after it are read as usual."""
    import tracemalloc

    from agrivln._limits import MAX_RESULTS_LINE_BYTES
    from agrivln.evaluation._run_folder import _OVERLONG, raw_lines

    run = _folder(tmp_path)
    exact = _line("farm_2", pad="")
    exact = _line("farm_2", pad="x" * (MAX_RESULTS_LINE_BYTES - len(exact) - 1))
    assert len(exact) + 1 == MAX_RESULTS_LINE_BYTES
    huge = _line("farm_9", pad="y" * (20 * MAX_RESULTS_LINE_BYTES))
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
    assert [row["episode"] for row in read_lines(run)] == ["farm_1", "farm_2", "farm_3"]


def test_undecodable_bytes_break_their_line_only(tmp_path):
    """Bytes that are not UTF-8 are replaced: that line is broken, the others are read."""
    run = _folder(tmp_path)
    (run / "results.jsonl").write_bytes(
        _line("farm_1").encode() + b"\n" + b'{"episode": "farm_\xff2", "error": null}\n'
        + _line("farm_3").encode() + b"\n"
    )  # fmt: skip
    assert [row["episode"] for row in read_lines(run)] == ["farm_1", "farm_3"]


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

"""The run folder: atomic records, torn-line repair, resume rules, manifest mismatch."""

from __future__ import annotations

import json
import re

import eval_testkit as kit
import pytest

from agrivln.data import load_dataset
from agrivln.evaluation import RunMismatchError, RunStore, RunStoreError, evaluate
from agrivln.evaluation._store import compare_manifests
from agrivln.protocol import ProtocolConfig


@pytest.fixture
def finished_run(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    store = RunStore(tmp_path / "run")
    evaluate(ds, kit.TimeAgent, store=store, manifest=kit.manifest(ds, root), progress=False)
    return ds, root, tmp_path / "run"


def _count_agent():
    made = []

    def factory(episode):
        made.append(episode.id)
        return kit.TimeAgent(episode)

    return made, factory


def test_manifest_contents(finished_run):
    _, root, run = finished_run
    m = json.loads((run / "manifest.json").read_text())
    assert m["schema"] == "agrivln.run/2" and m["status"] == "finished"
    assert m["dataset"]["path"] == str(root.resolve()) and len(m["dataset"]["fingerprint"]) == 64
    assert m["protocol"]["first_scan_ms"] == 2000 and m["protocol"]["name"] == "a2a"
    assert m["agrivln_version"] and "git_revision" in m and m["finished_at"]


def test_resume_runs_nothing_when_finished(finished_run):
    ds, root, run = finished_run
    made, factory = _count_agent()
    before = (run / "results.jsonl").read_text()
    summary = evaluate(
        ds, factory, store=RunStore(run), manifest=kit.manifest(ds, root), progress=False
    )
    assert made == [] and summary.already_finished == 5 and summary.model_calls == 0
    assert (run / "results.jsonl").read_text() == before


def test_runtime_settings_do_not_block_resume(finished_run):
    ds, root, run = finished_run
    other = kit.manifest(ds, root, config={"seed": 0, "concurrency": 64, "limit": 2})
    report = RunStore(run).open(other)  # no error
    assert report.resumed and not report.overrides and len(report.finished) == 5


@pytest.mark.parametrize(
    "change, field",
    [
        ({"method": "other"}, "method"),
        ({"models": {"llm": None, "vlm": "openai:bigger"}}, "models.vlm"),
        ({"config": {"seed": 1, "concurrency": 4}}, "config.seed"),
        ({"protocol": ProtocolConfig.preset("a2a-tara")}, "protocol.first_scan_ms"),
        ({"dataset_fingerprint": "0" * 64}, "dataset.fingerprint"),
    ],
)
def test_mismatch_refused_with_fields_named_then_forced(finished_run, change, field):
    ds, root, run = finished_run
    new = kit.manifest(ds, root, **change)
    with pytest.raises(RunMismatchError) as info:
        RunStore(run).open(new)
    assert any(d.startswith(field) for d in info.value.differences)
    assert field in str(info.value) and "--force" in str(info.value)
    report = RunStore(run).open(new, force=True)
    overrides = json.loads((run / "manifest.json").read_text())["overrides"]
    assert report.overrides and overrides
    if field.startswith(("protocol", "dataset")):
        # Scores made under other rules cannot stand beside new ones: set aside, re-run.
        assert len(report.finished) == 0
        aside = run / overrides[-1]["superseded"]
        assert len((aside / "results.jsonl").read_text().splitlines()) == 5
        assert len(list((aside / "episodes").glob("*.json"))) == 5
    else:
        assert len(report.finished) == 5 and "superseded" not in overrides[-1]


def test_forced_protocol_change_reruns_every_episode_under_the_new_rules(finished_run):
    ds, root, run = finished_run
    tara = kit.manifest(ds, root, protocol=ProtocolConfig.preset("a2a-tara"))
    made, factory = _count_agent()
    evaluate(ds, factory, store=RunStore(run), manifest=tara, force=True, progress=False)
    assert sorted(made) == sorted(e.id for e in ds.episodes)
    rows = [json.loads(x) for x in (run / "results.jsonl").read_text().splitlines()]
    assert len(rows) == len(ds.episodes)


def test_compare_ignores_prompt_hashes_when_unknown():
    a = {"method": "x", "prompt_hashes": {}}
    b = {"method": "x", "prompt_hashes": {"decision": "abc"}}
    assert compare_manifests(a, b) == []
    assert compare_manifests(dict(a, prompt_hashes={"decision": "old"}), b)


def test_torn_last_line_is_repaired_and_episode_rerun(finished_run):
    ds, root, run = finished_run
    results = run / "results.jsonl"
    lines = results.read_text().splitlines()
    last = json.loads(lines[-1])
    # Simulate a crash mid-append: the last line is cut and its record lost too.
    (run / "episodes" / f"{last['episode']}.json").unlink()
    results.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:25])
    made, factory = _count_agent()
    store = RunStore(run)
    report = store.open(kit.manifest(ds, root))
    assert any("torn" in r for r in report.repairs)
    evaluate(ds, factory, store=store, progress=False)
    assert made == [last["episode"]]
    rows = [json.loads(x) for x in results.read_text().splitlines()]
    assert sorted(r["episode"] for r in rows) == sorted(e.id for e in ds.episodes)
    assert rows[-1] == last


def test_line_missing_but_record_present_is_rebuilt_not_rerun(finished_run):
    ds, root, run = finished_run
    results = run / "results.jsonl"
    lines = results.read_text().splitlines()
    results.write_text("\n".join(lines[:-1]) + "\n")
    made, factory = _count_agent()
    evaluate(ds, factory, store=RunStore(run), manifest=kit.manifest(ds, root), progress=False)
    assert made == []
    assert sorted(results.read_text().splitlines()) == sorted(lines)


def test_line_without_scored_record_is_rerun_once(finished_run):
    ds, root, run = finished_run
    (run / "episodes" / "farm_2.json").write_text('{"episode": "farm_2", "score": nul')
    made, factory = _count_agent()
    evaluate(ds, factory, store=RunStore(run), manifest=kit.manifest(ds, root), progress=False)
    assert made == ["farm_2"]
    episodes = [json.loads(x)["episode"] for x in (run / "results.jsonl").read_text().splitlines()]
    assert sorted(episodes) == sorted(e.id for e in ds.episodes)


def test_unreadable_manifest_is_a_clear_error(tmp_path):
    (tmp_path / "manifest.json").write_text("{broken")
    with pytest.raises(RunStoreError, match="not valid JSON"):
        RunStore(tmp_path).read_manifest()


def test_records_are_written_atomically(finished_run, monkeypatch):
    _, _, run = finished_run
    store = RunStore(run)
    before = (run / "episodes" / "farm_1.json").read_bytes()
    import agrivln.evaluation._files as files

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(files.os, "replace", boom)
    with pytest.raises(OSError):
        files.write_json_atomic(run / "episodes" / "farm_1.json", {"episode": "farm_1"})
    assert (run / "episodes" / "farm_1.json").read_bytes() == before
    assert not list((run / "episodes").glob(".*.tmp"))
    assert kit.record_of(store, "farm_1")["score"] is not None


def test_a_second_runner_on_a_folder_in_use_is_refused_at_once(tmp_path):
    """Two runners on one folder (here two threads, each with its own store): the one that
    opens second is refused with RunFolderInUseError naming the folder and this process's
    PID, and writes nothing; the first finishes every episode alone. (Issue 12 replaced
    sharing one folder by episode ranges: one writer per run folder.)"""
    import os

    from agrivln.evaluation._store import RunFolderInUseError

    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    run = tmp_path / "run"
    first = RunStore(run)
    first.open(kit.manifest(ds, root))
    before = (run / "manifest.json").read_bytes()
    with pytest.raises(RunFolderInUseError, match=rf"{run}.*process {os.getpid()}"):
        RunStore(run).open(kit.manifest(ds, root, protocol=ProtocolConfig.preset("a2a-tara")))
    assert (run / "manifest.json").read_bytes() == before  # nothing written by the second
    summary = evaluate(ds, kit.TimeAgent, store=first, progress=False, handle_signals=False)
    assert summary.finished == len(ds.episodes)
    # The run is over: the folder is free again (and readers never needed the lock).
    again = RunStore(run)
    again.open(kit.manifest(ds, root))
    again.close()


def test_two_forced_protocol_changes_keep_both_sets_of_old_scores(finished_run):
    ds, root, run = finished_run
    tara = kit.manifest(ds, root, protocol=ProtocolConfig.preset("a2a-tara"))
    evaluate(ds, kit.TimeAgent, store=RunStore(run), manifest=tara, force=True, progress=False)
    back = kit.manifest(ds, root)
    evaluate(ds, kit.TimeAgent, store=RunStore(run), manifest=back, force=True, progress=False)
    aside = sorted((run / "superseded").iterdir())
    assert len(aside) == 2  # even within one second, nothing is overwritten
    for folder in aside:
        assert len((folder / "results.jsonl").read_text().splitlines()) == len(ds.episodes)


def test_a_truncated_record_is_set_aside_with_its_line_and_its_episode_runs_again(
    finished_run,
):
    """A record cut short (a copy interrupted, a full disk) is no record: the run says which
    file and why, keeps it and the lines as they were under superseded/, and plays it again."""
    ds, root, run = finished_run
    results = run / "results.jsonl"
    before = results.read_text()
    victim = json.loads(before.splitlines()[0])["episode"]
    path = run / "episodes" / f"{victim}.json"
    cut = path.read_bytes()[: path.stat().st_size // 2]
    path.write_bytes(cut)
    made, factory = _count_agent()
    store = RunStore(run)
    report = store.open(kit.manifest(ds, root))
    (aside,) = (run / "superseded").iterdir()
    said = [r for r in report.repairs if r.startswith(str(path))]
    assert len(said) == 1
    assert re.fullmatch(
        re.escape(f"{path}: unreadable (")
        + r"Expecting .* \(char \d+\)"
        + re.escape(
            f"); set aside as superseded/{aside.name}/episodes/{victim}.json, and {victim} "
            "runs again"
        ),
        said[0],
    ), said[0]
    assert (aside / "episodes" / f"{victim}.json").read_bytes() == cut
    assert (aside / "results.jsonl").read_text() == before  # the line with its score kept
    evaluate(ds, factory, store=store, progress=False)
    assert made == [victim]
    assert store.read_episode(victim) is not None


def test_a_garbage_line_is_named_and_kept_and_no_result_is_lost(finished_run):
    ds, root, run = finished_run
    results = run / "results.jsonl"
    lines = results.read_text().splitlines()
    garbled = [lines[0], '{"episode": "farm_1", garbage', *lines[1:]]
    results.write_text("\n".join(garbled) + "\n")
    made, factory = _count_agent()
    store = RunStore(run)
    report = store.open(kit.manifest(ds, root))
    (aside,) = (run / "superseded").iterdir()
    assert (
        "results.jsonl line 2: not JSON (Expecting property name enclosed in double quotes: "
        "line 1 column 23 (char 22)); dropped (the file as it was is kept as "
        f"superseded/{aside.name}/results.jsonl)"
    ) in report.repairs
    assert (aside / "results.jsonl").read_text().splitlines() == garbled
    evaluate(ds, factory, store=store, progress=False)
    assert made == []  # every episode was finished: nothing computed is run again
    assert results.read_text().splitlines() == lines

"""Run folders written by release 0.1.0 (``agrivln.run/1``, kept in fixtures/release-0.1.0)
read with today's models, show in the report and the viewer, and resume: the finished
episodes are kept, the errored one runs again, and the folder ends as ``agrivln.run/2``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

import factory
from agrivln.actions import Action
from agrivln.agents import Decision
from agrivln.data import load_dataset
from agrivln.evaluation import (
    EpisodeRecord,
    Manifest,
    RunStore,
    build_manifest,
    evaluate,
    read_run,
)
from agrivln.models import Usage
from agrivln.protocol import ProtocolConfig
from factory import BareAgent

RELEASE = Path(__file__).parent / "fixtures" / "release-0.1.0"


@pytest.mark.parametrize("kind", ["replay", "closed-loop", "live"])
def test_every_record_of_the_release_reads_as_its_model(kind):
    run = read_run(RELEASE / kind)
    assert run.manifest.schema_id == "agrivln.run/2"
    assert run.episode_ids
    for episode_id in run.episode_ids:
        assert run.record_problem(episode_id) is None
        record = run.episode(episode_id)
        assert isinstance(record, EpisodeRecord) and record.episode == episode_id
    assert (run.episode("farm_1").closed_loop is not None) == (kind != "replay")
    assert (run.episode("farm_1").live is not None) == (kind == "live")


def test_the_report_and_the_viewer_show_the_release_folders(tmp_path):
    from agrivln.report import build_tables, load_run, render_site

    tables = build_tables([load_run(RELEASE / k) for k in ("replay", "closed-loop", "live")])
    assert [t.key for t in tables.tables][:1] == ["comparison"]
    index = render_site([RELEASE / "replay", RELEASE / "live"], tmp_path / "site")
    assert (index.parent / "run-1" / "episodes" / "farm_2.html").is_file()
    page = (index.parent / "run-2" / "episodes" / "farm_1.html").read_text()
    assert "This record is unreadable" not in page and "viewer-data" in page


class _Walker(BareAgent):
    """Forward until the label's STOP, then STOP: one call of 10 tokens a step."""

    def __init__(self, episode):
        self.episode = episode

    async def start(self, episode_start) -> None:
        return None

    async def act(self, observation) -> Decision:
        stop = observation.time_ms >= self.episode.t_stop_ms
        return Decision(
            Action.STOP if stop else Action.FORWARD,
            raw_text="<action>go</action>",
            usage=Usage(input_tokens=10),
        )


def _release_copy(tmp_path: Path) -> tuple[Path, Path]:
    """The replay folder and its dataset, with frames (the fixture keeps only the JSON)."""
    run = tmp_path / "run"
    shutil.copytree(RELEASE / "replay", run)
    dataset = tmp_path / "dataset"
    shutil.copytree(RELEASE / "dataset", dataset)
    frame = factory.jpeg_bytes()
    for episode in dataset.iterdir():
        labels = json.loads((episode / "label.json").read_text())
        spec = [(x["action"], *x["time_range"]) for x in labels]
        (episode / "frames").mkdir()
        for t in factory.frame_times_ms(spec):
            (episode / "frames" / f"frame_{t // 1000}'{(t % 1000) // 100}.jpg").write_bytes(frame)
    return run, dataset


def test_a_release_folder_resumes_where_it_stopped(tmp_path):
    run, dataset_dir = _release_copy(tmp_path)
    before = {p.name: p.read_bytes() for p in (run / "episodes").glob("*.json")}
    old = json.loads((run / "manifest.json").read_text())
    dataset = load_dataset(dataset_dir)
    from agrivln.data import dataset_fingerprint

    assert dataset_fingerprint(dataset) == old["dataset"]["fingerprint"]
    # The settings of the release's run, as `agrivln eval` would build them today.
    manifest = build_manifest(
        dataset_path=dataset_dir,
        dataset_fingerprint=dataset_fingerprint(dataset),
        dataset_episodes=len(dataset.episodes),
        method=old["method"],
        models=old["models"],
        protocol=ProtocolConfig(),
        config={k: v for k, v in old["config"].items() if k != "closed_loop"},
        prompt_hashes=old["prompt_hashes"],
    )
    store = RunStore(run)
    report = store.open(manifest)
    assert report.resumed and report.finished == {"farm_1", "farm_2"}
    assert report.errored == {"forest_1"} and not report.overrides
    played: list[str] = []

    def factory_(episode):
        played.append(episode.id)
        return _Walker(episode)

    summary = evaluate(dataset, factory_, store=store, progress=False)
    assert played == ["forest_1"] and summary.finished == 1 and summary.exit_code == 0
    assert summary.already_finished == 2
    written = json.loads((run / "manifest.json").read_text())
    assert written["schema"] == "agrivln.run/2" and written["status"] == "finished"
    assert written["started_at"] == old["started_at"]
    Manifest.model_validate(written)
    # The finished records are kept byte for byte; the errored one is replaced.
    after = {p.name: p.read_bytes() for p in (run / "episodes").glob("*.json")}
    assert after["farm_1.json"] == before["farm_1.json"]
    assert after["farm_2.json"] == before["farm_2.json"]
    new = EpisodeRecord.model_validate_json(after["forest_1.json"])
    assert new.error is None and new.score is not None and new.usage.model_calls == len(new.steps)
    lines = [json.loads(x) for x in (run / "results.jsonl").read_text().splitlines()]
    assert sorted(x["episode"] for x in lines) == ["farm_1", "farm_2", "forest_1"]
    assert all(x["error"] is None for x in lines)
    # Read back as one folder: old and new records side by side.
    folder = read_run(run)
    assert all(folder.episode(e) is not None for e in folder.episode_ids)

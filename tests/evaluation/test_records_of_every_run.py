"""The episode files of a replay run, a closed-loop run and a live recording all validate as
``EpisodeRecord`` (and by the published JSON Schema); the live record gets the runner's caps
and cost accounting, because both are made by the one builder."""

from __future__ import annotations

import json
from pathlib import Path

import eval_testkit as kit
import pytest

from agrivln.actions import Action
from agrivln.agents import Decision
from agrivln.data import load_dataset
from agrivln.evaluation import EpisodeRecord, RunStore, evaluate, read_run
from agrivln.evaluation._run_folder import load_record
from agrivln.models import Usage
from factory import BareAgent

ROOT = Path(__file__).resolve().parents[2]


def _validated(run: Path) -> list[EpisodeRecord]:
    """Every record of ``run``, each read by its model and by the published schema."""
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads((ROOT / "docs" / "schemas" / "episode.schema.json").read_text())
    records = []
    for episode_id in read_run(run).episode_ids:
        record = load_record(run, episode_id)  # raises, naming the fields, when it fails
        jsonschema.validate(json.loads((run / "episodes" / f"{episode_id}.json").read_text()), schema)
        records.append(record)
    assert records
    return records


class _Wordy(BareAgent):
    """A long reply and a priced call at every step: what the caps and the sums see."""

    def __init__(self, *_args: object) -> None:
        self.steps = 0

    async def start(self, episode_start) -> None:
        return None

    async def act(self, observation) -> Decision:
        self.steps += 1
        return Decision(
            Action.STOP if self.steps > 8 else Action.FORWARD,
            thought="t" * 25_000,
            raw_text="r" * 25_000,
            usage=Usage(input_tokens=100, output_tokens=7, cost_usd=0.001),
        )


def test_a_replay_run_writes_records_of_the_model(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    store = RunStore(tmp_path / "run")
    evaluate(ds, _Wordy, store=store, manifest=kit.manifest(ds, root), progress=False)
    for record in _validated(tmp_path / "run"):
        assert "dropped" in (record.steps[0].raw_reply or "")
        assert record.usage.cost_usd == pytest.approx(0.001 * len(record.steps))


def test_a_closed_loop_run_writes_records_of_the_model(tmp_path):
    from agrivln.evaluation import EvalOptions, run_eval
    from agrivln.world import generate_dataset

    generate_dataset(
        tmp_path / "world", episodes=1, scenes=["farm"], seed=3, size=(96, 54), workers=1,
        progress=False,
    )
    summary = run_eval(
        EvalOptions(
            dataset=tmp_path / "world",
            method="random",
            out=tmp_path / "run",
            closed_loop=True,
            progress=False,
        )
    )
    assert summary.finished == 1
    (record,) = _validated(tmp_path / "run")
    assert record.closed_loop is not None and record.closed_loop.trajectory
    assert record.steps[0].observation  # what the world added to the frame


def test_a_live_recording_writes_records_of_the_model_with_the_runner_s_caps_and_costs(tmp_path):
    from agrivln.live import LiveOptions, run_live

    record_dir = tmp_path / "rec"
    run_live(
        LiveOptions(
            source="world:farm:1",
            method="random",
            sink=f"jsonl:{tmp_path / 'out.jsonl'}",
            record=record_dir,
            frame_size="96x54",
            max_seconds=1.0,
            budget_ms=3000,
            handle_signals=False,
        ),
        agent=_Wordy(),
    )
    (record,) = _validated(record_dir)
    assert record.live is not None and record.closed_loop is not None
    decided = [s for s in record.steps if s.status in ("answered", "unreadable", "late")]
    assert decided and all("dropped" in (s.raw_reply or "") for s in decided)
    assert record.usage.decision_calls == len(decided)
    assert record.usage.model_calls == len(decided)  # one call each, from their Usage
    assert record.usage.cost_usd == pytest.approx(0.001 * len(decided))
    assert record.usage.input_tokens == 100 * len(decided)

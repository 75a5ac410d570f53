"""The runner: scores equal the full official loop's with fewer calls; errors; concurrency."""

from __future__ import annotations

import asyncio
import json

import eval_testkit as kit
import pytest

from agrivln.data import load_dataset
from agrivln.evaluation import RunStore, evaluate
from agrivln.protocol import ProtocolConfig, score_episode


@pytest.mark.parametrize("preset", ["a2a", "a2a-tara"])
def test_scores_equal_full_loop_with_fewer_calls(tmp_path, preset):
    root = kit.write_varied_dataset(tmp_path / "ds", n_copies=2)
    protocol = ProtocolConfig.preset(preset)
    ds = load_dataset(root, config=protocol)
    assert len(ds.episodes) == 10
    store = RunStore(tmp_path / "run")
    summary = evaluate(
        ds,
        kit.TimeAgent,
        store=store,
        concurrency=3,
        protocol=protocol,
        manifest=kit.manifest(ds, root, protocol=protocol),
        progress=False,
    )
    assert summary.finished == 10 and summary.errors == 0 and not summary.interrupted
    rows = {r["episode"]: r for r in store.read_results()}
    assert len(rows) == 10
    full_calls = 0
    for episode in ds.episodes:
        full = kit.full_loop_answers(episode, protocol)
        full_calls += len(full)
        expected = score_episode(episode.labels, episode.length_m, full, config=protocol)
        row = rows[episode.id]
        for key, value in expected.to_record().items():
            assert row[key] == value, (episode.id, key)
        record = store.read_episode(episode.id)
        assert record["score"]["sr"] == expected.sr
        assert len(record["steps"]) == row["model_calls"] <= len(full)
        for step, answer in zip(record["steps"], full, strict=False):
            assert step["time_ms"] == answer.time_ms
            assert step["action"] == (answer.action.value if answer.action else None)
        assert all(isinstance(s["correct"], bool) for s in record["steps"])
    assert summary.decision_calls < full_calls
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["status"] == "finished" and manifest["protocol"]["name"] == preset


def test_step_record_fields(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    store = RunStore(tmp_path / "run")
    evaluate(
        ds,
        kit.TimeAgent,
        store=store,
        manifest=kit.manifest(ds, root, protocol=ProtocolConfig()),
        progress=False,
    )
    record = store.read_episode("garden_1")
    step = record["steps"][0]
    assert step["frame"] == "frame_0'0.jpg" and step["expert_action"] == "[WAIT]"
    assert set(step) >= {
        "step",
        "time_ms",
        "time_s",
        "prompt_hash",
        "raw_reply",
        "action",
        "thought",
        "subtask_states",
        "correct",
        "usage",
        "notes",
    }
    assert record["subtask_quantity"] == 4 and record["t_stop_s"] == 7.0
    assert record["usage"]["input_tokens"] == 10 * len(record["steps"])


def test_error_episode_recorded_then_rerun(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    manifest = kit.manifest(ds, root, protocol=ProtocolConfig())

    def flaky(episode):
        return kit.TimeAgent(episode, fail_at_ms=1000 if episode.id == "forest_1" else None)

    store = RunStore(tmp_path / "run")
    summary = evaluate(ds, flaky, store=store, manifest=manifest, progress=False)
    assert summary.errors == 1 and summary.finished == 4 and summary.exit_code == 1
    rows = {r["episode"]: r for r in store.read_results()}
    assert rows["forest_1"]["error"].startswith("RuntimeError: backend down")
    assert rows["forest_1"]["sr"] is None and rows["forest_1"]["ne_m"] is None
    record = store.read_episode("forest_1")
    assert record["score"] is None and len(record["steps"]) == 5
    # The same run again: only the errored episode runs, and it now has exactly one line.
    calls = []

    def counting(episode):
        calls.append(episode.id)
        return kit.TimeAgent(episode)

    store2 = RunStore(tmp_path / "run")
    summary2 = evaluate(ds, counting, store=store2, manifest=manifest, progress=False)
    assert calls == ["forest_1"] and summary2.errors == 0 and summary2.exit_code == 0
    lines = store2.read_results()
    assert sorted(r["episode"] for r in lines) == sorted(e.id for e in ds.episodes)
    assert all(r["error"] is None for r in lines)


def test_concurrency_runs_episodes_at_once(tmp_path):
    # Counts episodes in flight rather than timing the run: wall-time speed-ups are measured
    # in benchmarks/concurrency.py, where a busy machine cannot fail the suite.
    root = kit.write_varied_dataset(tmp_path / "ds", n_copies=2)
    ds = load_dataset(root)
    in_flight = 0
    peak = {}

    for n in (1, 10):
        peak[n] = 0

        class Slow(kit.TimeAgent):
            async def act(self, observation, n=n):
                nonlocal in_flight
                in_flight += 1
                peak[n] = max(peak[n], in_flight)
                try:
                    await asyncio.sleep(0.01)
                    return await super().act(observation)
                finally:
                    in_flight -= 1

        evaluate(
            ds,
            Slow,
            store=RunStore(tmp_path / f"run{n}"),
            concurrency=n,
            progress=False,
            manifest=kit.manifest(ds, root, protocol=ProtocolConfig()),
        )
    assert peak[1] == 1
    assert 1 < peak[10] <= 10


def test_progress_counters_and_line():
    from agrivln.evaluation import RunProgress
    from agrivln.models import Usage

    bar = RunProgress(total=4, done=1, rows=[{"sr": 1, "ne_m": 0.5}], enabled=False)
    bar.on_start()
    bar.on_step(Usage(input_tokens=900, output_tokens=300, cost_usd=0.002))
    bar.on_leave()
    bar.on_done({"sr": 0, "ne_m": 3.5, "error": None})
    bar.on_done({"sr": None, "error": "ModelUnavailableError: 503"})
    line = bar.line()
    assert bar.done == 3 and bar.errors == 1 and bar.in_flight == 0
    assert "SR 0.50 NE 2.00" in line and "1.2k tok" in line and "$0.0020" in line
    assert "err 1" in line and "ETA" in line


def test_non_finite_numbers_in_a_record_do_not_lose_the_episode(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)

    class NaNAgent(kit.TimeAgent):
        def episode_record(self):
            return {"temperature": float("nan"), "budget": float("inf")}

    store = RunStore(tmp_path / "run")
    summary = evaluate(
        ds,
        NaNAgent,
        store=store,
        concurrency=2,
        progress=False,
        manifest=kit.manifest(ds, root, protocol=ProtocolConfig()),
    )
    assert summary.finished == 5 and summary.errors == 0 and not summary.interrupted
    record = store.read_episode("farm_1")
    assert record["agent"] == {"temperature": None, "budget": None}
    assert record["score"] is not None and len(store.read_results()) == 5

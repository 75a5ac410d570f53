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
    rows = {r["episode"]: r for r in kit.lines_json(store)}
    assert len(rows) == 10
    full_calls = 0
    for episode in ds.episodes:
        full = kit.full_loop_answers(episode, protocol)
        full_calls += len(full)
        expected = score_episode(episode.labels, episode.length_m, full, config=protocol)
        row = rows[episode.id]
        for key, value in expected.to_record().items():
            assert row[key] == value, (episode.id, key)
        record = kit.record_of(store, episode.id)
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
    record = kit.record_of(store, "garden_1")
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


def test_the_run_summary_scores_the_scored_episodes_not_the_errored_ones(tmp_path):
    """SR and NE printed at the end of a run are the means over the episodes that were scored:
    an episode that ended in an error has no score, and is neither a failure nor a zero."""
    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)

    def flaky(episode):
        return kit.TimeAgent(episode, fail_at_ms=1000 if episode.id == "forest_1" else None)

    store = RunStore(tmp_path / "run")
    summary = evaluate(
        ds, flaky, store=store, manifest=kit.manifest(ds, root, protocol=ProtocolConfig()),
        progress=False,
    )  # fmt: skip
    rows = [r for r in kit.lines_json(store) if r["error"] is None]
    assert summary.errors == 1 and len(rows) == 4 and any(r["sr"] for r in rows)
    assert summary.sr == pytest.approx(sum(r["sr"] for r in rows) / 4)
    assert summary.ne_m == pytest.approx(sum(r["ne_m"] for r in rows) / 4)


def test_error_episode_recorded_then_rerun(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    manifest = kit.manifest(ds, root, protocol=ProtocolConfig())

    def flaky(episode):
        return kit.TimeAgent(episode, fail_at_ms=1000 if episode.id == "forest_1" else None)

    store = RunStore(tmp_path / "run")
    summary = evaluate(ds, flaky, store=store, manifest=manifest, progress=False)
    assert summary.errors == 1 and summary.finished == 4 and summary.exit_code == 1
    rows = {r["episode"]: r for r in kit.lines_json(store)}
    assert rows["forest_1"]["error"].startswith("RuntimeError: backend down")
    assert rows["forest_1"]["sr"] is None and rows["forest_1"]["ne_m"] is None
    record = kit.record_of(store, "forest_1")
    assert record["score"] is None and len(record["steps"]) == 5
    # The same run again: only the errored episode runs, and it now has exactly one line.
    calls = []

    def counting(episode):
        calls.append(episode.id)
        return kit.TimeAgent(episode)

    store2 = RunStore(tmp_path / "run")
    summary2 = evaluate(ds, counting, store=store2, manifest=manifest, progress=False)
    assert calls == ["forest_1"] and summary2.errors == 0 and summary2.exit_code == 0
    lines = kit.lines_json(store2)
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
    from agrivln.evaluation import ResultRow
    from agrivln.evaluation._progress import RunProgress
    from agrivln.models import Usage

    def row(**fields):
        return ResultRow(episode="farm_1", **fields)

    bar = RunProgress(total=4, done=1, rows=[row(sr=1, ne_m=0.5, error=None)], enabled=False)
    bar.on_start()
    bar.on_step(Usage(input_tokens=900, output_tokens=300, cost_usd=0.002))
    bar.on_leave()
    bar.on_done(row(sr=0, ne_m=3.5, error=None))
    bar.on_done(row(sr=None, error="ModelUnavailableError: 503"))
    line = bar.line()
    assert bar.done == 3 and bar.errors == 1 and bar.in_flight == 0
    assert "SR 0.50 NE 2.00" in line and "1.2k tok" in line and "$0.0020" in line
    assert "err 1" in line and "ETA" in line


def test_a_resumed_runs_eta_counts_only_the_episodes_still_to_do(monkeypatch):
    """The ETA is this call's pace times the episodes not yet done, those finished before
    the resume included in the done: 6 of 10 done before, 2 more in 20 s, 2 left: 20 s."""
    from agrivln.evaluation import ResultRow
    from agrivln.evaluation._progress import RunProgress

    now = [100.0]
    monkeypatch.setattr("agrivln.evaluation._progress.time.monotonic", lambda: now[0])
    bar = RunProgress(total=10, done=6, enabled=False)
    assert bar.eta_s() is None
    for _ in range(2):
        now[0] += 10.0
        bar.on_done(ResultRow(episode="farm_1", sr=1, ne_m=0.5, error=None))
    assert bar.eta_s() == pytest.approx(20.0)


def test_durations_over_an_hour_read_hours_minutes_seconds():
    from agrivln.evaluation._progress import _fmt_duration

    assert _fmt_duration(3725) == "1:02:05"
    assert _fmt_duration(7199.9) == "1:59:59"
    assert _fmt_duration(125) == "02:05"
    assert _fmt_duration(None) == "--:--"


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
    record = kit.record_of(store, "farm_1")
    assert record["agent"] == {"temperature": None, "budget": None}
    assert record["score"] is not None and len(kit.lines_json(store)) == 5


def test_an_object_that_is_not_an_agent_is_an_episode_error_naming_what_it_lacks(tmp_path):
    """The runner uses only what ``Agent`` declares: an object with ``start`` and ``act`` but
    without the recorded members is refused per episode, naming them, not guessed around."""
    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)

    class StartAndActOnly:
        def __init__(self, episode):
            self.inner = kit.TimeAgent(episode)

        async def start(self, episode_start):
            await self.inner.start(episode_start)

        async def act(self, observation):
            return await self.inner.act(observation)

    store = RunStore(tmp_path / "run")
    summary = evaluate(
        ds, StartAndActOnly, store=store, progress=False, manifest=kit.manifest(ds, root)
    )
    assert summary.errors == 5 and summary.finished == 0
    error = kit.record_of(store, "farm_1")["error"]
    assert "does not implement agrivln.agents.Agent" in error
    assert "start_usage, subtask_list, prompt_hashes, episode_record" in error


def test_the_agent_starts_on_frame_zero_and_the_session_says_its_kind(tmp_path):
    """``start`` gets the instruction, the id, the scene and the frame at 0.0 s (the same frame
    the first ``act`` gets); a session factory's sessions are driven by their declared kind."""
    from agrivln.protocol import ReplaySession

    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    seen: dict[str, tuple] = {}

    class Watcher(kit.TimeAgent):
        async def start(self, episode_start):
            await super().start(episode_start)
            self.first = episode_start.first_observation
            seen[episode_start.episode_id] = (episode_start.scene, self.first.image_jpeg)

        async def act(self, observation):
            if observation.step == 0:
                assert observation == self.first
            return await super().act(observation)

    kinds: list[str] = []

    def sessions(episode):
        session = ReplaySession(episode)
        kinds.append(session.kind)
        return session

    store = RunStore(tmp_path / "run")
    summary = evaluate(
        ds,
        Watcher,
        store=store,
        progress=False,
        session_factory=sessions,
        official_layout=True,
        manifest=kit.manifest(ds, root),
    )
    assert summary.finished == 5 and summary.errors == 0
    assert kinds == ["replay"] * 5
    for episode in ds.episodes:
        scene, jpeg = seen[episode.id]
        assert scene == episode.scene and jpeg == episode.frames.jpeg(0)
        # A replay session's answers went into the authors' layout.
        assert (store.run_dir / "official" / episode.id / "predict.json").is_file()


def test_an_episode_settled_before_its_first_step_still_starts_on_frame_zero(tmp_path):
    """T_stop before the first scan time: no answer is needed (spec §4, §8), yet the agent's
    start sees frame 0 and the episode is scored (no stop) with its subtask count."""
    import factory

    root = factory.write_dataset(
        tmp_path / "ds", {"farm_1": {"labels": [("[FORWARD]", 0.0, 1.0), ("[STOP]", 1.0, 2.0)]}}
    )
    ds = load_dataset(root)
    store = RunStore(tmp_path / "run")
    summary = evaluate(
        ds, kit.TimeAgent, store=store, progress=False, manifest=kit.manifest(ds, root)
    )
    assert summary.finished == 1 and summary.errors == 0
    record = kit.record_of(store, "farm_1")
    assert record["steps"] == [] and record["score"]["outcome"] == "no_stop"


def test_records_waiting_to_be_written_hold_no_thread_the_frame_reads_need(tmp_path, monkeypatch):
    """Records are written one at a time in a thread of their own. While one is slow to
    write, the records of the episodes that ended with it wait in that thread's queue, not
    in the loop's default executor, so the episodes still playing go on reading their frames
    (records waiting in the default executor held all of its threads, and every frame read
    of the others waited behind a disk)."""
    import os
    import threading

    import factory
    from agrivln.actions import Action
    from agrivln.agents import Decision
    from agrivln.evaluation import _runner
    from agrivln.models import Usage

    # Five default threads (as on one core), six short episodes ending together.
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    short = {f"farm_{i}": {"labels": [("[STOP]", 0.0, 1.0)]} for i in range(1, 7)}
    long = {"forest_1": {"labels": [("[FORWARD]", 0.0, 6.0), ("[STOP]", 6.0, 7.0)]}}
    root = factory.write_dataset(tmp_path / "ds", {**short, **long})
    ds = load_dataset(root)
    release = threading.Event()
    long_steps = []
    write = _runner.record_played

    timed_out = []

    def slow_write(played, *args):
        # The disk is slow until the long episode has played on (20 s at most).
        if played.record.episode != "forest_1" and not release.wait(20):
            timed_out.append(played.record.episode)
        return write(played, *args)

    monkeypatch.setattr(_runner, "record_played", slow_write)

    class Agent(factory.BareAgent):
        def __init__(self, episode) -> None:
            self.episode = episode

        async def start(self, episode_start) -> None:
            pass

        async def act(self, observation) -> Decision:
            if self.episode.id != "forest_1":
                return Decision(Action.STOP, raw_text="[STOP]", usage=Usage())
            await asyncio.sleep(0.05 if observation.step == 0 else 0)  # the short ones end
            long_steps.append(observation.step)
            if len(long_steps) == 10:
                release.set()
            return Decision(Action.FORWARD, raw_text="[FORWARD]", usage=Usage())

    store = RunStore(tmp_path / "run")
    summary = evaluate(
        ds,
        Agent,
        store=store,
        manifest=kit.manifest(ds, root, protocol=ProtocolConfig()),
        concurrency=7,
        progress=False,
    )
    assert summary.finished == 7 and summary.errors == 0
    # The long episode read ten frames while the short ones' records waited: the release
    # came from its steps, not from the 20 s bound.
    assert len(long_steps) >= 10 and not timed_out


def _frame_reads(monkeypatch, *, cached: bool):
    """Where the replay frames are read: (threads of ``jpeg``, threads of the reads from the
    page cache that gave bytes). ``cached=False``: the page cache never holds a frame."""
    import threading

    from agrivln.data import _frames

    waited: list[str] = []
    at_once: list[str] = []
    jpeg, read_cached = _frames.FolderFrames.jpeg, _frames.read_bytes_cached

    def counted_jpeg(self, time_ms):
        waited.append(threading.current_thread().name)
        return jpeg(self, time_ms)

    def counted_cached(path, max_bytes):
        data = read_cached(path, max_bytes) if cached else None
        if data is not None:
            at_once.append(threading.current_thread().name)
        return data

    monkeypatch.setattr(_frames.FolderFrames, "jpeg", counted_jpeg)
    monkeypatch.setattr(_frames, "read_bytes_cached", counted_cached)
    return waited, at_once


@pytest.mark.parametrize("cached", [True, False])
def test_a_frame_in_the_page_cache_is_read_on_the_loop_any_other_in_a_thread(
    tmp_path, monkeypatch, cached
):
    """A replay frame the page cache holds is read on the event loop's thread (a hop to a
    thread and back cost more than the read); one that is not (the read would wait for the
    disk) is read in a worker thread, never on the loop. Either way the scores and records
    are the same."""
    import threading

    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    waited, at_once = _frame_reads(monkeypatch, cached=cached)
    store = RunStore(tmp_path / "run")
    summary = evaluate(
        ds, kit.TimeAgent, store=store, progress=False, manifest=kit.manifest(ds, root)
    )
    assert summary.finished == len(ds.episodes) and summary.errors == 0
    main = threading.main_thread().name
    steps = sum(len(kit.record_of(store, e.id)["steps"]) for e in ds.episodes)
    # Each episode's start reads frame 0, then each step its own frame.
    reads = steps + len(ds.episodes)
    if cached:
        assert waited == [] and at_once == [main] * reads
    else:
        assert at_once == [] and len(waited) == reads and main not in waited
    rows = {r["episode"]: r for r in kit.lines_json(store)}
    for episode in ds.episodes:
        full = kit.full_loop_answers(episode)
        expected = score_episode(episode.labels, episode.length_m, full)
        assert rows[episode.id]["sr"] == expected.sr

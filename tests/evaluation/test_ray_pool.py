"""The parts of ``--ray`` decided before Ray is asked anything: the pool of episode actors a
cluster can hold (:func:`plan_pool`), the ``--ray-runtime-env`` file, the flags' checks, and
the counting of every call (the actors' reports, the driver's ledger). No cluster needed."""

from __future__ import annotations

import asyncio
import json
import os
import time
from pathlib import Path

import pytest

from agrivln.evaluation import EvalOptions, EvalSetupError
from agrivln.evaluation._ray import CallLedger, busy_note, plan_pool, started_note, usage_less
from agrivln.evaluation._ray_actors import ActorStart, CallReports
from agrivln.evaluation._ray_env import read_runtime_env
from agrivln.models import NO_USAGE, Usage


def _options(**kw) -> EvalOptions:
    fields = dict(dataset=Path("ds"), method="vlm", vlm="openai:m", out=Path("out"), ray=True)
    return EvalOptions(**{**fields, **kw})


# ------------------------------------------------------------------ the pool
def test_the_pool_is_sized_from_the_cpus_and_never_past_the_episodes_in_flight():
    """One actor per free CPU, at most --concurrency, --max-in-flight and the episodes."""
    assert plan_pool(2, 0, _options(concurrency=8), episodes=24).actors == 2
    assert plan_pool(16, 0, _options(concurrency=8), episodes=24).actors == 8
    assert plan_pool(16, 0, _options(concurrency=8, max_in_flight=3), episodes=24).actors == 3
    assert plan_pool(16, 0, _options(concurrency=8), episodes=2).actors == 2
    assert plan_pool(2.5, 0, _options(concurrency=8), episodes=24).actors == 2
    # Replicas take their CPUs first.
    replicated = _options(concurrency=8, vlm="hf:x", replicas=2, replica_gpus=0.0)
    assert plan_pool(5, 0, replicated, episodes=24, replicated=1).actors == 3


def test_the_requests_in_flight_are_shared_out_and_add_up_to_the_bound():
    """Each actor's models get a share of --max-in-flight; the shares add up to it, none 0."""
    for actors, bound in [(1, 8), (2, 8), (3, 8), (3, 4), (4, 4), (7, 64)]:
        plan = plan_pool(actors, 0, _options(concurrency=64, max_in_flight=bound), episodes=99)
        assert plan.actors == actors
        assert sum(plan.in_flight) == bound and min(plan.in_flight) >= 1
        assert max(plan.in_flight) - min(plan.in_flight) <= 1


def test_ray_workers_sets_the_pool_and_is_refused_when_the_cluster_cannot_hold_it():
    """--ray-workers N: N actors when the CPUs are there; else one sentence naming the flag."""
    assert plan_pool(8, 0, _options(ray_workers=3), episodes=24).actors == 3
    with pytest.raises(EvalSetupError, match=r"--ray-workers 4 needs 4 CPU\(s\).*has 2: lower"):
        plan_pool(2, 0, _options(ray_workers=4), episodes=24)
    replicated = _options(ray_workers=2, vlm="hf:x", replicas=1, replica_gpus=0.0)
    with pytest.raises(EvalSetupError, match=r"beside the 1 replica.*--ray-workers or --replicas"):
        plan_pool(2, 0, replicated, episodes=24, replicated=1)


@pytest.mark.parametrize(
    ("cpus", "gpus", "kw", "needle"),
    [
        (2, 0, dict(replicas=2, replica_gpus=1.0), "needs 2 GPU(s) but the Ray cluster has 0"),
        (2, 0, dict(replicas=2, replica_gpus=0.0), "lower --replicas"),
        (0.5, 0, {}, "the Ray cluster has 0.5 CPU(s)"),
    ],
)
def test_a_cluster_too_small_is_refused_in_one_sentence(cpus, gpus, kw, needle):
    options = _options(vlm="hf:x", **kw) if kw else _options()
    with pytest.raises(EvalSetupError, match=__import__("re").escape(needle)) as caught:
        plan_pool(cpus, gpus, options, episodes=4, replicated=1)
    assert "\n" not in str(caught.value)


def test_actors_that_must_wait_for_other_jobs_cpus_are_told_not_silent():
    """The cluster's CPUs held by other jobs: the user is told the actors wait, how long
    at most, and the flag; nothing is said when they fit."""
    assert busy_note({"CPU": 2.0}, 2) is None
    assert busy_note({"CPU": 4.0, "GPU": 1.0}, 3) is None
    note = busy_note({"CPU": 0.5}, 2)
    assert note is not None and "0.5 of the cluster's CPU(s) are free now" in note
    assert "need 2" in note and "at most 600 s" in note and "--ray-workers" in note
    assert busy_note({}, 1) is not None


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        (dict(ray=False, ray_workers=2), "--ray-workers needs --ray"),
        (dict(ray=False, ray_runtime_env=Path("env.json")), "--ray-runtime-env needs --ray"),
        (dict(ray_workers=0), "--ray-workers must be at least 1"),
        (dict(ray_workers=5000, concurrency=9000), "--ray-workers must be at most 4096"),
        (dict(ray_workers=9, concurrency=8), "--ray-workers 9 is more than --concurrency 8"),
        (dict(ray_workers=4, max_in_flight=2), "--max-in-flight is 2: raise --max-in-flight"),
    ],
)
def test_the_ray_flags_are_checked(kw, needle):
    problems = "; ".join(_options(**kw).problems())
    assert needle in problems


# ------------------------------------------------------------------ --ray-runtime-env
def _env_file(tmp_path: Path, value: object) -> Path:
    path = tmp_path / "env.json"
    path.write_text(value if isinstance(value, str) else json.dumps(value))
    return path


def test_a_runtime_env_is_read_with_its_paths_made_absolute(tmp_path, monkeypatch):
    (tmp_path / "code").mkdir()
    (tmp_path / "req.txt").write_text("agrivln[ray]\n")
    monkeypatch.chdir(tmp_path)
    env = read_runtime_env(
        _env_file(
            tmp_path,
            {"working_dir": "code", "pip": "req.txt", "env_vars": {"OPENAI_API_KEY": "k"}},
        )
    )
    assert env == {
        "working_dir": str(tmp_path / "code"),
        "pip": str(tmp_path / "req.txt"),
        "env_vars": {"OPENAI_API_KEY": "k"},
    }
    uri = read_runtime_env(_env_file(tmp_path, {"working_dir": "s3://bucket/code.zip"}))
    assert uri == {"working_dir": "s3://bucket/code.zip"}
    listed = read_runtime_env(_env_file(tmp_path, {"pip": ["agrivln[ray]", "orjson"]}))
    assert listed == {"pip": ["agrivln[ray]", "orjson"]}
    ray_form = {"pip": {"packages": ["agrivln"], "pip_check": False}}
    assert read_runtime_env(_env_file(tmp_path, ray_form)) == ray_form


@pytest.mark.parametrize(
    ("value", "needle"),
    [
        ("{not json", "not JSON"),
        ("[1, 2]", "must be a JSON object with working_dir, pip or env_vars (got list)"),
        ({"py_modules": ["x"]}, "unknown field(s) py_modules; agrivln passes working_dir"),
        ({"working_dir": "nowhere"}, "working_dir nowhere: no such folder here"),
        ({"working_dir": 3}, "working_dir must be a folder path or a URI"),
        ({"pip": [1]}, "pip must be a list of requirements"),
        ({"pip": "missing.txt"}, "pip missing.txt: no such requirements file"),
        ({"pip": {"pip_check": True}}, "pip as an object needs packages"),
        ({"env_vars": ["A=1"]}, "env_vars must be an object of names to strings"),
        ({"env_vars": {"A B": "1"}}, "env_vars: 'A B' is not a variable name"),
        ({"env_vars": {"KEY": 3}}, "env_vars.KEY must be a string (got 3)"),
    ],
)
def test_a_bad_runtime_env_is_one_sentence_naming_the_file_and_field(tmp_path, value, needle):
    path = _env_file(tmp_path, value)
    with pytest.raises(EvalSetupError) as caught:
        read_runtime_env(path)
    message = str(caught.value)
    assert message.startswith(f"--ray-runtime-env {path}: ") and needle in message, message


def test_a_runtime_env_that_is_no_file_is_refused_without_reading_it(tmp_path):
    with pytest.raises(EvalSetupError, match="no such file"):
        read_runtime_env(tmp_path / "absent.json")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(EvalSetupError, match="not a regular file"):
        read_runtime_env(fifo)  # a FIFO would block a read forever
    big = tmp_path / "big.json"
    big.write_text(" " * (1024 * 1024 + 1))
    with pytest.raises(EvalSetupError, match="over the limit"):
        read_runtime_env(big)


# ------------------------------------------------------------------ every call counted
def _calls(n: int, tokens: int = 10, cost: float | None = 0.5) -> Usage:
    return Usage(input_tokens=tokens * n, output_tokens=n, calls=n, cost_usd=cost)


def test_the_ledger_counts_open_attempts_only_and_passes_each_report_on():
    ledger = CallLedger()
    seen: list[Usage] = []
    first, second = ledger.open(seen.append), ledger.open(seen.append)
    ledger.add({first: _calls(2), second: _calls(1)})
    ledger.add({first: _calls(1), 999: _calls(5)})  # an unknown attempt is not counted
    assert ledger.close(first) == _calls(2) + _calls(1)
    ledger.add({first: _calls(4)})  # a late report of a closed attempt: not counted
    assert ledger.close(second) == _calls(1)
    assert ledger.close(second) == NO_USAGE
    assert sum(u.calls for u in seen) == 4
    assert usage_less(_calls(5), _calls(2)) == _calls(3, cost=0.0)
    assert usage_less(_calls(5, cost=None), _calls(2)).cost_usd is None


def test_an_actor_reports_at_once_after_a_quiet_spell_and_batches_what_follows():
    """The first call after a quiet spell is taken at once; calls within the interval after
    a take travel together in the next one, summed per attempt."""

    async def go() -> tuple[list[dict[int, Usage]], list[float]]:
        reports = CallReports(interval_s=0.2)
        taken, times = [], []
        start = time.monotonic()

        async def taker() -> None:
            for _ in range(2):
                taken.append(await reports.take())
                times.append(time.monotonic() - start)

        task = asyncio.create_task(taker())
        await asyncio.sleep(0.01)
        reports.add(1, _calls(1))
        await asyncio.sleep(0.02)
        for attempt in (1, 2, 1):
            reports.add(attempt, _calls(1))
        await task
        return taken, times

    taken, times = asyncio.run(go())
    assert taken == [{1: _calls(1)}, {1: _calls(1) + _calls(1), 2: _calls(1)}]
    assert times[0] < 0.15  # at once (a loaded box is slow, not 0.2 s slow)
    assert times[1] >= 0.2  # the rest waited for the interval


def test_a_result_takes_the_waiting_calls_and_the_stream_then_sends_nothing_of_them():
    """An episode's result takes every call counted so far (``take_now``: it goes to the
    driver anyway). The stream sends nothing while nothing new is counted, nor when a result
    took the calls before the interval passed (no empty report, no call twice); a call
    counted after a quiet interval goes at once."""

    async def go() -> list[object]:
        reports = CallReports(interval_s=0.2)
        seen: list[object] = []
        reports.add(1, _calls(2))
        reports.add(2, _calls(1))
        seen.append(reports.take_now())  # a result took them
        stream = asyncio.create_task(reports.take())
        await asyncio.sleep(0.05)
        seen.append(stream.done())  # nothing new counted
        reports.add(2, _calls(1))
        await asyncio.sleep(0.05)
        seen.append(reports.take_now())  # the next result, within the interval
        await asyncio.sleep(0.25)  # the stream's wait is over: it finds nothing left
        seen.append(stream.done())
        start = time.monotonic()
        reports.add(1, _calls(1))
        seen.append(await stream)
        seen.append(time.monotonic() - start)
        return seen

    seen = asyncio.run(go())
    assert seen[:5] == [{1: _calls(2), 2: _calls(1)}, False, {2: _calls(1)}, False, {1: _calls(1)}]
    assert seen[5] < 0.15  # at once after the quiet interval (a loaded box is slow)


def test_a_result_sent_as_text_is_written_as_the_local_run_writes_it(tmp_path):
    """What an actor sends (``Played.packed``: the record's text and results line, made
    where it was played) is written byte for byte as the local runner writes the same
    record; after a discarded attempt its text, line and counts say so."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from records_kit import record_json

    from agrivln.evaluation._build import after_discarded
    from agrivln.evaluation._records import DiscardedAttempt, EpisodeRecord
    from agrivln.evaluation._runner import Played, record_played, record_played_text
    from agrivln.evaluation._store import RunStore

    record = EpisodeRecord.model_validate(record_json())
    played = Played(record, [], [_calls(1)] * 3, NO_USAGE, False)
    folders = []
    for name, write in (("local", record_played), ("sent", record_played_text)):
        store = RunStore(tmp_path / name)
        store.run_dir.mkdir()
        (store.run_dir / "episodes").mkdir()
        sent = played if write is record_played else played.packed()
        row = write(sent, store, False, 200)  # type: ignore[arg-type]
        folders.append((store.episode_path(record.episode).read_bytes(),
                        store.results_path.read_bytes(), row))  # fmt: skip
    assert folders[0] == folders[1]
    packed = played.packed()
    assert (packed.steps, packed.usage, packed.discarded_calls) == (3, played.usage, 0)
    assert packed.usage.calls == 3
    assert packed.record() == record
    lost = [DiscardedAttempt(attempt=1, reason="its Ray actor died on n1", usage=_calls(4))]
    again = packed.with_discarded(lost)
    assert again.record() == after_discarded(record, lost)
    assert again.discarded_calls == 4 and again.row == packed.row
    assert packed.with_discarded([]) is packed


def test_a_discarded_attempt_is_kept_in_the_record_and_read_back():
    """The driver's record of an episode played again keeps each given-up attempt with its
    usage; it validates as an episode record, reads back the same, and the record of an
    episode that lost none has no ``discarded`` key (written only when set)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from records_kit import record_json

    from agrivln.evaluation._build import after_discarded
    from agrivln.evaluation._records import DiscardedAttempt, EpisodeRecord

    plain = EpisodeRecord.model_validate(record_json())
    assert "discarded" not in plain.to_json()
    lost = [
        DiscardedAttempt(attempt=1, reason="its Ray actor died on n1", usage=_calls(3)),
        DiscardedAttempt(attempt=2, reason="its Ray actor died on n2", usage=_calls(1)),
    ]
    written = after_discarded(plain, lost).to_json()
    assert [(d["attempt"], d["usage"]["calls"]) for d in written["discarded"]] == [(1, 3), (2, 1)]
    assert written["usage"] == plain.to_json()["usage"]  # the kept attempt's usage only
    again = EpisodeRecord.model_validate(json.loads(json.dumps(written)))
    assert again.discarded == lost
    with pytest.raises(ValueError, match="attempt"):
        EpisodeRecord.model_validate({**written, "discarded": [{"attempt": 0, "reason": "x"}]})


def test_the_started_note_counts_nodes_by_their_id_not_their_address():
    """Two nodes of one host share its name and address: the note tells them apart by id."""
    host = "box (10.0.0.2)"
    starts = [ActorStart(host, 1, None, "a"), ActorStart(host, 2, None, "b"),
              ActorStart(host, 3, None, "a")]  # fmt: skip
    assert (
        started_note(starts) == "Ray: 3 episode actor(s) started on 2 node(s) (2/1 actor(s) each)"
    )
    one = [ActorStart(host, 1, None, "a"), ActorStart(host, 2, None, "a")]
    assert started_note(one) == "Ray: 2 episode actor(s) started on 1 node(s) (2 actor(s) each)"

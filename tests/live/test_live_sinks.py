"""The sinks' delivery rule: network sinks send the newest command, the JSON-lines sink every one."""

from __future__ import annotations

import json
import threading

import pytest

from agrivln.actions import Action
from agrivln.live._commands import Speeds, command_for
from agrivln.live._sinks import JsonlSink, ThreadedSink


def _commands(n: int):
    actions = [Action.FORWARD, Action.LEFT_ROTATE, Action.RIGHT_ROTATE, Action.STOP]
    return [
        command_for(actions[i % 4], Speeds(), seq=i, time_s=i * 0.2, unix_time_s=1e9 + i * 0.2)
        for i in range(n)
    ]


def test_the_jsonl_sink_writes_every_command_in_order_however_fast_they_come(tmp_path):
    """A burst of commands faster than the writer thread: every one is a line, none superseded."""
    out = tmp_path / "commands.jsonl"
    sink = JsonlSink(str(out), command_hz=0)
    commands = _commands(2000)
    for command in commands:
        sink.send(command)
    assert sink.flush(timeout_s=30)
    sink.close()
    lines = [json.loads(line) for line in out.read_text(encoding="utf-8").splitlines()]
    assert [line["seq"] for line in lines] == list(range(2000))
    report = sink.report()
    assert report.superseded == 0 and report.delivered == 2000 and report.sends == 2000


class _SlowSink(ThreadedSink):
    """A network-like sink whose first delivery waits until the test lets it go."""

    name = "slow"

    def __init__(self) -> None:
        self.release = threading.Event()
        self.started = threading.Event()
        self.got: list[int] = []
        super().__init__(command_hz=0)

    def _deliver(self, command) -> None:
        self.started.set()
        self.release.wait(10)
        self.got.append(command.seq)


def test_a_network_sink_sends_the_newest_pending_command_and_counts_the_rest_superseded():
    """While one delivery is in flight, of the commands queued behind it only the newest goes."""
    sink = _SlowSink()
    first, *rest = _commands(5)
    sink.send(first)
    assert sink.started.wait(10)
    for command in rest:
        sink.send(command)
    sink.release.set()
    assert sink.flush(timeout_s=10)
    sink.close()
    assert sink.got == [0, 4]
    assert sink.report().superseded == 3


def test_a_sink_url_with_credentials_is_shown_and_recorded_redacted():
    """``--sink http://user:KEY@robot/cmd?token=KEY``: the name printed and recorded in the
    live record (its sinks list) holds no credential; the URL itself is what is used."""
    from agrivln.live._sinks import HttpSink

    url = "http://user:KEY-987654@127.0.0.1:9/cmd?token=KEY-987654"
    sink = HttpSink(url)
    assert "KEY-987654" not in sink.name and sink.name.startswith("http://***@127.0.0.1:9/")
    assert sink.url == url


class _StopRefusingSink(ThreadedSink):
    """A receiver that takes motions and refuses every stop (a robot whose stop handler fails)."""

    name = "refuses-stops"

    def __init__(self, **kw) -> None:
        self.got: list[int] = []
        self.refused = threading.Event()
        super().__init__(command_hz=0, **kw)

    def _deliver(self, command) -> None:
        if command.is_stop:
            self.refused.set()
            raise ConnectionError("stop handler failed")
        self.got.append(command.seq)


def test_a_sink_that_never_delivered_the_final_stop_says_so_in_its_report():
    """A motion got through, the final stop never did: the sink's report (``live.json``'s
    ``sinks`` entry) says the final stop was not delivered, and the run's failures (printed,
    exit code 1) say the robot may still be moving; after the close too."""
    from agrivln.live._sinks import command_failures

    sink = _StopRefusingSink()
    forward, _, _, stop = _commands(4)
    sink.send(forward)
    assert sink.flush(timeout_s=10)
    sink.send(stop)
    assert sink.refused.wait(10)
    reports = [sink.report()]
    sink.close(timeout_s=0.5)
    reports.append(sink.report())
    for report in reports:
        record = report.to_record()
        assert record["delivered"] == 1 and record["final_delivered"] is False, record
        assert record["last_error"] == "ConnectionError: stop handler failed"
        (failure,) = command_failures([report])
        assert "never delivered the final stop" in failure and "stop it by hand" in failure
    assert sink.got == [forward.seq]


def test_a_sink_retries_what_it_owes_for_its_final_stop_s_when_it_closes():
    """``close()`` keeps sending the refused stop (every 0.1 s) for the sink's ``final_stop_s``
    (``--final-stop-s``, 5 s by default) and then gives up; out-of-range values are refused."""
    import math
    import time

    import pytest

    from agrivln.live._sinks import DEFAULT_FINAL_STOP_S, SinkError

    default = _StopRefusingSink()
    default.close()  # nothing owed: at once
    assert default.final_stop_s == DEFAULT_FINAL_STOP_S == 5.0
    sink = _StopRefusingSink(final_stop_s=0.6)
    sink.send(_commands(4)[3])
    assert sink.refused.wait(10)
    start = time.monotonic()
    sink.close()
    took = time.monotonic() - start
    assert 0.55 <= took < 5.0, took
    assert sink.report().sends >= 3  # retried while closing, not given up at once
    for bad in (0, -1.0, math.nan, math.inf, 601):
        with pytest.raises(SinkError, match="--final-stop-s must be above 0 and at most 600"):
            _StopRefusingSink(final_stop_s=bad)


def test_mcap_log_and_publish_times_are_unix_nanoseconds(tmp_path):
    """Each MCAP message carries its wall-clock time in nanoseconds since 1970 (what
    Foxglove places on its timeline), for frames and decisions alike."""
    pytest.importorskip("mcap")
    from mcap.reader import make_reader

    from agrivln.live._mcap import McapRecorder
    from factory import jpeg_bytes

    path = tmp_path / "live.mcap"
    recorder = McapRecorder(path)
    recorder.frame(jpeg_bytes(), 1_700_000_000.25)
    recorder.decision({"step": 0}, 1_700_000_000.5)
    recorder.close()
    with path.open("rb") as fh:
        times = [(m.log_time, m.publish_time) for _, _, m in make_reader(fh).iter_messages()]
    expected = [1_700_000_000_250_000_000, 1_700_000_000_500_000_000]
    assert len(times) == 2
    for (log_time, publish_time), want in zip(times, expected, strict=True):
        assert log_time == publish_time and abs(log_time - want) < 1000  # float seconds: 1 us


def test_a_record_folder_that_exists_and_is_not_empty_is_refused(tmp_path):
    """``--record`` into a folder holding an earlier run's files (or onto a file) is
    refused before anything is written; an empty existing folder is taken."""
    from agrivln.live._record import LiveRecorder, RecordError

    used = tmp_path / "used"
    used.mkdir()
    (used / "live.json").write_text("{}")
    with pytest.raises(RecordError, match="not empty"):
        LiveRecorder(used, "farm_1")
    assert [p.name for p in used.iterdir()] == ["live.json"]
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(RecordError):
        LiveRecorder(a_file, "farm_1")

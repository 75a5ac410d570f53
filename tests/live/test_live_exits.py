"""Every way out of ``agrivln live`` leaves the robot stopped, tried as a careless user would:
a stream that never answers and Ctrl-C meanwhile, SIGINT mid-run, SIGTERM while the final
stop is still being refused, and a source that is slow to close. The robot's receiver is an
HTTP server run by the test, which logs every request with its arrival time."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from live_kit import CommandServer, TimedModel, gaps_s, step_reply, write_video

from agrivln.agents import make_agent
from agrivln.live import LiveOptions, run_live

SRC = Path(__file__).resolve().parents[2] / "src"


def _live(*args: str) -> subprocess.Popen:
    code = "from agrivln.cli import main; main()"
    return subprocess.Popen(
        [sys.executable, "-c", code, "live", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(SRC), "MUJOCO_GL": "egl"},
    )


def _wait_for(condition, process: subprocess.Popen, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert process.poll() is None, process.communicate()[1]
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


class _SilentStream:
    """A TCP server on 127.0.0.1 that accepts connections and never answers (a camera
    stream that hangs): OpenCV's open of it blocks for its 30 s timeout."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}/stream"
        self.accepted: list[socket.socket] = []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.accepted.append(conn)

    def close(self) -> None:
        for conn in self.accepted:
            conn.close()
        self.sock.close()


def test_ctrl_c_while_a_stream_hangs_on_open_ends_the_run_at_once_with_the_robot_stopped(
    tmp_path,
):
    """The source is a stream that accepts the connection and never sends a byte. While
    OpenCV waits on it the receiver gets stops at the steady rate; Ctrl-C then ends the run
    within seconds (not after OpenCV's 30 s), with a signal stop, exit 130 and the record
    interrupted."""
    stream = _SilentStream()
    record = tmp_path / "rec"
    try:
        with CommandServer() as server:
            process = _live(
                "--source", stream.url, "--method", "random", "--instruction", "go",
                "--sink", server.url, "--record", str(record), "--frame-size", "160x90",
            )  # fmt: skip
            try:
                _wait_for(lambda: len(server.log) >= 5 and stream.accepted, process)
                sent = time.monotonic()
                process.send_signal(signal.SIGINT)
                _, err = process.communicate(timeout=60)
                took = time.monotonic() - sent
            finally:
                if process.poll() is None:
                    process.kill()
    finally:
        stream.close()
    assert process.returncode == 130, err
    assert took < 10, f"Ctrl-C took {took:.1f} s to end the run"
    log = server.log
    assert all(a.command["stop"] for a in log)
    assert log[0].command["cause"] == "start" and log[-1].command["cause"] in ("signal", "end")
    assert "signal" in {a.command["cause"] for a in log}
    assert max(gaps_s([a.monotonic_s for a in log])) <= 0.25
    assert json.loads((record / "manifest.json").read_text())["status"] == "interrupted"


def test_sigint_mid_run_stops_the_robot_and_keeps_the_record(tmp_path):
    """Ctrl-C (SIGINT) while the robot walks: the last command the receiver accepts is a
    stop with cause signal, exit 130, the record interrupted and whole."""
    video = write_video(tmp_path / "cam.mp4", frames=300)
    record = tmp_path / "rec"
    with CommandServer() as server:
        process = _live(
            "--source", str(video), "--method", "random", "--instruction", "walk",
            "--sink", server.url, "--record", str(record), "--frame-size", "160x90",
        )  # fmt: skip
        try:
            _wait_for(
                lambda: sum(a.command["cause"] == "decision" for a in server.log) >= 3, process
            )
            process.send_signal(signal.SIGINT)
            _, err = process.communicate(timeout=60)
        finally:
            if process.poll() is None:
                process.kill()
    assert process.returncode == 130, err
    accepted = [a.command for a in server.log if a.outcome == "ok"]
    assert accepted[-1]["stop"] and accepted[-1]["cause"] in ("signal", "end")
    assert "signal" in {c["cause"] for c in accepted}
    assert json.loads((record / "manifest.json").read_text())["status"] == "interrupted"
    assert (record / "episodes" / "live_1.json").is_file()


def test_sigterm_while_the_final_stop_is_refused_goes_on_until_it_is_delivered(tmp_path):
    """The run has ended and its final stop is refused (HTTP 503) by the receiver; a SIGTERM
    then (a user who loses patience) still stops the robot: the process keeps delivering
    stops until one is accepted and finishes the record, instead of dying with the robot's
    last word a refused stop."""
    video = write_video(tmp_path / "cam.mp4", frames=300)
    record = tmp_path / "rec"
    refused_end: list[int] = []

    def policy(i: int, command: dict) -> str:
        if command["cause"] == "end" and len(refused_end) < 20:
            refused_end.append(i)
            return "refuse"
        return "ok"

    with CommandServer(policy) as server:
        process = _live(
            "--source", str(video), "--method", "random", "--instruction", "walk",
            "--sink", server.url, "--record", str(record), "--frame-size", "160x90",
            "--max-seconds", "1",
        )  # fmt: skip
        try:
            _wait_for(lambda: len(refused_end) >= 2, process)
            process.send_signal(signal.SIGTERM)
            _, err = process.communicate(timeout=60)
        finally:
            if process.poll() is None:
                process.kill()
    assert process.returncode in (0, 130), (process.returncode, err)
    accepted = [a.command for a in server.log if a.outcome == "ok"]
    assert accepted[-1]["stop"] and accepted[-1]["seq"] == server.log[-1].command["seq"]
    assert json.loads((record / "manifest.json").read_text())["status"] in (
        "finished",
        "interrupted",
    )
    assert json.loads((record / "live.json").read_text())["sinks"][0]["final_delivered"]


def test_the_end_stop_goes_out_before_the_source_closes(tmp_path, monkeypatch):
    """A source whose reader takes a second to let go (a camera driver): the end stop is
    issued before the source's close begins, so the receiver has it at once (a delivery
    after), not a second later."""
    from agrivln.live._sources import OpenCVSource

    closed_at: list[float] = []
    close = OpenCVSource.close

    def slow_close(self: OpenCVSource) -> None:
        closed_at.append(time.monotonic())
        time.sleep(1.0)
        close(self)

    monkeypatch.setattr(OpenCVSource, "close", slow_close)
    video = write_video(tmp_path / "cam.mp4", frames=60)
    with CommandServer() as server:
        run_live(
            LiveOptions(
                source=str(video), method="vlm", sink=server.url, record=tmp_path / "rec",
                instruction="walk", max_seconds=1.0, frame_size="160x90",
                handle_signals=False,
            ),
            agent=make_agent("vlm", vlm=TimedModel([step_reply("[FORWARD]")])),
        )  # fmt: skip
    end = next(a for a in server.log if a.command["cause"] == "end")
    assert closed_at and end.monotonic_s < closed_at[0] + 0.5


def test_ctrl_c_while_a_model_writes_the_subtask_list_ends_the_run_at_once(tmp_path):
    """AgriVLN's LLM takes a minute to write the Subtask List (a server that hangs): the
    robot gets stops at the steady rate meanwhile, and Ctrl-C ends the run within seconds
    (the start is cancelled), not when the model answers."""
    stl = (
        '<thought>One piece.</thought><subtask_list>[{"step": 1, "subtask": "Walk", '
        '"start_condition": "always", "end_condition": "There"}]</subtask_list>'
    )
    llm = TimedModel([stl], delays_s=[60.0])
    vlm = TimedModel([step_reply("[FORWARD]")])
    video = write_video(tmp_path / "cam.mp4", frames=300)
    with CommandServer() as server:

        def interrupt() -> None:
            deadline = time.monotonic() + 30
            while not server.log and time.monotonic() < deadline:
                time.sleep(0.02)  # the start stop is sent once the handlers are in place
            time.sleep(1.0)
            os.kill(os.getpid(), signal.SIGINT)

        threading.Thread(target=interrupt, daemon=True).start()
        began = time.monotonic()
        summary = run_live(
            LiveOptions(
                source=str(video), method="agrivln", sink=server.url, record=tmp_path / "rec",
                instruction="walk there", frame_size="160x90", handle_signals=True,
            ),
            agent=make_agent("agrivln", llm=llm, vlm=vlm),
        )  # fmt: skip
        took = time.monotonic() - began
    assert summary.ended_by == "signal" and took < 15, (summary.ended_by, took)
    assert server.log and all(a.command["stop"] for a in server.log)
    assert server.log[-1].command["cause"] in ("signal", "end") and vlm.calls == 0
    assert max(gaps_s([a.monotonic_s for a in server.log])) <= 0.25


@pytest.mark.parametrize("refusals", [3, 1000])
def test_the_final_stop_is_repeated_until_delivered_or_the_run_fails(tmp_path, refusals):
    """The receiver refuses the end stop 3 times (a controller busy at the end): it is sent
    again until accepted and the run succeeds. Refused every time: the sink gives up after a
    few seconds and the run fails, saying the robot may still be moving."""
    refused: list[int] = []

    def policy(i: int, command: dict) -> str:
        if command["cause"] == "end" and len(refused) < refusals:
            refused.append(i)
            return "refuse"
        return "ok"

    video = write_video(tmp_path / "cam.mp4", frames=60)
    with CommandServer(policy) as server:
        summary = run_live(
            LiveOptions(
                source=str(video), method="vlm", sink=server.url, record=tmp_path / "rec",
                instruction="walk", max_seconds=1.0, frame_size="160x90",
                handle_signals=False,
            ),
            agent=make_agent("vlm", vlm=TimedModel([step_reply("[FORWARD]")])),
        )  # fmt: skip
    ends = [a for a in server.log if a.command["cause"] == "end"]
    if refusals == 3:
        assert [a.outcome for a in ends] == ["refuse"] * 3 + ["ok"]
        assert summary.command_failures == []
    else:
        assert len(ends) >= 20 and all(a.outcome == "refuse" for a in ends)
        (failure,) = summary.command_failures
        assert "never delivered the final stop" in failure and "stop it by hand" in failure


def test_the_start_stop_is_issued_before_the_source_is_opened(tmp_path, monkeypatch):
    """The order of events, seen from inside the run: the start stop is handed to the sinks
    and recorded before the source's start is called (and so before anything is opened)."""
    from agrivln.live._record import LiveRecorder
    from agrivln.live._sources import OpenCVSource

    events: list[str] = []
    record_command, start = LiveRecorder.command, OpenCVSource.start

    def logged_command(self: LiveRecorder, command) -> None:
        events.append(f"command {command.cause}")
        record_command(self, command)

    def logged_start(self: OpenCVSource) -> None:
        events.append("source start")
        start(self)

    monkeypatch.setattr(LiveRecorder, "command", logged_command)
    monkeypatch.setattr(OpenCVSource, "start", logged_start)
    video = write_video(tmp_path / "cam.mp4", frames=30)
    run_live(
        LiveOptions(
            source=f"file:{video}", method="random", sink=f"jsonl:{tmp_path / 'c.jsonl'}",
            record=tmp_path / "rec", instruction="walk", max_seconds=0.6, frame_size="160x90",
            handle_signals=False,
        )
    )  # fmt: skip
    assert events[:2] == ["command start", "source start"]
    assert events[-1] == "command end"


_SIGNAL_UNDER_THE_LOCK = """
import os, signal, sys, time
sys.path.insert(0, {tests!r})
from live_kit import write_video
from agrivln.live import LiveOptions, run_live
from agrivln.live._record import LiveRecorder

def command(self, c):
    with self._lock:  # the main thread writes the start stop; Ctrl-C comes meanwhile
        if c.cause == "start":
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)
    record_command(self, c)

record_command, LiveRecorder.command = LiveRecorder.command, command
video = write_video(__import__("pathlib").Path({tmp!r}) / "cam.mp4", frames=60)
summary = run_live(LiveOptions(source=str(video), method="random", instruction="walk",
                               sink="jsonl:" + {tmp!r} + "/c.jsonl", record={tmp!r} + "/rec",
                               frame_size="160x90"))
print("ended by", summary.ended_by)
"""


def test_a_signal_while_the_main_thread_records_a_command_does_not_hang_the_run(tmp_path):
    """Ctrl-C arrives while the main thread holds the recorder's lock (writing the start
    stop): the signal's stop is made outside the handler's thread, so the run ends (ended
    by the signal) instead of waiting forever on a lock its own thread holds."""
    code = _SIGNAL_UNDER_THE_LOCK.format(tests=str(Path(__file__).parent), tmp=str(tmp_path))
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
        env={**os.environ, "PYTHONPATH": str(SRC), "MUJOCO_GL": "egl"},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "ended by signal" in done.stdout
    causes = [json.loads(line)["cause"] for line in (tmp_path / "c.jsonl").open()]
    assert causes[0] == "start" and "signal" in causes and causes[-1] in ("signal", "end")

"""``agrivln live`` as a user runs it: standard output holds only commands, the record passes
`agrivln data check`, `agrivln view` shows it, `agrivln rescore` scores it; SIGTERM stops."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from typer.testing import CliRunner

from agrivln.cli import app

SRC = Path(__file__).resolve().parents[2] / "src"


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(SRC), "MUJOCO_GL": "egl"}


def _live(*args: str) -> list[str]:
    code = "from agrivln.cli import main; main()"
    return [sys.executable, "-c", code, "live", *args]


def test_world_farm_random_jsonl_drives_records_and_is_accepted_by_the_other_commands(tmp_path):
    """The issue's command: `agrivln live --source world:farm --method random --sink jsonl`
    prints one JSON command per line and nothing else on stdout, and its record is accepted
    by `data check`, shown by `view` and scored by `rescore`."""
    record = tmp_path / "rec"
    done = subprocess.run(
        _live(
            "--source",
            "world:farm",
            "--method",
            "random",
            "--sink",
            "jsonl",
            "--record",
            str(record),
            "--frame-size",
            "160x90",
            "--max-seconds",
            "6",
        ),
        capture_output=True,
        text=True,
        env=_env(),
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    commands = [json.loads(line) for line in lines]
    assert commands and all(
        set(c) >= {"action", "linear_m_s", "angular_rad_s", "cause"} for c in commands
    )
    assert commands[-1]["stop"] and commands[-1]["cause"] == "end"
    assert "frame age at decision" in done.stderr and "watchdog stops" in done.stderr
    runner = CliRunner()
    check = runner.invoke(app, ["data", "check", str(record / "dataset")])
    assert check.exit_code == 0, check.output
    view = runner.invoke(app, ["view", str(record), "--out", str(tmp_path / "site")])
    assert view.exit_code == 0, view.output
    page = (tmp_path / "site" / "episodes" / "farm_1.html").read_text()
    assert "frame_0'0.jpg" in page
    rescore = runner.invoke(
        app,
        [
            "rescore",
            str(record / "official"),
            "--dataset",
            str(record / "dataset"),
            "--output",
            str(tmp_path / "r.jsonl"),
        ],
    )
    assert rescore.exit_code == 0, rescore.output
    row = json.loads((tmp_path / "r.jsonl").read_text().splitlines()[0])
    recorded = json.loads((record / "episodes" / "farm_1.json").read_text())["score"]
    assert {k: row[k] for k in recorded} == recorded  # one scoring function, same numbers


def test_sigterm_sends_a_stop_before_exiting(tmp_path):
    """SIGTERM during a run: the last command on stdout is a stop with cause signal, the
    record is kept (status interrupted) and the exit status is 130."""
    import cv2
    import numpy as np

    video = tmp_path / "cam.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (160, 90))
    for _ in range(300):
        writer.write(np.full((90, 160, 3), 90, dtype=np.uint8))
    writer.release()
    record = tmp_path / "rec"
    process = subprocess.Popen(
        _live(
            "--source",
            str(video),
            "--method",
            "random",
            "--instruction",
            "walk",
            "--record",
            str(record),
            "--frame-size",
            "160x90",
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        deadline = time.monotonic() + 60
        while (
            not (record / "commands.jsonl").is_file()
            or len((record / "commands.jsonl").read_text().splitlines()) < 4
        ):
            assert time.monotonic() < deadline and process.poll() is None
            time.sleep(0.1)
        process.send_signal(signal.SIGTERM)
        out, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, err
    commands = [json.loads(line) for line in out.splitlines()]
    assert commands[-1]["stop"] and commands[-1]["cause"] == "signal"
    manifest = json.loads((record / "manifest.json").read_text())
    assert manifest["status"] == "interrupted"


def test_bad_arguments_exit_2_with_what_to_fix(tmp_path):
    """A camera source without an instruction, an unknown sink and a method without its
    model are refused before anything runs."""
    runner = CliRunner()
    video = tmp_path / "missing.mp4"
    result = runner.invoke(app, ["live", "--source", "world:farm", "--method", "vlm"])
    assert result.exit_code == 2 and "--vlm" in result.output
    result = runner.invoke(
        app, ["live", "--source", str(video), "--method", "random", "--instruction", "x"]
    )
    assert result.exit_code == 2 and "no such video file" in result.output
    result = runner.invoke(
        app,
        [
            "live",
            "--source",
            "world:farm",
            "--method",
            "random",
            "--sink",
            "carrier-pigeon",
            "--record",
            str(tmp_path / "r"),
        ],
    )
    assert result.exit_code == 2 and "jsonl" in result.output


def _refused(tmp_path, *args: str):
    """`agrivln live` run in-process with ``args``; the result of a run refused at once."""
    return CliRunner().invoke(
        app,
        ["live", "--method", "random", "--record", str(tmp_path / "r"), *args],
        catch_exceptions=False,
    )


def test_every_bad_input_of_live_is_a_sentence_and_exit_2(tmp_path):
    """Instruction files that are a FIFO, a device or too large, an instruction over the
    limit, a budget, a command rate or a final stop's time out of range, a FIFO as the video, a jsonl sink into a
    missing folder and a checkpoint that is a FIFO: each is refused before the robot is
    driven, in one sentence naming the input, with exit status 2 (nothing hangs)."""
    import os

    from agrivln._limits import MAX_INSTRUCTION_CHARS, MAX_INSTRUCTION_FILE_BYTES

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    big = tmp_path / "big.txt"
    with big.open("wb") as fh:
        fh.truncate(MAX_INSTRUCTION_FILE_BYTES + 1)
    long_text = tmp_path / "long.txt"
    long_text.write_text("go " * (MAX_INSTRUCTION_CHARS // 3 + 1))
    video = tmp_path / "cam.mp4"
    video.write_bytes(b"")
    cases = [
        (["--source", "world:farm", "--instruction-file", str(fifo)], "is a named pipe (FIFO)"),
        (["--source", "world:farm", "--instruction-file", "/dev/zero"], "is a character device"),
        (["--source", "world:farm", "--instruction-file", str(big)], "over the limit of"),
        (["--source", "world:farm", "--instruction-file", str(long_text)],
         f"over the limit of {MAX_INSTRUCTION_CHARS:,}"),
        (["--source", "world:farm", "--instruction", "x" * (MAX_INSTRUCTION_CHARS + 1)],
         "--instruction is 100,001 characters"),
        (["--source", "world:farm", "--budget-ms", "99999999999"], "--budget-ms must be a whole"),
        (["--source", "world:farm", "--budget-ms", "0"], "from 100 to 10000"),
        (["--source", "world:farm", "--command-hz", "51"], "--command-hz must be 0"),
        (["--source", "world:farm", "--command-hz", "0.5"], "or from 1 to 50"),
        (["--source", "world:farm", "--final-stop-s", "0"], "--final-stop-s must be a number"),
        (["--source", "world:farm", "--final-stop-s", "nan"], "above 0 and at most 600"),
        (["--source", "world:farm", "--final-stop-s", "601"], "above 0 and at most 600"),
        (["--source", str(fifo), "--instruction", "go"], "is a named pipe (FIFO)"),
        (["--source", f"file:{tmp_path / 'none.mp4'}", "--instruction", "go"],
         "no such video file"),
        (["--source", "world:farm", "--sink", f"jsonl:{tmp_path / 'no' / 'c.jsonl'}"],
         "does not exist; create it"),
        (["--source", "world:farm", "--method", "compact", "--agent-option",
          f"checkpoint={fifo}"], "is a named pipe (FIFO)"),
    ]  # fmt: skip
    for args, text in cases:
        result = _refused(tmp_path, *args)
        assert result.exit_code == 2, (args, result.output)
        assert text in result.output, (args, result.output)
        assert "Traceback" not in result.output


def test_a_sink_that_delivers_nothing_exits_3_with_a_sentence(tmp_path):
    """jsonl:/dev/full opens but every write fails, and an HTTP port nobody listens on refuses
    every connection: the run ends, says the robot was never commanded, and exits 3."""
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # closed again when the block ends: nobody listens
    # The two runs go side by side; each sink retries the final stop for 0.5 s, not the
    # default 5 s (test_live_exits.py and test_live_sinks.py test that retrying).
    runs = {}
    for sink in ("jsonl:/dev/full", f"http://127.0.0.1:{port}/cmd"):
        record = tmp_path / sink.replace("/", "_").replace(":", "_")
        runs[sink] = record, subprocess.Popen(
            _live("--source", "world:farm", "--method", "random", "--sink", sink,
                  "--record", str(record), "--frame-size", "160x90", "--max-seconds", "1",
                  "--final-stop-s", "0.5"),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
        )  # fmt: skip
    try:
        for sink, (record, run) in runs.items():
            _, stderr = run.communicate(timeout=120)
            assert run.returncode == 3, stderr
            assert f"error: the sink {sink} delivered none of its" in stderr
            assert "the robot was never commanded" in stderr
            assert json.loads((record / "live.json").read_text())["command_failures"]
    finally:
        for _, run in runs.values():
            if run.poll() is None:
                run.kill()
                run.wait()


def test_a_recording_with_its_own_instruction_passes_data_check_with_a_warning(tmp_path):
    """`--instruction` in the world (no expert label for it) records an unlabelled episode:
    `data check` accepts it with a warning, and `rescore` lists it as skipped, unscored."""
    record = tmp_path / "rec"
    done = subprocess.run(
        _live("--source", "world:farm", "--method", "random", "--sink",
              f"jsonl:{tmp_path / 'c.jsonl'}", "--record", str(record), "--frame-size",
              "160x90", "--max-seconds", "1.5", "--instruction", "walk to the red barrel"),
        capture_output=True, text=True, env=_env(), timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    runner = CliRunner()
    check = runner.invoke(app, ["data", "check", str(record / "dataset")])
    assert check.exit_code == 0, check.output
    assert "is missing: the episode is unlabelled" in check.output and "1 unlabelled" in check.output
    rescore = runner.invoke(
        app, ["rescore", str(record / "official"), "--dataset", str(record / "dataset")]
    )
    assert rescore.exit_code == 0, rescore.output
    assert "skipped, unscored: farm_1" in rescore.output


def test_the_start_stop_goes_out_before_the_source_opens(tmp_path):
    """A video file OpenCV cannot open (`file:PATH`): the receiver has the start stop before
    the source is tried, the run exits 2 naming the file, and the record says why."""
    sys.path.insert(0, str(Path(__file__).parent))
    from live_kit import CommandServer

    video = tmp_path / "broken.mp4"
    video.write_bytes(b"not a video at all")
    with CommandServer() as server:
        result = _refused(
            tmp_path, "--source", f"file:{video}", "--instruction", "go", "--sink", server.url
        )
    assert result.exit_code == 2, result.output
    assert f"--source {video}: OpenCV cannot open it" in result.output
    causes = [c["cause"] for c in server.received]
    assert causes[0] == "start" and causes[-1] == "end"
    record = json.loads((tmp_path / "r" / "episodes" / "live_1.json").read_text())
    assert "OpenCV cannot open it" in record["error"]

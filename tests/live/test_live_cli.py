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

"""Real processes: ``kill -9`` mid-run then the same command; SIGINT / SIGTERM handling.

``agrivln eval --method vlm`` runs in a subprocess against the chat server of this test
process; every request names its episode (the instruction is in the prompt), so the
server's log shows what was asked after a restart.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import factory
from chat_server import ChatServer

_EPISODE = re.compile(r"\(episode (\w+)\)")


def _short_dataset(root: Path) -> Path:
    """Eight short episodes (about 13 decisions each), with instructions that name them."""
    specs = {}
    for n in range(1, 5):
        specs[f"farm_{n}"] = {"labels": [("[FORWARD]", 0.0, 2.4), ("[STOP]", 2.4, 3.0)]}
        specs[f"village_{n}"] = {
            "labels": [("[FORWARD]", 0.0, 2.0), ("[LEFT ROTATE]", 2.0, 2.6), ("[STOP]", 2.6, 3.2)]
        }
    for episode_id, spec in specs.items():
        spec["instruction"] = f"Walk to the gate and stop there (episode {episode_id})."
    return factory.write_dataset(root, specs)


def _command(root: Path, out: Path, server: ChatServer, concurrency: int = 2) -> list[str]:
    return [
        sys.executable,
        "-c",
        "from agrivln.cli import main; main()",
        "eval",
        "--dataset",
        str(root),
        "--method",
        "vlm",
        "--vlm",
        "openai:test-vlm",
        "--out",
        str(out),
        "--base-url",
        server.url,
        "--no-cache",
        "--no-progress",
        "--concurrency",
        str(concurrency),
    ]


def _env() -> dict[str, str]:
    env = dict(os.environ, OPENAI_API_KEY="test-key")
    env.pop("OPENAI_BASE_URL", None)
    return env


def _lines(out: Path) -> list[dict]:
    path = out / "results.jsonl"
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            rows.append(json.loads(line))
    return rows


def _wait_lines(out: Path, n: int, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while len(_lines(out)) < n:
        assert proc.poll() is None, "the run ended before it could be interrupted"
        assert time.monotonic() < deadline, "no progress"
        time.sleep(0.02)


def _asked(server: ChatServer) -> set[str]:
    return {m.group(1) for r in server.requests for m in _EPISODE.finditer(r.text)}


def _scores(rows: list[dict]) -> dict[str, tuple]:
    keys = ("outcome", "sr", "ne_m", "stop_time_s", "isr_done", "isr_total")
    return {r["episode"]: tuple(r[k] for k in keys) for r in rows}


def _responder(request):
    # Varied but deterministic answers: a function of the episode named in the prompt.
    match = _EPISODE.search(request.text)
    name = match.group(1) if match else ""
    return "<action>[STOP]</action>" if name.startswith("village") else "<action>[FORWARD]</action>"


@pytest.fixture
def server():
    with ChatServer() as srv:
        srv.responder = _responder
        yield srv


def test_kill_9_then_rerun_loses_nothing_repeats_nothing(tmp_path, server):
    root = _short_dataset(tmp_path / "ds")
    ids = sorted(p.name for p in root.iterdir())
    # Reference: one uninterrupted run.
    ref = subprocess.run(
        _command(root, tmp_path / "ref", server, 8),
        env=_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert ref.returncode == 0, ref.stderr
    reference = _scores(_lines(tmp_path / "ref"))
    assert sorted(reference) == ids

    out = tmp_path / "run"
    finished_before: set[str] = set()
    # Two kills at different moments (after 1 and after 4 finished episodes, plus a jitter).
    for n_lines, jitter_s in ((1, 0.07), (4, 0.02)):
        server.reset()
        server.responder = _responder
        server.delay_s = 0.05
        proc = subprocess.Popen(
            _command(root, out, server),
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            _wait_lines(out, n_lines, proc)
            time.sleep(jitter_s)  # anywhere: mid-episode, mid-write
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == -signal.SIGKILL
        assert not (_asked(server) & finished_before)  # a restart asks nothing finished
        finished_before = {r["episode"] for r in _lines(out) if r["error"] is None}
        assert n_lines <= len(finished_before) < len(ids)
        assert json.loads((out / "manifest.json").read_text())["status"] == "running"

    server.reset()
    server.responder = _responder
    again = subprocess.run(
        _command(root, out, server, 8), env=_env(), capture_output=True, text=True, timeout=60
    )
    assert again.returncode == 0, again.stderr
    rows = _lines(out)
    assert sorted(r["episode"] for r in rows) == ids  # every episode exactly once
    assert _scores(rows) == reference  # the same scores as the uninterrupted run
    asked = _asked(server)
    assert asked and not (asked & finished_before)  # nothing asked again
    assert json.loads((out / "manifest.json").read_text())["status"] == "finished"


@pytest.mark.parametrize(
    "signals, code",
    [((signal.SIGINT,), 130), ((signal.SIGTERM,), 143), ((signal.SIGINT, signal.SIGINT), 130)],
)
def test_interrupt_stops_quickly_keeps_records(tmp_path, server, signals, code):
    root = _short_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    server.delay_s = 0.05
    proc = subprocess.Popen(
        _command(root, out, server),
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_lines(out, 1, proc)
        t0 = time.monotonic()
        for sig in signals:
            proc.send_signal(sig)
            time.sleep(0.01)
        proc.wait(timeout=10)
        stopped_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    if len(signals) == 1:
        assert proc.returncode == code
    else:  # the second signal may land while the interpreter is already shutting down
        assert proc.returncode in (code, -signal.SIGINT)
    assert stopped_s < 5
    rows = _lines(out)
    raw = (out / "results.jsonl").read_text()
    assert raw.endswith("\n") and len(raw.splitlines()) == len(rows)
    for path in (out / "episodes").glob("*.json"):
        json.loads(path.read_text())  # never half a file
    manifest = json.loads((out / "manifest.json").read_text())
    if len(signals) == 1:
        assert manifest["status"] == "interrupted"
        assert "interrupted" in proc.stderr.read()
    n_before = len(rows)
    assert n_before < 8
    server.reset()
    server.responder = _responder
    again = subprocess.run(
        _command(root, out, server, 8), env=_env(), capture_output=True, text=True, timeout=60
    )
    assert again.returncode == 0, again.stderr
    assert sorted(r["episode"] for r in _lines(out)) == sorted(p.name for p in root.iterdir())

"""Real processes: ``kill -9`` mid-run then the same command; SIGINT / SIGTERM handling.

``agrivln eval --method vlm`` runs in a subprocess against the chat server of this test
process; every request names its episode (the instruction is in the prompt), so the
server's log shows what was asked after a restart.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time

import eval_processes as kit
import pytest

from chat_server import ChatServer


@pytest.fixture
def server():
    with ChatServer() as srv:
        srv.responder = kit.episode_responder
        yield srv


def test_kill_9_then_rerun_loses_nothing_repeats_nothing(tmp_path, server):
    root = kit.short_dataset(tmp_path / "ds")
    ids = sorted(p.name for p in root.iterdir())
    # Reference: one uninterrupted run.
    ref = subprocess.run(
        kit.eval_command(root, tmp_path / "ref", server, 8),
        env=kit.child_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert ref.returncode == 0, ref.stderr
    reference = kit.scores(kit.result_lines(tmp_path / "ref"))
    assert sorted(reference) == ids

    out = tmp_path / "run"
    finished_before: set[str] = set()
    # Two kills at different moments (after 1 and after 4 finished episodes, plus a jitter).
    for n_lines, jitter_s in ((1, 0.07), (4, 0.02)):
        server.reset()
        server.responder = kit.episode_responder
        server.delay_s = 0.05
        proc = subprocess.Popen(
            kit.eval_command(root, out, server),
            env=kit.child_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            kit.wait_lines(out, n_lines, proc)
            time.sleep(jitter_s)  # anywhere: mid-episode, mid-write
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == -signal.SIGKILL
        assert not (kit.asked_episodes(server) & finished_before)  # a restart asks nothing finished
        finished_before = {r["episode"] for r in kit.result_lines(out) if r["error"] is None}
        assert n_lines <= len(finished_before) < len(ids)
        assert json.loads((out / "manifest.json").read_text())["status"] == "running"

    rows = kit.run_to_the_end(root, out, server)
    assert sorted(r["episode"] for r in rows) == ids  # every episode exactly once
    assert kit.scores(rows) == reference  # the same scores as the uninterrupted run
    asked = kit.asked_episodes(server)
    assert asked and not (asked & finished_before)  # nothing asked again
    assert json.loads((out / "manifest.json").read_text())["status"] == "finished"


@pytest.mark.parametrize(
    "signals, code",
    [((signal.SIGINT,), 130), ((signal.SIGTERM,), 143), ((signal.SIGINT, signal.SIGINT), 130)],
)
def test_interrupt_stops_quickly_keeps_records(tmp_path, server, signals, code):
    root = kit.short_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    server.delay_s = 0.05
    proc = subprocess.Popen(
        kit.eval_command(root, out, server),
        env=kit.child_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        kit.wait_lines(out, 1, proc)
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
    rows = kit.whole_lines(out)  # never half a line or half a record
    manifest = json.loads((out / "manifest.json").read_text())
    if len(signals) == 1:
        assert manifest["status"] == "interrupted"
        assert "interrupted" in proc.stderr.read()
    n_before = len(rows)
    assert n_before < 8
    rows = kit.run_to_the_end(root, out, server)
    assert sorted(r["episode"] for r in rows) == sorted(p.name for p in root.iterdir())

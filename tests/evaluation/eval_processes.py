"""Helpers of the tests that run ``agrivln eval`` as a child process (kill -9, SIGINT, SIGTERM,
locally and over Ray): a dataset whose instructions name their episodes, the command line,
its environment, and readers of what the folder and the server show while it runs."""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import factory
from chat_server import ChatServer
from eval_args import eval_args

EPISODE_IN_PROMPT = re.compile(r"\(episode (\w+)\)")
"""How a prompt names its episode (the instructions of :func:`short_dataset`)."""


def short_dataset(root: Path) -> Path:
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


def eval_command(
    root: Path, out: Path, server: ChatServer, concurrency: int = 2, *extra: str
) -> list[str]:
    """``agrivln eval --method vlm`` of ``root`` into ``out`` against ``server`` (no cache, no
    progress bar), with ``extra`` flags at the end."""
    return [sys.executable, "-c", "from agrivln.cli import main; main()", "eval",
            *eval_args(root, out, server), "--concurrency", str(concurrency), *extra]  # fmt: skip


def child_env() -> dict[str, str]:
    """This process's environment with a test API key and no other server named."""
    env = dict(os.environ, OPENAI_API_KEY="test-key")
    env.pop("OPENAI_BASE_URL", None)
    return env


def result_lines(out: Path) -> list[dict]:
    """The whole lines of ``out/results.jsonl`` (none when it does not exist yet)."""
    path = out / "results.jsonl"
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            rows.append(json.loads(line))
    return rows


def whole_lines(out: Path) -> list[dict]:
    """The lines of ``out/results.jsonl``, checking that the folder holds only whole things:
    every line ends and parses, every episode record parses (never half a file)."""
    rows = result_lines(out)
    raw = (out / "results.jsonl").read_text()
    assert raw.endswith("\n") and len(raw.splitlines()) == len(rows)
    for path in (out / "episodes").glob("*.json"):
        json.loads(path.read_text())
    return rows


def run_to_the_end(
    root: Path, out: Path, server: ChatServer, *extra: str, timeout_s: float = 60
) -> list[dict]:
    """The same command again (8 episodes at once, ``extra`` flags, the answers of
    :func:`episode_responder`, the server's log cleared first), which must finish; the
    results lines after it."""
    server.reset()
    server.responder = episode_responder
    done = subprocess.run(
        eval_command(root, out, server, 8, *extra),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    assert done.returncode == 0, done.stderr
    return result_lines(out)


def wait_lines(out: Path, n: int, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Wait until ``out/results.jsonl`` holds ``n`` lines while ``proc`` still runs."""
    deadline = time.monotonic() + timeout_s
    while len(result_lines(out)) < n:
        assert proc.poll() is None, "the run ended before it could be interrupted"
        assert time.monotonic() < deadline, "no progress"
        time.sleep(0.02)


def asked_episodes(server: ChatServer) -> set[str]:
    """The episodes the server was asked about (named in the prompts)."""
    return {m.group(1) for r in server.requests for m in EPISODE_IN_PROMPT.finditer(r.text)}


def scores(rows: list[dict]) -> dict[str, tuple]:
    """Per episode, the scored fields of its results line."""
    keys = ("outcome", "sr", "ne_m", "stop_time_s", "isr_done", "isr_total")
    return {r["episode"]: tuple(r[k] for k in keys) for r in rows}


def episode_responder(request) -> str:
    """Varied but deterministic answers: a function of the episode named in the prompt."""
    match = EPISODE_IN_PROMPT.search(request.text)
    name = match.group(1) if match else ""
    return "<action>[STOP]</action>" if name.startswith("village") else "<action>[FORWARD]</action>"


def own_actor_pids(prefix: bytes = b"ray::EpisodeActor") -> list[int]:
    """The Ray actor processes of this test process's own cluster whose command line starts
    with ``prefix`` (Ray names an actor's process after its class). Only descendants of this
    process: the box is shared, and another person's cluster's actors are never touched."""
    parents: dict[int, int] = {}
    named: list[int] = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_bytes()
            cmd = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        parents[int(entry.name)] = int(stat[stat.rfind(b")") + 2 :].split()[1])
        if cmd.startswith(prefix):
            named.append(int(entry.name))
    me = os.getpid()

    def mine(pid: int) -> bool:
        seen = set()
        while pid > 1 and pid not in seen:
            seen.add(pid)
            pid = parents.get(pid, 0)
            if pid == me:
                return True
        return False

    return [pid for pid in named if mine(pid)]

"""``agrivln eval --ray`` on a local Ray cluster (two CPUs, started once for the module)."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import eval_testkit as kit  # noqa: E402
from tests.chat_server import ChatServer  # noqa: E402

from agrivln.evaluation import EvalOptions, run_eval  # noqa: E402

STL_REPLY = (
    "<thought>two parts</thought><subtask_list>["
    '{"step": 1, "subtask": "walk down the row", "start_condition": "always", '
    '"end_condition": "at the gate"}, '
    '{"step": 2, "subtask": "stop at the gate", "start_condition": "at the gate", '
    '"end_condition": "stopped"}]</subtask_list>'
)


def _answer(request):
    """The same answer for the same request, wherever it is sent from: the step's text
    decides it, so local and Ray runs see the same answers."""
    if not request.image_urls:
        return STL_REPLY
    action = "[STOP]" if len(request.text) % 7 == 0 else "[FORWARD]"
    return f"<thought>t</thought> <action>{action}</action>"


@pytest.fixture
def cluster(ray_cluster):
    """The session's local Ray cluster (tests/conftest.py)."""
    return ray_cluster


def _options(root: Path, out: Path, url: str, **kw) -> EvalOptions:
    return EvalOptions(
        dataset=root,
        method="agrivln",
        llm="openai:test-llm",
        vlm="openai:test-vlm",
        out=out,
        base_url=(url,),
        use_cache=False,
        progress=False,
        concurrency=3,
        **kw,
    )


def _without_latency(value: object) -> object:
    """``value`` with every ``latency_s`` left out (wall-clock times differ between runs)."""
    if isinstance(value, dict):
        return {k: _without_latency(v) for k, v in value.items() if k != "latency_s"}
    if isinstance(value, list):
        return [_without_latency(v) for v in value]
    return value


def _folder(out: Path) -> dict[str, object]:
    """What a run folder says, less the parts that are about the run's timing."""
    rows = sorted(
        (json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()),
        key=lambda r: r["episode"],
    )
    records = {}
    for path in sorted((out / "episodes").glob("*.json")):
        records[path.name] = _without_latency(json.loads(path.read_text()))
    return {"rows": rows, "records": records}


def test_eval_over_ray_gives_the_local_run_and_resumes(tmp_path, cluster, monkeypatch):
    """The same answers give the same results and records over Ray as locally, with the
    official layout; a second --ray call on the finished folder runs nothing again."""
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    root = kit.write_varied_dataset(tmp_path / "ds")
    with ChatServer() as server:
        server.responder = _answer
        local = run_eval(_options(root, tmp_path / "local", server.url, official_layout=True))
        calls = server.request_count
        remote = run_eval(
            _options(root, tmp_path / "ray", server.url, official_layout=True, ray=True)
        )
        assert server.request_count == 2 * calls
        again = run_eval(_options(root, tmp_path / "ray", server.url, ray=True))
        assert server.request_count == 2 * calls  # resumed: nothing left to run
    assert remote.exit_code == local.exit_code == 0
    assert (remote.sr, remote.ne_m, remote.model_calls, remote.decision_calls) == (
        local.sr,
        local.ne_m,
        local.model_calls,
        local.decision_calls,
    )
    assert _folder(tmp_path / "ray") == _folder(tmp_path / "local")
    for path in sorted((tmp_path / "local" / "official").rglob("*.json")):
        twin = tmp_path / "ray" / path.relative_to(tmp_path / "local")
        assert json.loads(twin.read_text()) == json.loads(path.read_text()), path.name
    assert again.already_finished == again.selected and again.finished == 0
    manifest = json.loads((tmp_path / "ray" / "manifest.json").read_text())
    assert manifest["status"] == "finished"


def _play_processes() -> list[int]:
    """Ray workers playing an episode right now (Ray names the process after the task)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmd = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if b"ray::_play_remote" in cmd:
                pids.append(int(entry.name))
    return pids


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds Ray's workers through /proc")
def test_a_killed_worker_loses_and_doubles_nothing(tmp_path, cluster, monkeypatch):
    """A worker killed (SIGKILL) while it plays an episode: the episode runs again on
    another worker; every episode ends with one line and one record, as in a local run."""
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    root = kit.write_varied_dataset(tmp_path / "ds")
    killed: list[int] = []

    with ChatServer() as server:
        server.responder = _answer
        local = run_eval(_options(root, tmp_path / "local", server.url))
        server.delay_s = 0.05

        def killer() -> None:
            deadline = time.monotonic() + 60
            while not killed and time.monotonic() < deadline:
                if server.request_count > 4:
                    for pid in _play_processes()[:1]:
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
                time.sleep(0.02)

        thread = threading.Thread(target=killer, daemon=True)
        thread.start()
        remote = run_eval(_options(root, tmp_path / "ray", server.url, ray=True))
        thread.join()
    assert killed, "no worker was killed"
    assert remote.exit_code == 0 and remote.errors == 0
    lines = (tmp_path / "ray" / "results.jsonl").read_text().splitlines()
    assert len(lines) == local.selected  # nothing lost, nothing doubled
    assert _folder(tmp_path / "ray") == _folder(tmp_path / "local")


def test_hf_replicas_answer_as_the_local_model(tmp_path, cluster):
    """--replicas 1 --replica-gpus 0: a tiny transformers model loaded in a Ray actor gives
    the episode the same records as the same model loaded in this process."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "models"))
    from tiny_vlm import build_tiny_vlm

    model = build_tiny_vlm(tmp_path / "tiny")
    root = kit.write_varied_dataset(tmp_path / "ds")

    def options(out: str, **kw) -> EvalOptions:
        return EvalOptions(
            dataset=root,
            method="vlm",
            vlm=f"hf:{model}",
            out=tmp_path / out,
            episodes=("farm_1",),
            agent_options={"max_tokens": "8"},
            progress=False,
            **kw,
        )

    local = run_eval(options("local", use_cache=False))
    remote = run_eval(options("ray", ray=True, replicas=1, replica_gpus=0.0))
    assert remote.exit_code == local.exit_code == 0
    assert remote.model_calls == local.model_calls > 0
    assert _folder(tmp_path / "ray") == _folder(tmp_path / "local")

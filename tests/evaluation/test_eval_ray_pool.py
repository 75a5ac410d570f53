"""``agrivln eval --ray`` on its pool of episode actors, on the tests' local Ray cluster (two
CPUs, so two actors): actors killed mid-run with their calls counted, workers without a key
or a dataset refused at once, the runtime env reaching the actors, the run-wide bounds split
across actors, a server killed mid-run, two replicas answering, a relative dataset with
``--ray-address``."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections import Counter
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import eval_processes as procs  # noqa: E402
from tests.chat_server import ChatServer, Fault  # noqa: E402

import factory  # noqa: E402
from agrivln.evaluation import EvalOptions, EvalSetupError, run_eval  # noqa: E402

EPISODE = re.compile(r"\(episode (\w+)\)")


@pytest.fixture
def cluster(ray_cluster, monkeypatch):
    """The session's local Ray cluster (tests/conftest.py); this process has a key, and no
    server is named by the environment."""
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    return ray_cluster


def _long_dataset(root: Path, n: int = 6) -> Path:
    """``n`` episodes of about 20 decisions each (forward for 4 s, then stop), whose
    instructions name them."""
    specs = {
        f"farm_{i}": {
            "labels": [("[FORWARD]", 0.0, 4.0), ("[STOP]", 4.0, 5.0)],
            "instruction": f"Walk down the row to the gate and stop (episode farm_{i}).",
        }
        for i in range(1, n + 1)
    }
    return factory.write_dataset(root, specs)


def _forward(request) -> str:
    return "<thought>t</thought><action>[FORWARD]</action>"


def _options(root: Path, out: Path, urls, **kw) -> EvalOptions:
    urls = (urls,) if isinstance(urls, str) else tuple(urls)
    fields = dict(
        dataset=root,
        method="vlm",
        vlm="openai:test-vlm",
        out=out,
        base_url=urls,
        use_cache=False,
        progress=False,
        concurrency=3,
    )
    return EvalOptions(**{**fields, **kw})


def _records(out: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted((out / "episodes").glob("*.json"))}


def _without(value: object, *keys: str) -> object:
    """``value`` with the ``keys`` left out at every depth."""
    if isinstance(value, dict):
        return {k: _without(v, *keys) for k, v in value.items() if k not in keys}
    if isinstance(value, list):
        return [_without(v, *keys) for v in value]
    return value


def _rows(out: Path) -> list[dict]:
    return sorted(procs.result_lines(out), key=lambda r: r["episode"])


def _actor_pids() -> list[int]:
    """The episode actors now, of this process's own cluster only (the box is shared)."""
    return procs.own_actor_pids()


def _wait_until(condition, what: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"waited {timeout_s} s for {what}"
        time.sleep(0.02)


# ------------------------------------------------------------------ an actor killed mid-run
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds Ray's actors through /proc")
def test_killed_actors_lose_and_double_nothing_and_their_calls_are_counted(tmp_path, cluster):
    """Both episode actors SIGKILLed while three episodes are each a few calls in: Ray
    restarts them, the three play again from the start, and the folder is the local run's
    (one line and one record per episode, the same records); the calls of the given-up
    attempts are in each record's ``discarded`` and in the run's totals, and no more were
    counted than the server answered."""
    root = _long_dataset(tmp_path / "ds")
    killed: list[int] = []
    with ChatServer() as server:
        server.responder = _forward
        local = run_eval(_options(root, tmp_path / "local", server.url))
        local_calls = server.request_count
        server.reset()
        server.responder = _forward
        server.delay_s = 0.05

        def per_episode() -> Counter:
            return Counter(
                m.group(1) for r in list(server.requests) for m in [EPISODE.search(r.text)] if m
            )

        def killer() -> None:
            _wait_until(lambda: sum(n >= 4 for n in per_episode().values()) >= 3, "3 episodes")
            time.sleep(0.3)  # their calls so far reported (every 0.1 s at most)
            for pid in _actor_pids():
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)

        thread = threading.Thread(target=killer, daemon=True)
        thread.start()
        remote = run_eval(_options(root, tmp_path / "ray", server.url, ray=True))
        thread.join()
        answered = server.request_count
    assert len(killed) == 2, killed
    errors = [r["error"] for r in _rows(tmp_path / "ray") if r["error"]]
    assert remote.exit_code == 0 and remote.errors == 0, errors
    assert _rows(tmp_path / "ray") == _rows(tmp_path / "local")  # nothing lost or doubled
    ray_records, local_records = _records(tmp_path / "ray"), _records(tmp_path / "local")
    assert _without(ray_records, "latency_s", "discarded") == _without(
        local_records, "latency_s", "discarded"
    )
    discarded = [d for r in ray_records.values() for d in r.get("discarded", [])]
    assert len(discarded) >= 3  # the three episodes in flight, at least
    # An episode sent again just before the second kill may have lost two attempts.
    for record in ray_records.values():
        attempts = [d["attempt"] for d in record.get("discarded", [])]
        assert attempts == list(range(1, len(attempts) + 1)), attempts
    assert all("Ray actor died" in d["reason"] for d in discarded), discarded
    counted = sum(d["usage"]["calls"] for d in discarded)
    assert counted >= 3 * 4 and remote.discarded_calls == counted
    assert remote.model_calls == local.model_calls + counted  # the run's totals
    assert all("discarded" not in r for r in local_records.values())  # written when set
    # Never more than the server answered; short of it by the calls in flight at the kill
    # and those answered in the last report interval (a few per episode in flight).
    assert local_calls + counted <= answered <= local_calls + counted + 3 * 6


# ------------------------------------------------------------------ refused at once
def _env_file(tmp_path: Path, value: dict) -> Path:
    path = tmp_path / "runtime-env.json"
    path.write_text(json.dumps(value))
    return path


def test_actors_without_the_key_stop_the_run_once_before_any_episode(tmp_path, cluster):
    """The driver has OPENAI_API_KEY, the actors do not (their environment empties it): the
    run is refused at once, in one sentence naming the actors' node and the fix, before any
    episode, and no run folder is made."""
    root = _long_dataset(tmp_path / "ds", 2)
    options = EvalOptions(
        dataset=root,
        method="vlm",
        vlm="openai:gpt-4.1-mini",  # the official URL: a key is needed
        out=tmp_path / "run",
        use_cache=False,
        progress=False,
        ray=True,
        ray_runtime_env=_env_file(tmp_path, {"env_vars": {"OPENAI_API_KEY": ""}}),
    )
    start = time.monotonic()
    with pytest.raises(EvalSetupError) as caught:
        run_eval(options)
    message = str(caught.value)
    assert "the Ray actor on node" in message and "needs an API key" in message
    assert "--ray-runtime-env" in message and "\n" not in message
    assert time.monotonic() - start < 120
    assert not (tmp_path / "run").exists()


def test_the_runtime_env_reaches_the_actors(tmp_path, cluster):
    """--ray-runtime-env with env_vars: the actors' models are built in that environment (the
    server named by OPENAI_BASE_URL there, not by a flag), and every episode runs."""
    root = _long_dataset(tmp_path / "ds", 2)
    with ChatServer() as server:
        server.responder = _forward
        env = _env_file(tmp_path, {"env_vars": {"OPENAI_BASE_URL": server.url}})
        summary = run_eval(
            _options(root, tmp_path / "run", (), ray=True, ray_runtime_env=env, concurrency=2)
        )
        asked = server.request_count
    assert summary.exit_code == 0 and summary.finished == 2
    assert asked == summary.model_calls > 0


def test_a_node_without_the_dataset_is_named_before_any_episode(tmp_path, cluster):
    """The dataset gone from the actors' node (here: moved after the driver loaded it): the
    actors say so when they start, naming the node, and nothing plays."""
    from agrivln.evaluation._ray import RayExecutor
    from agrivln.evaluation._setup import prepare_run

    root = _long_dataset(tmp_path / "ds", 2)
    setup = prepare_run(_options(root, tmp_path / "run", "http://127.0.0.1:9/v1", ray=True))
    shutil.move(root, tmp_path / "elsewhere")
    executor = RayExecutor(setup.options, None, None, episodes=2)
    try:
        with pytest.raises(EvalSetupError) as caught:
            executor.start()
    finally:
        executor.close()
    assert re.fullmatch(
        rf"--dataset {re.escape(str(root))}: no such folder on the Ray node \S+ \([\d.]+\); "
        r"every node needs the dataset at the same absolute path .*",
        str(caught.value),
    )


# ------------------------------------------------------------------ the bounds split across actors
def test_the_concurrency_and_the_request_bound_hold_run_wide_across_the_actors(tmp_path, cluster):
    """Two actors, --concurrency 4: the server sees more calls at once than there are
    actors (each actor plays several episodes at once); with --max-in-flight 2 it never sees
    more than 2, the bound shared out between the actors."""
    root = _long_dataset(tmp_path / "ds", 8)
    with ChatServer() as server:
        seen = {}
        for bound in (None, 2):
            server.reset()
            server.responder = _forward
            server.delay_s = 0.05
            summary = run_eval(
                _options(
                    root, tmp_path / f"run-{bound}", server.url, ray=True, ray_workers=2,
                    concurrency=4, max_in_flight=bound,
                )
            )  # fmt: skip
            assert summary.exit_code == 0 and summary.finished == 8
            seen[bound] = server.max_in_flight
    assert seen[None] >= 3, seen
    assert seen[2] <= 2, seen


# ------------------------------------------------------------------ servers
def test_a_server_killed_mid_run_leaves_its_share_to_the_others(tmp_path, cluster):
    """Three servers; one dies mid-run (its port closed, its open connections dropped): every
    episode is scored as a local run scores it, and the two left share the calls after the
    kill (neither takes them all)."""
    root = _long_dataset(tmp_path / "ds", 8)
    with ChatServer() as a, ChatServer() as b, ChatServer() as c:
        for server in (a, b, c):
            server.responder = _forward
        run_eval(_options(root, tmp_path / "local", a.url))
        for server in (a, b, c):
            server.reset()
            server.responder = _forward
            server.delay_s = 0.02
        at_kill: dict[str, int] = {}

        def kill_a() -> None:
            _wait_until(lambda: a.request_count + b.request_count + c.request_count >= 40, "calls")
            at_kill.update(b=b.request_count, c=c.request_count, a=a.request_count)
            a.responder = lambda request: Fault.drop()
            a.stop()

        thread = threading.Thread(target=kill_a, daemon=True)
        thread.start()
        summary = run_eval(
            _options(root, tmp_path / "ray", (a.url, b.url, c.url), ray=True, concurrency=4)
        )
        thread.join()
        after = [b.request_count - at_kill["b"], c.request_count - at_kill["c"]]
    assert summary.exit_code == 0 and summary.errors == 0
    assert at_kill["a"] >= 8  # it had its share before
    keys = ("episode", "sr", "ne_m", "outcome", "error")
    assert [{k: r[k] for k in keys} for r in _rows(tmp_path / "ray")] == [
        {k: r[k] for k in keys} for r in _rows(tmp_path / "local")
    ]
    assert sum(after) > 20 and min(after) >= 0.3 * sum(after), after


# ------------------------------------------------------------------ two replicas
@pytest.mark.slow
def test_two_replicas_both_answer(tmp_path):
    """--replicas 2 --replica-gpus 0 with a tiny transformers model: both replica actors
    answer calls. Two replicas (one CPU each) and the episode actors do not fit the tests'
    2-CPU cluster, so this runs in a child process with its own local cluster of 4 logical
    CPUs (Ray's CPUs are a count it schedules by, not cores it reserves)."""
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "models"))
    from tiny_vlm import build_tiny_vlm

    model = build_tiny_vlm(tmp_path / "tiny")
    root = _long_dataset(tmp_path / "ds", 2)
    script = textwrap.dedent(
        f"""
        import sys
        import ray
        ray.init(num_cpus=4, include_dashboard=False, log_to_driver=False)
        from pathlib import Path
        from agrivln.evaluation import EvalOptions, run_eval
        summary = run_eval(EvalOptions(
            dataset=Path({str(root)!r}), method="vlm", vlm={"hf:" + str(model)!r},
            out=Path({str(tmp_path / "run")!r}), agent_options={{"max_tokens": "8"}},
            progress=False, ray=True, replicas=2, replica_gpus=0.0, concurrency=2,
        ))
        sys.exit(summary.exit_code)
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", script], env=procs.child_env(), capture_output=True, text=True,
        timeout=900,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    match = re.search(r"replicas of hf:\S+ answered (\d+), (\d+) call\(s\)", done.stderr)
    assert match, done.stderr[-3000:]
    counts = [int(match.group(1)), int(match.group(2))]
    assert min(counts) > 0 and sum(counts) == sum(r["model_calls"] for r in _rows(tmp_path / "run"))


# ------------------------------------------------------------------ --ray-address, relative dataset
def test_ray_address_with_a_relative_dataset_runs_every_episode(tmp_path, cluster):
    """`agrivln eval --ray-address ADDRESS --dataset ds` from the dataset's parent folder (the
    actors work in another one): every episode runs, none with an error."""
    root = procs.short_dataset(tmp_path / "ds")
    address = cluster.get_runtime_context().gcs_address
    with ChatServer() as server:
        server.responder = procs.episode_responder
        command = procs.eval_command(
            Path("ds"), tmp_path / "run", server, 4, "--ray-address", address
        )
        done = subprocess.run(
            command, cwd=tmp_path, env=procs.child_env(), capture_output=True, text=True,
            timeout=300,
        )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    rows = procs.result_lines(tmp_path / "run")
    assert sorted(r["episode"] for r in rows) == sorted(p.name for p in root.iterdir())
    assert all(r["error"] is None for r in rows)

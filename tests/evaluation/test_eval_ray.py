"""``agrivln eval --ray`` on a local Ray cluster (two CPUs, started once for the module)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import eval_processes as procs  # noqa: E402
import eval_testkit as kit  # noqa: E402
from tests.chat_server import ChatServer  # noqa: E402

import factory  # noqa: E402
from agrivln.evaluation import EvalOptions, run_eval  # noqa: E402


def _answer(request):
    """The same answer for the same request, wherever it is sent from: the step's text
    decides it, so local and Ray runs see the same answers."""
    if not request.image_urls:
        return kit.STL_REPLY
    action = "[STOP]" if len(request.text) % 7 == 0 else "[FORWARD]"
    return f"<thought>t</thought> <action>{action}</action>"


@pytest.fixture
def cluster(ray_cluster):
    """The session's local Ray cluster (tests/conftest.py)."""
    return ray_cluster


def _options(root: Path, out: Path, url: str, **kw) -> EvalOptions:
    """An agrivln run of ``root`` into ``out`` against the server at ``url`` (no cache);
    keyword arguments set or override fields."""
    fields = dict(
        dataset=root,
        method="agrivln",
        llm="openai:test-llm",
        vlm="openai:test-vlm",
        out=out,
        base_url=(url,),
        use_cache=False,
        progress=False,
        concurrency=3,
    )
    return EvalOptions(**{**fields, **kw})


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
    """The run's episode actors, in this process's own cluster only."""
    return procs.own_actor_pids()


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
    the episode the same records as the same model loaded in this process. Skipped, not
    failed, where Ray is installed without the hf extra (torch, transformers)."""
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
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


# ------------------------------------------------------------------ closed loop, world: perception
class _WorldAnswers:
    """Deterministic answers for synthetic closed-loop episodes, wherever they are played.

    The subtask list names its episode by a digest of the instruction, so every decision
    prompt says which episode it is from; an episode's decisions come one after another, so
    the n-th decision of an episode gets the same answer in every run: FORWARD, a turn every
    third step, and STOP from the sixth on. TEA's second question gets a turn after a
    FORWARD (STOP after a STOP), and the classifier's question labels segments. Use a new
    one for each run.
    """

    STOP_AT = 6

    def __init__(self) -> None:
        self.decisions: dict[str, int] = {}
        self.lock = threading.Lock()

    def __call__(self, request) -> str:
        text = request.text
        if not request.image_urls:
            key = hashlib.sha256(text.encode()).hexdigest()[:8]
            return (
                '<thought>t</thought><subtask_list>[{"step": 1, "subtask": "Walk to the '
                f'landmark (run {key})", "start_condition": "always", "end_condition": '
                '"The landmark is reached"}]</subtask_list>'
            )
        if "Which segments can this robot cross?" in text:
            return "<traversable>1</traversable><non_traversable>2, 3, 4</non_traversable>"
        match = re.search(r"\(run (\w+)\)", text)
        assert match, "a decision prompt without its subtask list"
        if "traversability map of the first" in text:  # TEA's second decision of this step
            with self.lock:
                n = self.decisions[match.group(1)]
            action = "STOP" if n >= self.STOP_AT else "LEFT ROTATE"
        else:
            with self.lock:
                n = self.decisions[match.group(1)] = self.decisions.get(match.group(1), 0) + 1
            action = "STOP" if n >= self.STOP_AT else "RIGHT ROTATE" if n % 3 == 0 else "FORWARD"
        return (
            f"<thought>t</thought><action>[{action}]</action>"
            "<state>Subtask NO.1 changes from pending to doing</state>"
        )


@pytest.fixture(scope="module")
def world_dataset(tmp_path_factory) -> Path:
    """Two tiny synthetic episodes of one scene (64x36) with segmentation ground truth, as
    ``agrivln world generate --episodes 2 --scenes farm --size 64x36 --segmentation`` writes."""
    from agrivln.world import generate_dataset

    root = tmp_path_factory.mktemp("world") / "ds"
    generate_dataset(
        root, 2, scenes=["farm"], size=(64, 36), workers=1, progress=False, segmentation=True
    )
    return root


def _frames(out: Path) -> dict[str, bytes]:
    """Every file under ``out/frames`` (the closed-loop frames), by relative path."""
    base = out / "frames"
    return {
        str(p.relative_to(base)): p.read_bytes() for p in sorted(base.rglob("*")) if p.is_file()
    }


def test_closed_loop_over_ray_gives_the_local_run_and_resumes(
    tmp_path, cluster, world_dataset, monkeypatch
):
    """--closed-loop --ray (TEA with world: segments and labels, rendered on the workers):
    the same results lines, records (less latency) and byte-identical frames as the local
    closed-loop run; a second call on the finished folder asks nothing and plays nothing."""
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")

    def options(out: str, **kw) -> EvalOptions:
        return _options(
            world_dataset,
            tmp_path / out,
            server.url,
            closed_loop=True,
            agent_options={"segmenter": "world:", "classifier_vlm": "world:"},
            **kw,
        )

    with ChatServer() as server:
        server.responder = _WorldAnswers()
        local = run_eval(options("local", method="tea"))
        calls = server.request_count
        server.responder = _WorldAnswers()
        remote = run_eval(options("ray", method="tea", ray=True))
        assert server.request_count == 2 * calls
        again = run_eval(options("ray", method="tea", ray=True))
        assert server.request_count == 2 * calls  # resumed: nothing asked again
    assert remote.exit_code == local.exit_code == 0 and local.errors == 0
    assert (remote.sr, remote.ne_m, remote.model_calls) == (local.sr, local.ne_m, local.model_calls)
    assert _folder(tmp_path / "ray") == _folder(tmp_path / "local")
    frames = _frames(tmp_path / "local")
    assert len(frames) > 2 and _frames(tmp_path / "ray") == frames
    steps = [s for r in _folder(tmp_path / "local")["records"].values() for s in r["steps"]]
    assert any(s["extra"]["traversability"]["checked"] for s in steps)
    assert again.already_finished == again.selected == 2 and again.finished == 0


@pytest.mark.parametrize("classifier", ["world:", "openai:test-classifier"])
def test_tea_with_world_perception_over_ray_gives_the_local_run(
    tmp_path, cluster, world_dataset, monkeypatch, classifier
):
    """Replayed TEA with world: segments (their truth found beside the dataset's frames on
    the workers) and world: labels or a classifier model of its own (built on the workers):
    the same results and records over Ray as locally, the classifier asked as often; its
    labels, a model's answers, are kept in no perception cache."""
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")

    def run(out: str, **kw) -> tuple[object, int]:
        server.reset()
        server.responder = _WorldAnswers()
        # Each run on a cold perception cache of its own (a warm one would keep the labels).
        monkeypatch.setenv("AGRIVLN_PERCEPTION_CACHE", str(tmp_path / f"{out}.sqlite"))
        summary = run_eval(
            _options(
                world_dataset,
                tmp_path / out,
                server.url,
                method="tea",
                agent_options={"segmenter": "world:", "classifier_vlm": classifier},
                **kw,
            )
        )
        asked = sum(r.body.get("model") == "test-classifier" for r in server.requests)
        return summary, asked

    with ChatServer() as server:
        local, local_asked = run("local")
        remote, remote_asked = run("ray", ray=True)
    assert remote.exit_code == local.exit_code == 0 and local.errors == remote.errors == 0
    assert remote.model_calls == local.model_calls
    assert remote_asked == local_asked and (local_asked > 0) == (classifier != "world:")
    assert _folder(tmp_path / "ray") == _folder(tmp_path / "local")
    steps = [s for r in _folder(tmp_path / "local")["records"].values() for s in r["steps"]]
    checked = [
        s["extra"]["traversability"] for s in steps if s["extra"]["traversability"]["checked"]
    ]
    assert checked and all(c["classifier"] == classifier for c in checked)
    for name in ("ray", "local"):  # a classifier's answers are no perception value (issue 28)
        path = tmp_path / f"{name}.sqlite"
        assert not path.exists() or _cached_values(path) == 0


def _cached_values(path: Path) -> int:
    """How many values the perception-cache file ``path`` holds."""
    with contextlib.closing(sqlite3.connect(path)) as conn:
        return conn.execute("SELECT COUNT(*) FROM perception").fetchone()[0]


# ------------------------------------------------------------------ Ctrl-C
def _wait_until(condition, what: str, timeout_s: float = 30.0) -> None:
    """Wait for ``condition()`` to hold (an event the test can see), failing after a while."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"waited {timeout_s} s for {what}"
        time.sleep(0.02)


def test_ctrl_c_over_ray_cancels_the_remote_work_and_resumes(tmp_path, cluster):
    """SIGINT to `agrivln eval --ray` (a child process joining this session's cluster) after
    two episodes finished: it exits as a local Ctrl-C does (130, 'interrupted', the manifest
    says so), the server is asked nothing more once the requests in flight at the exit end,
    the folder holds whole episodes only, and the same command finishes it, asking nothing
    about a finished episode and recording none twice."""
    root = procs.short_dataset(tmp_path / "ds")
    ids = sorted(p.name for p in root.iterdir())
    out = tmp_path / "run"
    address = cluster.get_runtime_context().gcs_address
    with ChatServer() as server:
        server.responder = procs.episode_responder
        server.delay_s = 0.1  # slow: episodes are still in flight when the signal comes
        command = procs.eval_command(root, out, server, 2, "--ray-address", address)
        proc = subprocess.Popen(
            command, env=procs.child_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        try:
            procs.wait_lines(out, 2, proc, timeout_s=60)
            signalled = time.monotonic()
            proc.send_signal(signal.SIGINT)
            _, stderr = proc.communicate(timeout=30)
            stopped_s = time.monotonic() - signalled
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 130, stderr.decode()
        assert "interrupted" in stderr.decode()
        assert stopped_s < 10  # about 1 s measured here; locally the bound is 5 s
        # The remote episodes were cancelled: once the requests sent before the exit are
        # answered, no worker asks again (a live one would ask every 0.1 s).
        _wait_until(lambda: server.in_flight == 0, "the requests in flight to end")
        asked = server.request_count
        time.sleep(1.0)
        assert server.request_count == asked, "the cancelled episodes went on asking"

        rows = procs.whole_lines(out)
        assert 2 <= len(rows) < len(ids)
        records = sorted(p.stem for p in (out / "episodes").glob("*.json"))
        assert records == sorted(r["episode"] for r in rows)  # whole episodes only
        assert json.loads((out / "manifest.json").read_text())["status"] == "interrupted"
        finished = {r["episode"] for r in rows if r["error"] is None}

        rows = procs.run_to_the_end(root, out, server, "--ray-address", address, timeout_s=120)
    assert sorted(r["episode"] for r in rows) == ids  # every episode exactly once
    assert not (procs.asked_episodes(server) & finished)  # nothing finished asked again
    assert json.loads((out / "manifest.json").read_text())["status"] == "finished"


def test_an_interrupted_run_cancels_its_ray_tasks(tmp_path, cluster, monkeypatch):
    """SIGINT to this process while run_eval(--ray) plays two long episodes (about 100
    decisions each) and a short one: the run returns interrupted, and its Ray tasks are
    cancelled although the driver lives on (the long episodes would go on asking the server
    for seconds otherwise); the folder resumes to every episode once."""
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    long = {"labels": [("[FORWARD]", 0.0, 20.0), ("[STOP]", 20.0, 21.0)]}  # ~100 decisions
    specs = {"village_1": {}, "farm_1": dict(long), "farm_2": dict(long)}
    for episode_id, spec in specs.items():  # village: 3 STOP answers end it at once
        spec["instruction"] = f"Walk to the gate and stop there (episode {episode_id})."
    root = factory.write_dataset(tmp_path / "ds", specs)
    out = tmp_path / "run"
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def options(**kw) -> EvalOptions:
        return EvalOptions(
            dataset=root,
            method="vlm",
            vlm="openai:test-vlm",
            out=out,
            base_url=(server.url,),
            use_cache=False,
            progress=False,
            ray=True,
            **kw,
        )

    def asked_about(episode_id: str) -> int:
        return sum(f"(episode {episode_id})" in r.text for r in list(server.requests))

    def interrupt_once_the_long_ones_play() -> None:
        _wait_until(
            lambda: min(asked_about("farm_1"), asked_about("farm_2")) >= 3,
            "both long episodes to be asking",
        )
        os.kill(os.getpid(), signal.SIGINT)

    with ChatServer() as server:
        server.responder = procs.episode_responder
        server.delay_s = 0.1
        thread = threading.Thread(target=interrupt_once_the_long_ones_play, daemon=True)
        thread.start()
        try:
            summary = run_eval(options(concurrency=3))
        finally:
            for sig, handler in handlers.items():  # the runner keeps its own after a signal
                signal.signal(sig, handler)
        thread.join()
        assert summary.interrupted and summary.exit_code == 130
        _wait_until(lambda: server.in_flight == 0, "the requests in flight to end")
        asked = server.request_count
        time.sleep(1.0)
        assert server.request_count == asked, "the cancelled Ray tasks went on asking"
        finished = {r["episode"] for r in procs.result_lines(out) if r["error"] is None}
        server.reset()
        server.responder = procs.episode_responder
        again = run_eval(options(concurrency=8))
    assert again.exit_code == 0 and again.already_finished == len(finished)
    rows = procs.result_lines(out)
    assert sorted(r["episode"] for r in rows) == sorted(p.name for p in root.iterdir())
    assert not (procs.asked_episodes(server) & finished)


def _plain_answer(request):
    """One answer per step text (the same locally and over Ray), no STL list needed."""
    action = "[STOP]" if len(request.text) % 7 == 0 else "[FORWARD]"
    return f"<thought>t</thought> <action>{action}</action>"


def _verdicts(out: Path) -> dict[str, tuple]:
    rows = (json.loads(line) for line in (out / "results.jsonl").read_text().splitlines())
    return {r["episode"]: (r["sr"], r["ne_m"], r["error"]) for r in rows}


def test_three_servers_share_the_calls_of_a_ray_run(tmp_path, cluster, monkeypatch):
    """--ray with three --base-url servers: each gets at least a fifth of the calls (each
    actor sends a call to the server with the fewest of its own calls in flight, ties in
    turn), and the verdicts are those of a local run against one server."""
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    root = kit.write_varied_dataset(tmp_path / "ds")
    with ChatServer() as a, ChatServer() as b, ChatServer() as c:
        for server in (a, b, c):
            server.responder = _plain_answer
        run_eval(_options(root, tmp_path / "local", a.url, method="vlm", llm=None))
        local_calls = a.request_count
        a.reset()
        a.responder = _plain_answer
        summary = run_eval(
            _options(
                root, tmp_path / "ray", a.url, method="vlm", llm=None, ray=True,
                base_url=(a.url, b.url, c.url),
            )
        )  # fmt: skip
        counts = [s.request_count for s in (a, b, c)]
    assert summary.exit_code == 0 and sum(counts) == local_calls
    assert min(counts) >= 0.2 * sum(counts), counts
    assert _verdicts(tmp_path / "ray") == _verdicts(tmp_path / "local")


def test_a_server_down_leaves_its_share_to_the_others(tmp_path, cluster, monkeypatch):
    """One of three servers refuses connections: every episode is scored, and the two left
    share its calls (neither takes them all)."""
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    root = kit.write_varied_dataset(tmp_path / "ds")
    down = ChatServer().start()
    down_url = down.url
    down.stop()
    with ChatServer() as b, ChatServer() as c:
        for server in (b, c):
            server.responder = _plain_answer
        summary = run_eval(
            _options(
                root, tmp_path / "ray", b.url, method="vlm", llm=None, ray=True,
                base_url=(down_url, b.url, c.url),
            )
        )  # fmt: skip
        counts = [b.request_count, c.request_count]
    assert summary.exit_code == 0 and summary.errors == 0
    assert min(counts) >= 0.3 * sum(counts), counts


def test_a_relative_dataset_runs_on_the_workers(tmp_path, cluster, monkeypatch):
    """--dataset given relative to the driver's folder (the workers' folder is another one):
    the path is made absolute on the driver, and every episode runs."""
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    kit.write_varied_dataset(tmp_path / "ds")
    monkeypatch.chdir(tmp_path)
    with ChatServer() as server:
        server.responder = _plain_answer
        summary = run_eval(
            _options(Path("ds"), tmp_path / "ray", server.url, method="vlm", llm=None, ray=True)
        )
    assert summary.exit_code == 0 and summary.errors == 0 and summary.finished == summary.selected


@pytest.mark.parametrize(
    ("replicas", "gpus", "needle"),
    [(2, 1.0, "needs 2 GPU"), (2, 0.0, "lower --replicas")],
)
def test_an_impossible_resource_request_is_refused_at_once(
    tmp_path, cluster, replicas, gpus, needle
):
    """Replicas the cluster cannot hold (GPUs it lacks; every CPU, leaving none for the
    episodes) are refused before anything starts, in one sentence naming the flag."""
    from agrivln.evaluation import EvalSetupError

    root = factory.write_dataset(tmp_path / "ds")
    options = _options(
        root, tmp_path / "run", "http://127.0.0.1:9/v1", method="vlm", llm=None,
        vlm="hf:./tiny-vlm", ray=True, replicas=replicas, replica_gpus=gpus,
    )  # fmt: skip
    start = time.monotonic()
    with pytest.raises(EvalSetupError, match=re.escape(needle)):
        run_eval(options)
    assert time.monotonic() - start < 30
    assert not (tmp_path / "run").exists()


def test_a_worker_error_is_stored_as_plain_text():
    """What a worker raised is recorded as its own exception, without Ray's colours."""
    from agrivln.evaluation._ray import plain_error

    wrapped = ray.exceptions.RayTaskError(
        "play", "\x1b[31mTraceback\x1b[0m ...", ValueError("the real reason")
    ).as_instanceof_cause()
    cause = plain_error(wrapped)
    assert isinstance(cause, ValueError) and str(cause) == "the real reason"
    text = str(plain_error(RuntimeError("\x1b[36mray::task\x1b[39m failed \x1b[1mhere\x1b[0m")))
    assert text == "ray::task failed here" and "\x1b" not in text


def test_two_replicas_both_work_when_each_caller_has_one_call_at_a_time():
    """ReplicaModel: one call at a time (a worker playing one episode) sees both replicas
    idle at every call; the ties go round, so both replicas answer half of the calls."""
    import asyncio

    from agrivln.evaluation._ray_actors import ReplicaModel
    from agrivln.models import ChatReply, Message

    class Handle:
        def __init__(self) -> None:
            self.calls = 0
            self.chat = self

        def remote(self, messages, config):
            self.calls += 1

            async def answer() -> ChatReply:
                return ChatReply("[FORWARD]")

            return answer()

    handles = [Handle(), Handle()]
    model = ReplicaModel("hf:tiny", handles, {})

    async def one_by_one() -> None:
        for _ in range(10):
            await model.chat([Message("user", "go")])

    asyncio.run(one_by_one())
    assert [h.calls for h in handles] == [5, 5]

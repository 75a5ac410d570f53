"""``agrivln demo`` run for real at a small size through the CLI (typer's CliRunner).

The dataset is generated once per module (3 episodes at 96x54: farm, greenhouse, forest) in a
temporary demo cache and reused by the later runs, which is itself under test.

With ``OPENAI_API_KEY`` unset and the Ollama probe pointed at a closed loopback port: the
tables are printed, both run folders are finished, ``report.md``, ``report.json``, the figures
and ``site/index.html`` exist, the skipped agents and the three enabling lines are printed; a
second run reuses the cached dataset (no file rewritten) and resumes both runs; other settings
move the old run folders to ``.previous``; a dataset with a missing ``label.json`` or an edited
``info.json`` is generated again; a foreign ``--data`` folder is refused untouched. With
``--vlm openai:test-vlm`` and ``OPENAI_BASE_URL`` pointing at the local chat server
(``tests/chat_server.py``: scripted replies in the paper's format and an STL reply),
``agrivln`` runs in replay and closed loop without an error; a model that answers 404 is asked
once and the model agents are skipped while ``random`` still runs; ``--base-url`` (no
``OPENAI_BASE_URL``), ``--cache`` and ``--request-timeout`` reach the run's settings and the
server, a second run with the same ``--cache`` asks only the probe, and ``--no-cache`` asks
everything again. Unit tests cover the choice of an Ollama vision model, the probe against a
local ``/api/tags`` server, its fast failure and its refusal to probe a non-loopback host.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agrivln.cli import app
from agrivln.demo import DemoOptions, choose_model, pick_vision_model, probe_ollama
from agrivln.demo._dataset import layout_digest
from agrivln.world import GENERATOR_VERSION

# Small enough to keep the module within a minute on a quiet box (the demo at its real size
# is timed in benchmarks/README.md); more than one scene, each agent in both modes.
EPISODES, SIZE = 3, "96x54"
SMALL = ["--episodes", str(EPISODES), "--size", SIZE, "--no-progress"]


def _closed_port() -> int:
    """A loopback port nobody listens on (so the Ollama probe is refused at once)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def demo_env(tmp_path_factory) -> dict[str, str | None]:
    """No key, no base URL, a demo cache of this module, an Ollama probe that fails fast."""
    root = tmp_path_factory.mktemp("demo-env")
    return {
        "OPENAI_API_KEY": None,
        "OPENAI_BASE_URL": None,
        "AGRIVLN_DEMO_CACHE": str(root / "demo-cache"),
        "AGRIVLN_CACHE": str(root / "responses.sqlite"),
        "AGRIVLN_DEMO_OLLAMA": f"http://127.0.0.1:{_closed_port()}",
        "COLUMNS": "200",
        "NO_COLOR": "1",
    }


def _invoke(env, *args):
    result = CliRunner().invoke(app, ["demo", *[str(a) for a in args]], env=env)
    assert result.exit_code == 0, result.output + repr(result.exception)
    return result


@pytest.fixture(scope="module")
def first_run(demo_env, tmp_path_factory):
    """The demo on a clean cache: (output, out folder, seconds)."""
    out = tmp_path_factory.mktemp("demo-out") / "agrivln-demo"
    start = time.perf_counter()
    result = _invoke(demo_env, *SMALL, "--out", out)
    return result.output, out, time.perf_counter() - start


def _dataset_dir(demo_env) -> Path:
    """The module's demo dataset in the demo cache (beside the labels blind is fitted on, its
    kept fits and the tiny datasets of other tests)."""
    cache = Path(demo_env["AGRIVLN_DEMO_CACHE"])
    folders = [
        p for p in cache.iterdir() if p.is_dir() and p.name.endswith(f"-{SIZE}-{EPISODES}ep")
    ]
    assert len(folders) == 1, folders
    return folders[0]


def _fit_reused(output: str, runs: int) -> None:
    """The labels blind is fitted on came from the demo cache, and each of the ``runs`` blind
    runs took its fit from there too (not fitted again)."""
    assert "to fit blind" not in output
    assert output.count("blind: fitted on") == runs
    assert output.count("not fitted again") == runs


def test_demo_prints_tables_and_writes_report(first_run, demo_env) -> None:
    output, out, _ = first_run
    assert f"dataset: generating {EPISODES} episodes at {SIZE}" in output
    assert "episodes (seed 1) to fit blind" in output
    # Fitted once, by the replay run, into the demo cache; the closed-loop run reused it.
    assert output.count("blind: fitted on") == 2 and output.count("not fitted again") == 1
    cache = Path(demo_env["AGRIVLN_DEMO_CACHE"])
    fit = cache / f"blind-fit-world-{GENERATOR_VERSION}" / "seed1-60ep"
    assert (fit / "agrivln-demo.json").is_file()
    assert "(fit on seed1-60ep)" in (out / "report.md").read_text()
    assert len(list((cache / "blind-fits").glob("blind-fit-*.json"))) == 1
    assert not (out / "blind-fit").exists()
    assert "Replay (A2A protocol): Comparison (paper layout)" in output
    assert "Closed loop in the synthetic world" in output
    for header in ("subtask = 2", "subtask >= 3", "success", "SPL", "nDTW"):
        assert header in output
    assert "| random " in output and "| random [closed loop] " in output
    assert "| compact " in output and "| compact [closed loop] " in output
    assert "| compact-nolang " in output and "| compact-nolang [closed loop] " in output
    for name in ("random-replay", "random-closed-loop", "compact-replay", "compact-closed-loop",
                 "compact-nolang-replay", "compact-nolang-closed-loop"):  # fmt: skip
        run = out / "runs" / name
        manifest = json.loads((run / "manifest.json").read_text())
        assert manifest["status"] == "finished"
        assert manifest["dataset"]["episodes"] == EPISODES
        assert len((run / "results.jsonl").read_text().splitlines()) == EPISODES
    closed = json.loads((out / "runs" / "random-closed-loop" / "manifest.json").read_text())
    assert closed["closed_loop"] is True
    report = (out / "report.md").read_text()
    assert "### Comparison (paper layout)" in report and "random [closed loop]" in report
    data = json.loads((out / "report.json").read_text())
    assert {r["mode"] for r in data["demo"]["runs"]} == {"replay", "closed-loop"}
    assert (out / "site" / "index.html").is_file()
    assert list((out / "figures").glob("*.png"))
    assert f"open {out / 'site' / 'index.html'}" in output
    dataset = _dataset_dir(demo_env)
    assert dataset.name == f"world-{GENERATOR_VERSION}-seed0-{SIZE}-{EPISODES}ep"
    assert (dataset / "agrivln-demo.json").is_file()


def test_demo_names_skipped_agents_and_how_to_enable_them(first_run) -> None:
    output, _, _ = first_run
    assert "Skipped: agrivln, vlm, sia, dillm" in output
    assert "OPENAI_API_KEY=sk-... agrivln demo" in output
    assert "agrivln demo --vlm ollama:qwen2.5vl:7b --llm ollama:qwen2.5vl:7b" in output
    assert "agrivln demo --base-url http://localhost:8000/v1 --vlm openai:<model>" in output


def test_second_run_reuses_dataset_and_resumes(first_run, demo_env) -> None:
    _, out, _ = first_run
    dataset = _dataset_dir(demo_env)
    marker_mtime = (dataset / "agrivln-demo.json").stat().st_mtime_ns
    frame = next((dataset / "farm_1" / "frames").iterdir())
    frame_mtime = frame.stat().st_mtime_ns
    result = _invoke(demo_env, *SMALL, "--out", out, "--no-view")
    assert f"dataset: reusing {dataset}" in result.output
    assert "generating" not in result.output
    assert f"{EPISODES} of {EPISODES} selected episode(s) already finished" in result.output
    _fit_reused(result.output, runs=2)
    assert (dataset / "agrivln-demo.json").stat().st_mtime_ns == marker_mtime
    assert frame.stat().st_mtime_ns == frame_mtime
    assert "Replay (A2A protocol)" in result.output


def test_a_demo_into_another_folder_reuses_the_blind_fit_and_gives_the_same_tables(
    first_run, demo_env, tmp_path
) -> None:
    """Another --out: the labels and the fit come from the demo cache (nothing fitted or
    written again), and blind's runs and tables are those of the first run, whose replay run
    fitted k afresh."""
    from agrivln.report import build_tables, load_run, tables_to_dict

    _, first, _ = first_run
    out = tmp_path / "other"
    result = _invoke(demo_env, *SMALL, "--out", out, "--no-view", "--agents", "blind")
    _fit_reused(result.output, runs=2)
    for name in ("blind-replay", "blind-closed-loop"):
        old, new = first / "runs" / name, out / "runs" / name
        fits = [json.loads((r / "manifest.json").read_text())["config"]["blind_fit"]
                for r in (old, new)]  # fmt: skip
        assert fits[0] == fits[1] and fits[0]["episodes"] == 60
        rows = [sorted((r / "results.jsonl").read_text().splitlines()) for r in (old, new)]
        assert rows[0] == rows[1] and len(rows[0]) == EPISODES
        tables = [tables_to_dict(build_tables([load_run(r)]))["tables"] for r in (old, new)]
        assert tables[0] == tables[1] and tables[0]


def test_other_settings_set_old_runs_aside_and_broken_cache_regenerates(
    first_run, demo_env
) -> None:
    _, out, _ = first_run
    tiny = ["--episodes", "1", "--size", "64x36", "--no-progress", "--no-view"]
    result = _invoke(demo_env, *tiny, "--out", out, "--no-closed-loop")
    assert "made with other settings" in result.output
    assert (out / "runs" / "random-replay.previous" / "manifest.json").is_file()
    manifest = json.loads((out / "runs" / "random-replay" / "manifest.json").read_text())
    assert manifest["dataset"]["episodes"] == 1
    cache = Path(demo_env["AGRIVLN_DEMO_CACHE"])
    (tiny_dir,) = [p for p in cache.iterdir() if p.name.endswith("64x36-1ep")]
    (tiny_dir / "farm_1" / "label.json").unlink()
    result = _invoke(demo_env, *tiny, "--out", out, "--no-closed-loop")
    assert "dataset: generating 1 episodes at 64x36" in result.output
    assert "incomplete" in result.output
    assert (tiny_dir / "farm_1" / "label.json").is_file()
    # A dataset written by another generator (here: an edited instruction) is not reused.
    info = json.loads((tiny_dir / "farm_1" / "info.json").read_text())
    info["instruction"] = "Walk to the red tractor and stop."
    (tiny_dir / "farm_1" / "info.json").write_text(json.dumps(info))
    result = _invoke(demo_env, *tiny, "--out", out, "--no-closed-loop")
    assert "farm_1 differs from what this generator writes" in result.output
    assert "red tractor and stop." not in (tiny_dir / "farm_1" / "info.json").read_text()
    # Scenes built otherwise with the same JSON (a changed layout digest) are not reused either.
    marker_path = tiny_dir / "agrivln-demo.json"
    marker = json.loads(marker_path.read_text())
    assert len(marker["layouts"]) == 64
    marker["layouts"] = "0" * 64
    marker_path.write_text(json.dumps(marker))
    result = _invoke(demo_env, *tiny, "--out", out, "--no-closed-loop")
    assert "describes another dataset" in result.output and "dataset: generating" in result.output
    assert json.loads(marker_path.read_text())["layouts"] == layout_digest(0, 1)


def test_a_site_that_cannot_be_written_fails_the_demo_but_keeps_the_runs(
    first_run, demo_env, tmp_path
) -> None:
    """The runs and the report are kept, the note says why, and the exit status is 1."""
    out = tmp_path / "demo"
    out.mkdir()
    (out / "site").write_text("a file where the site's folder belongs")
    tiny = ["--episodes", "1", "--size", "64x36", "--no-progress", "--no-closed-loop"]
    result = CliRunner().invoke(app, ["demo", *tiny, "--out", str(out)], env=demo_env)
    assert result.exit_code == 1, result.output
    _fit_reused(result.output, runs=1)  # another --out: the demo cache's fit
    assert "note: site not written" in result.output
    assert "the runs and the report are kept" in result.output
    assert (out / "report.md").is_file() and (out / "runs" / "random-replay").is_dir()
    assert "Traceback" not in result.output


def test_data_folder_that_is_not_a_demo_dataset_is_refused(demo_env, tmp_path) -> None:
    (tmp_path / "mine.txt").write_text("keep me")
    result = CliRunner().invoke(
        app, ["demo", "--data", str(tmp_path), "--out", str(tmp_path / "o")], env=demo_env
    )
    assert result.exit_code == 2
    assert "not a demo dataset" in result.output
    assert (tmp_path / "mine.txt").read_text() == "keep me"


STL_REPLY = (
    "<thought>Two parts: walk, then stop at the target.</thought>\n<subtask_list>["
    '{"step": 1, "subtask": "Walk forward along the path", "start_condition": "always", '
    '"end_condition": "the target is close"}, '
    '{"step": 2, "subtask": "Stop in front of the target", "start_condition": '
    '"the target is close", "end_condition": "stopped at the target"}]</subtask_list>'
)


def test_demo_runs_agrivln_against_a_chat_server(first_run, demo_env, chat_server, tmp_path):
    decisions = []

    def respond(request):
        if not request.image_urls:
            return STL_REPLY
        decisions.append(request)
        action = "[STOP]" if len(decisions) % 5 == 0 else "[FORWARD]"
        return (
            f"<thought>The path is clear.</thought><action>{action}</action>"
            "<state>Subtask NO.1 keeps state of doing</state>"
        )

    chat_server.responder = respond
    env = dict(demo_env, OPENAI_BASE_URL=chat_server.url, AGRIVLN_CACHE=str(tmp_path / "r.sqlite"))
    out = tmp_path / "demo"
    result = _invoke(
        env,
        *SMALL,
        "--out",
        out,
        "--no-view",
        "--vlm",
        "openai:test-vlm",
        "--agents",
        "random,agrivln",
    )
    assert "models from the flags: llm openai:test-vlm, vlm openai:test-vlm" in result.output
    assert "reusing" in result.output  # the module's dataset
    assert "| agrivln " in result.output and "openai:test-vlm" in result.output
    assert "Skipped" not in result.output
    for name in ("agrivln-replay", "agrivln-closed-loop"):
        rows = [
            json.loads(x) for x in (out / "runs" / name / "results.jsonl").read_text().splitlines()
        ]
        assert len(rows) == EPISODES
        assert all(r["error"] is None for r in rows), rows[0]["error"]
        assert all(r["model_calls"] >= 2 for r in rows)
    record = json.loads((out / "runs" / "agrivln-replay" / "episodes" / "farm_1.json").read_text())
    assert [s["subtask"] for s in record["subtask_list"]][0] == "Walk forward along the path"
    assert record["steps"][0]["raw_reply"].startswith("<thought>The path is clear.")
    assert decisions and all(r.image_urls for r in decisions)
    assert (out / "report.md").read_text().count("agrivln") >= 2


def test_a_model_that_does_not_answer_is_skipped_not_fatal(
    first_run, demo_env, chat_server, tmp_path
):
    from chat_server import Fault

    chat_server.responder = lambda request: Fault.status(404, "model 'gone' not found")
    env = dict(demo_env, OPENAI_BASE_URL=chat_server.url, AGRIVLN_CACHE=str(tmp_path / "r.sqlite"))
    out = tmp_path / "demo"
    result = _invoke(
        env, *SMALL, "--out", out, "--no-view", "--no-closed-loop", "--vlm", "openai:gone"
    )
    _fit_reused(result.output, runs=1)
    assert "openai:gone did not answer" in result.output
    assert "Skipped: agrivln, vlm, sia, dillm" in result.output
    assert "agrivln models check openai:gone --image" in result.output
    assert len(chat_server.requests) == 1  # one question, not one per episode
    assert (out / "runs" / "random-replay" / "manifest.json").is_file()
    assert not (out / "runs" / "agrivln-replay").exists()


def test_a_model_error_with_markup_and_control_characters_is_printed_as_text(
    first_run, demo_env, chat_server, tmp_path
):
    """A server whose error holds rich markup (``[/gone]``) and an ESC sequence: the demo
    skips its agents with that reason shown as plain text, escaped, in the output and in
    report.json (before, rich read ``[/gone]`` as a closing tag: a MarkupError traceback)."""
    from chat_server import Fault

    chat_server.responder = lambda request: Fault.status(404, "model [/gone] \x1b[2J not found")
    env = dict(demo_env, OPENAI_BASE_URL=chat_server.url, AGRIVLN_CACHE=str(tmp_path / "r.sqlite"))
    out = tmp_path / "demo"
    tiny = ["--episodes", "1", "--size", "64x36", "--no-progress"]
    result = _invoke(
        env, *tiny, "--out", out, "--no-view", "--no-closed-loop", "--vlm", "openai:gone"
    )
    _fit_reused(result.output, runs=1)
    assert "Traceback" not in result.output and "\x1b" not in result.output
    assert "[/gone] \\x1b[2J not found" in result.output, result.output
    assert "Skipped: agrivln, vlm, sia, dillm" in result.output
    report = (out / "report.json").read_text()
    assert "\\u001b" not in report and "[/gone] \\\\x1b[2J" in report, report


# ------------------------------------------------------------------ model discovery (unit)
def test_pick_vision_model_prefers_known_vision_models() -> None:
    tags = [
        {"name": "llama3.1:8b", "details": {"families": ["llama"]}},
        {"name": "gemma3:1b"},
        {"name": "llava:7b", "details": {"families": ["llama", "clip"]}},
        {"name": "qwen2.5vl:7b"},
    ]
    assert pick_vision_model(tags) == "qwen2.5vl:7b"
    assert pick_vision_model(tags[:3]) == "llava:7b"
    assert pick_vision_model(tags[:2]) is None
    assert pick_vision_model([{"name": "custom", "details": {"families": ["mllama"]}}]) == "custom"


class _Tags(BaseHTTPRequestHandler):
    body = b'{"models": [{"name": "llama3.1:8b"}, {"name": "llama3.2-vision:11b"}]}'

    def do_GET(self) -> None:
        ok = self.path == "/api/tags"
        self.send_response(200 if ok else 404)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(self.body) if ok else 0))
        self.end_headers()
        if ok:
            self.wfile.write(self.body)

    def log_message(self, *args) -> None:
        pass


def test_ollama_probe_finds_a_local_server_and_fails_fast_without_one(monkeypatch) -> None:
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Tags)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        monkeypatch.delenv("OPENAI_API_KEY", raising=False)
        monkeypatch.setenv("AGRIVLN_DEMO_OLLAMA", url)
        model, reason = choose_model(DemoOptions())
        assert model is not None and model.vlm == "ollama:llama3.2-vision:11b"
        assert model.llm == model.vlm and model.base_url == (url,) and "Ollama" in reason
    finally:
        server.shutdown()
        server.server_close()
    start = time.perf_counter()
    assert probe_ollama(f"http://127.0.0.1:{_closed_port()}") is None
    assert probe_ollama("http://example.com:11434") is None  # never leaves the machine
    assert time.perf_counter() - start < 1.0
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    model, _ = choose_model(DemoOptions())
    assert model is not None and model.vlm == "openai:gpt-4.1-mini"


def test_model_flags_reach_the_runs_base_url_cache_and_timeout(
    first_run, demo_env, chat_server, tmp_path
) -> None:
    """``--base-url``, ``--cache``, ``--no-cache`` and ``--request-timeout`` as ``agrivln eval``."""

    def respond(request):
        if not request.image_urls:
            return STL_REPLY
        return "<thought>Clear.</thought><action>[STOP]</action>"

    chat_server.responder = respond
    env = dict(demo_env, AGRIVLN_CACHE=str(tmp_path / "default.sqlite"))  # no OPENAI_BASE_URL
    cache = tmp_path / "mine.sqlite"
    flags = [*SMALL, "--no-view", "--no-closed-loop", "--vlm", "openai:flagged", "--agents"]
    common = [*flags, "agrivln", "--base-url", chat_server.url, "--request-timeout", "7.5"]
    _invoke(env, *common, "--out", tmp_path / "a", "--cache", cache)
    first = len(chat_server.requests)
    # The probe, then each episode's Subtask List and decisions went to --base-url.
    assert first >= 1 + 2 * EPISODES
    manifest = json.loads(
        (tmp_path / "a" / "runs" / "agrivln-replay" / "manifest.json").read_text()
    )
    config = manifest["config"]
    assert config["base_url"] == chat_server.url and config["request_timeout_s"] == 7.5
    assert config["cache_path"] == str(cache) and config["use_cache"] is True
    assert cache.is_file() and not (tmp_path / "default.sqlite").exists()

    _invoke(env, *common, "--out", tmp_path / "b", "--cache", cache)
    assert len(chat_server.requests) == first + 1  # only the probe: the rest came from --cache
    _invoke(env, *common, "--out", tmp_path / "c", "--no-cache")
    assert len(chat_server.requests) == 2 * first + 1  # --no-cache: the probe and every call
    manifest = json.loads(
        (tmp_path / "c" / "runs" / "agrivln-replay" / "manifest.json").read_text()
    )
    assert manifest["config"]["use_cache"] is False
    assert not (tmp_path / "default.sqlite").exists()  # --no-cache wrote no cache either
    refused = CliRunner().invoke(
        app, ["demo", *flags, "agrivln", "--no-cache", "--cache", str(cache)], env=env
    )
    assert refused.exit_code == 2 and "contradict" in refused.output


def test_a_method_the_demo_does_not_run_is_refused_by_name(tmp_path, monkeypatch) -> None:
    """--agents tara names a registered method the demo does not run: a clear error before
    any dataset is written, not a silent skip."""
    from agrivln.demo import DemoError, DemoOptions, run_demo

    monkeypatch.setenv("OLLAMA_HOST", f"http://127.0.0.1:{_closed_port()}")
    with pytest.raises(DemoError, match=r"--agents tara: not in the demo; choose among random, "):
        run_demo(DemoOptions(out=tmp_path / "d", agents=("tara",)))
    assert not (tmp_path / "d").exists()


def test_blinds_labels_go_to_the_output_folder_when_the_demo_cache_cannot_hold_them(
    tmp_path, monkeypatch
) -> None:
    """A demo cache that cannot be written (here a file where its folder belongs; a ``--data``
    demo needs no cached dataset): blind's labels are written into ``--out``'s ``blind-fit/``
    instead, with a line saying why, and the cache is left as it was."""
    import io

    from agrivln.demo._run import _fit_labels

    blocker = tmp_path / "cache-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("AGRIVLN_DEMO_CACHE", str(blocker))
    log = io.StringIO()
    path = _fit_labels(0, tmp_path / "out", log, episodes=2)
    assert path == tmp_path / "out" / "blind-fit"
    assert (path / "agrivln-demo.json").is_file()
    assert sorted(p.name for p in path.iterdir() if p.is_dir()) == ["farm_1", "greenhouse_1"]
    assert "the demo cache cannot hold blind's labels" in log.getvalue()
    assert blocker.read_text() == "not a folder"

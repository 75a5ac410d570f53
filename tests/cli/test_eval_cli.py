"""``agrivln eval`` and ``agrivln report`` end to end against the local chat server."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluation"))
import eval_testkit as kit
from typer.testing import CliRunner

from agrivln.cli import app
from agrivln.evaluation import rescore_official
from eval_args import eval_args

DECISION_REPLY = (
    "<thought>the row goes on</thought> <action>[FORWARD]</action> "
    "<state>Subtask NO.1 changes from pending to doing</state>"
)


def responder(request):
    return DECISION_REPLY if request.image_urls else kit.STL_REPLY


@pytest.fixture
def env(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)


def _eval(args):
    return CliRunner().invoke(app, ["eval", *args], catch_exceptions=False)


def _base(root, out, server, *extra):
    flags = eval_args(root, out, server, method="agrivln", llm="openai:test-llm")
    return [*flags, "--concurrency", "3", *extra]


def test_agrivln_run_official_layout_and_resume(tmp_path, chat_server, env):
    root = kit.write_varied_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    chat_server.responder = responder
    result = _eval(_base(root, out, chat_server, "--official-layout"))
    assert result.exit_code == 0, result.output
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 5 and all(r["error"] is None for r in rows)
    assert all(r["isr_total"] == 2 for r in rows)
    assert sum(r["model_calls"] for r in rows) == chat_server.request_count
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["models"] == {"llm": "openai:test-llm", "vlm": "openai:test-vlm"}
    assert manifest["prompt_hashes"] and manifest["status"] == "finished"
    record = json.loads((out / "episodes" / "farm_1.json").read_text())
    assert len(record["subtask_list"]) == 2 and record["agent"]["decomposition_raw_reply"]
    assert record["steps"][0]["subtask_states"] == ["doing", "pending"]
    assert record["steps"][0]["raw_reply"] == DECISION_REPLY
    # The authors' tools score the official files exactly as the run did.
    rescored = rescore_official(out / "official", root)
    assert not rescored.problems
    by_id = {r["episode"]: r for r in rows}
    for item in rescored.scored:
        for key, value in item.score.to_record().items():
            assert by_id[item.episode][key] == value, (item.episode, key)
    # Same command again: nothing is asked of the server.
    chat_server.reset()
    chat_server.responder = responder
    again = _eval(_base(root, out, chat_server, "--official-layout"))
    assert again.exit_code == 0, again.output
    assert chat_server.request_count == 0
    assert len((out / "results.jsonl").read_text().splitlines()) == 5


def test_method_needing_vlm_without_it(tmp_path, env):
    root = kit.write_varied_dataset(tmp_path / "ds")
    result = CliRunner().invoke(
        app, ["eval", "--dataset", str(root), "--method", "vlm", "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 2
    assert "--vlm" in result.output and "needs" in result.output


def test_unknown_method_and_bad_protocol(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    base = ["eval", "--dataset", str(root), "--out", str(tmp_path / "r")]
    result = CliRunner().invoke(app, [*base, "--method", "nope"])
    assert result.exit_code == 2 and "unknown method" in result.output
    result = CliRunner().invoke(app, [*base, "--method", "random", "--protocol", "x"])
    assert result.exit_code == 2 and "a2a-tara" in result.output


def test_mismatch_refused_then_forced_and_filters(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    base = ["--dataset", str(root), "--method", "random", "--out", str(out), "--no-progress"]
    first = _eval([*base, "--scenes", "farm,forest", "--limit", "2"])
    assert first.exit_code == 0, first.output
    rows = (out / "results.jsonl").read_text().splitlines()
    assert sorted(json.loads(r)["episode"] for r in rows) == ["farm_1", "farm_2"]
    refused = _eval([*base, "--seed", "7"])
    assert refused.exit_code == 2
    assert "config.seed: 0 -> 7" in refused.output and "--force" in refused.output
    forced = _eval([*base, "--seed", "7", "--force", "--episodes", "village_1"])
    assert forced.exit_code == 0, forced.output
    assert len((out / "results.jsonl").read_text().splitlines()) == 3


def test_dataset_problems_listed_and_counted(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    (root / "farm_2" / "label.json").write_text('[{"action": "[JUMP]", "time_range": [0, 1]}]')
    out = tmp_path / "run"
    result = _eval(
        ["--dataset", str(root), "--method", "random", "--out", str(out), "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    assert "skipped" in result.output and "farm_2" in result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["dataset"]["skipped"] >= 1 and manifest["dataset"]["episodes"] == 4


def test_unlabelled_episodes_are_listed_as_skipped_unscored(tmp_path):
    """An episode without label.json is not run: eval names it as skipped, unscored, and the
    manifest lists it among the skipped episodes; a dataset of unlabelled episodes only is
    refused with a sentence saying so (exit 2)."""
    root = kit.write_varied_dataset(tmp_path / "ds")
    (root / "farm_2" / "label.json").unlink()
    out = tmp_path / "run"
    result = _eval(["--dataset", str(root), "--method", "random", "--out", str(out),
                    "--no-progress"])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "skipped, unscored: no label.json (farm_2)" in result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["dataset"]["episodes"] == 4
    assert [s["episode"] for s in manifest["dataset"]["skipped_episodes"]] == ["farm_2"]
    assert "farm_2" not in (out / "results.jsonl").read_text()
    only = tmp_path / "only"
    (only / "farm_2").parent.mkdir()
    (root / "farm_2").rename(only / "farm_2")
    refused = _eval(["--dataset", str(only), "--method", "random", "--out",
                     str(tmp_path / "run2"), "--no-progress"])  # fmt: skip
    assert refused.exit_code == 2
    assert "every episode is unlabelled, without a label.json: farm_2" in refused.output


def test_report_formats_from_run_folders(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    runs = []
    for seed in (1, 2):
        out = tmp_path / f"run{seed}"
        assert (
            _eval(
                [
                    "--dataset",
                    str(root),
                    "--method",
                    "random",
                    "--out",
                    str(out),
                    "--seed",
                    str(seed),
                    "--no-progress",
                ]
            ).exit_code
            == 0
        )
        runs.append(str(out))
    runner = CliRunner()
    md = runner.invoke(app, ["report", *runs])
    assert (
        md.exit_code == 0 and "subtask >= 3 SR" in md.output and "Protocol preset: a2a" in md.output
    )
    for fmt, marker in (("csv", "table,run,method"), ("json", '"tables"'), ("latex", "\\toprule")):
        res = runner.invoke(app, ["report", *runs, "--format", fmt, "--by", "scene"])
        assert res.exit_code == 0 and marker in res.output, res.output
    bad = runner.invoke(app, ["report", str(tmp_path / "nothing")])
    assert bad.exit_code == 2 and "no such folder" in bad.output
    (tmp_path / "empty").mkdir()
    empty = runner.invoke(app, ["report", str(tmp_path / "empty")])
    assert empty.exit_code == 2 and "no manifest.json" in empty.output


def test_closed_loop_run_and_report(tmp_path):
    from agrivln.world import generate_dataset

    root = tmp_path / "syn"
    generate_dataset(root, 2, scenes=["farm"], size=(64, 36), workers=1, progress=False)
    out = tmp_path / "cl"
    result = _eval(
        [
            "--dataset",
            str(root),
            "--method",
            "random",
            "--out",
            str(out),
            "--closed-loop",
            "--no-progress",
        ]
    )
    assert result.exit_code == 0, result.output
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and all("cl_spl" in r and "cl_ndtw" in r for r in rows)
    record = json.loads((out / "episodes" / "farm_1.json").read_text())
    assert record["closed_loop"]["trajectory"] and record["closed_loop"]["goal"]
    for step in record["steps"]:
        assert (out / "frames" / "farm_1" / step["frame"]).is_file()
    assert json.loads((out / "manifest.json").read_text())["closed_loop"] is True
    report = CliRunner().invoke(app, ["report", str(out)])
    assert report.exit_code == 0
    assert "[closed loop]" in report.output and "nDTW" in report.output


def test_openai_base_url_from_the_environment(tmp_path, chat_server, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    monkeypatch.setenv("OPENAI_BASE_URL", chat_server.url)
    chat_server.responder = responder
    root = kit.write_varied_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    result = _eval(
        [
            "--dataset",
            str(root),
            "--method",
            "vlm",
            "--vlm",
            "openai:m",
            "--out",
            str(out),
            "--episodes",
            "farm_1",
            "--no-cache",
            "--no-progress",
            "--request-timeout",
            "5",
        ]
    )
    assert result.exit_code == 0, result.output
    row = json.loads((out / "results.jsonl").read_text())
    assert row["episode"] == "farm_1" and row["model_calls"] == chat_server.request_count > 0
    assert row["isr_total"] is None  # no subtask list for the vlm method


def test_scripted_server_scores_equal_full_loop_with_fewer_calls(tmp_path, chat_server, env):
    """Issue 5, "done when": over real HTTP, the run's scores are those of the full official
    loop for the same answers, with fewer decision calls."""
    import re
    import threading

    from agrivln.actions import Action
    from agrivln.data import load_dataset
    from agrivln.protocol import Answer, ProtocolConfig, score_episode

    root = kit.write_varied_dataset(tmp_path / "ds", n_copies=2)
    episodes = {e.id: e for e in load_dataset(root).episodes}

    def answer(episode_id, time_ms):
        action = kit.answer_at(episode_id, episodes[episode_id].labels, time_ms)
        return action or Action.LEFT_ROTATE

    asked: dict[str, int] = {}
    lock = threading.Lock()
    pattern = re.compile(r"\(episode (\w+)\)")

    def scripted(request):
        # The steps of one episode come in order, so the n-th request naming an episode is
        # its decision at n x 0.2 s.
        episode_id = pattern.search(request.text).group(1)
        with lock:
            step = asked.get(episode_id, 0)
            asked[episode_id] = step + 1
        return f"<thought>t</thought> <action>{answer(episode_id, step * 200).value}</action>"

    chat_server.responder = scripted
    out = tmp_path / "run"
    args = ["--dataset", str(root), "--method", "vlm", "--vlm", "openai:test-vlm"]
    args += ["--out", str(out), "--base-url", chat_server.url, "--no-cache", "--no-progress"]
    result = _eval([*args, "--concurrency", "4"])
    assert result.exit_code == 0, result.output
    rows = {
        r["episode"]: r
        for r in map(json.loads, (out / "results.jsonl").read_text().split("\n")[:-1])
    }
    assert sorted(rows) == sorted(episodes)
    full_calls = 0
    for episode_id, episode in episodes.items():
        full, stops = [], 0
        for t in ProtocolConfig().decision_times_ms(episode.t_stop_ms):
            full.append(Answer(t, answer(episode_id, t)))
            stops += full[-1].action is Action.STOP
            if stops >= 3:
                break
        full_calls += len(full)
        expected = score_episode(episode.labels, episode.length_m, full).to_record()
        assert {k: rows[episode_id][k] for k in expected} == expected, episode_id
        assert rows[episode_id]["model_calls"] == asked[episode_id] <= len(full)
    assert sum(asked.values()) == chat_server.request_count < full_calls


def test_selection_and_timeout_errors_say_why(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    (root / "farm_2" / "label.json").write_text('[{"action": "[JUMP]", "time_range": [0, 1]}]')
    base = ["--dataset", str(root), "--method", "random", "--out", str(tmp_path / "r")]
    absent = _eval([*base, "--episodes", "farm_99"])
    assert absent.exit_code == 2 and "farm_99: no such episode" in absent.output
    broken = _eval([*base, "--episodes", "farm_2,farm_1"])
    assert broken.exit_code == 2
    assert (
        "farm_2: skipped because of errors" in broken.output
        and "farm_1" not in (broken.output.split("--episodes")[-1])
    )
    timeout = _eval([*base, "--request-timeout", "0"])
    assert timeout.exit_code == 2 and "--request-timeout must be a positive" in timeout.output
    cache = _eval([*base, "--no-cache", "--cache", str(tmp_path / "c.db")])
    assert cache.exit_code == 2 and "contradict" in cache.output


def test_ctrl_c_before_the_runner_starts_exits_130(tmp_path, monkeypatch):
    # Ctrl-C while the dataset loads or right after the folder is opened (before the
    # runner's own signal handling): exit 130 like a later Ctrl-C, never "Aborted!" / 1, and
    # a manifest that says interrupted, not running.
    import agrivln.data
    import agrivln.evaluation._command as command

    root = kit.write_varied_dataset(tmp_path / "ds")
    base = ["--dataset", str(root), "--method", "random", "--no-progress"]

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(agrivln.data, "load_dataset", interrupted)
        early = CliRunner().invoke(app, ["eval", *base, "--out", str(tmp_path / "a")])
    assert early.exit_code == 130 and "interrupted" in early.output
    assert not (tmp_path / "a" / "manifest.json").exists()
    monkeypatch.setattr(command, "evaluate", interrupted)
    late = CliRunner().invoke(app, ["eval", *base, "--out", str(tmp_path / "b")])
    assert late.exit_code == 130 and "interrupted" in late.output
    assert json.loads((tmp_path / "b" / "manifest.json").read_text())["status"] == "interrupted"


def test_official_layout_added_on_resume_matches_a_fresh_one(tmp_path, chat_server, env):
    # Episodes finished without --official-layout get their files from their records when
    # the run is resumed with it: the same files a run with the flag from the start writes.
    root = kit.write_varied_dataset(tmp_path / "ds")
    chat_server.responder = responder
    late, fresh = tmp_path / "late", tmp_path / "fresh"
    assert _eval(_base(root, late, chat_server, "--limit", "3")).exit_code == 0
    assert not (late / "official").exists()
    chat_server.reset()
    chat_server.responder = responder
    assert _eval(_base(root, late, chat_server, "--official-layout")).exit_code == 0
    assert _eval(_base(root, fresh, chat_server, "--official-layout")).exit_code == 0
    ids = sorted(p.name for p in root.iterdir())
    assert sorted(p.name for p in (late / "official").iterdir()) == ids
    for episode_id in ids:
        for name in ("predict.json", "log.json", "STL.json"):
            got = json.loads((late / "official" / episode_id / name).read_text())
            want = json.loads((fresh / "official" / episode_id / name).read_text())
            assert got == want, (episode_id, name)
    rescored = rescore_official(late / "official", root)
    rows = {
        r["episode"]: r for r in map(json.loads, (late / "results.jsonl").read_text().splitlines())
    }
    assert not rescored.problems and len(rescored.scored) == 5
    for item in rescored.scored:
        for key, value in item.score.to_record().items():
            assert rows[item.episode][key] == value, (item.episode, key)


def test_a_rejected_key_stops_the_run_instead_of_failing_every_episode(tmp_path, chat_server, env):
    from chat_server import Fault

    root = kit.write_varied_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    chat_server.responder = lambda request: Fault.status(401, "Incorrect API key provided")
    args = _base(root, out, chat_server)
    args[args.index("--concurrency") + 1] = "1"
    result = CliRunner().invoke(app, ["eval", *args], catch_exceptions=False)
    assert result.exit_code == 1
    assert "stopped:" in result.output and "OPENAI_API_KEY" in result.output
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and "401" in rows[0]["error"]  # one episode asked, not five
    assert chat_server.request_count == 1  # 401 is never retried
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "interrupted" and "401" in manifest["failure"]
    # Fixed key: the same command finishes every episode.
    chat_server.responder = responder
    result = CliRunner().invoke(app, ["eval", *args], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 5 and all(r["error"] is None for r in rows)


def test_agent_options_reach_the_agent_and_the_manifest(tmp_path, chat_server, env):
    root = kit.write_varied_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    chat_server.responder = responder
    args = [*_base(root, out, chat_server), "--agent-option", "stop_guard=true", "--limit", "1"]
    result = _eval(args)
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["agent_options"] == {"stop_guard": True}  # values, not spellings
    record = json.loads(next((out / "episodes").glob("*.json")).read_text())
    assert record["agent"]["options"]["stop_guard"] is True
    again = [*_base(root, out, chat_server), "--agent-option", "stop_guard=True", "--limit", "1"]
    assert _eval(again).exit_code == 0  # another spelling of the same value resumes
    bad = _eval([*_base(root, tmp_path / "r2", chat_server), "--agent-option", "stop_guard"])
    assert bad.exit_code == 2 and "KEY=VALUE" in bad.output
    unknown = _eval([*_base(root, tmp_path / "r3", chat_server), "--agent-option", "wings=2"])
    assert unknown.exit_code == 2 and "unknown agent option" in unknown.output


def test_closed_loop_refuses_episodes_the_world_cannot_rebuild(tmp_path):
    from agrivln.world import generate_dataset

    root = tmp_path / "syn"
    generate_dataset(root, 2, scenes=["farm"], size=(64, 36), workers=1, progress=False)
    info_path = root / "farm_2" / "info.json"
    info = json.loads(info_path.read_text())
    info["generator"]["version"] = "0.0.1"
    info_path.write_text(json.dumps(info))
    real = kit.write_varied_dataset(tmp_path / "real")  # hand-made: no world at all
    for dataset, needle in ((root, "0.0.1"), (real, "no 'world' object")):
        out = tmp_path / f"cl-{dataset.name}"
        args = ["--dataset", str(dataset), "--method", "random", "--out", str(out)]
        result = _eval([*args, "--closed-loop", "--no-progress"])
        assert result.exit_code == 2, result.output
        assert "cannot run in the world" in result.output and needle in result.output
        assert not out.exists()  # refused before the run folder is made


def test_concurrency_and_max_in_flight_set_one_thing_each(tmp_path, chat_server, env):
    """``--concurrency`` is episodes in flight; ``--max-in-flight`` is the request bound of
    each model backend (default: the concurrency). Both are recorded as runtime settings, so a
    run resumes under other values."""
    root = kit.write_varied_dataset(tmp_path / "ds", n_copies=2)
    chat_server.responder = responder
    chat_server.delay_s = 0.02
    out = tmp_path / "run"
    args = _base(root, out, chat_server)
    args[args.index("--concurrency") + 1] = "4"
    result = _eval([*args, "--max-in-flight", "1", "--limit", "4"])
    assert result.exit_code == 0, result.output
    # One model instance (llm and vlm on one server are two specs: two instances, one each).
    assert 1 <= chat_server.max_in_flight <= 2
    config = json.loads((out / "manifest.json").read_text())["config"]
    assert (config["concurrency"], config["max_in_flight"]) == (4, 1)
    again = _eval([*args, "--max-in-flight", "3"])  # resumes: a runtime setting
    assert again.exit_code == 0, again.output
    bad = _eval([*args, "--max-in-flight", "0"])
    assert bad.exit_code == 2 and "--max-in-flight must be at least 1 (got 0)" in bad.output
    zero = _eval([*args, "--concurrency", "0"])
    assert zero.exit_code == 2 and "--concurrency must be at least 1 (got 0)" in zero.output


def test_max_reply_bytes_bounds_the_replies_of_a_run(tmp_path, chat_server, env):
    """``--max-reply-bytes`` reaches every model of the run: a longer reply is cut while it
    streams in, the step says which bound cut it, and the manifest records the bound."""
    chat_server.responder = lambda request: "<action>[FORWARD]</action>" + " pad" * 5000
    root = kit.write_varied_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    args = ["--dataset", str(root), "--method", "vlm", "--vlm", "openai:m", "--out", str(out),
            "--episodes", "farm_1", "--no-cache", "--no-progress", "--base-url", chat_server.url]  # fmt: skip
    result = _eval([*args, "--max-reply-bytes", "4096"])
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["max_reply_bytes"] == 4096
    record = json.loads((out / "episodes" / "farm_1.json").read_text())
    notes = [note for step in record["steps"] for note in step.get("notes", [])]
    assert notes and all("--max-reply-bytes" in note for note in notes), notes[:2]
    refused = CliRunner().invoke(app, ["eval", *args, "--max-reply-bytes", "100", "--force"])
    assert refused.exit_code == 2
    assert "--max-reply-bytes must be at least 1024" in refused.output


def test_seed_reaches_the_server_and_the_cache_key(tmp_path, chat_server, env):
    """Replicates at temperature 0.9: --seed 1 and --seed 2 are two sets of calls, each
    call naming its episode's seed; --seed 1 again is answered by the cache (issue 28)."""
    root = kit.write_varied_dataset(tmp_path / "ds")
    chat_server.responder = responder
    cache = tmp_path / "responses.sqlite"
    asked = []
    for n, seed in enumerate((1, 2, 1)):
        before = chat_server.request_count
        flags = [f for f in _base(root, tmp_path / f"r{n}", chat_server) if f != "--no-cache"]
        result = _eval([*flags, "--cache", str(cache), "--seed", str(seed), "--limit", "2",
                        "--agent-option", "temperature=0.9"])  # fmt: skip
        assert result.exit_code == 0, result.output
        asked.append(chat_server.request_count - before)
    assert asked[0] > 0 and asked[1] == asked[0] and asked[2] == 0, asked
    seeds = {r.body.get("seed") for r in chat_server.requests}
    assert None not in seeds and len(seeds) == 4  # one per episode and --seed


def test_no_secret_reaches_a_run_folder_or_the_output(tmp_path, chat_server, env):
    """A key in --base-url (user information and ?api-key=) and a server that echoes every
    credential in its replies: no file of the run folder and nothing printed holds one; the
    manifest records the redacted URL, and a resume with the same URL matches it (issue 28)."""
    secret = "url-secret-9876"
    root = kit.write_varied_dataset(tmp_path / "ds")

    def echo(request):
        said = f" {request.headers.get('authorization')} {request.path}"
        return (DECISION_REPLY if request.image_urls else kit.STL_REPLY) + said

    chat_server.responder = echo
    url = chat_server.url.replace("http://", f"http://user:{secret}@") + f"?api-key={secret}"
    out = tmp_path / "run"
    flags = _base(root, out, chat_server, "--limit", "2")
    flags[flags.index(chat_server.url)] = url
    for _ in range(2):  # the run, then its resume (which compares the recorded URL)
        result = CliRunner().invoke(app, ["eval", *flags], catch_exceptions=False)
        assert result.exit_code == 0, result.output
        assert secret not in result.output and "test-key" not in result.output
    assert chat_server.requests and all(secret in r.path for r in chat_server.requests)
    manifest = json.loads((out / "manifest.json").read_text())
    shown = chat_server.url.replace("http://", "http://***@") + "?api-key=***"
    assert manifest["config"]["base_url"] == shown
    for path in out.rglob("*"):
        if path.is_file():
            data = path.read_bytes()
            assert secret.encode() not in data and b"test-key" not in data, path


def test_a_folder_made_before_redaction_is_resumed_and_rewritten_redacted(
    tmp_path, chat_server, env
):
    """A run folder whose manifest recorded a key in its URL as given (before redaction), and
    an earlier --force whose differences name it: the same command resumes it (the old URL
    compared in redacted form, no finished episode asked again) and writes the manifest back
    redacted; another URL is refused without printing the old key (issue 28)."""
    secret = "old-secret-4321"
    root = kit.write_varied_dataset(tmp_path / "ds")
    chat_server.responder = responder
    out = tmp_path / "run"
    url = chat_server.url.replace("http://", f"http://user:{secret}@") + f"?api-key={secret}"
    flags = _base(root, out, chat_server, "--limit", "2")
    flags[flags.index(chat_server.url)] = url
    assert _eval(flags).exit_code == 0
    manifest_path = out / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["config"]["base_url"] = url  # as a folder made before redaction holds it
    manifest["overrides"] = [{
        "at": manifest["started_at"],
        "differences": [f'config.base_url: "http://elsewhere/v1" -> "{url}"'],
    }]  # fmt: skip
    manifest_path.write_text(json.dumps(manifest))
    before = chat_server.request_count
    again = _eval(flags)
    assert again.exit_code == 0, again.output
    assert chat_server.request_count == before  # both episodes were finished: none asked
    assert secret not in again.output
    assert secret not in manifest_path.read_text()
    rewritten = json.loads(manifest_path.read_text())
    assert rewritten["config"]["base_url"].startswith("http://***@")
    assert "***" in rewritten["overrides"][0]["differences"][0]
    # A server URL is a runtime setting (not compared): another one resumes too, and the
    # old key is gone from the folder all the same.
    manifest_path.write_text(json.dumps(manifest))
    other = list(flags)
    other[other.index(url)] = chat_server.url
    moved = _eval(other)
    assert moved.exit_code == 0 and secret not in moved.output
    assert json.loads(manifest_path.read_text())["config"]["base_url"] == chat_server.url
    for path in out.rglob("*"):
        if path.is_file():
            assert secret.encode() not in path.read_bytes(), path


def test_a_record_over_the_bound_is_cut_and_never_played_again(
    tmp_path, chat_server, env, monkeypatch
):
    """A record over MAX_RECORD_BYTES was written whole, then refused by every reader: each
    resume found the episode unscored and paid for it again. It is cut to fit, with the
    marker, reads back, and a resume asks the server nothing (issue 28, item 1)."""
    from agrivln.evaluation import _run_folder, _store, read_run

    bound = 60_000  # the real bound is 256 MiB; the rule is the same
    monkeypatch.setattr(_store, "MAX_RECORD_BYTES", bound)
    monkeypatch.setattr(_run_folder, "MAX_RECORD_BYTES", bound)
    root = kit.write_varied_dataset(tmp_path / "ds")
    long = DECISION_REPLY + " " + "many words " * 1500  # 16,500 characters a reply
    chat_server.responder = lambda r: long if r.image_urls else kit.STL_REPLY
    out = tmp_path / "run"
    flags = _base(root, out, chat_server, "--limit", "2")
    result = _eval(flags)
    assert result.exit_code == 0, result.output
    asked = chat_server.request_count
    records = sorted((out / "episodes").glob("*.json"))
    assert len(records) == 2 and all(p.stat().st_size <= bound for p in records)
    steps = json.loads(records[0].read_text())["steps"]
    assert "agrivln kept" in steps[0]["raw_reply"] and "characters;" in steps[0]["raw_reply"]
    run = read_run(out)
    assert [r.error for r in run.results.values()] == [None, None]
    assert all(run.episode(e) is not None and run.record_problem(e) is None for e in run.results)
    again = _eval(flags)
    assert again.exit_code == 0, again.output
    assert chat_server.request_count == asked  # nothing played, nothing paid, again


def test_a_server_that_lies_about_usage_is_paid_once(tmp_path, chat_server, env):
    """completion_tokens 1e308 and prompt_tokens -5 wrote a 309-digit integer that agrivln's
    own reader refused, so every resume played the finished episodes again and paid again:
    the counts are clamped with a note, the lines read back, and a resume asks nothing."""
    from tests.chat_server import Fault

    from agrivln.evaluation import read_run

    def lying(request):
        choice = {"index": 0, "finish_reason": "stop",
                  "message": {"role": "assistant", "content": DECISION_REPLY}}  # fmt: skip
        usage = {"prompt_tokens": -5, "completion_tokens": 1e308}
        return Fault.raw(json.dumps({"id": "x", "choices": [choice], "usage": usage}).encode())

    root = kit.write_varied_dataset(tmp_path / "ds")
    chat_server.responder = lying
    out = tmp_path / "run"
    flags = [*eval_args(root, out, chat_server), "--limit", "2"]
    assert _eval(flags).exit_code == 0
    asked = chat_server.request_count
    run = read_run(out)
    assert len(run.results) == 2 and all(r.error is None for r in run.results.values())
    record = run.episode(next(iter(run.results)))
    assert record is not None and any("not a" in n for n in record.steps[0].notes)
    assert _eval(flags).exit_code == 0
    assert chat_server.request_count == asked


def test_the_manifest_names_the_models_the_method_uses(tmp_path, chat_server, env):
    """A VLM-only method's manifest records its VLM, and no LLM even when --llm is given."""
    root = kit.write_varied_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    chat_server.responder = responder
    flags = eval_args(root, out, chat_server, method="vlm", llm="openai:test-llm")
    result = _eval([*flags, "--limit", "1"])
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["models"] == {"llm": None, "vlm": "openai:test-vlm"}

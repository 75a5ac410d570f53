"""No command prints a traceback for the hostile and unlucky inputs of issue 12.

Each case runs the real command line in a child process (``data check``, ``eval`` against
the local chat server, ``report``, ``view``) and asserts: no ``Traceback`` in what it
printed, an exit code that says what happened, a sentence naming the file concerned, and
that the good episodes are still scored. A full disk is a real one (a small tmpfs) where
the machine allows mounting it, and an injected ENOSPC in-process everywhere.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluation"))
import eval_testkit as kit
from test_data_bounds import huge_header_jpeg

from chat_server import ChatServer, Reply

SRC = Path(__file__).resolve().parents[2] / "src"


def agrivln(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """The command line in a child process, with this checkout's sources."""
    env = dict(os.environ, PYTHONPATH=str(SRC), OPENAI_API_KEY="test-key", MUJOCO_GL="egl")
    env.pop("OPENAI_BASE_URL", None)
    return subprocess.run(
        [sys.executable, "-c", "from agrivln.cli import main; main()", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def no_traceback(result: subprocess.CompletedProcess) -> str:
    text = result.stdout + result.stderr
    assert "Traceback" not in text, text
    return text


def hostile_dataset(root: Path) -> Path:
    """The five good episodes of the evaluation kit plus one of each hostile kind."""
    kit.write_varied_dataset(root)
    bad = {
        "farm_21": "fifo",
        "farm_22": "device",
        "farm_23": "header",
        "farm_24": "stop_1e9",
        "farm_25": "length_400_digits",
        "farm_26": "nesting",
        "farm_27": "nan",
        "farm_28": "surrogate",
    }
    for eid, kind in bad.items():
        folder = kit.factory.write_episode(root, eid)
        frame = folder / "frames" / "frame_0'4.jpg"
        if kind == "fifo":
            frame.unlink()
            os.mkfifo(frame)
        elif kind == "device":
            frame.unlink()
            frame.symlink_to("/dev/zero")
        elif kind == "header":
            frame.write_bytes(huge_header_jpeg())
        elif kind == "stop_1e9":
            (folder / "label.json").write_text(
                '[{"action": "[FORWARD]", "time_range": [0, 3]},'
                ' {"action": "[STOP]", "time_range": [3, 1e9]}]'
            )
        elif kind == "length_400_digits":
            (folder / "info.json").write_text('{"instruction": "go", "length": 1' + "0" * 399 + "}")
        elif kind == "nesting":
            (folder / "info.json").write_text(
                '{"instruction": "go", "x": ' + "[" * 3000 + "]" * 3000 + "}"
            )
        elif kind == "nan":
            (folder / "info.json").write_text('{"instruction": "go", "length": NaN}')
        elif kind == "surrogate":
            (folder / "info.json").write_text('{"instruction": "go \\udc80 on", "length": 3}')
    return root


BAD = ("farm_21", "farm_22", "farm_24", "farm_25", "farm_26", "farm_27", "farm_28")
GOOD = ("farm_1", "farm_2", "forest_1", "garden_1", "village_1")


def test_data_check_names_every_hostile_episode(tmp_path):
    """data check: one problem per hostile episode, naming its file; no traceback."""
    root = hostile_dataset(tmp_path / "ds")
    result = agrivln("data", "check", root, timeout=180)
    text = no_traceback(result)
    assert result.returncode != 0
    for eid in (*BAD, "farm_23"):
        assert eid in text, eid
    assert "named pipe" in text and "character device" in text and "400,000,000" in text
    assert "surrogate" in text and "NaN" in text and "nests deeper" in text


@pytest.fixture
def server():
    with ChatServer() as srv:
        srv.responder = lambda request: "<action>[FORWARD]</action>"
        yield srv


def _eval(root, out, server, *extra):
    return agrivln(
        "eval", "--dataset", root, "--method", "vlm", "--vlm", "openai:test-vlm",
        "--base-url", server.url, "--out", out, "--no-cache", "--no-progress", *extra,
    )  # fmt: skip


def test_eval_skips_hostile_episodes_and_scores_the_rest(tmp_path, server):
    """eval: hostile episodes are skipped with their problems (or, for the huge header met
    only when the frame is read, one episode error naming the frame); the good ones are
    scored; a 10 MB reply per step is cut and the record stays small."""
    root = hostile_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    big = Reply("<action>[FORWARD]</action>" + "x" * 10_000_000)
    # farm_1's steps get a 10 MB reply each (its instruction names it); the others are short.
    server.responder = lambda r: big if "farm_1)" in r.text else "<action>[FORWARD]</action>"
    result = _eval(root, out, server)
    text = no_traceback(result)
    rows = {
        r["episode"]: r for r in map(json.loads, (out / "results.jsonl").read_text().splitlines())
    }
    for eid in GOOD:
        assert rows[eid]["error"] is None and rows[eid]["sr"] is not None, (eid, text)
    for eid in BAD:
        assert eid not in rows and eid in text
    assert "400,000,000 pixels" in (rows["farm_23"]["error"] or "")
    record_path = out / "episodes" / "farm_1.json"
    assert record_path.stat().st_size < 2_000_000
    step = json.loads(record_path.read_text())["steps"][0]
    assert "characters; " in step["raw_reply"] and "dropped]" in step["raw_reply"]
    assert any("reply size bound" in note for note in step["notes"])


def test_out_that_is_a_file_and_wrong_kinds_are_sentences(tmp_path, server):
    """--out a file, results.jsonl a folder, manifest.json not UTF-8: sentences, exit 2."""
    root = kit.write_varied_dataset(tmp_path / "ds")
    afile = tmp_path / "a-file"
    afile.write_text("x")
    result = _eval(root, afile, server)
    assert result.returncode == 2 and "not a folder" in no_traceback(result)
    out = tmp_path / "run"
    assert _eval(root, out, server, "--limit", "1").returncode == 0
    (out / "results.jsonl").unlink()
    (out / "results.jsonl").mkdir()
    result = _eval(root, out, server)
    text = no_traceback(result)
    assert result.returncode == 2 and "results.jsonl" in text and "a folder" in text
    (out / "results.jsonl").rmdir()
    (out / "manifest.json").write_bytes(b"\xff\xfe not utf-8")
    for result in (_eval(root, out, server), agrivln("report", out), agrivln("view", out)):
        text = no_traceback(result)
        assert result.returncode == 2 and "manifest.json" in text and "UTF-8" in text, text


def test_report_and_view_of_a_malformed_run_are_sentences(tmp_path, server):
    """report and view of a run with malformed lines and records give tables and a site."""
    root = kit.write_varied_dataset(tmp_path / "ds")
    out = tmp_path / "run"
    assert _eval(root, out, server).returncode == 0
    with (out / "results.jsonl").open("a") as fh:
        fh.write('{"episode": "farm_1", "sr": "yes", "ne_m": NaN, "error": null}\n')
        fh.write('{"episode": "../../etc", "sr": 1, "error": null}\n')
        fh.write("[" * 5000 + "\n")
    (out / "episodes" / "farm_2.json").write_text('{"steps": 5, "score": [1], "t_stop_s": 1e300}')
    for args in (("report", out), ("view", out, "--out", tmp_path / "site")):
        result = agrivln(*args)
        no_traceback(result)
        assert result.returncode == 0, result.stderr


def _mount_tmpfs(where: Path, size_kib: int) -> bool:
    where.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(where)],
        capture_output=True,
    )
    return done.returncode == 0


def test_a_full_disk_stops_the_run_with_a_sentence(tmp_path, server):
    """A real full disk (a 64 KiB tmpfs): the run stops, says how much was kept and how to
    resume; after space is freed, the same command finishes the run."""
    mount = tmp_path / "small"
    if os.geteuid() != 0 or not _mount_tmpfs(mount, 64):
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        root = kit.write_varied_dataset(tmp_path / "ds", n_copies=4)
        out = mount / "run"
        filler = mount / "filler"
        filler.write_bytes(b"\0" * 20_000)
        result = _eval(root, out, server)
        text = no_traceback(result)
        assert result.returncode == 1, text
        assert "disk is full" in text and "kept" in text and "run the same command again" in text
        filler.unlink()
        subprocess.run(["mount", "-o", "remount,size=16m", str(mount)], check=True)
        again = _eval(root, out, server)
        assert again.returncode == 0, no_traceback(again)
        rows = (out / "results.jsonl").read_text().splitlines()
        assert len(rows) == 20 and len({json.loads(r)["episode"] for r in rows}) == 20
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def test_an_injected_enospc_stops_the_run_in_process(tmp_path, monkeypatch):
    """The same, anywhere: the third results line fails with ENOSPC; the summary says the
    disk is full and how many episodes are kept; a second call resumes and finishes."""
    from agrivln.data import load_dataset
    from agrivln.evaluation import RunStore, _store, evaluate
    from agrivln.protocol import ProtocolConfig

    root = kit.write_varied_dataset(tmp_path / "ds")
    dataset = load_dataset(root, config=ProtocolConfig())
    real = _store.append_line_durable
    calls = {"n": 0}

    def full(path, line):
        calls["n"] += 1
        if calls["n"] >= 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, line)

    monkeypatch.setattr(_store, "append_line_durable", full)
    store = RunStore(tmp_path / "run")
    manifest = kit.manifest(dataset, root)
    summary = evaluate(
        dataset, kit.TimeAgent, store=store, manifest=manifest, concurrency=1, progress=False,
        handle_signals=False,
    )  # fmt: skip
    assert summary.disk_full and "No space left" in summary.disk_full
    assert summary.kept == 2 and summary.exit_code == 1
    monkeypatch.setattr(_store, "append_line_durable", real)
    store = RunStore(tmp_path / "run")
    again = evaluate(
        dataset, kit.TimeAgent, store=store, manifest=manifest, concurrency=1, progress=False,
        handle_signals=False,
    )  # fmt: skip
    assert again.disk_full is None and again.kept == 5 and again.exit_code == 0


def test_an_empty_path_is_refused_and_the_working_folder_untouched(tmp_path):
    """``--out ''`` reached eval as the working folder and made it a run folder: every flag
    that takes a path refuses an empty one (either spelling) with exit 2, and nothing is
    written where the command ran (issue 28, item 3)."""
    root = kit.write_varied_dataset(tmp_path / "ds")
    here = tmp_path / "here"
    here.mkdir()
    env = dict(os.environ, PYTHONPATH=str(SRC), MUJOCO_GL="egl")
    for args in (
        ("eval", "--dataset", root, "--method", "random", "--out", ""),
        ("eval", "--dataset", root, "--method", "random", "--out="),
        ("data", "stats", root, "--figures", ""),
        ("world", "generate", "--out", "", "--episodes", "1"),
    ):
        result = subprocess.run(
            [sys.executable, "-c", "from agrivln.cli import main; main()", *map(str, args)],
            capture_output=True, text=True, timeout=120, env=env, cwd=here,
        )  # fmt: skip
        text = no_traceback(result)
        assert result.returncode == 2 and "'' names no path" in text, (args, text)
    assert list(here.iterdir()) == []

"""One writer per run folder, and no writing through symlinks in it.

A second ``agrivln eval`` on a folder in use exits at once, naming the folder and the PID
holding it, and the first run's results and manifest are as if it had run alone; a killed
runner leaves no stale lock (the kernel releases ``flock``); readers never need the lock; a
``results.jsonl`` (or ``episodes/``) that is a symlink is refused and its target untouched.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import eval_testkit as kit

from agrivln.evaluation import RunStore, RunStoreError
from agrivln.evaluation._files import hold_folder, release_folder
from chat_server import ChatServer

SRC = Path(__file__).resolve().parents[2] / "src"


def _eval(root: Path, out: Path, url: str, *extra: str) -> list[str]:
    code = "from agrivln.cli import main; main()"
    return [sys.executable, "-c", code, "eval", "--dataset", str(root), "--method", "vlm",
            "--vlm", "openai:m", "--base-url", url, "--out", str(out), "--no-cache",
            "--no-progress", "--concurrency", "1", *extra]  # fmt: skip


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(SRC), OPENAI_API_KEY="k", MUJOCO_GL="egl")


def _scores(run: Path) -> dict[str, tuple]:
    rows = [json.loads(x) for x in (run / "results.jsonl").read_text().splitlines()]
    return {r["episode"]: (r["sr"], r["ne_m"], r["model_calls"]) for r in rows}


def test_a_second_eval_exits_at_once_and_the_first_is_as_if_alone(tmp_path):
    root = kit.write_varied_dataset(tmp_path / "ds")
    with ChatServer() as server:
        server.responder = lambda r: "<action>[FORWARD]</action>"
        alone = subprocess.run(_eval(root, tmp_path / "alone", server.url), env=_env(),
                               capture_output=True, text=True, timeout=120)  # fmt: skip
        assert alone.returncode == 0, alone.stderr
        # The first run is held inside its first model call until the second has been
        # refused: it holds the folder the whole time, however loaded the machine is.
        asked, go = threading.Event(), threading.Event()

        def held(request):
            asked.set()
            go.wait(300)
            return "<action>[FORWARD]</action>"

        server.responder = held
        out = tmp_path / "run"
        first = subprocess.Popen(_eval(root, out, server.url), env=_env(),
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
        try:
            assert asked.wait(300), "the first run never asked the server"
            # It exits at once: a second run that waited for the folder would wait for ever
            # (the first is held until the second has returned) and time out here; no bound
            # on its start-up, which a loaded machine stretches past 20 s.
            second = subprocess.run(
                _eval(root, out, server.url, "--force", "--protocol", "a2a-tara"),
                env=_env(), capture_output=True, text=True, timeout=120,
            )  # fmt: skip
            assert first.poll() is None, "the first run should still be running"
            assert second.returncode == 2, second.stderr
            assert "Traceback" not in second.stderr
            assert str(out) in second.stderr and f"process {first.pid}" in second.stderr
            go.set()
            assert first.wait(timeout=120) == 0, first.stderr.read() if first.stderr else ""
        finally:
            go.set()
            if first.poll() is None:
                first.kill()
    assert _scores(out) == _scores(tmp_path / "alone")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["protocol"]["name"] == "a2a" and "overrides" not in manifest
    assert manifest["status"] == "finished"


def test_kill_9_leaves_no_stale_lock(tmp_path):
    """A runner killed with SIGKILL while holding the folder: the next one opens it."""
    root = kit.write_varied_dataset(tmp_path / "ds")
    code = (
        "import sys, time; from pathlib import Path; "
        "from agrivln.evaluation._files import hold_folder; "
        "hold_folder(Path(sys.argv[1])); print('held', flush=True); time.sleep(60)"
    )
    (tmp_path / "run").mkdir()
    holder = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "run")], env=_env(),
                              stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert holder.stdout.readline().strip() == "held"
    store = RunStore(tmp_path / "run")
    ds = kit.load_dataset(root) if hasattr(kit, "load_dataset") else None
    from agrivln.data import load_dataset

    ds = load_dataset(root)
    try:
        store.open(kit.manifest(ds, root))
        raise AssertionError("the folder should be in use")
    except RunStoreError as exc:
        assert f"process {holder.pid}" in str(exc)
    holder.send_signal(signal.SIGKILL)
    holder.wait(timeout=10)
    store.open(kit.manifest(ds, root))  # no stale lock
    store.close()


def test_readers_never_need_the_lock(tmp_path):
    """report and view read a folder whose writer holds the lock."""
    import sys as _sys

    _sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "report"))
    import run_fixture

    from agrivln.report import build_tables, load_run, render_site

    run = run_fixture.write_run(tmp_path)
    fd = hold_folder(run)
    try:
        assert build_tables([load_run(run)]).tables
        assert render_site(run, tmp_path / "site").is_file()
    finally:
        release_folder(fd)


def test_a_symlinked_results_file_is_refused_and_its_target_untouched(tmp_path):
    """results.jsonl linking to a file elsewhere: the run refuses (a sentence naming the
    link), and the file elsewhere keeps its last line (it used to be cut)."""
    from agrivln.data import load_dataset

    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    elsewhere = tmp_path / "precious.txt"
    elsewhere.write_text("line one\nlast line without newline")
    before = elsewhere.read_bytes()
    run = tmp_path / "run"
    run.mkdir()
    (run / "results.jsonl").symlink_to(elsewhere)
    store = RunStore(run)
    try:
        store.open(kit.manifest(ds, root))
        raise AssertionError("a symlinked results.jsonl should be refused")
    except RunStoreError as exc:
        assert "symbolic link" in str(exc) and "results.jsonl" in str(exc)
    assert elsewhere.read_bytes() == before
    (run / "results.jsonl").unlink()
    (run / "episodes").symlink_to(tmp_path)
    try:
        RunStore(run).open(kit.manifest(ds, root))
        raise AssertionError("a symlinked episodes/ should be refused")
    except RunStoreError as exc:
        assert "symbolic link" in str(exc)


def test_a_symlinked_episode_folder_under_official_or_frames_is_refused(tmp_path):
    """official/<id> or frames/<id> replaced by a link to a folder elsewhere: the run is
    refused before anything is written, the folder elsewhere stays empty (issue 28, item 3);
    a link made later is refused when an episode's files are about to be written there."""
    from agrivln.data import load_dataset

    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    for part in ("official", "frames"):
        run = tmp_path / f"run-{part}"
        (run / part).mkdir(parents=True)
        (run / part / "farm_1").symlink_to(elsewhere)
        try:
            RunStore(run).open(kit.manifest(ds, root))
            raise AssertionError(f"a symlinked {part}/farm_1 should be refused")
        except RunStoreError as exc:
            assert "symbolic link" in str(exc) and f"{part}/farm_1" in str(exc)
    store = RunStore(tmp_path / "run-later")
    store.open(kit.manifest(ds, root))
    (store.run_dir / "official").mkdir(exist_ok=True)
    (store.run_dir / "official" / "farm_2").symlink_to(elsewhere)
    for get in (store.official_dir, store.frames_dir):
        assert get("farm_1").name == "farm_1"
    try:
        store.official_dir("farm_2")
        raise AssertionError("official_dir through a link should be refused")
    except RunStoreError as exc:
        assert "symbolic link" in str(exc)
    assert list(elsewhere.iterdir()) == []
    store.close()

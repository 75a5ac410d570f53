"""Ray's temp folder (``RAY_TMPDIR``, else ``TMPDIR``, else ``/tmp/ray``) that a local cluster
could not use: refused before ``ray.init`` with one sentence that names the variable and the
folder first, then the fix, exit 2 and no run folder (Ray's own ``OSError`` read as a run
folder that cannot be written)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import factory
from agrivln._cluster import (
    SOCKET_PATH_MAX,
    ClusterError,
    check_temp_folder,
    ray_temp_folder,
)

_CLI = "import sys; from agrivln.cli import main; sys.argv[0] = 'agrivln'; main()"
_FIX = "set RAY_TMPDIR to a folder you can write, with a short path (for example RAY_TMPDIR="


@pytest.mark.timeout(300)
def test_eval_with_a_ray_tmpdir_it_cannot_write_names_the_variable_first(tmp_path):
    """RAY_TMPDIR naming a file: eval --ray says so and the fix, not the run folder."""
    pytest.importorskip("ray")
    root = factory.write_dataset(tmp_path / "ds")
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    out = tmp_path / "run"
    env = dict(os.environ, OPENAI_API_KEY="test-key", RAY_TMPDIR=str(blocker))
    env.pop("RAY_ADDRESS", None)
    args = ["eval", "--dataset", str(root), "--method", "random", "--out", str(out), "--ray"]
    done = subprocess.run(
        [sys.executable, "-c", _CLI, *args, "--no-progress"],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 2, done.stderr[-3000:]
    first = done.stderr.strip().splitlines()[0]
    assert first.startswith(
        f"error: RAY_TMPDIR={blocker} (Ray's temp folder {blocker / 'ray'}): Ray cannot write "
        "its session files there ("
    ), done.stderr
    assert _FIX in first
    assert str(out) not in done.stderr and not out.exists()
    assert "Traceback" not in done.stderr


def test_the_folder_is_chosen_as_ray_chooses_it(monkeypatch, tmp_path):
    monkeypatch.setenv("RAY_TMPDIR", str(tmp_path / "a"))
    monkeypatch.setenv("TMPDIR", str(tmp_path / "b"))
    assert ray_temp_folder() == (tmp_path / "a" / "ray", "RAY_TMPDIR")
    monkeypatch.delenv("RAY_TMPDIR")
    if sys.platform.startswith("linux"):
        assert ray_temp_folder() == (tmp_path / "b" / "ray", "TMPDIR")
    monkeypatch.delenv("TMPDIR")
    assert ray_temp_folder() == (Path("/tmp/ray"), "")
    pytest.importorskip("ray")
    from ray._common.utils import get_default_ray_temp_dir

    for env in ({"RAY_TMPDIR": str(tmp_path / "a")}, {"TMPDIR": str(tmp_path / "b")}, {}):
        with monkeypatch.context() as m:
            for name, value in env.items():
                m.setenv(name, value)
            assert str(ray_temp_folder().folder) == get_default_ray_temp_dir(), env


def test_tmpdir_is_named_when_it_chose_the_folder(monkeypatch, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.delenv("RAY_TMPDIR", raising=False)
    monkeypatch.setenv("TMPDIR", str(blocker))
    if not sys.platform.startswith("linux"):
        pytest.skip("Ray reads TMPDIR on Linux only")
    with pytest.raises(ClusterError) as caught:
        check_temp_folder()
    assert str(caught.value).startswith(f"TMPDIR={blocker} (Ray's temp folder {blocker}/ray): ")
    assert _FIX in str(caught.value)


def test_a_folder_too_deep_for_ray_sockets_is_refused(monkeypatch, tmp_path):
    deep = tmp_path / ("d" * 60)
    monkeypatch.setenv("RAY_TMPDIR", str(deep))
    with pytest.raises(ClusterError) as caught:
        check_temp_folder()
    text = str(caught.value)
    assert text.startswith(f"RAY_TMPDIR={deep} (Ray's temp folder {deep}/ray): too deep")
    assert f"past the {SOCKET_PATH_MAX} a Unix socket's may have" in text and _FIX in text


def test_a_writable_short_folder_passes(monkeypatch):
    import tempfile

    with tempfile.TemporaryDirectory(prefix="rt-", dir="/tmp") as folder:
        monkeypatch.setenv("RAY_TMPDIR", folder)
        check_temp_folder()
        assert (Path(folder) / "ray").is_dir()
        assert list((Path(folder) / "ray").iterdir()) == []  # the probe is gone

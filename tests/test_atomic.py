"""One atomic-write helper (``agrivln._atomic``): a crash leaves the old file or the new one,
the content is synced before the rename, a link at the target is replaced (never written
through), and no other module writes a file by renaming a temporary one of its own."""

from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest

import agrivln
from agrivln import _atomic
from agrivln._atomic import atomic_path, write_atomic

SRC = Path(agrivln.__file__).parent


def test_the_new_content_replaces_the_old_and_leaves_no_temporary_file(tmp_path):
    target = tmp_path / "sub" / "record.json"
    write_atomic(target, "old")
    write_atomic(target, "néw")
    assert target.read_text(encoding="utf-8") == "néw"
    write_atomic(target, b"\x00bytes")
    assert target.read_bytes() == b"\x00bytes"
    assert sorted(p.name for p in target.parent.iterdir()) == ["record.json"]


@pytest.mark.parametrize("step", ["write", "fsync", "replace"])
def test_a_failure_at_any_step_keeps_the_old_file_whole(tmp_path, monkeypatch, step):
    target = tmp_path / "record.json"
    write_atomic(target, "old")

    def boom(*_args, **_kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(_atomic.os, step, boom)
    with pytest.raises(OSError, match="No space left"):
        write_atomic(target, "new" * 1000)
    monkeypatch.undo()
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]


def test_the_file_is_synced_before_it_is_renamed(tmp_path, monkeypatch):
    order: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(_atomic.os, "fsync", lambda fd: (order.append("fsync"), real_fsync(fd)))
    monkeypatch.setattr(
        _atomic.os, "replace", lambda a, b: (order.append("replace"), real_replace(a, b))
    )
    write_atomic(tmp_path / "a", "x")
    with atomic_path(tmp_path / "b") as tmp:
        tmp.write_text("y")
    # file synced, renamed, then the folder synced: for each of the two writes
    assert order == ["fsync", "replace", "fsync"] * 2
    assert (tmp_path / "b").read_text() == "y"


def test_a_writer_that_fails_inside_atomic_path_leaves_nothing(tmp_path):
    target = tmp_path / "policy.onnx"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("export failed")
    assert list(tmp_path.iterdir()) == []


def test_a_link_at_the_target_is_replaced_not_written_through(tmp_path):
    outside = tmp_path / "outside.txt"
    outside.write_text("keep me")
    target = tmp_path / "run" / "results.jsonl"
    target.parent.mkdir()
    target.symlink_to(outside)
    write_atomic(target, "line\n")
    assert outside.read_text() == "keep me"
    assert not target.is_symlink() and target.read_text() == "line\n"


def test_no_other_module_renames_a_temporary_file_of_its_own():
    """Every in-place file write goes through the helper: no ``tempfile.mkstemp`` and no
    ``os.replace`` / ``Path.replace`` of a temporary file outside ``agrivln._atomic`` (folder
    moves, which are not writes, are named here)."""
    folder_moves = {("evaluation/_store.py", "os.replace"), ("demo/_dataset.py", "os.replace"),
                    ("demo/_run.py", "os.replace")}  # fmt: skip
    found = []
    for path in sorted(SRC.rglob("*.py")):
        rel = str(path.relative_to(SRC))
        if rel == "_atomic.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Call):
                continue
            name = ast.unparse(node.func)
            if name.endswith("mkstemp") or (
                name == "os.replace" and (rel, name) not in folder_moves
            ) or name.endswith("tmp.replace"):
                found.append(f"{rel}:{node.lineno} {name}")
    assert found == []

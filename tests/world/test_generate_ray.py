"""``agrivln world generate --ray``: the same bytes as a local run with the same seed."""

from __future__ import annotations

import hashlib
from pathlib import Path

from typer.testing import CliRunner

from agrivln.cli import app


def _hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_world_generate_over_ray_is_byte_identical(tmp_path, ray_cluster):
    """Every file (frames, label.json, info.json) hashes the same over Ray as locally."""
    common = ["world", "generate", "--episodes", "3", "--seed", "7", "--size", "64x36"]
    common += ["--scenes", "farm,garden", "--no-progress"]
    local = CliRunner().invoke(app, [*common, "--out", str(tmp_path / "local"), "--workers", "1"])
    assert local.exit_code == 0, local.output
    remote = CliRunner().invoke(app, [*common, "--out", str(tmp_path / "ray"), "--ray"])
    assert remote.exit_code == 0, remote.output
    expected = _hashes(tmp_path / "local")
    assert len([k for k in expected if k.endswith(".jpg")]) > 10
    assert _hashes(tmp_path / "ray") == expected

"""Writing datasets: the A2A layout, byte-identical JSON, the loader accepts it, the CLI."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from agrivln.cli import app
from agrivln.data import load_dataset
from agrivln.world import generate_dataset, plan_episode


def _json_files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*.json"))}


def test_generated_dataset_loads_and_is_deterministic(tmp_path):
    first = generate_dataset(
        tmp_path / "a",
        2,
        scenes=["greenhouse", "mountain"],
        seed=4,
        size=(160, 90),
        workers=1,
        progress=False,
    )
    generate_dataset(
        tmp_path / "b",
        2,
        scenes=["greenhouse", "mountain"],
        seed=4,
        size=(160, 90),
        workers=1,
        progress=False,
    )
    assert first.episodes == ("greenhouse_1", "mountain_1")
    files_a, files_b = _json_files(tmp_path / "a"), _json_files(tmp_path / "b")
    assert set(files_a) == {
        "greenhouse_1/info.json",
        "greenhouse_1/label.json",
        "mountain_1/info.json",
        "mountain_1/label.json",
    }
    assert files_a == files_b
    dataset = load_dataset(tmp_path / "a", strict=True, check_images=True)
    assert [e.id for e in dataset.episodes] == ["greenhouse_1", "mountain_1"]
    for episode in dataset.episodes:
        plan = plan_episode(episode.scene, 1, seed=4)
        assert episode.instruction == plan.instruction.text
        assert episode.subtask_quantity == len(plan.instruction.subtasks)
        for t in plan.frame_times_ms():
            assert episode.frames.has(t)
        assert episode.frames.jpeg(0)[:2] == b"\xff\xd8"
    info = json.loads((tmp_path / "a" / "mountain_1" / "info.json").read_text())
    assert info["generator"]["name"] == "agrivln.world" and info["seed"] == 4


def test_cli_generate_with_video_and_preview(tmp_path):
    runner = CliRunner()
    out = tmp_path / "ds"
    result = runner.invoke(
        app,
        [
            "world",
            "generate",
            "--out",
            str(out),
            "--episodes",
            "1",
            "--scenes",
            "garden",
            "--size",
            "96x54",
            "--video",
            "--seed",
            "2",
            "--workers",
            "1",
            "--no-progress",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "wrote 1 episode(s)" in result.output
    assert (out / "garden_1" / "garden_1.mp4").stat().st_size > 1000
    import cv2

    capture = cv2.VideoCapture(str(out / "garden_1" / "garden_1.mp4"))
    assert capture.read()[0]
    capture.release()
    check = runner.invoke(app, ["data", "check", str(out)])
    assert check.exit_code == 0, check.output
    sheet = tmp_path / "sheet.png"
    result = runner.invoke(
        app,
        [
            "world",
            "preview",
            "--scene",
            "village",
            "--out",
            str(sheet),
            "--size",
            "96x54",
            "--views",
            "2",
        ],
    )
    assert result.exit_code == 0, result.output
    assert sheet.stat().st_size > 1000


@pytest.mark.parametrize(
    "args",
    [
        ["--size", "10x10"],
        ["--scenes", "moon"],
        ["--size", "wide"],
        ["--seed", "-5"],  # numpy's traceback (issue 28)
        ["--seed", str(2**32)],
        ["--episodes", "1000000000"],  # ran for minutes
    ],
)
def test_cli_rejects_bad_arguments(tmp_path, args):
    result = CliRunner().invoke(
        app, ["world", "generate", "--out", str(tmp_path / "x"), "--episodes", "1", *args]
    )
    assert result.exit_code == 2


def test_worker_processes_write_the_same_json(tmp_path):
    result = generate_dataset(
        tmp_path, 2, scenes=["village"], seed=1, size=(64, 36), workers=2, progress=False
    )
    assert result.episodes == ("village_1", "village_2") and result.frames > 20
    for number in (1, 2):
        folder = tmp_path / f"village_{number}"
        assert (folder / "info.json").read_text() == plan_episode(
            "village", number, seed=1
        ).info_json()
        assert any((folder / "frames").iterdir())


def test_a_folder_that_holds_episodes_is_refused_unless_force(tmp_path):
    """world generate into a dataset overwrote its episodes and left their frames beside the
    new ones (and data check passed it): refused with exit 2, nothing changed; --force
    removes those episode folders first, so no stale frame or episode is left (issue 28)."""
    out = tmp_path / "ds"
    base = ["world", "generate", "--out", str(out), "--scenes", "farm", "--size", "64x36",
            "--workers", "1", "--no-progress"]  # fmt: skip
    runner = CliRunner()
    first = runner.invoke(app, [*base, "--episodes", "2", "--seed", "1"])
    assert first.exit_code == 0, first.output
    stale = out / "farm_1" / "frames" / "frame_99'0.jpg"
    stale.write_bytes((out / "farm_1" / "frames" / "frame_0'0.jpg").read_bytes())
    (out / "notes.txt").write_text("mine")
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    refused = runner.invoke(app, [*base, "--episodes", "1", "--seed", "2"])
    assert refused.exit_code == 2 and "already holds 2 episode folder(s)" in refused.output
    assert "--force" in refused.output
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    forced = runner.invoke(app, [*base, "--episodes", "1", "--seed", "2", "--force"])
    assert forced.exit_code == 0, forced.output
    assert not stale.exists() and not (out / "farm_2").exists()
    assert (out / "notes.txt").read_text() == "mine"
    assert json.loads((out / "farm_1" / "info.json").read_text())["seed"] == 2

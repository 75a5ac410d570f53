"""``agrivln data check|stats|frames`` and ``agrivln rescore`` through typer's CliRunner."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

import factory
from agrivln.actions import Action
from agrivln.cli import app
from agrivln.evaluation._official import write_official_episode
from agrivln.protocol import Answer, StateRecord

ENV = {"COLUMNS": "200", "NO_COLOR": "1"}


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


def invoke(runner, *args):
    return runner.invoke(app, [str(a) for a in args], env=ENV)


def test_check_clean_dataset(runner, episode_factory):
    episode_factory("farm_1")
    result = invoke(runner, "data", "check", episode_factory.root)
    assert result.exit_code == 0, result.output
    assert (
        "1 episode(s) loaded, 0 skipped; 0 error(s), 0 warning(s) (protocol a2a)" in result.output
    )


def test_check_reports_every_problem(runner, episode_factory):
    episode_factory("farm_1")
    episode_factory("farm_2", labels=[("[FORWARD]", 0, 3), ("[STOP]", 3.5, 4)])
    episode_factory("farm_3", length=None)
    result = invoke(runner, "data", "check", episode_factory.root)
    assert result.exit_code == 1
    assert (
        "error: label.json of farm_2: interval 0 ends at 3.0 but interval 1 starts at 3.5 "
        "(intervals must touch: make interval 1 start at 3.0)" in result.output
    )
    assert "warning: info.json of farm_3: has no 'length'" in result.output
    assert "2 episode(s) loaded, 1 skipped; 1 error(s), 1 warning(s)" in result.output


def test_check_json_and_protocol(runner, episode_factory):
    # T_stop 5.8 s: frames up to 5.8 suffice for a2a-tara but not for a2a.
    folder = episode_factory("farm_1", labels=[("[FORWARD]", 0, 5.8), ("[STOP]", 5.8, 6)])
    for name in ("frame_6'0.jpg", "frame_6'2.jpg"):
        (folder / "frames" / name).unlink()
    result = invoke(runner, "data", "check", episode_factory.root, "--json")
    assert result.exit_code == 1
    (problem,) = json.loads(result.output)
    assert problem["episode"] == "farm_1" and problem["location"] == "frame 6'0"
    assert problem["severity"] == "error" and "missing" in problem["message"]
    tara = invoke(runner, "data", "check", episode_factory.root, "--json", "--protocol", "a2a-tara")
    assert tara.exit_code == 0 and json.loads(tara.output) == []
    bad = invoke(runner, "data", "check", episode_factory.root, "--protocol", "nope")
    assert bad.exit_code == 2 and "unknown protocol preset 'nope'" in bad.output


def test_check_missing_folder(runner, tmp_path):
    result = invoke(runner, "data", "check", tmp_path / "nowhere")
    assert result.exit_code == 2 and "does not exist" in result.output


def test_stats_tables_and_json(runner, episode_factory):
    episode_factory("farm_1", instruction="go to the barn", info_extra={"subtask_quantity": 2})
    episode_factory(
        "forest_2", instruction="walk along the row and stop", info_extra={"subtask_quantity": 3}
    )
    result = invoke(runner, "data", "stats", episode_factory.root)
    assert result.exit_code == 0, result.output
    out = result.output
    for text in (
        "Episodes per scene (2 in all)",
        "farm",
        "forest",
        "instruction (words)",
        "Subtask quantity",
    ):
        assert text in out
    assert "| " + "#" * 40 + " 1" in out  # the text histogram: two bars of one episode
    assert "[FORWARD]" in out and "71.4%" in out  # 10 of 14 labelled seconds
    data = json.loads(invoke(runner, "data", "stats", episode_factory.root, "--json").output)
    assert data["episodes_per_scene"] == {"farm": 1, "forest": 1}
    assert data["instruction_words"]["mean"] == 5.0
    assert data["subtask_quantity"] == {"2": 1, "3": 1}


def test_frames_command(runner, episode_factory):
    folder = episode_factory("farm_1", frames=False, labels=[("[FORWARD]", 0, 1), ("[STOP]", 1, 2)])
    factory.write_video(folder, fps=10.0, n_frames=12)  # 1.2 s -> 0.0 .. 1.2: 7 frames
    result = invoke(runner, "data", "frames", episode_factory.root, "--size", "32x18")
    assert result.exit_code == 0, result.output
    assert "1 video(s): 7 frame(s) written, 0 already present, at 32x18" in result.output
    assert "[progress" not in result.output  # no rich style tag printed as text
    assert sorted(p.name for p in (folder / "frames").iterdir())[:2] == [
        "frame_0'0.jpg",
        "frame_0'2.jpg",
    ]
    again = invoke(runner, "data", "frames", episode_factory.root, "--size", "32x18")
    assert "0 frame(s) written, 7 already present" in again.output


@pytest.mark.parametrize("size", ["640", "640x", "0x360", "big"])
def test_frames_bad_size(runner, episode_factory, size):
    result = invoke(runner, "data", "frames", episode_factory.root, "--size", size)
    assert result.exit_code == 2
    assert "WIDTHxHEIGHT" in result.output


def _runs(episode_factory):
    for name in ("farm_1", "garden_2"):
        episode_factory(name, frames=False, info_extra={"subtask_quantity": 2})
    runs = episode_factory.root.parent / "runs" / "exp"
    expert = [
        Action.LEFT_ROTATE if 3000 <= t < 4000 else Action.FORWARD for t in range(0, 6000, 200)
    ]
    states = [StateRecord(0, ("pending", "pending")), StateRecord(2000, ("done", "doing"))]
    # farm_1: perfect, stops at 6.0 -> SR 1, NE 0, ISR 2/2.
    perfect = [Answer(t, a) for t, a in zip(range(0, 6000, 200), expert, strict=True)]
    perfect += [Answer(6000, Action.STOP)] * 1
    write_official_episode(runs / "farm_1", perfect, states, ["a", "b"])
    # garden_2: right until 1.8, STOP at 2.0 -> stop, NE 3/5 x 7 = 4.2, SR 0, ISR 1/2 (record 2.0).
    early = [Answer(t, Action.FORWARD) for t in range(0, 2000, 200)] + [Answer(2000, Action.STOP)]
    write_official_episode(runs / "garden_2", early, states, ["a", "b"])
    return runs


def test_rescore_table_and_output(runner, episode_factory, tmp_path):
    runs = _runs(episode_factory)
    out = tmp_path / "rescored.jsonl"
    result = invoke(runner, "rescore", runs, "--dataset", episode_factory.root, "--output", out)
    assert result.exit_code == 0, result.output
    text = result.output
    assert "protocol a2a" in text
    assert "0.500" in text and "2.100" in text and "1.50 / 2.00" in text  # all
    assert "subtasks 2" in text and "garden" in text
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert rows == [
        {
            "episode": "farm_1",
            "outcome": "stop",
            "sr": 1,
            "ne_m": 0.0,
            "stop_time_s": 6.0,
            "isr_done": 2,
            "isr_total": 2,
        },
        {
            "episode": "garden_2",
            "outcome": "stop",
            "sr": 0,
            "ne_m": 4.2,
            "stop_time_s": 2.0,
            "isr_done": 1,
            "isr_total": 2,
        },
    ]
    # Without --output only the table is printed.
    assert invoke(runner, "rescore", runs, "--dataset", episode_factory.root).exit_code == 0


def test_rescore_broken_folder_exit_status(runner, episode_factory, tmp_path):
    runs = _runs(episode_factory)
    (runs / "garden_2" / "predict.json").write_text('[{"time": "0\'0", "action": "[JUMP]"}]')
    out = tmp_path / "rows.jsonl"
    result = invoke(runner, "rescore", runs, "--dataset", episode_factory.root, "--output", out)
    assert result.exit_code == 1
    assert (
        "error: predict.json of garden_2: entry 0 (time 0'0) has action '[JUMP]'" in result.output
    )
    assert [json.loads(line)["episode"] for line in out.read_text().splitlines()] == ["farm_1"]


def test_rescore_bad_arguments(runner, episode_factory, tmp_path):
    result = invoke(runner, "rescore", tmp_path / "none", "--dataset", episode_factory.root)
    assert result.exit_code == 2 and "does not exist" in result.output
    runs = _runs(episode_factory)
    result = invoke(runner, "rescore", runs, "--dataset", tmp_path / "nodata")
    assert result.exit_code == 2 and "does not exist" in result.output


def test_folder_one_level_too_high_or_empty_does_not_pass(runner, episode_factory, tmp_path):
    episode_factory("farm_1")
    parent = episode_factory.root.parent
    check = invoke(runner, "data", "check", parent)
    assert check.exit_code == 1
    assert "holds no episode folders" in check.output
    assert f"pass {episode_factory.root}" in check.output
    stats = invoke(runner, "data", "stats", parent)
    assert stats.exit_code == 1 and "nothing to describe" in stats.output
    (tmp_path / "empty").mkdir()
    empty = invoke(runner, "data", "check", tmp_path / "empty")
    assert empty.exit_code == 1 and "holds no episode folders" in empty.output


def test_messages_with_brackets_are_printed_whole(runner, episode_factory, tmp_path):
    # rich markup would swallow "[start, end]" or "[wait]" (lowercase bracketed words).
    folder = episode_factory("farm_2")
    (folder / "label.json").write_text('[{"action": "[STOP]", "time_range": ["0", "1"]}]')
    check = invoke(runner, "data", "check", episode_factory.root)
    assert "not [start, end] in seconds" in check.output
    runs = _runs(episode_factory)
    (runs / "garden_2" / "predict.json").write_text('[{"time": "0\'0", "action": "[wait]"}]')
    rescore = invoke(runner, "rescore", runs, "--dataset", episode_factory.root)
    assert "has action '[wait]'" in rescore.output


def test_an_unlabelled_episode_passes_check_with_a_warning(runner, episode_factory):
    """An episode without label.json (a camera recording) is a dataset's unlabelled episode:
    `data check` warns that it cannot be scored until a label is added, and exits 0; a
    label.json that is there but broken is still an error."""
    episode_factory("farm_1")
    (episode_factory("farm_2") / "label.json").unlink()
    result = invoke(runner, "data", "check", episode_factory.root)
    assert result.exit_code == 0, result.output
    assert "warning: label.json of farm_2: is missing: the episode is unlabelled" in result.output
    assert "1 episode(s) loaded, 0 skipped, 1 unlabelled" in result.output
    assert "0 error(s), 1 warning(s)" in result.output
    (episode_factory.root / "farm_2" / "label.json").write_text("[")
    result = invoke(runner, "data", "check", episode_factory.root)
    assert result.exit_code == 1 and "unlabelled" not in result.output


def test_an_unlabelled_episode_without_frames_is_still_an_error(runner, episode_factory):
    """No label is no excuse for no frames: the episode's frames are checked as usual."""
    folder = episode_factory("farm_2", frames=False)
    (folder / "label.json").unlink()
    result = invoke(runner, "data", "check", episode_factory.root)
    assert result.exit_code == 1 and "has no frames/ folder and no video" in result.output


def test_rescore_lists_unlabelled_episodes_as_skipped_unscored(runner, episode_factory):
    """A run folder whose dataset episode has no label.json is skipped, unscored (named,
    not an error); the others are scored as usual."""
    runs = _runs(episode_factory)
    (episode_factory.root / "garden_2" / "label.json").unlink()
    result = invoke(runner, "rescore", runs, "--dataset", episode_factory.root)
    assert result.exit_code == 0, result.output
    assert "skipped, unscored: garden_2 (unlabelled" in result.output
    assert "error" not in result.output


def test_figures_into_what_is_no_folder_is_a_sentence(runner, episode_factory, tmp_path):
    """``report --figures FILE`` and ``data stats --figures /proc/x``: exit 2 with one sentence
    naming the flag, before any table is printed (they were tracebacks; issue 28, item 6)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "report"))
    import run_fixture

    episode_factory("farm_1")
    afile = tmp_path / "a-file"
    afile.write_text("x")
    run = run_fixture.write_run(tmp_path / "runs")
    for args in (
        ("report", run, "--figures", afile),
        ("data", "stats", episode_factory.root, "--figures", afile),
        ("data", "stats", episode_factory.root, "--figures", "/proc/x"),
    ):
        result = invoke(runner, *args)
        assert result.exit_code == 2, (args, result.output)
        assert "error: --figures" in result.output, result.output
        assert result.exception is None or isinstance(result.exception, SystemExit)
        assert "Traceback" not in result.output and "SR" not in result.stdout, result.output
    assert afile.read_text() == "x"


def test_train_into_a_file_or_with_absurd_threads_is_a_sentence(runner, episode_factory, tmp_path):
    """``train --out FILE`` was a FileExistsError traceback, ``--threads 100000`` a
    segmentation fault: exit 2 with one sentence each, before anything loads (issue 28)."""
    episode_factory("farm_1")
    afile = tmp_path / "a-file"
    afile.write_text("x")
    base = ["train", "--dataset", episode_factory.root, "--epochs", "1"]
    into_file = invoke(runner, *base, "--out", afile)
    assert into_file.exit_code == 2 and "--out" in into_file.output
    assert "not a folder" in into_file.output and afile.read_text() == "x"
    threads = invoke(runner, *base, "--out", tmp_path / "t", "--threads", "100000")
    assert threads.exit_code == 2 and "--threads must be from 1 to 512" in threads.output
    assert not (tmp_path / "t").exists()

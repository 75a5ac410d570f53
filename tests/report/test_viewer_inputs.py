"""The viewer renders what it is given, never where it is pointed.

Episode ids come from the run's own list (a record's ``episode`` field or a results line
naming ``../../x`` reads nothing outside); frames come through the dataset's loader (a
folder ``farm_012`` shows its frames as ``farm_12``); frames that are pipes, devices or
claim 20000x20000 pixels are shown as missing; malformed fields are marked "unreadable";
by default frames are linked in place, and ``copy_frames`` makes a self-contained copy.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path
from urllib.parse import unquote

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
import run_fixture
from test_data_bounds import huge_header_jpeg

from agrivln.report import render_site

SECRET = b"SECRET-OUTSIDE-THE-RUN-4711"


def _panel_steps(page: Path) -> list[dict]:
    text = page.read_text(encoding="utf-8")
    start = text.index('class="viewer-data">') + len('class="viewer-data">')
    return json.loads(text[start : text.index("</script>", start)])["steps"]


def _target(page: Path, url: str) -> Path:
    return (page.parent / unquote(url)).resolve()


def test_frames_are_linked_in_place_by_default(tmp_path):
    """No frame is written into the site; each address leads to the dataset's own file."""
    run = run_fixture.write_run(tmp_path)
    site = render_site(run).parent
    assert not (site / "frames").exists()
    page = site / "episodes" / "farm_1.html"
    urls = [s["frame_url"] for s in _panel_steps(page)]
    assert urls and all(urls)
    for url in urls:
        target = _target(page, url)
        assert target.is_file() and target.is_relative_to((tmp_path / "a2a").resolve())


def test_copy_frames_makes_a_self_contained_site(tmp_path):
    """With copy_frames every address stays inside the site, and the site works moved."""
    run = run_fixture.write_run(tmp_path)
    site = render_site(run, tmp_path / "site", copy_frames=True).parent
    page = site / "episodes" / "farm_1.html"
    for url in [s["frame_url"] for s in _panel_steps(page)]:
        assert _target(page, url).is_relative_to(site.resolve())
    moved = tmp_path / "moved"
    shutil.move(str(site), moved)
    shutil.rmtree(tmp_path / "a2a")
    page = moved / "episodes" / "farm_1.html"
    assert all(_target(page, s["frame_url"]).is_file() for s in _panel_steps(page))


def test_episode_field_and_results_ids_are_never_paths(tmp_path):
    """A record whose ``episode`` is ``../../../x`` and a results line naming ``../evil``
    read nothing outside the run and the dataset into the site."""
    run = run_fixture.write_run(tmp_path)
    outside = tmp_path / "outside" / "frames"
    outside.mkdir(parents=True)
    for name in ("frame_0'0.jpg", "frame_0'2.jpg"):
        (outside / name).write_bytes(SECRET)
    record_path = run / "episodes" / "farm_1.json"
    record = json.loads(record_path.read_text())
    record["episode"] = "../outside"
    record_path.write_text(json.dumps(record))
    with (run / "results.jsonl").open("a") as fh:
        fh.write(json.dumps({"episode": "../outside", "error": None, "sr": 1}) + "\n")
    site = render_site(run, tmp_path / "site", copy_frames=True).parent
    for path in site.rglob("*"):
        if path.is_file():
            assert SECRET not in path.read_bytes(), path
    assert not (site / "episodes" / "_.._outside.html").exists()
    page = (site / "episodes" / "farm_1.html").read_text()
    assert "unreadable" in page and "names another episode" in page


def test_a_zero_padded_folder_shows_its_frames(tmp_path):
    """``farm_012`` loads as ``farm_12``; the viewer finds its frames through the loader."""
    run = run_fixture.write_run(tmp_path)
    dataset = tmp_path / "a2a"
    os.rename(dataset / "farm_1", dataset / "farm_001")
    site = render_site(run).parent
    urls = [s["frame_url"] for s in _panel_steps(site / "episodes" / "farm_1.html")]
    assert urls and all(urls)
    assert all("farm_001" in unquote(u) for u in urls)


@pytest.mark.parametrize("copy", [False, True])
def test_hostile_frames_show_as_missing(tmp_path, copy):
    """A FIFO, a device and a 20000x20000 header as frames: the site is written within
    seconds, those frames are missing, the others shown."""
    run = run_fixture.write_run(tmp_path)
    frames = tmp_path / "a2a" / "farm_1" / "frames"
    (frames / "frame_0'0.jpg").unlink()
    os.mkfifo(frames / "frame_0'0.jpg")
    (frames / "frame_0'2.jpg").unlink()
    (frames / "frame_0'2.jpg").symlink_to("/dev/zero")
    (frames / "frame_0'4.jpg").write_bytes(huge_header_jpeg())
    start = time.monotonic()
    site = render_site(run, tmp_path / f"site-{copy}", copy_frames=copy).parent
    assert time.monotonic() - start < 60
    urls = [s["frame_url"] for s in _panel_steps(site / "episodes" / "farm_1.html")]
    assert urls[:3] == [None, None, None] and all(urls[3:])


def test_a_record_that_fails_its_model_is_named_unreadable_with_its_fields(tmp_path):
    """Strings for times, an absurd T_stop, a number for an action, a list for a score, a
    dict for the steps: the page is written quickly, shows nothing of the record, and names
    each field that failed; a line that fails its model is no line."""
    run = run_fixture.write_run(tmp_path)
    record_path = run / "episodes" / "forest_3.json"
    record = json.loads(record_path.read_text())
    record["t_stop_s"] = 1e12
    record["steps"][0]["time_s"] = "soon"
    record["steps"][1]["action"] = 5
    record["steps"][2]["subtask_states"] = "all"
    record["score"] = ["not", "a", "score"]
    record["subtask_list"] = {"a": 1}
    record_path.write_text(json.dumps(record))
    (run / "episodes" / "garden_5.json").write_text('{"steps": {"0": 1}, "labels": 7}')
    (run / "episodes" / "village_9.json").write_text("[1, 2, 3]")
    (run / "episodes" / "village_10.json").write_text('{"x": ' + "[" * 200 + "]" * 200 + "}")
    with (run / "results.jsonl").open("a") as fh:
        fh.write('{"episode": "farm_1", "sr": "yes", "ne_m": NaN, "error": null}\n')
        fh.write('{"episode": "farm_9", "sr": 1e400, "isr_total": [1], "error": 3}\n')
    start = time.process_time()
    site = render_site(run).parent
    assert time.process_time() - start < 30
    page = (site / "episodes" / "forest_3.html").read_text()
    assert "This record is unreadable" in page and 'class="card"' not in page
    for field in ("t_stop_s", "steps.0.time_s", "steps.1.action", "steps.2.subtask_states",
                  "score", "subtask_list"):  # fmt: skip
        assert field in page, field
    assert "unreadable" in (site / "episodes" / "garden_5.html").read_text()
    # A record that is not an object, or nests too deep: its page says why.
    assert "not an episode record" in (site / "episodes" / "village_9.html").read_text()
    assert "unreadable" in (site / "episodes" / "village_10.html").read_text()
    # The broken lines are no lines: farm_1 keeps its good one, farm_9 has none.
    index = (site / "index.html").read_text()
    assert 'data-episode="farm_9"' not in index
    assert "village_10" in (site / "index.html").read_text()

"""Hostile and absurd datasets: each bad episode is one named problem, the others load.

Frames that are named pipes, devices, sockets or huge headers; times, lengths and counts
past the documented limits (``agrivln._limits``); JSON that nests too deep, holds NaN, a
400-digit number or a lone surrogate. Every case must give a problem naming the file, the
field and a fix, within seconds, and leave the good episode loadable.
"""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path

import pytest

from agrivln._limits import (
    MAX_EPISODE_S,
    MAX_IMAGE_PIXELS,
    MAX_LABEL_INTERVALS,
    MAX_LENGTH_M,
)
from agrivln.data import FolderFrames, check_dataset, jpeg_size, load_dataset
from agrivln.data._frames import FrameError, header_problem
from agrivln.protocol import ProtocolConfig
from factory import jpeg_bytes, write_episode

A2A = ProtocolConfig.preset("a2a")


def huge_header_jpeg(width: int = 20000, height: int = 20000) -> bytes:
    """A valid small JPEG whose SOF0 header is rewritten to claim ``width`` x ``height``."""
    data = bytearray(jpeg_bytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5 : sof + 7] = height.to_bytes(2, "big")
    data[sof + 7 : sof + 9] = width.to_bytes(2, "big")
    return bytes(data)


def test_a_second_frame_header_is_judged_as_a_decoder_reads_it():
    """The header check reads a JPEG's frame header without PIL; a file with a second frame
    header (a small first one, a huge second one, which a decoder takes) is not judged by
    the first: it goes to PIL's reading, which refuses it."""
    data = jpeg_bytes()
    sof = data.index(b"\xff\xc0")
    end = sof + 2 + int.from_bytes(data[sof + 2 : sof + 4], "big")
    first = data[sof:end]
    huge = first[:5] + (20000).to_bytes(2, "big") + (20000).to_bytes(2, "big") + first[9:]
    two = data[:end] + huge + data[end:]
    assert jpeg_size(data) is not None and header_problem(data) is None
    assert jpeg_size(two) is None
    assert "400,000,000 pixels" in (header_problem(two) or "")


def test_jpeg_size_is_width_then_height():
    """``jpeg_size`` answers (width, height), as PIL does: a wide 64x36 frame reads 64x36."""
    wide, tall = jpeg_bytes(64, 36), jpeg_bytes(20, 50)
    assert jpeg_size(wide) == (64, 36)
    assert jpeg_size(tall) == (20, 50)


def test_the_kept_header_answer_never_passes_to_another_frame():
    """``jpeg_size`` keeps its answer for the last bytes object only: a different frame (of
    another size, or no JPEG at all) is read anew however the calls alternate, one with
    equal bytes gets the same answer, and a bytearray changed in place is read anew."""
    small = jpeg_bytes()
    big = huge_header_jpeg(1234, 567)
    assert jpeg_size(small) == jpeg_size(small) != (1234, 567)
    for _ in range(2):
        assert jpeg_size(big) == (1234, 567)
        assert jpeg_size(small) != (1234, 567)
        assert jpeg_size(b"not a jpeg") is None
    assert jpeg_size(bytes(bytearray(big))) == (1234, 567)  # equal bytes, another object
    mutable = bytearray(small)
    before = jpeg_size(mutable)
    sof = mutable.index(b"\xff\xc0")
    mutable[sof + 5 : sof + 9] = (77).to_bytes(2, "big") + (88).to_bytes(2, "big")
    assert before != (88, 77) and jpeg_size(mutable) == (88, 77)


def _good_and(root: Path, bad_id: str = "farm_2", **kwargs) -> Path:
    write_episode(root, "farm_1")
    return write_episode(root, bad_id, **kwargs)


def _problem_of(dataset, episode: str):
    errors = [p for p in dataset.errors if p.episode == episode]
    assert errors, f"no error for {episode}: {dataset.problems}"
    assert [e.id for e in dataset.episodes] == ["farm_1"], "the good episode must still load"
    return errors[0]


def _frame(folder: Path, name: str = "frame_0'0.jpg") -> Path:
    return folder / "frames" / name


def test_a_fifo_frame_is_a_problem_and_never_opened(tmp_path):
    """A named pipe as a frame: a problem naming the frame, found from stat in well under a
    second (opening it would block forever)."""
    folder = _good_and(tmp_path)
    frame = _frame(folder, "frame_1'0.jpg")
    frame.unlink()
    os.mkfifo(frame)
    start = time.monotonic()
    dataset = load_dataset(tmp_path, config=A2A)
    problem = _problem_of(dataset, "farm_2")
    assert time.monotonic() - start < 5
    assert problem.file == frame
    assert problem.location == "frame 1'0"
    assert "named pipe" in problem.message and problem.fix
    # check_dataset (images decoded) must not open it either.
    problem = _problem_of(check_dataset(tmp_path, config=A2A), "farm_2")
    assert "named pipe" in problem.message


def test_a_device_frame_is_a_problem(tmp_path):
    """A frame linked to /dev/zero (endless bytes) is refused from its kind, not read."""
    folder = _good_and(tmp_path)
    frame = _frame(folder)
    frame.unlink()
    frame.symlink_to("/dev/zero")
    problem = _problem_of(load_dataset(tmp_path, config=A2A), "farm_2")
    assert "character device" in problem.message and problem.file == frame
    with pytest.raises(FrameError, match="character device"):
        FolderFrames(folder / "frames").jpeg(0)


def test_a_socket_frame_is_a_problem(tmp_path):
    """A Unix socket as a frame is a problem of that frame."""
    folder = _good_and(tmp_path)
    frame = _frame(folder, "frame_0'2.jpg")
    frame.unlink()
    sock = socket.socket(socket.AF_UNIX)
    short = Path(f"/tmp/agrivln-sock-{os.getpid()}")
    try:
        sock.bind(str(short))
        frame.symlink_to(short)
        problem = _problem_of(load_dataset(tmp_path, config=A2A), "farm_2")
        assert "socket" in problem.message
    finally:
        sock.close()
        short.unlink(missing_ok=True)


def test_a_symlink_to_a_regular_frame_elsewhere_is_fine(tmp_path):
    """Symlinks to regular files (inside or outside the dataset) are read."""
    outside = tmp_path / "outside.jpg"
    outside.write_bytes(jpeg_bytes())
    root = tmp_path / "ds"
    folder = write_episode(root, "farm_1")
    _frame(folder).unlink()
    _frame(folder).symlink_to(outside)
    dataset = check_dataset(root, config=A2A)
    assert [e.id for e in dataset.episodes] == ["farm_1"], dataset.problems
    assert dataset.episodes[0].frames.jpeg(0) == outside.read_bytes()


def test_a_huge_image_header_is_refused_before_decoding(tmp_path):
    """A frame whose header claims 20000x20000 pixels: data check names it, and the frame
    source refuses to hand it out (the model is never sent it)."""
    data = huge_header_jpeg()
    assert header_problem(data) is not None
    assert header_problem(jpeg_bytes()) is None
    folder = _good_and(tmp_path)
    _frame(folder).write_bytes(data)
    start = time.monotonic()
    problem = _problem_of(check_dataset(tmp_path, config=A2A), "farm_2")
    assert time.monotonic() - start < 10
    assert problem.file == _frame(folder) and problem.location == "frame 0'0"
    assert f"{MAX_IMAGE_PIXELS:,}" in problem.message
    with pytest.raises(FrameError, match="400,000,000 pixels"):
        FolderFrames(folder / "frames").jpeg(0)


def test_a_stop_at_a_billion_seconds_is_a_problem_in_seconds(tmp_path):
    """STOP at 1e9 s (a list of billions of times if used) is refused from the limit."""
    labels = [("[FORWARD]", 0.0, 3.0), ("[STOP]", 3.0, 1e9)]
    _good_and(tmp_path, labels=[("[FORWARD]", 0.0, 3.0), ("[STOP]", 3.0, 4.0)])
    folder = tmp_path / "farm_2"
    (folder / "label.json").write_text(
        json.dumps([{"action": a, "time_range": [s, e]} for a, s, e in labels])
    )
    start = time.monotonic()
    problem = _problem_of(check_dataset(tmp_path, config=A2A), "farm_2")
    assert time.monotonic() - start < 5
    assert problem.file.name == "label.json" and problem.location == "interval 1"
    assert f"{MAX_EPISODE_S:,} s" in problem.message


def test_a_stop_at_a_day_is_quick_to_refuse(tmp_path):
    """STOP at 1e5 s used to make data check run for minutes (a list membership test)."""
    _good_and(tmp_path, labels=[("[FORWARD]", 0.0, 1e5), ("[STOP]", 1e5, 1e5 + 1)], frames=False)
    start = time.monotonic()
    problem = _problem_of(check_dataset(tmp_path, config=A2A), "farm_2")
    assert time.monotonic() - start < 5
    assert problem.location == "interval 0" and problem.file.name == "label.json"


def test_the_longest_allowed_episode_checks_its_frames_in_linear_time(tmp_path):
    """An episode at the time limit with no frames: the missing-frame problem is one line,
    found without a quadratic search (the frame list is checked against a set)."""
    _good_and(
        tmp_path,
        labels=[
            ("[FORWARD]", 0.0, MAX_EPISODE_S - 10),
            ("[STOP]", MAX_EPISODE_S - 10, MAX_EPISODE_S),
        ],
    )
    for frame in (tmp_path / "farm_2" / "frames").iterdir():
        if frame.name != "frame_0'0.jpg":
            frame.unlink()
    start = time.process_time()
    problem = _problem_of(check_dataset(tmp_path, config=A2A), "farm_2")
    assert time.process_time() - start < 5
    assert "are missing" in problem.message and "more" in problem.message


def test_too_many_intervals(tmp_path):
    """A label.json past MAX_LABEL_INTERVALS is one problem, not a slow walk."""
    n = MAX_LABEL_INTERVALS + 1
    labels = [{"action": "[FORWARD]", "time_range": [i * 0.1, (i + 1) * 0.1]} for i in range(n)]
    _good_and(tmp_path, raw_label_json=json.dumps(labels))
    problem = _problem_of(load_dataset(tmp_path, config=A2A), "farm_2")
    assert f"{MAX_LABEL_INTERVALS:,}" in problem.message and problem.fix


@pytest.mark.parametrize(
    ("raw_info", "location", "words"),
    [
        ('{"instruction": "go", "length": 1' + "0" * 399 + "}", "['length']", "400 digits"),
        ('{"instruction": "go", "length": 1e400}', "['length']", "inf"),
        ('{"instruction": "go", "length": NaN}', "['length']", "NaN"),
        ('{"instruction": "go \\ud800 on"}', "['instruction']", "surrogate"),
        ('{"instruction": "go", "x": ' + "[" * 5000 + "]" * 5000 + "}", None, "nests deeper"),
        ('{"instruction": "go", "x": ' + "[" * 80 + "]" * 80 + "}", "['x'][0][0]...", "nests"),
        ('{"instruction": "go", "length": 1' + "0" * 5000 + "}", None, "cannot be read"),
        ('{"instruction": "go", "length": 1e9}', "key 'length'", f"{MAX_LENGTH_M:,} m"),
        ('{"instruction": "go", "subtask_quantity": 1e12}', "key 'subtask_quantity'", "limit"),
    ],
    ids=[
        "400-digit",
        "1e400",
        "NaN",
        "surrogate",
        "nest-5000",
        "nest-80",
        "5000-digit",
        "1e9-m",
        "1e12-subtasks",
    ],
)
def test_absurd_info_json_is_one_named_problem(tmp_path, raw_info, location, words):
    """Overflow, huge integers, deep nesting, NaN, infinities and surrogates in info.json are
    each a problem with file, location and fix; only that episode is skipped."""
    _good_and(tmp_path, raw_info_json=raw_info)
    problem = _problem_of(load_dataset(tmp_path, config=A2A), "farm_2")
    assert problem.file.name == "info.json"
    assert problem.location == location
    assert words in problem.message, problem.message
    assert problem.fix


def test_absurd_label_times_are_named(tmp_path):
    """A 400-digit time and a NaN time in label.json name the interval's place."""
    raw = '[{"action": "[FORWARD]", "time_range": [0, 1' + "0" * 399 + "]}]"
    _good_and(tmp_path, raw_label_json=raw)
    problem = _problem_of(load_dataset(tmp_path, config=A2A), "farm_2")
    assert problem.location == "[0]['time_range'][1]" and "400 digits" in problem.message


def test_info_json_as_a_fifo_is_never_opened(tmp_path):
    """A named pipe as info.json is a problem ('is not a file'), found without blocking."""
    folder = _good_and(tmp_path)
    (folder / "info.json").unlink()
    os.mkfifo(folder / "info.json")
    problem = _problem_of(load_dataset(tmp_path, config=A2A), "farm_2")
    assert "is not a file" in problem.message and "named pipe" in problem.message

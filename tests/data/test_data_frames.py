"""Frames from a video: nearest frame at the 0.2 s times, extraction into frames/, idempotence."""

from __future__ import annotations

import io
import threading

import numpy as np
import pytest
from PIL import Image

import factory
from agrivln.data import (
    FolderFrames,
    VideoFrames,
    check_dataset,
    extract_frames,
    load_dataset,
    parse_size,
)
from agrivln.protocol import ProtocolConfig

A2A = ProtocolConfig()  # the preset whose decision loop says which frames are needed

# A 14 fps video of 28 frames (2.0 s); frame i is grey i * 9.
FPS, N_FRAMES, STEP = 14.0, 28, 9


def _grey(jpeg: bytes) -> float:
    return float(np.asarray(Image.open(io.BytesIO(jpeg)).convert("L")).mean())


def _video_episode(episode_factory, name="farm_1"):
    # T_stop = 1.0 s: the a2a loop asks while floor(t) < 1.4, i.e. 0.0 to 1.8 s.
    folder = episode_factory(
        name, labels=[("[FORWARD]", 0.0, 1.0), ("[STOP]", 1.0, 2.0)], frames=False
    )
    factory.write_video(folder, fps=FPS, n_frames=N_FRAMES, step=STEP)
    return folder


def test_video_nearest_frame_and_size(episode_factory):
    folder = _video_episode(episode_factory)
    frames = VideoFrames(folder / "video.mp4", (32, 18))
    assert frames.fps == FPS and frames.frame_count == N_FRAMES and frames.duration_ms == 2000
    assert frames.has(2000) and not frames.has(2200) and not frames.has(300)
    # t = 0.4 s -> index 0.4 * 14 = 5.6 -> 6; t = 1.0 -> 14; t = 1.8 -> 25.2 -> 25.
    for time_ms, index in [(400, 6), (1000, 14), (1800, 25), (0, 0), (2000, 27)]:
        assert frames.frame_index(time_ms) == index
        jpeg = frames.jpeg(time_ms)
        assert Image.open(io.BytesIO(jpeg)).size == (32, 18)
        assert abs(_grey(jpeg) - index * STEP) < 4, (time_ms, _grey(jpeg))
    with pytest.raises(FileNotFoundError, match=r"has no frame for 2\.2 s"):
        frames.jpeg(2200)
    frames.close()


def test_an_earlier_time_that_left_the_cache_is_decoded_again(episode_factory):
    """With a cache of 2 frames, 1.8 s then 0.4 s then 0.0 s: each earlier frame, gone from
    the cache, is decoded again from the start of the file (the right picture, the same bytes
    as a fresh source gives), and a later time after that still comes right."""
    folder = _video_episode(episode_factory)
    frames = VideoFrames(folder / "video.mp4", (32, 18), cache_frames=2)
    for time_ms, index in [(1800, 25), (400, 6), (0, 0), (1000, 14)]:
        jpeg = frames.jpeg(time_ms)
        assert abs(_grey(jpeg) - index * STEP) < 4, (time_ms, _grey(jpeg))
        fresh = VideoFrames(folder / "video.mp4", (32, 18))
        assert jpeg == fresh.jpeg(time_ms)
        fresh.close()
    frames.close()


def test_video_is_thread_safe(episode_factory):
    folder = _video_episode(episode_factory)
    frames = VideoFrames(folder / "video.mp4", (32, 18))
    results: dict[int, float] = {}

    def work(t: int) -> None:
        results[t] = _grey(frames.jpeg(t))

    threads = [threading.Thread(target=work, args=(t,)) for t in range(1800, -1, -200)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for t, grey in results.items():
        assert abs(grey - frames.frame_index(t) * STEP) < 4


def test_dataset_with_only_a_video_loads(episode_factory):
    _video_episode(episode_factory)
    dataset = load_dataset(episode_factory.root, frame_size=(32, 18))
    assert dataset.errors == []
    (episode,) = dataset.episodes
    assert isinstance(episode.frames, VideoFrames)
    assert len(episode.frames._cache) == 0  # nothing decoded while loading
    assert Image.open(io.BytesIO(episode.frames.jpeg(1800))).size == (32, 18)
    assert check_dataset(episode_factory.root, config=A2A).errors == []


def test_video_too_short_is_reported(episode_factory):
    folder = episode_factory(
        "farm_1", labels=[("[FORWARD]", 0.0, 3.0), ("[STOP]", 3.0, 4.0)], frames=False
    )
    factory.write_video(folder, fps=FPS, n_frames=N_FRAMES)
    assert load_dataset(episode_factory.root).errors == []  # no preset: no loop to cover
    (problem,) = load_dataset(episode_factory.root, config=A2A).errors
    assert problem.file.name == "video.mp4" and problem.location == "time 2'2"
    assert "the video has no frames for 2'2, 2'4" in problem.message
    assert "it lasts 2.000 s" in problem.message


def test_frames_folder_wins_over_video(episode_factory):
    folder = episode_factory("farm_1")
    factory.write_video(folder)
    (episode,) = load_dataset(episode_factory.root).episodes
    assert isinstance(episode.frames, FolderFrames)


def test_extract_frames_names_and_idempotence(episode_factory):
    folder = _video_episode(episode_factory)
    episode_factory("farm_2")  # frames only, no video: untouched
    seen: list[tuple[int, int]] = []
    result = extract_frames(
        episode_factory.root, (32, 18), progress=lambda d, t: seen.append((d, t))
    )
    assert result.episodes == ["farm_1"] and result.written == 11 and result.kept == 0
    assert seen[-1] == (11, 11)
    names = sorted(p.name for p in (folder / "frames").iterdir())
    expected = sorted(f"frame_{s}'{d}.jpg" for s in (0, 1) for d in (0, 2, 4, 6, 8)) + [
        "frame_2'0.jpg"
    ]
    assert names == sorted(expected)
    assert abs(_grey((folder / "frames" / "frame_1'0.jpg").read_bytes()) - 14 * STEP) < 4
    stamp = (folder / "frames" / "frame_0'4.jpg").stat().st_mtime_ns

    again = extract_frames(episode_factory.root, (32, 18))
    assert again.written == 0 and again.kept == 11
    assert (folder / "frames" / "frame_0'4.jpg").stat().st_mtime_ns == stamp

    (folder / "frames" / "frame_0'4.jpg").write_bytes(b"broken")
    (folder / "frames" / "frame_1'2.jpg").unlink()
    repaired = extract_frames(episode_factory.root, (32, 18))
    assert repaired.written == 2 and repaired.kept == 9
    assert abs(_grey((folder / "frames" / "frame_0'4.jpg").read_bytes()) - 6 * STEP) < 4

    resized = extract_frames(episode_factory.root, (16, 10))
    assert resized.written == 11
    assert Image.open(folder / "frames" / "frame_0'0.jpg").size == (16, 10)
    # Now the frames folder wins and the dataset loads from it.
    assert load_dataset(episode_factory.root, config=A2A).errors == []


def test_broken_video_is_a_problem(episode_factory):
    folder = episode_factory("farm_1", frames=False)
    (folder / "video.mp4").write_bytes(b"not a video")
    result = extract_frames(episode_factory.root, (32, 18))
    assert result.written == 0
    (problem,) = result.problems
    assert "video.mp4 of farm_1: cannot be read" in str(problem)


def test_unreadable_video_is_one_clear_check_error_opened_once(episode_factory, monkeypatch):
    import cv2

    from agrivln.data import load_dataset

    folder = episode_factory("farm_1", frames=False)
    (folder / "video.mp4").write_bytes(b"not a video")
    opened = []
    real = cv2.VideoCapture
    monkeypatch.setattr(cv2, "VideoCapture", lambda path: opened.append(path) or real(path))
    ds = load_dataset(episode_factory.root, config=A2A, check_images=True)
    (problem,) = ds.problems
    assert str(problem).startswith("video.mp4 of farm_1: cannot be read (")
    assert "re-encode the video" in str(problem) and "has no frames for" not in str(problem)
    assert len(opened) == 1 and ds.skipped == ["farm_1"]


@pytest.mark.parametrize("text, size", [("640x360", (640, 360)), ("32X18", (32, 18))])
def test_parse_size(text, size):
    assert parse_size(text) == size


@pytest.mark.parametrize("text", ["640", "0x360", "640x", "axb", "640x360x3", "-1x5"])
def test_parse_size_rejects(text):
    with pytest.raises(ValueError, match="WIDTHxHEIGHT"):
        parse_size(text)


def test_open_videos_are_bounded(episode_factory, monkeypatch):
    from agrivln.data import _frames

    monkeypatch.setattr(_frames, "MAX_OPEN_VIDEOS", 2)
    sources = []
    for n in range(3):
        folder = _video_episode(episode_factory, f"farm_{n + 1}")
        sources.append(VideoFrames(folder / "video.mp4", (16, 10)))
    for source in sources:
        source.jpeg(400)
    assert _frames.open_video_count() == 2
    assert sources[0]._capture is None  # the least recently used was closed
    # It reopens on demand and still gives the right frame.
    assert abs(_grey(sources[0].jpeg(1000)) - 14 * STEP) < 4
    for source in sources:
        source.close()
    assert _frames.open_video_count() == 0


@pytest.mark.parametrize("text", ["100000x100000", "20000x20000"])
def test_a_size_past_the_pixel_bound_is_refused_before_anything_is_decoded(text):
    """``data frames --size 100000x100000`` was a traceback, 20000x20000 ran for minutes:
    more pixels than MAX_IMAGE_PIXELS is one sentence (issue 28)."""
    with pytest.raises(ValueError, match="pixels, over the limit of 40,000,000"):
        parse_size(text)


def _jpeg(width=64, height=36) -> bytes:
    out = io.BytesIO()
    Image.new("RGB", (width, height), (10, 120, 30)).save(out, format="JPEG")
    return out.getvalue()


def test_a_file_read_from_the_page_cache_is_the_file_or_nothing(tmp_path, monkeypatch):
    """``read_bytes_cached`` gives a regular file's bytes, and ``None`` (never an error, never
    a wait) for a missing file, a folder, a named pipe (never opened: opening one blocks), a
    file over the bound, and where the system has no ``RWF_NOWAIT``."""
    import os

    from agrivln import _bounded
    from agrivln._bounded import read_bytes_cached

    data = _jpeg()
    path = tmp_path / "frame.jpg"
    path.write_bytes(data)
    assert read_bytes_cached(path, 1 << 20) == data
    assert read_bytes_cached(path, len(data) - 1) is None
    assert read_bytes_cached(tmp_path / "missing.jpg", 1 << 20) is None
    assert read_bytes_cached(tmp_path, 1 << 20) is None
    fifo = tmp_path / "pipe.jpg"
    os.mkfifo(fifo)
    done: list[object] = []
    reader = threading.Thread(target=lambda: done.append(read_bytes_cached(fifo, 1 << 20)))
    reader.start()
    reader.join(5)
    assert done == [None], "a named pipe was opened (the read blocked)"
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    assert read_bytes_cached(empty, 10) == b""
    monkeypatch.setattr(_bounded, "_RWF_NOWAIT", None)
    assert read_bytes_cached(path, 1 << 20) is None


def test_a_frame_read_at_once_is_checked_as_every_frame_is(tmp_path, monkeypatch):
    """``FolderFrames.jpeg_cached`` gives the bytes ``jpeg`` gives, and ``None`` for every
    frame ``jpeg`` refuses (a header claiming too many pixels, a missing file, a time off
    the grid), so ``jpeg`` says why in its own words; a source whose lookup once read from
    the disk (a cold inode) reads no frame at once again."""
    from agrivln._limits import MAX_IMAGE_PIXELS
    from agrivln.data import FrameError, _frames

    folder = tmp_path / "frames"
    folder.mkdir()
    good = _jpeg()
    (folder / "frame_0'0.jpg").write_bytes(good)
    frames = FolderFrames(folder)
    assert frames.jpeg_cached(0) == good == frames.jpeg(0)
    assert frames.jpeg_cached(200) is None and frames.jpeg_cached(-200) is None
    assert frames.jpeg_cached(50) is None
    # A JPEG whose frame header claims more pixels than the bound: refused by both.
    side = int(MAX_IMAGE_PIXELS**0.5) + 10
    bomb = bytearray(good)
    at = bomb.index(b"\xff\xc0") + 5
    bomb[at : at + 4] = side.to_bytes(2, "big") * 2
    (folder / "frame_0'2.jpg").write_bytes(bytes(bomb))
    assert frames.jpeg_cached(200) is None
    with pytest.raises(FrameError, match="pixels"):
        frames.jpeg(200)
    # A lookup that read from the disk turns the source's reads at once off for good.
    disk_reads = iter([0, 1])
    monkeypatch.setattr(_frames, "_thread_disk_reads", lambda: next(disk_reads))
    assert frames.jpeg_cached(0) == good  # this one was read, but its inode came from disk
    monkeypatch.setattr(_frames, "_thread_disk_reads", lambda: 0)
    assert frames.jpeg_cached(0) is None
    assert frames.jpeg(0) == good
    assert FolderFrames(folder).jpeg_cached(0) == good  # another source: its own lookups


def test_a_video_frame_is_there_at_once_only_once_decoded(episode_factory):
    folder = _video_episode(episode_factory)
    frames = VideoFrames(folder / "video.mp4", (32, 18))
    assert frames.jpeg_cached(400) is None  # decoding is for a worker thread
    jpeg = frames.jpeg(400)
    assert frames.jpeg_cached(400) == jpeg
    frames.close()

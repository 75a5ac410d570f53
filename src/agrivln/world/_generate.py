"""Write synthetic episodes to disk in the A2A layout, spread over worker processes."""

from __future__ import annotations

import multiprocessing as mp
import os
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from agrivln._atomic import write_atomic
from agrivln._time import frame_name
from agrivln.world._config import SceneParams
from agrivln.world._plan import EpisodePlan, episode_names, plan_episode

if TYPE_CHECKING:
    import cv2

    from agrivln.world._render import SceneRenderer
    from agrivln.world._route import Pose

_Job = tuple[str, int, int, SceneParams | None, str, tuple[int, int], bool, bool, bool, int, bool]
"""One episode to make: scene, number, seed, params, out, size, video, depth, segmentation,
goals per layout, frames."""


@dataclass(frozen=True)
class GenerationResult:
    """What [`generate_dataset`][] wrote."""

    root: Path
    episodes: tuple[str, ...]
    frames: int
    seconds: float


def render_episode(
    plan: EpisodePlan,
    size: tuple[int, int] = (640, 360),
    video: bool = False,
    depth: bool = False,
    segmentation: bool = False,
) -> list[tuple[str, bytes]]:
    """Render one episode as its files, nothing written: ``(path in the episode folder,
    bytes)`` in writing order (frames, the video if asked for, label.json, info.json).

    ``depth`` adds ``frames/frame_S'D.depth.png`` beside each frame and ``segmentation``
    ``frames/frame_S'D.seg.png`` and the episode's ``segmentation.json`` (formats:
    `agrivln.perception._truth`).
    """
    from agrivln.world._render import SceneRenderer, encode_jpeg

    files: list[tuple[str, bytes]] = []
    times = plan.frame_times_ms()
    writer: cv2.VideoWriter | None = None
    with tempfile.TemporaryDirectory(prefix="agrivln-video-") as tmp:
        video_path = Path(tmp) / f"{plan.episode_id}.mp4"
        with SceneRenderer(plan.layout, size) as renderer:
            if video:
                import cv2

                writer = cv2.VideoWriter(
                    str(video_path), cv2.VideoWriter.fourcc(*"mp4v"), 5.0, tuple(size)
                )
            for t in times:
                pose = plan.pose_at(t)
                rgb = renderer.rgb(*pose)
                files.append((f"frames/{frame_name(t)}", encode_jpeg(rgb)))
                if depth or segmentation:
                    files += _truth_files(renderer, pose, frame_name(t), depth, segmentation)
                if writer is not None:
                    import cv2

                    writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        if writer is not None:
            writer.release()
            files.append((video_path.name, video_path.read_bytes()))
    if segmentation:
        from agrivln.perception import LABELS_FILE, labels_json
        from agrivln.world._ground_truth import object_table

        files.append((LABELS_FILE, labels_json(object_table(plan.layout)).encode()))
    files.append(("label.json", plan.label_json().encode()))
    files.append(("info.json", plan.info_json().encode()))
    return files


def _truth_files(
    renderer: SceneRenderer, pose: Pose, frame: str, depth: bool, segmentation: bool
) -> list[tuple[str, bytes]]:
    """The ground-truth images beside one frame."""
    from agrivln.perception import DEPTH_SUFFIX, SEGMENTATION_SUFFIX, depth_png, ids_png

    stem = f"frames/{frame.rsplit('.', 1)[0]}"
    out: list[tuple[str, bytes]] = []
    if depth:
        out.append((stem + DEPTH_SUFFIX, depth_png(renderer.depth_m(*pose))))
    if segmentation:
        out.append((stem + SEGMENTATION_SUFFIX, ids_png(renderer.object_ids(*pose))))
    return out


def _write_files(out: Path, episode_id: str, files: list[tuple[str, bytes]]) -> int:
    """Write an episode's files under ``out/<episode_id>``; returns its number of frames."""
    folder = Path(out) / episode_id
    folder.mkdir(parents=True, exist_ok=True)
    if any(name.startswith("frames/") for name, _ in files):
        (folder / "frames").mkdir(exist_ok=True)
    for name, data in files:
        # Frames and their ground truth by the thousand: whole or absent, unsynced.
        write_atomic(folder / name, data, durable=False)
    return sum(1 for name, _ in files if name.startswith("frames/") and name.endswith(".jpg"))


def write_episode(
    plan: EpisodePlan,
    out: Path,
    size: tuple[int, int] = (640, 360),
    video: bool = False,
    depth: bool = False,
    segmentation: bool = False,
) -> int:
    """Render and write one episode folder under ``out``; returns the number of frames
    (``depth`` and ``segmentation`` as for [`render_episode`][])."""
    files = render_episode(plan, size, video, depth, segmentation)
    return _write_files(out, plan.episode_id, files)


def _files(job: _Job) -> tuple[str, list[tuple[str, bytes]]]:
    """Plan and render one episode: its id and files (the JSON files only without frames)."""
    scene, number, seed, params, _out, size, video, depth, segmentation, goals, frames = job
    plan = plan_episode(scene, number, seed, params, goals_per_layout=goals)
    if not frames:
        return plan.episode_id, [
            ("label.json", plan.label_json().encode()),
            ("info.json", plan.info_json().encode()),
        ]
    return plan.episode_id, render_episode(plan, size, video, depth, segmentation)


def _work(job: _Job) -> tuple[str, int]:
    episode_id, files = _files(job)
    return episode_id, _write_files(Path(job[4]), episode_id, files)


def _render_job(job: _Job) -> tuple[str, list[tuple[str, bytes]]]:
    """A Ray task: plan and render one episode where the worker is; the driver writes it."""
    return _files(job)


def _ray_results(jobs: list[_Job], out: Path, address: str | None) -> Iterator[tuple[str, int]]:
    """Each job rendered as a Ray task (one CPU each), written here as its result comes in;
    a task whose worker died runs again (Ray's retries), and is written once."""
    from agrivln._cluster import join_cluster

    ray = join_cluster(address)
    render = ray.remote(num_cpus=1, max_retries=3)(_render_job)
    pending = [render.remote(job) for job in jobs]
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            episode_id, files = ray.get(ready[0])
            yield episode_id, _write_files(out, episode_id, files)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)


def generate_dataset(
    out: str | Path,
    episodes: int,
    scenes: Sequence[str] | None = None,
    seed: int = 0,
    size: tuple[int, int] = (640, 360),
    video: bool = False,
    workers: int | None = None,
    progress: bool = True,
    params: SceneParams | None = None,
    ray: bool = False,
    ray_address: str | None = None,
    depth: bool = False,
    segmentation: bool = False,
    goals_per_layout: int = 1,
    frames: bool = True,
) -> GenerationResult:
    """Generate ``episodes`` synthetic episodes under ``out`` (A2A layout).

    Episodes go round robin over ``scenes`` (all six by default), layout by layout, and
    are named ``<scene>_<n>``. The JSON files depend only on ``seed`` and ``goals_per_layout``
    (byte-identical on a rerun).

    Args:
        out: the dataset folder (created).
        episodes: how many episodes.
        scenes: scene kinds to use; ``None`` for all six.
        seed: dataset seed.
        size: frame ``(width, height)``.
        video: also write ``<episode>.mp4`` (5 fps, one frame per 0.2 s step).
        workers: processes to render with; ``None`` uses every core (at most one per episode).
        progress: show a progress bar.
        params: scene parameters.
        ray: render the episodes as Ray tasks on a cluster (``ray_address``, else
            ``RAY_ADDRESS``, else a local one); this process writes every file, and the
            files are byte-identical to a local run's with the same seed.
        ray_address: the cluster to join; implies ``ray``.
        depth: also write each frame's ground-truth depth (``frame_S'D.depth.png``).
        segmentation: also write each frame's object ids (``frame_S'D.seg.png``) and each
            episode's label table (``segmentation.json``).
        goals_per_layout: episodes ``<scene>_1`` to ``<scene>_N`` share one layout and one
            start pose, each with its own goal landmark, instruction and route; then
            ``N+1`` to ``2N``, and so on (``world.layout_id`` in ``info.json`` says which).
        frames: render the frames; ``False`` writes ``info.json`` and ``label.json`` alone
            (seconds, not minutes: enough to fit a timer or compare statistics, not to run
            an agent).

    Raises:
        ValueError: ``goals_per_layout`` below 1 or above the landmarks of a layout.
    """
    import time

    start = time.perf_counter()
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    names = episode_names(episodes, scenes, goals_per_layout)
    landmarks = (params or SceneParams()).landmarks
    if not 1 <= goals_per_layout <= landmarks:
        raise ValueError(
            f"goals per layout {goals_per_layout}: choose 1 to {landmarks} (the landmarks of a "
            "layout)"
        )
    width, height = size
    jobs: list[_Job] = [
        (
            s, n, int(seed), params, str(root), (width, height), bool(video), depth,
            segmentation, int(goals_per_layout), bool(frames),
        )
        for s, n in names
    ]  # fmt: skip
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs) or 1))
    done: list[str] = []
    frame_count = 0

    def consume(results: Iterable[tuple[str, int]]) -> None:
        nonlocal frame_count
        if progress:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeRemainingColumn,
            )

            with Progress(
                TextColumn("world"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn()
            ) as bar:
                task = bar.add_task("episodes", total=len(jobs))
                for episode_id, count in results:
                    done.append(episode_id)
                    frame_count += count
                    bar.advance(task)
        else:
            for episode_id, count in results:
                done.append(episode_id)
                frame_count += count

    if ray or ray_address is not None:
        consume(_ray_results(jobs, root, ray_address))
    elif workers == 1:
        consume(_work(job) for job in jobs)
    else:
        methods = mp.get_all_start_methods()
        ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
        with ctx.Pool(workers) as pool:
            consume(pool.imap_unordered(_work, jobs))
    order = {f"{s}_{n}": i for i, (s, n) in enumerate(names)}
    return GenerationResult(
        root, tuple(sorted(done, key=order.__getitem__)), frame_count, time.perf_counter() - start
    )

"""The viewer at A2A scale: time and size of the site of a 1,560-episode run.

    python benchmarks/viewer_scale.py [--episodes 1560] [--copy-episodes 100] [--keep DIR]

A real run folder is made by the runner (``evaluate_async``, the zero-latency expert agent of
``_synthetic.py``) over 1,560 synthetic episodes; their frames are written to disk as an
A2A dataset (one 640x360 JPEG, hard-linked under every frame name a step shows, so the
dataset costs a few files' blocks). Then ``render_site`` writes the site:

- linked (the default of ``agrivln view``): the whole run;
- copied (``agrivln view --copy-frames``): the first ``--copy-episodes`` episodes, and the
  figures for the whole run are extrapolated per frame (printed as such).

Printed: wall and CPU time, files written, bytes written, frames linked and copied.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _synthetic import ExpertAgent, make_episodes
from PIL import Image

from agrivln._time import frame_name
from agrivln.evaluation import RunStore, build_manifest, evaluate_async
from agrivln.protocol import ProtocolConfig
from agrivln.report import render_site


def _frame_jpeg() -> bytes:
    """A 640x360 JPEG with some texture (a flat colour would compress unrealistically)."""
    image = Image.new("RGB", (640, 360))
    pixels = image.load()
    for x in range(640):
        for y in range(360):
            pixels[x, y] = ((x * 7 + y) % 256, (x + y * 3) % 200, (x * y) % 150)
    buf = io.BytesIO()
    image.save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def _size(folder: Path) -> tuple[int, int]:
    files = [p for p in folder.rglob("*") if p.is_file()]
    return len(files), sum(p.stat().st_size for p in files)


def _write_dataset(root: Path, episodes, run: Path) -> int:
    """Each episode's info.json and label.json, and a hard link per frame its steps show."""
    root.mkdir(parents=True)
    data = _frame_jpeg()
    master = root / ".frame-0.jpg"
    master.write_bytes(data)
    links = 0
    for episode in episodes:
        folder = root / episode.id
        (folder / "frames").mkdir(parents=True)
        (folder / "info.json").write_text(
            json.dumps({"instruction": episode.instruction, "length": episode.length_m})
        )
        labels = [
            {"action": i.action.value, "time_range": [i.start_ms / 1000, i.end_ms / 1000]}
            for i in episode.labels
        ]
        (folder / "label.json").write_text(json.dumps(labels))
        record = json.loads((run / "episodes" / f"{episode.id}.json").read_text())
        for step in record["steps"]:
            if links and links % 50_000 == 0:  # a file system allows ~65,000 links per file
                master = root / f".frame-{links}.jpg"
                master.write_bytes(data)
            os.link(master, folder / "frames" / frame_name(step["time_ms"]))
            links += 1
    return links


def _render(run: Path, site: Path, copy: bool) -> dict[str, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    render_site(run, site, copy_frames=copy)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    files, size = _size(site)
    frame_files, frame_bytes = _size(site / "frames") if (site / "frames").exists() else (0, 0)
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "files": files,
        "bytes": size,
        "frame_files": frame_files,
        "frame_bytes": frame_bytes,
    }


async def _run(episodes, tmp: Path) -> Path:
    store = RunStore(tmp / "run")
    store.open(
        build_manifest(
            dataset_path=tmp / "dataset",
            dataset_fingerprint="synthetic",
            dataset_episodes=len(episodes),
            method="expert-zero-latency",
            models={},
            protocol=ProtocolConfig(),
            config={"seed": 0},
        )
    )
    await evaluate_async(episodes, ExpertAgent, store=store, concurrency=8, progress=False)
    return store.run_dir


def _subset(run: Path, ids: list[str], out: Path) -> Path:
    (out / "episodes").mkdir(parents=True)
    shutil.copy(run / "manifest.json", out / "manifest.json")
    keep = set(ids)
    with (run / "results.jsonl").open() as src, (out / "results.jsonl").open("w") as dst:
        for line in src:
            if json.loads(line)["episode"] in keep:
                dst.write(line)
    for eid in ids:
        shutil.copy(run / "episodes" / f"{eid}.json", out / "episodes" / f"{eid}.json")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=1560)
    parser.add_argument("--copy-episodes", type=int, default=100)
    parser.add_argument("--keep", type=Path, default=None, help="keep the files here")
    args = parser.parse_args()
    tmp_obj = None
    if args.keep is None:
        tmp_obj = tempfile.TemporaryDirectory()
        tmp = Path(tmp_obj.name)
    else:
        tmp = args.keep
        tmp.mkdir(parents=True, exist_ok=True)
    try:
        episodes = make_episodes(args.episodes)
        run = asyncio.run(_run(episodes, tmp))
        links = _write_dataset(tmp / "dataset", episodes, run)
        print(f"run of {args.episodes} episodes, {links:,} step frames (640x360 JPEG)")
        linked = _render(run, tmp / "site-linked", copy=False)
        print(
            f"linked: {linked['wall_s']:.1f} s wall, {linked['cpu_s']:.1f} s CPU; "
            f"{linked['files']:,} files, {linked['bytes'] / 2**20:.1f} MiB "
            f"({linked['frame_files']} frame files)"
        )
        ids = sorted(p.stem for p in (run / "episodes").glob("*.json"))[: args.copy_episodes]
        sub = _subset(run, ids, tmp / "run-subset")
        n_frames = sum(
            len(json.loads((sub / "episodes" / f"{e}.json").read_text())["steps"]) for e in ids
        )
        copied = _render(sub, tmp / "site-copied", copy=True)
        per_frame_s = copied["wall_s"] / max(1, n_frames)
        per_frame_b = copied["frame_bytes"] / max(1, copied["frame_files"])
        print(
            f"copied ({len(ids)} episodes, {n_frames:,} frames): {copied['wall_s']:.1f} s wall, "
            f"{copied['cpu_s']:.1f} s CPU; {copied['frame_files']:,} frame files, "
            f"{copied['frame_bytes'] / 2**20:.1f} MiB of frames"
        )
        print(
            f"copied, extrapolated to {links:,} frames: about {per_frame_s * links:.0f} s and "
            f"{per_frame_b * links / 2**20:.0f} MiB of frames (320 px wide copies)"
        )
    finally:
        if tmp_obj is not None:
            tmp_obj.cleanup()


if __name__ == "__main__":
    main()

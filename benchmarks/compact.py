"""The compact agent on held-out synthetic episodes: replay and closed loop, per scene, against
random and the expert; the instruction-swap ablation; decision time with onnxruntime.

    python benchmarks/compact.py --test /tmp/compact-data/test --out /tmp/compact-bench

``--test`` is a dataset written by ``agrivln world generate`` with a seed the checkpoint never
saw (the script refuses one whose seed is among the checkpoint's training or validation seeds).
The runs are real ``agrivln eval`` runs (``run_eval``), resumable; the expert is scored with
the same sessions (its labels replayed; its route driven in the world). Prints Markdown tables
and writes ``summary.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import shutil
import statistics
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from agrivln.agents import CompactAgent, CompactPolicy, EpisodeStart, frame_tensor
from agrivln.data import SCENES, load_dataset
from agrivln.evaluation import EvalOptions, run_eval
from agrivln.protocol import ReplaySession, aggregate
from agrivln.report import load_run
from agrivln.train import target_actions
from agrivln.world import ClosedLoopSession, WorldEnv


def swapped_dataset(test: Path, out: Path) -> Path:
    """A copy of ``test`` (frames linked) whose every instruction is the next episode's of the
    same scene kind (a rotation, so no episode keeps its own)."""
    dataset = load_dataset(test)
    marker = out / ".swapped-from"
    if marker.is_file() and marker.read_text() == str(Path(test).resolve()):
        return out  # made by an earlier (or a parallel) call
    if out.exists():
        shutil.rmtree(out)
    by_scene: dict[str, list[Any]] = defaultdict(list)
    for episode in dataset.episodes:
        by_scene[episode.scene].append(episode)
    for episodes in by_scene.values():
        for i, episode in enumerate(episodes):
            other = episodes[(i + 1) % len(episodes)]
            folder = out / episode.id
            folder.mkdir(parents=True)
            (folder / "frames").symlink_to((Path(test) / episode.id / "frames").resolve())
            shutil.copy(Path(test) / episode.id / "label.json", folder / "label.json")
            info = json.loads((Path(test) / episode.id / "info.json").read_text())
            info["instruction"] = other.instruction
            info["instruction_from"] = other.id
            (folder / "info.json").write_text(json.dumps(info, indent=2) + "\n")
    marker.write_text(str(Path(test).resolve()))
    return out


def run(method: str, dataset: Path, out: Path, closed_loop: bool, checkpoint: str | None) -> Path:
    """One resumable ``agrivln eval`` run; returns its folder."""
    name = f"{method}-{'closed-loop' if closed_loop else 'replay'}"
    run_dir = out / name
    options = {"checkpoint": checkpoint} if method == "compact" and checkpoint else {}
    run_eval(
        EvalOptions(
            dataset=dataset,
            method=method,
            out=run_dir,
            closed_loop=closed_loop,
            concurrency=1,
            progress=False,
            agent_options=options,
        )
    )
    return run_dir


def per_scene(rows: list[dict[str, Any]], closed_loop: bool) -> dict[str, dict[str, Any]]:
    """SR, NE (and closed-loop success, SPL, collisions) per scene and over all."""
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        if row.get("error") is None:
            groups[row["scene"]].append(row)
            groups["all"].append(row)
    out = {}
    for scene in [*SCENES, "all"]:
        items = groups.get(scene, [])
        if not items:
            continue
        agg = aggregate(items)
        cell: dict[str, Any] = {"n": agg.n, "sr": agg.sr, "ne_m": agg.ne_m}
        if agg.isr_total_mean is not None:
            cell["isr"] = f"{agg.isr_done_mean:.2f} / {agg.isr_total_mean:.2f}"
        if closed_loop:
            cell["success"] = statistics.fmean(float(r["cl_success"]) for r in items)
            cell["spl"] = statistics.fmean(float(r["cl_spl"]) for r in items)
            cell["collisions"] = statistics.fmean(float(r["cl_collisions"]) for r in items)
        out[scene] = cell
    return out


def expert_rows(dataset: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The expert scored by the same sessions: replay answers its labels (``[WAIT]`` as the
    next action), closed loop drives its planned actions then STOP."""
    replay, closed = [], []
    env = WorldEnv(render=False)
    for episode in load_dataset(dataset).episodes:
        session = ReplaySession(episode)
        while not session.finished:
            (action,) = target_actions(episode.labels, [session.peek_time_ms])
            session.submit(action)
        replay.append({"scene": episode.scene, "error": None, **session.score().to_record()})
        cl = ClosedLoopSession(episode, env)
        cl.begin(None)
        t = 0
        while not cl.finished:
            (action,) = target_actions(episode.labels, [t])
            cl.submit(action)
            t += 200
        record = cl.closed_loop_record() or {}
        closed.append(
            {
                "scene": episode.scene,
                "error": None,
                **cl.score().to_record(),
                **{f"cl_{k}": record.get(k) for k in ("success", "spl", "collisions")},
            }
        )
    return replay, closed


def decision_time(dataset: Path, checkpoint: str | None, steps: int = 300) -> dict[str, float]:
    """Per-decision wall and CPU time of CompactAgent.act (JPEG decode, resize, onnxruntime on
    one thread) and of the onnxruntime call alone, over ``steps`` real frames."""
    episode = load_dataset(dataset).episodes[0]
    frames = [episode.frames.jpeg(t) for t in range(0, 200 * 40, 200) if episode.frames.has(t)]
    policy = CompactPolicy.load(checkpoint)
    agent = CompactAgent(checkpoint=checkpoint)

    async def go() -> tuple[list[float], list[float]]:
        from agrivln.data import Observation

        first = Observation(episode.id, 0, 0, frames[0])
        await agent.start(EpisodeStart.of(episode, first))
        wall, cpu = [], []
        for i in range(steps):
            obs = Observation(episode.id, 200 * i, i, frames[i % len(frames)])
            w, c = time.perf_counter(), time.process_time()
            await agent.act(obs)
            wall.append(time.perf_counter() - w)
            cpu.append(time.process_time() - c)
        return wall, cpu

    wall, cpu = asyncio.run(go())
    tokens = policy.encode(episode.instruction)
    tensor = frame_tensor(frames[0], policy.width, policy.height)
    hidden = policy.initial_state()
    ort_wall = []
    for _ in range(steps):
        w = time.perf_counter()
        _, hidden = policy.step(tensor, tokens, hidden)
        ort_wall.append(time.perf_counter() - w)

    def q(values: list[float], p: float) -> float:
        return round(1000 * sorted(values)[int(p * (len(values) - 1))], 3)

    return {
        "act_wall_median_ms": q(wall, 0.5),
        "act_wall_p95_ms": q(wall, 0.95),
        "act_cpu_median_ms": q(cpu, 0.5),
        "onnxruntime_wall_median_ms": q(ort_wall, 0.5),
        "onnxruntime_wall_p95_ms": q(ort_wall, 0.95),
        "frame_size": list(_size(frames[0])),
    }


def _size(jpeg: bytes) -> tuple[int, int]:
    import io

    from PIL import Image

    with Image.open(io.BytesIO(jpeg)) as image:
        return image.size


def table(title: str, results: dict[str, dict[str, dict[str, Any]]], closed_loop: bool) -> str:
    """A Markdown table: one row per (method, scene)."""
    head = "| method | scene | n | SR | NE (m) | ISR |"
    rule = "| --- | --- | ---: | ---: | ---: | --- |"
    if closed_loop:
        head = "| method | scene | n | success | SPL | collisions / ep | final dist (m) |"
        rule = "| --- | --- | ---: | ---: | ---: | ---: | ---: |"
    lines = [f"### {title}", "", head, rule]
    for method, scenes in results.items():
        for scene, c in scenes.items():
            if closed_loop:
                lines.append(
                    f"| {method} | {scene} | {c['n']} | {c['success']:.3f} | {c['spl']:.3f} | "
                    f"{c['collisions']:.2f} | {c['ne_m']:.2f} |"
                )
            else:
                lines.append(
                    f"| {method} | {scene} | {c['n']} | {c['sr']:.3f} | {c['ne_m']:.2f} | "
                    f"{c.get('isr', '-')} |"
                )
    return "\n".join(lines) + "\n"


def main() -> None:
    """Run everything and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--test", type=Path, required=True, help="held-out synthetic dataset")
    parser.add_argument("--out", type=Path, required=True, help="folder for the runs")
    parser.add_argument("--checkpoint", default=None, help="policy .onnx (default: shipped)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    policy = CompactPolicy.load(args.checkpoint)
    trained = policy.metadata.get("trained") or {}
    seen = set(trained.get("dataset_seeds", [])) | set(trained.get("val_seeds", []))
    test_seeds = {e.extra.get("seed") for e in load_dataset(args.test).episodes}
    if test_seeds & seen:
        raise SystemExit(
            f"--test {args.test}: seed(s) {sorted(test_seeds & seen)} were used in training"
        )

    summary: dict[str, Any] = {
        "checkpoint": str(policy.path),
        "sha256": policy.sha256,
        "test_seeds": sorted(s for s in test_seeds if s is not None),
        "trained_seeds": sorted(seen),
    }
    for mode, closed in (("replay", False), ("closed_loop", True)):
        results: dict[str, Any] = {}
        for method in ("compact", "random"):
            folder = run(method, args.test, args.out, closed, args.checkpoint)
            results[method] = per_scene([dict(r) for r in load_run(folder).rows], closed)
        summary[mode] = results
    replay_expert, closed_expert = expert_rows(args.test)
    summary["replay"]["expert"] = per_scene(replay_expert, False)
    summary["closed_loop"]["expert"] = per_scene(closed_expert, True)

    swapped = swapped_dataset(args.test, args.out / "swapped-dataset")
    summary["swap"] = {}
    for mode, closed in (("replay", False), ("closed_loop", True)):
        folder = run("compact", swapped, args.out / "swapped", closed, args.checkpoint)
        summary["swap"][mode] = per_scene([dict(r) for r in load_run(folder).rows], closed)
    summary["decision_time"] = decision_time(args.test, args.checkpoint)

    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(table("Replay (A2A protocol)", summary["replay"], False))
    print(table("Closed loop", summary["closed_loop"], True))
    print(
        table(
            "Instruction swapped (compact)",
            {
                "compact, own": {"all": summary["replay"]["compact"]["all"]},
                "compact, swapped": {"all": summary["swap"]["replay"]["all"]},
            },
            False,
        )
    )
    print(
        table(
            "Instruction swapped, closed loop (compact)",
            {
                "compact, own": {"all": summary["closed_loop"]["compact"]["all"]},
                "compact, swapped": {"all": summary["swap"]["closed_loop"]["all"]},
            },
            True,
        )
    )
    print("decision time:", json.dumps(summary["decision_time"]))


if __name__ == "__main__":
    main()

"""What a decision of each shipped compact checkpoint costs on one CPU core: file size, weights,
and the time of ``CompactAgent.act`` (JPEG decode, area resize, onnxruntime on one thread) and
of the onnxruntime call alone, on real 640x360 world frames.

    python benchmarks/compact.py --frames /tmp/compact-frames

``--frames`` is a dataset folder; a missing one is generated (6 episodes, 640x360, seed 5: the
timing does not depend on what the frames show, and no held-out seed is used). How well each
checkpoint navigates is ``benchmarks/grounding.py``'s. Prints a Markdown table and writes
``compact-timing.json`` beside ``--frames``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import time
from pathlib import Path
from typing import Any

import onnx

from agrivln.agents import (
    SHIPPED_CHECKPOINTS,
    CompactAgent,
    EpisodeStart,
    frame_tensor,
)
from agrivln.data import Observation, load_dataset
from agrivln.world import generate_dataset


def _quantile_ms(values: list[float], p: float) -> float:
    return round(1000 * sorted(values)[int(p * (len(values) - 1))], 3)


def _weights(path: Path) -> int:
    model = onnx.load(str(path))
    count = 0
    for init in model.graph.initializer:
        n = 1
        for d in init.dims:
            n *= d
        count += n
    return count


def decision_time(name: str, frames: list[bytes], instruction: str, steps: int) -> dict[str, Any]:
    """Per-decision wall and CPU time of one checkpoint over ``steps`` frames."""
    agent = CompactAgent(checkpoint=name)
    policy = agent.policy

    async def go() -> tuple[list[float], list[float]]:
        first = Observation("timing", 0, 0, frames[0])
        await agent.start(EpisodeStart(instruction, "timing", "farm", first))
        wall, cpu = [], []
        for i in range(steps):
            obs = Observation("timing", 200 * i, i, frames[i % len(frames)])
            w, c = time.perf_counter(), time.process_time()
            await agent.act(obs)
            wall.append(time.perf_counter() - w)
            cpu.append(time.process_time() - c)
        return wall, cpu

    wall, cpu = asyncio.run(go())
    tokens = policy.encode(instruction)
    tensor = frame_tensor(frames[0], policy.width, policy.height)
    hidden = policy.initial_state()
    ort = []
    for _ in range(steps):
        w = time.perf_counter()
        if policy.modular:  # the network alone, its outputs checked
            policy.perceive(tensor, tokens)
        else:
            _, hidden = policy.step(tensor, tokens, hidden)
        ort.append(time.perf_counter() - w)
    return {
        "file_mb": round(policy.path.stat().st_size / 1e6, 3),
        "weights": _weights(policy.path),
        "input": f"{policy.width}x{policy.height}",
        "language": policy.language,
        "act_wall_median_ms": _quantile_ms(wall, 0.5),
        "act_wall_p95_ms": _quantile_ms(wall, 0.95),
        "act_cpu_median_ms": _quantile_ms(cpu, 0.5),
        "onnxruntime_wall_median_ms": _quantile_ms(ort, 0.5),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=Path, required=True, help="a 640x360 dataset folder")
    parser.add_argument("--steps", type=int, default=300, help="decisions timed per checkpoint")
    args = parser.parse_args()
    if not args.frames.is_dir():
        generate_dataset(args.frames, 6, seed=5, size=(640, 360), workers=1, progress=False)
    episodes = load_dataset(args.frames).episodes
    frames = [
        e.frames.jpeg(t)  # type: ignore[union-attr]
        for e in episodes
        for t in range(0, 200 * 20, 200)
        if e.frames is not None and e.frames.has(t)
    ]
    results = {
        name: decision_time(name, frames, episodes[0].instruction, args.steps)
        for name in SHIPPED_CHECKPOINTS
    }
    out = args.frames.parent / "compact-timing.json"
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(
        "| checkpoint | input | reads words | file (MB) | weights | act, median (ms) | "
        "act, p95 (ms) | act CPU, median (ms) | onnxruntime alone, median (ms) |"
    )
    print("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name, r in results.items():
        print(
            f"| {name} | {r['input']} | {'yes' if r['language'] else 'no'} | {r['file_mb']} | "
            f"{r['weights']:,} | {r['act_wall_median_ms']} | {r['act_wall_p95_ms']} | "
            f"{r['act_cpu_median_ms']} | {r['onnxruntime_wall_median_ms']} |"
        )


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    main()

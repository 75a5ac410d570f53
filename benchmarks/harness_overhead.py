"""Harness overhead: steps/s and ms of harness time per step with a zero-latency agent, and
memory over 1,560 synthetic episodes (goal: < 2 ms/step, flat memory).

    python benchmarks/harness_overhead.py [--episodes 1560] [--concurrency 8]

Everything but the agent is real: the replay session with early termination, the per-step
records, the atomic episode files (fsync, rename) and results.jsonl (fsync per line).
"""

from __future__ import annotations

import argparse
import asyncio
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _synthetic import ExpertAgent, make_episodes, open_run

from agrivln.evaluation import evaluate_async
from agrivln.protocol import ProtocolConfig


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


async def main(n: int, concurrency: int, trace: bool) -> None:
    episodes = make_episodes(n)
    with tempfile.TemporaryDirectory() as tmp:
        store = open_run(
            tmp, n, "expert-zero-latency", ProtocolConfig(), {"seed": 0, "concurrency": concurrency}
        )
        samples: list[tuple[int, float, float]] = []

        async def sample() -> None:
            while True:
                path = store.results_path
                done = len(path.read_bytes().splitlines()) if path.exists() else 0
                traced = tracemalloc.get_traced_memory()[0] / 2**20 if trace else float("nan")
                samples.append((done, _rss_mib(), traced))
                await asyncio.sleep(0.5)

        if trace:
            tracemalloc.start()
        sampler = asyncio.create_task(sample())
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        summary = await evaluate_async(
            episodes,
            ExpertAgent,
            store=store,
            concurrency=concurrency,
            progress=False,
            handle_signals=False,
        )
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        sampler.cancel()
        # The last sample is taken at the end (the sampler wakes every 0.5 s only).
        traced = tracemalloc.get_traced_memory()[0] / 2**20 if trace else float("nan")
        samples.append((summary.finished, _rss_mib(), traced))
        if trace:
            tracemalloc.stop()
    steps = summary.decision_calls
    print(f"episodes {summary.finished}, steps {steps}, wall {wall:.2f} s, cpu {cpu:.2f} s")
    print(
        f"steps/s {steps / wall:,.0f}; harness time per step {wall / steps * 1000:.3f} ms "
        f"(wall; cpu {cpu / steps * 1000:.3f} ms; tracemalloc {'on' if trace else 'off'})"
    )
    print("memory over the run (episodes done, RSS MiB, traced Python MiB):")
    shown = samples[:-1][:: max(1, (len(samples) - 1) // 8)] + samples[-1:]
    for done, rss, traced in shown:
        traced_text = f"{traced:6.2f}" if trace else "     -"
        print(f"  {done:5d}  {rss:7.1f}  {traced_text}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1560)
    parser.add_argument("--concurrency", type=int, default=8)
    parser.add_argument("--tracemalloc", action="store_true", help="also trace Python memory")
    args = parser.parse_args()
    asyncio.run(main(args.episodes, args.concurrency, args.tracemalloc))

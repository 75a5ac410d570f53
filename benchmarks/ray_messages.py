"""What one Ray message costs in CPU, on a local cluster as ``agrivln eval --ray`` uses it
(not a test).

    python benchmarks/ray_messages.py [--seconds 20] [--rate 50] [--payload 28000]

Two async actors of one CPU each (as the episode actors are), and the CPU of the whole
process tree (this process, the actors and Ray's services, read from ``/proc`` as
``ray_cost.py`` does) over ``--seconds``, in three states:

- ``idle``: the actors up, nothing sent (what a cluster costs per second by itself);
- ``stream``: each actor yields an item every 0.1 s on a streaming generator the driver
  reads (the shape of the episode actors' call reports);
- ``tasks``: the driver calls an actor method ``--rate`` times a second, alternating actors,
  each with a 557-byte argument (an episode's pickle) and returning ``--payload`` bytes (an
  episode's record as text), the method waiting 50 ms (a played episode's shape, without
  its model calls).

Printed: CPU ms per second in each state, and per message beyond the idle cluster's.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE)]

from _eval_runs import TreeCPU, box_load  # noqa: E402

EPISODE_BYTES = 557
"""The pickle of one synthetic episode of ``a2a_scale.dataset`` (its id, instruction,
labels and frames folder)."""


class _Actor:
    async def ping(self) -> int:
        return 1

    async def play(self, episode: bytes, payload: int) -> bytes:
        await asyncio.sleep(0.05)
        return b"x" * payload

    async def reports(self) -> Any:
        while True:
            await asyncio.sleep(0.1)
            yield {1: (900, 30, 1)}


def _cpu_over(seconds: float) -> float:
    """CPU seconds of this process's tree over ``seconds`` of wall time."""
    tree = TreeCPU(os.getpid(), period_s=0.05).start()
    before = tree.total_s
    time.sleep(seconds)
    tree.stop()  # its last reading at most 0.05 s before
    return tree.total_s - before


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--rate", type=float, default=50.0, help="tasks per second")
    parser.add_argument("--payload", type=int, default=28_000, help="bytes each task returns")
    args = parser.parse_args()
    import ray

    print(f"{box_load()} at the start")
    ray.init(include_dashboard=False)
    actor = ray.remote(num_cpus=1, max_concurrency=16)(_Actor)
    actors = [actor.remote() for _ in range(2)]
    ray.get([a.ping.remote() for a in actors])
    time.sleep(10)  # the cluster's start-up over
    idle = _cpu_over(args.seconds) / args.seconds

    stop = threading.Event()
    items = [0]

    async def read(handle: Any) -> None:
        async for ref in handle.reports.options(num_returns="streaming").remote():
            await ref
            items[0] += 1
            if stop.is_set():
                return

    def reader() -> None:
        async def both() -> None:
            await asyncio.gather(*(read(a) for a in actors))

        asyncio.run(both())

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    time.sleep(2)
    first = items[0]
    stream = _cpu_over(args.seconds) / args.seconds
    streamed = (items[0] - first) / args.seconds
    stop.set()
    thread.join(5)

    sent = [0]

    async def send(seconds: float) -> None:
        end = time.monotonic() + seconds
        pending: set[Any] = set()
        while time.monotonic() < end:
            handle = actors[sent[0] % 2]
            ref = handle.play.remote(b"e" * EPISODE_BYTES, args.payload)
            pending.add(asyncio.ensure_future(ref))
            sent[0] += 1
            await asyncio.sleep(1 / args.rate)
            pending = {p for p in pending if not p.done()}
        await asyncio.gather(*pending)

    def sender() -> None:
        asyncio.run(send(args.seconds + 4))

    thread = threading.Thread(target=sender, daemon=True)
    thread.start()
    time.sleep(2)
    first = sent[0]
    tasks = _cpu_over(args.seconds) / args.seconds
    rate = (sent[0] - first) / args.seconds
    thread.join()
    ray.shutdown()
    print(f"idle cluster (2 actors): {1000 * idle:.1f} CPU ms per s")
    print(
        f"report stream: {1000 * stream:.1f} CPU ms per s, {streamed:.1f} items/s: "
        f"{1000 * (stream - idle) / streamed:.2f} CPU ms per item beyond idle"
    )
    print(
        f"actor tasks: {1000 * tasks:.1f} CPU ms per s, {rate:.1f} tasks/s: "
        f"{1000 * (tasks - idle) / rate:.2f} CPU ms per task beyond idle"
    )
    print(box_load())


if __name__ == "__main__":
    main()

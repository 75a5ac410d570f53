"""The client's own cost per decision call, in one process and over Ray workers (not a test).

Run: ``python benchmarks/client_cost.py [--calls 600] [--workers 2]``. A decision call is what
an agent sends every 0.2 s: a prompt and one 640x360 JPEG frame read from disk, through
``load_model`` (the retry layer, the in-flight bound, the SDK; no cache), to an instant
OpenAI-compatible server (``tests/chat_server.py``) that runs in a process of its own, so the
CPU time counted is the client's only. Prints calls/s and CPU ms per call:

- one process, 8 calls in flight;
- Ray, N local worker tasks, each with its own model instance and 8 in flight (their CPU
  is what each task measured; the driver only waits).
"""

from __future__ import annotations

import argparse
import asyncio
import io
import multiprocessing as mp
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))


def _serve(queue) -> None:
    from chat_server import ChatServer

    server = ChatServer().start()
    queue.put(server.url)
    while True:
        time.sleep(3600)


def _frame() -> bytes:
    """A 640x360 JPEG with some texture (a frame's size on disk, about 40 KiB)."""
    import numpy as np
    from PIL import Image

    rng = np.random.default_rng(0)
    base = np.linspace(0, 255, 640, dtype=np.float32)[None, :, None]
    noise = rng.normal(0, 30, (360, 640, 3))
    pixels = np.clip(base + noise, 0, 255).astype("uint8")
    out = io.BytesIO()
    Image.fromarray(pixels).save(out, format="JPEG", quality=90)
    return out.getvalue()


def calls(url: str, n: int, in_flight: int = 8) -> tuple[int, float, float]:
    """``n`` decision calls at ``in_flight`` at once: (calls, wall s, CPU s of this process)."""
    from agrivln.models import Message, ModelSettings, load_model

    frame = _frame()
    model = load_model(
        "vllm:bench", ModelSettings(base_url=url, use_cache=False, max_in_flight=in_flight)
    )
    prompt = "You are walking down a row. Decide the next action. " * 20

    async def run() -> None:
        gate = asyncio.Semaphore(in_flight)

        async def one(i: int) -> None:
            async with gate:
                await model.chat([Message("user", f"{prompt} step {i}", images=(frame,))])

        await asyncio.gather(*(one(i) for i in range(n)))

    asyncio.run(run())  # warm-up: imports, connections
    cpu0, wall0 = time.process_time(), time.perf_counter()
    asyncio.run(run())
    return n, time.perf_counter() - wall0, time.process_time() - cpu0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--calls", type=int, default=600)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-ray", action="store_true")
    args = parser.parse_args()
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    server = ctx.Process(target=_serve, args=(queue,), daemon=True)
    server.start()
    url = queue.get(timeout=30)
    try:
        n, wall, cpu = calls(url, args.calls)
        print(
            f"one process: {n} calls in {wall:.2f} s = {n / wall:.0f} calls/s; "
            f"client CPU {1000 * cpu / n:.2f} ms per call"
        )
        if args.no_ray:
            return
        import ray

        ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
        task = ray.remote(num_cpus=1)(calls)
        ray.get([task.remote(url, 8) for _ in range(args.workers)])  # start the workers
        start = time.perf_counter()
        results = ray.get([task.remote(url, args.calls) for _ in range(args.workers)])
        wall = time.perf_counter() - start
        total = sum(r[0] for r in results)
        cpu = sum(r[2] for r in results)
        print(
            f"ray, {args.workers} local workers: {total} calls in {wall:.2f} s = "
            f"{total / wall:.0f} calls/s; client CPU {1000 * cpu / total:.2f} ms per call "
            "(each worker's own)"
        )
        ray.shutdown()
    finally:
        server.kill()


if __name__ == "__main__":
    main()

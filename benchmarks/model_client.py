"""Throughput of the OpenAI-compatible backend against the local chat server (not a test).

Run: ``python benchmarks/model_client.py``. Prints calls per second for a slow
server (50 ms per answer, 16 in flight) and an instant one (8 in flight), and the most
requests the server saw at once.
"""

from __future__ import annotations

import asyncio
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from agrivln.models import Message, ModelSettings, load_model
from chat_server import ChatServer


async def _run(model, n: int) -> None:
    await asyncio.gather(*(model.chat([Message("user", f"q{i}")]) for i in range(n)))


def main(n: int = 400) -> None:
    with ChatServer() as server:
        for in_flight, delay_s in [(16, 0.05), (8, 0.0)]:
            server.reset()
            server.delay_s = delay_s
            settings = ModelSettings(base_url=server.url, use_cache=False, max_in_flight=in_flight)
            model = load_model(f"vllm:bench{in_flight}", settings)
            start = time.perf_counter()
            asyncio.run(_run(model, n))
            took_s = time.perf_counter() - start
            print(
                f"max_in_flight={in_flight} server delay {delay_s * 1000:.0f} ms: {n} calls in "
                f"{took_s:.2f} s ({n / took_s:.0f} calls/s; ideal {n * delay_s / in_flight:.2f} s); "
                f"server saw at most {server.max_in_flight} at once"
            )


if __name__ == "__main__":
    main()

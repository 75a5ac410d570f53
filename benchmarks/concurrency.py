"""Concurrency: wall time of a run at concurrency 1, 8, 32 and 64 against a local
chat-completions server that waits a fixed delay per call, compared with the ideal.

    python benchmarks/concurrency.py [--episodes 64] [--delay 0.05] [--levels 1,8,32,64]

The whole stack runs: ``run_eval`` (what ``agrivln eval`` calls), the ``vlm`` agent, the
OpenAI-compatible backend (official SDK, retry layer, in-flight bound = concurrency), real
HTTP to ``tests/chat_server.py`` on 127.0.0.1, records on disk; the cache is off. The ideal is
``max(calls x delay / concurrency, longest episode's calls x delay)``.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests")]
import factory  # noqa: E402
from agrivln.evaluation import EvalOptions, run_eval  # noqa: E402
from chat_server import ChatServer  # noqa: E402


def dataset(root: Path, n: int) -> Path:
    """``n`` short episodes (13 decisions each with an always-FORWARD agent)."""
    specs = {
        f"farm_{i}": {
            "labels": [("[FORWARD]", 0.0, 2.4), ("[STOP]", 2.4, 3.0)],
            "instruction": f"Walk to the gate and stop there (episode {i}).",
        }
        for i in range(1, n + 1)
    }
    return factory.write_dataset(root, specs)


def tune(server: ChatServer) -> ChatServer:
    """Make the test server fit for load: a listen backlog of 256.

    ``http.server``'s listen backlog of 5 drops connections when 64 clients connect at once
    (each drop costs a 1 s SYN retry). (The server itself turns Nagle off.)
    """
    server._httpd.socket.listen(256)
    return server


def main(n: int, delay_s: float, levels: list[int]) -> None:
    os.environ["OPENAI_API_KEY"] = "benchmark"
    os.environ.pop("OPENAI_BASE_URL", None)
    with tempfile.TemporaryDirectory() as tmp, ChatServer() as server:
        tune(server)
        root = dataset(Path(tmp) / "ds", n)
        server.default_text = "<thought>row ahead</thought> <action>[FORWARD]</action>"
        server.delay_s = delay_s
        print(f"{n} episodes, {delay_s * 1000:.0f} ms per call")
        print(
            "| concurrency | calls | wall s | ideal s | speed-up vs 1 | ideal speed-up | "
            "efficiency | server max in flight |"
        )
        print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        base = None
        for level in levels:
            server.reset()
            server.default_text = "<thought>row ahead</thought> <action>[FORWARD]</action>"
            server.delay_s = delay_s
            options = EvalOptions(
                dataset=root,
                method="vlm",
                vlm=f"openai:bench-c{level}",
                out=Path(tmp) / f"run{level}",
                concurrency=level,
                use_cache=False,
                base_url=server.url,
                progress=False,
            )
            t0 = time.perf_counter()
            summary = run_eval(options, log=io.StringIO())
            wall = time.perf_counter() - t0
            rows = [json.loads(x) for x in (options.out / "results.jsonl").read_text().splitlines()]
            longest = max(r["model_calls"] for r in rows)
            ideal = max(summary.model_calls * delay_s / level, longest * delay_s)
            base = base or wall
            base_ideal = summary.model_calls * delay_s
            print(
                f"| {level} | {summary.model_calls} | {wall:.2f} | {ideal:.2f} | "
                f"{base / wall:.1f}x | {base_ideal / ideal:.1f}x | {ideal / wall:.0%} | "
                f"{server.max_in_flight} |"
            )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--delay", type=float, default=0.05)
    parser.add_argument("--levels", default="1,8,32,64")
    args = parser.parse_args()
    main(args.episodes, args.delay, [int(x) for x in args.levels.split(",")])

"""Concurrency: a run at several concurrency levels against a server that waits a fixed
delay per call, compared with the ideal (not a test).

    python benchmarks/concurrency.py [--episodes 64] [--delay 0.05] [--levels 1,8,16,32,64]
        [--repeat 1] [--reference] [--verdict]

The whole stack runs: ``run_eval`` (what ``agrivln eval`` calls), the ``vlm`` agent, the
OpenAI-compatible backend (the HTTP client, the retry layer, the in-flight bound set to the
concurrency), real HTTP on 127.0.0.1 to the lean benchmark server (``_bench_server.py``, a
process of its own, which waits ``--delay`` before each answer), records on disk; the cache is
off. Every step sends its own 640x360 frame (``_frames.py``: no two frame files are the same
bytes). The ideal is ``max(calls x delay / concurrency, longest episode's calls x delay)``;
efficiency is ideal over wall time. CPU per call is this process's CPU time (the client's:
the server runs elsewhere) over the calls.

``--reference`` runs, after each agrivln run and against the same server, the same calls from
a bare client (``reference_run``: one asyncio task per episode slot, one keep-alive connection
each, the frame file read, base64 and JSON, one write, the reply's JSON read; no harness,
agent, retry layer or record): what this box allows any Python client at that concurrency.
The ratio of the two efficiencies, taken moments apart under the same load, is agrivln's own
share of the loss; on a busy box it holds where the absolute figure does not. ``--verdict``
ends with the efficiency at 8 in flight against issue 26's bar (90 % of ideal), the box
judged by the load before the first run (this benchmark's own client and server raise it
past half of two cores while they run) and the load at the end beside it.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import io
import json
import os
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE)]

from _bench_server import start_server  # noqa: E402
from _eval_runs import box_load, load_now, verdict  # noqa: E402
from _frames import write_dataset  # noqa: E402

from agrivln.evaluation import EvalOptions, run_eval  # noqa: E402


def dataset(root: Path, n: int) -> Path:
    """``n`` short episodes (13 decisions each with an always-FORWARD agent)."""
    labels = [("[FORWARD]", 0.0, 2.4), ("[STOP]", 2.4, 3.0)]
    return write_dataset(
        root,
        {
            f"farm_{i}": (f"Walk to the gate and stop there (episode {i}).", labels)
            for i in range(1, n + 1)
        },
    )


EFFICIENCY_BAR = 0.90
"""Issue 26's bar: 90 % of ideal at 8 in flight against a 50 ms server."""
CALLS_PER_EPISODE = 13
"""The decisions of one episode of :func:`dataset` (frames 0.0 to 2.4 s, always FORWARD)."""


def reference_run(root: Path, url: str, level: int) -> tuple[float, float, int]:
    """The same calls from a bare client: (wall s, CPU s, calls). ``level`` tasks take the
    episodes in turn; each call reads its frame file, sends the frame as a JPEG data URL in
    one JSON body over the task's keep-alive connection and reads the reply's JSON."""
    host, port = url.split("//", 1)[1].split("/", 1)[0].split(":")
    episodes = sorted(p for p in root.iterdir() if p.is_dir())
    instruction = "Walk to the gate and stop there."
    names = [f"frame_{t // 1000}'{(t % 1000) // 100}.jpg" for t in range(0, 2600, 200)]

    async def run() -> int:
        todo = list(reversed(episodes))
        calls = 0

        async def worker() -> None:
            nonlocal calls
            reader, writer = await asyncio.open_connection(host, int(port))
            writer.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            while todo:
                folder = todo.pop()
                for name in names:
                    frame = (folder / "frames" / name).read_bytes()
                    body = json.dumps(
                        {
                            "model": "bench",
                            "temperature": 0.0,
                            "messages": [
                                {
                                    "role": "user",
                                    "content": [
                                        {"type": "text", "text": instruction},
                                        {
                                            "type": "image_url",
                                            "image_url": {
                                                "url": "data:image/jpeg;base64,"
                                                + base64.b64encode(frame).decode()
                                            },
                                        },
                                    ],
                                }
                            ],
                        }
                    ).encode()
                    writer.write(
                        b"POST /v1/chat/completions HTTP/1.1\r\nHost: %s\r\n"
                        b"Content-Type: application/json\r\nContent-Length: %d\r\n\r\n"
                        % (host.encode(), len(body))
                        + body
                    )
                    head = await reader.readuntil(b"\r\n\r\n")
                    length = int(head.lower().split(b"content-length:", 1)[1].split(b"\r\n")[0])
                    reply = json.loads(await reader.readexactly(length))
                    assert reply["choices"][0]["message"]["content"]
                    calls += 1
            writer.close()

        await asyncio.gather(*(worker() for _ in range(min(level, len(episodes)))))
        return calls

    cpu0, t0 = time.process_time(), time.perf_counter()
    calls = asyncio.run(run())
    return time.perf_counter() - t0, time.process_time() - cpu0, calls


def main(
    n: int,
    delay_s: float,
    levels: list[int],
    repeat: int,
    reference: bool = False,
    show_verdict: bool = False,
) -> None:
    os.environ["OPENAI_API_KEY"] = "benchmark"
    os.environ.pop("OPENAI_BASE_URL", None)
    before = load_now()  # the box judged before our own runs raise the load
    with tempfile.TemporaryDirectory() as tmp, start_server(delay_s) as server:
        root = dataset(Path(tmp) / "ds", n)
        print(f"{n} episodes, {delay_s * 1000:.0f} ms per call; {box_load(before)}")
        print(
            "| client | concurrency | calls | wall s | ideal s | efficiency | calls/s | "
            "client CPU ms per call | server max in flight |"
        )
        print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        at_8: list[float] = []
        for level in levels:
            ratios = []
            for r in range(repeat):
                server.reset()
                options = EvalOptions(
                    dataset=root,
                    method="vlm",
                    vlm=f"openai:bench-c{level}",
                    out=Path(tmp) / f"run{level}-{r}",
                    concurrency=level,
                    use_cache=False,
                    base_url=server.url,
                    progress=False,
                )
                cpu0, t0 = time.process_time(), time.perf_counter()
                summary = run_eval(options, log=io.StringIO())
                wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
                lines = (options.out / "results.jsonl").read_text().splitlines()
                longest = max(json.loads(x)["model_calls"] for x in lines)
                calls = summary.model_calls
                ideal = max(calls * delay_s / level, longest * delay_s)
                if level == 8:
                    at_8.append(ideal / wall)
                print(
                    f"| agrivln | {level} | {calls} | {wall:.2f} | {ideal:.2f} | "
                    f"{ideal / wall:.0%} | {calls / wall:.0f} | {1000 * cpu / calls:.2f} | "
                    f"{server.stats()['max_in_flight']} |",
                    flush=True,
                )
                if not reference:
                    continue
                server.reset()
                ref_wall, ref_cpu, ref_calls = reference_run(root, server.url, level)
                ref_ideal = max(ref_calls * delay_s / level, CALLS_PER_EPISODE * delay_s)
                ratios.append((ideal / wall) / (ref_ideal / ref_wall))
                print(
                    f"| reference | {level} | {ref_calls} | {ref_wall:.2f} | {ref_ideal:.2f} | "
                    f"{ref_ideal / ref_wall:.0%} | {ref_calls / ref_wall:.0f} | "
                    f"{1000 * ref_cpu / ref_calls:.2f} | {server.stats()['max_in_flight']} |",
                    flush=True,
                )
            if ratios:
                print(
                    f"| agrivln / reference | {level} | | | | "
                    f"{statistics.median(ratios):.2f} (of {len(ratios)}) | | | |",
                    flush=True,
                )
        print(box_load())
        if show_verdict and at_8:
            print(
                verdict(
                    f"efficiency at 8 in flight (median of {len(at_8)})",
                    100 * statistics.median(at_8),
                    100 * EFFICIENCY_BAR,
                    "%",
                    at_most=False,
                    before=before,
                )
            )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--delay", type=float, default=0.05)
    parser.add_argument("--levels", default="1,8,16,32,64")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--reference", action="store_true", help="a bare client after each run")
    parser.add_argument("--verdict", action="store_true", help="the figure at 8 against 90 %%")
    args = parser.parse_args()
    main(
        args.episodes,
        args.delay,
        [int(x) for x in args.levels.split(",")],
        args.repeat,
        reference=args.reference,
        show_verdict=args.verdict,
    )

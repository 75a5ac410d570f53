"""The client's CPU per decision call, with a different frame at every call (not a test).

    python benchmarks/client_cost.py [--dataset DIR] [--method vlm,agrivln] [--big 24]
        [--small 4] [--calls 800] [--repeat 3] [--ray] [--skip-model] [--verdict]
        [--src PATH ...]

Every call carries its own 640x360 JPEG (a memo of one frame cannot make the figure), and the
server is the lean benchmark server (``_bench_server.py``) in a process of its own, so the CPU
counted is the client's. Two parts, each repeated ``--repeat`` times, alternating:

1. **Model layer, one process**: ``--calls`` decision calls (the ``decision_instruction``
   prompt and one frame) through ``load_model`` (the retry layer, the in-flight bound, the
   HTTP client; no cache), 8 in flight; and, in the same process, the same requests sent by a
   bare reference client (the SDK's own HTTP library posting the same JSON, reading the reply
   JSON: the floor of any client on it). CPU per call is this process's CPU time over the
   calls; the ratio to the reference does not depend on how busy the machine is.
2. **``agrivln eval`` as a user runs it** (a child process; ``--dataset`` needed, a different
   frame at every step, such as ``agrivln world generate --out DIR --episodes 24 --size
   640x360``): CPU of the process tree per call, marginal between a ``--big`` and a
   ``--small`` run (imports and start-up cancel out), the CPU per call of the big run's
   steady middle (from 15 % to 85 % of its results lines: no start-up at all, which on a busy
   box is steadier than the difference of two runs), and calls per second of the big run;
   ``--ray`` adds the same runs with ``--ray`` (a local cluster per run: the driver's, the
   workers' and Ray's own processes' CPU, each counted). The large and small runs are the
   loop ``client_profile.py`` runs too (``_eval_runs.large_and_small``).

``--src PATH`` (repeatable) runs the eval part with each checkout's ``src`` in turn, every
repeat running each tree once, back to back, so that a change is measured against main's
code at the same moment: each tree's rows, then each tree against the first (the marginals
of the medians, and the steady middles repeat by repeat: on a busy box the ratio is the
figure, not the milliseconds).

``--verdict`` ends with each method's figure against issue 26's bar (at most 1.0 ms a call):
the marginal as the issue defines it (a 24- and a 4-episode run), of the median large and
the median small run (``marginal_of_medians``: on 300 calls one start-up a few tenths of a
second slower moves a pair's marginal by half a millisecond), then the steady middle as a
second figure. The box is judged by the load taken before the first run (the benchmark's own
client and server raise it past half of two cores while they run); on a busy box the line
says so, since the bar is for a quiet one.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE)]

from _bench_server import start_server  # noqa: E402
from _eval_runs import (  # noqa: E402
    RunCost,
    box_load,
    large_and_small,
    load_now,
    marginal,
    verdict,
)
from _frames import base_frames, tagged  # noqa: E402

CPU_BAR_MS = 1.0
"""Issue 26's bar: at most this much client CPU per decision call, marginal, one process."""


def distinct_frames(n: int, dataset: Path | None) -> list[bytes]:
    """``n`` different 640x360 JPEGs' bytes: the dataset's frames, else made here; each one
    tagged with its index (``_frames.tagged``), so no two calls send the same bytes."""
    if dataset is not None:
        files = sorted(dataset.glob("*/frames/*.jpg"))
        if not files:
            raise SystemExit(f"--dataset {dataset}: no frames in it")
        sources = [files[i % len(files)].read_bytes() for i in range(min(n, len(files)))]
    else:
        sources = base_frames()
    return [tagged(sources[i % len(sources)], f"call {i}") for i in range(n)]


def _instruction() -> str:
    return (
        "Walk forward along the row of lettuce until you reach the red watering can, then "
        "turn left and stop in front of the wooden gate."
    )


def model_layer(url: str, frames: list[bytes], in_flight: int = 8) -> tuple[float, float]:
    """The decision calls through ``load_model``: (CPU ms per call, calls per second)."""
    from agrivln.agents import load_prompt
    from agrivln.models import GenerationConfig, ModelSettings, load_model

    template = load_prompt("decision_instruction")
    model = load_model(
        "vllm:bench", ModelSettings(base_url=url, use_cache=False, max_in_flight=in_flight)
    )
    config = GenerationConfig(temperature=0.0, max_tokens=512)

    async def run(batch: list[bytes]) -> None:
        gate = asyncio.Semaphore(in_flight)

        async def one(frame: bytes) -> None:
            async with gate:
                messages = template.render(images=(frame,), instruction=_instruction())
                await model.chat(messages, config=config)

        await asyncio.gather(*(one(f) for f in batch))

    return _timed(run, frames)


def reference(url: str, frames: list[bytes], in_flight: int = 8) -> tuple[float, float]:
    """The same requests from a bare client: JSON with the frame as a data URL, posted with
    the SDK's HTTP library, the reply's JSON read. (CPU ms per call, calls per second)."""
    import base64

    from agrivln.agents import load_prompt

    try:
        import httpx2 as httpx  # the openai SDK's HTTP library (httpx's successor)
    except ImportError:
        import httpx  # type: ignore[no-redef]

    template = load_prompt("decision_instruction")

    async def run(batch: list[bytes]) -> None:
        gate = asyncio.Semaphore(in_flight)
        async with httpx.AsyncClient(base_url=url, timeout=60) as client:

            async def one(frame: bytes) -> None:
                async with gate:
                    messages = template.render(images=(frame,), instruction=_instruction())
                    body = {
                        "model": "bench",
                        "temperature": 0.0,
                        "max_tokens": 512,
                        "messages": [
                            {"role": m.role, "content": m.text}
                            if not m.images
                            else {
                                "role": m.role,
                                "content": [
                                    {"type": "text", "text": m.text},
                                    {
                                        "type": "image_url",
                                        "image_url": {
                                            "url": "data:image/jpeg;base64,"
                                            + base64.b64encode(m.images[0]).decode()
                                        },
                                    },
                                ],
                            }
                            for m in messages
                        ],
                    }
                    reply = await client.post(
                        "/chat/completions",
                        content=json.dumps(body).encode(),
                        headers={"Content-Type": "application/json"},
                    )
                    json.loads(reply.content)["choices"][0]["message"]["content"]

            await asyncio.gather(*(one(f) for f in batch))

    return _timed(run, frames)


def _timed(run, frames: list[bytes]) -> tuple[float, float]:
    asyncio.run(run(frames[:16]))  # warm-up: imports, the first connections
    cpu0, wall0 = time.process_time(), time.perf_counter()
    asyncio.run(run(frames))
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return 1000 * cpu / len(frames), len(frames) / wall


def marginal_of_medians(bigs: list[RunCost], smalls: list[RunCost]) -> float:
    """The issue's marginal (CPU per call between a large and a small run) of the median
    large and the median small run: one run whose start-up took a few tenths of a second
    more (a page fault storm, a scheduler's whim) moves a pair's marginal by as much as the
    whole figure on a run of 300 calls, and the median of the runs leaves it out. Every run
    of a method makes the same calls (the same episodes, the same canned answers)."""
    big_cpu = statistics.median(r.cpu_s for r in bigs)
    small_cpu = statistics.median(r.cpu_s for r in smalls)
    calls = statistics.median(r.calls for r in bigs) - statistics.median(r.calls for r in smalls)
    if calls <= 0:
        raise ValueError("the large runs made no more calls than the small ones")
    return 1000 * (big_cpu - small_cpu) / calls


def _tree_env(tree: Path | None) -> dict[str, str] | None:
    """The environment of an eval run of another checkout's ``src`` (``--src``)."""
    if tree is None:
        return None
    return {"PYTHONPATH": os.pathsep.join(p for p in (str(tree), os.environ.get("PYTHONPATH")) if p)}


def _figures(
    name: str, pairs: list[tuple[RunCost, RunCost]]
) -> tuple[str, float, list[float], list[float]]:
    """One tree's runs of one mode: its table row (after the first cell), the marginal of
    the medians, each pair's marginal, each large run's steady middle."""
    per_call, shares, rates, middle = [], [], [], []
    for big, small in pairs:
        per_call.append(marginal(big, small))
        calls = big.calls - small.calls
        shares.append(
            {
                k: 1000 * (big.cpu_by_kind.get(k, 0) - small.cpu_by_kind.get(k, 0)) / calls
                for k in ("driver", "ray workers", "ray services")
            }
        )
        rates.append(big.calls_per_s)
        if big.window is not None:
            middle.append(big.window.ms_per_call())
    robust = marginal_of_medians([b for b, _ in pairs], [s for _, s in pairs])
    row = (
        f"{_spread(per_call)} | "
        + " | ".join(
            _spread([s[k] for s in shares]) for k in ("driver", "ray workers", "ray services")
        )
        + f" | {_spread(middle) if middle else '-'} | {_spread(rates)} | {pairs[-1][0].calls} |"
    )
    return row, robust, per_call, middle


def _print_ratios(
    name: str,
    trees: list[Path | None],
    figures: dict[Path | None, tuple[str, float, list[float], list[float]]],
) -> None:
    """Each tree against the first (``--src`` given first): the marginals of the medians,
    and the steady middles repeat by repeat (the two runs of a repeat ran back to back, at
    the same load: the ratio is the steadier figure on a busy box)."""
    _, base_robust, _, base_middle = figures[trees[0]]
    for tree in trees[1:]:
        _, robust, _, middle = figures[tree]
        pairs = [m / b for m, b in zip(middle, base_middle, strict=False) if b > 0]
        print(
            f"ratio {tree} / {trees[0]} ({name}): marginal of the medians "
            f"{robust / base_robust:.2f}; steady middle, repeat by repeat "
            f"{' '.join(f'{r:.2f}' for r in pairs)} (median {_spread(pairs) if pairs else '-'})",
            flush=True,
        )


def _spread(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{statistics.median(values):.3f} (min {min(values):.3f}, max {max(values):.3f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, default=None)
    parser.add_argument("--method", default="vlm,agrivln")
    parser.add_argument("--big", type=int, default=24, help="episodes of the large eval run")
    parser.add_argument("--small", type=int, default=4, help="episodes of the small eval run")
    parser.add_argument("--calls", type=int, default=800, help="calls of the model-layer part")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--ray", action="store_true", help="also the eval runs with --ray")
    parser.add_argument("--skip-model", action="store_true", help="only the eval part")
    parser.add_argument(
        "--src",
        type=Path,
        action="append",
        default=None,
        help="a checkout's src to run the eval part with (repeatable; every repeat runs each "
        "tree back to back, and each is given against the first); the verdict is the last's",
    )
    parser.add_argument(
        "--verdict",
        action="store_true",
        help=f"end with each method's figure against issue 26's bar ({CPU_BAR_MS:g} ms a call)",
    )
    args = parser.parse_args()
    before = load_now()  # the box judged before our own runs raise the load
    print(f"{box_load(before)} at the start")
    with start_server() as server, tempfile.TemporaryDirectory() as tmp:
        if not args.skip_model:
            frames = distinct_frames(args.calls, args.dataset)
            kib = sum(map(len, frames)) / len(frames) / 1024
            print(f"\nmodel layer: {args.calls} calls, distinct frames of {kib:.0f} KiB on average")
            ours, refs = [], []
            for _ in range(args.repeat):
                ours.append(model_layer(server.url, frames))
                refs.append(reference(server.url, frames))
            print("| client | CPU ms per call | calls/s |")
            print("| --- | ---: | ---: |")
            print(
                f"| agrivln (load_model) | {_spread([c for c, _ in ours])} | "
                f"{_spread([r for _, r in ours])} |"
            )
            print(
                f"| reference (bare HTTP) | {_spread([c for c, _ in refs])} | "
                f"{_spread([r for _, r in refs])} |"
            )
            ratios = [o[0] / r[0] for o, r in zip(ours, refs, strict=True)]
            print(f"ratio agrivln / reference (CPU per call): {_spread(ratios)}; {box_load()}")
        if args.dataset is None:
            return
        modes = [("local", [])] + ([("ray", ["--ray"])] if args.ray else [])
        trees = [src.resolve() for src in args.src] if args.src else [None]
        local: dict[str, tuple[float, list[float], list[float]]] = {}
        for method in args.method.split(","):
            print(f"\neval --method {method}: marginal CPU per call ({args.big} - {args.small})")
            print(
                "| run | CPU ms per call | of which driver | workers | Ray services | "
                "steady middle, CPU ms per call | calls/s (big run) | calls (big) |"
            )
            print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
            for name, extra in modes:
                runs: dict[Path | None, list[tuple[RunCost, RunCost]]] = {t: [] for t in trees}
                for _ in range(args.repeat):
                    for tree in trees:  # every tree once a repeat, back to back
                        runs[tree].append(
                            large_and_small(
                                args.dataset,
                                server.url,
                                method,
                                (args.big, args.small),
                                Path(tmp),
                                extra=extra,
                                env=_tree_env(tree),
                            )
                        )
                figures = {t: _figures(name, pairs) for t, pairs in runs.items()}
                for tree, (row, robust, per_call, middle) in figures.items():
                    label = name if tree is None else f"{name}, {tree}"
                    print(f"| {label} | {row}", flush=True)
                    print(
                        f"marginal of the medians ({label}: median CPU of the {len(per_call)} "
                        f"large runs less that of the {len(per_call)} small ones, over the calls "
                        f"between): {robust:.3f} ms per call",
                        flush=True,
                    )
                    if name == "local" and tree == trees[-1]:
                        local[method] = (robust, per_call, middle)
                if len(trees) > 1:
                    _print_ratios(name, trees, figures)
            print(box_load())
        if args.verdict:
            print()
            for method, (robust, per_call, middle) in local.items():
                print(
                    verdict(
                        f"eval --method {method}, client CPU per call, marginal "
                        f"({args.big} - {args.small} episodes, the medians of {len(per_call)} "
                        "runs each)",
                        robust,
                        CPU_BAR_MS,
                        "ms",
                        at_most=True,
                        before=before,
                    )
                )
                if middle:
                    print(
                        verdict(
                            f"eval --method {method}, client CPU per call in the steady middle "
                            f"of the {args.big}-episode run (a second figure; median of "
                            f"{len(middle)})",
                            statistics.median(middle),
                            CPU_BAR_MS,
                            "ms",
                            at_most=True,
                            before=before,
                        )
                    )


if __name__ == "__main__":
    main()

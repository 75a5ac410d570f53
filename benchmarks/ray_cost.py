"""``agrivln eval --ray`` as a user runs it, against the same run without Ray (not a test).

    python benchmarks/ray_cost.py [--episodes 120] [--servers 3] [--concurrency 8]
        [--repeat 2] [--delay 0.0] [--data DIR] [--ray-workers N] [--src PATH ...]

``--episodes`` synthetic episodes (``a2a_scale.dataset``: spread over the scenes as A2A is,
6 to 40 s, a different 640x360 JPEG's bytes at every frame), played by ``agrivln eval
--method vlm`` in a child process against ``--servers`` lean benchmark servers
(``_bench_server.py``, each in its own process, ``--base-url`` once per server), the cache
off, first without ``--ray`` and then with it (a local Ray cluster started by the command,
as a user's first run starts one), ``--repeat`` times, alternating.

For each run: the CPU of the whole process tree (``agrivln eval``, and with ``--ray`` the Ray
actors and Ray's own processes, read from ``/proc``) per model call, over the steady middle
of the run (from the moment 15 % of the episodes were recorded to the moment 85 % were:
start-up, Ray's included, left out; a start-up of 10 to 20 CPU-s would otherwise make the
figure) and over the whole run; calls per second in that middle; and each server's share of
the calls.

``--src`` runs the same pairs with another checkout's ``src`` on ``PYTHONPATH`` (the driver's
and so a local cluster's actors'; each path given is one code, in turn within each repeat,
the order reversed every other repeat: the code before a change beside the code after it,
on the same data, servers and load).

It ends with ``verdict:`` lines, per code: issue 25's bar (``--ray`` at most 1.5 times the
CPU per call of the run without it), for the median ratio of the pairs in the steady middle
and over the whole run, MET or MISSED, with the load average before the first run; a box
whose 1- or 5-minute load was at least half its cores then is too busy to judge (the
benchmark's own processes raise the load while it runs, so the load at its end says little).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from contextlib import ExitStack
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE)]

from _bench_server import start_server  # noqa: E402
from _eval_runs import RunCost, box_load, eval_command, load_now, run_measured, verdict  # noqa: E402
from a2a_scale import dataset  # noqa: E402

WINDOW = (0.15, 0.85)
RATIO_BAR = 1.5
"""Issue 25: ``--ray`` costs at most this many times the CPU per call of a run without it."""


def _median(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.2f}"
    return f"{statistics.median(values):.2f} ({min(values):.2f} to {max(values):.2f})"


def _by(cpu: dict[str, float] | None) -> str:
    """CPU seconds by process, largest first."""
    if not cpu:
        return "none"
    parts = sorted(cpu.items(), key=lambda kv: -kv[1])
    return f"{sum(cpu.values()):.1f} = " + ", ".join(f"{k} {v:.2f}" for k, v in parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=120)
    parser.add_argument("--servers", type=int, default=3)
    parser.add_argument("--concurrency", type=int, default=8)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--delay", type=float, default=0.0, help="seconds before each answer")
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "ray-cost")
    parser.add_argument("--ray-workers", type=int, default=None)
    parser.add_argument(
        "--src", type=Path, action="append", default=None, help="a checkout's src (repeatable)"
    )
    args = parser.parse_args()
    root = dataset(args.data / f"ds{args.episodes}", args.episodes)
    ray_flags = ["--ray"] + (["--ray-workers", str(args.ray_workers)] if args.ray_workers else [])
    modes = [("local", []), ("ray", ray_flags)]
    codes = [p.resolve() for p in args.src] if args.src else [None]
    results: dict[tuple[Path | None, str], list] = {(c, m): [] for c in codes for m, _ in modes}
    before = load_now()
    print(f"{box_load(before)} at the start; {args.episodes} episodes, {args.servers} server(s)")
    with ExitStack() as stack, tempfile.TemporaryDirectory() as tmp:
        servers = [stack.enter_context(start_server(args.delay)) for _ in range(args.servers)]
        urls = [s.url for s in servers]
        for r in range(args.repeat):
            # The codes' order turns each repeat: none is always the first run of a pair.
            for code in codes if r % 2 == 0 else codes[::-1]:
                c = codes.index(code)
                env = _code_env(code)
                for name, extra in modes:
                    label = name if code is None else f"{name} [{code}]"
                    out = Path(tmp) / f"{name}-{c}-{r}"
                    for server in servers:
                        server.reset()
                    cmd = eval_command(
                        root, out, urls, method="vlm", concurrency=args.concurrency, extra=extra
                    )
                    log = Path(tmp) / f"{name}-{c}-{r}.log"
                    cost = run_measured(cmd, out, env=env, log=log, window=WINDOW)
                    if cost.exit_code != 0 or cost.errors or cost.window is None:
                        raise SystemExit(f"{label} run failed:\n{log.read_text()[-3000:]}")
                    shares = [s.stats()["requests"] for s in servers]
                    results[(code, name)].append((cost, shares))
                    _report(f"{label} #{r + 1}", cost, shares)
    for code in codes:
        _summary(code, results[(code, "local")], results[(code, "ray")])
    print(box_load())
    print()
    for code in codes:
        _verdicts(code, results[(code, "local")], results[(code, "ray")], before)


def _code_env(code: Path | None) -> dict[str, str] | None:
    """The environment that runs ``code`` (a checkout's ``src``) first on ``PYTHONPATH``."""
    if code is None:
        return None
    return {"PYTHONPATH": os.pathsep.join([str(code), os.environ.get("PYTHONPATH", "")])}


def _report(label: str, cost: RunCost, shares: list[int]) -> None:
    w = cost.window
    assert w is not None
    print(
        f"{label}: {w.ms_per_call():.2f} CPU ms/call in the middle "
        f"({w.calls} calls, {w.calls_per_s:.0f} calls/s; driver "
        f"{w.ms_per_call('driver'):.2f}, actors {w.ms_per_call('ray workers'):.2f}, "
        f"Ray services {w.ms_per_call('ray services'):.2f}); whole run "
        f"{1000 * cost.cpu_s / cost.calls:.2f} ms/call over {cost.calls} calls in "
        f"{cost.wall_s:.0f} s; servers {shares}; {box_load()}",
        flush=True,
    )
    fixed = cost.cpu_s - w.ms_per_call() * cost.calls / 1000
    print(
        f"  start-up (CPU-s up to the first result): {_by(cost.startup_by_process)}"
        f"\n  whole run (CPU-s): {_by(cost.cpu_by_process)}; beyond the middle's "
        f"rate times the calls: {fixed:.1f} CPU-s",
        flush=True,
    )


Runs = list[tuple[RunCost, list[int]]]


def _ratios(local: Runs, ray: Runs) -> tuple[list[float], list[float]]:
    """``--ray`` over local, pair by pair: CPU per call in the middle, and over whole runs."""
    middle = [
        r.window.ms_per_call() / lo.window.ms_per_call()  # type: ignore[union-attr]
        for (r, _), (lo, _) in zip(ray, local, strict=True)
    ]
    whole = [
        (r.cpu_s / r.calls) / (lo.cpu_s / lo.calls)
        for (r, _), (lo, _) in zip(ray, local, strict=True)
    ]
    return middle, whole


def _summary(code: Path | None, local: Runs, ray: Runs) -> None:
    print()
    if code is not None:
        print(f"code: {code}")
    print(
        "| run | CPU ms per call, middle | driver | actors | Ray services | calls/s, middle "
        "| CPU ms per call, whole run | least server share |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name, runs in (("local", local), ("ray", ray)):
        windows = [c.window for c, _ in runs]
        print(
            f"| {name} | {_median([w.ms_per_call() for w in windows])} | "
            + " | ".join(
                _median([w.ms_per_call(k) for w in windows])
                for k in ("driver", "ray workers", "ray services")
            )
            + f" | {_median([w.calls_per_s for w in windows])} | "
            f"{_median([1000 * c.cpu_s / c.calls for c, _ in runs])} | "
            f"{_median([min(s) / sum(s) for _, s in runs])} |"
        )
    middle, whole = _ratios(local, ray)
    print(f"\n--ray over local, CPU per call in the middle, pair by pair: {_median(middle)}")
    print(f"--ray over local, CPU per call over the whole run, pair by pair: {_median(whole)}")


def _verdicts(code: Path | None, local: Runs, ray: Runs, before: tuple[float, float]) -> None:
    middle, whole = _ratios(local, ray)
    of = "" if code is None else f" [{code}]"
    runs = f"{len(middle)} pair(s) of {local[0][0].calls} calls"
    for what, values in (("in the steady middle", middle), ("over the whole run", whole)):
        print(
            verdict(
                f"--ray over local{of}, CPU per call {what} (median of {runs})",
                statistics.median(values),
                RATIO_BAR,
                "times",
                at_most=True,
                before=before,
            )
        )


if __name__ == "__main__":
    main()

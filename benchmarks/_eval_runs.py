"""``agrivln eval`` as a user runs it, in a child process, with its CPU counted (benchmarks).

Shared by ``client_cost.py``, ``client_profile.py`` and ``a2a_scale.py``:

- :func:`eval_command`: the command line of one run against the benchmark server
  (``_bench_server.py``) with the cache off and no progress bar;
- :func:`run_measured`: runs it and returns its wall time, the CPU seconds of its whole
  process tree (the driver and, with ``--ray``, the Ray processes it started: read from
  ``/proc`` while it runs, so processes that end before it are counted up to their last
  reading), and the calls it made (from ``results.jsonl``);
- :func:`marginal`: the CPU per call of the difference between a large and a small run, which
  leaves out what does not grow with the calls (imports, start-up, Ray's own start);
- :func:`large_and_small`: the one loop of ``client_cost.py`` and ``client_profile.py``: a
  method's large and small run, each measured (and, for the profile, run under py-spy).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

_TICK = os.sysconf("SC_CLK_TCK")
_RUN = "import sys; from agrivln.cli import main; sys.argv[0] = 'agrivln'; main()"


def eval_command(
    dataset: Path,
    out: Path,
    url: str | list[str],
    *,
    method: str = "vlm",
    limit: int | None = None,
    concurrency: int = 8,
    extra: list[str] | tuple[str, ...] = (),
) -> list[str]:
    """``agrivln eval`` against the benchmark server (``openai:bench`` as both models)."""
    urls = [url] if isinstance(url, str) else list(url)
    cmd = [sys.executable, "-c", _RUN, "eval", "--dataset", str(dataset), "--method", method]
    cmd += ["--vlm", "openai:bench", "--out", str(out), "--no-cache", "--no-progress"]
    if method != "vlm":
        cmd += ["--llm", "openai:bench"]
    for u in urls:
        cmd += ["--base-url", u]
    cmd += ["--concurrency", str(concurrency)]
    if limit is not None:
        cmd += ["--limit", str(limit)]
    return cmd + list(extra)


def _children() -> dict[int, list[int]]:
    tree: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as handle:
                stat = handle.read()
        except OSError:
            continue
        fields = stat[stat.rfind(b")") + 2 :].split()
        tree.setdefault(int(fields[1]), []).append(int(name))
    return tree


def _cpu_s(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/stat", "rb") as handle:
            stat = handle.read()
    except OSError:
        return None
    fields = stat[stat.rfind(b")") + 2 :].split()
    # utime, stime (fields 14 and 15 of stat; 12 and 13 after the command name)
    return (int(fields[11]) + int(fields[12])) / _TICK


class TreeCPU:
    """The CPU seconds of a process and all its descendants, read every ``period_s``.

    A descendant is followed by its PID: each one's last reading counts, also after it ended,
    so a short-lived process is counted up to its last reading (at most ``period_s`` short).
    """

    def __init__(
        self, pid: int, period_s: float = 0.25, probe: Callable[[], int] | None = None
    ) -> None:
        self.pid = pid
        self.period_s = period_s
        self.last: dict[int, float] = {}
        self.names: dict[int, str] = {}
        self.probe = probe
        self.samples: list[tuple[float, int, dict[str, float]]] = []
        """With a ``probe``: (time, the probe's count, CPU seconds by kind) at every reading."""
        self.at_first_count: dict[str, float] | None = None
        """With a ``probe``: CPU seconds by process at the first reading it counted anything
        (for ``agrivln eval``, its first results line: what start-up cost)."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _read(self) -> None:
        tree = _children()
        todo = [self.pid]
        while todo:
            pid = todo.pop()
            cpu = _cpu_s(pid)
            if cpu is not None:
                self.last[pid] = cpu
                # Read again at every reading: a Ray worker renames itself when it becomes
                # an actor (ray::IDLE, then ray::EpisodeActor).
                with contextlib.suppress(OSError):
                    self.names[pid] = (
                        Path(f"/proc/{pid}/cmdline").read_bytes()[:300].decode("utf-8", "replace")
                    )
                self.names.setdefault(pid, "?")
            todo.extend(tree.get(pid, ()))
        if self.probe is not None:
            count = self.probe()
            self.samples.append((time.perf_counter(), count, self.by_kind()))
            if count and self.at_first_count is None:
                self.at_first_count = self.by_process()

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            self._read()

    def start(self) -> TreeCPU:
        self._read()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    @property
    def total_s(self) -> float:
        return sum(self.last.values())

    def process(self, pid: int) -> str:
        """What process ``pid`` is: ``driver`` or one of :data:`RAY_PROCESSES`' names."""
        if pid == self.pid:
            return "driver"
        name = self.names.get(pid, "")
        for label, needles, _ in RAY_PROCESSES:
            if any(n in name for n in needles):
                return label
        return "other"

    def by_process(self) -> dict[str, float]:
        """CPU seconds by process (:meth:`process`), summed over processes of one name."""
        out: dict[str, float] = {}
        for pid, cpu in self.last.items():
            label = self.process(pid)
            out[label] = out.get(label, 0.0) + cpu
        return out

    def by_kind(self) -> dict[str, float]:
        """CPU seconds by kind of process: driver, Ray workers/actors, Ray's own services."""
        kinds = {label: kind for label, _, kind in RAY_PROCESSES}
        out: dict[str, float] = {}
        for label, cpu in self.by_process().items():
            kind = "driver" if label == "driver" else kinds.get(label, "ray services")
            out[kind] = out.get(kind, 0.0) + cpu
        return out


RAY_PROCESSES: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("episode actors", ("ray::EpisodeActor",), "ray workers"),
    ("cache actor", ("ray::CacheOwner",), "ray workers"),
    ("replica actors", ("ray::Replica",), "ray workers"),
    ("idle workers", ("ray::IDLE", "default_worker.py"), "ray workers"),
    ("gcs_server", ("gcs_server",), "ray services"),
    ("raylet", ("raylet/raylet",), "ray services"),
    ("dashboard agent", ("dashboard/agent.py", "ray::DashboardAgent"), "ray services"),
    ("runtime env agent", ("runtime_env/agent", "ray::RuntimeEnvAgent"), "ray services"),
    ("log monitor", ("log_monitor.py",), "ray services"),
    ("other ray", ("ray::", "/ray/"), "ray services"),
)
"""Ray's processes by the words of their command line: (label, words, kind)."""


@dataclass
class RunCost:
    """What one measured run did and cost."""

    wall_s: float
    cpu_s: float
    cpu_by_kind: dict[str, float]
    calls: int
    decisions: int
    episodes: int
    errors: int
    exit_code: int
    window: Window | None = None
    """The steady middle of the run (:func:`run_measured` with ``window``)."""
    cpu_by_process: dict[str, float] = field(default_factory=dict)
    """CPU seconds by process (:meth:`TreeCPU.process`) over the whole run."""
    startup_by_process: dict[str, float] | None = None
    """CPU seconds by process up to the first results line (with ``window``)."""

    @property
    def calls_per_s(self) -> float:
        return self.calls / self.wall_s if self.wall_s else 0.0


@dataclass
class Window:
    """CPU and calls between two moments of a run: when a first share of its episodes had
    been recorded and when a second had (start-up, the first episodes and the last ones left
    out: what a long run costs per call)."""

    wall_s: float
    calls: int
    cpu_by_kind: dict[str, float] = field(default_factory=dict)

    @property
    def cpu_s(self) -> float:
        return sum(self.cpu_by_kind.values())

    @property
    def calls_per_s(self) -> float:
        return self.calls / self.wall_s if self.wall_s else 0.0

    def ms_per_call(self, kind: str | None = None) -> float:
        cpu = self.cpu_s if kind is None else self.cpu_by_kind.get(kind, 0.0)
        return 1000 * cpu / self.calls if self.calls else float("nan")


def _lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except OSError:
        return 0


def _window(
    samples: list[tuple[float, int, dict[str, float]]], rows: list[dict], lo: int, hi: int
) -> Window | None:
    """The :class:`Window` from the first reading with ``lo`` lines to the first with ``hi``;
    its calls are those of the rows written in between (in the file's order)."""
    first = next((s for s in samples if s[1] >= lo), None)
    last = next((s for s in samples if s[1] >= hi), None)
    if first is None or last is None or last[1] <= first[1]:
        return None
    calls = sum(int(r.get("model_calls") or 0) for r in rows[first[1] : last[1]])
    kinds = set(first[2]) | set(last[2])
    cpu = {k: last[2].get(k, 0.0) - first[2].get(k, 0.0) for k in kinds}
    return Window(last[0] - first[0], calls, cpu)


def run_measured(
    cmd: list[str],
    out: Path,
    *,
    env: dict[str, str] | None = None,
    log: Path | None = None,
    window: tuple[float, float] | None = None,
) -> RunCost:
    """Run ``cmd`` (an :func:`eval_command` writing ``out``) and measure it; with ``window``
    (two shares of the episodes, such as ``(0.15, 0.85)``) also the :class:`Window` between
    the moments those shares of results lines were written."""
    environment = dict(os.environ, OPENAI_API_KEY="benchmark", **(env or {}))
    environment.pop("OPENAI_BASE_URL", None)
    sink = open(log, "ab") if log is not None else subprocess.DEVNULL  # noqa: SIM115
    try:
        start = time.perf_counter()
        process = subprocess.Popen(cmd, env=environment, stdout=sink, stderr=sink)
        probe = (lambda: _lines(out / "results.jsonl")) if window is not None else None
        tree = TreeCPU(process.pid, probe=probe).start()
        _, status, usage = os.wait4(process.pid, 0)
        wall = time.perf_counter() - start
        tree.stop()
        process.returncode = os.waitstatus_to_exitcode(status)
    finally:
        if log is not None:
            sink.close()  # type: ignore[union-attr]
    by_kind = tree.by_kind()
    by_process = tree.by_process()
    if len(tree.last) == 1:
        # No child process: the kernel's final account of the driver (the polls may be
        # behind). With children, wait4's figure would count the ones it reaped twice.
        by_kind["driver"] = by_process["driver"] = usage.ru_utime + usage.ru_stime
    results = out / "results.jsonl"
    # A run that failed before its first episode (Ray did not start) has no results file.
    text = results.read_text() if results.exists() else ""
    rows = [json.loads(x) for x in text.splitlines() if x]
    measured = None
    if window is not None:
        lo, hi = (round(share * len(rows)) for share in window)
        measured = _window(tree.samples, rows, lo, hi)
    decisions = 0
    for path in (out / "episodes").glob("*.json"):
        decisions += int(json.loads(path.read_text())["usage"].get("decision_calls") or 0)
    return RunCost(
        wall_s=wall,
        cpu_s=sum(by_kind.values()),
        cpu_by_kind=by_kind,
        calls=sum(int(r.get("model_calls") or 0) for r in rows),
        decisions=decisions,
        episodes=len(rows),
        errors=sum(1 for r in rows if r.get("error")),
        exit_code=process.returncode,
        window=measured,
        cpu_by_process=by_process,
        startup_by_process=tree.at_first_count,
    )


def marginal(big: RunCost, small: RunCost) -> float:
    """CPU ms per call of the calls the big run made beyond the small one."""
    calls = big.calls - small.calls
    if calls <= 0:
        raise ValueError("the large run made no more calls than the small one")
    return 1000 * (big.cpu_s - small.cpu_s) / calls


def large_and_small(
    dataset: Path,
    url: str,
    method: str,
    sizes: tuple[int, int],
    folder: Path,
    *,
    extra: list[str] | tuple[str, ...] = (),
    wrap: Callable[[list[str], int], list[str]] | None = None,
    window: tuple[float, float] | None = (0.15, 0.85),
    env: dict[str, str] | None = None,
) -> tuple[RunCost, RunCost]:
    """The large and the small ``agrivln eval --method METHOD`` run (``sizes``: their
    episodes), each written under ``folder`` and measured; ``wrap(cmd, episodes)`` gives the
    command line that runs ``cmd`` (a profiler before it); ``window``: the steady middle
    measured too (:func:`run_measured`); ``env``: added to the runs' environment (another
    checkout's ``PYTHONPATH``). A run that fails ends the benchmark with its log's
    end (a failed run's CPU would make a figure of nothing)."""
    costs = []
    log = folder / "eval.log"
    for n in sizes:
        out = folder / f"{method}-{'-'.join(extra) or 'local'}-{n}-{len(list(folder.glob('*-*')))}"
        cmd = eval_command(dataset, out, url, method=method, limit=n, extra=extra)
        cost = run_measured(wrap(cmd, n) if wrap else cmd, out, env=env, log=log, window=window)
        if cost.exit_code != 0 or cost.errors:
            tail = log.read_text(errors="replace")[-3000:] if log.exists() else ""
            raise SystemExit(
                f"an eval run failed (exit {cost.exit_code}, {cost.errors} episode errors):\n{tail}"
            )
        costs.append(cost)
    large, small = costs
    return large, small


Load = tuple[float, float]
"""The 1- and 5-minute load averages, sampled at one moment (:func:`load_now`)."""


def load_now() -> Load:
    """The 1- and 5-minute load averages now."""
    one, five, _ = os.getloadavg()
    return one, five


def box_load(load: Load | None = None) -> str:
    """The 1-minute (and 5-minute) load average and the number of cores (the box is
    shared): now, or of the ``load`` sampled earlier."""
    one, five = load if load is not None else load_now()
    return f"load average {one:.1f} (5 min {five:.1f}) on {os.cpu_count()} cores"


def box_is_quiet(load: Load) -> bool:
    """Whether the 1- and 5-minute load averages of ``load`` are under half the cores: the
    box the absolute bars of issue 26 (1.0 ms a call, 90 % of ideal) are meant for.

    Judge by the load sampled **before the first run** (:func:`load_now` at the start): a
    benchmark's own client and server raise the load past half of two cores while they run,
    so the load at its end says that the benchmark ran, not that others did."""
    one, five = load
    cores = os.cpu_count() or 1
    return max(one, five) < cores / 2


def verdict(what: str, value: float, bar: float, unit: str, *, at_most: bool, before: Load) -> str:
    """One line: ``value`` against the Done-when ``bar``; the box judged by the load
    ``before`` the first run (:func:`box_is_quiet`), the load now given beside it. On a
    busy box it says that the bar is not judged there."""
    met = value <= bar if at_most else value >= bar
    word = "at most" if at_most else "at least"
    quiet = box_is_quiet(before)
    line = (
        f"verdict: {what} {value:.3g} {unit} against the bar of {word} {bar:g} {unit}: "
        f"{'MET' if met else 'MISSED'}; before the first run {box_load(before)} "
        f"({'quiet' if quiet else 'busy'}), at the end {box_load()}"
    )
    if not quiet:
        line += " -- a busy box: the bar is for a quiet one, rerun there to judge it"
    return line

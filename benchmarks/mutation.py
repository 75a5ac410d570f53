"""Mutation testing: how many mutants the suite kills, mechanical (mutmut) or hand-made.

    pip install 'agrivln[mutation]'
    python benchmarks/mutation.py [--target NAME ...] [--children N] [--keep DIR] [--list]
    python benchmarks/mutation.py --handmade [--set NAME] [--area NAME ...] [--bug ID ...]
                                  [--jobs N] [--no-baseline] [--confirm] [--bugs FILE]

For each target, the tree (``src``, ``tests``, ``pyproject.toml``) is copied to a scratch
folder of its own, so the checkout is never mutated, and a ``[tool.mutmut]`` table naming the
target's modules and tests is added to the copy's ``pyproject.toml``. mutmut (3.x) then writes
every mutant of those modules behind a switch, runs the tests once to learn which test reaches
which function, and for each mutant runs only those tests in a forked process (a mutant is
*killed* when one of them fails). Targets, each with the tests that exercise it:

- ``protocol``: ``protocol/_rules.py``, ``_score.py``, ``_aggregate.py`` (tests/protocol, the
  report's tables and figures, the results-line tests)
- ``metrics``: ``world/_metrics.py``, the closed-loop metrics (its own tests: the world's
  other tests render with MuJoCo, and an EGL context does not survive mutmut's fork)
- ``run_folder``: ``evaluation/_run_folder.py`` (tests/evaluation and tests/report)

Prints, per target and in all: mutants, killed, survived, not reached by any test, timed out,
and the kill rate (killed over all mutants: a mutant no test reaches counts as not killed).
``--list`` also prints every mutant that was not killed (``mutmut show NAME`` in the kept
scratch folder prints its diff).

**Hand-made mode** (``--handmade``): the bugs a person writes, listed in
``benchmarks/handmade_bugs.txt``, one a line (a JSON object: ``id``, ``set``, ``area``,
``file``, ``old``, ``new``, ``bug``; ``#`` starts a comment line). Each is applied on its own
to a scratch copy of the tree (``old``, which must occur exactly once in ``file``, replaced by
``new``), the tests of its area (:data:`AREAS`) run against it in a child process (stopping at
the first failure, no bytecode written, so a restored file is never shadowed by a stale
``.pyc``), and the file is put back. A bug is *caught* when a test fails, *missed* when every
test passes, *timed out* when its tests outlast ``--timeout`` (not counted as caught: on a
loaded box that is no failure; rerun it with a longer limit), and *stale* when its ``old``
text no longer occurs once (the code moved: rewrite the line). Each area's tests are first run once on the unchanged copy (``--no-baseline``
skips that): a bug counts only against tests that pass without it. Prints each bug with the
test that caught it, the catch rate per area and per set, and in all; exits 1 when a bug is
stale or a baseline fails. No mutmut is needed, and nothing is forked: every run is a fresh
``python -m pytest``, so MuJoCo's EGL context and Ray are safe there.

``--confirm`` checks each catch in two halves: the test that caught a bug is run again alone,
first *with the bug* written in again (it must fail there: a failure that a run of the test
alone does not repeat was the load, a test left behind by an earlier one, not the bug), then
on the *unchanged* copy (it must pass there: a test that fails without any bug, a timing test
on a loaded box, "catches" every bug after it). A catch is *sure* only when both hold;
otherwise it is *transient*: printed with the half that failed, and not counted as caught. A
failure that names no test (a crash before any test ran) is transient too: there is nothing
to run again. It costs at most two short pytest runs per catch, far less than a baseline of
every area, so ``--no-baseline --confirm`` is the cheap way to figures that a loaded box
cannot inflate.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Tests that start Ray or send signals to their children are left out: a forked copy of a
# process holding a Ray connection is not a safe place to run a test.
# The hand-made mode leaves them out too: they kill actors and wait on wall-clock deadlines,
# so on a loaded box they fail without any bug, and such a failure would count as a catch.
_LEFT_OUT = ["tests/evaluation/test_eval_ray.py", "tests/evaluation/test_eval_ray_pool.py",
             "tests/world/test_generate_ray.py", "tests/evaluation/test_eval_signals.py"]  # fmt: skip

TARGETS: dict[str, tuple[list[str], list[str]]] = {
    "protocol": (
        ["src/agrivln/protocol/_rules.py", "src/agrivln/protocol/_score.py",
         "src/agrivln/protocol/_aggregate.py"],
        ["tests/protocol", "tests/report/test_tables.py", "tests/report/test_figures.py",
         "tests/evaluation/test_results_lines.py"],
    ),
    "metrics": (
        ["src/agrivln/world/_metrics.py"],
        ["tests/world/test_metrics.py", "tests/world/test_metrics_shortcut.py",
         "tests/world/test_metrics_exact.py"],
    ),
    "run_folder": (["src/agrivln/evaluation/_run_folder.py"], ["tests/evaluation", "tests/report"]),
}  # fmt: skip

_STATUSES = ("killed", "survived", "no_tests", "timeout", "suspicious", "skipped", "segfault")


def _config(paths: list[str], tests: list[str]) -> str:
    ignores = [f"--ignore={p}" for p in _LEFT_OUT]
    return (
        "\n[tool.mutmut]\n"
        'source_paths = ["src/"]\n'
        f"only_mutate = {json.dumps(paths)}\n"
        f"pytest_add_cli_args_test_selection = {json.dumps(tests + ignores)}\n"
        'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q", "--timeout=120"]\n'
        "use_git_change_detection = false\n"
    )


def _run_target(scratch: Path, paths: list[str], tests: list[str], children: int) -> dict:
    shutil.copytree(ROOT / "src", scratch / "src", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "tests", scratch / "tests", ignore=shutil.ignore_patterns("__pycache__"))
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    (scratch / "pyproject.toml").write_text(text + _config(paths, tests), encoding="utf-8")
    # Child processes started by tests import the mutated copy too (the switch is an
    # environment variable they inherit), never the checkout. The folder must exist before
    # mutmut starts: Python skips, for the life of a process, a path entry that was missing
    # when first looked at, and the editable install's copy would be imported instead.
    (scratch / "mutants" / "src").mkdir(parents=True)
    env = dict(os.environ, PYTHONPATH=str(scratch / "mutants" / "src"), MUJOCO_GL="egl")
    mutmut = [sys.executable, "-m", "mutmut"]
    started = time.monotonic()
    run = subprocess.run([*mutmut, "run", "--max-children", str(children)], cwd=scratch, env=env,
                         capture_output=True, text=True, check=False)  # fmt: skip
    wall = time.monotonic() - started
    (scratch / "mutmut-run.log").write_text(run.stdout + run.stderr, encoding="utf-8")
    subprocess.run([*mutmut, "export-cicd-stats"], cwd=scratch, env=env, capture_output=True,
                   check=False)  # fmt: skip
    stats_file = scratch / "mutants" / "mutmut-cicd-stats.json"
    if not stats_file.is_file():
        raise SystemExit(
            f"mutmut wrote no results in {scratch}:\n{run.stdout[-2000:]}{run.stderr[-4000:]}"
        )
    stats = json.loads(stats_file.read_text(encoding="utf-8"))
    if stats["killed"] + stats["survived"] + stats["no_tests"] == 0:
        raise SystemExit(f"mutmut tested nothing; its output is in {scratch / 'mutmut-run.log'}")
    listing = subprocess.run([*mutmut, "results"], cwd=scratch, env=env, capture_output=True,
                             text=True, check=False).stdout  # fmt: skip
    not_killed = [line.strip() for line in listing.splitlines() if ": " in line]
    return {"stats": stats, "not_killed": not_killed, "wall_s": wall}


# ------------------------------------------------------------------ hand-made mode
BUGS_FILE = ROOT / "benchmarks" / "handmade_bugs.txt"

AREAS: dict[str, list[str]] = {
    "protocol": ["tests/protocol/test_score.py", "tests/protocol/test_session.py",
                 "tests/protocol/test_rules.py", "tests/protocol/test_aggregate.py",
                 "tests/protocol", "tests/evaluation/test_results_lines.py",
                 "tests/report/test_tables.py", "tests/report/test_figures.py"],
    "data": ["tests/data/test_data_validation.py", "tests/data/test_label_rules_at_bounds.py",
             "tests/data/test_data_frames.py", "tests/data", "tests/cli/test_data_cli.py"],
    "models": ["tests/models/test_retry_schedule.py", "tests/models/test_cache.py",
               "tests/models/test_usage_totals.py", "tests/models"],
    "agents": ["tests/agents/test_subtasks.py", "tests/agents/test_read_subtasks.py",
               "tests/agents/test_read_decision.py",
               "tests/agents/test_episode_state.py", "tests/agents/test_translate.py",
               "tests/agents/test_mistake_check.py", "tests/agents/test_traversability.py",
               "tests/agents"],
    "evaluation": ["tests/evaluation/test_eval_store.py",
                   "tests/evaluation/test_eval_resume_rules.py",
                   "tests/evaluation/test_run_folder_rules.py", "tests/evaluation/test_official.py",
                   "tests/evaluation", "tests/cli/test_eval_cli.py"],
    "live": ["tests/live/test_live_sinks.py", "tests/live/test_live_recovery.py",
             "tests/live/test_live_loop.py", "tests/live"],
    "world": ["tests/world/test_metrics.py", "tests/world/test_metrics_exact.py",
              "tests/world/test_metrics_shortcut.py", "tests/world/test_plan.py",
              "tests/world/test_gym.py", "tests/world/test_env.py", "tests/world"],
}  # fmt: skip
"""The tests run against a hand-made bug of each area: the area's own folder (its quick files
first, so that a caught bug is caught early) and the tests elsewhere that read its output.
The Ray and signal tests are left out, as in the mechanical mode (:data:`_LEFT_OUT`): they
are slow, and they test the executor, not the rules these bugs break."""


@dataclass(frozen=True)
class HandBug:
    """One hand-written bug: ``old`` replaced by ``new`` in ``file`` (see the module docstring)."""

    id: str
    set: str
    area: str
    file: str
    old: str
    new: str
    bug: str
    line: int


def read_bugs(path: Path = BUGS_FILE) -> list[HandBug]:
    """The bugs listed in ``path``; a malformed line is an error naming it."""
    if not path.is_file():
        raise SystemExit(f"--bugs {path}: not a file (the list of hand-made bugs, one a line)")
    bugs: list[HandBug] = []
    seen: set[str] = set()
    for number, text in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not text.strip() or text.lstrip().startswith("#"):
            continue
        where = f"{path.name} line {number}"
        try:
            item = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SystemExit(f"{where}: not a JSON object ({exc.msg})") from None
        keys = {"id", "set", "area", "file", "old", "new", "bug"}
        if not isinstance(item, dict) or set(item) != keys:
            raise SystemExit(f"{where}: a bug has exactly the keys {sorted(keys)}")
        if not all(isinstance(v, str) for v in item.values()):
            raise SystemExit(f"{where}: every value is a string")
        if item["area"] not in AREAS:
            raise SystemExit(f"{where}: area {item['area']!r} is not one of {sorted(AREAS)}")
        if item["id"] in seen:
            raise SystemExit(f"{where}: id {item['id']!r} is used twice")
        if item["old"] == item["new"]:
            raise SystemExit(f"{where}: 'old' and 'new' are the same")
        seen.add(item["id"])
        bugs.append(HandBug(**item, line=number))
    return bugs


def _copy_tree(scratch: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "src", scratch / "src", ignore=ignore)
    shutil.copytree(ROOT / "tests", scratch / "tests", ignore=ignore)
    # Some tests read the manual (the method table's page and its hook): without docs/ they
    # fail in the copy whatever the bug, and such a failure is no catch.
    shutil.copytree(ROOT / "docs", scratch / "docs", ignore=ignore)
    for name in ("pyproject.toml", "mkdocs.yml"):
        shutil.copy2(ROOT / name, scratch / name)


def _run_area(scratch: Path, tests: list[str], timeout_s: float) -> tuple[str, str, float]:
    """Run an area's ``tests`` in two stages: its leading test files alone first (collecting a
    whole area imports torch, transformers and MuJoCo, which costs more than most files'
    tests), and only when they pass, the rest without them. As :func:`_pytest`."""
    split = next((i for i, t in enumerate(tests) if not t.endswith(".py")), len(tests))
    quick, rest = tests[:split], tests[split:]
    wall = 0.0
    if quick:
        outcome, by, wall = _pytest(scratch, quick, timeout_s)
        if outcome != "passed" or not rest:
            return outcome, by, wall
    outcome, by, more = _pytest(scratch, rest, max(1.0, timeout_s - wall), leave_out=quick)
    return outcome, by, wall + more


def _pytest(
    scratch: Path, tests: list[str], timeout_s: float, leave_out: tuple[str, ...] | list[str] = ()
) -> tuple[str, str, float]:
    """Run ``tests`` in ``scratch``: (``passed``/``failed``/``timeout``, the first failure, s)."""
    env = dict(os.environ, PYTHONPATH=str(scratch / "src"), MUJOCO_GL="egl",
               PYTHONDONTWRITEBYTECODE="1")  # fmt: skip
    ignores = [f"--ignore={p}" for p in [*_LEFT_OUT, *leave_out]]
    # A temporary folder of the scratch tree's own: pytest's shared one (/tmp/pytest-of-USER)
    # is pruned by every session that ends, and with several people's runs on one machine
    # that pruning alone took minutes.
    command = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-rfE",
               "--timeout=300", f"--basetemp={scratch / '.pytest-tmp'}", *tests,
               *ignores]  # fmt: skip
    started = time.monotonic()
    try:
        run = subprocess.run(command, cwd=scratch, env=env, capture_output=True, text=True,
                             timeout=timeout_s, check=False)  # fmt: skip
    except subprocess.TimeoutExpired:
        return "timeout", f"no result within {timeout_s:.0f} s", time.monotonic() - started
    wall = time.monotonic() - started
    if run.returncode == 0:
        return "passed", "", wall
    failed = re.findall(r"^(?:FAILED|ERROR) (.+?)(?: - .*)?$", run.stdout, flags=re.M)
    if failed:
        return "failed", failed[0], wall
    tail = (run.stdout + run.stderr).strip().splitlines()[-3:]
    return "failed", " / ".join(tail) or f"pytest exited {run.returncode}", wall


def _apply(scratch: Path, bug: HandBug) -> str | None:
    """Write ``bug`` into the scratch copy; why it cannot be applied, else ``None``."""
    path = scratch / bug.file
    if not path.is_file():
        return f"{bug.file} does not exist"
    text = path.read_text(encoding="utf-8")
    count = text.count(bug.old)
    if count != 1:
        return f"its 'old' text occurs {count} times in {bug.file}, not once"
    changed = text.replace(bug.old, bug.new)
    try:
        compile(changed, str(path), "exec")
    except SyntaxError as exc:
        return f"the changed {bug.file} does not compile ({exc.msg}, line {exc.lineno})"
    path.write_text(changed, encoding="utf-8")
    return None


_NODE = re.compile(r"^tests/\S+\.py(?:::\S.*)?$")
"""A pytest node id as ``-rfE`` prints it (``tests/x/test_y.py::test_z[a b]``, or a file that
failed to collect), which pytest takes back as an argument."""


def _confirm(scratch: Path, bug: HandBug, by: str, timeout_s: float) -> tuple[str, str]:
    """Run the test ``by`` alone with ``bug`` written into the unchanged ``scratch``, then
    alone without it: (``sure``, "") when it fails with the bug and passes without it, else
    (``transient``, which half did not hold). ``scratch`` is unchanged again on return."""
    if not _NODE.match(by):
        return "transient", "its failure names no test to run again"
    path = scratch / bug.file
    original = path.read_text(encoding="utf-8") if path.is_file() else ""
    problem = _apply(scratch, bug)
    if problem is not None:
        return "transient", f"the bug cannot be written in again ({problem})"
    try:
        outcome, again, _ = _pytest(scratch, [by], timeout_s)
    finally:
        path.write_text(original, encoding="utf-8")
    if outcome == "passed":
        return "transient", "its test passes alone with the bug"
    if outcome == "timeout":
        return "transient", f"its test, alone with the bug: {again}"
    outcome, again, _ = _pytest(scratch, [by], timeout_s)
    if outcome == "passed":
        return "sure", ""
    if outcome == "timeout":
        return "transient", f"its test, alone without the bug: {again}"
    return "transient", "its test fails without the bug too"


def _run_bugs(
    scratch: Path, bugs: list[HandBug], timeout_s: float, confirm: bool = False
) -> list[dict]:
    results = []
    for bug in bugs:
        path = scratch / bug.file
        original = path.read_text(encoding="utf-8") if path.is_file() else ""
        problem = _apply(scratch, bug)
        if problem is not None:
            results.append({"bug": bug, "status": "stale", "by": problem, "wall_s": 0.0})
            print(f"  {bug.id}: STALE ({problem})", flush=True)
            continue
        try:
            outcome, by, wall = _run_area(scratch, AREAS[bug.area], timeout_s)
        finally:
            path.write_text(original, encoding="utf-8")
        # A timeout is not a catch: on a loaded box an area's tests can outlast --timeout with
        # no failure at all. It is counted apart (not caught); rerun it with a longer one.
        status = {"passed": "missed", "failed": "caught", "timeout": "timeout"}[outcome]
        why = ""
        if status == "caught" and confirm:  # the file is back: the unchanged tree
            sure, why = _confirm(scratch, bug, by, timeout_s)
            status = "caught" if sure == "sure" else "transient"
        results.append({"bug": bug, "status": status, "by": by, "wall_s": wall, "why": why})
        shown = {"caught": f"caught by {by}" + (" (sure: alone, it fails with the bug and "
                                                "passes without it)" if confirm else ""),
                 "transient": f"TRANSIENT: caught by {by}, but {why} (not counted as caught)",
                 "missed": "MISSED: every test passed",
                 "timeout": f"TIMED OUT: {by} (not counted as caught)"}[status]  # fmt: skip
        print(f"  {bug.id} ({bug.area}, {wall:.0f} s): {shown}", flush=True)
    return results


def _rate(results: list[dict]) -> str:
    caught = sum(1 for r in results if r["status"] == "caught")
    applied = sum(1 for r in results if r["status"] != "stale")
    stale = len(results) - applied
    timeouts = sum(1 for r in results if r["status"] == "timeout")
    transient = sum(1 for r in results if r["status"] == "transient")
    text = f"{caught} of {applied} caught ({caught / max(1, applied):.0%})"
    text += f", {transient} transient (not caught)" if transient else ""
    text += f", {timeouts} timed out (not caught)" if timeouts else ""
    return text + (f", {stale} stale" if stale else "")


def handmade(args: argparse.Namespace) -> int:
    """The hand-made mode (see the module docstring); the exit code."""
    bugs = read_bugs(args.bugs)
    if args.set:
        bugs = [b for b in bugs if b.set in args.set]
    if args.area:
        bugs = [b for b in bugs if b.area in args.area]
    if args.bug:
        unknown = set(args.bug) - {b.id for b in bugs}
        if unknown:
            raise SystemExit(f"no bug with id {sorted(unknown)} (among those selected)")
        bugs = [b for b in bugs if b.id in args.bug]
    if not bugs:
        raise SystemExit("no bug selected")
    base = args.keep or Path(tempfile.mkdtemp(prefix="agrivln-handmade-"))
    jobs = max(1, min(args.jobs, len(bugs)))
    scratches = [base / f"tree-{i}" for i in range(jobs)]
    for scratch in scratches:
        if scratch.exists():
            shutil.rmtree(scratch)
        _copy_tree(scratch)
    started = time.monotonic()
    areas = sorted({b.area for b in bugs}, key=list(AREAS).index)
    exit_code = 0
    if not args.no_baseline:
        broken = []
        for area in areas:
            outcome, by, wall = _run_area(scratches[0], AREAS[area], args.timeout)
            print(f"baseline {area}: {outcome} ({wall:.0f} s){': ' + by if by else ''}", flush=True)
            if outcome != "passed":
                broken.append(area)
        if broken:
            print(f"the tests of {', '.join(broken)} fail without any bug: their bugs are not run")
            bugs = [b for b in bugs if b.area not in broken]
            exit_code = 1
    # Bugs of one file stay in one copy, in order; the copies run side by side.
    shares: list[list[HandBug]] = [[] for _ in scratches]
    for i, bug in enumerate(bugs):
        shares[i % jobs].append(bug)
    with ThreadPoolExecutor(jobs) as pool:
        parts = list(pool.map(lambda pair: _run_bugs(pair[0], pair[1], args.timeout, args.confirm),
                              zip(scratches, shares, strict=True)))  # fmt: skip
    results = sorted((r for part in parts for r in part), key=lambda r: r["bug"].line)
    print()
    for name in sorted({r["bug"].set for r in results}):
        in_set = [r for r in results if r["bug"].set == name]
        print(f"set {name}: {_rate(in_set)}")
        for area in areas:
            of_area = [r for r in in_set if r["bug"].area == area]
            if of_area:
                print(f"  {area}: {_rate(of_area)}")
    print(f"all: {_rate(results)} in {time.monotonic() - started:.0f} s")
    missed = [r for r in results if r["status"] != "caught"]
    for r in missed:
        bug = r["bug"]
        note = {"stale": f" [{r['by']}]", "timeout": f" [{r['by']}]",
                "transient": f" [caught by {r['by']}, but {r.get('why', '')}]"}  # fmt: skip
        print(f"  {r['status']}: {bug.id} ({bug.file}): {bug.bug}{note.get(r['status'], '')}")
    if any(r["status"] == "stale" for r in results):
        exit_code = 1
    if args.keep is None:
        shutil.rmtree(base, ignore_errors=True)
    return exit_code


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--target", action="append", choices=sorted(TARGETS))
    parser.add_argument("--children", type=int, default=os.cpu_count() or 1,
                        help="mutants tested at once (default: the CPU count)")  # fmt: skip
    parser.add_argument("--keep", type=Path, default=None,
                        help="keep the scratch folders under this folder")  # fmt: skip
    parser.add_argument("--list", action="store_true", help="print every mutant not killed")
    hand = parser.add_argument_group("hand-made mode")
    hand.add_argument("--handmade", action="store_true",
                      help="apply the hand-written bugs of --bugs one at a time")  # fmt: skip
    hand.add_argument("--bugs", type=Path, default=BUGS_FILE, help="the list of bugs")
    hand.add_argument(
        "--set",
        action="append",
        help="only the bugs of this set (issue-32, fresh, fresh-2, fresh-3, fresh-4, fresh-5, fresh-6)",
    )
    hand.add_argument("--area", action="append", choices=sorted(AREAS))
    hand.add_argument("--bug", action="append", help="only the bug with this id")
    hand.add_argument("--jobs", type=int, default=1, help="bugs tested at once (default 1)")
    hand.add_argument("--timeout", type=float, default=900.0,
                      help="seconds for one bug's tests (default 900)")  # fmt: skip
    hand.add_argument("--no-baseline", action="store_true",
                      help="do not first run each area's tests on the unchanged tree")  # fmt: skip
    hand.add_argument("--confirm", action="store_true",
                      help="run each catching test again alone, with the bug and on the "
                           "unchanged tree: a catch counts only when it fails with the bug and "
                           "passes without it")  # fmt: skip
    args = parser.parse_args()
    if args.handmade:
        raise SystemExit(handmade(args))
    base = args.keep or Path(tempfile.mkdtemp(prefix="agrivln-mutation-"))
    totals = dict.fromkeys(_STATUSES, 0)
    for name in args.target or list(TARGETS):
        paths, tests = TARGETS[name]
        scratch = base / name
        if scratch.exists():
            shutil.rmtree(scratch)
        scratch.mkdir(parents=True)
        result = _run_target(scratch, paths, tests, args.children)
        stats = result["stats"]
        for key in _STATUSES:
            totals[key] += int(stats.get(key, 0))
        print(
            f"{name}: {stats['total']} mutants, {stats['killed']} killed, {stats['survived']} "
            f"survived, {stats['no_tests']} reached by no test, {stats['timeout']} timed out, "
            f"{stats['suspicious']} suspicious; kill rate "
            f"{stats['killed'] / max(1, stats['total']):.1%} ({result['wall_s']:.0f} s)",
            flush=True,
        )
        if args.list:
            for line in result["not_killed"]:
                print(f"  {line}", flush=True)
    total = sum(totals.values())
    print(
        f"all: {totals['killed']} of {total} mutants killed: kill rate "
        f"{totals['killed'] / max(1, total):.1%}"
    )
    if args.keep is None:
        shutil.rmtree(base, ignore_errors=True)
    else:
        print(f"scratch folders kept under {base} (mutmut show NAME in each)")


if __name__ == "__main__":
    main()

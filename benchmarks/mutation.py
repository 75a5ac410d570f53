"""Mutation testing of the core logic with mutmut: how many mutants the suite kills.

    pip install 'agrivln[mutation]'
    python benchmarks/mutation.py [--target NAME ...] [--children N] [--keep DIR] [--list]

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
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Tests that start Ray or send signals to their children are left out: a forked copy of a
# process holding a Ray connection is not a safe place to run a test.
_LEFT_OUT = ["tests/evaluation/test_eval_ray.py", "tests/world/test_generate_ray.py",
             "tests/evaluation/test_eval_signals.py"]  # fmt: skip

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--target", action="append", choices=sorted(TARGETS))
    parser.add_argument("--children", type=int, default=os.cpu_count() or 1,
                        help="mutants tested at once (default: the CPU count)")  # fmt: skip
    parser.add_argument("--keep", type=Path, default=None,
                        help="keep the scratch folders under this folder")  # fmt: skip
    parser.add_argument("--list", action="store_true", help="print every mutant not killed")
    args = parser.parse_args()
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

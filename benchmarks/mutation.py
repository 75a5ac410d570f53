"""Mutation testing of the core logic with mutmut: how many mutants the suite kills.

    pip install 'agrivln[mutation]'
    python benchmarks/mutation.py [--target NAME ...] [--keep DIR]

The tree (``src``, ``tests``, ``pyproject.toml``) is copied to a scratch folder, so the
checkout is never mutated; mutmut (2.5) then mutates each target module in place there and
runs that module's tests against every mutant (a mutant is *killed* when a test fails).
Targets, each with the tests that exercise it:

- ``protocol``: ``protocol/_rules.py``, ``_score.py``, ``_aggregate.py`` (tests/protocol)
- ``aggregate``: ``protocol/_aggregate.py`` alone, with its two test files (the quick subset)
- ``metrics``: ``world/_metrics.py`` (the closed-loop metrics: tests/world/test_metrics*.py)
- ``run_folder``: ``evaluation/_run_folder.py`` (the store, results-line and report tests)

Prints, per target and in all: mutants, killed, survived (with their ids: ``mutmut show
ID`` in the scratch folder prints one), timed out, and the kill rate.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

TARGETS: dict[str, tuple[list[str], list[str]]] = {
    "protocol": (
        ["src/agrivln/protocol/_rules.py", "src/agrivln/protocol/_score.py",
         "src/agrivln/protocol/_aggregate.py"],
        ["tests/protocol"],
    ),
    "aggregate": (
        ["src/agrivln/protocol/_aggregate.py"],
        ["tests/protocol/test_aggregate.py", "tests/protocol/test_aggregate_mixed.py"],
    ),
    "metrics": (
        ["src/agrivln/world/_metrics.py"],
        ["tests/world/test_metrics.py", "tests/world/test_metrics_shortcut.py"],
    ),
    "run_folder": (
        ["src/agrivln/evaluation/_run_folder.py"],
        ["tests/evaluation/test_eval_store.py", "tests/evaluation/test_results_lines.py",
         "tests/report/test_tables.py"],
    ),
}  # fmt: skip


def _run_target(scratch: Path, name: str, paths: list[str], tests: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(scratch / "src"), MUJOCO_GL="egl")
    cache = scratch / ".mutmut-cache"
    if cache.exists():
        cache.unlink()
    runner = f"{sys.executable} -m pytest -x -q -p no:cacheprovider -p no:randomly " + " ".join(
        tests
    )
    started = time.monotonic()
    subprocess.run(
        [sys.executable, "-m", "mutmut", "run", "--paths-to-mutate", ",".join(paths),
         "--runner", runner, "--tests-dir", "tests", "--no-progress", "--simple-output"],
        cwd=scratch, env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    wall = time.monotonic() - started
    xml = subprocess.run(
        [sys.executable, "-m", "mutmut", "junitxml"],
        cwd=scratch, env=env, capture_output=True, text=True, check=False,
    ).stdout  # fmt: skip
    suite = ET.fromstring(xml[xml.index("<") :])
    cases = suite.iter("testcase")
    total = killed = 0
    survived: list[str] = []
    timeouts = 0
    for case in cases:
        total += 1
        if case.find("failure") is not None:
            survived.append(case.get("name", "?"))
        elif case.find("error") is not None:
            timeouts += 1
        else:
            killed += 1
    return {"target": name, "total": total, "killed": killed, "survived": survived,
            "timeouts": timeouts, "wall_s": wall}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--target", action="append", choices=sorted(TARGETS))
    parser.add_argument("--keep", type=Path, default=None, help="scratch folder to keep")
    args = parser.parse_args()
    scratch = args.keep or Path(tempfile.mkdtemp(prefix="agrivln-mutation-"))
    if scratch.exists():
        shutil.rmtree(scratch)
    shutil.copytree(ROOT / "src", scratch / "src", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "tests", scratch / "tests", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", scratch / "pyproject.toml")
    results = []
    for name in args.target or list(TARGETS):
        paths, tests = TARGETS[name]
        result = _run_target(scratch, name, paths, tests)
        results.append(result)
        rate = result["killed"] / max(1, result["total"] - result["timeouts"])
        print(
            f"{name}: {result['total']} mutants, {result['killed']} killed, "
            f"{len(result['survived'])} survived, {result['timeouts']} timed out; kill rate "
            f"{rate:.1%} ({result['wall_s']:.0f} s)",
            flush=True,
        )
        if result["survived"]:
            ids = ", ".join(re.sub(r"\D", "", s) or s for s in result["survived"])
            print(f"  survived: {ids}", flush=True)
    total = sum(r["total"] - r["timeouts"] for r in results)
    killed = sum(r["killed"] for r in results)
    print(f"all: {killed} of {total} mutants killed: kill rate {killed / max(1, total):.1%}")
    if args.keep is None:
        shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()

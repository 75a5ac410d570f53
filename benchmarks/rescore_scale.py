"""Rescore time against the size of predict.json: linear, not quadratic.

A predict.json whose episode was run many times over holds the same times again and again
(the official evaluator counts every entry). Writes one episode (the test factory's
dataset layout: label.json, info.json) and an official run folder whose predict.json holds
N answers, each 0.2 s time repeated, for each N of ``--sizes``; times
:func:`agrivln.evaluation.rescore_official` on it (the best of ``--repeat``, CPU time) and
prints the time per answer, which stays flat when the cost is linear. Before issue 28, the
duplicate-time check counted each time over the whole list: 220,000 entries took 405 s.

Run: ``python benchmarks/rescore_scale.py [--sizes 22000,55000,220000] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import factory
from agrivln._time import STEP_MS, time_label
from agrivln.evaluation import rescore_official


def _predict(count: int, distinct: int) -> list[dict]:
    """``count`` answers over ``distinct`` times of the 0.2 s grid, each time repeated."""
    answers = []
    for i in range(count):
        ms = (i % distinct) * STEP_MS
        action = "[STOP]" if ms >= (distinct - 1) * STEP_MS else "[FORWARD]"
        answers.append({"time": time_label(ms), "action": action,
                        "thought": "", "state": "", "judge": ""})  # fmt: skip
    return answers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="22000,55000,220000")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "a2a"
        root.mkdir()
        factory.write_episode(root, "farm_1", frames=False)
        labels = json.loads((root / "farm_1" / "label.json").read_text())
        end_s = max(float(i["time_range"][1]) for i in labels)
        distinct = int(end_s * 1000) // STEP_MS
        print(f"{'answers':>9}  {'CPU s':>7}  {'us/answer':>9}")
        for size in (int(s) for s in args.sizes.split(",")):
            runs = Path(tmp) / f"runs-{size}"
            folder = runs / "farm_1"
            folder.mkdir(parents=True)
            (folder / "predict.json").write_text(json.dumps(_predict(size, distinct)))
            best = float("inf")
            for _ in range(args.repeat):
                start = time.process_time()
                result = rescore_official(runs, root)
                best = min(best, time.process_time() - start)
            assert result.scored and not result.problems, result.problems
            print(f"{size:>9,}  {best:>7.2f}  {best / size * 1e6:>9.1f}")


if __name__ == "__main__":
    main()

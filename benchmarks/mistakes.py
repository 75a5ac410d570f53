"""A2A-MI by rules on the synthetic world's instructions: how many episodes get each variant,
which rules made them, and that every variant is a one-place mistake.

    python benchmarks/mistakes.py [--episodes 30] [--seed 7]

Writes a world dataset (``agrivln world generate``, small frames), derives A2A-MI from it
(``agrivln data mistakes``, offline), checks the copy (``agrivln data check``) and prints a
table per kind. Everything runs through the real commands.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from agrivln.data import MISTAKE_KEYS, check_mistake


def _run(*args: str) -> float:
    start = time.perf_counter()
    command = [sys.executable, "-c", "from agrivln.cli import app; app()", *args]
    subprocess.run(command, check=True, capture_output=True)
    return time.perf_counter() - start


def _size(root: Path, *, unshared: bool = False) -> int:
    """Bytes of the files under ``root`` (``unshared``: only those with one link, i.e. not
    shared with another folder)."""
    total = 0
    for path in root.rglob("*"):
        own = path.is_file() and not path.is_symlink()
        if own and (not unshared or path.stat().st_nlink == 1):
            total += path.stat().st_size
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    with tempfile.TemporaryDirectory() as tmp:
        src, out = Path(tmp) / "world", Path(tmp) / "world_mi"
        gen_s = _run(
            "world", "generate", "--out", str(src), "--episodes", str(args.episodes),
            "--seed", str(args.seed), "--size", "160x90", "--no-progress",
        )  # fmt: skip
        mi_s = _run("data", "mistakes", str(src), "--out", str(out), "--seed", str(args.seed))
        check_s = _run("data", "check", str(out))
        lines = [json.loads(x) for x in (out / "mistakes.jsonl").read_text().splitlines()]
        episodes = sorted({x["episode"] for x in lines})
        print(f"{len(episodes)} world episodes (generated in {gen_s:.1f} s)")
        print(f"agrivln data mistakes: {mi_s:.2f} s; agrivln data check on the copy: passed")
        print(f"(check {check_s:.1f} s)")
        print(
            f"bytes of the copy's own files (the rest are links): {_size(out, unshared=True):,}; "
            f"the source holds {_size(src):,}"
        )
        print()
        print("| kind | key | episodes with it | rules used | one-place check |")
        print("| --- | --- | ---: | --- | --- |")
        for kind, key in MISTAKE_KEYS.items():
            made = [x for x in lines if x["kind"] == kind and "problem" not in x]
            rules = collections.Counter(x["rule"] for x in made)
            ok = 0
            for x in made:
                info = json.loads((out / x["episode"] / "info.json").read_text())
                ok += check_mistake(info["instruction"], info[key]) is None
            used = ", ".join(f"{r} {n}" for r, n in rules.most_common())
            row = f"| {kind} | {key} | {len(made)} of {len(episodes)} | {used} |"
            print(f"{row} {ok} of {len(made)} pass |")
        for x in lines:
            if "problem" in x:
                info = json.loads((src / x["episode"] / "info.json").read_text())
                print(f"- no {x['key']} for {x['episode']}: {info['instruction']}")


if __name__ == "__main__":
    main()

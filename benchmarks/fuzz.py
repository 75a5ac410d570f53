"""The fuzzing suite as a longer job: more examples, new random ones each run.

    python benchmarks/fuzz.py [--examples 200] [--seeded]

Runs ``tests/fuzz`` (data check, eval against the local chat server, report and view on
random and adversarial inputs; see docs/hardening-fuzzing.md) with
``AGRIVLN_FUZZ_EXAMPLES`` examples per property, random (``AGRIVLN_FUZZ_RANDOM``) unless
``--seeded``. Prints the outcome and
the wall time; a failing example is printed by Hypothesis with the inputs that reproduce it.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--examples", type=int, default=200)
    parser.add_argument("--seeded", action="store_true", help="the CI's fixed examples")
    args = parser.parse_args()
    env = dict(os.environ, AGRIVLN_FUZZ_EXAMPLES=str(args.examples))
    env.setdefault("PYTHONPATH", str(ROOT / "src"))
    if not args.seeded:
        env["AGRIVLN_FUZZ_RANDOM"] = "1"
    started = time.monotonic()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            str(ROOT / "tests" / "fuzz"),
        ],
        env=env,
        cwd=ROOT,
        check=False,
    )
    print(f"fuzz: {args.examples} examples per property, exit {done.returncode}, "
          f"{time.monotonic() - started:.0f} s")  # fmt: skip
    sys.exit(done.returncode)


if __name__ == "__main__":
    main()

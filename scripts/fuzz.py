"""The longer random fuzz: tests/test_fuzz.py on random draws (the suite's are derandomized).

    python3 scripts/fuzz.py [--scale 20] [--seed N]

Runs the fuzz tests with VIRTUALARM_FUZZ=random and --scale times their examples; a failure
prints Hypothesis's reproducing example: add it to the test's explicit examples (MJCF_FOUND, ...)
so that every run of the suite tries it again.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=int, default=20, help="times the suite's examples (default 20)")
    parser.add_argument("--seed", type=int, default=None, help="Hypothesis's seed (default: random)")
    args = parser.parse_args()
    env = {**os.environ, "VIRTUALARM_FUZZ": "random", "VIRTUALARM_FUZZ_SCALE": str(args.scale)}
    command = [sys.executable, "-m", "pytest", "-q", "tests/test_fuzz.py", "-p", "no:cacheprovider"]
    if args.seed is not None:
        command.append(f"--hypothesis-seed={args.seed}")
    return subprocess.call(command, cwd=Path(__file__).resolve().parent.parent, env=env)


if __name__ == "__main__":
    sys.exit(main())

"""Seconds from starting ``sphcloth`` to its one-line refusal of each bad input of tests/test_robustness.py, against
``sphcloth --help`` (what starting the command line alone takes). The test asserts what a quick refusal means (no model,
simulator or kernel before it); the seconds are measured here, where a loaded machine only slows a number.

    python benchmarks/refusal_time.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_robustness import bad_inputs  # noqa: E402


def seconds(argv, cwd) -> float:
    started = time.monotonic()
    subprocess.run([sys.executable, "-m", "sphcloth.cli", *map(str, argv)], cwd=cwd, capture_output=True, timeout=60)
    return time.monotonic() - started


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        cases = {"--help (start alone)": (["--help"], ""), **bad_inputs(Path(folder))}
        for label, (argv, _) in cases.items():
            times = [seconds(argv, folder) for _ in range(args.repeat)]
            print(f"{label:24s} median {statistics.median(times):.2f} s, max {max(times):.2f} s")


if __name__ == "__main__":
    main()

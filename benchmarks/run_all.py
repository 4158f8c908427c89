"""Run every benchmark one after another and write its section of docs/benchmarks.md
(`make bench`). They share two cores, so never in parallel; the machine should be otherwise idle.

    .venv/bin/python benchmarks/run_all.py [--only api,predict]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHMARKS = ["api", "load", "predict", "neatnet", "pose_graph", "evaluate", "browser"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="comma-separated subset of: " + ", ".join(BENCHMARKS))
    args = parser.parse_args(argv)
    chosen = args.only.split(",") if args.only else BENCHMARKS
    unknown = sorted(set(chosen) - set(BENCHMARKS))
    if unknown:
        parser.error(f"unknown benchmark(s): {', '.join(unknown)}")
    failed = []
    for name in chosen:
        started = time.perf_counter()
        print(f"== bench_{name}", flush=True)
        code = subprocess.call([sys.executable, str(HERE / f"bench_{name}.py"), "--write"])
        print(f"== bench_{name}: exit {code} after {time.perf_counter() - started:.0f} s", flush=True)
        if code:
            failed.append(name)
    if failed:
        print("failed: " + ", ".join(failed), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

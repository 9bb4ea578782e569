"""Time the whole ``coalform solve FILE --algorithm optimal`` process (issue 2).

Generates the achievable missions of the issue (10 service types, 5 services per robot, 10 %
tasks) at n = 1,000 and n = 10,000 robots and times the complete command, interpreter start-up
and imports included, as a subprocess: one warm-up run, then the median (min, max) of
``--repeat`` runs, wall-clock and CPU (user + system) time. The machine may be shared: the
load average is printed with each line.

Usage: ``python benchmarks/bench_optimal.py [--repeat 5] [--json]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from coalform.problem import generate
from coalform.problem.io import save_problem

SIZES = (1_000, 10_000)


def coalform_command() -> list[str]:
    exe = shutil.which("coalform")
    return [exe] if exe else [sys.executable, "-m", "coalform.cli"]


def time_run(cmd: list[str]) -> tuple[float, float]:
    """(wall seconds, CPU seconds user + system) of one complete process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", action="store_true", help="time solve --json (10k records)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for n in SIZES:
            path = Path(tmp) / f"mission-{n}.json"
            save_problem(generate(n, 10, 10, 5, seed=1), path)
            cmd = [*coalform_command(), "solve", str(path), "--algorithm", "optimal"]
            if args.json:
                cmd.append("--json")
            time_run(cmd)  # warm-up: page cache, byte-compiled files
            runs = [time_run(cmd) for _ in range(args.repeat)]
            wall = [w for w, _ in runs]
            cpu = [c for _, c in runs]
            print(
                f"n={n:>6}{'  --json' if args.json else ''}  wall median "
                f"{statistics.median(wall):.3f} s (min {min(wall):.3f}, max {max(wall):.3f})  "
                f"cpu median {statistics.median(cpu):.3f} s  [{args.repeat} runs, "
                f"load average {os.getloadavg()[0]:.1f}]"
            )


if __name__ == "__main__":
    main()

"""Benchmark the survivors' optimum: the exact MILP after a fraction of the robots failed.

Per cell (robots, percent tasks, (S, k)) and instance: generate the paper's mission, remove a
seeded 5 % of the robots, and time :func:`coalform.survivors.survivors_optimum` (cold: a new
problem object each time, so nothing is cached). Prints the median and maximum seconds and
whether every value was proven.

    python benchmarks/bench_survivors_optimum.py [--robots 1000 10000] [--instances 3]
        [--fraction 0.05]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from coalform.problem import Problem, generate
from coalform.survivors import survivors_optimum

CELLS = [(10, 10, 5), (50, 10, 5), (10, 5, 5), (50, 5, 5), (50, 5, 2)]  # percent tasks, S, k


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--instances", type=int, default=3)
    ap.add_argument("--fraction", type=float, default=0.05)
    args = ap.parse_args()
    print(f"load average: {os.getloadavg()}")
    print(f"{'cell':24s} {'median s':>9s} {'max s':>7s} proven")
    for n in args.robots:
        for pct, S, k in CELLS:
            times, proven = [], []
            for seed in range(args.instances):
                p = generate(n, pct, S, k, seed=seed)
                rng = np.random.default_rng(seed)
                keep = np.sort(rng.choice(n, n - int(args.fraction * n), replace=False))
                q = Problem.from_arrays(p.capability[keep], p.requirements, p.utilities)
                start = time.perf_counter()
                _, ok, _ = survivors_optimum(q)
                times.append(time.perf_counter() - start)
                proven.append(ok)
            label = f"{n} {pct}% ({S},{k})"
            print(
                f"{label:24s} {statistics.median(times):9.3f} {max(times):7.3f} "
                f"{sum(proven)}/{len(proven)}",
                flush=True,
            )


if __name__ == "__main__":
    main()

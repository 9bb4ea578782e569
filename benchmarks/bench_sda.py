"""Benchmark of the simultaneous descending auction (issue 5). Plain script, not a test.

1. ``sda-m`` at 1,000 robots, 10 service types, 5 services per robot, 10 % tasks: wall time of
   the whole ``coalform solve`` process (subprocess), medians over instances and repeats.
2. The tie-break policies: median percent utility of ``sda-m`` per policy and cell, and the end
   rules (``end=exhausted``, the default, against ``end=at-floor``).
3. ``sda-sco``'s growth with coalition size: 25/50 robots at 50 % and 10 % tasks under a time
   limit (whole process), and a sweep of the planted coalition size at a fixed collective.

Usage: ``python benchmarks/bench_sda.py [--quick] [--sco-limit SECONDS]``. The machine is shared
and noisy: quote the medians.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from coalform.algorithms.registry import create
from coalform.limits import run_limited
from coalform.network.engine import Engine
from coalform.pipeline import solve
from coalform.problem import generate
from coalform.problem.io import save_problem


def cli_solve(path: Path, algorithm: str, *extra: str, timeout: float = 900) -> tuple[float, dict]:
    """Wall time of one ``coalform solve`` process and its JSON outcome."""
    cmd = [sys.executable, "-m", "coalform.cli", "solve", str(path), "-a", algorithm, "--json"]
    t0 = time.perf_counter()
    res = subprocess.run([*cmd, *extra], capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(res.stderr)
    return wall, json.loads(res.stdout)


def bench_sda_m(tmp: Path, instances: int, repeats: int) -> None:
    print("\n## sda-m, 1,000 robots, 10 service types, 5 per robot, 10 % tasks (whole process)\n")
    print(
        "| instance | wall s (median) | algorithm s | MB | messages | engine rounds | % utility |"
    )
    print("|---|---|---|---|---|---|---|")
    walls, algos, mbs, pcts = [], [], [], []
    for seed in range(instances):
        path = tmp / f"m{seed}.json"
        save_problem(generate(1000, 10, 10, 5, seed=seed), path)
        runs = [cli_solve(path, "sda-m") for _ in range(repeats)]
        wall = statistics.median(r[0] for r in runs)
        doc = runs[-1][1]
        walls.append(wall)
        algos.append(doc["runtime_s"])
        mbs.append(doc["communication_bytes"] / 1e6)
        pcts.append(doc["percent_utility"])
        print(
            f"| {seed} | {wall:.2f} | {doc['runtime_s']:.2f} | {mbs[-1]:.2f} | {doc['messages']} "
            f"| {doc['rounds']} | {doc['percent_utility']:.1f} |"
        )
    print(
        f"\nmedian over instances: wall {statistics.median(walls):.2f} s, algorithm "
        f"{statistics.median(algos):.2f} s, {statistics.median(mbs):.2f} MB, "
        f"{statistics.median(pcts):.1f} % utility"
    )


def bench_policies(instances: int) -> None:
    cells = [(1000, 10, 10, 5), (500, 10, 10, 1), (100, 10, 5, 2), (100, 50, 5, 2), (50, 50, 10, 5)]
    policies = ["fewest-services", "random", "least-contended", "lowest-id"]
    print("\n## tie-break policy: median percent utility of sda-m\n")
    print("| robots, % tasks, S, k | " + " | ".join(policies) + " |")
    print("|---|" + "---|" * len(policies))
    for cell in cells:
        row = []
        for policy in policies:
            vals = []
            for seed in range(instances):
                out = solve(generate(*cell, seed=seed), "sda-m", params={"tie_break": policy})
                vals.append(out.percent_utility)
            row.append(f"{statistics.median(vals):.1f}")
        print(f"| {cell} | " + " | ".join(row) + " |")


def bench_end(instances: int) -> None:
    cells = [(1000, 10, 10, 5), (500, 1, 10, 5), (500, 10, 5, 5), (100, 10, 1, 1)]
    ends = ["exhausted", "at-floor"]
    print("\n## end rule: median (min) percent utility of sda-m, engine rounds\n")
    print("| robots, % tasks, S, k | " + " | ".join(ends) + " |")
    print("|---|" + "---|" * len(ends))
    for cell in cells:
        row = []
        for end in ends:
            outs = [
                solve(generate(*cell, seed=seed), "sda-m", params={"end": end}, seed=seed)
                for seed in range(instances)
            ]
            pct = [o.percent_utility for o in outs]
            rounds = statistics.median(o.rounds for o in outs)
            row.append(f"{statistics.median(pct):.1f} ({min(pct):.1f}), {rounds:g} rounds")
        print(f"| {cell} | " + " | ".join(row) + " |")


def _run_sco(problem: Any) -> dict[str, Any]:
    algo = create("sda-sco")
    engine = Engine(
        n_robots=problem.n_robots, n_tasks=problem.n_tasks, n_services=problem.service_types
    )
    t0 = time.perf_counter()
    res = algo.run(problem, engine=engine, rng=np.random.default_rng(0))
    return {"seconds": time.perf_counter() - t0, **res.extras}


def bench_sco_cells(tmp: Path, limit: float, instances: int) -> None:
    print(f"\n## sda-sco, whole process, --time-limit {limit:g}\n")
    print("| robots | % tasks | S, k | max coalition | status | wall s | % utility |")
    print("|---|---|---|---|---|---|---|")
    for n, pct in [(25, 50), (50, 50), (25, 10), (50, 10)]:
        for S, k in [(5, 2), (10, 5)]:
            for seed in range(instances):
                problem = generate(n, pct, S, k, seed=seed)
                path = tmp / f"s{n}-{pct}-{S}-{seed}.json"
                save_problem(problem, path)
                wall, doc = cli_solve(path, "sda-sco", "--time-limit", str(limit))
                pu = doc["percent_utility"]
                print(
                    f"| {n} | {pct} | {S}, {k} | {int(problem.task_sizes.max())} | "
                    f"{doc['status']} | {wall:.1f} | {'-' if pu is None else f'{pu:.1f}'} |"
                )


def bench_sco_sweep(limit: float, n: int = 24) -> None:
    print(f"\n## sda-sco: planted coalition size sweep, {n} robots, 5 service types, 2 per robot")
    print(f"(algorithm only, limit {limit:g} s per run)\n")
    print("| tasks | mean coalition | max coalition | status | seconds | coalitions enumerated |")
    print("|---|---|---|---|---|---|")
    for m in sorted({max(1, round(n / size)) for size in (2, 3, 4, 5, 6, 8, 12)}, reverse=True):
        problem = generate(n, 100 * m / n + 1e-9, 5, 2, seed=1)
        out = run_limited(_run_sco, problem, time_limit=limit)
        sizes = problem.task_sizes
        if out.status == "ok":
            v = out.value
            tail = f"ok | {v['seconds']:.2f} | {v['coalitions_enumerated']:,}"
        else:
            tail = f"{out.status} | >{limit:g} | -"
        print(f"| {m} | {sizes.mean():.1f} | {int(sizes.max())} | {tail} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer instances and repeats")
    ap.add_argument("--sco-limit", type=float, default=60.0, help="sda-sco time limit (s)")
    ap.add_argument("--only-sweep", action="store_true", help="only the coalition-size sweep")
    ap.add_argument("--skip-sco", action="store_true", help="only the sda-m parts")
    args = ap.parse_args()
    if args.only_sweep:
        for n in (24, 40):
            bench_sco_sweep(args.sco_limit, n)
        return
    instances, repeats = (2, 1) if args.quick else (5, 3)
    print(f"# bench_sda ({time.strftime('%Y-%m-%d %H:%M')}, 2-core shared machine: noisy)")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        bench_sda_m(tmp, instances, repeats)
        bench_policies(3 if args.quick else 5)
        bench_end(3 if args.quick else 5)
        if args.skip_sco:
            return
        bench_sco_cells(tmp, args.sco_limit, 1 if args.quick else 2)
        for n in (24, 40):
            bench_sco_sweep(args.sco_limit, n)


if __name__ == "__main__":
    main()

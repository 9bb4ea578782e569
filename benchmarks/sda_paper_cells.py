"""SDA on the ``paper`` grid's own trials (issue 11.1): per-cell median and minimum percent utility.

Takes the trials of the built-in ``paper`` profile (same generator, problem seeds and run seeds as
``coalform experiment run paper``), keeps those of one algorithm up to ``--max-robots`` robots and
the first ``--instances`` instances per cell, runs each through the harness's own
:func:`coalform.experiments.runner.run_trial` (optimum included) and prints one row per cell.
``--param end=at-floor`` reruns the same trials under another policy (a paired comparison: the
run seeds do not depend on the parameters).

Usage: ``python benchmarks/sda_paper_cells.py [--algorithm sda-m] [--instances 5]
[--max-robots 500] [--workers 2] [--param end=at-floor] [--jsonl rows.jsonl]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from collections import Counter, defaultdict
from concurrent.futures import ProcessPoolExecutor
from math import nan
from typing import Any

from coalform.experiments.grid import Trial
from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import run_trial


def select(
    algorithm: str,
    instances: int,
    max_robots: int,
    params: dict[str, str],
    time_limit: float | None = None,
    memory_gb: float | None = None,
) -> list[Trial]:
    """The paper grid's trials of ``algorithm``, with ``params`` added to the grid's own (and
    the per-trial limits replaced when given)."""
    out = []
    for t in load_grid("paper").trials():
        if t.algorithm != algorithm or t.robots > max_robots or t.instance >= instances:
            continue
        merged = {**dict(t.params), **params}
        t = dataclasses.replace(t, params=tuple(sorted(merged.items())))
        if time_limit is not None:
            t = dataclasses.replace(t, time_limit_s=time_limit)
        if memory_gb is not None:
            t = dataclasses.replace(t, memory_limit_bytes=int(memory_gb * 2**30))
        out.append(t)
    # the largest cells first, so the pool's tail is short
    return sorted(out, key=lambda t: -t.robots)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--algorithm", default="sda-m")
    ap.add_argument("--instances", type=int, default=5)
    ap.add_argument("--max-robots", type=int, default=500)
    ap.add_argument("--min-robots", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--param", action="append", default=[], help="NAME=VALUE, repeatable")
    ap.add_argument("--jsonl", help="also write every row here")
    ap.add_argument("--time-limit", type=float, help="seconds per trial (default: the grid's)")
    ap.add_argument("--memory-gb", type=float, help="memory per trial (default: the grid's)")
    args = ap.parse_args()
    params = dict(p.split("=", 1) for p in args.param)
    trials = select(
        args.algorithm, args.instances, args.max_robots, params, args.time_limit, args.memory_gb
    )
    trials = [t for t in trials if t.robots >= args.min_robots]
    t0 = time.perf_counter()
    cells: dict[tuple[int, Any, int, int], list[dict[str, Any]]] = defaultdict(list)
    sink = open(args.jsonl, "w") if args.jsonl else None
    with ProcessPoolExecutor(args.workers) as pool:
        for row in pool.map(run_trial, trials):
            key = (
                row["robots"],
                row["percent_tasks"],
                row["service_types"],
                row["services_per_robot"],
            )
            cells[key].append(row)
            if sink:
                sink.write(json.dumps(row, default=str) + "\n")
                sink.flush()
    if sink:
        sink.close()
    print(
        f"# {args.algorithm} {params or ''}: {len(trials)} trials, "
        f"{time.perf_counter() - t0:.0f} s wall, {args.workers} workers"
    )
    print(
        "| robots | % tasks | S, k | trials | success | optimal | median % | min % | "
        "median MB (successful) | median engine rounds | statuses |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for key in sorted(cells):
        rows = cells[key]
        done = [r for r in rows if r["success"]]
        pct = [r["percent_utility"] for r in done if r["percent_utility"] is not None]
        optimal = sum(p >= 100 - 1e-9 for p in pct)
        mb = statistics.median(r["communication_bytes"] / 1e6 for r in done) if done else nan
        rounds = statistics.median(r["rounds"] for r in done) if done else nan
        statuses = ", ".join(
            f"{s} {c}" for s, c in sorted(Counter(r["status"] for r in rows).items())
        )
        print(
            f"| {key[0]} | {key[1]} | {key[2]}, {key[3]} | {len(rows)} | {len(done)} | {optimal} | "
            f"{statistics.median(pct) if pct else nan:.2f} | {min(pct) if pct else nan:.2f} | "
            f"{mb:.3g} | {rounds:g} | {statuses} |"
        )


if __name__ == "__main__":
    main()

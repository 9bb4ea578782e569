"""Benchmark GRAPE: whole-process timing of ``coalform solve`` (median of several runs).

Default cell: the issue's target, 1,000 robots, 50 % tasks (500 tasks), one service type,
fully connected network. Every message is delivered and counted by the engine as usual.

    python benchmarks/bench_grape.py                      # target cell, 5 runs
    python benchmarks/bench_grape.py --robots 200 --percent 10 --param join=open --repeats 3
    python benchmarks/bench_grape.py --policies           # every policy combination
    python benchmarks/bench_grape.py --algorithm grape-paper --repeats 3

Prints one line per configuration: median whole-process wall time (min-max), the algorithm's
own runtime_s, rounds, communication in MB, messages and percent utility.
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

POLICIES = [
    ("any", "equal-share"),
    ("any", "marginal"),
    ("open", "equal-share"),
    ("open", "marginal"),
]


def generate(robots: int, percent: float, seed: int, out: Path) -> None:
    cmd = [
        "coalform",
        "generate",
        "--robots",
        str(robots),
        "--percent-tasks",
        str(percent),
        "--service-types",
        "1",
        "--services-per-robot",
        "1",
        "--seed",
        str(seed),
        "-o",
        str(out),
    ]
    subprocess.run(cmd, check=True, capture_output=True)


def solve(
    path: Path, params: list[str], topology: str, algorithm: str = "grape"
) -> tuple[float, dict[str, object]]:
    cmd = ["coalform", "solve", str(path), "--algorithm", algorithm, "--json"]
    cmd += ["--topology", topology]
    for p in params:
        cmd += ["--param", p]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    return wall, json.loads(res.stdout)


def bench(path: Path, params: list[str], topology: str, repeats: int, algorithm: str) -> str:
    walls, outs = [], []
    for _ in range(repeats):
        wall, out = solve(path, params, topology, algorithm)
        walls.append(wall)
        outs.append(out)
    last = outs[-1]
    runtime = statistics.median(float(o["runtime_s"]) for o in outs)
    pct = last["percent_utility"]
    label = " ".join([algorithm, *params])
    wall = statistics.median(walls)
    return (
        f"{label:32s} {topology:14s} wall {wall:6.2f} s ({min(walls):.2f}-{max(walls):.2f})"
        f"  runtime_s {runtime:6.2f}  rounds {last['rounds']:6d}"
        f"  MB {int(last['communication_bytes']) / 1e6:9.1f}  messages {last['messages']:9d}"
        f"  util% {pct if pct is None else round(float(pct), 2)}  {last['status']}"
        f" cap_hit={last['round_cap_hit']}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--percent", type=float, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--topology", default="complete")
    ap.add_argument("--algorithm", default="grape", help="grape or grape-paper")
    ap.add_argument("--param", action="append", default=[], help="key=value, repeatable")
    ap.add_argument("--policies", action="store_true", help="run every join x reward policy")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"grape_{args.robots}_{args.percent:g}_{args.seed}.json"
        generate(args.robots, args.percent, args.seed, path)
        print(
            f"GRAPE, {args.robots} robots, {args.percent:g} % tasks, seed {args.seed},"
            f" median of {args.repeats} whole-process runs of `coalform solve`",
            flush=True,
        )
        configs = (
            [[f"join={j}", f"reward={r}"] for j, r in POLICIES] if args.policies else [args.param]
        )
        for params in configs:
            print(bench(path, params, args.topology, args.repeats, args.algorithm), flush=True)


if __name__ == "__main__":
    sys.exit(main())

"""Success and utility of RACHNA and RACHNA_dt over a grid of generated missions (issue #17).

Two grids:

* ``small`` (the issue's): 10, 15, 20, 25 robots; 10, 20, 50 % tasks; compositions (3,1),
  (3,2), (5,2), (5,3), (10,5); 40 instances each (seeds 1..40);
* ``paper``: the paper's sizes (25, 50, 100, 500, 1000 robots; 1, 10, 50 % tasks, 1 % only
  above 100 robots; compositions (1,1), (5,1), (5,5), (10,1), (10,5)), ``--instances`` per cell,
  up to ``--max-robots``.

Every trial is an in-process :func:`coalform.pipeline.solve` against the optimum (computed once per
instance). Prints success and mean percent utility per algorithm by size and by composition,
and every failure's generate arguments.

    python benchmarks/grid_rachna.py --grid small
    python benchmarks/grid_rachna.py --grid paper --instances 5 --max-robots 500
    python benchmarks/grid_rachna.py --grid paper --instances 3 --robots 1000
    python benchmarks/grid_rachna.py --algorithms rachna-dt --param rachna-dt:pick=greedy
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import time
from collections import defaultdict
from typing import Any

from coalform.pipeline import optimal_utility, solve
from coalform.problem import generate

GRIDS: dict[str, dict[str, Any]] = {
    "small": {
        "robots": [10, 15, 20, 25],
        "percent_tasks": [10, 20, 50],
        "compositions": [(3, 1), (3, 2), (5, 2), (5, 3), (10, 5)],
        "instances": 40,
    },
    "paper": {
        "robots": [25, 50, 100, 500, 1000],
        "percent_tasks": [1, 10, 50],
        "compositions": [(1, 1), (5, 1), (5, 5), (10, 1), (10, 5)],
        "instances": 25,
    },
}


def cells(
    grid: str, max_robots: int | None, robots: list[int] | None = None
) -> list[tuple[int, int, int, int]]:
    g = GRIDS[grid]
    out = []
    sizes = robots or g["robots"]
    for n, pct, (S, k) in itertools.product(sizes, g["percent_tasks"], g["compositions"]):
        if max_robots is not None and n > max_robots:
            continue
        if grid == "paper" and pct == 1 and n <= 100:
            continue  # the paper's rule: 1 % tasks only above 100 robots
        out.append((n, pct, S, k))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", choices=sorted(GRIDS), default="small")
    ap.add_argument("--instances", type=int, default=None, help="per cell (default: the grid's)")
    ap.add_argument("--max-robots", type=int, default=None)
    ap.add_argument("--robots", type=int, nargs="+", help="collective sizes (default: the grid's)")
    ap.add_argument("--algorithms", nargs="+", default=["rachna", "rachna-dt"])
    ap.add_argument(
        "--param", action="append", default=[], help="ALGO:k=v, a parameter for one algorithm"
    )
    ap.add_argument("--json", help="write every trial row to this file")
    args = ap.parse_args()
    params: dict[str, dict[str, str]] = defaultdict(dict)
    for item in args.param:
        algo, kv = item.split(":", 1)
        key, value = kv.split("=", 1)
        params[algo][key] = value
    instances = args.instances or GRIDS[args.grid]["instances"]
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for n, pct, S, k in cells(args.grid, args.max_robots, args.robots):
        for seed in range(1, instances + 1):
            p = generate(n, pct, S, k, seed=seed)
            opt, proven = optimal_utility(p)
            for algo in args.algorithms:
                out = solve(
                    p, algo, params=params.get(algo), optimal_value=opt, optimal_proven=proven
                )
                rows.append(
                    {
                        "algorithm": algo,
                        "robots": n,
                        "percent_tasks": pct,
                        "composition": f"({S},{k})",
                        "seed": seed,
                        "success": bool(out.success),
                        "status": out.status.value,
                        "percent_utility": out.percent_utility or 0.0,
                        "runtime_s": out.runtime_s,
                        "round_cap_hit": out.round_cap_hit,
                    }
                )
    elapsed = time.perf_counter() - t0
    for by in ("robots", "composition", "percent_tasks"):
        groups: dict[tuple[str, Any], list[dict[str, Any]]] = defaultdict(list)
        for r in rows:
            groups[(r["algorithm"], r[by])].append(r)
        print(f"\nby {by}:")
        for (algo, key), rs in sorted(groups.items(), key=lambda x: (x[0][0], str(x[0][1]))):
            ok = sum(r["success"] for r in rs)
            util = statistics.fmean(r["percent_utility"] for r in rs)
            print(
                f"  {algo:10s} {by}={key!s:8s} success {ok:4d}/{len(rs):4d} "
                f"({100 * ok / len(rs):5.1f} %)  mean utility {util:6.2f} %"
            )
    print("\nfailures (generate -n R -p P -S S -k K --seed SEED):")
    for r in rows:
        if not r["success"]:
            print(
                f"  {r['algorithm']:10s} n={r['robots']} p={r['percent_tasks']} "
                f"{r['composition']} seed={r['seed']} {r['status']}"
            )
    cells_seen = len({(r["robots"], r["percent_tasks"], r["composition"]) for r in rows})
    print(f"\n{len(rows)} trials, {cells_seen} cells, {elapsed:.1f} s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh)


if __name__ == "__main__":
    main()

"""SDA_SCO's communication (issue 11.3): what ours sends, and what a model in which every coalition
a task agent enumerates travelled would send. An estimate for docs/sda.md, not a policy.

For the ``paper`` grid's 25- and 50-robot trials (its own seeds), runs ``sda-sco`` (or ``sda-m``
where the enumeration would not finish: both send identical messages) with a trace and reports:

* ``ours MB``: the bytes our engine counted;
* ``coalitions/run``: the coalitions the paper's SDA_SCO enumerates, ``sum over rounds and active
  tasks of C(c_j, n_j)`` (``c_j`` = robots still unsold offering a service task ``j`` needs), as
  the paper's O(m n^k) *per iteration* implies (ours caches a search while a task's view is
  unchanged and enumerates far fewer);
* ``if coalitions travelled MB``: those coalitions at one message each, header + a list of
  ``n_j`` robot ids (12 + 4 + 4 n_j bytes, our size model), added to ours.

Usage: ``python benchmarks/sco_communication.py [--instances 5]``.
"""

from __future__ import annotations

import argparse
import math
import statistics
from collections import defaultdict
from typing import Any

import numpy as np

from coalform.algorithms.registry import create
from coalform.experiments.grid_toml import load_grid
from coalform.network.engine import Engine
from coalform.network.message import HEADER_BYTES
from coalform.problem import Problem, generate

_LIST_LENGTH = 4
_ROBOT_ID = 4


def enumerated_coalitions(problem: Problem, trace: list[dict[str, Any]]) -> tuple[int, int]:
    """Coalitions (and their bytes as messages) the paper's SDA_SCO enumerates over ``trace``."""
    listed = (problem.capability.astype(int) @ (problem.requirements > 0).T.astype(int)) > 0
    sold = np.zeros(problem.n_robots, dtype=bool)
    done = np.zeros(problem.n_tasks, dtype=bool)
    sizes = problem.task_sizes
    count = 0
    nbytes = 0
    for rec in trace:
        for j in np.flatnonzero(~done).tolist():
            c = int((listed[:, j] & ~sold).sum())
            k = int(sizes[j])
            combos = math.comb(c, k) if k <= c else 0
            count += combos
            nbytes += combos * (HEADER_BYTES + _LIST_LENGTH + _ROBOT_ID * k)
        for j, robots in rec["bought"].items():
            sold[robots] = True
            done[j] = True
        done[rec.get("stuck", [])] = True
    return count, nbytes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--instances", type=int, default=5)
    args = ap.parse_args()
    cells: dict[tuple[int, Any, int, int], list[tuple[float, int, float]]] = defaultdict(list)
    for t in load_grid("paper").trials():
        if t.algorithm != "sda-sco" or t.instance >= args.instances:
            continue
        problem = generate(t.robots, t.percent_tasks, t.service_types, t.services_per_robot, t.seed)
        # same messages for both variants (tests/test_sda.py); sda-m finishes where sco cannot
        algo = create("sda-m", {**dict(t.params), "trace": True})
        engine = Engine(
            n_robots=problem.n_robots, n_tasks=problem.n_tasks, n_services=problem.service_types
        )
        res = algo.run(problem, engine=engine, rng=np.random.default_rng(t.run_seed))
        ours = engine.stats().bytes
        count, extra = enumerated_coalitions(problem, res.extras["trace"])
        key = (t.robots, t.percent_tasks, t.service_types, t.services_per_robot)
        cells[key].append((ours / 1e6, count, (ours + extra) / 1e6))
    print("| robots | % tasks | S, k | ours MB | coalitions/run | if coalitions travelled MB |")
    print("|---|---|---|---|---|---|")
    for key in sorted(cells):
        rows = cells[key]
        ours = statistics.median(r[0] for r in rows)
        count = statistics.median(r[1] for r in rows)
        model = statistics.median(r[2] for r in rows)
        print(
            f"| {key[0]} | {key[1]} | {key[2]}, {key[3]} | {ours:.3f} | {count:.3g} | {model:.3g} |"
        )


if __name__ == "__main__":
    main()

"""The swarm's recovery beyond one killed process, measured (docs/guide/deploying.md,
"Measured"): every service host killed (the reserve robots take the service agents over),
GRAPE under loss and with a killed process, and the greedy drop rules against the simulator.

Each run is the whole launcher; the target is the survivors' optimum (every host killed), the
simulator's GRAPE utility on the same problem and seed (on the survivors' problem after a kill)
and the simulator's service-flow utility with the same ``drop`` rule.

    python benchmarks/bench_swarm_recovery.py [--runs 3] [--cases hosts-1,hosts-2,...]
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import time
from typing import Any

from coalform.problem import Problem, generate
from coalform.swarm.launcher import run_swarm, simulated
from coalform.swarm.service_flow import SwarmParams


def _seeds(processes: int, victims: list[int], k: int) -> list[int]:
    """The first ``k`` seeds whose ``--kill`` draw hits exactly ``victims``."""
    out: list[int] = []
    s = 0
    while len(out) < k:
        if sorted(random.Random(s).sample(range(processes), len(victims))) == victims:
            out.append(s)
        s += 1
    return out


def _survivors(p: Problem, doc: dict[str, Any]) -> Problem:
    gone = {int(p.robot_index[i]) for i in doc["failed_robots"]}
    keep = [i for i in range(p.n_robots) if i not in gone]
    return Problem.from_arrays(p.capability[keep], p.requirements, p.utilities)


def _unachievable(n: int, seed: int) -> Problem:
    base = generate(n, 10, 4, 2, seed=seed)
    keep = [i for i in range(base.n_robots) if i % 3]
    return Problem.from_arrays(base.capability[keep], base.requirements, base.utilities)


def _case(name: str, run: int) -> tuple[dict[str, Any], float, float]:
    """(result, target, seconds of the whole launcher)."""
    t = time.perf_counter()
    if name in ("hosts-1", "hosts-2"):  # S = 1 (or 2) and every service host's process killed
        S = 1 if name == "hosts-1" else 2
        seed = _seeds(4, list(range(S)), run + 1)[run]
        p = generate(100, 10, S, S, seed=seed)
        d = run_swarm(p, transport="zenoh", processes=4, kill=(S, 0.05), seed=seed)
        return d, d["optimal_utility_survivors"], time.perf_counter() - t
    if name.startswith("grape"):
        p = generate(100, 10, 1, 1, seed=run)
        kill = (1, 0.05) if name == "grape-kill" else None
        loss = 0.1 if name == "grape-loss" else 0.0
        d = run_swarm(
            p, algorithm="grape", transport="zenoh", processes=4, kill=kill, loss=loss, seed=run
        )
        whole = time.perf_counter() - t
        target = simulated(_survivors(p, d) if kill else p, run, "grape")["utility"]
        return d, target, whole
    drop = name.split("-")[1]  # greedy-cheapest, greedy-cover (zenoh, 100 robots less a third)
    p = _unachievable(150, run)
    d = run_swarm(p, transport="zenoh", processes=4, seed=run, params=SwarmParams(drop=drop))
    return d, d["simulated"]["utility"], time.perf_counter() - t


CASES = ("hosts-1", "hosts-2", "grape-loss", "grape-kill", "greedy-cheapest", "greedy-cover")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cases", default=",".join(CASES))
    args = ap.parse_args()
    for name in args.cases.split(","):
        rows = []
        for run in range(args.runs):
            load = os.getloadavg()[0]
            d, target, whole = _case(name, run)
            ratio = d["wire_bytes"] / d["simulated"]["communication_bytes"]
            ok = d["status"] == "ok" and d["utility"] == target
            rows.append((d["wall_s"], whole, ratio, ok))
            print(
                f"{name} run {run} (seed {d['seed']}): {'on target' if ok else 'OFF TARGET'} "
                f"utility {d['utility']:g}/{target:g} (optimum {d['optimal_utility']:g}), "
                f"wall {d['wall_s']:.2f} s, command {whole:.2f} s, wire {d['wire_bytes']:,} B "
                f"= {ratio:.2f}x simulator, failed {len(d['failed_robots'])}, load {load:.1f}",
                flush=True,
            )
        print(
            f"{name} median: wall {statistics.median(r[0] for r in rows):.2f} s, command "
            f"{statistics.median(r[1] for r in rows):.2f} s, wire "
            f"{statistics.median(r[2] for r in rows):.2f}x, on target {sum(r[3] for r in rows)}/"
            f"{len(rows)}, load {os.getloadavg()[0]:.1f}",
            flush=True,
        )


if __name__ == "__main__":
    main()

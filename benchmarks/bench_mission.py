"""Dynamic missions against the goals of docs/guide/missions.md.

The workload: ``--robots`` robots, (10,5), 10 % tasks at the start, Poisson arrivals and
exponential lifetimes giving about ``--events`` events over the horizon, the 250 kbit/s radio
model; on the perfect network, and under ``loss=0.1`` with robot failures in the timeline.
For each strategy it reports the integrated utility (% of the integrated optimum), the median
churn ratio, the mean bytes per event against the mean of a from-scratch re-formation of the
same mission, validity, and the runner's speed (events per second of ``run_mission``, and the
whole process), with the load average. With ``--cli`` every run is instead a whole
``coalform mission ... --json`` process (the console script next to this interpreter, on the
problem and timeline written to a temporary directory): ``runner s`` is then that process's
wall time, imports included, which is what the speed goal counts. ``cpu s`` is the CPU time
(user and system) of the same work, the figure to compare on a loaded machine.

    python benchmarks/bench_mission.py --robots 1000 --seeds 3
    python benchmarks/bench_mission.py --robots 10000 --seeds 1 --strategies warm
    python benchmarks/bench_mission.py --robots 1000 --seeds 3 --cli
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from coalform.dynamics import MissionNetwork, generate_timeline, run_mission, save_timeline
from coalform.problem import generate
from coalform.problem.io import save_problem


def workload(robots: int, seed: int, events: int, failures: bool):  # type: ignore[no-untyped-def]
    problem = generate(robots, 10, 10, 5, seed=seed)
    m = problem.n_tasks
    horizon = 100.0
    lifetime = 200.0  # lam * L = m keeps the number of tasks steady
    lam = m / lifetime
    expected = lam * horizon + m * (1 - np.exp(-horizon / lifetime)) + lam * horizon * 0.2
    scale = events / expected if not failures else 0.8 * events / expected
    fail = 0.2 * events / (robots * horizon) if failures else 0.0
    timeline = generate_timeline(
        problem,
        arrival_rate=lam * scale,
        lifetime=lifetime / scale,
        fail_rate=fail,
        rejoin_after=20.0,
        horizon=horizon,
        rng=np.random.default_rng(seed),
    )
    return problem, timeline


def run_cli(
    problem: Any, timeline: Any, algorithm: str, strategy: str, lossy: bool, seed: int
) -> tuple[dict[str, Any], float, float]:
    """One whole ``coalform mission --json`` process: its summary, wall and CPU time."""
    with tempfile.TemporaryDirectory() as tmp:
        p, t = Path(tmp) / "problem.json", Path(tmp) / "timeline.json"
        save_problem(problem, p)
        save_timeline(timeline, t)
        cmd = [str(Path(sys.executable).with_name("coalform")), "mission", str(p), "-t", str(t)]
        cmd += ["-a", algorithm, "--strategy", strategy, "--seed", str(seed), "--json"]
        if lossy:
            cmd += ["--channel", "loss=0.1"]
        t0, c0 = time.perf_counter(), _cpu(resource.RUSAGE_CHILDREN)
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        wall, cpu = time.perf_counter() - t0, _cpu(resource.RUSAGE_CHILDREN) - c0
        return json.loads(out), wall, cpu


def _cpu(who: int) -> float:
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--events", type=int, default=100)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--strategies", nargs="+", default=["warm", "restart"])
    ap.add_argument("--conditions", nargs="+", default=["perfect", "lossy"])
    ap.add_argument("--algorithm", default="service-flow")
    ap.add_argument("--cli", action="store_true", help="time whole coalform mission processes")
    args = ap.parse_args()
    t_proc = time.perf_counter()
    print(f"load average at start: {os.getloadavg()}")
    print(
        "| robots | network | strategy | seed | events | % integrated opt. | availability |"
        " median churn ratio | bytes/event | bytes/event restart | warm events | valid |"
        " runner s | cpu s | events/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    rows: dict[tuple[str, str], list[dict[str, float]]] = {}
    for cond in args.conditions:
        network = MissionNetwork(channel="loss=0.1" if cond == "lossy" else None)
        for seed in range(args.seeds):
            problem, timeline = workload(args.robots, seed, args.events, cond == "lossy")
            restart_bytes = None
            for strategy in sorted(args.strategies):  # restart first (its bytes are the yardstick)
                if args.cli:
                    s, wall, cpu = run_cli(
                        problem, timeline, args.algorithm, strategy, cond == "lossy", seed
                    )
                else:
                    t0, c0 = time.perf_counter(), _cpu(resource.RUSAGE_SELF)
                    r = run_mission(
                        problem,
                        timeline,
                        args.algorithm,
                        strategy=strategy,
                        network=network,
                        seed=seed,
                    )
                    wall = time.perf_counter() - t0
                    cpu = _cpu(resource.RUSAGE_SELF) - c0
                    s = r.summary()
                if strategy == "restart":
                    restart_bytes = s["mean_event_bytes"]
                rb = restart_bytes if restart_bytes is not None else float("nan")
                row = {
                    "pct": s["percent_integrated_utility"],
                    "churn": s["median_churn_ratio"] or float("nan"),
                    "bytes": s["mean_event_bytes"] or 0.0,
                    "ratio": (s["mean_event_bytes"] or 0.0) / rb
                    if rb == rb and rb
                    else float("nan"),
                    "eps": len(timeline.events) / wall,
                    "cpu_eps": len(timeline.events) / cpu,
                }
                rows.setdefault((cond, strategy), []).append(row)
                print(
                    f"| {args.robots} | {cond} | {strategy} | {seed} | {len(timeline.events)} |"
                    f" {s['percent_integrated_utility']:.2f} | {s['availability']:.3f} |"
                    f" {s['median_churn_ratio']} | {s['mean_event_bytes']:.0f} | {rb:.0f} |"
                    f" {s['warm_reformations']}/{s['reformations']} | {s['all_valid']} |"
                    f" {wall:.1f} | {cpu:.1f} | {row['eps']:.2f} |",
                    flush=True,
                )
    print()
    for (cond, strategy), rs in rows.items():
        med = {k: statistics.median(r[k] for r in rs) for k in rs[0]}
        print(
            f"median {cond} {strategy}: {med['pct']:.2f} % integrated optimum, churn ratio"
            f" {med['churn']:.2f}, bytes/event {med['bytes']:.0f} ({med['ratio']:.3f} of restart),"
            f" {med['eps']:.2f} events/s ({med['cpu_eps']:.2f} per CPU second)"
        )
    total = time.perf_counter() - t_proc
    print(f"whole process {total:.1f} s; load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()

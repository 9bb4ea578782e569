"""Benchmark ``service-flow`` on imperfect networks: the goals of issue 13, section 3.

Cells: robots (1,000 and 10,000) x composition ((10,5) and (5,5)) x tasks (10 % and 50 %) x
network (complete, and geometric: radius 0.1 at 1,000 robots, 0.03 at 10,000, both connected
on the generated layouts). Every faulty run uses ``--channel loss=0.1,delay=1-3 --failures
crash=0.05`` (crash rounds in the first half of the lossless run's rounds), with the default
``recovery=retransmit``. Per cell and instance it also runs the same problem without loss
twice: the fault-tolerant protocol where nothing is lost (a failure schedule whose crashes
come after the run: the lossless cost of fault tolerance, ``x ft``) and ``recovery=none`` (the
lossless protocol, ``x none``). The mobility rows add ``--mobility waypoint:0.01 --topology
geometric:0.1`` at 1,000 robots.

The crash window (``--window``): ``perfect`` (default) is what ``solve`` does, the first half
of the rounds of the same run on the perfect deployment (where the lossless protocol runs);
``ft`` is the first half of the fault-tolerant protocol's loss-free rounds (the window of the
code before the perfect deployment ran the lossless protocol, so that both versions face the
same crashes).

Columns: valid (checker-valid runs, no crashed robot), median (min) ``percent_utility_survivors``,
median (max) communication of the faulty run over the lossless run of the same protocol
(``x ft``) and over the ``recovery=none`` run (``x none``), median (max) ``runtime_s`` of the
algorithm, and the median time of the survivors' optimum (the reference's cost, apart).

    python benchmarks/bench_service_flow_faults.py [--robots 1000] [--instances 3]
        [--cells 10,5,10 ...] [--topologies complete geometric] [--mobility-only | --static-only]
        [--param transport=end-to-end ...] [--radius 0.1] [--window perfect|ft]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from coalform.allocation import check
from coalform.pipeline import solve
from coalform.problem import generate

CHANNEL = "loss=0.1,delay=1-3"
FAILURES = "crash=0.05"
LATE = "crash=0.05,at=1000000-1000000"  # an unreliable deployment on which nothing fails
RADIUS = {1000: "geometric:0.1", 10000: "geometric:0.03"}
CELLS = [(10, 10, 5), (50, 10, 5), (10, 5, 5), (50, 5, 5)]  # percent tasks, S, k


def _run(
    n: int,
    cell: tuple[int, int, int],
    topo: str,
    seed: int,
    mobility: str | None,
    params: dict[str, str] | None = None,
    window: str = "perfect",
):
    pct, S, k = cell
    problem = generate(n, pct, S, k, seed=seed)
    ft = solve(problem, "service-flow", seed=seed, topology=topo, params=params, failures=LATE)
    none = solve(problem, "service-flow", seed=seed, topology=topo, params={"recovery": "none"})
    if window == "ft":
        lossless = ft.rounds
    else:
        perfect = solve(problem, "service-flow", seed=seed, topology=topo, params=params)
        lossless = perfect.rounds
    out = solve(
        problem,
        "service-flow",
        seed=seed,
        topology=topo,
        channel=CHANNEL,
        failures=FAILURES,
        mobility=mobility,
        lossless_rounds=lossless,
        params=params,
    )
    failed = np.asarray(out.failed_robots, dtype=np.int64)
    valid = (
        out.status.value == "ok"
        and out.allocation is not None
        and check(problem, out.allocation, failed=failed).feasible
        and bool((out.allocation.task[failed] < 0).all())
    )
    return {
        "valid": valid,
        "pct": out.percent_utility_survivors or 0.0,
        "x_ft": out.communication_bytes / ft.communication_bytes,
        "x_none": out.communication_bytes / none.communication_bytes,
        "runtime": out.runtime_s,
        "opt_s": out.optimal_survivors_s,
        "rounds": out.rounds,
        "cap": out.round_cap_hit,
        "restarts": out.extras.get("restarts", 0),
        "failed": len(failed),
        "bytes": out.communication_bytes,
        "utility": out.utility,
    }


def _row(label: str, runs: list[dict[str, float]]) -> str:
    med, mx, mn = statistics.median, max, min
    pct = [r["pct"] for r in runs]
    xf = [r["x_ft"] for r in runs]
    xn = [r["x_none"] for r in runs]
    rt = [r["runtime"] for r in runs]
    return (
        f"{label:34s} {sum(r['valid'] for r in runs):2d}/{len(runs):<2d} "
        f"{med(pct):7.2f} ({mn(pct):6.2f}) {med(xf):5.2f} ({mx(xf):5.2f}) "
        f"{med(xn):5.2f} ({mx(xn):5.2f}) {med(rt):6.2f} ({mx(rt):6.2f}) "
        f"{med(r['opt_s'] for r in runs):7.2f} {med(r['rounds'] for r in runs):7.0f} "
        f"{sum(r['cap'] for r in runs):3d} {sum(r['restarts'] for r in runs):3d}"
    )


def _each(runs: list[dict[str, float]]) -> None:
    for i, r in enumerate(runs):
        print(
            f"    instance {i}: bytes {r['bytes']} rounds {r['rounds']} utility {r['utility']:g}"
            f" pct {r['pct']:.2f} runtime {r['runtime']:.3f} s",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[1000])
    ap.add_argument("--instances", type=int, default=3)
    ap.add_argument("--cells", nargs="+", default=None, help="pct,S,k e.g. 10,10,5")
    ap.add_argument("--topologies", nargs="+", default=["complete", "geometric"])
    ap.add_argument("--mobility-only", action="store_true")
    ap.add_argument("--static-only", action="store_true", help="no mobile rows")
    ap.add_argument("--radius", type=float, default=None, help="geometric radius for every size")
    ap.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="service-flow parameter for the faulty and its lossless run (e.g. transport=custody)",
    )
    ap.add_argument("--window", choices=["perfect", "ft"], default="perfect")
    ap.add_argument("--each", action="store_true", help="also print every run's figures")
    args = ap.parse_args()
    params = dict(p.split("=", 1) for p in args.param) or None
    cells = [tuple(int(x) for x in c.split(",")) for c in args.cells] if args.cells else CELLS
    print(f"load average: {os.getloadavg()}")
    print(
        f"{'cell (n, %tasks, S, k, network)':34s} valid {'%surv (min)':>15s} "
        f"{'x ft (max)':>13s} {'x none (max)':>13s} {'runtime s (max)':>15s} "
        f"{'opt s':>7s} {'rounds':>7s} cap rst"
    )
    t0 = time.time()
    for n in args.robots:
        for cell in cells:
            nets = [] if args.mobility_only else args.topologies
            for net in nets:
                geo = RADIUS.get(n, "geometric:0.1")
                if args.radius:
                    geo = f"geometric:{args.radius:g}"
                topo = "complete" if net == "complete" else geo
                runs = [
                    _run(n, cell, topo, seed, None, params, args.window)
                    for seed in range(args.instances)
                ]
                print(_row(f"{n} {cell[0]}% ({cell[1]},{cell[2]}) {topo}", runs), flush=True)
                if args.each:
                    _each(runs)
            if n == 1000 and not args.static_only:
                runs = [
                    _run(n, cell, "geometric:0.1", seed, "waypoint:0.01", params, args.window)
                    for seed in range(args.instances)
                ]
                print(_row(f"{n} {cell[0]}% ({cell[1]},{cell[2]}) mobile 0.01", runs), flush=True)
                if args.each:
                    _each(runs)
    print(f"total {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()

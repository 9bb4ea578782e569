"""Viability sweep of ``service-flow``: the paper's grid, the 10,000-robot cases, multi-hop runs.

Four parts, each printed as a table (medians over instances; the machine is shared, so timings
are noisy):

1. **Grid** (``--instances``, default 5): every combination of the ``viability`` profile
   (robots 25, 50, 100, 500, 1000; percent tasks 1 (only above 100 robots), 10, 50;
   compositions (S, k) in (1,1), (5,1), (5,5), (10,1), (10,5)), run through the experiment
   harness (``coalform experiment run GRID.toml``, the grid written next to the database,
   same base seed as the profile so the instances are the profile's first ones). Per
   combination: success rate, median and max runtime (the harness's algorithm time), max MB,
   min percent utility.
2. **Whole process at 1,000 robots** (``--process-instances``, default 2 per combination): a
   fresh ``coalform solve FILE --algorithm service-flow --json`` process timed end to end
   (import, load, exact optimum, run, checker), fully connected network.
3. **10,000 robots**, 10 service types, 5 per robot, 1 %, 10 %, 50 % tasks
   (``--big-instances``, default 3): whole-process time, MB, percent utility.
4. **Multi-hop**: ``geometric:R`` and ``grid`` topologies at 1,000 robots (and ``grid`` at
   10,000), whole-process runs.

    python benchmarks/sweep_service_flow.py [--instances 5] [--workers 2] [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from coalform.problem import generate
from coalform.problem.io import save_problem

GRID = """\
name = "service-flow-viability"
description = "service-flow on the viability grid (sample of {instances} instances)"
base_seed = 20240601
instances = {instances}
robots = [25, 50, 100, 500, 1000]
percent_tasks = [1, 10, 50]
compositions = [[1, 1], [5, 1], [5, 5], [10, 1], [10, 5]]
topology = "complete"
time_limit = "10min"
memory_limit = "4GB"
optimum_time_limit = 60

[[algorithms]]
name = "service-flow"

[[rules]]
when = {{ percent_tasks = 1 }}
require = {{ robots = {{ gt = 100 }} }}
reason = "1 % tasks only for collectives of more than 100 robots"
"""

COMPOSITIONS = [(1, 1), (5, 1), (5, 5), (10, 1), (10, 5)]


def _exe() -> list[str]:
    found = shutil.which("coalform")
    return [found] if found else [sys.executable, "-m", "coalform.cli"]


def _generate(path: Path, n: int, pct: int, s: int, k: int, seed: int) -> None:
    """The problem file (generated in this process: only ``solve`` is timed)."""
    save_problem(generate(n, pct, s, k, seed), path)


def _child_cpu() -> float:
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def _solve(path: Path, topology: str = "complete") -> tuple[float, dict]:
    """Wall time of one whole ``coalform solve`` process, and its outcome (with the process's
    CPU time, user + system, under ``"process_cpu_s"``: less sensitive to a loaded machine)."""
    cmd = [*_exe(), "solve", str(path), "--algorithm", "service-flow", "--json"]
    cmd += ["--topology", topology]
    c0, t0 = _child_cpu(), time.perf_counter()
    proc = subprocess.run(cmd, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    out = json.loads(proc.stdout)
    out["process_cpu_s"] = _child_cpu() - c0
    return wall, out


def _row(label: str, times: list[float], outs: list[dict]) -> str:
    ok = sum(o["success"] for o in outs)
    mb = max(o["communication_bytes"] for o in outs) / 1e6
    pu = min(o["percent_utility"] for o in outs)
    rounds = max(o["rounds"] for o in outs)
    cpu = [o["process_cpu_s"] for o in outs if "process_cpu_s" in o]
    cpu_text = f"cpu median {statistics.median(cpu):6.3f} s  " if cpu else ""
    return (
        f"{label:34s} runs {len(outs):3d}  success {100 * ok / len(outs):5.1f} %  "
        f"time median {statistics.median(times):6.3f} s max {max(times):6.3f} s  {cpu_text}"
        f"max MB {mb:7.3f}  min utility {pu:6.2f} %  max rounds {rounds}"
    )


def grid_part(out: Path, instances: int, workers: int) -> None:
    toml = out / "grid.toml"
    toml.write_text(GRID.format(instances=instances))
    db = out / "sweep.sqlite"
    run = [*_exe(), "experiment", "run", str(toml), "--db", str(db), "--workers", str(workers)]
    t0 = time.perf_counter()
    subprocess.run([*run, "--no-progress"], check=True)
    wall = time.perf_counter() - t0
    csv_path = out / "sweep.csv"
    subprocess.run(
        [*_exe(), "experiment", "export", "--db", str(db), "-o", str(csv_path)],
        check=True,
        capture_output=True,
    )
    cells: dict[tuple, list[dict]] = defaultdict(list)
    with csv_path.open() as fh:
        for row in csv.DictReader(fh):
            key = (
                int(row["robots"]),
                float(row["percent_tasks"]),
                int(row["service_types"]),
                int(row["services_per_robot"]),
            )
            cells[key].append(row)
    print(
        f"\n== 1. grid through the harness: {sum(map(len, cells.values()))} trials, "
        f"{len(cells)} combinations, {wall:.0f} s wall on {workers} workers"
    )
    all_rows = [r for rows in cells.values() for r in rows]
    for key in sorted(cells):
        rows = cells[key]
        times = [float(r["runtime_s"] or "nan") for r in rows]
        outs = [
            {
                "success": r["success"] in ("True", "true", "1"),
                "communication_bytes": float(r["communication_bytes"] or 0),
                "percent_utility": float(r["percent_utility"] or 0),
                "rounds": int(float(r["rounds"] or 0)),
            }
            for r in rows
        ]
        n, p, s, k = key
        print(_row(f"n={n} tasks={p:g}% S={s} k={k}", times, outs))
    ok = sum(r["success"] in ("True", "true", "1") for r in all_rows)
    pus = [float(r["percent_utility"] or 0) for r in all_rows]
    print(
        f"grid total: success {ok}/{len(all_rows)}, median utility "
        f"{statistics.median(pus):.2f} %, min utility {min(pus):.2f} %, max MB "
        f"{max(float(r['communication_bytes'] or 0) for r in all_rows) / 1e6:.3f}, "
        f"max runtime {max(float(r['runtime_s'] or 0) for r in all_rows):.3f} s"
    )


def process_part(tmp: Path, instances: int) -> None:
    print(f"\n== 2. whole `coalform solve` process at 1,000 robots ({instances} per combination)")
    allt, allo = [], []
    for pct in (1, 10, 50):
        for s, k in COMPOSITIONS:
            times, outs = [], []
            for i in range(instances):
                path = tmp / f"p1000_{pct}_{s}_{k}_{i}.json"
                _generate(path, 1000, pct, s, k, seed=1000 + i)
                t, o = _solve(path)
                times.append(t)
                outs.append(o)
            allt += times
            allo += outs
            print(_row(f"n=1000 tasks={pct}% S={s} k={k}", times, outs))
    print(_row("all 1,000-robot cells", allt, allo))


def big_part(tmp: Path, instances: int) -> None:
    print(f"\n== 3. 10,000 robots, 10 service types, 5 per robot ({instances} instances)")
    for pct in (1, 10, 50):
        times, outs = [], []
        for i in range(instances):
            path = tmp / f"p10000_{pct}_{i}.json"
            _generate(path, 10_000, pct, 10, 5, seed=7000 + i)
            t, o = _solve(path)
            times.append(t)
            outs.append(o)
        print(_row(f"n=10000 tasks={pct}% S=10 k=5", times, outs))


def multihop_part(tmp: Path) -> None:
    print("\n== 4. multi-hop topologies (whole process; MB counts every hop)")
    cases = [
        (1000, 10, 10, 5, "geometric:0.1"),
        (1000, 50, 10, 5, "geometric:0.1"),
        (1000, 10, 5, 5, "geometric:0.2"),
        (1000, 10, 10, 5, "grid"),
        (1000, 50, 10, 5, "grid"),
        (1000, 1, 10, 1, "grid"),
        (10_000, 10, 10, 5, "grid"),
    ]
    for n, pct, s, k, topo in cases:
        times, outs = [], []
        for i in range(2):
            path = tmp / f"mh{n}_{pct}_{s}_{k}_{i}.json"
            _generate(path, n, pct, s, k, seed=500 + i)
            t, o = _solve(path, topo)
            times.append(t)
            outs.append(o)
        print(_row(f"n={n} tasks={pct}% S={s} k={k} {topo}", times, outs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=5)
    ap.add_argument("--process-instances", type=int, default=2)
    ap.add_argument("--big-instances", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="keep the database and CSV here")
    ap.add_argument("--parts", default="1234", help="which parts to run, e.g. 34")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        out = args.out or tmp
        out.mkdir(parents=True, exist_ok=True)
        if "1" in args.parts:
            grid_part(out, args.instances, args.workers)
        if "2" in args.parts:
            process_part(tmp, args.process_instances)
        if "3" in args.parts:
            big_part(tmp, args.big_instances)
        if "4" in args.parts:
            multihop_part(tmp)


if __name__ == "__main__":
    main()

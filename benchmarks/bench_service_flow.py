"""Benchmark ``service-flow`` against ``sda-m`` and ``rachna-dt`` on the same instances.

Cells (robots, percent tasks, service types, services per robot), all at 1,000 robots, where
the paper found no viable algorithm: (1000, 10, 10, 5), (1000, 50, 10, 5), (1000, 50, 5, 5).
Every run is a fresh ``coalform solve FILE --algorithm A --json --time-limit T`` process timed
end to end; the table gives, per cell and algorithm, the median (max) whole-process wall time,
the median CPU time (user + system) of the process (less sensitive to a loaded machine), the
median MB and the median (min) percent utility over ``--instances`` instances (the same problem
files for every algorithm). Competitors that are not registered are listed as missing. The
machine is shared with other work: timings are noisy, hence medians.

    python benchmarks/bench_service_flow.py [--instances 3] [--time-limit 120]
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CELLS = [(1000, 10, 10, 5), (1000, 50, 10, 5), (1000, 50, 5, 5)]
ALGORITHMS = ["service-flow", "sda-m", "rachna-dt"]


def _exe() -> list[str]:
    found = shutil.which("coalform")
    return [found] if found else [sys.executable, "-m", "coalform.cli"]


def _child_cpu() -> float:
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def registered() -> set[str]:
    proc = subprocess.run([*_exe(), "algorithms", "--json"], capture_output=True, text=True)
    return {a["name"] for a in json.loads(proc.stdout)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=3)
    ap.add_argument("--time-limit", type=float, default=120.0)
    ap.add_argument("--algorithms", nargs="+", default=ALGORITHMS)
    args = ap.parse_args()
    have = registered()
    algos = [a for a in args.algorithms if a in have]
    missing = [a for a in args.algorithms if a not in have]
    if missing:
        print(f"not registered (left out): {', '.join(missing)}")
    header = (
        f"{'cell':28s} {'algorithm':13s} {'wall s (max)':>15s} {'cpu s':>7s} {'MB':>9s} "
        f"{'% utility (min)':>17s}"
    )
    print(header)
    with tempfile.TemporaryDirectory() as tmp:
        for n, pct, s, k in CELLS:
            files = []
            for i in range(args.instances):
                path = Path(tmp) / f"p{n}_{pct}_{s}_{k}_{i}.json"
                gen = ["generate", "-n", str(n), "-p", str(pct), "-S", str(s), "-k", str(k)]
                subprocess.run(
                    [*_exe(), *gen, "--seed", str(100 + i), "-o", str(path)],
                    check=True,
                    capture_output=True,
                )
                files.append(path)
            for algo in algos:
                times, cpus, mbs, pus, statuses = [], [], [], [], []
                for path in files:
                    cmd = [*_exe(), "solve", str(path), "--algorithm", algo, "--json"]
                    cmd += ["--time-limit", str(args.time_limit)]
                    c0, t0 = _child_cpu(), time.perf_counter()
                    proc = subprocess.run(cmd, capture_output=True, text=True)
                    times.append(time.perf_counter() - t0)
                    cpus.append(_child_cpu() - c0)
                    try:
                        out = json.loads(proc.stdout)
                    except json.JSONDecodeError:
                        out = {"status": "error", "communication_bytes": 0, "percent_utility": 0}
                    statuses.append(out["status"])
                    mbs.append((out.get("communication_bytes") or 0) / 1e6)
                    pus.append(out.get("percent_utility") or 0.0)
                bad = [st for st in statuses if st != "ok"]
                note = f"  statuses: {','.join(bad)}" if bad else ""
                print(
                    f"n={n} tasks={pct}% S={s} k={k}  {algo:13s} "
                    f"{statistics.median(times):7.2f} ({max(times):6.2f}) "
                    f"{statistics.median(cpus):7.2f} "
                    f"{statistics.median(mbs):9.3f} "
                    f"{statistics.median(pus):8.2f} ({min(pus):6.2f}){note}",
                    flush=True,
                )


if __name__ == "__main__":
    main()

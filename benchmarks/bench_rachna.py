"""Benchmark RACHNA and RACHNA_dt at the paper's largest cells, timing whole `coalform solve` runs.

Cells: 1,000 robots, 50 % tasks, (5 service types, 5 per robot: homogeneous) and (10 service
types, 5 per robot). Each run is a fresh ``coalform solve FILE --algorithm A --json`` process;
the script reports the median (min, max) wall time of the whole process over ``--repeats`` runs,
plus the outcome's auction rounds, engine rounds, messages and MB (identical across runs).

    python benchmarks/bench_rachna.py [--repeats 3] [--seed 1] [--algorithms rachna rachna-dt]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from coalform.algorithms.rachna import PHASES_PER_ROUND

CELLS = [(1000, 50, 5, 5), (1000, 50, 10, 5)]
"""(robots, percent tasks, service types, services per robot)."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--algorithms", nargs="+", default=["rachna", "rachna-dt"])
    ap.add_argument("--param", action="append", default=[], help="k=v passed to solve")
    args = ap.parse_args()
    found = shutil.which("coalform")  # the installed entry point, as a user runs it
    exe = [found] if found else [sys.executable, "-m", "coalform.cli"]
    with tempfile.TemporaryDirectory() as tmp:
        for n, pct, S, k in CELLS:
            path = Path(tmp) / f"p{n}_{pct}_{S}_{k}.json"
            gen = ["generate", "-n", str(n), "-p", str(pct), "-S", str(S), "-k", str(k)]
            subprocess.run(
                [*exe, *gen, "--seed", str(args.seed), "-o", str(path)],
                check=True,
                capture_output=True,
            )
            for algo in args.algorithms:
                times, out = [], {}
                for _ in range(args.repeats):
                    cmd = [*exe, "solve", str(path), "--algorithm", algo, "--json"]
                    for p in args.param:
                        cmd += ["--param", p]
                    t0 = time.perf_counter()
                    proc = subprocess.run(cmd, check=True, capture_output=True, text=True)
                    times.append(time.perf_counter() - t0)
                    out = json.loads(proc.stdout)
                # engine rounds per auction round: by acceptance policy (an int before #17)
                phases = (
                    PHASES_PER_ROUND
                    if isinstance(PHASES_PER_ROUND, int)
                    else PHASES_PER_ROUND[out["params"].get("acceptance", "atomic")]
                )
                print(
                    f"n={n} tasks={pct}% S={S} k={k} {algo:10s} "
                    f"process {statistics.median(times):6.2f} s "
                    f"(min {min(times):.2f}, max {max(times):.2f}, {len(times)} runs)  "
                    f"solve {out['runtime_s']:.2f} s  status {out['status']}  "
                    f"utility {out['percent_utility']:.2f} %  "
                    f"auction rounds {(out['rounds'] - 1) // phases}  "
                    f"engine rounds {out['rounds']}  messages {out['messages']}  "
                    f"MB {out['communication_bytes'] / 1e6:.1f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()

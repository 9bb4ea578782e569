"""The experiment harness's per-trial overhead, for this checkout beside a baseline.

Three parts, each for this checkout and for a baseline (default: commit 4342884, the last
before the lazy imports, extracted with ``git archive``), in the same run and interleaved so
that both see the same machine load; medians of ``--runs`` runs, each in a fresh process:

1. **Limited call** (``--calls`` calls of a no-op through ``coalform.limits.run_limited`` with
   time and memory limits): milliseconds per call, a fresh child per call, and for a checkout
   that has ``reuse_children`` one reused child.
2. **Trial breakdown** (``--trials`` SDA_M trials of 25 robots through ``run_trial`` in one
   process, as a worker runs them): per trial, the median wall time and its parts: the
   algorithm (``runtime_s``), instance and optimum, and the rest (child process, limits,
   checker, row), plus the first trial's ``runtime_s`` (the one that used to carry imports).
3. **Sweep** (``--sweep``): the 400 SDA_M trials of 25 robots (10 and 50 % tasks; (1,1),
   (5,1), (5,5), (10,5)) on ``--workers`` workers through ``run_experiment``, the store
   included: trials per second, mean ``runtime_s`` and a digest of the results (utility,
   rounds, bytes per trial), which must be equal for both.

The load average is printed with every figure: the machine is shared.

    python benchmarks/bench_harness.py [--runs 3] [--baseline REF] [--no-baseline] [--sweep]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SWEEP = """\
name = "bench-harness-sweep"
description = "400 small SDA_M trials: the harness's per-trial overhead"
base_seed = 7
instances = 50
robots = [25]
percent_tasks = [10, 50]
compositions = [[1, 1], [5, 1], [5, 5], [10, 5]]
topology = "complete"
time_limit = "30s"
memory_limit = "2GB"
optimum_time_limit = 10

[[algorithms]]
name = "sda-m"
"""

CALLS = r"""
import json, os, sys, time
import coalform.limits as limits
n = int(sys.argv[1])
out = {}
modes = ["fresh"] + (["reused"] if hasattr(limits, "reuse_children") else [])
for mode in modes:
    if mode == "reused":
        limits.reuse_children()
    limits.run_limited(os.getpid, time_limit=30, memory_limit=2**30)  # the first child
    t0 = time.perf_counter()
    for _ in range(n):
        limits.run_limited(os.getpid, time_limit=30, memory_limit=2**30)
    out[mode] = (time.perf_counter() - t0) / n * 1e3
print(json.dumps(out))
"""

TRIALS = r"""
import json, statistics, sys, time
try:
    from coalform.experiments.grid_toml import load_grid
except ImportError:  # revisions whose grid.py holds load_grid
    from coalform.experiments.grid import load_grid
import coalform.experiments.runner as runner
trials = load_grid(sys.argv[1]).trials()[: int(sys.argv[2])]
run = getattr(runner, "_pooled_trial", runner.run_trial)  # as a worker runs it
rows = [run(t) for t in trials]
def med(f):
    return statistics.median(f(r) for r in rows[1:])
print(json.dumps({
    "wall_ms": med(lambda r: r["trial_wall_s"]) * 1e3,
    "runtime_ms": med(lambda r: r["runtime_s"]) * 1e3,
    "instance_ms": med(lambda r: r["generate_s"] + r["optimum_s"]) * 1e3,
    "rest_ms": med(lambda r: r["trial_wall_s"] - r["runtime_s"] - r["generate_s"]
                   - r["optimum_s"]) * 1e3,
    "first_runtime_ms": rows[0]["runtime_s"] * 1e3,
}))
"""

RUN_SWEEP = r"""
import hashlib, json, os, sqlite3, statistics, sys, time
try:
    from coalform.experiments.grid_toml import load_grid
except ImportError:  # revisions whose grid.py holds load_grid
    from coalform.experiments.grid import load_grid
from coalform.experiments.runner import run_experiment
grid, db, workers = load_grid(sys.argv[1]), sys.argv[2], int(sys.argv[3])
t0 = time.perf_counter()
s = run_experiment(grid, db, workers=workers, progress=False)
wall = time.perf_counter() - t0
con = sqlite3.connect(db)
rt = [r[0] for r in con.execute("SELECT runtime_s FROM trials")]
rows = sorted(con.execute(
    "SELECT percent_tasks, service_types, services_per_robot, instance, utility, rounds,"
    " communication_bytes FROM trials").fetchall())
print(json.dumps({
    "trials": s.completed, "per_s": s.completed / wall,
    "mean_runtime_ms": statistics.mean(rt) * 1e3,
    "digest": hashlib.sha256(repr(rows).encode()).hexdigest()[:12], "statuses": s.by_status,
}))
"""


def baseline_src(ref: str, into: Path) -> Path:
    archive = subprocess.run(["git", "archive", ref, "src"], cwd=ROOT, capture_output=True)
    if archive.returncode != 0:
        raise SystemExit(f"cannot extract the baseline {ref}: {archive.stderr.decode()}")
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into / "src"


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def run(src: Path, code: str, *args: str) -> dict[str, object]:
    env = dict(os.environ, PYTHONPATH=str(src))
    out = subprocess.run(
        [sys.executable, "-c", code, *args], env=env, capture_output=True, text=True
    )
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def _num(value: object) -> float:
    assert isinstance(value, int | float)
    return float(value)


def report(title: str, results: dict[str, list[dict[str, object]]]) -> None:
    print(f"\n{title}  (load {load()})")
    for name, runs in results.items():
        keys = [k for k, v in runs[0].items() if isinstance(v, int | float)]
        cells = [f"{k} {statistics.median(_num(r[k]) for r in runs):.1f}" for k in keys]
        extra = {k: v for k, v in runs[0].items() if not isinstance(v, int | float)}
        print(f"  {name:5}  " + "  ".join(cells) + (f"  {extra}" if extra else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--baseline", default="4342884", help="git ref (default: 4342884)")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--calls", type=int, default=50)
    ap.add_argument("--trials", type=int, default=41)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sweep", action="store_true", help="also the 400-trial sweep")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        codes = {"new": ROOT / "src"}
        if not args.no_baseline:
            (tmp / "base").mkdir()
            codes["base"] = baseline_src(args.baseline, tmp / "base")
            print(f"baseline: {args.baseline}")
        grid = tmp / "sweep.toml"
        grid.write_text(SWEEP)
        print(f"load before: {load()}  (cores: {os.cpu_count()})")
        calls: dict[str, list[dict[str, object]]] = {k: [] for k in codes}
        trials: dict[str, list[dict[str, object]]] = {k: [] for k in codes}
        sweeps: dict[str, list[dict[str, object]]] = {k: [] for k in codes}
        for i in range(args.runs):
            for name, src in codes.items():  # interleaved: the same load for both
                calls[name].append(run(src, CALLS, str(args.calls)))
                trials[name].append(run(src, TRIALS, str(grid), str(args.trials)))
                if args.sweep:
                    db = tmp / f"{name}-{i}.db"
                    sweeps[name].append(run(src, RUN_SWEEP, str(grid), str(db), str(args.workers)))
        report("limited call, ms per call", calls)
        report(f"trial breakdown, ms per trial (median of {args.trials - 1})", trials)
        if args.sweep:
            report(f"sweep of 400 SDA_M trials on {args.workers} workers", sweeps)
        print(f"\nload after: {load()}")


if __name__ == "__main__":
    main()

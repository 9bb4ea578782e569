"""Reading, validating, solving, checking and writing problems of 10^4 .. 10^6 robots.

Two parts, each run for this checkout and for a baseline (by default the code of
``git merge-base HEAD main``, extracted to a temporary folder), in the same run and
interleaved, so that both see the same machine load:

1. **Breakdown** (in a fresh process per run and size), seconds:
   ``read`` (the file's bytes), ``validate`` (bytes to a validated Problem), ``algorithm``
   (``coalform.solve(problem, "service-flow")``: the run, the exact optimum and the
   checker inside solve), ``check`` (allocation file to checked result, as ``coalform check``
   does after loading the problem), ``write`` (problem file and allocation file).
2. **Whole process** (``coalform generate``, ``solve -a service-flow``, ``solve -a optimal``,
   ``check``): wall seconds, CPU seconds and peak RSS (MB).
3. **Sweep guard** (``--sweep``): 400 trials of 25 robots of service-flow on 2 workers through
   ``coalform experiment run``: trials per second (the harness's small-trial throughput).

Medians of ``--runs`` runs (default 3). The load average is printed before and after: the
machine is shared.

    python benchmarks/bench_io.py [--sizes 10000,100000,1000000] [--runs 3] [--baseline REF]
                                  [--sweep] [--no-baseline]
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

PHASES = r"""
import json, sys, time
from pathlib import Path
t = {}
path, alloc_path, out_dir = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
import coalform.problem.io as pio
from coalform.allocation import Allocation, check
from coalform import solve

t0 = time.perf_counter()
data = path.read_bytes()
t["read"] = time.perf_counter() - t0
t0 = time.perf_counter()
if hasattr(pio, "problem_from_bytes"):
    problem = pio.problem_from_bytes(data, source=str(path))
else:
    problem = pio.problem_from_dict(
        json.loads(data.decode(), object_pairs_hook=pio._pairs, parse_constant=pio._no_constant)
    )
t["validate"] = time.perf_counter() - t0
del data
t0 = time.perf_counter()
outcome = solve(problem, "service-flow")
t["algorithm"] = time.perf_counter() - t0
t0 = time.perf_counter()
pio.save_problem(problem, out_dir / "copy.json")
try:  # what each version's solve --allocation-out does
    from coalform.allocation import dump_allocation
    pio.write_atomic(alloc_path, dump_allocation(problem, outcome.allocation, "records"))
except ImportError:
    records = outcome.allocation.to_records(problem)
    pio.write_atomic(alloc_path, json.dumps(records, indent=1) + "\n")
t["write"] = time.perf_counter() - t0
t0 = time.perf_counter()
try:
    from coalform.allocation import load_allocation
    allocation = load_allocation(problem, alloc_path)
except ImportError:
    allocation = Allocation.from_records(problem, pio.read_json(alloc_path))
result = check(problem, allocation)
t["check"] = time.perf_counter() - t0
assert result.feasible
print(json.dumps(t))
"""


def timed(cmd: list[str], env: dict[str, str]) -> tuple[float, float, float]:
    """Wall, CPU and peak RSS (MB) of one command, measured by a wrapper process of its own."""
    wrapper = (
        "import resource, subprocess, sys, time, json\n"
        "s = time.perf_counter()\n"
        "r = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)\n"
        "w = time.perf_counter() - s\n"
        "u = resource.getrusage(resource.RUSAGE_CHILDREN)\n"
        "print(json.dumps([r.returncode, w, u.ru_utime + u.ru_stime, u.ru_maxrss / 1024,"
        " r.stderr.decode()[-500:]]))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", wrapper, *cmd], env=env, capture_output=True, text=True
    )
    rc, wall, cpu, rss, err = json.loads(done.stdout)
    if rc != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {rc}: {err}")
    return wall, cpu, rss


def baseline_src(ref: str, into: Path) -> Path:
    if ref == "merge-base":
        ref = subprocess.run(
            ["git", "merge-base", "HEAD", "main"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip()
    archive = subprocess.run(["git", "archive", ref, "src"], cwd=ROOT, capture_output=True)
    if archive.returncode != 0:
        raise SystemExit(f"cannot extract the baseline {ref}: {archive.stderr.decode()}")
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    print(f"baseline: {ref}")
    return into / "src"


def env_for(src: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(src)
    return env


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def generate_cmd(cli: list[str], n: int, out: Path) -> list[str]:
    """`coalform generate` of the benchmarked problem: n robots, 10 % tasks, S=10, k=5."""
    return [*cli, "generate", "-n", str(n), "-p", "10", "-S", "10", "-k", "5", "-o", str(out)]


def median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


SWEEP = """\
name = "bench-io-sweep"
description = "400 small trials: the harness's throughput"
base_seed = 11
instances = 50
robots = [25]
percent_tasks = [10, 50]
compositions = [[1, 1], [5, 1], [5, 5], [10, 5]]
topology = "complete"
time_limit = "30s"

[[algorithms]]
name = "service-flow"
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="10000,100000,1000000")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--baseline", default="merge-base", help="git ref (default: merge-base)")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--sweep", action="store_true", help="also the 400-trial sweep guard")
    ap.add_argument("--whole", action="store_true", help="also whole-process commands")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        codes = {"new": ROOT / "src"}
        if not args.no_baseline:
            (tmp / "base").mkdir()
            codes["base"] = baseline_src(args.baseline, tmp / "base")
        print(f"load before: {load()}  (cores: {os.cpu_count()})")
        cli = [sys.executable, "-m", "coalform.cli"]
        for n in sizes:
            prob = tmp / f"p{n}.json"
            subprocess.run(
                generate_cmd(cli, n, prob),
                env=env_for(codes["new"]),
                check=True,
                capture_output=True,
            )
            phases: dict[str, list[dict[str, float]]] = {k: [] for k in codes}
            whole: dict[str, dict[str, list[tuple[float, float, float]]]] = {k: {} for k in codes}
            for _ in range(args.runs):
                for name, src in codes.items():  # interleaved: the same load for both
                    env = env_for(src)
                    out = subprocess.run(
                        [sys.executable, "-c", PHASES, str(prob), str(tmp / "a.json"), str(tmp)],
                        env=env,
                        capture_output=True,
                        text=True,
                    )
                    if out.returncode != 0:
                        raise RuntimeError(out.stderr[-2000:])
                    phases[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
                    if not args.whole:
                        continue
                    alloc = tmp / f"alloc-{name}.json"
                    commands = {
                        "generate": generate_cmd(cli, n, tmp / f"g-{name}.json"),
                        "solve service-flow": [
                            *cli,
                            "solve",
                            str(prob),
                            "-a",
                            "service-flow",
                            "--allocation-out",
                            str(alloc),
                        ],
                        "solve optimal": [*cli, "solve", str(prob), "-a", "optimal"],
                        "check": [*cli, "check", str(prob), str(alloc)],
                    }
                    for label, cmd in commands.items():
                        whole[name].setdefault(label, []).append(timed(cmd, env))
            print(
                f"\n== {n} robots (10 % tasks, S=10, k=5), medians of {args.runs} runs, "
                f"load now {load()}"
            )
            keys = ["read", "validate", "algorithm", "check", "write"]
            print(f"{'phase (s)':<22}" + "".join(f"{k:>12}" for k in codes))
            for key in keys:
                print(
                    f"{key:<22}"
                    + "".join(f"{median([r[key] for r in phases[k]]):>12.3f}" for k in codes)
                )
            if args.whole:
                print(
                    f"{'whole process':<22}" + "".join(f"{k + ' wall/cpu/MB':>26}" for k in codes)
                )
                for label in whole["new"]:
                    cells = []
                    for k in codes:
                        runs = whole[k][label]
                        cells.append(
                            f"{median([r[0] for r in runs]):>9.2f}"
                            f"{median([r[1] for r in runs]):>8.2f}"
                            f"{median([r[2] for r in runs]):>9.0f}"
                        )
                    print(f"{label:<22}" + "".join(f"{c:>26}" for c in cells))
        if args.sweep:
            grid = tmp / "sweep.toml"
            grid.write_text(SWEEP)
            print(f"\n== sweep: 400 trials of 25 robots, service-flow, 2 workers, load {load()}")
            for _ in range(args.runs):
                for name, src in codes.items():
                    db = tmp / f"sweep-{name}.db"
                    db.unlink(missing_ok=True)
                    wall, _cpu, _ = timed(
                        [*cli, "experiment", "run", str(grid), "--db", str(db), "--workers", "2"],
                        env_for(src),
                    )
                    print(f"{name:>6}: {wall:6.2f} s wall, {400 / wall:6.1f} trials/s")
        print(f"\nload after: {load()}")


if __name__ == "__main__":
    main()

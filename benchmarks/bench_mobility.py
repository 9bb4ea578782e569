"""Benchmark moving robots: the same mobile runs with the engine of a baseline revision and
with this checkout's, in one session on one machine, checking that every result is identical.

Each instance generates a problem, runs it on the perfect network to get the lossless round
count (untimed), then runs it with ``--mobility waypoint:V --topology geometric:R`` plus the
faulty channel and crashes of issue 13 (``loss=0.1,delay=1-3``, ``crash=0.05``) and times it.
Both versions run in fresh subprocesses, alternating instance by instance (before, after,
before, ...) so that a change in the machine's load hits both alike. Reported per instance:
the algorithm's ``runtime_s`` (wall clock, as in the outcome), the CPU time of the whole solve
(less sensitive to other processes on the machine, but it includes the survivors' optimum,
whose wall time ``opt`` is shown beside it), the rounds, and whether allocation,
rounds, bytes, messages, transmissions, losses and ``network_time_s`` agree exactly.

The baseline is a git revision (default ``8cf3527``: main with the engine as it was before
the links of moving robots were made lazy), exported with ``git archive`` into a temporary
directory.

    python benchmarks/bench_mobility.py [--instances 3] [--robots 1000] [--baseline REV]
        [--algorithms service-flow ...] [--cell 10,10,5] [--speed 0.01] [--radius 0.1]
        [--after REV] [--no-baseline]

``--after REV`` times a revision instead of this checkout (e.g. the lazy engine with an older
service-flow: ``--baseline 5a97d11 --after eae3559``, the protocol before ``drop=exact``).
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
CHANNEL = "loss=0.1,delay=1-3"
FAILURES = "crash=0.05"

WORKER = r"""
import hashlib, json, sys, time
from coalform.problem import generate
from coalform import solve
spec = json.loads(sys.argv[1])
pct, S, k = spec["cell"]
p = generate(spec["robots"], pct, S, k, seed=spec["seed"])
topo = f"geometric:{spec['radius']}"
lossless = solve(p, spec["algorithm"], seed=spec["seed"], topology=topo).rounds
cpu = time.process_time()
o = solve(p, spec["algorithm"], seed=spec["seed"], topology=topo, channel=spec["channel"],
          failures=spec["failures"], mobility=f"waypoint:{spec['speed']}",
          lossless_rounds=lossless)
cpu = time.process_time() - cpu  # the whole solve, the survivors' optimum included
a = o.allocation
digest = hashlib.sha256(
    (a.task.tobytes() + a.service.tobytes()) if a is not None else b"none"
).hexdigest()[:16]
print(json.dumps({
    "runtime_s": o.runtime_s, "cpu_s": cpu, "opt_s": o.optimal_survivors_s, "rounds": o.rounds,
    "pct": o.percent_utility_survivors,
    "fingerprint": [o.status.value, digest, o.rounds, o.communication_bytes, o.messages,
                    o.transmissions, o.messages_lost, repr(o.network_time_s),
                    list(o.failed_robots)],
}))
"""


def _run(src: Path, spec: dict[str, object]) -> dict[str, object]:
    env = dict(os.environ, PYTHONPATH=str(src))
    out = subprocess.run(
        [sys.executable, "-c", WORKER, json.dumps(spec)],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def _export(rev: str, into: Path) -> Path:
    into.mkdir(parents=True)
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "src"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into / "src"


def _med(runs: list[dict[str, object]], key: str) -> float:
    return statistics.median(float(r[key]) for r in runs)  # type: ignore[arg-type]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=3)
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--algorithms", nargs="+", default=["service-flow"])
    ap.add_argument("--cell", default="10,10,5", help="percent tasks, S, k")
    ap.add_argument("--speed", type=float, default=0.01)
    ap.add_argument("--radius", type=float, default=0.1)
    ap.add_argument("--baseline", default="8cf3527", help="git revision to compare with")
    ap.add_argument("--after", default=None, help="git revision to time instead of this checkout")
    ap.add_argument("--no-baseline", action="store_true", help="time this checkout only")
    args = ap.parse_args()
    cell = [int(x) for x in args.cell.split(",")]
    print(f"load average at start: {os.getloadavg()}", flush=True)
    print(f"baseline {args.baseline}, after {args.after or 'this checkout'}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        after = ROOT / "src"
        if args.after is not None:
            after = _export(args.after, Path(tmp) / "after")
        versions = {"after": after}
        if not args.no_baseline:
            versions = {"before": _export(args.baseline, Path(tmp) / "before"), **versions}
        for algorithm in args.algorithms:
            runs: dict[str, list[dict[str, object]]] = {v: [] for v in versions}
            for seed in range(args.instances):
                spec = {
                    "algorithm": algorithm,
                    "robots": args.robots,
                    "cell": cell,
                    "seed": seed,
                    "radius": args.radius,
                    "speed": args.speed,
                    "channel": CHANNEL,
                    "failures": FAILURES,
                }
                for name, src in versions.items():
                    r = _run(src, spec)
                    runs[name].append(r)
                    print(
                        f"{algorithm} n={args.robots} seed={seed} {name:6s} "
                        f"runtime {float(r['runtime_s']):7.2f} s  "
                        f"solve cpu {float(r['cpu_s']):7.2f} s (opt {float(r['opt_s']):5.2f} s)"
                        f"  rounds {r['rounds']}  %surv {float(r['pct'] or 0):.2f}",  # type: ignore[arg-type]
                        flush=True,
                    )
                if "before" in runs:
                    same = runs["before"][-1]["fingerprint"] == runs["after"][-1]["fingerprint"]
                    print(f"    identical results: {same}", flush=True)
                    if not same:
                        raise SystemExit(
                            f"results differ: {runs['before'][-1]} vs {runs['after'][-1]}"
                        )
            for name, rs in runs.items():
                print(
                    f"{algorithm} {name:6s} median of {len(rs)}: runtime_s "
                    f"{_med(rs, 'runtime_s'):.2f}, solve cpu {_med(rs, 'cpu_s'):.2f} s"
                )
            if "before" in runs:
                b, a = runs["before"], runs["after"]
                print(
                    f"{algorithm} speed-up (median runtime_s): "
                    f"{_med(b, 'runtime_s') / _med(a, 'runtime_s'):.1f}x"
                )
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()

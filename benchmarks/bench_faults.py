"""The published algorithms on an imperfect network: ``recovery=none`` against each default.

For every robot count, instance and algorithm (GRAPE on (1,1), the auctions on (10,5); 10 %
tasks; complete network): one lossless run gives the crash window (the first half of its
rounds), then each channel with ``crash=0.05`` under both policies, with the same network seed
for every algorithm of an instance (a paired comparison). Prints one markdown row per cell:
runs valid (checker, failed robots excluded), median and minimum percent of the survivors'
optimum (invalid runs count 0), median engine rounds, round-cap hits, median MB.

    python benchmarks/bench_faults.py --robots 200 1000 --instances 3 --jsonl faults.jsonl
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

from coalform.pipeline import optimal_utility, solve
from coalform.problem import generate

ALGORITHMS: dict[str, tuple[int, int]] = {
    "grape": (1, 1),
    "grape-paper": (1, 1),
    "rachna": (10, 5),
    "rachna-dt": (10, 5),
    "sda-m": (10, 5),
}
CHANNELS = ("loss=0.05", "loss=0.1")
FAILURES = "crash=0.05"


def _row(out: Any) -> dict[str, Any]:
    valid = out.status.value in ("ok", "no_assignment")
    return {
        "status": out.status.value,
        "valid": valid,
        "pct_survivors": (out.percent_utility_survivors or 0.0) if valid else 0.0,
        "rounds": out.rounds,
        "cap_hit": bool(out.round_cap_hit),
        "mb": (out.communication_bytes or 0) / 1e6,
        "lost_to_crash": len((out.extras or {}).get("tasks_lost_to_crash", [])),
        "failed": len(out.failed_robots or ()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[200, 1000])
    ap.add_argument("--instances", type=int, default=3)
    ap.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS))
    ap.add_argument("--jsonl", default=None, help="also write every run as a JSON line")
    args = ap.parse_args()
    rows: list[dict[str, Any]] = []
    sink = open(args.jsonl, "w") if args.jsonl else None
    t_start = time.perf_counter()
    for n in args.robots:
        for inst in range(args.instances):
            seed = 1000 * n + inst
            problems = {
                comp: generate(n, 10, comp[0], comp[1], seed=seed)
                for comp in {ALGORITHMS[a] for a in args.algorithms}
            }
            optimum = {comp: optimal_utility(p) for comp, p in problems.items()}
            for name in args.algorithms:
                comp = ALGORITHMS[name]
                p = problems[comp]
                value, proven = optimum[comp]
                lossless = solve(p, name, seed=seed, optimal_value=value, optimal_proven=proven)
                for channel in CHANNELS:
                    for policy in ("none", "default"):
                        params = {"recovery": "none"} if policy == "none" else {}
                        out = solve(
                            p,
                            name,
                            params=params,
                            seed=seed,
                            channel=channel,
                            failures=FAILURES,
                            network_seed=seed,
                            lossless_rounds=lossless.rounds,
                            optimal_value=value,
                            optimal_proven=proven,
                        )
                        row = {
                            "robots": n,
                            "instance": inst,
                            "algorithm": name,
                            "channel": channel,
                            "policy": policy,
                            "lossless_rounds": lossless.rounds,
                            "lossless_mb": (lossless.communication_bytes or 0) / 1e6,
                            **_row(out),
                        }
                        rows.append(row)
                        if sink is not None:
                            sink.write(json.dumps(row) + "\n")
                            sink.flush()
    if sink is not None:
        sink.close()
    print(f"# {len(rows)} runs in {time.perf_counter() - t_start:.0f} s")
    print(
        "| robots | algorithm | channel (+ crash=0.05) | recovery | valid | % survivors' optimum "
        "median / min | rounds (lossless) | cap hit | MB (lossless) | tasks lost to crash |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    keys = sorted({(r["robots"], r["algorithm"], r["channel"], r["policy"]) for r in rows})
    order = {a: i for i, a in enumerate(ALGORITHMS)}
    keys.sort(key=lambda k: (k[0], order.get(k[1], 99), k[2], k[3] != "none"))
    for n, name, channel, policy in keys:
        want = (n, name, channel, policy)
        cell = [r for r in rows if (r["robots"], r["algorithm"], r["channel"], r["policy"]) == want]
        pct = [r["pct_survivors"] for r in cell]
        print(
            f"| {n} | {name} | {channel} | {policy} | {sum(r['valid'] for r in cell)}/{len(cell)}"
            f" | {statistics.median(pct):.1f} / {min(pct):.1f}"
            f" | {statistics.median(r['rounds'] for r in cell):.0f}"
            f" ({statistics.median(r['lossless_rounds'] for r in cell):.0f})"
            f" | {sum(r['cap_hit'] for r in cell)}"
            f" | {statistics.median(r['mb'] for r in cell):.2f}"
            f" ({statistics.median(r['lossless_mb'] for r in cell):.2f})"
            f" | {statistics.median(r['lost_to_crash'] for r in cell):.0f} |"
        )


if __name__ == "__main__":
    main()

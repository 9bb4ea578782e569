"""The swarm runtime's goals, measured (docs/guide/deploying.md, "Measured").

Each case runs the whole launcher (processes, rendezvous, run, collection, checker) on a
generated mission ((S, k) = (10, 5), tasks 10 % of the robots) and prints one line per run and
the medians: wall time to quiescence, the whole command's time, the verdict against the
target (the optimum; the survivors' optimum after a kill; for GRAPE, the simulator's utility
on the same seed), wire bytes against the simulator's counted bytes under the same conditions
(the same loss, the same robots crashed: its fault-tolerant protocol off the perfect
deployment), and where the wire bytes go (messages by type; headers, acknowledgements and
resends).

    python benchmarks/bench_swarm.py [--runs 3] [--cases zenoh-100,zenoh-1000,...]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from coalform.problem import generate
from coalform.swarm.launcher import run_swarm

CASES = {
    # name: (robots, transport, processes, kill, loss)
    "zenoh-100": (100, "zenoh", 4, None, 0.0),
    "zenoh-1000": (1000, "zenoh", 4, None, 0.0),
    "inproc-10000": (10000, "inproc", 1, None, 0.0),
    "zenoh-100-kill": (100, "zenoh", 4, (1, 0.05), 0.0),
    "zenoh-100-loss": (100, "zenoh", 4, None, 0.1),
    "inproc-1000-loss": (1000, "inproc", 1, None, 0.1),
    "zenoh-20-one-per-process": (20, "zenoh", 20, None, 0.0),
    "zenoh-100-grape": (100, "zenoh", 4, None, 0.0),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cases", default=",".join(CASES))
    args = ap.parse_args()
    for name in args.cases.split(","):
        n, transport, procs, kill, loss = CASES[name]
        rows = []
        for run in range(args.runs):
            grape = name.endswith("grape")
            # GRAPE's model has one service type: the generator's (S, k) = (1, 1) missions
            p = generate(n, 10, 1, 1, seed=run) if grape else generate(n, 10, 10, 5, seed=run)
            load = os.getloadavg()[0]
            t = time.perf_counter()
            d = run_swarm(
                p,
                algorithm="grape" if grape else "service-flow",
                transport=transport,
                processes=procs,
                kill=kill,
                loss=loss,
                seed=run,
            )
            whole = time.perf_counter() - t
            target = d["optimal_utility_survivors"] if kill else d["optimal_utility"]
            if grape:  # GRAPE is a hedonic game: the target is the simulator's utility
                target = d["simulated"]["utility"]
            sim = d["simulated"]
            ratio = d["wire_bytes"] / sim["communication_bytes"]
            ok = d["status"] == "ok" and d["utility"] == target
            rows.append((d["wall_s"], whole, ratio, ok))
            layers = ", ".join(f"{k} {v:,}" for k, v in d["wire_by_layer"].items())
            top = sorted(d["wire_by_type"].items(), key=lambda kv: -kv[1])[:4]
            print(
                f"{name} run {run}: {'on target' if ok else 'OFF TARGET'} "
                f"utility {d['utility']:g}/{target:g}, wall {d['wall_s']:.2f} s, "
                f"command {whole:.2f} s, wire {d['wire_bytes']:,} B = {ratio:.2f}x simulator "
                f"({sim['communication_bytes']:,} B, {sim['rounds']} rounds, "
                f"{sim['conditions']}), failed {len(d['failed_robots'])}, load {load:.1f}\n"
                f"    wire: {layers}; by type: {', '.join(f'{k} {v:,}' for k, v in top)}",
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

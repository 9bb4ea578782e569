"""The reliable layer's hot path (``coalform.network.reliable``): CPU time per step.

Two steps that dominate service-flow's fault-tolerant and lossy warm-start runs, on a complete
network of ``--robots`` robots under ``loss=0.1``:

* ``heartbeat``: every service multicasts its status to every other (10 services: 90
  acknowledged unicasts per step);
* ``assign``: the services send one unicast to each of ``--robots`` robots.

It prints the median over ``--repeats`` timings of ``--steps`` steps each (CPU time, so a
loaded machine inflates it less than wall time), the rounds a step lasts, and the load.
Compare two versions in the same run, e.g. with ``PYTHONPATH=<other checkout>/src``.

    python benchmarks/bench_reliable.py
    python benchmarks/bench_reliable.py --robots 10000 --steps 50
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from coalform.network.channel import parse_channel
from coalform.network.engine import Engine
from coalform.network.message import AgentKind, message_type
from coalform.network.model import Network
from coalform.network.reliable import ReliableTransport
from coalform.network.topology import Topology

_S, _R = AgentKind.SERVICE, AgentKind.ROBOT
STATUS = message_type("status", _S, _S, fields={"height": "int", "excess": "int"})
ASSIGN = message_type("assign", _S, _R, fields={"task": "int"})


def _engine(robots: int, services: int, seed: int) -> Engine:
    topo = Topology(robots)
    net = Network(topo, channel=parse_channel("loss=0.1"), channel_rng=np.random.default_rng(seed))
    return Engine(n_robots=robots, n_tasks=1, n_services=services, topology=topo, network=net)


def run(kind: str, robots: int, services: int, steps: int, seed: int) -> tuple[float, float]:
    """CPU seconds per step and rounds per step of ``steps`` steps of ``kind``."""
    eng = _engine(robots, services, seed)
    net = ReliableTransport(eng, ack_prefix="sf-")
    svc = np.arange(services)
    to = np.arange(robots)
    t0 = time.process_time()
    for _ in range(steps):
        if kind == "heartbeat":
            zeros = np.zeros(services, dtype=np.int64)
            net.multicast(STATUS, svc, fields={"height": zeros, "excess": zeros})
        else:
            net.send(ASSIGN, to % services, to, fields={"task": to % 7})
        net.exchange()
    return (time.process_time() - t0) / steps, eng.round / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--services", type=int, default=10)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()}")
    print("| step | robots | ms per step (median) | rounds per step |")
    print("|---|---|---|---|")
    for kind in ("heartbeat", "assign"):
        runs = [
            run(kind, args.robots, args.services, args.steps, seed) for seed in range(args.repeats)
        ]
        ms = statistics.median(r[0] for r in runs) * 1e3
        rounds = statistics.median(r[1] for r in runs)
        print(f"| {kind} | {args.robots} | {ms:.2f} | {rounds:.1f} |")
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()

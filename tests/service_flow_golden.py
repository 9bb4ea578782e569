"""Recorded outcomes of ``service-flow`` (allocation, communication bytes, rounds), to prove a
refactoring changes nothing.

Every case is one ``solve`` run: a problem (generated missions, and random problems that
cannot all be staffed), a network condition (perfect; ``loss=0.1,delay=1-3`` with
``crash=0.05`` as in ``benchmarks/bench_service_flow_faults.py``, plus harsher ones), a
topology and the algorithm's parameters. Faulty runs are given their ``lossless_rounds``
explicitly (recorded with the case), so the crash schedule is a fact of the case, not of the
protocol's lossless run. A case's fingerprint is the SHA-256 of the allocation's task and
service arrays, the communication bytes and the rounds.

On the perfect deployment (``engine.reliable``) every ``recovery`` runs the lossless protocol;
the recording was made before that rule, when the default ran the fault-tolerant protocol
there too. So a perfect-network case whose parameters ask for recovery is compared twice: with
the deployment *declared* unreliable (:func:`unreliable_deployment`: the fault-tolerant
protocol, which must match the recording byte for byte) and as it is (which must match the
same case with ``recovery=none``, byte for byte).

    python tests/service_flow_golden.py --record   # rewrite tests/data/service_flow_golden.json
    python tests/service_flow_golden.py            # compare, print the differences
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from coalform.network.engine import Engine
from coalform.pipeline import solve
from coalform.problem import generate
from coalform.problem.model import Problem

GOLDEN = Path(__file__).parent / "data" / "service_flow_golden.json"

FAULTS = ("loss=0.1,delay=1-3", "crash=0.05")
HARSH = ("loss=0.3,delay=0-2", "crash=0.2")
BURSTY = ("burst=3,loss=0.2", "crash=0.1,rejoin=6")
PARAMS: dict[str, dict[str, str]] = {
    "default": {},
    "none": {"recovery": "none"},
    "cheapest": {"drop": "cheapest"},
    "cover-none": {"drop": "cover", "recovery": "none"},
    "epoch": {"recover": "epoch"},
    "e2e": {"transport": "end-to-end"},
    "timeout": {"recovery": "timeout"},
    "uniform": {"initial": "uniform"},
}


def _random_problem(seed: int) -> Problem:
    """A small problem whose tasks cannot all be staffed at once (drop phases run)."""
    rng = np.random.default_rng(seed)
    n, s, m = int(rng.integers(4, 14)), int(rng.integers(2, 5)), int(rng.integers(2, 6))
    cap = rng.random((n, s)) < 0.5
    cap[np.arange(n), rng.integers(0, s, n)] = True
    req = rng.integers(0, 3, (m, s))
    req[np.arange(m), rng.integers(0, s, m)] += 1
    return Problem.from_arrays(cap, req, rng.integers(1, 30, m).tolist())


def cases() -> list[dict[str, Any]]:
    """Every recorded case, by key (the problem, condition, topology and parameters)."""
    out: list[dict[str, Any]] = []
    gen = [(40, 10, 5, 2), (150, 10, 5, 5), (150, 50, 10, 5), (300, 10, 5, 5)]
    for n, pct, s, k in gen:
        for seed in (0, 1):
            prob = {"gen": [n, pct, s, k, seed]}
            topos = ["complete", "geometric:0.3" if n < 300 else "geometric:0.2"]
            for topo in topos:
                for pname in ("default", "none", "cheapest", "epoch", "e2e", "timeout"):
                    if pname == "e2e" and topo == "complete":
                        continue
                    for cond in ("perfect", "faults"):
                        if cond == "perfect" and pname in ("epoch", "timeout"):
                            continue
                        if pname == "none" and cond != "perfect":
                            continue
                        out.append(
                            {
                                "problem": prob,
                                "topology": topo,
                                "params": pname,
                                "condition": cond,
                                "seed": seed,
                            }
                        )
            out.append(
                {
                    "problem": prob,
                    "topology": "complete",
                    "params": "default",
                    "condition": "harsh",
                    "seed": seed,
                }
            )
            out.append(
                {
                    "problem": prob,
                    "topology": topos[1],
                    "params": "default",
                    "condition": "bursty",
                    "seed": seed,
                }
            )
            out.append(
                {
                    "problem": prob,
                    "topology": "geometric:0.3" if n < 300 else topos[1],
                    "params": "default",
                    "condition": "mobile",
                    "seed": seed,
                }
            )
    for seed in range(12):
        prob = {"random": seed}
        for topo in ("complete", "ring"):
            for pname in ("default", "none", "cheapest", "cover-none", "uniform"):
                out.append(
                    {
                        "problem": prob,
                        "topology": topo,
                        "params": pname,
                        "condition": "perfect",
                        "seed": seed,
                    }
                )
            for pname in ("default", "cheapest", "epoch"):
                for cond in ("faults", "harsh"):
                    out.append(
                        {
                            "problem": prob,
                            "topology": topo,
                            "params": pname,
                            "condition": cond,
                            "seed": seed,
                        }
                    )
    return out


def key(case: dict[str, Any]) -> str:
    """The case's name in the golden file."""
    p = case["problem"]
    prob = "gen" + "-".join(map(str, p["gen"])) if "gen" in p else f"random{p['random']}"
    return f"{prob}|{case['topology']}|{case['params']}|{case['condition']}|s{case['seed']}"


def problem(case: dict[str, Any]) -> Problem:
    p = case["problem"]
    if "gen" in p:
        n, pct, s, k, seed = p["gen"]
        return generate(n, pct, s, k, seed=seed)
    return _random_problem(int(p["random"]))


def run(
    case: dict[str, Any],
    lossless_rounds: int | None = None,
    *,
    params: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Run one case; ``lossless_rounds`` (faulty conditions) places the crash window;
    ``params`` replaces the case's parameters."""
    prob = problem(case)
    kw: dict[str, Any] = {}
    cond = case["condition"]
    if cond != "perfect":
        chan, fail = {"faults": FAULTS, "harsh": HARSH, "bursty": BURSTY, "mobile": FAULTS}[cond]
        kw.update(channel=chan, failures=fail, lossless_rounds=lossless_rounds)
        if cond == "mobile":
            kw["mobility"] = "waypoint:0.02"
    out = solve(
        prob,
        "service-flow",
        seed=case["seed"],
        topology=case["topology"],
        params=PARAMS[case["params"]] if params is None else params,
        **kw,
    )
    assert out.allocation is not None, (key(case), out.status, out.message)
    task = np.asarray(out.allocation.task, dtype=np.int64)
    svc = np.asarray(out.allocation.service, dtype=np.int64)
    h = hashlib.sha256()
    h.update(task.tobytes())
    h.update(svc.tobytes())
    h.update(f"{out.communication_bytes}|{out.rounds}".encode())
    return {
        "hash": h.hexdigest(),
        "bytes": out.communication_bytes,
        "rounds": out.rounds,
        "utility": out.utility,
        "status": out.status.value,
    }


def lossless_rounds(case: dict[str, Any], recorded: dict[str, Any]) -> int | None:
    """A faulty case's crash window: the rounds recorded for it (from the old code's lossless
    run of the same parameters); ``None`` for the perfect network."""
    if case["condition"] == "perfect":
        return None
    return int(recorded[key(case)]["lossless_rounds"])


def record() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for case in cases():
        lr = None
        if case["condition"] != "perfect":
            ref = dict(case, condition="perfect")
            lr = run(ref)["rounds"]
        res = run(case, lr)
        if lr is not None:
            res["lossless_rounds"] = lr
        out[key(case)] = res
    return out


@contextlib.contextmanager
def unreliable_deployment() -> Iterator[None]:
    """Within the block every engine reports ``reliable = False``: a deployment that may lose
    or crash, on which nothing happens to (the fault-tolerant protocol runs, losing nothing)."""
    saved = Engine.reliable
    Engine.reliable = property(lambda self: False)  # type: ignore[assignment,method-assign]
    try:
        yield
    finally:
        Engine.reliable = saved  # type: ignore[method-assign]


def asks_recovery(case: dict[str, Any]) -> bool:
    """The case's parameters ask for the fault-tolerant protocol (``recovery != none``)."""
    return PARAMS[case["params"]].get("recovery", "retransmit") != "none"


def check_case(case: dict[str, Any], recorded: dict[str, Any]) -> list[str]:
    """What differs for one case: the recording (fault-tolerant protocol forced on the perfect
    network where the case asks for recovery), and the perfect deployment's rule."""
    k = key(case)
    want = recorded[k]
    out = []
    if case["condition"] == "perfect" and asks_recovery(case):
        with unreliable_deployment():
            got = run(case)
        plain = run(case)
        none = run(case, params=dict(PARAMS[case["params"]], recovery="none"))
        if plain != none:
            out.append(f"{k}: perfect deployment {plain} is not recovery=none's {none}")
    else:
        got = run(case, lossless_rounds(case, recorded))
    if got["hash"] != want["hash"]:
        out.append(f"{k}: recorded {want} got {got}")
    return out


def compare(recorded: dict[str, Any]) -> list[str]:
    """The differences over every case (empty: identical)."""
    return [d for case in cases() for d in check_case(case, recorded)]


def rerecord(keys: list[str], recorded: dict[str, Any]) -> dict[str, Any]:
    """``recorded`` with the cases ``keys`` run again, as :func:`check_case` runs them (the
    fault-tolerant protocol forced on the perfect network where the case asks for recovery;
    a faulty case's crash window from its recorded ``lossless_rounds``): for a deliberate
    change of those cases' outcomes, every other case untouched."""
    by_key = {key(c): c for c in cases()}
    unknown = sorted(set(keys) - set(by_key))
    if unknown:
        raise SystemExit(f"no such case: {', '.join(unknown)}")
    out = dict(recorded)
    for k in keys:
        case = by_key[k]
        if case["condition"] == "perfect" and asks_recovery(case):
            with unreliable_deployment():
                got = run(case)
        else:
            got = run(case, lossless_rounds(case, recorded))
        if "lossless_rounds" in recorded[k]:
            got["lossless_rounds"] = recorded[k]["lossless_rounds"]
        out[k] = got
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--record", action="store_true")
    ap.add_argument(
        "--rerecord", nargs="+", metavar="KEY", help="run these cases again and record them"
    )
    args = ap.parse_args()
    if args.rerecord:
        data = rerecord(args.rerecord, json.loads(GOLDEN.read_text()))
        GOLDEN.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(args.rerecord)} cases again into {GOLDEN}")
        return
    if args.record:
        data = record()
        GOLDEN.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(data)} cases into {GOLDEN}")
        return
    diffs = compare(json.loads(GOLDEN.read_text()))
    print("\n".join(diffs) or "all identical")
    sys.exit(1 if diffs else 0)


if __name__ == "__main__":
    main()

"""The conformance suite every registered algorithm must pass (reusable, registry-agnostic).

Each check takes an algorithm name and a :class:`Case` (a small generated problem, a seed, a
topology) and raises ``AssertionError`` with a readable reason when the algorithm breaks a rule:

* :func:`check_valid`: the allocation passes the independent checker;
* :func:`check_messages`: the engine's totals agree with each other and with the wire-size
  model recomputed from every counted batch (``bytes == sum(bytes_by_kind) ==
  sum(bytes_by_type)``, ``bytes >= 12 * messages``);
* :func:`check_reproducible`: the same seed gives the same outcome row and allocation twice
  (and :func:`outcome_key` makes the comparison with a spawned process possible);
* :func:`check_untouched`: the input problem is unchanged (deep fingerprint before and after);
* :func:`check_terminates`: stopped by its own rule (no round cap hit) within a time budget.

Use it for a new algorithm with ``run_case(name, case)`` and the checks, or simply register the
algorithm: ``tests/test_conformance.py`` parametrizes over :func:`coalform.algorithms.available`.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

from coalform.algorithms import create
from coalform.algorithms.base import RunResult
from coalform.allocation import check
from coalform.network.engine import Batch, CommStats, Engine
from coalform.network.message import (
    HEADER_BYTES,
    INT_BYTES,
    LENGTH_BYTES,
    MessageType,
)
from coalform.network.topology import parse_topology
from coalform.outcome import Status
from coalform.problem import generate
from coalform.problem.model import Problem
from coalform.seeding import run_generators
from coalform.solve import solve

__all__ = [
    "CASES",
    "TIME_BUDGET_S",
    "Case",
    "Run",
    "check_messages",
    "check_reproducible",
    "check_terminates",
    "check_untouched",
    "check_valid",
    "deep_fingerprint",
    "outcome_key",
    "run_case",
]

TIME_BUDGET_S = 20.0
"""Wall-clock budget of one run on a conformance case (they have 25-40 robots)."""

# Field sizes recomputed here from the documented model, not read from MessageType.
_KIND_BYTES = {"int": INT_BYTES, "float": 8, "bool": 1}
_TIMING_COLUMNS = ("runtime_s", "critical_path_s")


@dataclass(frozen=True)
class Case:
    """One conformance problem: generator arguments, run seed and topology."""

    name: str
    robots: int
    percent_tasks: float
    service_types: int
    services_per_robot: int
    gen_seed: int
    seed: int = 7
    topology: str = "complete"

    def problem(self) -> Problem:
        """The case's problem (generated afresh on every call)."""
        return generate(
            self.robots,
            self.percent_tasks,
            self.service_types,
            self.services_per_robot,
            seed=self.gen_seed,
        )


CASES: tuple[Case, ...] = (
    Case("one-service", 30, 40, 1, 1, gen_seed=13),
    Case("one-service-pairs", 26, 50, 1, 1, gen_seed=11, seed=3),
    Case("homogeneous", 30, 40, 3, 3, gen_seed=12),
    Case("heterogeneous", 40, 40, 4, 2, gen_seed=15),
    Case("single-skill", 25, 50, 2, 1, gen_seed=14),
    Case("one-service-ring", 30, 40, 1, 1, gen_seed=22, topology="ring"),
    Case("heterogeneous-grid", 36, 40, 3, 2, gen_seed=16, topology="grid"),
)
"""Small achievable missions of every composition, two on multi-hop topologies. Coalitions
have at most 4 robots, so that even exhaustive coalition enumeration (SDA_SCO) stays fast."""


@dataclass
class Run:
    """One observed run: the algorithm's result, the engine's stats and every counted batch."""

    problem: Problem
    result: RunResult
    stats: CommStats
    elapsed_s: float
    batches: list[tuple[MessageType, np.ndarray, np.ndarray]] = field(default_factory=list)
    fingerprint_before: str = ""
    fingerprint_after: str = ""


def deep_fingerprint(problem: Problem) -> str:
    """SHA-256 of everything a problem holds: robots, tasks, generator and the numpy views."""
    doc = {
        "S": problem.service_types,
        "robots": [[r.id, sorted(r.services)] for r in problem.robots],
        "tasks": [[t.id, t.utility, sorted(dict(t.requirements).items())] for t in problem.tasks],
        "generator": dict(problem.generator) if problem.generator else None,
    }
    h = hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode())
    for view in (
        problem.capability,
        problem.requirements,
        problem.utilities,
        problem.task_sizes,
        problem.robot_types[1],
    ):
        h.update(np.ascontiguousarray(view).tobytes())
        h.update(b"w" if view.flags.writeable else b"r")
    return h.hexdigest()


@cache
def applicable(name: str, case: Case) -> str | None:
    """The algorithm's not-applicable reason for the case, or None."""
    return create(name).not_applicable(case.problem())


@cache
def run_case(name: str, case: Case) -> Run:
    """Run ``name`` on ``case`` as :func:`coalform.solve.solve` does, observing the engine."""
    problem = case.problem()
    algo = create(name)
    gens = run_generators(case.seed)
    topology = parse_topology(case.topology, problem.n_robots, gens["topology"])
    engine = Engine(
        n_robots=problem.n_robots,
        n_tasks=problem.n_tasks,
        n_services=problem.service_types,
        topology=topology,
    )
    seen: list[tuple[MessageType, np.ndarray, np.ndarray]] = []

    def record(batch: Batch, transmissions: np.ndarray) -> None:
        seen.append((batch.type, batch.counts.copy(), np.asarray(transmissions).copy()))

    engine.observe(record)
    before = deep_fingerprint(problem)
    t0 = time.perf_counter()
    result = algo.run(problem, engine=engine, rng=gens["algorithm"])
    elapsed = time.perf_counter() - t0
    return Run(problem, result, engine.stats(), elapsed, seen, before, deep_fingerprint(problem))


def check_valid(name: str, case: Case) -> None:
    """The allocation is valid per the independent checker."""
    run = run_case(name, case)
    alloc = run.result.allocation
    assert len(alloc) == run.problem.n_robots, f"{name}: allocation length {len(alloc)}"
    verdict = check(run.problem, alloc)
    assert verdict.feasible, f"{name} on {case.name}: {'; '.join(verdict.violations[:5])}"


def _wire_size(mtype: MessageType, records: np.ndarray) -> np.ndarray:
    fixed = HEADER_BYTES + sum(_KIND_BYTES[f.kind] for f in mtype.fields)
    if not mtype.items:
        return np.full(len(records), fixed, dtype=np.int64)
    per = sum(_KIND_BYTES[f.kind] for f in mtype.items)
    return fixed + LENGTH_BYTES + records.astype(np.int64) * per


def check_messages(name: str, case: Case) -> None:
    """Message totals agree with each other and with the size model, batch by batch."""
    run = run_case(name, case)
    s = run.stats
    assert s.bytes == sum(s.bytes_by_kind.values()), f"{name}: bytes != sum(bytes_by_kind)"
    assert s.bytes == sum(s.bytes_by_type.values()), f"{name}: bytes != sum(bytes_by_type)"
    assert s.messages == sum(s.messages_by_type.values()), f"{name}: messages by type"
    assert s.bytes >= s.messages * HEADER_BYTES, f"{name}: fewer bytes than headers"
    assert s.transmissions >= s.messages, f"{name}: a message without a transmission"
    assert set(s.bytes_by_kind) <= {"robot", "task", "service"}, s.bytes_by_kind
    total = sum(int((_wire_size(t, c) * tr).sum()) for t, c, tr in run.batches)
    assert total == s.bytes, f"{name}: recomputed {total} bytes, engine counted {s.bytes}"
    assert sum(len(c) for _, c, _ in run.batches) == s.messages
    assert sum(int(tr.sum()) for _, _, tr in run.batches) == s.transmissions
    if case.topology == "complete":
        assert s.transmissions == s.messages, f"{name}: complete network is one hop"
    assert s.rounds >= (1 if s.messages else 0), f"{name}: messages were never delivered"


def outcome_key(outcome: Any) -> tuple[dict[str, Any], list[int], list[int]]:
    """An outcome's row without timings, and its allocation, for exact comparison."""
    row = {k: v for k, v in outcome.to_row().items() if k not in _TIMING_COLUMNS}
    alloc = outcome.allocation
    task = alloc.task.tolist() if alloc is not None else []
    service = alloc.service.tolist() if alloc is not None else []
    return row, task, service


def solve_case(name: str, case: Case) -> Any:
    """:func:`coalform.solve.solve` on the case (what a user runs), afresh."""
    return solve(case.problem(), name, seed=case.seed, topology=case.topology)


@cache
def solved(name: str, case: Case) -> Any:
    """The first :func:`solve_case` outcome (cached: the checks share it)."""
    return solve_case(name, case)


def check_reproducible(name: str, case: Case) -> tuple[dict[str, Any], list[int], list[int]]:
    """Two runs from the same seed agree exactly; returns the key for cross-process checks."""
    first = outcome_key(solved(name, case))
    second = outcome_key(solve_case(name, case))
    assert first == second, f"{name} on {case.name}: two runs with seed {case.seed} differ"
    run = run_case(name, case)
    assert first[1] == run.result.allocation.task.tolist(), f"{name}: solve vs direct run"
    assert first[0]["communication_bytes"] == run.stats.bytes
    return first


def check_untouched(name: str, case: Case) -> None:
    """The algorithm left its input problem unchanged."""
    run = run_case(name, case)
    assert run.fingerprint_after == run.fingerprint_before, f"{name} modified its problem"
    assert run.fingerprint_before == deep_fingerprint(case.problem())


def check_terminates(name: str, case: Case) -> None:
    """Stopped by its own rule, within its round cap and the time budget, without error."""
    run = run_case(name, case)
    assert not run.result.round_cap_hit, f"{name} on {case.name}: round cap hit"
    assert run.elapsed_s < TIME_BUDGET_S, f"{name}: {run.elapsed_s:.1f} s > {TIME_BUDGET_S} s"
    cap = getattr(create(name).params, "max_rounds", None)
    if isinstance(cap, int):
        assert run.stats.rounds <= cap, f"{name}: {run.stats.rounds} rounds > cap {cap}"
    out = solved(name, case)
    assert out.status in (Status.OK, Status.NO_ASSIGNMENT), f"{name}: {out.status} {out.message}"

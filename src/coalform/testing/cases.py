"""The problems the conformance checks run on, and exact comparisons of what a run gives.

A :class:`Case` is a problem (generator arguments or a given problem) with the seed and the
topology of its run; :data:`CASES` are the default ones.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pickle
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coalform.outcome import Outcome
from coalform.problem import generate
from coalform.problem.model import Problem

__all__ = ["CASES", "TIMING_COLUMNS", "Case", "as_case", "deep_fingerprint", "outcome_key"]

TIMING_COLUMNS: tuple[str, ...] = ("runtime_s", "critical_path_s", "optimal_survivors_s")
"""Outcome columns that measure time, left out of exact comparisons."""


@dataclass(frozen=True)
class Case:
    """One conformance problem: generator arguments (or a given problem), seed and topology.

    Two cases are equal when every field is; a given problem compares by identity.
    """

    name: str
    robots: int = 0
    percent_tasks: float = 0
    service_types: int = 0
    services_per_robot: int = 0
    gen_seed: int = 0
    seed: int = 7
    topology: str = "complete"
    given: Problem | None = field(default=None, compare=False, repr=False)
    """A problem supplied by the caller instead of generator arguments."""

    def problem(self) -> Problem:
        """The case's problem, afresh on every call (a deep copy of a given one)."""
        if self.given is not None:
            return pickle.loads(pickle.dumps(self.given))  # type: ignore[no-any-return]
        return generate(
            self.robots,
            self.percent_tasks,
            self.service_types,
            self.services_per_robot,
            seed=self.gen_seed,
        )

    def _key(self) -> tuple[Any, ...]:
        """Every field, the given problem by identity (problems compare by value, slowly)."""
        return tuple(
            id(self.given) if f.name == "given" else getattr(self, f.name)
            for f in dataclasses.fields(self)
        )

    def __hash__(self) -> int:
        return hash(self._key())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Case) and self._key() == other._key()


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


def as_case(item: Case | Problem, i: int) -> Case:
    """``item`` as a case: a :class:`Case` as it is, a problem as ``problem-<i>`` (seed 7, the
    complete network).

    Raises
    ------
    TypeError
        When ``item`` is neither.
    """
    if isinstance(item, Case):
        return item
    if isinstance(item, Problem):
        return Case(f"problem-{i}", given=item)
    raise TypeError(f"problems[{i}]: expected a Case or a Problem, got {type(item).__name__}")


def deep_fingerprint(problem: Problem) -> str:
    """SHA-256 of everything a problem holds: robots, tasks, generator and the numpy views
    (their bytes and whether they are writeable)."""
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


def outcome_key(outcome: Outcome) -> tuple[dict[str, Any], list[int], list[int]]:
    """An outcome's row without :data:`TIMING_COLUMNS`, and its allocation, for exact
    comparison."""
    row = {k: v for k, v in outcome.to_row().items() if k not in TIMING_COLUMNS}
    alloc = outcome.allocation
    task = alloc.task.tolist() if alloc is not None else []
    service = alloc.service.tolist() if alloc is not None else []
    return row, task, service

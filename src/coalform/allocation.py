"""Allocations (robot -> task and the service it performs) and the independent checker.

The checker shares no code with any algorithm: it counts, per task and service, the robots that
an allocation says perform that service there, and compares with the requirements. Every
algorithm's result passes through :func:`check` before it is reported.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coalform.errors import InvalidAllocationError, InvalidParameterError, Issue
from coalform.problem.model import Problem

__all__ = ["UNASSIGNED", "Allocation", "CheckResult", "check"]

UNASSIGNED = -1
"""Task and service value of a robot that is not assigned."""


@dataclass(frozen=True, eq=False)
class Allocation:
    """Which task every robot joins and which service it performs there.

    ``task[i]`` is the *position* of robot ``i``'s task (or ``-1``), ``service[i]`` the service it
    performs (or ``-1``). Arrays are copied and made read-only.

    Examples
    --------
    >>> a = Allocation.empty(3)
    >>> a.assigned.tolist()
    [False, False, False]
    """

    task: NDArray[np.int64]
    service: NDArray[np.int64]

    def __post_init__(self) -> None:
        issues: list[Issue] = []
        for name in ("task", "service"):
            raw = np.asarray(getattr(self, name))
            if raw.ndim != 1 and raw.size > 0:
                issues.append(Issue(name, f"must be one-dimensional, got shape {raw.shape}"))
                continue
            if raw.size and raw.dtype.kind not in "iu":
                if raw.dtype.kind != "f" or not np.all(np.isfinite(raw) & (raw == np.round(raw))):
                    issues.append(Issue(name, f"must be integers, got dtype {raw.dtype}"))
                    continue
            arr = np.array(raw, dtype=np.int64, copy=True).reshape(-1)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        if not issues and self.task.shape != self.service.shape:
            issues.append(
                Issue(
                    "allocation",
                    f"task {self.task.shape} and service {self.service.shape} arrays differ "
                    "in length",
                )
            )
        if issues:
            raise InvalidAllocationError(issues)

    @classmethod
    def empty(cls, n_robots: int) -> Allocation:
        """The allocation that assigns no robot."""
        none = np.full(n_robots, UNASSIGNED, dtype=np.int64)
        return cls(none, none)

    @property
    def assigned(self) -> NDArray[np.bool_]:
        """``(n,)`` mask of assigned robots."""
        mask: NDArray[np.bool_] = self.task != UNASSIGNED
        return mask

    def __len__(self) -> int:
        return int(self.task.shape[0])

    def to_records(self, problem: Problem) -> list[dict[str, int]]:
        """``[{"robot": id, "task": id, "service": s}, ...]`` for the assigned robots, by robot."""
        idx = np.flatnonzero(self.assigned)
        rid, tid = problem.robot_ids[idx], problem.task_ids[self.task[idx]]
        svc = self.service[idx]
        return [
            {"robot": int(r), "task": int(t), "service": int(s)}
            for r, t, s in zip(rid, tid, svc, strict=True)
        ]

    @classmethod
    def from_records(
        cls, problem: Problem, records: Any, *, source: str | None = None
    ) -> Allocation:
        """Parse the JSON form (a list of records, or ``{"allocation": [...]}``).

        Every malformed entry is reported with its JSON path; a robot listed twice, an unknown
        robot or task id, or a service that is not one of the problem's service types is an
        :class:`InvalidAllocationError`. Whether the robot *has* the service is the checker's
        business, not the parser's. Robots not listed are unassigned.

        Examples
        --------
        >>> from coalform.problem import Problem
        >>> p = Problem.from_arrays(np.array([[1, 0], [1, 1]], bool), np.array([[1, 1]]), [5])
        >>> Allocation.from_records(p, [{"robot": 1, "task": 0, "service": 1}]).task.tolist()
        [-1, 0]
        """
        prefix = ""
        if isinstance(records, Mapping) and "allocation" in records:
            records, prefix = records["allocation"], "allocation"
        if not isinstance(records, list):
            raise InvalidAllocationError(
                [Issue(prefix or "$", "must be a list of {robot, task, service} objects")],
                source=source,
            )
        n = problem.n_robots
        task = np.full(n, UNASSIGNED, dtype=np.int64)
        service = np.full(n, UNASSIGNED, dtype=np.int64)
        issues: list[Issue] = []
        for k, rec in enumerate(records):
            path = f"{prefix}[{k}]"
            if not isinstance(rec, Mapping):
                issues.append(Issue(path, "must be an object"))
                continue
            values: dict[str, int] = {}
            for key in ("robot", "task", "service"):
                v = rec.get(key)
                if key not in rec:
                    issues.append(Issue(f"{path}.{key}", "missing"))
                elif isinstance(v, bool) or not isinstance(v, int):
                    issues.append(Issue(f"{path}.{key}", f"must be an integer, got {v!r}"))
                else:
                    values[key] = v
            if len(values) < 3:
                continue
            i = problem.robot_index.get(values["robot"])
            j = problem.task_index.get(values["task"])
            if i is None:
                issues.append(Issue(f"{path}.robot", f"unknown robot id {values['robot']}"))
            if j is None:
                issues.append(Issue(f"{path}.task", f"unknown task id {values['task']}"))
            if not 0 <= values["service"] < problem.service_types:
                issues.append(
                    Issue(
                        f"{path}.service",
                        f"unknown service type {values['service']} "
                        f"(service_types is {problem.service_types})",
                    )
                )
                continue
            if i is None or j is None:
                continue
            if task[i] != UNASSIGNED:
                issues.append(Issue(f"{path}.robot", f"robot {values['robot']} listed twice"))
                continue
            task[i], service[i] = j, values["service"]
        if issues:
            raise InvalidAllocationError(issues, source=source)
        return cls(task, service)


@dataclass(frozen=True, eq=False)
class CheckResult:
    """What the checker found.

    ``feasible`` is False when some robot is assigned outside the problem or to a service it
    does not have (``violations`` says which). ``complete[j]`` says whether task ``j`` has all
    the robots it needs; ``utility`` sums the utilities of complete tasks (0 when infeasible).
    """

    feasible: bool
    violations: tuple[str, ...]
    complete: NDArray[np.bool_]
    utility: int
    robots_assigned: int
    robots_useful: int

    @property
    def tasks_complete(self) -> int:
        """Number of fully staffed tasks."""
        return int(self.complete.sum())


def check(
    problem: Problem, allocation: Allocation, *, failed: ArrayLike | None = None
) -> CheckResult:
    """Check an allocation against a problem, independently of any algorithm.

    A robot may be assigned to at most one task (structural: one entry per robot) and only for a
    service it offers. A task is complete when, for every service, at least the required number
    of robots perform it there; extra members are allowed but wasted. ``failed`` lists the ids
    of robots that crashed (down at the end of the run): an allocation that assigns any of them
    is infeasible.

    Examples
    --------
    >>> from coalform.problem import Problem
    >>> p = Problem.from_arrays(np.array([[1, 0], [1, 1]], bool), np.array([[1, 1]]), [5])
    >>> check(p, Allocation([0, 0], [0, 1])).utility
    5
    >>> check(p, Allocation([0, 0], [1, 0])).violations
    ('robot 0 (index 0) does not offer service 1',)
    >>> check(p, Allocation([0, 0], [0, 1]), failed=[1]).violations
    ('robot 1 (index 1) crashed, so cannot be assigned',)
    """
    n, m, S = problem.n_robots, problem.n_tasks, problem.service_types
    none = np.zeros(m, dtype=bool)
    if len(allocation) != n:
        msg = f"allocation has {len(allocation)} entries for {n} robots"
        return CheckResult(False, (msg,), none, 0, 0, 0)
    task, service = allocation.task, allocation.service
    violations: list[str] = []
    on = task != UNASSIGNED
    bad_task = on & ((task < 0) | (task >= m))
    bad_service = (service != UNASSIGNED) & ((service < 0) | (service >= S))
    half = (task == UNASSIGNED) != (service == UNASSIGNED)
    violations += _describe(problem, np.flatnonzero(bad_task), "is assigned to no valid task")
    violations += _describe(problem, np.flatnonzero(bad_service), "performs no valid service")
    violations += _describe(problem, np.flatnonzero(half), "has a task xor a service")
    if failed is not None:
        ids = np.asarray(failed, dtype=np.int64).reshape(-1)
        index = problem.robot_index
        unknown = [int(i) for i in ids.tolist() if int(i) not in index]
        if unknown:
            raise InvalidParameterError(
                f"failed robots {unknown[:5]} are not robot ids of the problem"
            )
        down = np.zeros(n, dtype=bool)
        down[[index[int(i)] for i in ids.tolist()]] = True
        violations += _describe(
            problem, np.flatnonzero(on & down), "crashed, so cannot be assigned"
        )
    ok = on & ~bad_task & ~bad_service & ~half
    idx = np.flatnonzero(ok)
    lacks = idx[~problem.capability[idx, service[idx]]]
    for i in lacks[:_SHOWN].tolist():
        violations.append(
            f"robot {problem.robot_ids[i]} (index {i}) does not offer service {service[i]}"
        )
    if len(lacks) > _SHOWN:
        violations.append(f"... and {len(lacks) - _SHOWN} more robots without their service")
    if violations:
        return CheckResult(False, tuple(violations), none, 0, int(on.sum()), 0)
    staffed = np.zeros((m, S), dtype=np.int64)
    np.add.at(staffed, (task[idx], service[idx]), 1)
    complete = np.all(staffed >= problem.requirements, axis=1)
    complete.flags.writeable = False
    utility = int(problem.utilities[complete].sum())
    useful = int(np.minimum(staffed, problem.requirements)[complete].sum())
    return CheckResult(True, (), complete, utility, int(on.sum()), useful)


_SHOWN = 20
"""Violations listed one by one per kind; the rest are counted."""


def _describe(problem: Problem, idx: NDArray[np.intp], what: str) -> list[str]:
    out = [f"robot {problem.robot_ids[i]} (index {i}) {what}" for i in idx[:_SHOWN].tolist()]
    if len(idx) > _SHOWN:
        out.append(f"... and {len(idx) - _SHOWN} more such robots ({what})")
    return out

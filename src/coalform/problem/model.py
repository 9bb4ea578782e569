"""The robot services model: robots offer services, tasks need a number of robots per service.

A :class:`Problem` is immutable. Algorithms read it through read-only numpy views indexed by
*position* (robot ``i`` is ``problem.robots[i]``); ids are only for files and humans.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.errors import InvalidProblemError, Issue

__all__ = ["Problem", "Robot", "Task"]


def _readonly(array: NDArray[Any]) -> NDArray[Any]:
    array.flags.writeable = False
    return array


@dataclass(frozen=True, slots=True)
class Robot:
    """A robot with an identifier and the set of service types it can perform (one at a time)."""

    id: int
    services: frozenset[int]


@dataclass(frozen=True, slots=True)
class Task:
    """A task: integer utility >= 1, paid only when every service requirement is met.

    ``requirements`` maps a service type to the number of robots (>= 1) that must perform it.
    """

    id: int
    utility: int
    requirements: Mapping[int, int]

    @property
    def size(self) -> int:
        """The number of robots the task needs, ``n_j = sum_s n_{j,s}``."""
        return sum(self.requirements.values())


@dataclass(frozen=True, eq=False)
class Problem:
    """A coalition formation problem of the services model.

    Parameters
    ----------
    service_types
        ``S``: services are the integers ``0 .. S-1``.
    robots, tasks
        The robots and tasks; ids must be unique within each.
    generator
        The generator's arguments when the problem was generated (kept in files), else ``None``.

    Examples
    --------
    >>> p = Problem(2, (Robot(0, frozenset({0})), Robot(1, frozenset({0, 1}))),
    ...             (Task(0, 5, {0: 1, 1: 1}),))
    >>> p.n_robots, p.n_tasks, int(p.requirements.sum())
    (2, 1, 2)
    >>> p.capability.tolist()
    [[True, False], [True, True]]
    """

    service_types: int
    robots: tuple[Robot, ...]
    tasks: tuple[Task, ...]
    generator: Mapping[str, Any] | None = field(default=None)

    def __post_init__(self) -> None:
        object.__setattr__(self, "robots", tuple(self.robots))
        object.__setattr__(self, "tasks", tuple(self.tasks))
        issues = self._validate()
        if issues:
            raise InvalidProblemError(issues)

    def _validate(self) -> list[Issue]:
        issues: list[Issue] = []
        S = self.service_types
        if not isinstance(S, int) or isinstance(S, bool) or S < 1:
            return [Issue("service_types", f"must be an integer >= 1, got {S!r}")]
        seen: set[int] = set()
        for i, robot in enumerate(self.robots):
            if robot.id in seen:
                issues.append(Issue(f"robots[{i}].id", f"duplicate robot id {robot.id}"))
            seen.add(robot.id)
            if not robot.services:
                issues.append(Issue(f"robots[{i}].services", "a robot needs at least one service"))
            for s in robot.services:
                if not 0 <= s < S:
                    issues.append(Issue(f"robots[{i}].services", f"unknown service type {s}"))
        seen = set()
        for j, task in enumerate(self.tasks):
            if task.id in seen:
                issues.append(Issue(f"tasks[{j}].id", f"duplicate task id {task.id}"))
            seen.add(task.id)
            if isinstance(task.utility, bool) or not isinstance(task.utility, int | np.integer):
                issues.append(Issue(f"tasks[{j}].utility", "must be an integer"))
            elif task.utility < 1:
                issues.append(Issue(f"tasks[{j}].utility", f"must be >= 1, got {task.utility}"))
            if not task.requirements:
                issues.append(Issue(f"tasks[{j}].requirements", "a task needs a requirement"))
            for s, count in task.requirements.items():
                if not 0 <= s < S:
                    issues.append(Issue(f"tasks[{j}].requirements", f"unknown service type {s}"))
                if count < 1:
                    issues.append(
                        Issue(f"tasks[{j}].requirements.{s}", f"count must be >= 1, got {count}")
                    )
        return issues

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_arrays(
        cls,
        capability: NDArray[np.bool_],
        requirements: NDArray[np.integer[Any]],
        utilities: Sequence[int] | NDArray[np.integer[Any]],
        *,
        generator: Mapping[str, Any] | None = None,
    ) -> Problem:
        """Build a problem with ids ``0..n-1`` and ``0..m-1`` from its matrices.

        Examples
        --------
        >>> p = Problem.from_arrays(np.array([[1, 0], [1, 1]], bool), np.array([[1, 1]]), [5])
        >>> p.tasks[0].requirements
        {0: 1, 1: 1}
        """
        cap = np.asarray(capability, dtype=bool)
        req = np.asarray(requirements, dtype=np.int64)
        if cap.ndim != 2 or req.ndim != 2 or cap.shape[1] != req.shape[1]:
            raise InvalidProblemError(
                [Issue("arrays", f"shapes {cap.shape} and {req.shape} do not fit")]
            )
        robots = tuple(
            Robot(i, frozenset(int(s) for s in np.flatnonzero(row))) for i, row in enumerate(cap)
        )
        tasks = tuple(
            Task(j, int(u), {int(s): int(row[s]) for s in np.flatnonzero(row)})
            for j, (row, u) in enumerate(zip(req, utilities, strict=True))
        )
        return cls(int(cap.shape[1]), robots, tasks, generator)

    # ------------------------------------------------------------------ sizes
    @property
    def n_robots(self) -> int:
        """``n``, the number of robots."""
        return len(self.robots)

    @property
    def n_tasks(self) -> int:
        """``m``, the number of tasks."""
        return len(self.tasks)

    @property
    def homogeneous(self) -> bool:
        """True when every robot offers every service type (the paper: k == S)."""
        return bool(self.capability.all())

    # ------------------------------------------------------------------ numpy views
    @cached_property
    def capability(self) -> NDArray[np.bool_]:
        """``(n, S)`` boolean matrix: ``capability[i, s]`` iff robot ``i`` offers service ``s``."""
        cap = np.zeros((self.n_robots, self.service_types), dtype=bool)
        for i, robot in enumerate(self.robots):
            cap[i, list(robot.services)] = True
        return _readonly(cap)

    @cached_property
    def requirements(self) -> NDArray[np.int64]:
        """``(m, S)`` integer matrix: robots task ``j`` needs for service ``s``."""
        req = np.zeros((self.n_tasks, self.service_types), dtype=np.int64)
        for j, task in enumerate(self.tasks):
            for s, count in task.requirements.items():
                req[j, s] = count
        return _readonly(req)

    @cached_property
    def utilities(self) -> NDArray[np.int64]:
        """``(m,)`` integer utility of every task."""
        return _readonly(np.array([t.utility for t in self.tasks], dtype=np.int64))

    @cached_property
    def task_sizes(self) -> NDArray[np.int64]:
        """``(m,)`` robots every task needs, ``n_j``."""
        return _readonly(self.requirements.sum(axis=1))

    @cached_property
    def robot_ids(self) -> NDArray[np.int64]:
        """``(n,)`` robot ids by position."""
        return _readonly(np.array([r.id for r in self.robots], dtype=np.int64))

    @cached_property
    def task_ids(self) -> NDArray[np.int64]:
        """``(m,)`` task ids by position."""
        return _readonly(np.array([t.id for t in self.tasks], dtype=np.int64))

    @cached_property
    def robot_index(self) -> Mapping[int, int]:
        """Robot id -> position."""
        return {int(r): i for i, r in enumerate(self.robot_ids)}

    @cached_property
    def task_index(self) -> Mapping[int, int]:
        """Task id -> position."""
        return {int(t): j for j, t in enumerate(self.task_ids)}

    @cached_property
    def robot_types(self) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64]]:
        """Robots aggregated by identical service sets.

        Returns ``(types, type_of_robot, counts)``: the distinct capability rows ``(T, S)``, the
        type index of every robot ``(n,)`` and the number of robots of every type ``(T,)``.
        """
        types, inverse, counts = np.unique(
            self.capability, axis=0, return_inverse=True, return_counts=True
        )
        return (
            _readonly(types),
            _readonly(inverse.reshape(-1).astype(np.int64)),
            _readonly(counts.astype(np.int64)),
        )

    def fingerprint(self) -> str:
        """A stable SHA-256 of the problem's content (ids, services, tasks), for caching."""
        import hashlib

        h = hashlib.sha256()
        h.update(np.int64(self.service_types).tobytes())
        h.update(self.robot_ids.tobytes())
        h.update(np.packbits(self.capability).tobytes())
        h.update(self.task_ids.tobytes())
        h.update(self.requirements.tobytes())
        h.update(self.utilities.tobytes())
        return h.hexdigest()

    def __repr__(self) -> str:
        return (
            f"Problem(service_types={self.service_types}, robots={self.n_robots}, "
            f"tasks={self.n_tasks})"
        )

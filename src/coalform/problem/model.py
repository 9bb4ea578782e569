"""The robot services model: robots offer services, tasks need a number of robots per service.

A :class:`Problem` is immutable. Algorithms read it through read-only numpy views indexed by
*position* (robot ``i`` is ``problem.robots[i]``); ids are only for files and humans.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import FrozenInstanceError, dataclass
from functools import cached_property
from itertools import chain
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from coalform.errors import InvalidProblemError, Issue

__all__ = [
    "MAX_COUNT",
    "MAX_ID",
    "MAX_SERVICE_TYPES",
    "MAX_UTILITY",
    "FrozenMap",
    "Problem",
    "Robot",
    "Task",
]

MAX_SERVICE_TYPES = 1000
"""Largest ``S`` accepted (the ``(n, S)`` capability matrix must stay small)."""
MAX_UTILITY = 10**9
"""Largest task utility accepted (sums stay exact in int64 and in the MILP's floats)."""
MAX_COUNT = 10**9
"""Largest robot count per (task, service) requirement accepted."""
MAX_ID = 2**63 - 1
"""Ids are integers in ``0..MAX_ID`` (they must fit int64 views)."""

K = TypeVar("K")
V = TypeVar("V")


def _array_issues(
    cap: NDArray[np.bool_], req: NDArray[np.int64], util: NDArray[np.int64]
) -> list[Issue]:
    """The rules of ``Problem._validate`` for matrices (ids are positions, so unique)."""
    issues: list[Issue] = []
    S = cap.shape[1]
    if not 1 <= S <= MAX_SERVICE_TYPES:
        return [Issue("service_types", f"must be an integer in 1..{MAX_SERVICE_TYPES}, got {S}")]
    if cap.shape[0] == 0:
        issues.append(Issue("robots", "a problem needs at least one robot"))
    if req.shape[0] == 0:
        issues.append(Issue("tasks", "a problem needs at least one task"))
    for i in np.flatnonzero(~cap.any(axis=1))[:20].tolist():
        issues.append(Issue(f"robots[{i}].services", "a robot needs at least one service"))
    for j in np.flatnonzero(~(req != 0).any(axis=1))[:20].tolist():
        issues.append(Issue(f"tasks[{j}].requirements", "a task needs a requirement"))
    for j, s in np.argwhere(req < 0)[:20].tolist():
        issues.append(
            Issue(
                f"tasks[{j}].requirements.{s}",
                f"count must be an integer in 1..{MAX_COUNT}, got {req[j, s]}",
            )
        )
    for j in np.flatnonzero((util < 1) | (util > MAX_UTILITY))[:20].tolist():
        issues.append(Issue(f"tasks[{j}].utility", f"must be in 1..{MAX_UTILITY}, got {util[j]}"))
    return issues


class FrozenMap(Mapping[K, V]):
    """An immutable, hashable, picklable mapping (a read-only copy of a dict).

    Examples
    --------
    >>> m = FrozenMap({1: 2})
    >>> m[1], dict(m), m == {1: 2}
    (2, {1: 2}, True)
    """

    __slots__ = ("_data", "_hash")

    def __init__(self, data: Mapping[K, V] | None = None) -> None:
        self._data: dict[K, V] = dict(data or {})
        self._hash: int | None = None

    def __getitem__(self, key: K) -> V:
        return self._data[key]

    def __iter__(self) -> Iterator[K]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __hash__(self) -> int:
        if self._hash is None:
            self._hash = hash(frozenset(self._data.items()))
        return self._hash

    def __eq__(self, other: object) -> bool:
        if isinstance(other, FrozenMap):
            return self._data == other._data
        if isinstance(other, Mapping):
            return self._data == dict(other)
        return NotImplemented

    def __repr__(self) -> str:
        return repr(self._data)

    def __reduce__(self) -> tuple[Any, ...]:
        return (FrozenMap, (self._data,))


def _readonly(array: NDArray[Any]) -> NDArray[Any]:
    array.flags.writeable = False
    return array


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


@dataclass(frozen=True, slots=True)
class Robot:
    """A robot with an identifier and the set of service types it can perform (one at a time)."""

    id: int
    services: frozenset[int]

    def __post_init__(self) -> None:
        object.__setattr__(self, "services", frozenset(self.services))


@dataclass(frozen=True, slots=True)
class Task:
    """A task: integer utility >= 1, paid only when every service requirement is met.

    ``requirements`` maps a service type to the number of robots (>= 1) that must perform it.
    """

    id: int
    utility: int
    requirements: Mapping[int, int]

    def __post_init__(self) -> None:
        object.__setattr__(self, "requirements", FrozenMap(self.requirements))

    @property
    def size(self) -> int:
        """The number of robots the task needs, ``n_j = sum_s n_{j,s}``."""
        return sum(self.requirements.values())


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
    generator: Mapping[str, Any] | None

    # Storage is columnar: a problem built from arrays (generated, or loaded from a file) keeps
    # only its numpy views, and builds the Robot and Task objects on first use, so a million
    # robots cost a few arrays, not a million objects. A problem built from objects keeps them
    # and derives the views from them. Instances are frozen; cached values go to __dict__.

    def __init__(
        self,
        service_types: int,
        robots: Sequence[Robot],
        tasks: Sequence[Task],
        generator: Mapping[str, Any] | None = None,
    ) -> None:
        d = self.__dict__
        d["service_types"] = service_types
        d["robots"] = tuple(robots)
        d["tasks"] = tuple(tasks)
        d["generator"] = None if generator is None else FrozenMap(generator)
        issues = self._validate()
        if issues:
            raise InvalidProblemError(issues)

    def __setattr__(self, name: str, value: Any) -> None:
        raise FrozenInstanceError(f"cannot assign to field {name!r}")

    def __delattr__(self, name: str) -> None:
        raise FrozenInstanceError(f"cannot delete field {name!r}")

    def __reduce__(self) -> tuple[Any, ...]:
        # Columns only: compact, and the objects are rebuilt on demand by the receiver.
        return (
            Problem._from_columns,
            (
                self.service_types,
                self.robot_ids,
                self.capability,
                self.task_ids,
                self.requirements,
                self.utilities,
                None if self.generator is None else dict(self.generator),
            ),
        )

    @cached_property
    def robots(self) -> tuple[Robot, ...]:
        """The robots, by position (built from the views on first use)."""
        cap = self.capability
        r_rows, r_cols = np.nonzero(cap)
        splits = np.cumsum(np.bincount(r_rows, minlength=cap.shape[0]))[:-1].tolist()
        cols = np.split(r_cols, splits) if len(cap) else []
        return tuple(
            Robot(rid, frozenset(c.tolist()))
            for rid, c in zip(self.robot_ids.tolist(), cols, strict=True)
        )

    @cached_property
    def tasks(self) -> tuple[Task, ...]:
        """The tasks, by position (built from the views on first use)."""
        req = self.requirements
        t_rows, t_cols = np.nonzero(req)
        splits = np.cumsum(np.bincount(t_rows, minlength=req.shape[0]))[:-1].tolist()
        col_lists = np.split(t_cols, splits) if len(req) else []
        count_lists = np.split(req[t_rows, t_cols], splits) if len(req) else []
        return tuple(
            Task(tid, u, dict(zip(c.tolist(), k.tolist(), strict=True)))
            for tid, u, c, k in zip(
                self.task_ids.tolist(),
                self.utilities.tolist(),
                col_lists,
                count_lists,
                strict=True,
            )
        )

    def _validate(self) -> list[Issue]:
        issues: list[Issue] = []
        S = self.service_types
        if not _is_int(S) or not 1 <= S <= MAX_SERVICE_TYPES:
            return [
                Issue("service_types", f"must be an integer in 1..{MAX_SERVICE_TYPES}, got {S!r}")
            ]
        if not self.robots:
            issues.append(Issue("robots", "a problem needs at least one robot"))
        if not self.tasks:
            issues.append(Issue("tasks", "a problem needs at least one task"))
        seen: set[int] = set()
        for i, robot in enumerate(self.robots):
            if not isinstance(robot, Robot):
                issues.append(Issue(f"robots[{i}]", f"must be a Robot, got {type(robot).__name__}"))
                continue
            if not _is_int(robot.id) or not 0 <= robot.id <= MAX_ID:
                issues.append(
                    Issue(f"robots[{i}].id", f"must be an integer in 0..2**63-1, got {robot.id!r}")
                )
            elif robot.id in seen:
                issues.append(Issue(f"robots[{i}].id", f"duplicate robot id {robot.id}"))
            else:
                seen.add(robot.id)
            if not robot.services:
                issues.append(Issue(f"robots[{i}].services", "a robot needs at least one service"))
            for s in sorted(robot.services, key=repr):
                if not _is_int(s) or not 0 <= s < S:
                    issues.append(Issue(f"robots[{i}].services", f"unknown service type {s!r}"))
        seen = set()
        for j, task in enumerate(self.tasks):
            if not isinstance(task, Task):
                issues.append(Issue(f"tasks[{j}]", f"must be a Task, got {type(task).__name__}"))
                continue
            if not _is_int(task.id) or not 0 <= task.id <= MAX_ID:
                issues.append(
                    Issue(f"tasks[{j}].id", f"must be an integer in 0..2**63-1, got {task.id!r}")
                )
            elif task.id in seen:
                issues.append(Issue(f"tasks[{j}].id", f"duplicate task id {task.id}"))
            else:
                seen.add(task.id)
            if not _is_int(task.utility):
                issues.append(
                    Issue(f"tasks[{j}].utility", f"must be an integer, got {task.utility!r}")
                )
            elif not 1 <= task.utility <= MAX_UTILITY:
                issues.append(
                    Issue(f"tasks[{j}].utility", f"must be in 1..{MAX_UTILITY}, got {task.utility}")
                )
            if not task.requirements:
                issues.append(Issue(f"tasks[{j}].requirements", "a task needs a requirement"))
            for s, count in task.requirements.items():
                if not _is_int(s) or not 0 <= s < S:
                    issues.append(Issue(f"tasks[{j}].requirements", f"unknown service type {s!r}"))
                    continue
                if not _is_int(count) or not 1 <= count <= MAX_COUNT:
                    issues.append(
                        Issue(
                            f"tasks[{j}].requirements.{s}",
                            f"count must be an integer in 1..{MAX_COUNT}, got {count!r}",
                        )
                    )
        return issues

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def _trusted(
        cls,
        service_types: int,
        robots: tuple[Robot, ...],
        tasks: tuple[Task, ...],
        generator: Mapping[str, Any] | None = None,
    ) -> Problem:
        """Build without re-validating: only for callers that have validated every field
        already (the JSON loader), where validating twice would double the load time."""
        problem = object.__new__(cls)
        d = problem.__dict__
        d["service_types"] = service_types
        d["robots"] = tuple(robots)
        d["tasks"] = tuple(tasks)
        d["generator"] = None if generator is None else FrozenMap(generator)
        return problem

    @classmethod
    def _from_columns(
        cls,
        service_types: int,
        robot_ids: NDArray[np.int64],
        capability: NDArray[np.bool_],
        task_ids: NDArray[np.int64],
        requirements: NDArray[np.int64],
        utilities: NDArray[np.int64],
        generator: Mapping[str, Any] | None = None,
    ) -> Problem:
        """Build from validated columns without copying or re-validating: only for callers
        that have checked every rule of :meth:`_validate` on the arrays (the loaders,
        :meth:`from_arrays`). The arrays are made read-only and kept as the views."""
        problem = object.__new__(cls)
        d = problem.__dict__
        d["service_types"] = int(service_types)
        d["generator"] = None if generator is None else FrozenMap(generator)
        d["robot_ids"] = _readonly(np.asarray(robot_ids, dtype=np.int64))
        d["capability"] = _readonly(np.asarray(capability, dtype=bool))
        d["task_ids"] = _readonly(np.asarray(task_ids, dtype=np.int64))
        d["requirements"] = _readonly(np.asarray(requirements, dtype=np.int64))
        d["utilities"] = _readonly(np.asarray(utilities, dtype=np.int64))
        return problem

    @classmethod
    def from_arrays(
        cls,
        capability: NDArray[np.bool_],
        requirements: NDArray[np.integer[Any]],
        utilities: Sequence[int] | NDArray[np.integer[Any]],
        *,
        generator: Mapping[str, Any] | None = None,
        robot_ids: NDArray[np.integer[Any]] | None = None,
        task_ids: NDArray[np.integer[Any]] | None = None,
    ) -> Problem:
        """Build a problem from its matrices, with ids ``0..n-1`` and ``0..m-1`` unless
        ``robot_ids`` / ``task_ids`` give them (unique integers in ``0..MAX_ID``).

        Examples
        --------
        >>> p = Problem.from_arrays(np.array([[1, 0], [1, 1]], bool), np.array([[1, 1]]), [5])
        >>> p.tasks[0].requirements
        {0: 1, 1: 1}
        """
        raw_req, raw_util = np.asarray(requirements), np.asarray(utilities)
        issues: list[Issue] = []
        for name, raw in (("requirements", raw_req), ("utilities", raw_util)):
            if raw.dtype.kind not in "iu" and not (
                raw.dtype.kind == "f" and np.all(np.isfinite(raw)) and np.all(raw == np.round(raw))
            ):
                issues.append(Issue(name, f"must be integers, got dtype {raw.dtype}"))
        cap = np.asarray(capability)
        if cap.dtype != bool and not np.isin(cap, (0, 1)).all():
            issues.append(Issue("capability", "must be boolean (or 0/1)"))
        if issues:
            raise InvalidProblemError(issues)
        cap = cap.astype(bool)
        if (
            cap.ndim != 2
            or raw_req.ndim != 2
            or raw_util.ndim != 1
            or cap.shape[1] != raw_req.shape[1]
            or raw_req.shape[0] != raw_util.shape[0]
        ):
            raise InvalidProblemError(
                [
                    Issue(
                        "arrays",
                        f"shapes capability {cap.shape}, requirements {raw_req.shape} and "
                        f"utilities {raw_util.shape} do not fit (n, S), (m, S), (m,)",
                    )
                ]
            )
        if (np.abs(raw_req) > MAX_COUNT).any() or (np.abs(raw_util) > MAX_UTILITY).any():
            raise InvalidProblemError(
                [Issue("arrays", f"counts above {MAX_COUNT} or utilities above {MAX_UTILITY}")]
            )
        req, util = raw_req.astype(np.int64), raw_util.astype(np.int64)
        S = int(cap.shape[1])
        issues += _array_issues(cap, req, util)
        if issues:
            raise InvalidProblemError(issues)
        # Validated as arrays above (the same rules as _validate): the objects are built from
        # the views on first use.
        n, m = cap.shape[0], req.shape[0]
        ids = []
        for name, given, count in (("robot_ids", robot_ids, n), ("task_ids", task_ids, m)):
            if given is None:
                ids.append(np.arange(count, dtype=np.int64))
                continue
            arr = np.asarray(given)
            if (
                arr.shape != (count,)
                or arr.dtype.kind not in "iu"
                or (count and (arr.min() < 0 or arr.max() > MAX_ID))
                or len(np.unique(arr)) != count
            ):
                raise InvalidProblemError(
                    [Issue(name, f"must be {count} unique integers in 0..{MAX_ID}")]
                )
            ids.append(arr.astype(np.int64).copy())
        return cls._from_columns(S, ids[0], cap.copy(), ids[1], req.copy(), util.copy(), generator)

    # ------------------------------------------------------------------ sizes
    @property
    def n_robots(self) -> int:
        """``n``, the number of robots."""
        return int(self.robot_ids.shape[0])

    @property
    def n_tasks(self) -> int:
        """``m``, the number of tasks."""
        return int(self.task_ids.shape[0])

    @property
    def homogeneous(self) -> bool:
        """True when every robot offers every service type (the paper: k == S)."""
        return bool(self.capability.all())

    # ------------------------------------------------------------------ numpy views
    @cached_property
    def capability(self) -> NDArray[np.bool_]:
        """``(n, S)`` boolean matrix: ``capability[i, s]`` iff robot ``i`` offers service ``s``."""
        cap = np.zeros((self.n_robots, self.service_types), dtype=bool)
        sizes = [len(r.services) for r in self.robots]
        rows = np.repeat(np.arange(self.n_robots), sizes)
        cols = np.fromiter(
            chain.from_iterable(r.services for r in self.robots), np.int64, sum(sizes)
        )
        cap[rows, cols] = True
        return _readonly(cap)

    @cached_property
    def requirements(self) -> NDArray[np.int64]:
        """``(m, S)`` integer matrix: robots task ``j`` needs for service ``s``."""
        req = np.zeros((self.n_tasks, self.service_types), dtype=np.int64)
        sizes = [len(t.requirements) for t in self.tasks]
        rows = np.repeat(np.arange(self.n_tasks), sizes)
        total = sum(sizes)
        cols = np.fromiter(chain.from_iterable(t.requirements for t in self.tasks), np.int64, total)
        counts = chain.from_iterable(t.requirements.values() for t in self.tasks)
        req[rows, cols] = np.fromiter(counts, np.int64, total)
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
        return dict(zip(self.robot_ids.tolist(), range(self.n_robots), strict=True))

    @cached_property
    def task_index(self) -> Mapping[int, int]:
        """Task id -> position."""
        return dict(zip(self.task_ids.tolist(), range(self.n_tasks), strict=True))

    @cached_property
    def robot_types(self) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64]]:
        """Robots aggregated by identical service sets.

        Returns ``(types, type_of_robot, counts)``: the distinct capability rows ``(T, S)``, the
        type index of every robot ``(n,)`` and the number of robots of every type ``(T,)``.
        """
        cap = self.capability
        if self.service_types <= 62:
            # Rows as integers, column 0 most significant: the same (lexicographic) order as
            # np.unique(axis=0), several times faster.
            weights = np.left_shift(1, np.arange(self.service_types - 1, -1, -1, dtype=np.int64))
            # Column by column: no (n, S) int64 temporary (800 MB at ten million robots).
            row_codes = np.zeros(cap.shape[0], dtype=np.int64)
            for s, w in enumerate(weights.tolist()):
                np.bitwise_or(row_codes, w, out=row_codes, where=cap[:, s])
            codes, inverse, counts = np.unique(row_codes, return_inverse=True, return_counts=True)
            types = (codes[:, None] & weights[None, :]) != 0
        else:
            types, inverse, counts = np.unique(cap, axis=0, return_inverse=True, return_counts=True)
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

"""Allocations (robot -> task and the service it performs) and the independent checker.

The checker shares no code with any algorithm: it counts, per task and service, the robots that
an allocation says perform that service there, and compares with the requirements. Every
algorithm's result passes through :func:`check` before it is reported.

Allocation files come in three forms, all read by :func:`load_allocation` (and so by
``coalform check``): a JSON list of ``{"robot", "task", "service"}`` records (or an object with
that list under ``"allocation"``, as ``solve --json`` prints it); the compact JSON form of
parallel arrays, ``{"format": "coalform.allocation/1", "robot": [...], "task": [...],
"service": [...]}`` (also under ``"allocation"``); and the same three columns as a Parquet
file (``.parquet`` suffix). Ids, not positions, in every form; unlisted robots are unassigned.
"""

from __future__ import annotations

import io as _io
import os
from collections.abc import Mapping
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from typing import Any, Literal

import numpy as np
import orjson
from numpy.typing import ArrayLike, NDArray

from coalform.errors import (
    InvalidAllocationError,
    InvalidParameterError,
    InvalidProblemError,
    Issue,
)
from coalform.problem.format import int64_column
from coalform.problem.io import MAX_INPUT_BYTES, read_bounded
from coalform.problem.json_codec import colon_count, decode_json
from coalform.problem.model import Problem
from coalform.problem.parquet_codec import read_parquet_table

__all__ = [
    "ALLOCATION_FORMAT",
    "FORMS",
    "UNASSIGNED",
    "Allocation",
    "CheckResult",
    "allocation_document",
    "check",
    "dump_allocation",
    "load_allocation",
]

ALLOCATION_FORMAT = "coalform.allocation/1"
"""``format`` of the compact (parallel arrays) JSON form."""
FORMS = ("records", "columns")
"""Allocation JSON forms: a list of records, or the compact parallel arrays."""
_MAX_ISSUES = 50
"""Issues listed one by one in a report; past it a list stops being checked."""

UNASSIGNED = -1
"""Task and service value of a robot that is not assigned."""


def _repeated_keys(obj: Any, path: str) -> list[Issue]:
    """An issue per key that the JSON object ``obj`` was given more than once (decoded by
    :func:`coalform.problem.io.read_json`, which remembers them); none for anything else."""
    keys = getattr(obj, "duplicates", ())
    where = "" if path == "$" else f"{path}."
    return [Issue(f"{where}{key}", "key given more than once") for key in dict.fromkeys(keys)]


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
        repeated = _repeated_keys(records, "$")
        if isinstance(records, Mapping) and "allocation" in records:
            records, prefix = records["allocation"], "allocation"
            repeated += _repeated_keys(records, prefix)
        if isinstance(records, list):
            for k, rec in enumerate(records):
                repeated += _repeated_keys(rec, f"{prefix}[{k}]")
        if repeated:
            more = None
            if len(repeated) > _MAX_ISSUES:
                more = f"... and {len(repeated) - _MAX_ISSUES} more keys given more than once"
            raise InvalidAllocationError(repeated[:_MAX_ISSUES], source=source, more=more)
        if isinstance(records, Mapping) and records.get("format") == ALLOCATION_FORMAT:
            return cls._from_columns(problem, records, prefix, source)
        if type(records) is list:
            fast = _fast_records(problem, records)
            if fast is not None:
                return cls(*fast)
        if not isinstance(records, list):
            raise InvalidAllocationError(
                [Issue(prefix or "$", "must be a list of {robot, task, service} objects")],
                source=source,
            )
        n = problem.n_robots
        task = np.full(n, UNASSIGNED, dtype=np.int64)
        service = np.full(n, UNASSIGNED, dtype=np.int64)
        issues: list[Issue] = []
        more = None
        for k, rec in enumerate(records):
            path = f"{prefix}[{k}]"
            if len(issues) >= _MAX_ISSUES:
                more = f"... and more: checking stopped at {path} (the report was full)"
                break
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
            raise InvalidAllocationError(issues[:_MAX_ISSUES], source=source, more=more)
        return cls(task, service)

    @classmethod
    def _from_columns(
        cls, problem: Problem, doc: Mapping[str, Any], prefix: str, source: str | None
    ) -> Allocation:
        """The compact form: the three arrays, read as the records they stand for."""
        where = f"{prefix}." if prefix else ""
        issues: list[Issue] = []
        columns: list[list[Any]] = []
        for key in ("robot", "task", "service"):
            value = doc.get(key)
            if key not in doc:
                issues.append(Issue(f"{where}{key}", "missing"))
            elif not isinstance(value, list):
                issues.append(Issue(f"{where}{key}", "must be a list of integers"))
            else:
                columns.append(value)
        if not issues and len({len(c) for c in columns}) != 1:
            sizes = ", ".join(
                f"{k} {len(c)}" for k, c in zip(("robot", "task", "service"), columns, strict=True)
            )
            issues.append(Issue(prefix or "$", f"the arrays differ in length ({sizes})"))
        if issues:
            raise InvalidAllocationError(issues, source=source)
        fast = _fast_columns(problem, *columns)
        if fast is not None:
            return cls(*fast)
        # Something is wrong: word it per entry, as the records it stands for.
        records = [{"robot": r, "task": t, "service": v} for r, t, v in zip(*columns, strict=True)]
        try:
            cls.from_records(problem, records, source=source)
        except InvalidAllocationError as exc:
            raise InvalidAllocationError(
                [Issue(_column_path(where, i.path), i.reason) for i in exc.issues],
                source=source,
                more=exc.more,
            ) from None
        raise AssertionError("the fast path declined a valid compact allocation")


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
    staffed = np.bincount(task[idx] * S + service[idx], minlength=m * S).reshape(m, S)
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


def _column_path(where: str, path: str) -> str:
    """``[3].robot`` (a record's path) as the compact form's ``robot[3]``."""
    index, _, key = path.partition("].")
    if not key:
        return f"{where.rstrip('.') or '$'}{path}"
    return f"{where}{key}{index}]"


def _positions(ids: NDArray[np.int64], known: NDArray[np.int64]) -> NDArray[np.int64] | None:
    """Positions of ``ids`` among ``known`` (distinct), or None when one is not known."""
    if not len(ids):
        return ids
    n = len(known)
    if n and known[0] == 0 and known[-1] == n - 1 and bool((np.diff(known) == 1).all()):
        ok = (ids >= 0) & (ids < n)
        return ids if bool(ok.all()) else None
    order = np.argsort(known, kind="stable")
    at = np.searchsorted(known[order], ids).clip(0, max(n - 1, 0))
    if not n or not bool((known[order][at] == ids).all()):
        return None
    found: NDArray[np.int64] = order[at].astype(np.int64)
    return found


def _fast_columns(
    problem: Problem, robots: list[Any], tasks: list[Any], services: list[Any]
) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
    """Task and service arrays of well-formed id columns; None when any entry is not."""
    rid, tid, svc = int64_column(robots), int64_column(tasks), int64_column(services)
    if rid is None or tid is None or svc is None:
        return None
    i = _positions(rid, problem.robot_ids)
    j = _positions(tid, problem.task_ids)
    if i is None or j is None:
        return None
    if len(svc) and (svc.min() < 0 or svc.max() >= problem.service_types):
        return None
    n = problem.n_robots
    if len(i) and int(np.bincount(i, minlength=n).max()) > 1:
        return None  # a robot listed twice
    task = np.full(n, UNASSIGNED, dtype=np.int64)
    service = np.full(n, UNASSIGNED, dtype=np.int64)
    task[i], service[i] = j, svc
    return task, service


def _fast_records(
    problem: Problem, records: list[Any]
) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
    """:func:`_fast_columns` of a list of plain record dicts; None when any is not plain."""
    if not records:
        return None
    if set(map(type, records)) != {dict}:
        return None
    try:
        columns = [list(map(itemgetter(key), records)) for key in ("robot", "task", "service")]
    except KeyError:
        return None
    return _fast_columns(problem, *columns)


def _colons_of(doc: Any, inner: Any) -> int | None:
    """The ``:`` of the JSON text of ``doc``, an allocation the fast path accepted (``inner``:
    its records or columns), if no object in it repeated a key (see
    :func:`coalform.problem.json_codec.colon_count`); fast on the records and the id columns."""
    total = 0
    if inner is not doc:  # {"allocation": inner, ...}
        rest = colon_count({k: v for k, v in doc.items() if k != "allocation"})
        if rest is None:
            return None
        total += rest + 1
    if type(inner) is list:
        if all(len(r) == 3 for r in inner):  # robot, task, service: integers, no colon
            return total + 3 * len(inner)
        sub = colon_count(inner)
        return None if sub is None else total + sub
    rest = colon_count({k: v for k, v in inner.items() if k not in ("robot", "task", "service")})
    return None if rest is None else total + rest + 3


def allocation_document(
    problem: Problem, allocation: Allocation, form: str = "records"
) -> list[dict[str, int]] | dict[str, Any]:
    """The JSON form of an allocation: ``"records"`` or ``"columns"`` (see the module).

    Examples
    --------
    >>> p = Problem.from_arrays(np.array([[1, 0], [1, 1]], bool), np.array([[1, 1]]), [5])
    >>> allocation_document(p, Allocation([0, 0], [0, 1]), "columns")["service"]
    [0, 1]
    """
    if form == "records":
        return allocation.to_records(problem)
    if form != "columns":
        raise ValueError(f"unknown allocation form {form!r}; expected one of {FORMS}")
    idx = np.flatnonzero(allocation.assigned)
    return {
        "format": ALLOCATION_FORMAT,
        "robot": problem.robot_ids[idx].tolist(),
        "task": problem.task_ids[allocation.task[idx]].tolist(),
        "service": allocation.service[idx].tolist(),
    }


def dump_allocation(
    problem: Problem,
    allocation: Allocation,
    form: Literal["records", "columns", "parquet"] = "records",
) -> bytes:
    """The bytes of an allocation file in ``form`` (``"parquet"``: the three columns).

    The records form keeps the established layout (one record per line).
    """
    if form == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        idx = np.flatnonzero(allocation.assigned)
        table = pa.table(
            {
                "robot": pa.array(problem.robot_ids[idx]),
                "task": pa.array(problem.task_ids[allocation.task[idx]]),
                "service": pa.array(allocation.service[idx]),
            },
            metadata={"format": ALLOCATION_FORMAT},
        )
        sink = _io.BytesIO()
        pq.write_table(table, sink)
        return sink.getvalue()
    if form == "columns":
        return orjson.dumps(allocation_document(problem, allocation, form)) + b"\n"
    if form != "records":
        raise ValueError(f"unknown allocation form {form!r}; expected one of {FORMS} or parquet")
    idx = np.flatnonzero(allocation.assigned)
    if not len(idx):
        return b"[]\n"
    # One record per line, written from the columns (no dict per robot).
    lines = [
        f'{{"robot": {r}, "task": {t}, "service": {v}}}'
        for r, t, v in zip(
            problem.robot_ids[idx].tolist(),
            problem.task_ids[allocation.task[idx]].tolist(),
            allocation.service[idx].tolist(),
            strict=True,
        )
    ]
    return ("[\n " + ",\n ".join(lines) + "\n]\n").encode()


def load_allocation(
    problem: Problem, path: str | os.PathLike[str], *, max_bytes: int | None = None
) -> Allocation:
    """Read an allocation file in any form ``solve`` writes (see the module docstring).

    Raises :class:`InvalidAllocationError` naming the file, the entry and the reason.
    """
    source = str(path)
    limit = MAX_INPUT_BYTES if max_bytes is None else max_bytes
    try:
        data = read_bounded(path, what="allocation file", max_bytes=limit)
    except InvalidProblemError as exc:
        raise InvalidAllocationError(exc.issues, source=source) from None
    if Path(path).suffix.lower() == ".parquet":
        return _parquet_allocation(problem, data, source)
    try:
        doc = orjson.loads(data)
    except orjson.JSONDecodeError:
        doc = None
    if doc is not None:
        inner = doc.get("allocation", doc) if type(doc) is dict else doc
        fast: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None
        if type(inner) is list:
            fast = _fast_records(problem, inner)
        elif type(inner) is dict and inner.get("format") == ALLOCATION_FORMAT:
            cols: list[Any] = [inner.get(k) for k in ("robot", "task", "service")]
            if all(type(c) is list for c in cols) and len({len(c) for c in cols}) == 1:
                fast = _fast_columns(problem, cols[0], cols[1], cols[2])
        if fast is not None and _colons_of(doc, inner) == data.count(b":"):
            return Allocation(*fast)  # no object repeated a key (the strict path words that)
        del doc
    try:
        strict = decode_json(data, source)
    except InvalidProblemError as exc:
        raise InvalidAllocationError(exc.issues, source=source) from None
    return Allocation.from_records(problem, strict, source=source)


def _parquet_allocation(problem: Problem, data: bytes, source: str) -> Allocation:
    import pyarrow as pa

    table = read_parquet_table(data, source, InvalidAllocationError)
    issues = [
        Issue(key, "missing")
        for key in ("robot", "task", "service")
        if key not in table.column_names
    ]
    for key in ("robot", "task", "service"):
        if key in table.column_names:
            column = table.column(key)
            if not pa.types.is_integer(column.type):
                issues.append(Issue(key, f"must be integers, got {column.type}"))
            elif column.null_count:
                issues.append(Issue(key, f"{column.null_count} missing values"))
    if issues:
        raise InvalidAllocationError(issues, source=source)
    doc: dict[str, Any] = {"format": ALLOCATION_FORMAT}
    for key in ("robot", "task", "service"):
        column = table.column(key)
        # uint64 beyond int64 must stay exact (and be reported as unknown), not wrap around.
        wide = pa.types.is_uint64(column.type)
        doc[key] = column.to_pylist() if wide else column.to_numpy().tolist()
    return Allocation.from_records(problem, doc, source=source)

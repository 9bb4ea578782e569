"""The Parquet codec of ``coalform.problem/1``, the columnar encoding of the format.

One table, one row per robot and then one per task:

============  =================  ===================================================
column        type               robots / tasks
============  =================  ===================================================
``kind``      string             ``"robot"`` / ``"task"``
``id``        int64              the id
``services``  list<int16>        its services / the services it requires
``counts``    list<int64>        null / the robots per required service
``utility``   int64              null / the utility
============  =================  ===================================================

The schema metadata holds ``format``, ``service_types`` and, when present, ``generator`` (JSON
text). Validation is the format's (:mod:`coalform.problem.format`): a well-formed table is
checked column by column; any other is turned into the document it stands for (robots and
tasks in row order, a null as a missing field) and checked entry by entry, so the same
defect gets the same path and message in both encodings
(``robots[3].services[1]: service 0 listed twice``).
"""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np

from coalform.errors import InvalidAllocationError, InvalidProblemError, Issue
from coalform.problem.format import (
    FORMAT,
    fast_problem,
    json_object,
    problem_from_dict,
    robot_columns,
)
from coalform.problem.model import MAX_SERVICE_TYPES, Problem

__all__ = ["problem_from_parquet", "problem_to_parquet", "read_parquet_table"]

_ENCODING = b"coalform.problem/1+parquet"


def problem_to_parquet(problem: Problem) -> bytes:
    """The Parquet bytes of a problem (deterministic for one pyarrow version)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    n, m = problem.n_robots, problem.n_tasks
    r_rows, r_cols = np.nonzero(problem.capability)
    t_rows, t_cols = np.nonzero(problem.requirements)
    r_off = np.concatenate(([0], np.cumsum(np.bincount(r_rows, minlength=n))))
    t_off = np.concatenate(([0], np.cumsum(np.bincount(t_rows, minlength=m))))
    offsets = np.concatenate((r_off, t_off[1:] + r_off[-1])).astype(np.int32)
    services = pa.ListArray.from_arrays(
        pa.array(offsets), pa.array(np.concatenate((r_cols, t_cols)).astype(np.int16))
    )
    count_off = np.concatenate((np.zeros(n, np.int32), t_off.astype(np.int32)))
    mask = np.concatenate((np.ones(n, bool), np.zeros(m, bool)))
    counts = pa.ListArray.from_arrays(
        pa.array(count_off),
        pa.array(problem.requirements[t_rows, t_cols]),
        mask=pa.array(mask),
    )
    utility = pa.array(
        np.concatenate((np.zeros(n, np.int64), problem.utilities)), mask=np.asarray(mask)
    )
    kind = pa.DictionaryArray.from_arrays(
        pa.array(np.concatenate((np.zeros(n, np.int8), np.ones(m, np.int8)))),
        pa.array(["robot", "task"]),
    )
    metadata = {
        b"format": FORMAT.encode(),
        b"encoding": _ENCODING,
        b"service_types": str(problem.service_types).encode(),
    }
    if problem.generator is not None:
        metadata[b"generator"] = json.dumps(dict(problem.generator), sort_keys=True).encode()
    table = pa.table(
        {
            "kind": kind,
            "id": pa.array(np.concatenate((problem.robot_ids, problem.task_ids))),
            "services": services,
            "counts": counts,
            "utility": utility,
        }
    ).replace_schema_metadata(metadata)
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue()


def problem_from_parquet(data: bytes, *, source: str) -> Problem:
    """Decode and validate the bytes of a Parquet problem file (see the module docstring).

    Raises :class:`InvalidProblemError` naming ``source`` with every issue found, each with
    the path and reason the same defect gets in JSON.

    Examples
    --------
    >>> from coalform.problem.generate import generate
    >>> problem_from_parquet(problem_to_parquet(generate(20, 10, 3, 2, seed=1)), source="p")
    Problem(service_types=3, robots=20, tasks=2)
    """
    table = read_parquet_table(data, source, InvalidProblemError)
    meta = table.schema.metadata or {}
    header: dict[str, Any] = {}
    for key in ("format", "service_types", "generator"):
        raw = meta.get(key.encode())
        if raw is None:
            continue
        text = raw.decode("utf-8", errors="replace")
        if key == "format":
            header[key] = text
        else:
            try:
                header[key] = json.loads(text)
            except ValueError:
                header[key] = text  # reported as the wrong type by the validator
            except RecursionError:
                raise InvalidProblemError(
                    [Issue(key, "the file's metadata value is nested too deeply")], source=source
                ) from None
    columns = {"kind", "id", "services", "counts", "utility"}
    missing = sorted(columns - set(table.column_names))
    if missing:
        raise InvalidProblemError(
            [Issue("$", f"not a coalform problem table: no column {', '.join(missing)}")],
            source=source,
        )
    fast = _fast_table(table, header)
    if fast is not None:
        problem = fast_problem(fast[0], fast[1])
        if problem is not None:
            return problem
    return problem_from_dict(_as_document(table, header), source=source)


def read_parquet_table(
    data: bytes, source: str, error: type[InvalidProblemError | InvalidAllocationError]
) -> Any:
    """The Arrow table in the Parquet bytes ``data``.

    Raises ``error`` (naming ``source``, path ``$``) when ``data`` is not a Parquet file.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_table(pa.BufferReader(data))
    except (pa.ArrowException, OSError) as exc:
        raise error([Issue("$", f"not a Parquet file: {exc}")], source=source) from None


def _kinds(table: Any) -> Any:
    import pyarrow as pa
    import pyarrow.compute as pc

    kind = table.column("kind")
    if not pa.types.is_string(kind.type) and not pa.types.is_dictionary(kind.type):
        return None
    return pc.cast(kind, pa.string()).to_numpy(zero_copy_only=False)


def _fast_table(table: Any, header: dict[str, Any]) -> tuple[dict[str, Any], Any] | None:
    """The document head and the robots' columns of a well-formed table, else None."""
    import pyarrow as pa

    S = header.get("service_types")
    if type(S) is not int or not 1 <= S <= MAX_SERVICE_TYPES:
        return None
    kinds = _kinds(table)
    if kinds is None:
        return None
    is_robot = kinds == "robot"
    n = int(is_robot.sum())
    if not n or not bool(is_robot[:n].all()) or bool(is_robot[n:].any()):
        return None  # robots first, then tasks, in the fast path
    if bool((kinds[n:] != "task").any()):
        return None
    ids, services = table.column("id"), table.column("services")
    if ids.null_count or services.null_count or not pa.types.is_integer(ids.type):
        return None
    if pa.types.is_uint64(ids.type):
        return None
    if not pa.types.is_list(services.type) or not pa.types.is_integer(services.type.value_type):
        return None
    svc = services.combine_chunks()
    offsets = svc.offsets.to_numpy()
    values = svc.flatten()
    if values.null_count:
        return None
    flat = values.to_numpy().astype(np.int64)
    lens = np.diff(offsets)
    id_arr = ids.to_numpy().astype(np.int64)
    robots = robot_columns(id_arr[:n], lens[:n], flat[: offsets[n] - offsets[0]], S)
    if robots is None:
        return None
    # Tasks go through the document path of fast_problem: it is m rows, not n.
    tasks = _task_records(table, n)
    if tasks is None:
        return None
    doc = {**header, "robots": None, "tasks": tasks}
    return doc, robots


def _task_records(table: Any, start: int) -> list[dict[str, Any]] | None:
    rows = table.slice(start)
    ids = rows.column("id").to_pylist()
    utils = rows.column("utility").to_pylist()
    services = rows.column("services").to_pylist()
    counts = rows.column("counts").to_pylist()
    out: list[dict[str, Any]] = []
    for tid, u, s, c in zip(ids, utils, services, counts, strict=True):
        if s is None or c is None or len(s) != len(c) or None in s or len(set(s)) != len(s):
            return None
        out.append(
            {
                "id": tid,
                "utility": u,
                "requirements": {str(k): v for k, v in zip(s, c, strict=True)},
            }
        )
    return out


def _requirements(services: list[Any], counts: list[Any]) -> dict[str, Any]:
    """``{"s": count}``; a service given twice is kept twice in spirit: the key repeats."""
    return json_object([(str(s), c) for s, c in zip(services, counts, strict=True)])


def _as_document(table: Any, header: dict[str, Any]) -> dict[str, Any]:
    """The JSON document a table stands for: a null is a missing field."""
    kinds = table.column("kind").to_pylist()
    ids = table.column("id").to_pylist()
    services = table.column("services").to_pylist()
    counts = table.column("counts").to_pylist()
    utils = table.column("utility").to_pylist()
    robots: list[Any] = []
    tasks: list[Any] = []
    for k, i, s, c, u in zip(kinds, ids, services, counts, utils, strict=True):
        if k == "robot":
            robot: dict[str, Any] = {}
            if i is not None:
                robot["id"] = i
            if s is not None:
                robot["services"] = s
            robots.append(robot)
        elif k == "task":
            task: dict[str, Any] = {}
            if i is not None:
                task["id"] = i
            if u is not None:
                task["utility"] = u
            if s is not None and c is not None and len(s) == len(c):
                task["requirements"] = _requirements(s, c)
            elif s is not None or c is not None:
                task["requirements"] = [s, c]  # reported as malformed
            tasks.append(task)
        else:
            robots.append(f"row of unknown kind {k!r}")
    doc: dict[str, Any] = dict(header)
    doc["robots"] = robots
    doc["tasks"] = tasks
    return doc

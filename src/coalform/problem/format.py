"""The problem format ``coalform.problem/1`` and its validation, shared by every encoding.

A problem document is a JSON-shaped value: an object with ``format``, ``service_types``,
``robots``, ``tasks`` and an optional ``generator`` (``docs/guide/problems.md``). The JSON codec
(:mod:`coalform.problem.json_codec`) and the Parquet codec (:mod:`coalform.problem.parquet_codec`)
both turn their bytes into such a document, or into its columns, and validate it here, so the
same defect gets the same path and reason in either encoding.

Validation reports the problems found, each with its path and reason, in one
:class:`~coalform.errors.InvalidProblemError`: every one of them, up to :data:`MAX_ISSUES`; past
that cap the report says how many more (or where checking stopped: a list stops being checked
once the cap is passed). Two paths decide, and they accept exactly the same documents:
:func:`fast_problem` checks a well-formed document column by column with numpy (every rule, as
array operations) and declines anything else; :func:`problem_from_dict` then checks entry by
entry, which finds and words every issue.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from itertools import chain
from operator import itemgetter
from typing import Any

import numpy as np

from coalform.errors import InvalidProblemError, Issue
from coalform.problem.model import (
    MAX_COUNT,
    MAX_ID,
    MAX_SERVICE_TYPES,
    MAX_UTILITY,
    Problem,
    Robot,
    Task,
)

__all__ = [
    "FORMAT",
    "MAX_ISSUES",
    "JsonObject",
    "RobotColumns",
    "fast_problem",
    "int64_column",
    "json_object",
    "problem_from_dict",
    "problem_to_dict",
    "robot_columns",
]

FORMAT = "coalform.problem/1"

MAX_ISSUES = 50
"""Issues listed one by one in a report; the rest are counted (or checking stops)."""

_SERVICE_KEY = re.compile(r"0|[1-9][0-9]{0,8}")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


class JsonObject(dict[str, Any]):
    """A decoded JSON object that remembers the keys it was given more than once.

    Built by :func:`json_object`; the validators report each repeated key (``duplicates``) at
    its path, and :func:`fast_problem` declines every document holding one.
    """

    duplicates: tuple[str, ...] = ()


def json_object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """The :class:`JsonObject` of an object's ``(key, value)`` pairs, in order (the last value
    of a repeated key wins, as in JSON decoders); usable as ``object_pairs_hook``.

    Examples
    --------
    >>> obj = json_object([("a", 1), ("b", 2), ("a", 3)])
    >>> obj, obj.duplicates
    ({'a': 3, 'b': 2}, ('a',))
    """
    obj = JsonObject(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        repeated: list[str] = []
        for key, _ in pairs:
            if key in seen:
                repeated.append(key)
            seen.add(key)
        obj.duplicates = tuple(repeated)
    return obj


def _duplicates(obj: Any, path: str) -> list[Issue]:
    keys = getattr(obj, "duplicates", ())
    where = f"{path}." if path != "$" else ""
    return [Issue(f"{where}{key}", "key given more than once") for key in dict.fromkeys(keys)]


def problem_to_dict(problem: Problem) -> dict[str, Any]:
    """The JSON-ready form of a problem."""
    out: dict[str, Any] = {
        "format": FORMAT,
        "service_types": problem.service_types,
        "robots": [{"id": r.id, "services": sorted(r.services)} for r in problem.robots],
        "tasks": [
            {
                "id": t.id,
                "utility": int(t.utility),
                "requirements": {str(s): int(c) for s, c in sorted(t.requirements.items())},
            }
            for t in problem.tasks
        ],
    }
    if problem.generator is not None:
        out["generator"] = dict(problem.generator)
    return out


def _int_in(value: Any, lo: int, hi: int) -> str | None:
    """None when ``value`` is an integer in ``lo..hi``, else the reason."""
    if not _is_int(value):
        return f"must be an integer, got {value!r}"
    if not lo <= value <= hi:
        top = "2**63-1" if hi == MAX_ID else str(hi)
        return f"must be in {lo}..{top}, got {value}"
    return None


def _check_id(
    obj: Mapping[str, Any],
    path: str,
    kind: str,
    index: int,
    seen: dict[Any, int],
    issues: list[Issue],
) -> bool:
    """Check ``obj["id"]`` (present, an integer in range, not seen before) and record it.

    Returns False when the id is missing or malformed (a duplicate is reported but usable).
    """
    ident = obj.get("id")
    if "id" not in obj:
        issues.append(Issue(f"{path}.id", "missing"))
        return False
    if (why := _int_in(ident, 0, MAX_ID)) is not None:
        issues.append(Issue(f"{path}.id", why))
        return False
    if ident in seen:
        issues.append(
            Issue(f"{path}.id", f"duplicate {kind} id {ident} (also {kind}s[{seen[ident]}])")
        )
    else:
        seen[ident] = index
    return True


_STOPPED = "\0checking stopped here"
"""Reason of the marker issue that records where a list stopped being checked."""


def _capped(issues: list[Issue], source: str | None) -> InvalidProblemError:
    """The error for ``issues``: the first :data:`MAX_ISSUES`, then what was left out."""
    stops = [i.path for i in issues if i.reason == _STOPPED]
    found = [i for i in issues if i.reason != _STOPPED]
    if len(found) <= MAX_ISSUES and not stops:
        return InvalidProblemError(found, source=source)
    shown, rest = found[:MAX_ISSUES], len(found) - MAX_ISSUES
    more = f"... and {rest} more"
    if stops:
        more += f"; checking stopped at {', '.join(stops)} (the report was full)"
    return InvalidProblemError(shown, source=source, more=more)


def int64_column(values: list[Any]) -> np.ndarray[Any, np.dtype[np.int64]] | None:
    """``values`` as int64 when every one is a (non-bool) int that fits, else None.

    Examples
    --------
    >>> int64_column([3, 0, 7]).tolist(), int64_column([1, True]), int64_column([2**63])
    ([3, 0, 7], None, None)
    """
    if values and set(map(type, values)) != {int}:
        return None
    try:
        return np.array(values, dtype=np.int64)
    except OverflowError:
        return None


def _unique(ids: np.ndarray[Any, np.dtype[np.int64]]) -> bool:
    if len(ids) < 2 or bool((ids[1:] > ids[:-1]).all()):
        return True
    ordered = np.sort(ids)
    return bool((ordered[1:] != ordered[:-1]).all())


RobotColumns = tuple[np.ndarray[Any, np.dtype[np.int64]], np.ndarray[Any, np.dtype[np.bool_]]]
"""A robot list's validated columns: ids and the capability matrix."""


def robot_columns(
    rids: np.ndarray[Any, np.dtype[np.int64]],
    s_len: np.ndarray[Any, np.dtype[np.int64]],
    flat: np.ndarray[Any, np.dtype[np.int64]],
    S: int,
) -> RobotColumns | None:
    """The robots' columns from their ids, their service counts and all their services in
    turn, when they pass the diagnosing path's checks (ids in range and unique, services known
    and not repeated, none without a service); None otherwise."""
    n = len(rids)
    if s_len.min() < 1 or rids.min() < 0 or flat.min() < 0 or flat.max() >= S or not _unique(rids):
        return None
    capability = np.zeros((n, S), dtype=bool)
    capability[np.repeat(np.arange(n), s_len), flat] = True
    if not np.array_equal(np.count_nonzero(capability, axis=1), s_len):
        return None  # a service listed twice
    return rids, capability


def _fast_robots(raw: list[Any], S: int) -> RobotColumns | None:
    """:func:`robot_columns` of a decoded robot list, or None where it is not plain."""
    if set(map(type, raw)) != {dict}:
        return None
    try:
        rids = int64_column(list(map(itemgetter("id"), raw)))
        services = list(map(itemgetter("services"), raw))
    except KeyError:
        return None
    if rids is None or set(map(type, services)) != {list}:
        return None
    s_len = np.fromiter(map(len, services), np.int64, len(raw))
    flat = int64_column(list(chain.from_iterable(services)))
    if flat is None or not len(flat):
        return None
    return robot_columns(rids, s_len, flat, S)


def fast_problem(doc: Any, robots: RobotColumns | None = None) -> Problem | None:
    """The problem, when ``doc`` is a well-formed problem of plain dicts and lists; else None.

    Every rule of the diagnosing path is checked, on columns: this either builds exactly the
    problem the diagnosing path would, or declines (None) and leaves the words to it. Documents
    decoded with duplicate-key tracking (``JsonObject``) always decline: only the caller knows
    whether an orjson document had duplicate keys
    (:func:`~coalform.problem.json_codec.colon_count` tells). ``robots``, when
    given, are the robots' validated columns (ids, capability), and ``doc["robots"]`` is ignored.
    """
    if type(doc) is not dict:
        return None
    S, raw_robots, raw_tasks = doc.get("service_types"), doc.get("robots"), doc.get("tasks")
    generator = doc.get("generator")
    if (
        doc.get("format") != FORMAT
        or type(S) is not int
        or not 1 <= S <= MAX_SERVICE_TYPES
        or type(raw_tasks) is not list
        or not raw_tasks
        or not (generator is None or type(generator) is dict)
        or set(map(type, raw_tasks)) != {dict}
    ):
        return None
    if robots is None:
        if type(raw_robots) is not list or not raw_robots:
            return None
        robots = _fast_robots(raw_robots, S)
        if robots is None:
            return None
    m = len(raw_tasks)
    try:
        tids = int64_column(list(map(itemgetter("id"), raw_tasks)))
        utils = int64_column(list(map(itemgetter("utility"), raw_tasks)))
        reqs = list(map(itemgetter("requirements"), raw_tasks))
    except KeyError:
        return None
    if tids is None or utils is None or set(map(type, reqs)) != {dict}:
        return None
    r_len = np.fromiter(map(len, reqs), np.int64, m)
    if r_len.min() < 1:
        return None
    counts = int64_column(list(chain.from_iterable(map(dict.values, reqs))))
    if counts is None:
        return None
    keys = list(chain.from_iterable(reqs))
    lut: dict[Any, int] = {}
    for key in set(keys):
        if type(key) is not str or not _SERVICE_KEY.fullmatch(key) or int(key) >= S:
            return None
        lut[key] = int(key)
    cols = np.fromiter(map(lut.__getitem__, keys), np.int64, len(keys))
    if (
        tids.min() < 0
        or utils.min() < 1
        or utils.max() > MAX_UTILITY
        or counts.min() < 1
        or counts.max() > MAX_COUNT
        or not _unique(tids)
    ):
        return None
    rids, capability = robots
    requirements = np.zeros((m, S), dtype=np.int64)
    # Keys are distinct within an object and canonical, so services are distinct within a task.
    requirements[np.repeat(np.arange(m), r_len), cols] = counts
    return Problem._from_columns(S, rids, capability, tids, requirements, utils, generator)


def problem_from_dict(doc: Any, *, source: str | None = None) -> Problem:
    """Validate a decoded JSON document and build the problem.

    Every issue is reported, each with its JSON path (``robots[3].services[1]``,
    ``tasks[0].requirements.2``) and reason, in one :class:`InvalidProblemError`.

    Examples
    --------
    >>> problem_from_dict({"format": FORMAT, "service_types": 2,
    ...     "robots": [{"id": 0, "services": [0, 0]}],
    ...     "tasks": [{"id": 0, "utility": 0, "requirements": {"2": 1}}]})
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidProblemError: 3 problem(s) found
      robots[0].services[1]: service 0 listed twice
      tasks[0].utility: must be in 1..1000000000, got 0
      tasks[0].requirements.2: unknown service type 2 (service_types is 2)
    """
    fast = fast_problem(doc)
    if fast is not None:
        return fast
    issues: list[Issue] = []
    if not isinstance(doc, Mapping):
        raise InvalidProblemError([Issue("$", "the document must be a JSON object")], source=source)
    issues += _duplicates(doc, "$")
    fmt = doc.get("format")
    if "format" not in doc:
        issues.append(Issue("format", f"missing; expected {FORMAT!r}"))
    elif fmt != FORMAT:
        shown = repr(fmt) if len(repr(fmt)) <= 60 else repr(fmt)[:57] + "..."  # bounded
        issues.append(Issue("format", f"expected {FORMAT!r}, got {shown}"))
    S = doc.get("service_types")
    if "service_types" not in doc:
        issues.append(Issue("service_types", "missing"))
        S = None
    elif (why := _int_in(S, 1, MAX_SERVICE_TYPES)) is not None:
        issues.append(Issue("service_types", why))
        S = None

    robots = _robots(doc, S, issues)
    tasks = _tasks(doc, S, issues)
    generator = doc.get("generator")
    if generator is not None:
        if not isinstance(generator, Mapping):
            issues.append(Issue("generator", "must be an object when present"))
        else:
            issues += _duplicates(generator, "generator")
    if issues:
        raise _capped(issues, source)
    # Every field was validated above, as Problem would: build without validating twice.
    assert isinstance(S, int)  # no issue, so service_types was valid
    return Problem._trusted(S, tuple(robots), tuple(tasks), generator)


def _robots(doc: Mapping[str, Any], S: int | None, issues: list[Issue]) -> list[Robot]:
    robots: list[Robot] = []
    raw_robots = doc.get("robots")
    if "robots" not in doc:
        issues.append(Issue("robots", "missing"))
        return robots
    if not isinstance(raw_robots, list) or not raw_robots:
        issues.append(Issue("robots", "must be a non-empty list of robot objects"))
        return robots
    seen: dict[int, int] = {}
    top = S if S is not None else -1
    rid: Any
    services: Any
    for i, r in enumerate(raw_robots):
        if len(issues) > MAX_ISSUES:
            issues.append(Issue(f"robots[{i}]", _STOPPED))
            break
        # Fast path for a well-formed robot; anything else takes the diagnosing path below.
        if type(r) is JsonObject and not r.duplicates:
            rid, services = r.get("id"), r.get("services")
            if (
                type(rid) is int
                and 0 <= rid <= MAX_ID
                and rid not in seen
                and type(services) is list
                and services
                and all(type(s) is int for s in services)
                and min(services) >= 0
                and max(services) < top
            ):
                distinct = frozenset(services)
                if len(distinct) == len(services):
                    seen[rid] = i
                    robots.append(Robot(rid, distinct))
                    continue
        path = f"robots[{i}]"
        if not isinstance(r, Mapping):
            issues.append(Issue(path, f"must be an object, got {r!r}"))
            continue
        issues += _duplicates(r, path)
        rid = r.get("id")
        ok = _check_id(r, path, "robot", i, seen, issues)
        services = r.get("services")
        if "services" not in r:
            issues.append(Issue(f"{path}.services", "missing"))
            ok = False
        elif not isinstance(services, list) or not services:
            issues.append(Issue(f"{path}.services", "must be a non-empty list of service types"))
            ok = False
        else:
            listed: set[int] = set()
            for k, s in enumerate(services):
                spath = f"{path}.services[{k}]"
                if len(issues) > MAX_ISSUES:
                    break  # the robots loop records where checking stopped
                if not _is_int(s):
                    issues.append(Issue(spath, f"must be an integer, got {s!r}"))
                    ok = False
                elif S is not None and not 0 <= s < S:
                    issues.append(Issue(spath, f"unknown service type {s} (service_types is {S})"))
                    ok = False
                elif s in listed:
                    issues.append(Issue(spath, f"service {s} listed twice"))
                    ok = False
                else:  # only integers: a list there is unhashable
                    listed.add(s)
        if ok:
            robots.append(Robot(rid, frozenset(services)))
    return robots


def _tasks(doc: Mapping[str, Any], S: int | None, issues: list[Issue]) -> list[Task]:
    tasks: list[Task] = []
    raw_tasks = doc.get("tasks")
    if "tasks" not in doc:
        issues.append(Issue("tasks", "missing"))
        return tasks
    if not isinstance(raw_tasks, list) or not raw_tasks:
        issues.append(Issue("tasks", "must be a non-empty list of task objects"))
        return tasks
    seen: dict[int, int] = {}
    top = S if S is not None else -1
    tid: Any
    u: Any
    req: Any
    for j, t in enumerate(raw_tasks):
        if len(issues) > MAX_ISSUES:
            issues.append(Issue(f"tasks[{j}]", _STOPPED))
            break
        # Fast path for a well-formed task; anything else takes the diagnosing path below.
        if type(t) is JsonObject and not t.duplicates:
            tid, u, req = t.get("id"), t.get("utility"), t.get("requirements")
            if (
                type(tid) is int
                and 0 <= tid <= MAX_ID
                and tid not in seen
                and type(u) is int
                and 1 <= u <= MAX_UTILITY
                and type(req) is JsonObject
                and req
                and not req.duplicates
            ):
                fast: dict[int, int] = {}
                for key, count in req.items():
                    if not (
                        _SERVICE_KEY.fullmatch(key)
                        and int(key) < top
                        and type(count) is int
                        and 1 <= count <= MAX_COUNT
                    ):
                        break
                    fast[int(key)] = count
                else:
                    seen[tid] = j
                    tasks.append(Task(tid, u, fast))
                    continue
        path = f"tasks[{j}]"
        if not isinstance(t, Mapping):
            issues.append(Issue(path, f"must be an object, got {t!r}"))
            continue
        issues += _duplicates(t, path)
        tid = t.get("id")
        ok = _check_id(t, path, "task", j, seen, issues)
        u = t.get("utility")
        if "utility" not in t:
            issues.append(Issue(f"{path}.utility", "missing"))
            ok = False
        elif (why := _int_in(u, 1, MAX_UTILITY)) is not None:
            issues.append(Issue(f"{path}.utility", why))
            ok = False
        req = t.get("requirements")
        parsed: dict[int, int] = {}
        if "requirements" not in t:
            issues.append(Issue(f"{path}.requirements", "missing"))
            ok = False
        elif not isinstance(req, Mapping) or not req:
            issues.append(
                Issue(f"{path}.requirements", 'must be a non-empty object {"service": count}')
            )
            ok = False
        else:
            dups = _duplicates(req, f"{path}.requirements")
            issues += [Issue(d.path, "service listed twice") for d in dups]
            ok = ok and not dups
            for key, count in req.items():
                kpath = f"{path}.requirements.{key}"
                if len(issues) > MAX_ISSUES:
                    break  # the tasks loop records where checking stopped
                if not (isinstance(key, str) and _SERVICE_KEY.fullmatch(key)):
                    issues.append(Issue(kpath, f"service key {key!r} is not an integer"))
                    ok = False
                    continue
                s = int(key)
                if S is not None and s >= S:
                    issues.append(Issue(kpath, f"unknown service type {s} (service_types is {S})"))
                    ok = False
                elif s in parsed:
                    issues.append(Issue(kpath, f"service {s} listed twice"))
                    ok = False
                if (why := _int_in(count, 1, MAX_COUNT)) is not None:
                    issues.append(Issue(kpath, f"count {why}"))
                    ok = False
                else:
                    parsed[s] = count
        if ok:
            tasks.append(Task(tid, u, parsed))
    return tasks

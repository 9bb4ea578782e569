"""Problem files: JSON of format ``coalform.problem/1``, validated completely on load.

Loading reports *every* problem found, each with its JSON path and reason, in one
:class:`~coalform.errors.InvalidProblemError`. Files are data only (``json``; no pickle, no
eval). Saving is atomic (write to a temporary file, then rename), so an existing file is never
left half-written, and deterministic (same problem, same bytes).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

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
    "dump_problem",
    "load_problem",
    "problem_from_dict",
    "problem_to_dict",
    "read_json",
    "save_problem",
    "write_atomic",
]

FORMAT = "coalform.problem/1"

_SERVICE_KEY = re.compile(r"0|[1-9][0-9]{0,8}")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


class _Object(dict[str, Any]):
    """A decoded JSON object that remembers the keys it was given more than once."""

    duplicates: tuple[str, ...] = ()


def _pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    obj = _Object(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        repeated: list[str] = []
        for key, _ in pairs:
            if key in seen:
                repeated.append(key)
            seen.add(key)
        obj.duplicates = tuple(repeated)
    return obj


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not valid JSON")


def _duplicates(obj: Any, path: str) -> list[Issue]:
    keys = getattr(obj, "duplicates", ())
    where = f"{path}." if path != "$" else ""
    return [Issue(f"{where}{key}", "key given more than once") for key in dict.fromkeys(keys)]


def read_json(path: str | os.PathLike[str], *, what: str = "file") -> Any:
    """Read and decode a JSON file, strictly (duplicate keys are kept for the validators).

    Raises :class:`InvalidProblemError` with path ``$`` and a readable reason when the file is
    missing, a directory, unreadable, not UTF-8 or not JSON (``NaN`` and ``Infinity`` included).
    Callers that load something other than a problem re-raise the issues as their own error.

    Examples
    --------
    >>> read_json("/nonexistent.json")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidProblemError: /nonexistent.json: 1 problem(s) found
      $: file not found
    """
    source = str(path)

    def fail(reason: str) -> InvalidProblemError:
        return InvalidProblemError([Issue("$", reason)], source=source)

    target = Path(path)
    try:
        data = target.read_bytes()
    except FileNotFoundError:
        raise fail(f"{what} not found") from None
    except IsADirectoryError:
        raise fail(f"is a directory, not a {what.split()[-1]}") from None
    except PermissionError:
        raise fail("permission denied") from None
    except OSError as exc:
        raise fail(f"cannot read: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise fail(f"not UTF-8 text (byte {exc.start})") from None
    try:
        return json.loads(text, object_pairs_hook=_pairs, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise fail(f"not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise fail("not JSON this program accepts: nested too deeply") from None
    except ValueError as exc:  # NaN/Infinity, or an integer with too many digits
        raise fail(f"not JSON this program accepts: {exc}") from None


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
    issues: list[Issue] = []
    if not isinstance(doc, Mapping):
        raise InvalidProblemError([Issue("$", "the document must be a JSON object")], source=source)
    issues += _duplicates(doc, "$")
    fmt = doc.get("format")
    if "format" not in doc:
        issues.append(Issue("format", f"missing; expected {FORMAT!r}"))
    elif fmt != FORMAT:
        issues.append(Issue("format", f"expected {FORMAT!r}, got {fmt!r}"))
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
        raise InvalidProblemError(issues, source=source)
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
        # Fast path for a well-formed robot; anything else takes the diagnosing path below.
        if type(r) is _Object and not r.duplicates:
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
        # Fast path for a well-formed task; anything else takes the diagnosing path below.
        if type(t) is _Object and not t.duplicates:
            tid, u, req = t.get("id"), t.get("utility"), t.get("requirements")
            if (
                type(tid) is int
                and 0 <= tid <= MAX_ID
                and tid not in seen
                and type(u) is int
                and 1 <= u <= MAX_UTILITY
                and type(req) is _Object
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


def dump_problem(problem: Problem) -> str:
    """Deterministic JSON text of a problem (one robot or task per line)."""
    doc = problem_to_dict(problem)
    lines = [
        "{",
        f'  "format": {json.dumps(doc["format"])},',
        f'  "service_types": {doc["service_types"]},',
    ]
    if "generator" in doc:
        lines.append(f'  "generator": {json.dumps(doc["generator"], sort_keys=True)},')
    for key in ("robots", "tasks"):
        items = doc[key]
        lines.append(f'  "{key}": [')
        lines += [
            f"    {json.dumps(x)}{',' if k < len(items) - 1 else ''}" for k, x in enumerate(items)
        ]
        lines.append("  ]," if key == "robots" else "  ]")
    lines.append("}")
    return "\n".join(lines) + "\n"


def write_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` the way every coalform output is written.

    See :func:`coalform.output.write_output`: atomic for a regular file, through a symlink to
    its target, into a FIFO or standard stream directly, the umask respected; raises
    :class:`~coalform.output.OutputError` for a path that cannot be written.
    """
    from coalform.output import write_output

    write_output(path, text)


def save_problem(problem: Problem, path: str | os.PathLike[str]) -> None:
    """Save a problem as JSON (atomically)."""
    write_atomic(path, dump_problem(problem))


def load_problem(path: str | os.PathLike[str]) -> Problem:
    """Load and validate a problem file; every issue is reported with its JSON path.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from coalform.problem.generate import generate
    >>> with tempfile.TemporaryDirectory() as d:
    ...     f = pathlib.Path(d) / "p.json"
    ...     save_problem(generate(20, 10, 3, 2, seed=1), f)
    ...     load_problem(f)
    Problem(service_types=3, robots=20, tasks=2)
    """
    return problem_from_dict(read_json(path, what="problem file"), source=str(path))

"""Problem files: JSON of format ``coalform.problem/1``, validated completely on load.

Loading reports *every* problem found, each with its JSON path and reason, in one
:class:`~coalform.errors.InvalidProblemError`. Files are data only (``json``; no pickle, no
eval). Saving is atomic (write to a temporary file, then rename), so an existing file is never
left half-written, and deterministic (same problem, same bytes).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from coalform.errors import InvalidProblemError, Issue
from coalform.problem.model import Problem, Robot, Task

__all__ = [
    "FORMAT",
    "dump_problem",
    "load_problem",
    "problem_from_dict",
    "problem_to_dict",
    "save_problem",
    "write_atomic",
]

FORMAT = "coalform.problem/1"


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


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


def problem_from_dict(doc: Any, *, source: str | None = None) -> Problem:
    """Validate a decoded JSON document and build the problem (every issue is reported)."""
    issues: list[Issue] = []
    if not isinstance(doc, Mapping):
        raise InvalidProblemError([Issue("$", "the document must be a JSON object")], source=source)
    fmt = doc.get("format")
    if "format" not in doc:
        issues.append(Issue("format", f"missing; expected {FORMAT!r}"))
    elif fmt != FORMAT:
        issues.append(Issue("format", f"expected {FORMAT!r}, got {fmt!r}"))
    S = doc.get("service_types")
    if "service_types" not in doc:
        issues.append(Issue("service_types", "missing"))
        S = None
    elif not _is_int(S) or S < 1:
        issues.append(Issue("service_types", f"must be an integer >= 1, got {S!r}"))
        S = None

    robots: list[Robot] = []
    raw_robots = doc.get("robots")
    if "robots" not in doc:
        issues.append(Issue("robots", "missing"))
    elif not isinstance(raw_robots, list):
        issues.append(Issue("robots", "must be a list"))
    else:
        seen: dict[int, int] = {}
        for i, r in enumerate(raw_robots):
            path = f"robots[{i}]"
            if not isinstance(r, Mapping):
                issues.append(Issue(path, "must be an object"))
                continue
            rid = r.get("id")
            if "id" not in r:
                issues.append(Issue(f"{path}.id", "missing"))
            elif not _is_int(rid):
                issues.append(Issue(f"{path}.id", f"must be an integer, got {rid!r}"))
            elif rid in seen:
                issues.append(
                    Issue(f"{path}.id", f"duplicate robot id {rid} (also robots[{seen[rid]}])")
                )
            else:
                seen[rid] = i
            services = r.get("services")
            ok = True
            if "services" not in r:
                issues.append(Issue(f"{path}.services", "missing"))
                ok = False
            elif not isinstance(services, list) or not services:
                issues.append(
                    Issue(f"{path}.services", "must be a non-empty list of service types")
                )
                ok = False
            else:
                for k, s in enumerate(services):
                    if not _is_int(s):
                        issues.append(
                            Issue(f"{path}.services[{k}]", f"must be an integer, got {s!r}")
                        )
                        ok = False
                    elif S is not None and not 0 <= s < S:
                        issues.append(
                            Issue(
                                f"{path}.services[{k}]",
                                f"unknown service type {s} (service_types is {S})",
                            )
                        )
                        ok = False
                    elif services.index(s) != k:
                        issues.append(Issue(f"{path}.services[{k}]", f"service {s} listed twice"))
                        ok = False
            if ok and _is_int(rid):
                robots.append(Robot(rid, frozenset(services)))

    tasks: list[Task] = []
    raw_tasks = doc.get("tasks")
    if "tasks" not in doc:
        issues.append(Issue("tasks", "missing"))
    elif not isinstance(raw_tasks, list):
        issues.append(Issue("tasks", "must be a list"))
    else:
        seen = {}
        for j, t in enumerate(raw_tasks):
            path = f"tasks[{j}]"
            if not isinstance(t, Mapping):
                issues.append(Issue(path, "must be an object"))
                continue
            tid = t.get("id")
            if "id" not in t:
                issues.append(Issue(f"{path}.id", "missing"))
            elif not _is_int(tid):
                issues.append(Issue(f"{path}.id", f"must be an integer, got {tid!r}"))
            elif tid in seen:
                issues.append(
                    Issue(f"{path}.id", f"duplicate task id {tid} (also tasks[{seen[tid]}])")
                )
            else:
                seen[tid] = j
            u = t.get("utility")
            if "utility" not in t:
                issues.append(Issue(f"{path}.utility", "missing"))
            elif not _is_int(u):
                issues.append(Issue(f"{path}.utility", f"must be an integer, got {u!r}"))
            elif u < 1:
                issues.append(Issue(f"{path}.utility", f"must be >= 1, got {u}"))
            req = t.get("requirements")
            parsed: dict[int, int] = {}
            ok = True
            if "requirements" not in t:
                issues.append(Issue(f"{path}.requirements", "missing"))
                ok = False
            elif not isinstance(req, Mapping) or not req:
                issues.append(
                    Issue(f"{path}.requirements", 'must be a non-empty object {"service": count}')
                )
                ok = False
            else:
                for key, count in req.items():
                    kpath = f"{path}.requirements.{key}"
                    try:
                        s = int(key)
                        if str(s) != str(key).strip():
                            raise ValueError
                    except (TypeError, ValueError):
                        issues.append(Issue(kpath, f"service key {key!r} is not an integer"))
                        ok = False
                        continue
                    if S is not None and not 0 <= s < S:
                        issues.append(
                            Issue(kpath, f"unknown service type {s} (service_types is {S})")
                        )
                        ok = False
                    if s in parsed:
                        issues.append(Issue(kpath, f"service {s} listed twice"))
                        ok = False
                    if not _is_int(count):
                        issues.append(Issue(kpath, f"count must be an integer, got {count!r}"))
                        ok = False
                    elif count < 1:
                        issues.append(Issue(kpath, f"count must be >= 1, got {count}"))
                        ok = False
                    else:
                        parsed[s] = count
            if ok and _is_int(tid) and _is_int(u) and u >= 1:
                tasks.append(Task(tid, u, parsed))
    generator = doc.get("generator")
    if generator is not None and not isinstance(generator, Mapping):
        issues.append(Issue("generator", "must be an object when present"))
    if issues:
        raise InvalidProblemError(issues, source=source)
    try:
        return Problem(S, tuple(robots), tuple(tasks), dict(generator) if generator else None)
    except InvalidProblemError as exc:
        raise InvalidProblemError(exc.issues, source=source) from None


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
    """Write ``text`` to ``path`` atomically (temporary file in the same folder, then rename)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_problem(problem: Problem, path: str | os.PathLike[str]) -> None:
    """Save a problem as JSON (atomically)."""
    write_atomic(path, dump_problem(problem))


def load_problem(path: str | os.PathLike[str]) -> Problem:
    """Load and validate a problem file; every issue is reported with its JSON path."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InvalidProblemError([Issue("$", "file not found")], source=source) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidProblemError([Issue("$", f"cannot read: {exc}")], source=source) from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidProblemError(
            [Issue("$", f"not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}")],
            source=source,
        ) from None
    return problem_from_dict(doc, source=source)

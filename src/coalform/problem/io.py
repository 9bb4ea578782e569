"""Problem files: JSON of format ``coalform.problem/1``, validated completely on load.

Loading reports the problems found, each with its JSON path and reason, in one
:class:`~coalform.errors.InvalidProblemError`: every one of them, up to :data:`MAX_ISSUES`; past
that cap the report says how many more (or where checking stopped: a list stops being checked
once the cap is passed). Files are data only (JSON; no pickle, no eval), and no bigger than
``max_bytes`` (:data:`MAX_INPUT_BYTES` by default), refused before they are read whole. Saving is
atomic (write to a temporary file, then rename), so an existing file is never left half-written,
and deterministic (same problem, same bytes).

Speed: a well-formed file is decoded by orjson and validated column by column with numpy (every
rule of the diagnosing path, as array operations); any file the fast path does not accept in
full is decoded again by the standard library's strict decoder and validated entry by entry,
which finds and words every issue. Both paths accept exactly the same files. The ``.parquet``
suffix selects the columnar encoding of the same format (see :mod:`coalform.problem.columnar`).
"""

from __future__ import annotations

import json
import os
import re
import stat
import warnings
from collections.abc import Mapping
from itertools import chain
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np
import orjson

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
    "MAX_INPUT_BYTES",
    "MAX_ISSUES",
    "dump_problem",
    "load_problem",
    "problem_from_dict",
    "problem_to_dict",
    "read_bounded",
    "read_json",
    "save_problem",
    "write_atomic",
]

FORMAT = "coalform.problem/1"

MAX_INPUT_BYTES = 2 * 1024**3
"""Default input size limit (2 GiB): a 10-million-robot problem of 10 service types is 0.6 GB."""
MAX_ISSUES = 50
"""Issues listed one by one in a report; the rest are counted (or checking stops)."""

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


def read_bounded(
    path: str | os.PathLike[str], *, what: str = "file", max_bytes: int = MAX_INPUT_BYTES
) -> bytes:
    """The bytes of ``path``, refused beyond ``max_bytes`` before they are read whole.

    A regular file is measured first; a stream (a FIFO, ``/dev/stdin``, a device) is read in
    chunks and refused as soon as it passes the limit or shows a NUL byte (which no JSON text
    contains), so ``/dev/zero`` fails at once instead of filling the memory. Raises
    :class:`InvalidProblemError` with path ``$``.

    Examples
    --------
    >>> read_bounded("/dev/zero")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidProblemError: /dev/zero: 1 problem(s) found
      $: not JSON: a NUL byte at byte 0 (is this a device?)
    """
    source = str(path)

    def fail(reason: str) -> InvalidProblemError:
        return InvalidProblemError([Issue("$", reason)], source=source)

    def too_big(size: str) -> InvalidProblemError:
        return fail(
            f"larger than the input limit: {size} > {max_bytes} bytes "
            "(raise it with --max-input-bytes)"
        )

    try:
        with open(path, "rb") as fh:
            info = os.fstat(fh.fileno())
            if stat.S_ISDIR(info.st_mode):
                raise IsADirectoryError
            chunks: list[bytes] = []
            size = 0
            chunks_of_file = stat.S_ISREG(info.st_mode)  # a Parquet file holds NUL bytes
            if chunks_of_file:
                if info.st_size > max_bytes:
                    raise too_big(f"{info.st_size}")
                # never ask for more than the file holds: read(n) allocates n bytes up front
                data = fh.read(min(max_bytes, info.st_size) + 1)
                if len(data) > max_bytes:  # grew while being read
                    raise too_big(f"more than {max_bytes}")
                if len(data) <= info.st_size:
                    return data
                chunks, size = [data], len(data)  # it grew: read the rest as a stream
            while chunk := fh.read(min(1 << 20, max_bytes + 1 - size) or 1):
                if not chunks_of_file and (nul := chunk.find(b"\0")) >= 0:
                    raise fail(f"not JSON: a NUL byte at byte {size + nul} (is this a device?)")
                chunks.append(chunk)
                size += len(chunk)
                if size > max_bytes:
                    raise too_big(f"more than {max_bytes}")
            return b"".join(chunks)
    except FileNotFoundError:
        raise fail(f"{what} not found") from None
    except IsADirectoryError:
        raise fail(f"is a directory, not a {what.split()[-1]}") from None
    except PermissionError:
        raise fail("permission denied") from None
    except OSError as exc:
        raise fail(f"cannot read: {exc.strerror or exc}") from None


def read_json(
    path: str | os.PathLike[str], *, what: str = "file", max_bytes: int = MAX_INPUT_BYTES
) -> Any:
    """Read and decode a JSON file, strictly (duplicate keys are kept for the validators).

    Raises :class:`InvalidProblemError` with path ``$`` and a readable reason when the file is
    missing, a directory, unreadable, larger than ``max_bytes``, not UTF-8 or not JSON (``NaN``
    and ``Infinity`` included). Callers that load something other than a problem re-raise the
    issues as their own error.

    Examples
    --------
    >>> read_json("/nonexistent.json")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidProblemError: /nonexistent.json: 1 problem(s) found
      $: file not found
    """
    return _decode_strict(read_bounded(path, what=what, max_bytes=max_bytes), str(path))


def _decode_strict(data: bytes, source: str) -> Any:
    """The standard library's strict decoding, with every duplicate key remembered."""

    def fail(reason: str) -> InvalidProblemError:
        return InvalidProblemError([Issue("$", reason)], source=source)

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


def _ints(values: list[Any]) -> np.ndarray[Any, np.dtype[np.int64]] | None:
    """``values`` as int64 when every one is a (non-bool) int that fits, else None."""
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


_Columns = tuple[np.ndarray[Any, np.dtype[np.int64]], np.ndarray[Any, np.dtype[np.bool_]]]
"""A robot list's validated columns: ids and the capability matrix."""


def _robot_columns(
    rids: np.ndarray[Any, np.dtype[np.int64]],
    s_len: np.ndarray[Any, np.dtype[np.int64]],
    flat: np.ndarray[Any, np.dtype[np.int64]],
    S: int,
) -> _Columns | None:
    """Ids, service counts and the services of all robots in turn, checked as the diagnosing
    path checks them (ids in range and unique, services known and not repeated)."""
    n = len(rids)
    if s_len.min() < 1 or rids.min() < 0 or flat.min() < 0 or flat.max() >= S or not _unique(rids):
        return None
    capability = np.zeros((n, S), dtype=bool)
    capability[np.repeat(np.arange(n), s_len), flat] = True
    if not np.array_equal(np.count_nonzero(capability, axis=1), s_len):
        return None  # a service listed twice
    return rids, capability


def _fast_robots(raw: list[Any], S: int) -> _Columns | None:
    """:func:`_robot_columns` of a decoded robot list, or None where it is not plain."""
    if set(map(type, raw)) != {dict}:
        return None
    try:
        rids = _ints(list(map(itemgetter("id"), raw)))
        services = list(map(itemgetter("services"), raw))
    except KeyError:
        return None
    if rids is None or set(map(type, services)) != {list}:
        return None
    s_len = np.fromiter(map(len, services), np.int64, len(raw))
    flat = _ints(list(chain.from_iterable(services)))
    if flat is None or not len(flat):
        return None
    return _robot_columns(rids, s_len, flat, S)


_ROBOTS_OPEN = b'\n  "robots": [\n'
_ROBOTS_CLOSE = b"\n  ],\n"
_DIGITS = b"0123456789"
_TO_SPACES = bytes(c if c in _DIGITS else 32 for c in range(256))
_HEAD = b'    {"id": |'
_TAIL = b"]}"


def _scan_robots(block: bytes, S: int) -> _Columns | None:
    """The robots of a block of :func:`dump_problem` lines, read straight from the bytes.

    Only the exact layout the writer produces is accepted (``    {"id": 3, "services":
    [0, 2]}``, one per line, comma-separated, integers without sign or leading zeros, below
    10**18); anything else returns None and the general decoder takes the file. The text with
    its digits deleted must be exactly the layout's, and the digits, read as numbers, must be
    as many as the layout has places for (so no place is empty).
    """
    skeleton = block.translate(None, _DIGITS).replace(b', "services": [', b"|")
    lines = skeleton.count(b"\n") + 1
    if skeleton.replace(b", ", b"") != (_HEAD + _TAIL + b",\n") * (lines - 1) + _HEAD + _TAIL:
        return None
    spaced = block.translate(_TO_SPACES)
    if spaced.count(b" 0") != spaced.count(b" 0 ") + spaced.endswith(b" 0"):
        return None  # a leading zero
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        values = np.fromstring(spaced, dtype=np.int64, sep=" ")  # saturates at 2**63-1
    del spaced
    # Line i of the skeleton is _HEAD, then ", " per service after the first, then _TAIL.
    ends = np.flatnonzero(np.frombuffer(skeleton, dtype=np.uint8) == 10)
    widths = np.diff(np.concatenate(([-1], ends, [len(skeleton)]))) - 1
    widths[:-1] -= 1  # the comma after every line but the last
    per_line = (widths - len(_HEAD) - len(_TAIL)) // 2 + 2  # the id and the services
    if len(values) != int(per_line.sum()) or (len(values) and int(values.max()) >= 10**18):
        return None
    first = np.cumsum(per_line) - per_line
    is_id = np.zeros(len(values), dtype=bool)
    is_id[first] = True
    return _robot_columns(values[first], per_line - 1, values[~is_id], S)


def _scan_problem(data: bytes) -> Problem | None:
    """The problem of a file in :func:`dump_problem`'s layout, with its robots scanned from
    the bytes (:func:`_scan_robots`) and the rest decoded by orjson; None otherwise."""
    head = data.find(_ROBOTS_OPEN)
    if head < 0:
        return None
    start = head + len(_ROBOTS_OPEN)
    stop = data.find(_ROBOTS_CLOSE, start)
    if stop < 0:
        return None
    # The robots' place is marked with a string the file does not contain, so that the rest
    # is known to have put it at the top level's "robots" and nowhere else.
    sentinel = b'"\\u0000robots-' + os.urandom(8).hex().encode() + b'"'
    if data.find(sentinel) >= 0:
        return None
    rest = data[:head] + b'\n  "robots": ' + sentinel + data[stop + 4 :]
    try:
        doc = orjson.loads(rest)
    except orjson.JSONDecodeError:
        return None
    if type(doc) is not dict or doc.get("robots") != orjson.loads(sentinel):
        return None
    S = doc.get("service_types")
    if type(S) is not int or not 1 <= S <= MAX_SERVICE_TYPES:
        return None
    robots = _scan_robots(data[start:stop], S)
    if robots is None:
        return None
    problem = _fast_problem(doc, robots)
    if problem is None or _doc_colons(doc) != rest.count(b":"):
        return None
    return problem


def _fast_problem(doc: Any, robots: _Columns | None = None) -> Problem | None:
    """The problem, when ``doc`` is a well-formed problem of plain dicts and lists; else None.

    Every rule of the diagnosing path is checked, on columns: this either builds exactly the
    problem the diagnosing path would, or declines (None) and leaves the words to it. Documents
    decoded with duplicate-key tracking (``_Object``) always decline: only the caller knows
    whether an orjson document had duplicate keys (:func:`_colons` tells). ``robots``, when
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
        tids = _ints(list(map(itemgetter("id"), raw_tasks)))
        utils = _ints(list(map(itemgetter("utility"), raw_tasks)))
        reqs = list(map(itemgetter("requirements"), raw_tasks))
    except KeyError:
        return None
    if tids is None or utils is None or set(map(type, reqs)) != {dict}:
        return None
    r_len = np.fromiter(map(len, reqs), np.int64, m)
    if r_len.min() < 1:
        return None
    counts = _ints(list(chain.from_iterable(map(dict.values, reqs))))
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


def _colons(obj: Any) -> int | None:
    """The ``:`` that ``obj`` had in JSON text (one per key, plus those inside strings).

    Equal to the text's count exactly when no object repeated a key (a repeated key's colon,
    and everything in the value it lost, are gone from the decoded document). None for a value
    orjson decodes differently from the standard library (an integer beyond 64 bits, which it
    turns into a float), so that the caller falls back.
    """
    kind = type(obj)
    if kind is dict:
        total = len(obj)
        for key, value in obj.items():
            sub = _colons(value)
            if sub is None:
                return None
            total += key.count(":") + sub
        return total
    if kind is list:
        total = 0
        for value in obj:
            sub = _colons(value)
            if sub is None:
                return None
            total += sub
        return total
    if kind is str:
        return int(obj.count(":"))
    if kind is float and abs(obj) >= 2.0**63:
        return None
    return 0


def _doc_colons(doc: dict[str, Any]) -> int | None:
    """:func:`_colons` of a document :func:`_fast_problem` accepted, fast on its lists."""
    total = len(doc)
    for key, value in doc.items():
        total += key.count(":")
        if key in ("robots", "tasks") and type(value) is list:
            known = ("id", "services") if key == "robots" else ("id", "utility", "requirements")
            plain = len(known)
            total += sum(map(len, value))  # keys (validated: no colons in the known ones)
            if key == "tasks":
                total += sum(len(t["requirements"]) for t in value)
            for item in value:
                if len(item) > plain:  # extra fields: count them in full
                    for k, v in item.items():
                        if k in known:
                            continue
                        sub = _colons(v)
                        if sub is None:
                            return None
                        total += k.count(":") + sub
            continue
        sub = _colons(value)
        if sub is None:
            return None
        total += sub
    return total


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
    fast = _fast_problem(doc)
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


def dump_problem(problem: Problem) -> str:
    """Deterministic JSON text of a problem (one robot or task per line).

    Built from the problem's columns: robots with the same services share one suffix text,
    so a million robots cost one short f-string each.
    """
    lines = [
        "{",
        f'  "format": {json.dumps(FORMAT)},',
        f'  "service_types": {problem.service_types},',
    ]
    if problem.generator is not None:
        lines.append(f'  "generator": {json.dumps(dict(problem.generator), sort_keys=True)},')
    types, type_of, _ = problem.robot_types
    suffix = [f', "services": {json.dumps(np.flatnonzero(row).tolist())}}},' for row in types]
    lines.append('  "robots": [')
    lines += [
        f'    {{"id": {rid}{suffix[t]}'
        for rid, t in zip(problem.robot_ids.tolist(), type_of.tolist(), strict=True)
    ]
    lines[-1] = lines[-1][:-1]
    lines.append("  ],")
    req = problem.requirements
    rows, cols = np.nonzero(req)
    splits = np.cumsum(np.bincount(rows, minlength=req.shape[0]))[:-1].tolist()
    entries = [f'"{c}": {k}' for c, k in zip(cols.tolist(), req[rows, cols].tolist(), strict=True)]
    bounds = [0, *splits, len(entries)]
    lines.append('  "tasks": [')
    lines += [
        f'    {{"id": {tid}, "utility": {u}, "requirements": {{{", ".join(entries[a:b])}}}}},'
        for tid, u, a, b in zip(
            problem.task_ids.tolist(),
            problem.utilities.tolist(),
            bounds[:-1],
            bounds[1:],
            strict=True,
        )
    ]
    lines[-1] = lines[-1][:-1]
    lines.append("  ]")
    lines.append("}")
    return "\n".join(lines) + "\n"


def write_atomic(path: str | os.PathLike[str], text: str | bytes) -> None:
    """Write ``text`` (str as UTF-8, or bytes) to ``path`` the way every coalform output is
    written.

    See :func:`coalform.output.write_output`: atomic for a regular file, through a symlink to
    its target, into a FIFO or standard stream directly, the umask respected; raises
    :class:`~coalform.output.OutputError` for a path that cannot be written.
    """
    from coalform.output import write_output

    write_output(path, text)


def save_problem(problem: Problem, path: str | os.PathLike[str]) -> None:
    """Save a problem (atomically): JSON, or the columnar encoding for a ``.parquet`` path."""
    if _is_parquet(path):
        from coalform.problem.columnar import problem_to_parquet

        write_atomic(path, problem_to_parquet(problem))
    else:
        write_atomic(path, dump_problem(problem))


def _is_parquet(path: str | os.PathLike[str]) -> bool:
    return Path(path).suffix.lower() == ".parquet"


def problem_from_bytes(data: bytes, *, source: str | None = None) -> Problem:
    """Decode and validate the bytes of a JSON problem file (see :func:`load_problem`)."""
    scanned = _scan_problem(data)
    if scanned is not None:
        return scanned
    try:
        doc = orjson.loads(data)
    except orjson.JSONDecodeError:
        doc = None  # the strict decoder below words the reason
    if doc is not None:
        fast = _fast_problem(doc)
        if fast is not None and _doc_colons(doc) == data.count(b":"):
            return fast
        del doc, fast  # free the first decoding before the second
    return problem_from_dict(_decode_strict(data, source or "$"), source=source)


def load_problem(path: str | os.PathLike[str], *, max_bytes: int = MAX_INPUT_BYTES) -> Problem:
    """Load and validate a problem file; every issue is reported with its JSON path.

    A ``.parquet`` path is read as the columnar encoding, anything else as JSON. Files larger
    than ``max_bytes`` are refused before they are read.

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
    if _is_parquet(path):
        from coalform.problem.columnar import load_parquet_problem

        return load_parquet_problem(path, max_bytes=max_bytes)
    data = read_bounded(path, what="problem file", max_bytes=max_bytes)
    return problem_from_bytes(data, source=str(path))

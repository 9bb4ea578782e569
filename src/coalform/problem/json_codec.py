"""The JSON codec of ``coalform.problem/1``: deterministic text out, three decoders in.

:func:`dump_problem` writes one robot or task per line, the same problem giving the same text.
:func:`problem_from_json` reads a file's bytes the fastest way that is sure to give the
verdict of the strict one: a file in the writer's own layout has its robots read straight from
the bytes (numpy); any other is decoded by orjson and checked column by column
(:func:`~coalform.problem.format.fast_problem`); a file neither accepts in full is decoded again
by the standard library's strict decoder (:func:`decode_json`, which keeps every repeated key)
and checked entry by entry, which words every issue. orjson keeps the last of a repeated key
silently, so a fast verdict stands only when the document's colons (:func:`colon_count`) are
all the text's.
"""

from __future__ import annotations

import json
import os
import warnings
from typing import Any

import numpy as np
import orjson

from coalform.errors import InvalidProblemError, Issue
from coalform.problem.format import (
    FORMAT,
    RobotColumns,
    fast_problem,
    json_object,
    problem_from_dict,
    robot_columns,
)
from coalform.problem.model import MAX_SERVICE_TYPES, Problem

__all__ = ["colon_count", "decode_json", "dump_problem", "problem_from_json"]


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not valid JSON")


def decode_json(data: bytes, source: str) -> Any:
    """``data`` decoded by the standard library's strict decoder, every object a
    :class:`~coalform.problem.format.JsonObject` (its repeated keys remembered).

    Raises :class:`InvalidProblemError` (``source``, path ``$``) when ``data`` is not UTF-8,
    not JSON (``NaN`` and ``Infinity`` included) or nested too deeply; callers that decode
    something other than a problem re-raise the issues as their own error.

    Examples
    --------
    >>> decode_json(b'{"a": 1, "a": 2}', "f").duplicates
    ('a',)
    >>> decode_json(b"[NaN]", "f")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidProblemError: f: 1 problem(s) found
      $: not JSON this program accepts: NaN is not valid JSON
    """

    def fail(reason: str) -> InvalidProblemError:
        return InvalidProblemError([Issue("$", reason)], source=source)

    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise fail(f"not UTF-8 text (byte {exc.start})") from None
    try:
        return json.loads(text, object_pairs_hook=json_object, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise fail(f"not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise fail("not JSON this program accepts: nested too deeply") from None
    except ValueError as exc:  # NaN/Infinity, or an integer with too many digits
        raise fail(f"not JSON this program accepts: {exc}") from None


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


_ROBOTS_OPEN = b'\n  "robots": [\n'
_ROBOTS_CLOSE = b"\n  ],\n"
_DIGITS = b"0123456789"
_TO_SPACES = bytes(c if c in _DIGITS else 32 for c in range(256))
_LINE_HEAD = b'    {"id": , "services": ['  # with its digits deleted
_HEAD = b"|"
_TAIL = b"]}"
_TO_MARKS = bytes(35 if c in _DIGITS else 32 if c == 91 else c for c in range(256))


def _scan_robots(block: bytes, S: int) -> RobotColumns | None:
    """The robots of a block of :func:`dump_problem` lines, read straight from the bytes.

    Only the exact layout the writer produces is accepted (``    {"id": 3, "services":
    [0, 2]}``, one per line, comma-separated, integers without sign or leading zeros, below
    10**18); anything else returns None and the general decoder takes the file. With its
    digits deleted, every line must open with ``    {"id": , "services": [`` and the text must
    be the layout's once every ``, `` is deleted too; the runs of digits must be as many as the
    layout's places for numbers (``k + 2`` on a line of ``k`` separators: the id and the
    services), and each must open after a space or ``[`` and close before ``, `` or ``]``.
    Text outside the services then holds fewer such runs than separators, or nothing, so the
    count leaves no run outside a place and no place empty.
    """
    skeleton = block.translate(None, _DIGITS).replace(_LINE_HEAD, b"|")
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
    marked = block.translate(_TO_MARKS)  # one "#" per digit, "[" as a space
    if marked.count(b" #") != len(values):
        return None
    if marked.count(b"#, ") + marked.count(b"#]") != len(values):
        return None
    del marked
    first = np.cumsum(per_line) - per_line
    is_id = np.zeros(len(values), dtype=bool)
    is_id[first] = True
    return robot_columns(values[first], per_line - 1, values[~is_id], S)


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
    problem = fast_problem(doc, robots)
    if problem is None or _doc_colons(doc) != rest.count(b":"):
        return None
    return problem


def colon_count(obj: Any) -> int | None:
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
            sub = colon_count(value)
            if sub is None:
                return None
            total += key.count(":") + sub
        return total
    if kind is list:
        total = 0
        for value in obj:
            sub = colon_count(value)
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
    """:func:`colon_count` of a document :func:`fast_problem` accepted, fast on its lists."""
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
                        sub = colon_count(v)
                        if sub is None:
                            return None
                        total += k.count(":") + sub
            continue
        sub = colon_count(value)
        if sub is None:
            return None
        total += sub
    return total


def problem_from_json(data: bytes, *, source: str | None = None) -> Problem:
    """Decode and validate the bytes of a JSON problem file (the module docstring says how).

    Raises :class:`InvalidProblemError` naming ``source`` with every issue found, each with
    its JSON path and reason.

    Examples
    --------
    >>> from coalform.problem.generate import generate
    >>> problem_from_json(dump_problem(generate(20, 10, 3, 2, seed=1)).encode())
    Problem(service_types=3, robots=20, tasks=2)
    """
    scanned = _scan_problem(data)
    if scanned is not None:
        return scanned
    try:
        doc = orjson.loads(data)
    except orjson.JSONDecodeError:
        doc = None  # the strict decoder below words the reason
    if doc is not None:
        fast = fast_problem(doc)
        if fast is not None and _doc_colons(doc) == data.count(b":"):
            return fast
        del doc, fast  # free the first decoding before the second
    return problem_from_dict(decode_json(data, source or "$"), source=source)

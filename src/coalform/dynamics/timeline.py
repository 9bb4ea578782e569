"""Mission timelines: format ``coalform.timeline/1`` (JSON and Parquet), validated on load.

A timeline has a ``horizon`` (seconds) and a list of ``events`` in time order, each with a
``time`` (seconds, ``0 <= time <= horizon``) and a ``kind``:

* ``task-arrive`` with ``task``: a task object of the problem format;
* ``task-leave`` with ``task_id``;
* ``robot-fail`` with ``robot_id``;
* ``robot-join`` with ``robot``: a robot object of the problem format.

Validation reports every issue with its JSON path (``events[3].task_id: unknown task 17``) in
one :class:`~coalform.errors.InvalidProblemError`. Checked against the mission's problem, a
timeline must also make sense as a story: a task leaves only while present (so never twice),
a robot fails only while present, an arriving task or joining robot does not use the id of
one present, and an id once used by a task is never reused by a new task. A robot that failed
may join again under its own id (possibly with other services).

The Parquet encoding holds one row per event (``time``, ``kind``, ``id``: the task or robot
id, and ``payload``: the task or robot object as JSON text, empty for leave and fail events),
with ``format`` and ``horizon`` in the schema's metadata; it decodes to the same document and
passes the same validation.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from coalform.errors import InvalidProblemError, Issue
from coalform.problem.io import (
    FORMAT as PROBLEM_FORMAT,
)
from coalform.problem.io import (
    MAX_INPUT_BYTES,
    MAX_ISSUES,
    problem_from_dict,
    read_bounded,
)
from coalform.problem.model import Problem, Robot, Task

__all__ = [
    "EVENT_KINDS",
    "FORMAT",
    "Event",
    "Timeline",
    "dump_timeline",
    "load_timeline",
    "save_timeline",
    "timeline_from_dict",
    "timeline_to_dict",
]

FORMAT = "coalform.timeline/1"
EVENT_KINDS = ("task-arrive", "task-leave", "robot-fail", "robot-join")
"""The kinds of event, in the order of the format's documentation."""

Kind = Literal["task-arrive", "task-leave", "robot-fail", "robot-join"]


@dataclass(frozen=True, slots=True)
class Event:
    """One event of a timeline: at ``time`` seconds, of ``kind``.

    ``task`` is set for ``task-arrive``, ``robot`` for ``robot-join``; ``ident`` is the id of
    the task or robot the event concerns (for every kind).
    """

    time: float
    kind: Kind
    ident: int
    task: Task | None = None
    robot: Robot | None = None


@dataclass(frozen=True, slots=True)
class Timeline:
    """A validated mission timeline: a horizon and its events in time order.

    Examples
    --------
    >>> t = timeline_from_dict({"format": FORMAT, "horizon": 10.0, "events": [
    ...     {"time": 1.5, "kind": "task-leave", "task_id": 0}]})
    >>> t.horizon, t.events[0].kind, t.events[0].ident
    (10.0, 'task-leave', 0)
    """

    horizon: float
    events: tuple[Event, ...]


def _event_doc(e: Event) -> dict[str, Any]:
    doc: dict[str, Any] = {"time": e.time, "kind": e.kind}
    if e.kind == "task-arrive":
        assert e.task is not None
        doc["task"] = {
            "id": e.task.id,
            "utility": int(e.task.utility),
            "requirements": {str(s): int(c) for s, c in sorted(e.task.requirements.items())},
        }
    elif e.kind == "robot-join":
        assert e.robot is not None
        doc["robot"] = {"id": e.robot.id, "services": sorted(e.robot.services)}
    elif e.kind == "task-leave":
        doc["task_id"] = e.ident
    else:
        doc["robot_id"] = e.ident
    return doc


def timeline_to_dict(timeline: Timeline) -> dict[str, Any]:
    """The JSON-ready form of a timeline."""
    return {
        "format": FORMAT,
        "horizon": timeline.horizon,
        "events": [_event_doc(e) for e in timeline.events],
    }


def dump_timeline(timeline: Timeline) -> str:
    """The JSON text of a timeline: deterministic (same timeline, same bytes), one event a line."""
    doc = timeline_to_dict(timeline)
    lines = [json.dumps(e, separators=(", ", ": ")) for e in doc["events"]]
    body = ",\n    ".join(lines)
    events = f"[\n    {body}\n  ]" if lines else "[]"
    return (
        f'{{\n  "format": {json.dumps(FORMAT)},\n  "horizon": {json.dumps(doc["horizon"])},\n'
        f'  "events": {events}\n}}\n'
    )


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def _sub_issues(exc: InvalidProblemError, prefix: str, key: str, path: str) -> list[Issue]:
    """Issues of a one-task or one-robot problem document, moved to ``path`` in the timeline."""
    out = []
    for issue in exc.issues:
        head = f"{key}[0]"
        if issue.path == head or issue.path.startswith(head + "."):
            out.append(Issue(path + issue.path[len(head) :], issue.reason))
        elif issue.path.startswith(prefix):
            continue  # the placeholder of the other kind
        else:
            out.append(Issue(path, issue.reason))
    return out


def _parse_task(raw: Any, S: int, path: str, issues: list[Issue]) -> Task | None:
    doc = {
        "format": PROBLEM_FORMAT,
        "service_types": S,
        "robots": [{"id": 0, "services": [0]}],
        "tasks": [raw],
    }
    try:
        return problem_from_dict(doc).tasks[0]
    except InvalidProblemError as exc:
        issues += _sub_issues(exc, "robots", "tasks", path)
        return None


def _parse_robot(raw: Any, S: int, path: str, issues: list[Issue]) -> Robot | None:
    doc = {
        "format": PROBLEM_FORMAT,
        "service_types": S,
        "robots": [raw],
        "tasks": [{"id": 0, "utility": 1, "requirements": {"0": 1}}],
    }
    try:
        return problem_from_dict(doc).robots[0]
    except InvalidProblemError as exc:
        issues += _sub_issues(exc, "tasks", "robots", path)
        return None


def _ident(raw: Any) -> int | None:
    if isinstance(raw, bool) or not isinstance(raw, int) or not 0 <= raw <= 2**63 - 1:
        return None
    return raw


def timeline_from_dict(
    doc: Any, *, problem: Problem | None = None, source: str | None = None
) -> Timeline:
    """Validate a decoded timeline document (against ``problem`` when given) and build it.

    Without a problem, only the structure is checked (tasks and robots against 1000 service
    types, ids not against any mission). Raises :class:`InvalidProblemError` listing every
    issue with its path (up to :data:`~coalform.problem.io.MAX_ISSUES`).

    Examples
    --------
    >>> timeline_from_dict({"format": FORMAT, "horizon": 5, "events": [
    ...     {"time": 2, "kind": "task-leave", "task_id": 0},
    ...     {"time": 1, "kind": "task-leave", "task_id": 1}]})
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidProblemError: 1 problem(s) found
      events[1].time: events out of order: 1 is before the previous event's time 2
    """
    issues: list[Issue] = []
    if not isinstance(doc, Mapping):
        raise InvalidProblemError([Issue("$", "a timeline must be a JSON object")], source=source)
    known = {"format", "horizon", "events"}
    for key in doc:
        if key not in known:
            issues.append(Issue(str(key), "unknown field"))
    if doc.get("format") != FORMAT:
        issues.append(Issue("format", f"must be {FORMAT!r}, got {doc.get('format')!r}"))
    horizon = _number(doc.get("horizon"))
    if "horizon" not in doc:
        issues.append(Issue("horizon", "missing"))
    elif horizon is None or horizon <= 0:
        issues.append(
            Issue("horizon", f"must be a finite number of seconds > 0, got {doc['horizon']!r}")
        )
    raw_events = doc.get("events")
    if "events" not in doc:
        issues.append(Issue("events", "missing"))
        raw_events = []
    elif not isinstance(raw_events, list):
        issues.append(Issue("events", "must be a list of event objects"))
        raw_events = []
    S = problem.service_types if problem is not None else 1000
    present_tasks: set[int] = set() if problem is None else {int(t) for t in problem.task_ids}
    used_tasks = set(present_tasks)
    present_robots: set[int] = set() if problem is None else {int(r) for r in problem.robot_ids}
    left: dict[int, int] = {}
    failed: dict[int, int] = {}
    events: list[Event] = []
    previous: float | None = None
    for k, raw in enumerate(raw_events):
        if len(issues) > MAX_ISSUES:
            break
        path = f"events[{k}]"
        if not isinstance(raw, Mapping):
            issues.append(Issue(path, f"must be an object, got {raw!r}"))
            continue
        ok = True
        time = _number(raw.get("time"))
        if "time" not in raw:
            issues.append(Issue(f"{path}.time", "missing"))
            ok = False
        elif time is None or time < 0:
            issues.append(
                Issue(
                    f"{path}.time", f"must be a finite number of seconds >= 0, got {raw['time']!r}"
                )
            )
            ok = False
        else:
            if horizon is not None and time > horizon:
                issues.append(Issue(f"{path}.time", f"{time} is after the horizon {horizon}"))
                ok = False
            if previous is not None and time < previous:
                issues.append(
                    Issue(
                        f"{path}.time",
                        f"events out of order: {raw['time']} is before the previous event's"
                        f" time {previous:g}",
                    )
                )
                ok = False
            previous = time if previous is None else max(previous, time)
        kind = raw.get("kind")
        fields = {
            "task-arrive": "task",
            "task-leave": "task_id",
            "robot-fail": "robot_id",
            "robot-join": "robot",
        }
        if kind not in fields:
            issues.append(
                Issue(f"{path}.kind", f"must be one of {', '.join(EVENT_KINDS)}, got {kind!r}")
            )
            continue
        field = fields[kind]
        for key in raw:
            if key not in ("time", "kind", field):
                issues.append(Issue(f"{path}.{key}", f"unknown field for a {kind} event"))
        if field not in raw:
            issues.append(Issue(f"{path}.{field}", "missing"))
            continue
        fpath = f"{path}.{field}"
        task = robot = None
        ident: int | None
        if kind == "task-arrive":
            task = _parse_task(raw[field], S, fpath, issues)
            ident = None if task is None else task.id
            if ident is not None and ident in used_tasks and problem is not None:
                why = "is present" if ident in present_tasks else "was used by an earlier task"
                issues.append(Issue(f"{fpath}.id", f"task id {ident} {why}; ids are never reused"))
                ident = None
            if ident is not None:
                present_tasks.add(ident)
                used_tasks.add(ident)
        elif kind == "robot-join":
            robot = _parse_robot(raw[field], S, fpath, issues)
            ident = None if robot is None else robot.id
            if ident is not None and ident in present_robots:
                issues.append(Issue(f"{fpath}.id", f"robot {ident} is present already"))
                ident = None
            if ident is not None:
                present_robots.add(ident)
                failed.pop(ident, None)
        else:
            ident = _ident(raw[field])
            if ident is None:
                issues.append(Issue(fpath, f"must be an integer id >= 0, got {raw[field]!r}"))
            elif problem is not None and kind == "task-leave" and ident not in present_tasks:
                why = (
                    f"task {ident} left already (events[{left[ident]}])"
                    if ident in left
                    else f"unknown task {ident}"
                )
                issues.append(Issue(fpath, why))
                ident = None
            elif problem is not None and kind == "robot-fail" and ident not in present_robots:
                why = (
                    f"robot {ident} failed already (events[{failed[ident]}])"
                    if ident in failed
                    else f"unknown robot {ident}"
                )
                issues.append(Issue(fpath, why))
                ident = None
            elif kind == "task-leave":
                present_tasks.discard(ident)
                left[ident] = k
            else:
                present_robots.discard(ident)
                failed[ident] = k
        if ok and ident is not None and time is not None:
            events.append(Event(time, kind, ident, task, robot))
    if len(issues) > MAX_ISSUES:
        more = len(issues) - MAX_ISSUES
        raise InvalidProblemError(issues[:MAX_ISSUES], source=source, more=f"... and {more} more")
    if issues:
        raise InvalidProblemError(issues, source=source)
    assert horizon is not None
    return Timeline(horizon, tuple(events))


_PARQUET_MAGIC = b"PAR1"


def _parquet_doc(data: bytes, source: str) -> dict[str, Any]:
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(io.BytesIO(data))
    except (pa.ArrowException, OSError) as exc:
        raise InvalidProblemError([Issue("$", f"not Parquet: {exc}")], source=source) from None
    meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
    issues = []
    for col in ("time", "kind", "id", "payload"):
        if col not in table.column_names:
            issues.append(Issue(f"columns.{col}", "missing"))
    try:
        horizon = json.loads(meta.get("horizon", "null"))
    except ValueError:
        horizon = meta.get("horizon")
    if issues:
        raise InvalidProblemError(issues, source=source)
    events: list[Any] = []
    columns = {c: table.column(c).to_pylist() for c in ("time", "kind", "id", "payload")}
    for k in range(table.num_rows):
        kind = columns["kind"][k]
        event: dict[str, Any] = {"time": columns["time"][k], "kind": kind}
        payload = columns["payload"][k]
        if kind in ("task-arrive", "robot-join"):
            try:
                value = json.loads(payload) if payload else None
            except ValueError:
                value = payload
            event["task" if kind == "task-arrive" else "robot"] = value
        else:
            event["task_id" if kind == "task-leave" else "robot_id"] = columns["id"][k]
        events.append(event)
    return {"format": meta.get("format"), "horizon": horizon, "events": events}


def _decode_json(data: bytes, source: str) -> Any:
    """Strict JSON, except that ``NaN`` and ``Infinity`` decode (to be refused where they are,
    with their path, by the validation)."""

    def fail(reason: str) -> InvalidProblemError:
        return InvalidProblemError([Issue("$", reason)], source=source)

    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise fail(f"not UTF-8 text (byte {exc.start})") from None
    try:
        return json.loads(text, parse_constant=float)
    except json.JSONDecodeError as exc:
        raise fail(f"not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except (RecursionError, ValueError) as exc:
        raise fail(f"not JSON this program accepts: {exc}") from None


def timeline_from_bytes(
    data: bytes, *, problem: Problem | None = None, source: str | None = None
) -> Timeline:
    """Decode (JSON or Parquet, by content) and validate a timeline."""
    where = source or "<timeline>"
    if data[:4] == _PARQUET_MAGIC:
        doc = _parquet_doc(data, where)
    else:
        doc = _decode_json(data, where)
    return timeline_from_dict(doc, problem=problem, source=source)


def load_timeline(
    path: str | os.PathLike[str],
    *,
    problem: Problem | None = None,
    max_bytes: int = MAX_INPUT_BYTES,
) -> Timeline:
    """Read and validate a timeline file (JSON, or Parquet by its content).

    Raises :class:`InvalidProblemError` naming the file and every issue's path.
    """
    data = read_bounded(path, what="timeline file", max_bytes=max_bytes)
    return timeline_from_bytes(data, problem=problem, source=str(path))


def timeline_parquet(timeline: Timeline) -> bytes:
    """The Parquet encoding of a timeline (deterministic: same timeline, same bytes)."""
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    docs = [_event_doc(e) for e in timeline.events]
    payload = [
        json.dumps(d.get("task", d.get("robot")), separators=(",", ":"))
        if "task" in d or "robot" in d
        else ""
        for d in docs
    ]
    table = pa.table(
        {
            "time": pa.array([e.time for e in timeline.events], pa.float64()),
            "kind": pa.array([e.kind for e in timeline.events], pa.string()),
            "id": pa.array([e.ident for e in timeline.events], pa.int64()),
            "payload": pa.array(payload, pa.string()),
        }
    ).replace_schema_metadata({"format": FORMAT, "horizon": json.dumps(timeline.horizon)})
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue()


def save_timeline(timeline: Timeline, path: str | os.PathLike[str]) -> None:
    """Write a timeline atomically: Parquet for a ``.parquet`` path, JSON otherwise."""
    from coalform.output import write_output

    if str(path).lower().endswith(".parquet"):
        write_output(path, timeline_parquet(timeline))
    else:
        write_output(path, dump_timeline(timeline))


def events_of_kind(timeline: Timeline, kinds: Sequence[str]) -> int:
    """The number of events of the given kinds."""
    return sum(e.kind in kinds for e in timeline.events)

"""The immutable record of one run of one algorithm on one problem, flattening to a row.

``success`` follows the paper: a solution of non-zero utility found within the limits.
:data:`OUTCOME_COLUMNS` is the one definition of an outcome's row schema: :meth:`Outcome.to_row`
follows it, and the results table (:mod:`coalform.experiments.store`) takes its
:data:`RESULT_COLUMNS` from it.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from coalform.allocation import Allocation
from coalform.problem.model import FrozenMap, Problem

__all__ = [
    "IDENTITY_COLUMNS",
    "OUTCOME_COLUMNS",
    "OUTCOME_FIELDS",
    "RESULT_COLUMNS",
    "Outcome",
    "Status",
    "json_extras",
]


class Status(enum.StrEnum):
    """How a run ended."""

    OK = "ok"
    """Finished within the limits (utility may still be zero: see ``success``)."""
    TIMEOUT = "timeout"
    """The wall-clock limit was reached."""
    MEMORY = "memory"
    """The memory limit was reached."""
    NOT_APPLICABLE = "not_applicable"
    """The algorithm does not apply to this problem (e.g. GRAPE with several service types)."""
    NO_ASSIGNMENT = "no_assignment"
    """Finished, but no task was completed (zero utility)."""
    ERROR = "error"
    """The algorithm raised, crashed or returned an infeasible allocation."""


@dataclass(frozen=True, eq=False)
class Outcome:
    """One run's result. ``to_row()`` gives the flat dict stored by the experiment harness.

    ``runtime_s`` is the sequential simulation wall time (what the paper measured);
    ``critical_path_s`` estimates the time a collective computing in parallel would need.
    ``communication_bytes`` counts every transmission (each hop of a relayed message; a
    message between two agents on one robot once: the paper's count); ``radio_bytes`` is what
    went on the air (the same without the messages between agents on one robot).
    ``extras`` holds the algorithm-specific values of :attr:`RunResult.extras
    <coalform.algorithms.base.RunResult.extras>` (JSON-compatible: see :func:`json_extras`;
    documented per algorithm in its docstring).

    The network (:mod:`coalform.network`): ``channel``, ``failures``, ``mobility`` and
    ``radio`` are the run's specs; ``network_time_s`` the radio model's time;
    ``messages_lost`` the messages never delivered; ``failed_robots`` the ids of the robots
    down at the end (``robots_failed`` of them), which the allocation may not use;
    ``optimal_utility_survivors`` the optimum over the other robots (``optimal_survivors_proven``
    False when it is the MILP's bound; computed in ``optimal_survivors_s`` seconds, apart from
    ``runtime_s``), and ``percent_utility_survivors`` the utility against it. On the perfect
    network it equals ``optimal_utility``.
    """

    algorithm: str
    status: Status
    message: str = ""
    utility: float = 0.0
    optimal_utility: float | None = None
    optimal_proven: bool = True
    runtime_s: float = 0.0
    critical_path_s: float = 0.0
    communication_bytes: int = 0
    messages: int = 0
    transmissions: int = 0
    rounds: int = 0
    round_cap_hit: bool = False
    tasks_complete: int = 0
    robots: int = 0
    tasks: int = 0
    topology: str = "complete"
    seed: int | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    bytes_by_kind: Mapping[str, int] = field(default_factory=dict)
    extras: Mapping[str, Any] = field(default_factory=dict)
    allocation: Allocation | None = None
    network_time_s: float = 0.0
    messages_lost: int = 0
    failed_robots: tuple[int, ...] = ()
    optimal_utility_survivors: float | None = None
    optimal_survivors_proven: bool = True
    optimal_survivors_s: float = 0.0
    channel: str = "none"
    failures: str = "none"
    mobility: str = "none"
    radio: str = "latency=2ms,rate=250kbps"
    radio_bytes: int = 0
    error_type: str = ""
    """The class name of the exception an ``error`` run raised (``TopologyError``); empty for
    any other outcome, an infeasible allocation included. Not a column: the message starts
    with it."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", Status(self.status))
        object.__setattr__(self, "params", FrozenMap(self.params))
        object.__setattr__(self, "bytes_by_kind", FrozenMap(self.bytes_by_kind))
        object.__setattr__(self, "extras", FrozenMap(self.extras))
        object.__setattr__(self, "failed_robots", tuple(int(i) for i in self.failed_robots))

    @property
    def success(self) -> bool:
        """The paper's success: status ok and non-zero utility."""
        return self.status is Status.OK and self.utility > 0

    @property
    def percent_utility(self) -> float | None:
        """``100 * utility / optimal`` (None when the optimum is unknown or zero)."""
        if not self.optimal_utility:
            return None
        return 100.0 * self.utility / self.optimal_utility

    @property
    def robots_failed(self) -> int:
        """How many robots were down at the end of the run."""
        return len(self.failed_robots)

    @property
    def percent_utility_survivors(self) -> float | None:
        """``100 * utility / optimal_utility_survivors`` (None when unknown or zero)."""
        if not self.optimal_utility_survivors:
            return None
        return 100.0 * self.utility / self.optimal_utility_survivors

    @property
    def communication_mb(self) -> float:
        """Total communication in MB (10^6 bytes)."""
        return self.communication_bytes / 1e6

    def to_row(self, *, with_allocation: bool = False) -> dict[str, Any]:
        """A flat dict of scalars: the :data:`OUTCOME_FIELDS` (``extras`` as JSON text), then
        ``bytes_<kind>`` and ``param_<name>`` columns flattened from the two mappings.
        """
        row: dict[str, Any] = {name: self._column(name) for name in OUTCOME_FIELDS}
        for kind, value in sorted(self.bytes_by_kind.items()):
            row[f"bytes_{kind}"] = value
        for key, value in sorted(self.params.items()):
            row[f"param_{key}"] = value
        if with_allocation:
            row["allocation"] = self.allocation
        return row

    def to_record(self) -> dict[str, Any]:
        """The :data:`RESULT_COLUMNS` as the results table stores them (JSON columns as text)."""
        return {name: self._column(name) for name, _ in RESULT_COLUMNS}

    def _column(self, name: str) -> Any:
        if name == "status":
            return self.status.value
        if name == "percent_utility":
            pct = self.percent_utility
            return None if pct is None or math.isnan(pct) else pct
        if name == "bytes_by_kind":
            return json.dumps(dict(self.bytes_by_kind), sort_keys=True)
        if name == "extras":
            return json.dumps(dict(self.extras), sort_keys=True)
        if name == "failed_robots":
            return json.dumps(list(self.failed_robots))
        if name == "percent_utility_survivors":
            pct = self.percent_utility_survivors
            return None if pct is None or math.isnan(pct) else pct
        return getattr(self, name)

    def to_json(self, problem: Problem | None = None) -> dict[str, Any]:
        """The ``solve --json`` form: the row plus ``allocation`` as robot/task/service records.

        ``params`` and ``bytes_by_kind`` stay nested objects here. ``problem`` is needed to turn
        positions into ids; without it the allocation is ``None``.

        Examples
        --------
        >>> from coalform.problem import generate
        >>> from coalform.pipeline import solve
        >>> p = generate(10, 20, 2, 1, seed=0)
        >>> doc = solve(p, "optimal").to_json(p)
        >>> doc["status"], doc["success"], doc["percent_utility"], len(doc["allocation"])
        ('ok', True, 100.0, 10)
        >>> sorted(doc["allocation"][0])
        ['robot', 'service', 'task']
        """
        out = {k: v for k, v in self.to_row().items() if not k.startswith(("param_", "bytes_"))}
        out["params"] = {k: _finite(v) for k, v in self.params.items()}
        out["bytes_by_kind"] = dict(self.bytes_by_kind)
        out["extras"] = dict(self.extras)
        out["failed_robots"] = list(self.failed_robots)
        if self.allocation is not None and problem is not None:
            out["allocation"] = self.allocation.to_records(problem)
        else:
            out["allocation"] = None
        return out


def _finite(value: Any) -> Any:
    """Non-finite floats as strings ("inf"), since JSON has no infinity."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def json_extras(extras: Mapping[str, Any]) -> dict[str, Any]:
    """``extras`` as JSON-compatible values: dicts with string keys, lists, str, int, float,
    bool and None; tuples become lists, numpy scalars and arrays plain numbers and lists,
    dataclass instances (trace records) dicts of their fields, and non-finite floats the
    strings ``"inf"``, ``"-inf"``, ``"nan"`` (JSON has no infinity).

    Raises :class:`TypeError` naming the first value that has no JSON form.

    Examples
    --------
    >>> import numpy as np
    >>> json_extras({"n": np.int64(3), "trace": ({"price": float("inf")},)})
    {'n': 3, 'trace': [{'price': 'inf'}]}
    >>> json_extras({"f": print})
    Traceback (most recent call last):
    ...
    TypeError: extras['f']: <built-in function print> (builtin_function_or_method) has no JSON form
    """
    return {str(k): _plain(v, f"extras[{k!r}]") for k, v in extras.items()}


def _plain(value: Any, where: str) -> Any:
    import numpy as np

    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return _finite(float(value))
    if isinstance(value, np.ndarray):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value.tolist())]
    if isinstance(value, list | tuple):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
        return _plain(fields, where)
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str | int):
                raise TypeError(f"{where}: key {k!r} is not a string")
            out[str(k)] = _plain(v, f"{where}[{k!r}]")
        return out
    raise TypeError(f"{where}: {value!r} ({type(value).__name__}) has no JSON form")


IDENTITY_COLUMNS: tuple[tuple[str, str], ...] = (
    ("algorithm", "text"),
    ("robots", "int"),
    ("tasks", "int"),
    ("topology", "text"),
    ("seed", "int"),
    ("channel", "text"),
    ("failures", "text"),
    ("mobility", "text"),
    ("radio", "text"),
)
"""What was run (name, kind): the outcome's copy of its inputs (network specs in their
canonical form, ``none`` for the perfect network)."""

RESULT_COLUMNS: tuple[tuple[str, str], ...] = (
    ("status", "text"),
    ("success", "bool"),
    ("message", "text"),
    ("utility", "real"),
    ("optimal_utility", "real"),
    ("optimal_proven", "bool"),
    ("percent_utility", "real"),
    ("runtime_s", "real"),
    ("critical_path_s", "real"),
    ("network_time_s", "real"),
    ("communication_bytes", "int"),
    ("radio_bytes", "int"),
    ("messages", "int"),
    ("messages_lost", "int"),
    ("transmissions", "int"),
    ("rounds", "int"),
    ("round_cap_hit", "bool"),
    ("tasks_complete", "int"),
    ("robots_failed", "int"),
    ("failed_robots", "json"),
    ("optimal_utility_survivors", "real"),
    ("optimal_survivors_proven", "bool"),
    ("percent_utility_survivors", "real"),
    ("optimal_survivors_s", "real"),
    ("bytes_by_kind", "json"),
    ("extras", "json"),
)
"""What a run measured (name, kind; kinds ``text``, ``int``, ``real``, ``bool``, ``json``):
the columns the results table takes from each outcome (:meth:`Outcome.to_record`)."""

OUTCOME_COLUMNS: tuple[tuple[str, str], ...] = IDENTITY_COLUMNS + RESULT_COLUMNS
"""The whole row schema of an outcome (params come on top, flattened or as JSON)."""

OUTCOME_FIELDS: tuple[str, ...] = tuple(
    name for name, _ in OUTCOME_COLUMNS if name != "bytes_by_kind"
)
"""The fixed columns of :meth:`Outcome.to_row` (``param_*`` and ``bytes_*`` come on top)."""

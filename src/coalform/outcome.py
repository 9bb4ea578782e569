"""The immutable record of one run of one algorithm on one problem, flattening to a row.

``success`` follows the paper: a solution of non-zero utility found within the limits.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from coalform.allocation import Allocation
from coalform.problem.model import FrozenMap, Problem

__all__ = ["OUTCOME_FIELDS", "Outcome", "Status"]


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
    ``communication_bytes`` counts every transmission (each hop of a relayed message).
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

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", Status(self.status))
        object.__setattr__(self, "params", FrozenMap(self.params))
        object.__setattr__(self, "bytes_by_kind", FrozenMap(self.bytes_by_kind))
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
        """A flat dict of scalars (params and bytes by kind flattened with prefixes)."""
        pct = self.percent_utility
        row: dict[str, Any] = {
            "algorithm": self.algorithm,
            "success": self.success,
            "status": self.status.value,
            "message": self.message,
            "utility": self.utility,
            "optimal_utility": self.optimal_utility,
            "optimal_proven": self.optimal_proven,
            "percent_utility": None if pct is None or math.isnan(pct) else pct,
            "runtime_s": self.runtime_s,
            "critical_path_s": self.critical_path_s,
            "communication_bytes": self.communication_bytes,
            "messages": self.messages,
            "transmissions": self.transmissions,
            "rounds": self.rounds,
            "round_cap_hit": self.round_cap_hit,
            "tasks_complete": self.tasks_complete,
            "robots": self.robots,
            "tasks": self.tasks,
            "topology": self.topology,
            "seed": self.seed,
        }
        for kind, value in sorted(self.bytes_by_kind.items()):
            row[f"bytes_{kind}"] = value
        for key, value in sorted(self.params.items()):
            row[f"param_{key}"] = value
        if with_allocation:
            row["allocation"] = self.allocation
        return row

    def to_json(self, problem: Problem | None = None) -> dict[str, Any]:
        """The ``solve --json`` form: the row plus ``allocation`` as robot/task/service records.

        ``params`` and ``bytes_by_kind`` stay nested objects here. ``problem`` is needed to turn
        positions into ids; without it the allocation is ``None``.

        Examples
        --------
        >>> from coalform.problem import generate
        >>> from coalform.solve import solve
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


OUTCOME_FIELDS: tuple[str, ...] = tuple(Outcome("x", Status.OK).to_row().keys())
"""The fixed columns of :meth:`Outcome.to_row` (params and bytes-by-kind columns come on top)."""

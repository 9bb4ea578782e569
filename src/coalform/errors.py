"""The single exception tree of coalform.

Every error that coalform raises on purpose derives from :class:`CoalformError`, so a caller can
catch one type. Errors about input name the file (when there is one), the field and the reason.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

__all__ = [
    "AlgorithmError",
    "CoalformError",
    "ConformanceError",
    "DatabaseError",
    "InvalidAllocationError",
    "InvalidGridError",
    "InvalidParameterError",
    "InvalidProblemError",
    "Issue",
    "NotApplicableError",
    "TopologyError",
    "UnknownAlgorithmError",
]


class CoalformError(Exception):
    """Root of every error raised by coalform."""


@dataclass(frozen=True, slots=True)
class Issue:
    """One problem found in an input document: where (a JSON path) and why."""

    path: str
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


class _IssuesError(CoalformError):
    """An error that carries every issue found in one input, not just the first."""

    def __init__(
        self, issues: Sequence[Issue], *, source: str | None = None, more: str | None = None
    ) -> None:
        self.issues: tuple[Issue, ...] = tuple(issues)
        self.source = source
        self.more = more
        """When the report was capped: what was left out (``"... and 12 more"``), else None."""
        where = f"{source}: " if source else ""
        lines = "\n".join(f"  {issue}" for issue in self.issues)
        count = f"{len(self.issues)}" if more is None else f"more than {len(self.issues)}"
        tail = "" if more is None else f"\n  {more}"
        super().__init__(f"{where}{count} problem(s) found\n{lines}{tail}")


class InvalidProblemError(_IssuesError):
    """A problem (from a file, a dict or arrays) is malformed."""


class InvalidAllocationError(_IssuesError):
    """An allocation file or object is malformed (not: infeasible; see the checker)."""


class InvalidGridError(_IssuesError):
    """An experiment grid (TOML) is malformed."""


class DatabaseError(CoalformError):
    """A database file cannot be read (missing, not SQLite, unreadable, another schema)."""


class InvalidParameterError(CoalformError, ValueError):
    """An algorithm or generator parameter has a bad name or value.

    Raised by the declarative parameter checks (:mod:`coalform.algorithms.params`) with what
    they found, so that a caller can tell which parameter was refused without parsing the
    message: ``param`` (the field), ``value`` (as given), ``reason`` (``"must be >= 1, got
    0"``) and ``owner`` (the algorithm's registry name, or the parameters class when built
    directly); each is None when the error is not about one field. It is a ``ValueError``, as
    any refused value is in Python, and the CLI reports it with exit status 2.
    """

    def __init__(
        self,
        message: str,
        *,
        owner: str | None = None,
        param: str | None = None,
        value: object = None,
        reason: str | None = None,
    ) -> None:
        super().__init__(message)
        self.owner = owner
        self.param = param
        self.value = value
        self.reason = reason


class UnknownAlgorithmError(CoalformError, KeyError):
    """No algorithm is registered under the requested name."""

    def __str__(self) -> str:  # KeyError quotes its message; we want it plain
        return str(self.args[0]) if self.args else ""


class NotApplicableError(CoalformError):
    """The algorithm does not apply to this problem (e.g. GRAPE with several service types)."""


class TopologyError(CoalformError, ValueError):
    """A network topology is malformed or disconnected."""


class AlgorithmError(CoalformError):
    """An algorithm broke one of its own invariants (a bug, reported as status ``error``)."""


class ConformanceError(CoalformError, AssertionError):
    """An algorithm failed a conformance check of :mod:`coalform.testing`.

    Raised explicitly (never by ``assert``), so the checks hold under ``python -O``; it is also an
    ``AssertionError``, so any test runner reports it as a failure.
    """

"""Running the checks: :func:`check_algorithm`, the one public call, and its :class:`Report`.

:func:`run_check` runs one named check over the cases, recording each result instead of
raising; :func:`check_algorithm` runs the checks asked for and raises one
:class:`~coalform.errors.ConformanceError` listing every failure.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

from coalform.algorithms.base import Algorithm
from coalform.errors import ConformanceError
from coalform.problem.model import Problem
from coalform.testing.cases import CASES, Case, as_case
from coalform.testing.checks import (
    CHECKS,
    PER_ALGORITHM,
    PER_CASE,
    check_applies,
    check_not_applicable,
    check_spawned,
)
from coalform.testing.session import Session

__all__ = ["Report", "check_algorithm", "run_check"]

Result = tuple[str, str, str]


@dataclass(frozen=True)
class Report:
    """What :func:`check_algorithm` ran: ``(check, case, result)`` triples, ``result`` being
    ``"ok"``, ``"skipped: <reason>"`` or ``"failed: <reason>"``."""

    algorithm: str
    results: tuple[Result, ...]

    @property
    def failures(self) -> list[Result]:
        """The failed ``(check, case, result)`` triples."""
        return [r for r in self.results if r[2].startswith("failed")]

    def __str__(self) -> str:
        width = max((len(c) for c, _, _ in self.results), default=0)
        lines = [f"{self.algorithm}: {len(self.results)} check(s), {len(self.failures)} failed"]
        lines += [f"  {c:<{width}}  {case:<20}  {r}" for c, case, r in self.results]
        return "\n".join(lines)


def _attempt(results: list[Result], name: str, case: str, fn: Any, *args: Any) -> None:
    try:
        fn(*args)
    except ConformanceError as exc:
        results.append((name, case, f"failed: {exc}"))
    except Exception as exc:
        results.append((name, case, f"failed: raised {type(exc).__name__}: {exc}"))
    else:
        results.append((name, case, "ok"))


def run_check(session: Session, name: str, cases: Sequence[Case]) -> list[Result]:
    """Run the check ``name`` over ``cases`` and return its ``(check, case, result)`` triples.

    A check of the algorithm itself gives one triple with case ``"-"``; a per-case check one
    per case, ``skipped`` with the reason where the algorithm declares the case not
    applicable. A failure, or any exception a check raises, is recorded, not raised.

    Raises
    ------
    ValueError
        When ``name`` is not in :data:`~coalform.testing.CHECKS`.
    """
    if name not in CHECKS:
        raise ValueError(f"unknown check {name!r}; valid: {', '.join(CHECKS)}")
    results: list[Result] = []
    if name in PER_ALGORITHM:
        _attempt(results, name, "-", PER_ALGORITHM[name], session)
        return results
    if name == "applies":
        _attempt(results, name, "-", check_applies, session, cases)
        return results
    reasons = {c: session.not_applicable(c) for c in cases}
    applicable = [c for c in cases if reasons[c] is None]
    if name == "not-applicable":
        for c in cases:
            if reasons[c] is not None:
                _attempt(results, name, c.name, check_not_applicable, session, c)
        if len(applicable) == len(cases):
            results.append((name, "-", "skipped: applies to every case"))
    elif name == "spawned":
        if applicable:
            _attempt(results, name, "-", check_spawned, session, applicable)
        else:
            results.append((name, "-", "skipped: applies to no case"))
    else:
        for c in cases:
            if reasons[c] is not None:
                results.append((name, c.name, f"skipped: not applicable: {reasons[c]}"))
                continue
            _attempt(results, name, c.name, PER_CASE[name], session, c)
    return results


def check_algorithm(
    algorithm: str | type[Algorithm[Any]],
    *,
    problems: Sequence[Case | Problem] | None = None,
    params: Mapping[str, Any] | None = None,
    checks: Sequence[str] | None = None,
    plugins: Sequence[str] = (),
    spawn_executor: Executor | None = None,
    session: Session | None = None,
) -> Report:
    """Run the conformance checks on ``algorithm`` and raise if any fails.

    Parameters
    ----------
    algorithm
        A registered name (built-in, entry point, :func:`~coalform.algorithms.register` or a
        grid plugin) or an :class:`~coalform.algorithms.base.Algorithm` subclass.
    problems
        :class:`~coalform.testing.Case` objects or problems (run with seed 7 on the complete
        network); default :data:`~coalform.testing.CASES`. A case the algorithm declares not
        applicable is skipped by the per-case checks (it must apply to at least one).
    params
        Parameters by name, as ``--param`` takes them (default: the defaults).
    checks
        A subset of :data:`~coalform.testing.CHECKS` (default: all of them), run in that
        tuple's order.
    plugins
        Plugin modules or ``.py`` files to import first, as a grid's ``plugins`` (also in the
        spawned process).
    spawn_executor
        An executor whose workers are *spawned* processes, reused for the ``spawned`` check
        (default: the session's, else a fresh one-process pool shut down before returning).
    session
        A :class:`~coalform.testing.Session` of this algorithm whose kept runs the checks
        reuse (it then carries the parameters and plugins: pass neither). Default: a session
        for this call only.

    Returns
    -------
    Report
        Every ``(check, case, result)``, when none failed.

    Raises
    ------
    ConformanceError
        Listing every failed check with its case and reason.
    ValueError
        On an unknown check name, or ``session`` with ``params``/``plugins`` or for another
        algorithm.
    TypeError
        When ``algorithm`` is neither a registered name nor an ``Algorithm`` subclass.

    Examples
    --------
    >>> report = check_algorithm("optimal", checks=["params", "describe", "valid"])
    >>> report.failures, len(report.results)
    ([], 9)
    """
    wanted = list(CHECKS) if checks is None else list(checks)
    unknown = sorted(set(wanted) - set(CHECKS))
    if unknown:
        raise ValueError(f"unknown check(s) {unknown}; valid: {', '.join(CHECKS)}")
    if session is None:
        session = Session(algorithm, params=params, plugins=plugins, spawn_executor=spawn_executor)
    else:
        if params is not None or tuple(plugins):
            raise ValueError("pass params and plugins to the Session, not with session=")
        from coalform.algorithms.registry import get

        cls = get(algorithm) if isinstance(algorithm, str) else algorithm
        if cls is not session.algorithm:
            raise ValueError(f"session= is a session of {session.name}, not of {cls.name}")
    cases = [as_case(c, i) for i, c in enumerate(CASES if problems is None else problems)]
    results: list[Result] = []
    executor, session.spawn_executor = (
        session.spawn_executor,
        spawn_executor if spawn_executor is not None else session.spawn_executor,
    )
    try:
        for name in wanted:
            results += run_check(session, name, cases)
    finally:
        session.spawn_executor = executor
    report = Report(session.name, tuple(results))
    if report.failures:
        raise ConformanceError(str(report))
    return report

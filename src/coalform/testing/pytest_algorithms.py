"""A pytest base class for plugin authors: one test item per conformance check.

Subclass :class:`ConformanceTests` in a test module, name the algorithm, and pytest collects
``test_params``, ``test_describe``, ... ``test_spawned``: one item per entry of
:data:`~coalform.testing.CHECKS`, each run on every case, all sharing one
:class:`~coalform.testing.Session` per class (created before the class's first test, cleared
after its last)::

    from coalform.testing import ConformanceTests

    class TestGreedyClaim(ConformanceTests):
        algorithm = "greedy-claim"           # or the class itself
        params = {"order": "index"}          # optional, as --param takes them

Importing this module does not import pytest (a skip does); pytest finds the tests by their
names and runs the class's ``setup_class``/``teardown_class``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

from coalform.algorithms.base import Algorithm
from coalform.errors import ConformanceError
from coalform.problem.model import Problem
from coalform.testing.cases import CASES, Case, as_case
from coalform.testing.session import Session
from coalform.testing.suite import Report, run_check

__all__ = ["ConformanceTests"]


class ConformanceTests:
    """Base class of a pytest test class that runs every conformance check as its own test.

    Set ``algorithm`` (a registered name or an ``Algorithm`` subclass) and optionally
    ``params``, ``problems`` (cases or problems; default :data:`~coalform.testing.CASES`),
    ``plugins`` (imported first, as a grid's ``plugins``) and ``max_entries`` (runs the
    session keeps). A test fails with a :class:`~coalform.errors.ConformanceError` listing its
    failed cases, and is skipped, with the reasons, when the check skipped every case.
    """

    algorithm: ClassVar[str | type[Algorithm[Any]] | None] = None
    params: ClassVar[Mapping[str, Any] | None] = None
    problems: ClassVar[Sequence[Case | Problem] | None] = None
    plugins: ClassVar[Sequence[str]] = ()
    max_entries: ClassVar[int] = 16
    _conformance_session: ClassVar[Session | None] = None

    @classmethod
    def setup_class(cls) -> None:
        """Create the class's session (pytest calls it before the class's first test)."""
        cls._conformance_session = None
        cls.conformance_session()

    @classmethod
    def conformance_session(cls) -> Session:
        """The class's session, created on first use.

        Raises
        ------
        TypeError
            When the class does not set ``algorithm``.
        """
        if cls._conformance_session is None:
            if cls.algorithm is None:
                raise TypeError(f"{cls.__name__}: set the class attribute `algorithm`")
            cls._conformance_session = Session(
                cls.algorithm, params=cls.params, plugins=cls.plugins, max_entries=cls.max_entries
            )
        return cls._conformance_session

    @classmethod
    def teardown_class(cls) -> None:
        """Drop the session's runs (pytest calls it after the class's last test)."""
        if cls._conformance_session is not None:
            cls._conformance_session.clear()
            cls._conformance_session = None

    def run_conformance_check(self, name: str) -> list[tuple[str, str, str]]:
        """Run the check ``name`` on every case; raise if any case failed, skip if every case
        was skipped; return the ``(check, case, result)`` triples otherwise."""
        cls = type(self)
        session = cls.conformance_session()
        problems = CASES if cls.problems is None else cls.problems
        cases = [as_case(c, i) for i, c in enumerate(problems)]
        results = run_check(session, name, cases)
        report = Report(session.name, tuple(results))
        if report.failures:
            raise ConformanceError(str(report))
        if results and all(r.startswith("skipped") for _, _, r in results):
            import pytest

            pytest.skip("; ".join(f"{case}: {r}" for _, case, r in results))
        return results

    def test_params(self) -> None:
        """The ``params`` check."""
        self.run_conformance_check("params")

    def test_describe(self) -> None:
        """The ``describe`` check."""
        self.run_conformance_check("describe")

    def test_applies(self) -> None:
        """The ``applies`` check."""
        self.run_conformance_check("applies")

    def test_not_applicable(self) -> None:
        """The ``not-applicable`` check."""
        self.run_conformance_check("not-applicable")

    def test_valid(self) -> None:
        """The ``valid`` check."""
        self.run_conformance_check("valid")

    def test_messages(self) -> None:
        """The ``messages`` check."""
        self.run_conformance_check("messages")

    def test_untouched(self) -> None:
        """The ``untouched`` check."""
        self.run_conformance_check("untouched")

    def test_global_rng(self) -> None:
        """The ``global-rng`` check."""
        self.run_conformance_check("global-rng")

    def test_compute(self) -> None:
        """The ``compute`` check."""
        self.run_conformance_check("compute")

    def test_work_per_agent(self) -> None:
        """The ``work-per-agent`` check."""
        self.run_conformance_check("work-per-agent")

    def test_extras(self) -> None:
        """The ``extras`` check."""
        self.run_conformance_check("extras")

    def test_terminates(self) -> None:
        """The ``terminates`` check."""
        self.run_conformance_check("terminates")

    def test_max_rounds(self) -> None:
        """The ``max-rounds`` check."""
        self.run_conformance_check("max-rounds")

    def test_reproducible(self) -> None:
        """The ``reproducible`` check."""
        self.run_conformance_check("reproducible")

    def test_spawned(self) -> None:
        """The ``spawned`` check."""
        self.run_conformance_check("spawned")

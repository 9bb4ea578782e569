"""A conformance session: the algorithm under test and the runs its checks share.

Most checks read the same observed run of a case; a :class:`Session` runs it once and keeps
it, with the case's ``solve`` outcome and its applicability, in caches of bounded size that
belong to the session (dropped with it, or by :meth:`Session.clear`).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from typing import Any, Generic, TypeVar

from coalform.algorithms.base import Algorithm
from coalform.outcome import Outcome
from coalform.pipeline import solve
from coalform.testing.cases import Case
from coalform.testing.observe import ObservedRun, observe_run

__all__ = ["DEFAULT_MAX_ENTRIES", "Session"]

DEFAULT_MAX_ENTRIES = 16
"""Cases whose runs a session keeps by default (more than the 7 of :data:`CASES`)."""

_K = TypeVar("_K")
_V = TypeVar("_V")


class _Bounded(Generic[_K, _V]):
    """A mapping that keeps its ``size`` most recently used entries."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._data: OrderedDict[_K, _V] = OrderedDict()

    def get(self, key: _K, make: Callable[[], _V]) -> _V:
        if key in self._data:
            self._data.move_to_end(key)
            return self._data[key]
        value = make()
        self._data[key] = value
        if len(self._data) > self.size:
            self._data.popitem(last=False)
        return value

    def __len__(self) -> int:
        return len(self._data)

    def clear(self) -> None:
        self._data.clear()


class Session:
    """The algorithm under test, its parameters, and the runs its checks share.

    Parameters
    ----------
    algorithm
        A registered name (built-in, entry point, :func:`~coalform.algorithms.register` or a
        grid plugin) or an :class:`~coalform.algorithms.base.Algorithm` subclass.
    params
        Parameters by name, as ``--param`` takes them (default: the defaults).
    plugins
        Plugin modules or ``.py`` files to import first, as a grid's ``plugins`` (also in the
        spawned process of the ``spawned`` check).
    spawn_executor
        An executor whose workers are *spawned* processes, for the ``spawned`` check (default:
        a fresh one-process pool per check, shut down before it returns).
    max_entries
        How many cases' observed runs, ``solve`` outcomes and applicability verdicts are kept
        (least recently used dropped first); at least 1.

    Raises
    ------
    TypeError
        When ``algorithm`` is neither a registered name nor an ``Algorithm`` subclass.
    ValueError
        When ``max_entries`` is below 1.

    Examples
    --------
    >>> from coalform.testing import CASES, check_valid
    >>> with Session("optimal") as session:
    ...     check_valid(session, CASES[0])
    ...     session.cached_runs
    1
    """

    def __init__(
        self,
        algorithm: str | type[Algorithm[Any]],
        *,
        params: Mapping[str, Any] | None = None,
        plugins: Sequence[str] = (),
        spawn_executor: Executor | None = None,
        max_entries: int = DEFAULT_MAX_ENTRIES,
    ) -> None:
        from coalform.algorithms.registry import get, load_plugins

        if max_entries < 1:
            raise ValueError(f"max_entries must be at least 1, got {max_entries}")
        self.plugins: tuple[str, ...] = tuple(plugins)
        load_plugins(self.plugins)
        cls = get(algorithm) if isinstance(algorithm, str) else algorithm
        if not (isinstance(cls, type) and issubclass(cls, Algorithm)):
            raise TypeError(f"{algorithm!r} is neither a registered name nor an Algorithm subclass")
        self.algorithm: type[Algorithm[Any]] = cls
        self.params: Any = cls.parse_params(dict(params or {}))
        self.spawn_executor = spawn_executor
        self.max_entries = max_entries
        self._runs: _Bounded[Case, ObservedRun] = _Bounded(max_entries)
        self._solved: _Bounded[Case, Outcome] = _Bounded(max_entries)
        self._applies: _Bounded[Case, str | None] = _Bounded(max_entries)

    @property
    def name(self) -> str:
        """The algorithm's registry name."""
        return self.algorithm.name

    def make(self) -> Algorithm[Any]:
        """A new instance of the algorithm with the session's parameters."""
        return self.algorithm(self.params)

    def observed(self, case: Case) -> ObservedRun:
        """The observed run of ``case`` (run once, then kept)."""
        return self._runs.get(case, lambda: observe_run(self.make(), case))

    def solved(self, case: Case) -> Outcome:
        """The :func:`~coalform.pipeline.solve` outcome of ``case`` (solved once, then kept)."""
        return self._solved.get(case, lambda: self.solve(case))

    def solve(self, case: Case) -> Outcome:
        """A fresh :func:`~coalform.pipeline.solve` outcome of ``case`` (never kept)."""
        return solve(case.problem(), self.make(), seed=case.seed, topology=case.topology)

    def not_applicable(self, case: Case) -> str | None:
        """Why the algorithm does not apply to ``case`` (``None``: it applies)."""
        return self._applies.get(case, lambda: self.make().not_applicable(case.problem()))

    @property
    def cached_runs(self) -> int:
        """How many observed runs the session holds (at most ``max_entries``)."""
        return len(self._runs)

    def clear(self) -> None:
        """Drop every kept run, outcome and verdict."""
        self._runs.clear()
        self._solved.clear()
        self._applies.clear()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.clear()

    def __repr__(self) -> str:
        return f"Session({self.name!r}, params={self.params!r})"

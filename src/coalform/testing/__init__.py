"""The conformance suite every algorithm must pass, shipped for plugin authors.

One call checks an algorithm (a registered name or an :class:`~coalform.algorithms.base.Algorithm`
subclass) the way coalform's own test suite checks the built-in ones, as
``pettingzoo.test.api_test`` and ``optuna.testing`` do for their plugins::

    from coalform.testing import check_algorithm
    check_algorithm("my-algorithm")                     # registered (entry point, register())
    check_algorithm(MyAlgorithm)                        # or the class itself
    check_algorithm("mine", plugins=["my_algos.py"])    # registered by a grid plugin file

It raises :class:`~coalform.errors.ConformanceError` (a :class:`~coalform.errors.CoalformError`
and an ``AssertionError``) listing every check that failed, with the case and the reason, and
returns a :class:`Report` otherwise. The checks raise explicitly, never by ``assert``, so the suite
holds under ``python -O``. The checks (:data:`CHECKS`), one function each
(:mod:`coalform.testing.checks`: ``check_params``, ``check_valid``, ...):

``params``
    ``Params`` is a frozen dataclass; every field has a default and a ``metadata={"doc": ...}``
    line; its type is one ``--param`` parses; every value survives the string round trip
    ``--param name=value`` (for the defaults and for the parameters checked).
``describe``
    :meth:`~coalform.algorithms.base.Algorithm.describe` lists exactly the ``Params`` fields with
    their defaults and docs, and is JSON-serialisable; ``name``, ``summary`` and ``source``
    are set.
``applies``
    The algorithm applies to at least one case (a case it declares not applicable is skipped by
    the per-case checks, with its reason).
``not-applicable``
    Where it declares a case not applicable, :func:`~coalform.pipeline.solve` returns an
    unsuccessful ``not_applicable`` outcome carrying that reason.
``valid``
    The allocation passes the independent checker (:func:`coalform.allocation.check`).
``messages``
    The engine's totals agree with each other and with the wire-size model recomputed here from
    every counted batch.
``untouched``
    The input problem is unchanged (a deep fingerprint before and after).
``global-rng``
    The global generators (``random`` and ``numpy.random``) are left untouched: all randomness
    comes from the generator the algorithm is given.
``compute``
    Every agent kind that sends messages declares its computation with
    :meth:`Engine.compute <coalform.network.engine.Engine.compute>` (left out, the run's
    ``critical_path_s`` silently misses that kind's work; with no phase at all it is 0).
``work-per-agent``
    Work is declared per *acting agent*, never per unit the simulation shares (a belief, a
    message, a distinct state): see :func:`work_per_agent_violations` for the exact rule.
``extras``
    ``RunResult.extras`` is JSON-serialisable (:func:`coalform.outcome.json_extras`).
``terminates``
    It stops by its own rule (no round cap hit) within :data:`TIME_BUDGET_S`, within its own
    ``max_rounds`` (engine rounds), and :func:`~coalform.pipeline.solve` reports ``ok`` or
    ``no_assignment``.
``max-rounds``
    Where ``Params`` has ``max_rounds``: run with a cap below the rounds it needs, it stops
    within the cap, says ``round_cap_hit``, and still returns a valid allocation.
``reproducible``
    Two runs from one seed give identical outcome rows (timings aside) and allocations, and
    :func:`~coalform.pipeline.solve` agrees with a direct observed run.
``spawned``
    The same outcome in a freshly spawned process (the algorithm is re-imported there: from its
    module, or from the plugin file it came from).

Runs are observed through an :class:`~coalform.network.engine.Engine` subclass built by
:func:`coalform.pipeline.setup_run`, the same set-up :func:`~coalform.pipeline.solve` uses. A
:class:`Session` holds the algorithm under test and the runs its checks share, in caches of
bounded size that belong to it; :func:`check_algorithm` makes one per call unless given one.

For pytest, :class:`ConformanceTests` is a base class that gives one test item per check::

    class TestMyAlgorithm(ConformanceTests):
        algorithm = MyAlgorithm

The package: :mod:`~coalform.testing.cases` (the problems), :mod:`~coalform.testing.observe`
(the observed engine), :mod:`~coalform.testing.session`, :mod:`~coalform.testing.checks`,
:mod:`~coalform.testing.spawn` (the spawned process), :mod:`~coalform.testing.suite`
(:func:`check_algorithm`) and :mod:`~coalform.testing.pytest_algorithms`.
"""

from __future__ import annotations

from coalform.errors import ConformanceError
from coalform.testing.cases import CASES, TIMING_COLUMNS, Case, deep_fingerprint, outcome_key
from coalform.testing.checks import (
    CHECKS,
    TIME_BUDGET_S,
    check_applies,
    check_compute,
    check_describe,
    check_extras,
    check_global_rng,
    check_max_rounds,
    check_messages,
    check_not_applicable,
    check_params,
    check_reproducible,
    check_spawned,
    check_terminates,
    check_untouched,
    check_valid,
    check_work_per_agent,
)
from coalform.testing.observe import (
    ObservedEngine,
    ObservedRun,
    observe_run,
    work_per_agent_violations,
)
from coalform.testing.pytest_algorithms import ConformanceTests
from coalform.testing.session import Session
from coalform.testing.spawn import spawn_pool
from coalform.testing.suite import Report, check_algorithm, run_check

__all__ = [
    "CASES",
    "CHECKS",
    "TIME_BUDGET_S",
    "TIMING_COLUMNS",
    "Case",
    "ConformanceError",
    "ConformanceTests",
    "ObservedEngine",
    "ObservedRun",
    "Report",
    "Session",
    "check_algorithm",
    "check_applies",
    "check_compute",
    "check_describe",
    "check_extras",
    "check_global_rng",
    "check_max_rounds",
    "check_messages",
    "check_not_applicable",
    "check_params",
    "check_reproducible",
    "check_spawned",
    "check_terminates",
    "check_untouched",
    "check_valid",
    "check_work_per_agent",
    "deep_fingerprint",
    "observe_run",
    "outcome_key",
    "run_check",
    "spawn_pool",
    "work_per_agent_violations",
]

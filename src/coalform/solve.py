"""Run one algorithm on one problem: the pipeline problem -> algorithm (on the engine) ->
allocation -> independent checker -> :class:`~coalform.outcome.Outcome`.

:func:`solve` is the library entry point; with ``time_limit`` or ``memory_limit`` the algorithm
runs in a child process under OS-enforced limits (:mod:`coalform.limits`), and hitting a limit
gives an outcome with status ``timeout`` or ``memory`` instead of an exception.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Mapping
from typing import Any

import numpy as np

from coalform.algorithms.base import Algorithm, RunResult
from coalform.algorithms.registry import create
from coalform.allocation import check
from coalform.errors import CoalformError
from coalform.limits import run_limited
from coalform.network.engine import CommStats, Engine
from coalform.network.topology import Topology, parse_topology
from coalform.optimal import optimal
from coalform.outcome import Outcome, Status, json_extras
from coalform.problem.model import Problem
from coalform.seeding import run_generators

__all__ = ["optimal_utility", "setup_run", "solve"]

log = logging.getLogger(__name__)


def optimal_utility(problem: Problem, *, time_limit: float | None = 60.0) -> tuple[float, bool]:
    """``(value, proven)`` of the problem's optimum (max-flow, else MILP)."""
    sol = optimal(problem, time_limit=time_limit)
    return (sol.utility if sol.proven else sol.bound), sol.proven


def setup_run(
    problem: Problem,
    *,
    topology: str | Topology = "complete",
    seed: int | None = 0,
    engine_type: type[Engine] = Engine,
) -> tuple[Engine, np.random.Generator]:
    """The engine and the algorithm's generator of one run, exactly as :func:`solve` makes them.

    ``seed`` is split into independent streams (:func:`coalform.seeding.run_generators`): a
    random topology spec is drawn from the ``topology`` stream, the algorithm gets the
    ``algorithm`` stream. ``engine_type`` lets the conformance suite
    (:mod:`coalform.testing`) observe a run through an :class:`Engine` subclass.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> engine, rng = setup_run(generate(10, 50, 2, 1, seed=0), topology="ring", seed=3)
    >>> engine.topology.spec, engine.topology.n, float(rng.random()) == float(rng.random())
    ('ring', 10, False)
    """
    gens = run_generators(seed)
    topo = (
        topology
        if isinstance(topology, Topology)
        else parse_topology(topology, problem.n_robots, gens["topology"])
    )
    engine = engine_type(
        n_robots=problem.n_robots,
        n_tasks=problem.n_tasks,
        n_services=problem.service_types,
        topology=topo,
    )
    return engine, gens["algorithm"]


def _execute(
    problem: Problem, algorithm: Algorithm[Any], topology_spec: str | Topology, seed: int | None
) -> tuple[RunResult, CommStats, float, str]:
    engine, rng = setup_run(problem, topology=topology_spec, seed=seed)
    t0 = time.perf_counter()
    result = algorithm.run(problem, engine=engine, rng=rng)
    elapsed = time.perf_counter() - t0
    return result, engine.stats(), elapsed, engine.topology.spec


def solve(
    problem: Problem,
    algorithm: str | Algorithm[Any],
    *,
    params: Mapping[str, Any] | None = None,
    seed: int | None = 0,
    topology: str | Topology = "complete",
    time_limit: float | None = None,
    memory_limit: int | None = None,
    optimal_value: float | None = None,
    optimal_proven: bool = True,
) -> Outcome:
    """Run ``algorithm`` on ``problem`` and return its checked outcome.

    Parameters
    ----------
    problem
        The problem (left unchanged).
    algorithm
        A registered name (``"sda-m"``) or an :class:`Algorithm` instance.
    params
        Parameters by name when ``algorithm`` is a name (strings are converted).
    seed
        The run's seed; split into independent streams (algorithm, topology, ...).
    topology
        ``"complete"`` (default), ``"geometric:R"``, ``"grid"``, ``"ring"``,
        ``"small-world:K,P"`` or a :class:`Topology`.
    time_limit, memory_limit
        Wall-clock seconds and bytes; when either is given the run happens in a child process.
    optimal_value, optimal_proven
        The optimum when already known (else computed: max-flow, or MILP with a 60 s limit).

    Examples
    --------
    >>> from coalform.problem import generate
    >>> out = solve(generate(30, 10, 3, 1, seed=2), "optimal")
    >>> out.status.value, out.success, out.percent_utility
    ('ok', True, 100.0)
    """
    algo = algorithm if isinstance(algorithm, Algorithm) else create(algorithm, dict(params or {}))
    if optimal_value is None:
        optimal_value, optimal_proven = optimal_utility(problem)
    base: dict[str, Any] = {
        "algorithm": algo.name,
        "optimal_utility": optimal_value,
        "optimal_proven": optimal_proven,
        "robots": problem.n_robots,
        "tasks": problem.n_tasks,
        "topology": topology.spec if isinstance(topology, Topology) else topology,
        "seed": seed,
        "params": algo.param_dict(),
    }
    reason = algo.not_applicable(problem)
    if reason is not None:
        return Outcome(status=Status.NOT_APPLICABLE, message=reason, **base)
    algo.check_params(problem)  # InvalidParameterError before any work: bad input, not a row

    if time_limit is None and memory_limit is None:
        try:
            result, stats, elapsed, spec = _execute(problem, algo, topology, seed)
        except MemoryError:
            return Outcome(status=Status.MEMORY, message="out of memory (MemoryError)", **base)
        except CoalformError as exc:
            return Outcome(status=Status.ERROR, message=f"{type(exc).__name__}: {exc}", **base)
        except Exception as exc:  # an algorithm bug must become a row, not a crash
            log.debug("algorithm %s raised", algo.name, exc_info=True)
            tb = traceback.format_exc(limit=6)
            return Outcome(
                status=Status.ERROR, message=f"{type(exc).__name__}: {exc}\n{tb}", **base
            )
    else:
        limited = run_limited(
            _execute,
            problem,
            algo,
            topology,
            seed,
            time_limit=time_limit,
            memory_limit=memory_limit,
        )
        if limited.status != "ok":
            return Outcome(
                status=Status(limited.status),
                message=limited.message,
                runtime_s=limited.elapsed_s,
                **base,
            )
        result, stats, elapsed, spec = limited.value
    base["topology"] = spec
    if result.optimal_proven is not None:
        base["optimal_proven"] = bool(result.optimal_proven) and optimal_proven
    try:
        extras = json_extras(result.extras)
    except TypeError as exc:
        return Outcome(
            status=Status.ERROR,
            message=f"RunResult.extras is not JSON-serialisable: {exc}",
            allocation=result.allocation,
            **base,
        )

    checked = check(problem, result.allocation)
    counters: dict[str, Any] = {
        "runtime_s": elapsed,
        "critical_path_s": stats.critical_path_s,
        "communication_bytes": stats.bytes,
        "messages": stats.messages,
        "transmissions": stats.transmissions,
        "rounds": stats.rounds,
        "round_cap_hit": result.round_cap_hit,
        "bytes_by_kind": stats.bytes_by_kind,
        "extras": extras,
    }
    if not checked.feasible:
        why = "; ".join(checked.violations[:5])
        return Outcome(
            status=Status.ERROR,
            message=f"infeasible allocation: {why}",
            allocation=result.allocation,
            **counters,
            **base,
        )
    status = Status.OK if checked.utility > 0 else Status.NO_ASSIGNMENT
    message = result.message
    if status is Status.NO_ASSIGNMENT and not message:
        message = "no task was completed"
    return Outcome(
        status=status,
        message=message,
        utility=float(checked.utility),
        tasks_complete=checked.tasks_complete,
        allocation=result.allocation,
        **counters,
        **base,
    )

"""Run one algorithm on one problem: the pipeline problem -> algorithm (on the engine) ->
allocation -> independent checker -> :class:`~coalform.outcome.Outcome`.

:func:`solve` is the library entry point; it runs under one :class:`~coalform.scenario.Scenario`
(topology, network conditions, seeds, limits), given whole or built from its keywords. With a
time or memory limit the algorithm runs in a child process under OS-enforced limits
(:mod:`coalform.limits`), and hitting a limit gives an outcome with status ``timeout`` or
``memory`` instead of an exception. :func:`lossless_reference` is the one place the lossless
reference run of a crash window is made.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np

from coalform.algorithms.base import Algorithm, RunResult
from coalform.algorithms.registry import create
from coalform.allocation import check
from coalform.errors import CoalformError, InvalidParameterError
from coalform.limits import describe_exception, run_limited
from coalform.network.channel import ChannelSpec
from coalform.network.engine import CommStats, Engine
from coalform.network.failures import FailureSchedule, FailureSpec, default_window
from coalform.network.mobility import MobilitySpec
from coalform.network.model import Network
from coalform.network.radio import RadioSpec
from coalform.network.topology import Topology, parse_topology
from coalform.optimum.survivors import optimal_utility, optimal_utility_survivors
from coalform.outcome import Outcome, Status, json_extras
from coalform.problem.model import Problem
from coalform.scenario import NetworkSpecs, Scenario
from coalform.seeding import make_rng, network_generators, run_generators

__all__ = [
    "NetworkSpecs",
    "Reference",
    "Scenario",
    "lossless_reference",
    "optimal_utility",
    "optimal_utility_survivors",
    "setup_run",
    "solve",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Executed:
    result: RunResult
    stats: CommStats
    elapsed: float
    spec: str
    failed: np.ndarray


Reference: TypeAlias = "int | Outcome"
"""What a crash run knows of its lossless reference run: its rounds (an int), or its outcome
when it did not finish (an :class:`~coalform.outcome.Outcome`: hit a limit or failed)."""


def setup_run(
    problem: Problem,
    *,
    topology: str | Topology = "complete",
    seed: int | None = 0,
    engine_type: type[Engine] = Engine,
    specs: NetworkSpecs | None = None,
    network_seed: int | None = None,
    window: tuple[int, int] | None = None,
    scenario: Scenario | None = None,
) -> tuple[Engine, np.random.Generator]:
    """The engine and the algorithm's generator of one run, exactly as :func:`solve` makes them.

    ``seed`` is split into independent streams (:func:`coalform.seeding.run_generators`): a
    random topology spec is drawn from the ``topology`` stream, the algorithm gets the
    ``algorithm`` stream, the channel its ``channel`` stream. Failures and mobility are drawn
    from ``network_seed`` (default ``seed``; :func:`coalform.seeding.network_generators`), in
    the crash ``window`` when the failure spec has none. ``engine_type`` lets the conformance
    suite (:mod:`coalform.testing`) observe a run through an :class:`Engine` subclass.
    ``scenario`` gives the topology, specs and seeds at once (then leave those keywords out).

    Examples
    --------
    >>> from coalform.problem import generate
    >>> engine, rng = setup_run(generate(10, 50, 2, 1, seed=0), topology="ring", seed=3)
    >>> engine.topology.spec, engine.topology.n, float(rng.random()) == float(rng.random())
    ('ring', 10, False)
    """
    built = topology if isinstance(topology, Topology) else None
    if scenario is None:
        scenario = Scenario(
            topology=topology if isinstance(topology, str) else topology.spec,
            network=specs if specs is not None else NetworkSpecs(),
            seed=seed,
            network_seed=network_seed,
        )
    engine, rng, _, _ = _setup(problem, scenario, built, engine_type, window)
    return engine, rng


def _setup(
    problem: Problem,
    scenario: Scenario,
    built: Topology | None,
    engine_type: type[Engine],
    window: tuple[int, int] | None,
) -> tuple[Engine, np.random.Generator, Network | None, Topology]:
    """:func:`setup_run`, also returning the network (kept from the algorithm) and topology."""
    specs = scenario.network
    gens = run_generators(scenario.seed)
    if built is not None:
        topo = built
    else:
        draw = (
            gens["topology"] if scenario.topology_seed is None else make_rng(scenario.topology_seed)
        )
        topo = parse_topology(scenario.topology, problem.n_robots, draw)
    network = None
    if not specs.off:
        seed = scenario.seed if scenario.network_seed is None else scenario.network_seed
        ngens = network_generators(seed)
        schedule = (
            None
            if specs.failures.none
            else FailureSchedule.draw(
                specs.failures, problem.n_robots, ngens["failures"], window=window
            )
        )
        network = Network(
            topo,
            channel=specs.channel,
            failures=schedule,
            mobility=specs.mobility,
            channel_rng=gens["channel"],
            mobility_rng=ngens["mobility"],
        )
    engine = engine_type(
        n_robots=problem.n_robots,
        n_tasks=problem.n_tasks,
        n_services=problem.service_types,
        topology=topo,
        network=network,
        radio=specs.radio,
    )
    return engine, gens["algorithm"], network, topo


def _execute(
    problem: Problem,
    algorithm: Algorithm[Any],
    scenario: Scenario,
    built: Topology | None = None,
    window: tuple[int, int] | None = None,
) -> _Executed:
    algorithm.prepare()  # imports and one-time setup stay off the clock (done once a process)
    engine, rng, network, topo = _setup(problem, scenario, built, Engine, window)
    t0 = time.perf_counter()
    result = algorithm.run(problem, engine=engine, rng=rng)
    elapsed = time.perf_counter() - t0
    stats = engine.stats()
    failed = network.failed_robots(stats.rounds) if network is not None else np.zeros(0, np.int64)
    return _Executed(result, stats, elapsed, topo.spec, failed)


def solve(
    problem: Problem,
    algorithm: str | Algorithm[Any],
    *,
    params: Mapping[str, Any] | None = None,
    seed: int | None = 0,
    topology: str | Topology = "complete",
    channel: str | ChannelSpec | None = None,
    failures: str | FailureSpec | None = None,
    mobility: str | MobilitySpec | None = None,
    radio: str | RadioSpec | None = None,
    network_seed: int | None = None,
    lossless_rounds: int | Outcome | None = None,
    lossless_seed: int | None = None,
    survivors_time_limit: float | None = 60.0,
    time_limit: float | None = None,
    memory_limit: int | None = None,
    optimal_value: float | None = None,
    optimal_proven: bool = True,
    scenario: Scenario | None = None,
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
        The run's seed; split into independent streams (algorithm, topology, channel, ...).
    topology
        ``"complete"`` (default), ``"geometric:R"``, ``"grid"``, ``"ring"``,
        ``"small-world:K,P"`` or a :class:`Topology`.
    channel, failures, mobility, radio
        The network conditions (:mod:`coalform.network`): ``"loss=P,burst=L,delay=A-B,
        rate=BYTES"``, ``"crash=F,at=A-B,rejoin=T"``, ``"waypoint:V"`` (needs a geometric
        topology), ``"latency=2ms,rate=250kbps"``. Default: the perfect network, on which every
        result is exactly what it is without a network model. A bad spec raises
        :class:`InvalidParameterError` (a bad topology spec :class:`TopologyError`) before any
        work.
    network_seed
        Seed of the failure and mobility draws (default: ``seed``). Give every algorithm on one
        instance the same network seed for a paired comparison.
    lossless_rounds
        The rounds of this algorithm's lossless run, for the default crash window (the first
        half of them), or that run's outcome (its rounds when it finished; when it hit a limit
        or failed, this run reports that status with the message prefixed ``lossless reference
        run:``, as when the run is made here); when needed and not given, that run is made
        first (:func:`lossless_reference`: same problem, topology and radio, perfect network,
        seed ``lossless_seed``), and its cost is not part of ``runtime_s``.
    lossless_seed
        The seed of that lossless run (default: ``seed``). The experiment harness gives the
        run seed of the algorithm's lossless trial on the instance, so every loss and crash
        level of one algorithm, instance and topology shares one crash window.
    survivors_time_limit
        Seconds for the survivors' optimum's MILP (when max-flow does not settle it); past it
        the MILP's bound is given (``optimal_survivors_proven`` False).
    time_limit, memory_limit
        Wall-clock seconds and bytes; when either is given the run happens in a child process.
    optimal_value, optimal_proven
        The optimum when already known (else computed: max-flow, or MILP with a 60 s limit).
    scenario
        The topology, network conditions, seeds and limits as one
        :class:`~coalform.scenario.Scenario`, instead of the keywords ``seed``, ``topology``,
        ``channel``, ``failures``, ``mobility``, ``radio``, ``network_seed``, ``time_limit``
        and ``memory_limit`` (giving both is an :class:`InvalidParameterError`).

    Examples
    --------
    >>> from coalform.problem import generate
    >>> out = solve(generate(30, 10, 3, 1, seed=2), "optimal")
    >>> out.status.value, out.success, out.percent_utility
    ('ok', True, 100.0)
    >>> lossy = solve(generate(30, 10, 3, 1, seed=2), "service-flow", channel="loss=0.2")
    >>> lossy.messages_lost > 0
    True
    >>> same = solve(generate(30, 10, 3, 1, seed=2), "service-flow",
    ...              scenario=Scenario.parse(channel="loss=0.2"))
    >>> same.to_row() == lossy.to_row() | {"runtime_s": same.runtime_s,
    ...     "critical_path_s": same.critical_path_s}
    True
    """
    built = topology if isinstance(topology, Topology) else None
    if scenario is None:
        scenario = _keyword_scenario(
            topology, seed, channel, failures, mobility, radio, network_seed, time_limit,
            memory_limit,
        )  # fmt: skip
    elif not (
        seed == 0
        and isinstance(topology, str)
        and topology == "complete"
        and all(
            v is None
            for v in (channel, failures, mobility, radio, network_seed, time_limit, memory_limit)
        )
    ):
        raise InvalidParameterError(
            "solve: give the topology, network conditions, seeds and limits either as"
            " scenario= or as keywords, not both"
        )
    if isinstance(lossless_rounds, int) and lossless_rounds < 0:
        raise InvalidParameterError(f"lossless_rounds must be >= 0, got {lossless_rounds}")
    algo = algorithm if isinstance(algorithm, Algorithm) else create(algorithm, dict(params or {}))
    if optimal_value is None:
        optimal_value, optimal_proven = optimal_utility(problem)
    return _solve(
        problem,
        algo,
        scenario,
        built,
        lossless_rounds=lossless_rounds,
        lossless_seed=lossless_seed,
        survivors_time_limit=survivors_time_limit,
        optimal_value=optimal_value,
        optimal_proven=optimal_proven,
    )


def _keyword_scenario(
    topology: str | Topology,
    seed: int | None,
    channel: str | ChannelSpec | None,
    failures: str | FailureSpec | None,
    mobility: str | MobilitySpec | None,
    radio: str | RadioSpec | None,
    network_seed: int | None,
    time_limit: float | None,
    memory_limit: int | None,
) -> Scenario:
    """The scenario of :func:`solve`'s keywords (a built topology taken as it is)."""
    if not isinstance(topology, Topology):
        return Scenario.parse(
            topology=topology,
            seed=seed,
            network_seed=network_seed,
            time_limit=time_limit,
            memory_limit=memory_limit,
            channel=channel,
            failures=failures,
            mobility=mobility,
            radio=radio,
        )
    specs = NetworkSpecs.parse(channel=channel, failures=failures, mobility=mobility, radio=radio)
    if not specs.mobility.static and topology.positions is None:
        raise InvalidParameterError(
            f"mobility {specs.mobility} needs a geometric topology (geometric:R), got"
            f" {topology.spec!r}"
        )
    return Scenario(
        topology=topology.spec,
        network=specs,
        seed=seed,
        network_seed=network_seed,
        time_limit=time_limit,
        memory_limit=memory_limit,
    )


def lossless_reference(
    problem: Problem,
    algorithm: str | Algorithm[Any],
    scenario: Scenario,
    *,
    params: Mapping[str, Any] | None = None,
    seed: int | None = None,
    optimal_value: float | None = None,
    optimal_proven: bool = True,
    topology: Topology | None = None,
) -> Reference:
    """The lossless reference run of a crash run under ``scenario``: the same problem,
    algorithm, topology, radio and limits on the perfect network (:meth:`Scenario.lossless`),
    run seed ``seed`` (default: the scenario's). Its rounds when it finished (``ok``,
    ``no_assignment``, or any run that returned an allocation), else its outcome.
    ``topology`` is the built topology when the crash run was given one.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> crash = Scenario.parse(failures="crash=0.1")
    >>> lossless_reference(generate(20, 50, 2, 1, seed=1), "sda-m", crash) > 0
    True
    """
    algo = algorithm if isinstance(algorithm, Algorithm) else create(algorithm, dict(params or {}))
    if optimal_value is None:
        optimal_value, optimal_proven = optimal_utility(problem)
    out = _solve(
        problem,
        algo,
        scenario.lossless(seed),
        topology,
        lossless_rounds=None,
        lossless_seed=None,
        survivors_time_limit=None,
        optimal_value=optimal_value,
        optimal_proven=optimal_proven,
    )
    return _reference(out)


def _reference(out: Outcome) -> Reference:
    """A reference run's rounds when it finished, else its outcome."""
    finished = out.status in (Status.OK, Status.NO_ASSIGNMENT) or out.allocation is not None
    return out.rounds if finished else out


def _solve(
    problem: Problem,
    algo: Algorithm[Any],
    scenario: Scenario,
    built: Topology | None,
    *,
    lossless_rounds: Reference | None,
    lossless_seed: int | None,
    survivors_time_limit: float | None,
    optimal_value: float,
    optimal_proven: bool,
) -> Outcome:
    """:func:`solve` once its inputs are parsed."""
    specs = scenario.network
    base: dict[str, Any] = {
        "algorithm": algo.name,
        "optimal_utility": optimal_value,
        "optimal_proven": optimal_proven,
        "robots": problem.n_robots,
        "tasks": problem.n_tasks,
        "topology": built.spec if built is not None else scenario.topology,
        "seed": scenario.seed,
        "params": algo.param_dict(),
        **specs.to_columns(),
    }
    reason = algo.not_applicable(problem)
    if reason is None and not algo.distributed and not specs.failures.none:
        reason = (
            f"{algo.name} is a centralised oracle that exchanges no messages, so it cannot learn"
            f" which robots fail ({specs.failures}); the reference under failures is the"
            " survivors' optimum (optimal_utility_survivors), which every other algorithm's"
            " outcome reports"
        )
    if reason is not None:
        return Outcome(status=Status.NOT_APPLICABLE, message=reason, **base)
    algo.check_params(problem)  # InvalidParameterError before any work: bad input, not a row
    algo.prepare()  # here, not only in the limited child: a forked child then inherits it

    window = None
    if not specs.failures.none and specs.failures.at is None:
        if lossless_rounds is None:
            lossless_rounds = lossless_reference(
                problem,
                algo,
                scenario,
                seed=lossless_seed,
                optimal_value=optimal_value,
                optimal_proven=optimal_proven,
                topology=built,
            )
        if isinstance(lossless_rounds, Outcome):
            ref = _reference(lossless_rounds)
            if isinstance(ref, Outcome):
                return Outcome(
                    status=ref.status,
                    message=f"lossless reference run: {ref.message}",
                    runtime_s=ref.runtime_s,
                    error_type=ref.error_type,
                    **base,
                )
            lossless_rounds = ref
        window = default_window(lossless_rounds)
    executed = _run(problem, algo, scenario, built, window, base)
    if isinstance(executed, Outcome):
        return executed
    return _checked(problem, executed, base, optimal_value, optimal_proven, survivors_time_limit)


def _run(
    problem: Problem,
    algo: Algorithm[Any],
    scenario: Scenario,
    built: Topology | None,
    window: tuple[int, int] | None,
    base: dict[str, Any],
) -> _Executed | Outcome:
    """The algorithm's run, in this process or under the scenario's limits in a child; an
    outcome when it raised, crashed or hit a limit."""
    if not scenario.limited:
        try:
            return _execute(problem, algo, scenario, built, window)
        except MemoryError:
            return Outcome(status=Status.MEMORY, message="out of memory (MemoryError)", **base)
        except CoalformError as exc:
            name = type(exc).__name__
            return Outcome(status=Status.ERROR, message=f"{name}: {exc}", error_type=name, **base)
        except Exception as exc:  # an algorithm bug must become a row, not a crash
            log.debug("algorithm %s raised", algo.name, exc_info=True)
            return Outcome(
                status=Status.ERROR,
                message=describe_exception(exc),
                error_type=type(exc).__name__,
                **base,
            )
    limited = run_limited(
        _execute,
        problem,
        algo,
        scenario,
        built,
        window,
        time_limit=scenario.time_limit,
        memory_limit=scenario.memory_limit,
    )
    if limited.status != "ok":
        return Outcome(
            status=Status(limited.status),
            message=limited.message,
            runtime_s=limited.elapsed_s,
            error_type=limited.error_type,
            **base,
        )
    value: _Executed = limited.value
    return value


def _checked(
    problem: Problem,
    executed: _Executed,
    base: dict[str, Any],
    optimal_value: float,
    optimal_proven: bool,
    survivors_time_limit: float | None,
) -> Outcome:
    """The outcome of a run that returned: its allocation checked, its counters read."""
    result, stats = executed.result, executed.stats
    base["topology"] = executed.spec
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

    failed = executed.failed
    surv_value, surv_proven, surv_s = optimal_value, base["optimal_proven"], 0.0
    if len(failed):
        t0 = time.perf_counter()
        surv_value, surv_proven = optimal_utility_survivors(
            problem, failed, time_limit=survivors_time_limit
        )
        surv_s = time.perf_counter() - t0
    checked = check(problem, result.allocation, failed=problem.robot_ids[failed])
    counters: dict[str, Any] = {
        "runtime_s": executed.elapsed,
        "critical_path_s": stats.critical_path_s,
        "network_time_s": stats.network_time_s,
        "communication_bytes": stats.bytes,
        "radio_bytes": stats.radio_bytes,
        "messages": stats.messages,
        "messages_lost": stats.messages_lost,
        "transmissions": stats.transmissions,
        "rounds": stats.rounds,
        "round_cap_hit": result.round_cap_hit,
        "bytes_by_kind": stats.bytes_by_kind,
        "failed_robots": tuple(int(i) for i in problem.robot_ids[failed]),
        "optimal_utility_survivors": surv_value,
        "optimal_survivors_proven": surv_proven,
        "optimal_survivors_s": surv_s,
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

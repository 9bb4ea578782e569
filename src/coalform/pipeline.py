"""Run one algorithm on one problem: the pipeline problem -> algorithm (on the engine) ->
allocation -> independent checker -> :class:`~coalform.outcome.Outcome`.

:func:`solve` is the library entry point; with ``time_limit`` or ``memory_limit`` the algorithm
runs in a child process under OS-enforced limits (:mod:`coalform.limits`), and hitting a limit
gives an outcome with status ``timeout`` or ``memory`` instead of an exception.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coalform.algorithms.base import Algorithm, RunResult
from coalform.algorithms.registry import create
from coalform.allocation import check
from coalform.errors import CoalformError, InvalidParameterError
from coalform.limits import describe_exception, run_limited
from coalform.network.channel import ChannelSpec, parse_channel
from coalform.network.engine import CommStats, Engine
from coalform.network.failures import (
    FailureSchedule,
    FailureSpec,
    default_window,
    parse_failures,
)
from coalform.network.mobility import MobilitySpec, parse_mobility
from coalform.network.model import Network
from coalform.network.radio import RadioSpec, parse_radio
from coalform.network.topology import Topology, parse_topology
from coalform.optimum.survivors import optimal_utility, optimal_utility_survivors
from coalform.outcome import Outcome, Status, json_extras
from coalform.problem.model import Problem
from coalform.seeding import network_generators, run_generators

__all__ = [
    "NetworkSpecs",
    "optimal_utility",
    "optimal_utility_survivors",
    "setup_run",
    "solve",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NetworkSpecs:
    """The network conditions of a run, parsed (see :mod:`coalform.network`).

    ``off`` is True for the perfect network (no channel effect, no failures, no mobility):
    every message is then delivered at the end of the round it was posted in, and nothing fails
    or moves.
    """

    channel: ChannelSpec = field(default_factory=ChannelSpec)
    failures: FailureSpec = field(default_factory=FailureSpec)
    mobility: MobilitySpec = field(default_factory=MobilitySpec)
    radio: RadioSpec = field(default_factory=RadioSpec)

    @classmethod
    def parse(
        cls,
        *,
        channel: str | ChannelSpec | None = None,
        failures: str | FailureSpec | None = None,
        mobility: str | MobilitySpec | None = None,
        radio: str | RadioSpec | None = None,
    ) -> NetworkSpecs:
        """Parse the four specs (:class:`InvalidParameterError` naming the bad one)."""
        return cls(
            parse_channel(channel),
            parse_failures(failures),
            parse_mobility(mobility),
            parse_radio(radio),
        )

    @property
    def off(self) -> bool:
        """True on the perfect network."""
        return self.channel.perfect and self.failures.none and self.mobility.static


@dataclass(frozen=True)
class _Executed:
    result: RunResult
    stats: CommStats
    elapsed: float
    spec: str
    failed: np.ndarray


def setup_run(
    problem: Problem,
    *,
    topology: str | Topology = "complete",
    seed: int | None = 0,
    engine_type: type[Engine] = Engine,
    specs: NetworkSpecs | None = None,
    network_seed: int | None = None,
    window: tuple[int, int] | None = None,
) -> tuple[Engine, np.random.Generator]:
    """The engine and the algorithm's generator of one run, exactly as :func:`solve` makes them.

    ``seed`` is split into independent streams (:func:`coalform.seeding.run_generators`): a
    random topology spec is drawn from the ``topology`` stream, the algorithm gets the
    ``algorithm`` stream, the channel its ``channel`` stream. Failures and mobility are drawn
    from ``network_seed`` (default ``seed``; :func:`coalform.seeding.network_generators`), in
    the crash ``window`` when the failure spec has none. ``engine_type`` lets the conformance
    suite (:mod:`coalform.testing`) observe a run through an :class:`Engine` subclass.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> engine, rng = setup_run(generate(10, 50, 2, 1, seed=0), topology="ring", seed=3)
    >>> engine.topology.spec, engine.topology.n, float(rng.random()) == float(rng.random())
    ('ring', 10, False)
    """
    engine, rng, _, _ = _setup(problem, topology, seed, engine_type, specs, network_seed, window)
    return engine, rng


def _setup(
    problem: Problem,
    topology: str | Topology,
    seed: int | None,
    engine_type: type[Engine],
    specs: NetworkSpecs | None,
    network_seed: int | None,
    window: tuple[int, int] | None,
) -> tuple[Engine, np.random.Generator, Network | None, Topology]:
    """:func:`setup_run`, also returning the network (kept from the algorithm) and topology."""
    specs = specs if specs is not None else NetworkSpecs()
    gens = run_generators(seed)
    topo = (
        topology
        if isinstance(topology, Topology)
        else parse_topology(topology, problem.n_robots, gens["topology"])
    )
    network = None
    if not specs.off:
        ngens = network_generators(seed if network_seed is None else network_seed)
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
    topology_spec: str | Topology,
    seed: int | None,
    specs: NetworkSpecs | None = None,
    network_seed: int | None = None,
    window: tuple[int, int] | None = None,
) -> _Executed:
    algorithm.prepare()  # imports and one-time setup stay off the clock (done once a process)
    engine, rng, network, topo = _setup(
        problem, topology_spec, seed, Engine, specs, network_seed, window
    )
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
        result is exactly what it was before the network model existed. A bad spec raises
        :class:`InvalidParameterError` before any work.
    network_seed
        Seed of the failure and mobility draws (default: ``seed``). Give every algorithm on one
        instance the same network seed for a paired comparison.
    lossless_rounds
        The rounds of this algorithm's lossless run, for the default crash window (the first
        half of them), or that run's outcome (its rounds when it finished; when it hit a limit
        or failed, this run reports that status with the message prefixed ``lossless reference
        run:``, as when the run is made here); when needed and not given, that run is made
        first (same problem, topology and radio, perfect network, seed ``lossless_seed``), and
        its cost is not part of ``runtime_s``.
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

    Examples
    --------
    >>> from coalform.problem import generate
    >>> out = solve(generate(30, 10, 3, 1, seed=2), "optimal")
    >>> out.status.value, out.success, out.percent_utility
    ('ok', True, 100.0)
    >>> lossy = solve(generate(30, 10, 3, 1, seed=2), "service-flow", channel="loss=0.2")
    >>> lossy.messages_lost > 0
    True
    """
    specs = NetworkSpecs.parse(channel=channel, failures=failures, mobility=mobility, radio=radio)
    if not specs.mobility.static and not (
        topology.positions is not None
        if isinstance(topology, Topology)
        else topology.strip().lower().startswith("geometric:")
    ):
        raise InvalidParameterError(
            f"mobility {specs.mobility} needs a geometric topology (geometric:R), got"
            f" {topology if isinstance(topology, str) else topology.spec!r}"
        )
    if isinstance(lossless_rounds, int) and lossless_rounds < 0:
        raise InvalidParameterError(f"lossless_rounds must be >= 0, got {lossless_rounds}")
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
        "channel": str(specs.channel),
        "failures": str(specs.failures),
        "mobility": str(specs.mobility),
        "radio": str(specs.radio),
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

    def run(
        specs_now: NetworkSpecs, window: tuple[int, int] | None, seed_now: int | None
    ) -> _Executed | Outcome:
        if time_limit is None and memory_limit is None:
            try:
                return _execute(problem, algo, topology, seed_now, specs_now, network_seed, window)
            except MemoryError:
                return Outcome(status=Status.MEMORY, message="out of memory (MemoryError)", **base)
            except CoalformError as exc:
                return Outcome(status=Status.ERROR, message=f"{type(exc).__name__}: {exc}", **base)
            except Exception as exc:  # an algorithm bug must become a row, not a crash
                log.debug("algorithm %s raised", algo.name, exc_info=True)
                return Outcome(status=Status.ERROR, message=describe_exception(exc), **base)
        limited = run_limited(
            _execute,
            problem,
            algo,
            topology,
            seed_now,
            specs_now,
            network_seed,
            window,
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
        value: _Executed = limited.value
        return value

    window = None
    if not specs.failures.none and specs.failures.at is None:
        if isinstance(lossless_rounds, Outcome):
            ref = lossless_rounds
            if ref.status in (Status.OK, Status.NO_ASSIGNMENT) or ref.allocation is not None:
                lossless_rounds = ref.rounds
            else:
                why = f"lossless reference run: {ref.message}"
                return Outcome(status=ref.status, message=why, runtime_s=ref.runtime_s, **base)
        if lossless_rounds is None:
            reference = run(
                NetworkSpecs(radio=specs.radio),
                None,
                seed if lossless_seed is None else lossless_seed,
            )
            if isinstance(reference, Outcome):
                return dataclasses.replace(
                    reference, message=f"lossless reference run: {reference.message}"
                )
            lossless_rounds = reference.stats.rounds
        window = default_window(lossless_rounds)
    executed = run(specs, window, seed)
    if isinstance(executed, Outcome):
        return executed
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

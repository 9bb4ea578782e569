"""The mission runner: a timeline of events played against one algorithm, re-forming the
coalitions after every event, with the utility integrated over time and compared with the
integrated optimum.

Model (docs/guide/missions.md says why):

* a present task pays its utility per second while it is complete in the standing
  assignment; the optimum at time ``t`` is the static optimum of the state at ``t``, so the
  integrated optimum is exact: one :func:`coalform.optimum.optimal` per interval;
* at time 0 and after every event a *re-formation* runs on the current state (through the
  engine and the network model, exactly as :func:`coalform.solve` runs an algorithm)
  and lasts its ``network_time_s`` (rounds times the radio model's time per round); the
  robots keep their standing assignment meanwhile and adopt the new one at its end;
* events during a re-formation follow the ``during`` policy: ``queue`` (default) applies them
  to the state at once and runs one re-formation for all of them when the current one ends;
  ``restart`` abandons the current re-formation and starts one on the new state (its
  messages are counted whole: an upper bound on what it sent before it was abandoned);
* ``restart`` strategy: every re-formation runs the algorithm from scratch; ``warm``: through
  :meth:`Algorithm.warm_start <coalform.algorithms.base.Algorithm.warm_start>` from the
  agents' memory of the previous run; where the algorithm cannot (no warm start, or a
  deployment it handles only from scratch) it runs from scratch, and the event records
  ``strategy_used = "restart"``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.base import Algorithm, RunResult, WarmStart
from coalform.algorithms.registry import create
from coalform.allocation import Allocation, check
from coalform.dynamics.churn import churn, effective, min_churn
from coalform.dynamics.exact import flow_value, relaxed_min_churn, relaxed_selection
from coalform.dynamics.state import MissionState, Snapshot
from coalform.dynamics.timeline import Event, Timeline
from coalform.errors import InvalidParameterError
from coalform.network.engine import Engine
from coalform.optimum import optimal
from coalform.problem.model import Problem
from coalform.seeding import derive_seed

__all__ = ["MissionNetwork", "MissionResult", "churn_ratio", "run_mission"]

Strategy = Literal["warm", "restart"]
During = Literal["queue", "restart"]


@dataclass(frozen=True)
class MissionNetwork:
    """The network conditions every re-formation of a mission runs under (parsed once)."""

    topology: str = "complete"
    channel: str | None = None
    failures: str | None = None
    mobility: str | None = None
    radio: str | None = None


def network_engine(
    problem: Problem, network: MissionNetwork, seed: int
) -> tuple[Engine, np.random.Generator]:
    """The engine and generator of one re-formation: the single place where the mission's
    network conditions meet :func:`coalform.pipeline.setup_run` (the same path as ``solve``),
    as the run's :class:`~coalform.scenario.Scenario`."""
    from coalform.pipeline import setup_run

    return setup_run(problem, scenario=_scenario(network, seed))


def _scenario(network: MissionNetwork, seed: int = 0) -> Any:
    """The re-formation's :class:`~coalform.scenario.Scenario` (its one parser of the string
    forms checks the topology spec and that mobility has positions)."""
    from coalform.scenario import Scenario

    return Scenario.parse(
        topology=network.topology,
        seed=seed,
        channel=network.channel,
        failures=network.failures,
        mobility=network.mobility,
        radio=network.radio,
    )


def _check_network(network: MissionNetwork) -> None:
    specs = _scenario(network).network
    if not specs.failures.none and specs.failures.at is None:
        raise InvalidParameterError(
            f"failures {specs.failures}: a mission needs the crash window at=A-B (the robots"
            " that fail for the whole mission are the timeline's robot-fail events)"
        )


def churn_ratio(churn_: int, min_churn_: int) -> float:
    """Churn over minimum churn. When the minimum is 0 (nothing had to move), the ratio is
    ``churn + 1`` (add-one): 1 when nothing moved, and above 1 for every needless move, so a
    median over events still sees it.

    Examples
    --------
    >>> churn_ratio(3, 2), churn_ratio(0, 0), churn_ratio(2, 0)
    (1.5, 1.0, 3.0)
    """
    if min_churn_ > 0:
        return churn_ / min_churn_
    return float(churn_ + 1)


@dataclass
class _Run:
    """A re-formation in progress."""

    index: int
    start: float
    end: float
    snap: Snapshot
    result: RunResult
    record: dict[str, Any]


@dataclass(frozen=True)
class MissionResult:
    """A finished mission: the integrals, the per-event records and the final allocation.

    ``events`` has one record per timeline event (``time``, ``kind``, ``id``, and for the
    re-formation the event started: ``rounds``, ``network_time_s``, ``communication_bytes``,
    ``churn``, ``min_churn``, ``churn_ratio``, ``strategy_used``, ``valid``; an event queued
    into a later re-formation has ``queued_into``, the index of the event that started it).
    ``initial`` is the same record for the formation at time 0. ``series`` holds the
    utility and the optimum over time as breakpoints ``(time, utility, optimum)``.
    """

    algorithm: str
    strategy: str
    during: str
    horizon: float
    integrated_utility: float
    integrated_optimum: float
    availability: float
    initial: dict[str, Any]
    events: tuple[dict[str, Any], ...]
    series: tuple[tuple[float, int, int], ...]
    final_problem: Problem | None = field(repr=False)
    final_allocation: Allocation | None = field(repr=False)
    all_valid: bool = True

    @property
    def percent_integrated_utility(self) -> float:
        """The integrated utility as a percentage of the integrated optimum (100 when both 0)."""
        if self.integrated_optimum <= 0:
            return 100.0
        return 100.0 * self.integrated_utility / self.integrated_optimum

    def summary(self) -> dict[str, Any]:
        """The run's numbers (no per-event records), for the store and the report."""
        records = [self.initial, *self.events]
        ran = [r for r in records if "rounds" in r]
        ratios = [r["churn_ratio"] for r in self.events if "churn_ratio" in r]
        return {
            "algorithm": self.algorithm,
            "strategy": self.strategy,
            "during": self.during,
            "horizon": self.horizon,
            "integrated_utility": self.integrated_utility,
            "integrated_optimum": self.integrated_optimum,
            "percent_integrated_utility": self.percent_integrated_utility,
            "availability": self.availability,
            "event_count": len(self.events),
            "reformations": len(ran),
            "warm_reformations": sum(r.get("strategy_used") == "warm" for r in ran),
            "median_churn_ratio": float(np.median(ratios)) if ratios else None,
            "mean_event_bytes": float(np.mean([r["communication_bytes"] for r in ran[1:]]))
            if len(ran) > 1
            else None,
            "median_event_network_time_s": float(np.median([r["network_time_s"] for r in ran[1:]]))
            if len(ran) > 1
            else None,
            "all_valid": self.all_valid,
        }

    def to_json(self, form: str = "records") -> dict[str, Any]:
        """The JSON document of ``coalform mission --json``."""
        from coalform.allocation import allocation_document

        doc = self.summary()
        doc["initial"] = self.initial
        doc["events"] = list(self.events)
        doc["series"] = [list(p) for p in self.series]
        doc["final_allocation"] = (
            allocation_document(self.final_problem, self.final_allocation, form)  # type: ignore[arg-type]
            if self.final_problem is not None and self.final_allocation is not None
            else None
        )
        return doc


def _utility(snap: Snapshot, state: MissionState) -> int:
    if snap.problem is None:
        return 0
    alloc = state.standing(snap)
    task, _ = effective(snap.problem, alloc.task, alloc.service)
    done = np.unique(task[task >= 0])
    return int(np.asarray(snap.problem.utilities)[done].sum())


def _exact(problem: Problem, pairs: tuple[NDArray[np.int64], NDArray[np.int64]]) -> bool:
    """Whether the effective ``pairs`` staff every task they staff with exactly its robots."""
    task, service = pairs
    on = task >= 0
    got = np.zeros(problem.requirements.shape, dtype=np.int64)
    np.add.at(got, (task[on], service[on]), 1)
    staffed = got.any(axis=1)
    return bool((got[staffed] == problem.requirements[staffed]).all())


def _ids_only_in(
    these: NDArray[np.int64], those: NDArray[np.int64], ids: NDArray[np.int64]
) -> list[int]:
    """The ids (sorted) of the global indices in ``these`` and not in ``those``."""
    mask = np.zeros(len(ids), dtype=bool)
    mask[these] = True
    mask[those] = False
    return [int(i) for i in np.sort(ids[mask])]


def _min_churn(
    problem: Problem,
    task: NDArray[np.int64],
    service: NDArray[np.int64],
    optimum: int,
    *,
    upper: int | None,
) -> int:
    """:func:`~coalform.dynamics.churn.min_churn`, through the exact relaxation of
    :mod:`coalform.dynamics.exact` where it answers (the integer program otherwise)."""
    if optimum > 0 and upper != 0:
        fast = relaxed_min_churn(problem, task, service, optimum, upper=upper)
        if fast is not None:
            return fast
    return min_churn(problem, task, service, optimum, upper=upper)


class _Optimum:
    """The optimum of the current state, with the tasks of an optimal staffing kept in global
    indices, so that an event whose effect on the optimum one max-flow proves costs no
    program. Removing a robot or a task never raises the optimum, and adding a task raises it
    by at most that task's utility; so the optimum is unchanged when a task that leaves is not
    in the staffing or the staffing can still be staffed after a robot fails, and it grows by
    exactly the new task's utility when the staffing with that task can be staffed. A robot
    that joins changes nothing when every present task is staffed already. Every value is
    exact (the tests compare it with brute force and with a fresh optimum)."""

    def __init__(self) -> None:
        self.snap: Snapshot | None = None
        self.value = 0
        self.staffed = np.zeros(0, dtype=np.int64)  # global task indices, sorted

    def of(self, snap: Snapshot) -> int:
        """The optimum of ``snap``'s state (computed once per snapshot)."""
        if snap is not self.snap:
            self._solve(snap)
        return self.value

    def after(self, snap: Snapshot, kind: str, index: int) -> int:
        """The optimum of ``snap``, the state right after an event of ``kind`` on the robot
        or task of global ``index`` was applied to the state of the last call."""
        if self.snap is not None and snap.problem is not None:
            keep = False
            if kind == "task-leave":
                keep = not bool(np.isin(index, self.staffed))
            elif kind == "robot-fail":
                keep = self._staffable(snap, self.staffed)
            elif kind == "robot-join":
                keep = self.value == int(np.asarray(snap.problem.utilities).sum())
            else:
                grown = np.union1d(self.staffed, [index])
                if self._staffable(snap, grown):
                    j = int(np.searchsorted(snap.tasks, index))
                    self.value += int(np.asarray(snap.problem.utilities)[j])
                    self.staffed, keep = grown, True
            if keep:
                self.snap = snap
                return self.value
        self._solve(snap)
        return self.value

    @staticmethod
    def _staffable(snap: Snapshot, tasks: NDArray[np.int64]) -> bool:
        """Whether the present robots of ``snap`` can staff the (present) global ``tasks``."""
        assert snap.problem is not None
        req = np.asarray(snap.problem.requirements)[np.searchsorted(snap.tasks, tasks)]
        demand = req.sum(axis=0)
        types, _, counts = snap.problem.robot_types
        return flow_value(types, counts, demand) == int(demand.sum())

    def _solve(self, snap: Snapshot) -> None:
        self.snap = snap
        self.staffed = np.zeros(0, dtype=np.int64)
        if snap.problem is None:
            self.value = 0
            return
        fast = relaxed_selection(snap.problem)
        if fast is not None:
            self.value, chosen = fast
        else:
            sol = optimal(snap.problem)
            self.value = int(sol.utility)
            if not sol.proven:
                self.snap = None  # a bound only: nothing to reuse
                return
            chosen = np.zeros(snap.problem.n_tasks, dtype=bool)
            task = np.asarray(sol.allocation.task)
            chosen[task[task >= 0]] = True
        self.staffed = snap.tasks[chosen]


def run_mission(
    problem: Problem,
    timeline: Timeline,
    algorithm: str | Algorithm[Any],
    *,
    strategy: Strategy = "restart",
    params: dict[str, Any] | None = None,
    network: MissionNetwork | None = None,
    seed: int = 0,
    during: During = "queue",
    progress: Callable[[int, int], None] | None = None,
) -> MissionResult:
    """Play ``timeline`` on ``problem`` with ``algorithm`` re-forming after every event.

    Parameters
    ----------
    problem
        The mission at time 0 (left unchanged).
    timeline
        The events (validated against ``problem``: :func:`load_timeline` with ``problem``).
    algorithm
        A registered name or an instance.
    strategy
        ``restart`` (from scratch every time) or ``warm`` (resume where supported).
    network
        The network conditions of every re-formation (default: the perfect network).
    seed
        Re-formation ``k`` runs with seed ``derive_seed(seed, k)``.
    during
        ``queue`` or ``restart``: what an event during a re-formation does (module docstring).
    progress
        Called with ``(events done, events)`` after each event.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> from coalform.dynamics import generate_timeline
    >>> p = generate(40, 10, 3, 2, seed=1)
    >>> t = generate_timeline(p, arrival_rate=0.2, lifetime=20, horizon=30,
    ...                       rng=np.random.default_rng(0))
    >>> r = run_mission(p, t, "service-flow")
    >>> round(r.percent_integrated_utility) >= 90, r.all_valid
    (True, True)
    """
    if strategy not in ("warm", "restart"):
        raise InvalidParameterError(f"strategy: must be warm or restart, got {strategy!r}")
    if during not in ("queue", "restart"):
        raise InvalidParameterError(f"during: must be queue or restart, got {during!r}")
    network = network or MissionNetwork()
    _check_network(network)
    algo = algorithm if isinstance(algorithm, Algorithm) else create(algorithm, dict(params or {}))
    algo.prepare()
    state = MissionState(problem)
    optimum = _Optimum()
    runs = 0
    memory: Any = None
    memory_snap: Snapshot | None = None
    all_valid = True

    def start(at: float, index: int) -> _Run:
        nonlocal runs, all_valid
        snap = state.snapshot()
        record: dict[str, Any] = {}
        before = state.standing(snap) if snap.problem is not None else None
        runs += 1
        result: RunResult | None
        if snap.problem is None:
            result = RunResult(Allocation.empty(len(snap.robots)))
            record.update(rounds=0, network_time_s=0.0, communication_bytes=0)
            record.update(strategy_used=strategy, churn=0, min_churn=0, churn_ratio=1.0)
            record.update(utility=0, optimum=0, valid=True)  # no task or no robot: nothing to form
            return _Run(index, at, at, snap, result, record)
        reason = algo.not_applicable(snap.problem)
        if reason is not None:
            raise InvalidParameterError(
                f"{algo.name}: not applicable to the state at {at}: {reason}"
            )
        engine, rng = network_engine(snap.problem, network, derive_seed(seed, runs))
        result = None
        used = "restart"
        if strategy == "warm" and memory is not None and memory_snap is not None:
            warm = WarmStart(
                memory,
                arrived_tasks=_ids_only_in(snap.tasks, memory_snap.tasks, state.t_id),
                left_tasks=_ids_only_in(memory_snap.tasks, snap.tasks, state.t_id),
                joined_robots=_ids_only_in(snap.robots, memory_snap.robots, state.r_id),
                failed_robots=_ids_only_in(memory_snap.robots, snap.robots, state.r_id),
            )
            result = algo.warm_start(snap.problem, warm, engine=engine, rng=rng)
            used = "warm" if result is not None else "restart"
        if result is None:
            result = algo.run(snap.problem, engine=engine, rng=rng)
        stats = engine.stats()
        assert result is not None
        checked = check(snap.problem, result.allocation)
        all_valid = all_valid and checked.feasible
        opt = optimum.of(snap)
        assert before is not None
        after = effective(snap.problem, result.allocation.task, result.allocation.service)
        c = churn((before.task, before.service), after)
        reached = checked.feasible and checked.utility == opt and _exact(snap.problem, after)
        upper = c if reached else None  # the adopted staffing bounds the minimum from above
        mc = _min_churn(snap.problem, before.task, before.service, opt, upper=upper)
        record.update(
            rounds=int(stats.rounds),
            network_time_s=float(stats.network_time_s),
            communication_bytes=int(stats.bytes),
            strategy_used=used,
            churn=c,
            min_churn=mc,
            churn_ratio=churn_ratio(c, mc),
            utility=int(checked.utility),
            optimum=opt,
            valid=bool(checked.feasible),
        )
        return _Run(index, at, at + float(stats.network_time_s), snap, result, record)

    def adopt(run: _Run) -> None:
        nonlocal memory, memory_snap
        state.adopt(run.snap, run.result.allocation)
        if run.snap.problem is not None:  # an empty state ran nothing: the agents remember on
            memory, memory_snap = run.result.memory, run.snap

    events = timeline.events
    records: list[dict[str, Any]] = [
        {"time": e.time, "kind": e.kind, "id": e.ident} for e in events
    ]
    first_run = start(0.0, -1)
    initial = first_run.record
    current: _Run | None = first_run
    queued: list[int] = []
    t = 0.0
    snap = state.snapshot()
    u_now, opt_now = _utility(snap, state), optimum.of(snap)
    series: list[tuple[float, int, int]] = [(0.0, u_now, opt_now)]
    integral_u = integral_opt = at_opt = 0.0

    def advance(to: float) -> None:
        nonlocal t, integral_u, integral_opt, at_opt
        to = min(to, timeline.horizon)
        if to > t:
            dt = to - t
            integral_u += u_now * dt
            integral_opt += opt_now * dt
            if u_now >= opt_now:
                at_opt += dt
            t = to

    def measure(event: Event) -> None:
        nonlocal u_now, opt_now, snap
        snap = state.snapshot()
        u_now = _utility(snap, state)
        opt_now = optimum.after(snap, event.kind, state.index_of(event))
        series.append((t, u_now, opt_now))

    k = 0
    while True:
        next_time = events[k].time if k < len(events) else math.inf
        if current is not None and current.end <= next_time and current.end <= timeline.horizon:
            advance(current.end)
            adopt(current)
            u_now = _utility(snap, state)  # the state is unchanged: only the standing moved
            series.append((t, u_now, opt_now))
            current = None
            if queued:
                first = queued[0]
                for q in queued[1:]:
                    records[q]["queued_into"] = first
                queued = []
                current = start(t, first)
                records[first].update(current.record)
            continue
        if k >= len(events):
            break
        advance(next_time)
        state.apply(events[k])
        measure(events[k])
        if current is None:
            current = start(t, k)
            records[k].update(current.record)
        elif during == "queue":
            queued.append(k)
        else:
            (records[current.index] if current.index >= 0 else initial)["abandoned"] = True
            current = start(t, k)
            records[k].update(current.record)
        k += 1
        if progress is not None:
            progress(k, len(events))
    advance(timeline.horizon)
    final = state.snapshot()
    final_alloc = state.standing(final) if final.problem is not None else None
    final_problem = final.problem
    return MissionResult(
        algorithm=algo.name,
        strategy=strategy,
        during=during,
        horizon=timeline.horizon,
        integrated_utility=integral_u,
        integrated_optimum=integral_opt,
        availability=at_opt / timeline.horizon,
        initial=initial,
        events=tuple(records),
        series=tuple(series),
        final_problem=final_problem,
        final_allocation=final_alloc,
        all_valid=all_valid,
    )


def mission_records(result: MissionResult) -> Sequence[dict[str, Any]]:
    """Every re-formation record, the initial one first."""
    return [result.initial, *[r for r in result.events if "rounds" in r]]

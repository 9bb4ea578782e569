"""Drivers (docs/service-flow.md, "Drivers"): the order of the phases and the run's end, for
the lossless protocol and for the fault-tolerant one, and the algorithm itself. The
fault-tolerant protocol runs whenever ``recovery != none`` and the deployment is unreliable
(``not engine.reliable``); on the perfect deployment nothing can be lost, delayed or crash, so
every ``recovery`` runs the lossless protocol there."""

from __future__ import annotations

import numpy as np

from coalform.algorithms.base import Algorithm, RunResult, RunState, WarmStart
from coalform.algorithms.service_flow.finish import Finish
from coalform.algorithms.service_flow.params import (
    DROP_ROUNDS,
    FINISH_ROUNDS,
    PULSE_ROUNDS,
    READMIT_ROUNDS,
    ServiceFlowParams,
)
from coalform.algorithms.service_flow.repair import FaultTolerance
from coalform.algorithms.service_flow.warm import WarmPhases
from coalform.algorithms.service_flow.warm_lossy import WarmFaultTolerance
from coalform.allocation import UNASSIGNED
from coalform.network.engine import Engine, Inbox
from coalform.network.message import AgentKind
from coalform.problem.model import Problem

__all__ = ["ServiceFlow", "WarmFaultTolerantRun", "WarmRun", "fault_tolerant"]

_I64 = np.int64
_S, _T = AgentKind.SERVICE, AgentKind.TASK


def fault_tolerant(params: ServiceFlowParams, engine: Engine) -> bool:
    """Whether a run with ``params`` on ``engine`` uses the fault-tolerant protocol: asked for
    (``recovery != none``) and needed (the deployment is not the perfect one)."""
    return params.recovery != "none" and not engine.reliable


class LosslessRun(Finish):
    """The lossless protocol: every step is one round of the engine."""

    def run(self) -> RunResult:
        """The lossless driver: setup, flow pulses, drop and selection phases, finish."""
        eng, cap = self.engine, self.params.max_rounds
        self._setup()
        inbox = Inbox(eng.round, {})
        cap_hit = False
        trying = -1  # the dropped task being tried again, if any
        while True:
            self._absorb(inbox)
            if eng.round + PULSE_ROUNDS + FINISH_ROUNDS > cap:
                cap_hit = True
                break
            self._relabel_round()
            mode = self._mode()
            if mode == "push":
                inbox = self._push_round()
            elif mode == "drop" and trying >= 0:
                inbox = self._forced_drop(trying)
                trying = -1
            elif mode == "drop":
                if eng.round + DROP_ROUNDS + PULSE_ROUNDS + FINISH_ROUNDS > cap:
                    cap_hit = True
                    break
                if self.exact and not self.stale:
                    inbox = self._select_phase()
                else:
                    self.stale = False
                    inbox = self._drop_phase()
            else:
                if trying >= 0:
                    self.readmitted += 1
                trying = -1
                if not self.params.readmit or not self.greedy_phases:
                    break
                if eng.round + READMIT_ROUNDS + PULSE_ROUNDS + FINISH_ROUNDS > cap:
                    cap_hit = True
                    break
                trying, inbox = self._readmit_phase()
                if trying < 0:
                    break
        self._finish()
        task = self.r_task.copy()
        service = np.where(task >= 0, self.r_service, UNASSIGNED)
        return self._result(task, service, cap_hit)


class WarmRun(WarmPhases, LosslessRun):
    """The lossless driver over the warm start's phases (docs/service-flow.md, "Warm start")."""


class FaultTolerantRun(FaultTolerance):
    """The fault-tolerant protocol: every step is a reliable step of the layer."""

    def run(self) -> RunResult:
        """The fault-tolerant driver: the same phases over the reliable layer, plus failure
        detection, repair, re-hosting and epochs."""
        eng, cap = self.engine, self.params.max_rounds
        step_max = (self.net.spec.retries + 1) * self.params.rto + 2
        reserve = min(3 * step_max, cap // 2)  # kept for the finish (assign, roster, dismiss)
        self.net.deadline = cap - reserve
        self._place()
        self.placed = self.engine.host(_S, np.arange(self.S))
        self._setup()
        inbox = Inbox(eng.round, {})
        cap_hit = False
        trying = -1
        while True:
            self._absorb(inbox)
            inbox = Inbox(eng.round, {})
            if eng.round >= self.net.deadline:
                cap_hit = True
                break
            self._relabel_round()
            resumed = self._restart_needed()
            if resumed is not None:
                trying = -1
                inbox = resumed
                continue
            mode = self._mode()
            if mode == "push":
                inbox = self._push_round()
                continue
            if mode == "drop" and trying >= 0:
                inbox = self._forced_drop(trying)
                trying = -1
                continue
            if mode == "drop" and self.exact and not self.stale:
                if not self.full_status:  # the leader must be alive: a heartbeat first
                    self._relabel_round(full=True)
                    resumed = self._restart_needed()
                    if resumed is not None:
                        inbox = resumed
                        continue
                inbox = self._select_phase()
                continue
            if mode == "drop":
                self.stale = False
                inbox = self._drop_phase()
                continue
            if trying >= 0:
                self.readmitted += 1
            trying = -1
            if self.params.readmit and self.greedy_phases:
                trying, inbox = self._readmit_phase()
                if trying >= 0:
                    continue
            if not self.full_status:  # before staffing: a heartbeat from every service
                if self._settled():
                    break
                self._relabel_round(full=True)
                resumed = self._restart_needed()
                if resumed is not None:
                    inbox = resumed
                    continue
            stable, failed = self._staff()
            if stable:
                break
            if failed:  # a repair: a kept task may now be dropped, freeing robots, so every
                # dropped task is worth one more try (repairs are finite: robots are)
                self.s_tried[:] = False
                inbox = self._recall()
        if cap_hit:
            self.net.deadline = cap - 2 * reserve // 3
            self._staff()
        self.net.deadline = cap - reserve // 3
        task, service = self._roster(cap)
        return self._result(task, service, cap_hit)

    def _settled(self) -> bool:
        """Whether the staffing the services hold needs no message at all, so that no
        heartbeat is needed before it (never, from scratch: every robot is told its task)."""
        return False


class WarmFaultTolerantRun(WarmFaultTolerance, FaultTolerantRun):
    """The fault-tolerant driver over the warm start's phases (docs/service-flow.md, "On a
    lossy or faulty network")."""


class ServiceFlowRun(RunState[ServiceFlowParams]):
    """One run: the lossless or the fault-tolerant protocol (:func:`fault_tolerant`)."""

    def run(self) -> RunResult:
        variant: type[Finish] = (
            FaultTolerantRun if fault_tolerant(self.params, self.engine) else LosslessRun
        )
        return variant(self.problem, self.params, engine=self.engine, rng=self.rng).run()


class ServiceFlow(Algorithm[ServiceFlowParams]):
    """Distributed push-relabel among service agents; optimal on achievable missions.

    Guarantees: it always terminates (within ``max_rounds``, and by its own rule within the
    bound in ``docs/service-flow.md``); the allocation only ever staffs complete tasks; when
    every task can be staffed at once (the paper's missions) every task is complete, so the
    utility is optimal. Otherwise the service flow is maximal and the leader service selects
    the best set of tasks the registered robots can staff (``drop=exact``), or short services
    drop the tasks with the least utility per missing slot until the rest can all be staffed.

    ``RunResult.extras`` (hence ``Outcome.extras``): ``relabels`` (height increases, summed over
    services), ``pushed_registrations`` (registrations moved between services),
    ``released_robots`` (registrations a service gave up at height ``S``), ``dropped_tasks``
    (tasks left unstaffed), ``drop_phases``, ``readmit_attempts`` and ``readmitted_tasks``
    (dropped tasks tried again, and kept); with ``drop=exact`` also ``selections`` (the
    leader's selections) and ``selections_unproven`` (those not proven optimal in budget);
    when the fault-tolerant protocol ran also ``recovery``, ``transport`` (``custody`` or
    ``end-to-end``), ``resent_messages``, ``restarts`` (re-hostings of crashed service agents),
    ``service_hosts`` (the robots the service agents were placed on at deployment),
    ``robots_declared_failed`` and ``repaired_slots``.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> from coalform.pipeline import solve
    >>> out = solve(generate(60, 10, 5, 2, seed=1), "service-flow", seed=3)
    >>> out.status.value, out.percent_utility
    ('ok', 100.0)
    """

    name = "service-flow"
    summary = "push-relabel among service agents, then slot filling; optimal on achievable missions"
    source = "coalform"
    applies_to = "any services-model problem (optimal whenever all tasks can be staffed at once)"
    Params = ServiceFlowParams
    State = ServiceFlowRun
    supports_warm = True

    def warm_start(
        self, problem: Problem, warm: WarmStart, *, engine: Engine, rng: np.random.Generator
    ) -> RunResult | None:
        """Resume from the agents' state after their last run (docs/service-flow.md, "Warm
        start"): with ``drop=exact``, the lossless protocol on the perfect deployment and the
        fault-tolerant one elsewhere (with ``recover=partial``); ``None`` otherwise."""
        if warm.memory is None or self.params.drop != "exact":
            return None
        if fault_tolerant(self.params, engine):
            if self.params.recover != "partial":
                return None
            return WarmFaultTolerantRun(
                problem, self.params, engine=engine, rng=rng, warm=warm
            ).run()
        return WarmRun(problem, self.params, engine=engine, rng=rng, warm=warm).run()

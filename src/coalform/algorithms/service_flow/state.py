"""The state of one ``service-flow`` run (docs/service-flow.md, "Agents, state and knowledge"):
every agent's arrays, one set per agent kind, and the reliable layer its messages travel on."""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.base import RunState
from coalform.algorithms.service_flow.messages import ACK_PREFIX, MASK_BITS, catalogue
from coalform.algorithms.service_flow.params import ServiceFlowParams
from coalform.allocation import UNASSIGNED
from coalform.network.engine import Engine
from coalform.network.message import AgentKind
from coalform.network.reliable import ReliableTransport
from coalform.problem.model import Problem

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE


class ServiceFlowState(RunState[ServiceFlowParams]):
    """The state of every agent of one run, one set of arrays per agent kind.

    Robot arrays (``r_``) are indexed by robot, task arrays (``t_``) by task, service arrays
    (``s_``) by service; the service agents' registries (``s_member``, ``s_caps``) are indexed by
    robot, but entry ``i`` is only ever read or written by the service that holds robot ``i``'s
    registration. The demand records the service agents hold (``s_rec_*``, one per task asking a
    service) are indexed by record; record ``q`` belongs to service ``s_rec_svc[q]``.

    Every message goes through :attr:`net`, a
    :class:`~coalform.network.reliable.ReliableTransport`: a pass-through to the engine for
    the lossless protocol (one step, one round), the reliable step for the fault-tolerant one
    (:attr:`fault_tolerant`, set by the protocol variant's class).
    """

    fault_tolerant: ClassVar[bool] = False
    """The variant acknowledges, resends and repairs (its messages carry step numbers, its
    demands the tasks' utilities)."""

    def __init__(
        self,
        problem: Problem,
        params: ServiceFlowParams,
        *,
        engine: Engine,
        rng: np.random.Generator,
    ) -> None:
        super().__init__(problem, params, engine=engine, rng=rng)
        n, m, S = problem.n_robots, problem.n_tasks, problem.service_types
        self.n, self.m, self.S = n, m, S
        self.words = max(1, math.ceil(S / MASK_BITS))
        ft = self.fault_tolerant
        self.mt = catalogue(self.words, utility_in_demand=ft)
        self.net = ReliableTransport(
            engine,
            params.reliable_spec(),
            passthrough=not ft,
            ack_prefix=ACK_PREFIX,
            track=((_S, _S),),
            deadline=params.max_rounds,
        )
        self.full_status = False  # the last status exchange came from every service
        self.restarts = 0
        self.placed = np.zeros(0, dtype=_I64)  # the service agents' hosts at deployment
        self.repaired = 0
        self.r_heard_own = np.zeros((n, S), dtype=_I64)  # per robot: the open demands it heard
        self.s_conf = np.full(n, UNASSIGNED, dtype=_I64)  # robot -> task its service confirmed
        self.declared_failed = np.zeros(n, dtype=bool)  # robots some service found silent
        # robots: own services (local knowledge), what they hear and what they are told
        self.r_caps = np.asarray(problem.capability)
        self.r_heard = np.zeros(S, dtype=_I64)  # open broadcasts: identical at every robot
        self.r_service = np.full(n, UNASSIGNED, dtype=_I64)
        self.r_task = np.full(n, UNASSIGNED, dtype=_I64)
        # task agents: own requirements and utility (local knowledge), state
        self.t_req = np.asarray(problem.requirements)
        self.t_util = np.asarray(problem.utilities, dtype=float)
        self.t_dropped = np.zeros(m, dtype=bool)
        self.t_got = np.zeros((m, S), dtype=_I64)
        self.t_roster = np.full(n, UNASSIGNED, dtype=_I64)  # robot -> task whose roster has it
        # service agents: demand records received (one per task asking), heights, registries
        self.s_rec_task = np.zeros(0, dtype=_I64)
        self.s_rec_svc = np.zeros(0, dtype=_I64)
        self.s_rec_count = np.zeros(0, dtype=_I64)
        self.s_rec_live = np.zeros(0, dtype=bool)
        self.s_rec_util = np.zeros(0)  # utilities learnt from bids (NaN: not asked yet)
        self.s_rec_dropped_here = np.zeros(0, dtype=bool)  # this service dropped the task itself
        self.s_tried = np.zeros(m, dtype=bool)  # tasks tried again (same at every service)
        self.s_rec_index = np.full((S, m), -1, dtype=_I64)  # service s's record of task j
        self.s_demand = np.zeros(S, dtype=_I64)
        self.s_height = np.zeros(S, dtype=_I64)
        self.s_view_h = np.zeros((S, S), dtype=_I64)  # row s: the heights s has heard
        self.s_view_x = np.zeros((S, S), dtype=_I64)  # row s: the excesses s heard this round
        self.s_member = np.full(n, -1, dtype=_I64)
        self.s_spare = np.full(n, -1, dtype=_I64)  # drop=exact: robot -> service holding it spare
        self.s_caps = np.zeros((n, S), dtype=bool)
        self.s_excess = np.zeros(S, dtype=_I64)  # own excess, as of the last relabel round
        self.relabels = 0
        self.pushed = 0
        self.released = 0
        self.dropped = 0
        self.drop_phases = 0
        self.readmitted = 0
        self.attempts = 0
        self.exact = params.drop == "exact"
        self.greedy_phases = 0  # drop phases by the greedy rules (readmission follows them)
        self.selections = 0  # drop=exact: selections made by the leader
        self.selections_unproven = 0  # ... of which the integer program did not prove optimal
        self.stale = False  # drop=exact: the last selection changed nothing (greedy next)

    def _members(self) -> NDArray[np.int64]:
        held = self.s_member >= 0
        return np.bincount(self.s_member[held], minlength=self.S).astype(_I64)

    def _residual(self) -> NDArray[np.int64]:
        """``cnt[u, v]``: robots registered with ``u`` that also offer ``v`` (each row is one
        service's own count over its own registry)."""
        S = self.S
        held = np.flatnonzero(self.s_member >= 0)
        u = self.s_member[held]
        caps = self.s_caps[held]
        if S <= 64:  # one counting pass per service: no (robots x services) index arrays
            cnt = np.empty((S, S), dtype=_I64)
            for v in range(S):
                cnt[:, v] = np.bincount(u[caps[:, v]], minlength=S)
        else:
            r, c = np.nonzero(caps)
            cnt = np.bincount(u[r] * S + c, minlength=S * S).reshape(S, S).astype(_I64)
        np.fill_diagonal(cnt, 0)
        return cnt

"""Setup (docs/service-flow.md, "Setup"): the tasks' demands, the services' ``open``
broadcasts, and every robot's registration (``join``) with one of its own services."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.arrays import weighted_choice
from coalform.algorithms.service_flow.messages import decode, encode
from coalform.algorithms.service_flow.state import ServiceFlowState
from coalform.allocation import UNASSIGNED
from coalform.network.batch import Batch
from coalform.network.message import AgentKind

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE


class Registration(ServiceFlowState):
    """Setup: demand, open, join (3 steps)."""

    def _setup(self) -> None:
        eng, mt, S = self.engine, self.mt, self.S
        # step 0 -- each task agent, from its own requirements: one demand per service needed
        with eng.compute(_T, work=(self.t_req > 0).sum(1)):
            tj, ts = np.nonzero(self.t_req)
        self.net.send(mt["demand"], tj, ts, fields=self._demand_fields(tj, ts))
        b = self.net.exchange().get(mt["demand"])
        # step 1 -- each service agent sums the counts it received and broadcasts D_s
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            self.s_rec_task, self.s_rec_svc = b.src.astype(_I64), b.dst.astype(_I64)
            self.s_rec_count = b.fields["count"].astype(_I64)
            self.s_rec_live = np.ones(len(b), dtype=bool)
            self.s_rec_util = self._demand_utilities(b)
            self.s_rec_dropped_here = np.zeros(len(b), dtype=bool)
            self.s_rec_index[self.s_rec_svc, self.s_rec_task] = np.arange(len(b), dtype=_I64)
            self.s_demand = np.bincount(
                self.s_rec_svc, weights=self.s_rec_count, minlength=S
            ).astype(_I64)
            open_s = np.flatnonzero(self.s_demand > 0)
        # open goes once: a robot that hears none still registers (or keeps its state)
        self.net.broadcast(mt["open"], open_s, fields={"demand": self.s_demand[open_s]}, repeats=1)
        b = self.net.exchange().get(mt["open"])
        # step 2 -- each robot draws one of its own services among those in demand, from what
        # it heard, and registers there with its service set
        with eng.compute(_R):
            weight = self._first_weights(b)
            choice = weighted_choice(self.rng, weight)
            joins = np.flatnonzero(choice >= 0)
            choice = choice[joins]
            self.r_service[joins] = choice
        self.net.send(mt["join"], joins, choice, fields=encode(self.r_caps[joins], self.words))
        inbox = self.net.exchange()
        self._joins_unacked()
        b = inbox.get(mt["join"])
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            self.s_member[b.src] = b.dst
            self.s_caps[b.src] = decode(b.fields, S, self.words)

    def _demand_fields(self, tj: NDArray[np.int64], ts: NDArray[np.int64]) -> dict[str, Any]:
        """What task ``tj[k]`` tells service ``ts[k]``: its count."""
        return {"count": self.t_req[tj, ts]}

    def _demand_utilities(self, b: Batch) -> NDArray[np.float64]:
        """The utilities the demand records start with: unknown (NaN; asked when needed)."""
        return np.full(len(b), np.nan)

    def _first_weights(self, b: Batch) -> NDArray[np.float64]:
        """Each robot's weights over its own services for its first registration, from the
        ``open`` broadcasts ``b``: in proportion to the demand heard (``initial=demand``), or
        uniform among the services in demand (``initial=uniform``). Every robot hears the same
        broadcasts, so one row of heard demands serves them all."""
        self.r_heard[b.src] = b.fields["demand"]
        heard = self.r_heard if self.params.initial == "demand" else (self.r_heard > 0)
        weight: NDArray[np.float64] = self.r_caps * heard.astype(float)
        return weight

    def _joins_unacked(self) -> None:
        """Robots whose registration was given up know they are not registered (none when
        passing through)."""
        robots, _ = self.net.gave_up(self.mt["join"])
        with self.engine.compute(_R):
            self.r_service[robots] = UNASSIGNED

"""Failures and their repair (docs/service-flow.md, "Failures and their repair"): the
fault-tolerant protocol is the lossless one over the reliable layer
(:mod:`coalform.network.reliable`: acknowledged, resent, deduplicated steps, custody transfer on
multi-hop networks), plus what this module adds: the placement of the service agents, what each
agent decides from what it heard itself, silence detection, the repair of a silent robot's
slots, and the re-hosting and recovery of a silent service agent."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.arrays import ranges
from coalform.algorithms.service_flow.finish import Finish
from coalform.allocation import UNASSIGNED
from coalform.network.batch import Batch
from coalform.network.engine import Inbox
from coalform.network.message import AgentKind

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE
_MODES = ("assign", "drop", "push")


class FaultTolerance(Finish):
    """The protocol's phases as the fault-tolerant variant runs them, and the repair steps."""

    fault_tolerant = True

    # ------------------------------------------------------------------ what agents decide
    def _demand_fields(self, tj: NDArray[np.int64], ts: NDArray[np.int64]) -> dict[str, Any]:
        """The utility travels with the demand, so no ``shortage`` / ``bid`` steps are needed
        (every step costs timeouts on a lossy network)."""
        return {"count": self.t_req[tj, ts], "utility": self.t_util[tj]}

    def _demand_utilities(self, b: Batch) -> NDArray[np.float64]:
        """The utilities the demands carried."""
        out: NDArray[np.float64] = b.fields["utility"].astype(float)
        return out

    def _learn_utilities(self) -> None:
        """Nothing to ask: the utilities travelled with the demands."""

    def _first_weights(self, b: Batch) -> NDArray[np.float64]:
        """Each robot from what it heard itself. One that heard no open broadcast (all its
        copies lost) draws among all its services in the first epoch (a service without demand
        releases it), and keeps its state in a later one (it does not know that a new epoch
        began)."""
        S = self.S
        msg, recv = b.heard()
        heard_r = np.zeros((self.n, S), dtype=_I64)
        heard_r[recv, b.src[msg]] = b.fields["demand"][msg]
        told = heard_r.any(axis=1)
        self.r_heard_own[told] = heard_r[told]
        self.r_service[told] = UNASSIGNED
        self.r_task[told] = UNASSIGNED
        src = heard_r if self.params.initial == "demand" else (heard_r > 0)
        weight: NDArray[np.float64] = (self.r_caps * src).astype(float)
        # no open heard at all (first epoch), or none for its own services (their broadcasts
        # lost, or no demand): it registers with one of its own services anyway; a service
        # without demand passes it on or keeps it spare
        none_own = told & (weight.sum(axis=1) == 0)
        fallback = (~told & (self.restarts == 0)) | none_own
        weight[fallback] = self.r_caps[fallback]
        weight[~told & ~fallback] = 0.0
        return weight

    def _recall_weights(
        self, b: Batch, idle: NDArray[np.int64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Each idle robot from what it heard itself (this recall, and the open broadcasts it
        heard)."""
        msg, recv = b.heard()
        heard_r = np.zeros((self.n, self.S))
        heard_r[recv, b.src[msg]] = b.fields["demand"][msg]
        recalled: NDArray[np.float64] = self.r_caps[idle] * heard_r[idle]
        opened: NDArray[np.float64] = self.r_caps[idle] * self.r_heard_own[idle].astype(float)
        return recalled, opened

    def _cut_off(self, new_h: NDArray[np.int64], active: NDArray[np.bool_]) -> NDArray[np.int64]:
        """Also the gap rule: a service above a height no service holds is cut off from every
        short service (repairs reset heights while stale views linger)."""
        S = self.S
        if S > 1:  # gap rule: no service at some height k < h_u cuts u off every sink
            present = np.zeros((S, S + 2), dtype=bool)
            present[np.arange(S)[:, None], np.minimum(self.s_view_h, S + 1)] = True
            present[np.arange(S), np.minimum(new_h, S + 1)] = True
            gaps = ~present[:, 1:S]
            first_gap = np.where(gaps.any(axis=1), gaps.argmax(axis=1) + 1, S)
            new_h = np.where(active & (new_h > first_gap), S, new_h)
        return new_h

    def _disagreement(self, modes: NDArray[np.int64]) -> str:
        """Only a failed (not yet detected) service can disagree: it hears nothing, so its view
        is stale; the simulation follows the view most services hold (the live ones agree,
        every status having been acknowledged)."""
        votes = np.bincount(modes, minlength=3)
        return _MODES[int(np.flatnonzero(votes == votes.max())[-1])]

    def _dropped_anew(self, tasks: NDArray[np.int64]) -> None:
        """A task dropped anew (after a repair) is worth trying again."""
        self.s_tried[tasks] = False

    def _extras(self) -> dict[str, Any]:
        return {
            "recovery": self.params.recovery,
            "transport": "end-to-end" if self.net.hop_retries is None else "custody",
            "resent_messages": self.net.resent,
            "restarts": self.restarts,
            "service_hosts": self.placed.tolist(),
            "robots_declared_failed": int(self.declared_failed.sum()),
            "repaired_slots": self.repaired,
        }

    # ------------------------------------------------------------------ repair
    def _restart_needed(self) -> Inbox | None:
        """After a status exchange: services whose status a peer never acknowledged declare
        that peer failed and tell every service (themselves included). A delivered
        ``restart`` re-hosts the failed services (with their task agents) on the robot of the
        lowest declarer not itself declared failed, and they recover (``recover=partial``:
        :meth:`_recover`) or the run starts a new epoch (``recover=epoch``). Returns the inbox
        the run goes on from, or ``None`` when nothing was detected."""
        eng, mt = self.engine, self.mt
        src, dst = self.net.gave_up(mt["status"])
        silent = ~self.net.heard(_S, _S)[src, dst]  # heard nothing at all from it in the whole step
        src, dst = src[silent], dst[silent]
        if not len(src):
            return None
        pairs = np.unique(src * self.S + dst)  # sorted by declarer, then by silent peer
        dsrc, ddead = pairs // self.S, pairs % self.S
        declarers, per = np.unique(dsrc, return_counts=True)
        peers = np.arange(self.S, dtype=_I64)
        # one message per (declarer, peer) listing every peer the declarer found silent
        starts = np.repeat(np.cumsum(per) - per, self.S)
        count = np.repeat(per, self.S)
        self.net.send(
            mt["restart"],
            np.repeat(declarers, self.S),
            np.tile(peers, len(declarers)),
            items={"service": ddead[ranges(starts, count)]},
            counts=count,
        )
        b = self.net.exchange().get(mt["restart"])
        if not len(b):  # every declarer was down itself: nobody heard
            return None
        with eng.compute(_S):
            dead = np.unique(b.items["service"])
            # the new host: a declarer's robot (a declarer was up: it just sent), the lowest
            # declarer not itself declared failed; else the lowest service not declared
            alive = np.setdiff1d(np.unique(b.src), dead)
            if not len(alive):
                alive = np.setdiff1d(np.arange(self.S, dtype=_I64), dead)
            if not len(alive):
                return None
            new_host = int(eng.host(_S, alive[:1])[0])
            eng.rehost(_S, dead, new_host)
            moved = np.flatnonzero(np.isin(np.arange(self.m) % self.S, dead))
            eng.rehost(_T, moved, new_host)
        self.restarts += 1
        if self.params.recover == "partial":
            return self._recover(dead, moved)
        self._reset_epoch()
        self._setup()
        return Inbox(eng.round, {})

    def _recover(self, dead: NDArray[np.int64], moved: NDArray[np.int64]) -> Inbox:
        """``recover=partial``: the re-hosted service agents rebuild their own state; nobody
        else starts again. Their records are rebuilt from their tasks (every task that needs
        one of them sends its demand again, with whether it is live), the robots registered
        with them register again when they hear the ``reopen`` broadcast, and a repair follows
        (heights 0, recall, every idle robot registers): the flow goes on from the other
        services' registries. The re-hosted task agents restart from their definition."""
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S):  # the re-hosted agents start empty
            gone = np.isin(self.s_rec_svc, dead)
            keep = ~gone
            self.s_rec_index[dead] = -1
            self.s_rec_task = self.s_rec_task[keep]
            self.s_rec_svc = self.s_rec_svc[keep]
            self.s_rec_count = self.s_rec_count[keep]
            self.s_rec_live = self.s_rec_live[keep]
            self.s_rec_util = self.s_rec_util[keep]
            self.s_rec_dropped_here = self.s_rec_dropped_here[keep]
            self.s_rec_index[self.s_rec_svc, self.s_rec_task] = np.arange(
                len(self.s_rec_svc), dtype=_I64
            )
            lost = np.isin(self.s_member, dead) | np.isin(self.s_spare, dead)
            self.s_member[lost] = -1
            self.s_spare[lost] = -1
            self.s_conf[lost] = UNASSIGNED
            self.s_caps[lost] = False
            self.s_demand[dead] = 0
            self.s_height[:] = 0
            self.s_view_h[:] = 0
            self.s_view_x[:] = 0
        with eng.compute(_T):  # every task needing a re-hosted service tells it its demand,
            # and every re-hosted task tells all its services (it does not know which of its
            # demands arrived before its robot crashed)
            self.t_dropped[moved] = False
            ask = np.zeros_like(self.t_req, dtype=bool)
            ask[:, dead] = True
            ask[moved] = True
            tj, ts = np.nonzero(ask & (self.t_req > 0))
        self.net.send(
            mt["redemand"],
            tj,
            ts,
            fields={
                "count": self.t_req[tj, ts],
                "utility": self.t_util[tj],
                "live": ~self.t_dropped[tj],
            },
        )
        b = self.net.exchange().get(mt["redemand"])
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            b = b.select(self.s_rec_index[b.dst, b.src] < 0)  # a record known stays as it is
            base = len(self.s_rec_svc)
            self.s_rec_task = np.concatenate([self.s_rec_task, b.src.astype(_I64)])
            self.s_rec_svc = np.concatenate([self.s_rec_svc, b.dst.astype(_I64)])
            self.s_rec_count = np.concatenate([self.s_rec_count, b.fields["count"].astype(_I64)])
            self.s_rec_live = np.concatenate([self.s_rec_live, b.fields["live"].astype(bool)])
            self.s_rec_util = np.concatenate([self.s_rec_util, b.fields["utility"].astype(float)])
            self.s_rec_dropped_here = np.concatenate(
                [self.s_rec_dropped_here, np.zeros(len(b), dtype=bool)]
            )
            self.s_rec_index[b.dst, b.src] = base + np.arange(len(b), dtype=_I64)
            live_w = np.where(self.s_rec_live, self.s_rec_count, 0)
            self.s_demand = np.bincount(self.s_rec_svc, weights=live_w, minlength=S).astype(_I64)
        self.net.broadcast(mt["reopen"], dead, fields={"demand": self.s_demand[dead]})
        b = self.net.exchange().get(mt["reopen"])
        with eng.compute(_R):  # robots registered with a re-hosted service are idle again
            msg, recv = b.heard()
            mine = self.r_service[recv] == b.src[msg]
            robots = recv[mine]
            self.r_heard_own[robots, b.src[msg][mine]] = b.fields["demand"][msg][mine]
            self.r_service[robots] = UNASSIGNED
            self.r_task[robots] = UNASSIGNED
        self.s_tried[:] = False
        self.stale = False
        self.full_status = False
        return self._recall()

    def _reset_epoch(self) -> None:
        """A new epoch: every service and task agent starts again from its definition (the
        mission); robots restart when they hear the new epoch's open broadcasts."""
        n, m, S = self.n, self.m, self.S
        self.t_dropped[:] = False
        self.t_got[:] = 0
        self.t_roster[:] = UNASSIGNED
        self.s_tried[:] = False
        self.s_rec_index[:] = -1
        self.s_height[:] = 0
        self.s_view_h[:] = 0
        self.s_view_x[:] = 0
        self.s_member[:] = -1
        self.s_spare[:] = -1
        self.s_caps[:] = False
        self.s_excess[:] = 0
        self.s_conf[:] = UNASSIGNED
        self.drop_phases = 0
        self.greedy_phases = 0
        self.stale = False
        assert self.s_member.shape == (n,) and self.t_dropped.shape == (m,) and S > 0

    def _place(self) -> None:
        """Recovery's placement, fixed at deployment from the links then: on a multi-hop
        network the service agents go to a central robot and the robots nearest to it (one
        agent per robot), so that the services' own exchanges travel few lossy hops and every
        robot is about half a diameter from them; task ``j`` lives with service ``j mod S``,
        so a service agent's failure detection covers the task agents and they move with it."""
        eng, S = self.engine, self.S
        topo = eng.topology
        if not topo.complete and self.n > S:
            d0 = topo.distances_from(np.array([0]))[0].astype(np.int64)
            d0 = np.where(d0 < 0, -1, d0)
            a = int(np.argmax(d0))
            da = topo.distances_from(np.array([a]))[0].astype(np.int64)
            b = int(np.argmax(da))
            db = topo.distances_from(np.array([b]))[0].astype(np.int64)
            far = np.where((da < 0) | (db < 0), np.iinfo(np.int64).max, np.maximum(da, db))
            c = int(np.argmin(far))
            dc = topo.distances_from(np.array([c]))[0].astype(np.int64)
            dc = np.where(dc < 0, np.iinfo(np.int64).max, dc)
            hosts = np.lexsort((np.arange(self.n), dc))[:S]
            eng.rehost(_S, np.arange(S), hosts)
        eng.rehost(_T, np.arange(self.m), eng.host(_S, np.arange(self.m) % S))

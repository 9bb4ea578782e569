"""``service-flow``: coalform's own distributed coalition formation, by push-relabel among the
service agents, with tasks bidding their utility only when a service is short.

Mechanism (design note: ``docs/service-flow.md``). Robots register with one of their own services;
the service agents then move robot registrations among themselves, downhill along *heights*, by
the push-relabel method on the small graph of services (an edge ``u -> v`` while ``u`` holds a
robot that also offers ``v``), until every service holds exactly its demand ``D_s``, the total of
its tasks' requirements. Robots of one service are interchangeable, so each service agent then
fills its tasks' slots in any order and tells every robot its task. On the paper's achievable
missions this is a perfect matching of robots to slots, so every task is complete and the
utility is optimal. Where the demand cannot be met (any other problem), the flow is maximal;
each short service asks its tasks for their utility and drops the ones worth least per missing
slot, and the flow resumes; only complete tasks are ever staffed.

Agents and what they know: robot ``i`` knows its services (row ``i`` of the capability matrix);
task agent ``j`` knows its requirements and utility; service agent ``s`` knows its service type
and only what it is sent (its tasks' counts for ``s``, the robots registered with it and their
service sets, the other services' heights). Every message goes through the engine.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.arrays import weighted_choice
from coalform.algorithms.base import Algorithm, RunResult, RunState
from coalform.allocation import UNASSIGNED, Allocation
from coalform.errors import InvalidParameterError
from coalform.network.engine import Engine, Inbox
from coalform.network.message import AgentKind, FieldKind, MessageType, message_type
from coalform.problem.model import Problem

__all__ = ["ServiceFlow", "message_types"]

log = logging.getLogger(__name__)

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE
MASK_BITS = 32
"""Service types per 4-byte ``int`` word of a service-set bitmask."""
_SETUP_ROUNDS = 3  # demand, open, join
_FINISH_ROUNDS = 3  # assign + roster, dismiss, last delivery
_PULSE_ROUNDS = 2  # relabel round, push round
_DROP_ROUNDS = 5  # shortage, bid, candidate, drop, withdraw
_READMIT_ROUNDS = 5  # candidate, readmit, reinstate, recall, join


@functools.lru_cache(maxsize=8)
def message_types(mask_words: int = 1) -> dict[str, MessageType]:
    """The protocol's message types; service sets travel as ``mask_words`` 4-byte bitmasks.

    Examples
    --------
    >>> mt = message_types(1)
    >>> mt["join"].size(), mt["handover"].size(3), mt["assign"].size()
    (16, 40, 16)
    """
    masks: dict[str, FieldKind] = {f"mask{w}": "int" for w in range(mask_words)}
    specs = [
        message_type(
            "sf-demand",
            _T,
            _S,
            fields={"count": "int"},
            doc="task -> each service it needs: robots required for that service",
        ),
        message_type(
            "sf-open",
            _S,
            _R,
            fields={"demand": "int"},
            doc="service -> all robots (broadcast): its total demand D_s, when > 0",
        ),
        message_type(
            "sf-join",
            _R,
            _S,
            fields=masks,
            doc="robot -> the service it first chooses: registration + its services",
        ),
        message_type(
            "sf-status",
            _S,
            _S,
            fields={"height": "int", "excess": "int"},
            doc="service -> services: height and excess, when either is non-zero "
            "or the height changed",
        ),
        message_type(
            "sf-handover",
            _S,
            _S,
            items={"robot": "int", **masks},
            doc="service -> service: registrations pushed downhill, with services",
        ),
        message_type("sf-release", _S, _R, doc="service -> robot: no slot for you"),
        message_type("sf-shortage", _S, _T, doc="short service -> its tasks: bid to stay"),
        message_type(
            "sf-bid",
            _T,
            _S,
            fields={"utility": "float"},
            doc="task -> short service: the task's utility",
        ),
        message_type(
            "sf-candidate",
            _S,
            _S,
            fields={"task": "int", "score": "float"},
            doc="short service -> services: its cheapest task per missing slot",
        ),
        message_type("sf-drop", _S, _T, doc="short service -> task: you are dropped"),
        message_type("sf-withdraw", _T, _S, doc="dropped task -> its other services"),
        message_type("sf-readmit", _S, _T, doc="service that dropped a task -> it: try again"),
        message_type("sf-reinstate", _T, _S, doc="re-admitted task -> its other services"),
        message_type(
            "sf-recall",
            _S,
            _R,
            fields={"demand": "int"},
            doc="short service -> all robots (broadcast): idle robots, register",
        ),
        message_type(
            "sf-assign",
            _S,
            _R,
            fields={"task": "int"},
            doc="service -> robot: your task (the service is the sender)",
        ),
        message_type(
            "sf-roster",
            _S,
            _T,
            items={"robot": "int"},
            doc="service -> task: the robots doing this service for it",
        ),
        message_type("sf-dismiss", _T, _R, doc="incomplete task -> its robots: released"),
    ]
    return {t.name.removeprefix("sf-"): t for t in specs}


def _encode(caps: NDArray[np.bool_], words: int) -> dict[str, NDArray[np.int64]]:
    """Service sets ``(k, S)`` as ``words`` bitmask fields ``mask0..``."""
    k, s = caps.shape
    padded = np.zeros((k, words * MASK_BITS), dtype=_I64)
    padded[:, :s] = caps
    packed = (padded.reshape(k, words, MASK_BITS) << np.arange(MASK_BITS, dtype=_I64)).sum(2)
    return {f"mask{w}": packed[:, w] for w in range(words)}


def _decode(fields: Mapping[str, NDArray[Any]], s: int, words: int) -> NDArray[np.bool_]:
    """Inverse of :func:`_encode`: ``(k, S)`` service sets from the bitmask fields."""
    cols = [np.asarray(fields[f"mask{w}"], dtype=_I64) for w in range(words)]
    packed = np.stack(cols, axis=1)
    bits = (packed[:, :, None] >> np.arange(MASK_BITS, dtype=_I64)) & 1
    return bits.reshape(len(packed), words * MASK_BITS)[:, :s].astype(bool)


@dataclass(frozen=True)
class ServiceFlowParams:
    """Parameters of ``service-flow``."""

    max_rounds: int = field(
        default=20_000,
        metadata={
            "doc": "safety round cap (engine rounds); at the cap the services staff what they "
            "hold, incomplete tasks release their robots, and round_cap_hit is reported"
        },
    )
    initial: Literal["demand", "uniform"] = field(
        default="demand",
        metadata={
            "doc": "a robot's first service: 'demand' draws among its services in proportion "
            "to their broadcast demand D_s; 'uniform' draws uniformly among those with D_s > 0"
        },
    )

    drop: Literal["cheapest", "cover"] = field(
        default="cheapest",
        metadata={
            "doc": "when the demand cannot all be met: 'cheapest' drops, per phase, the one task "
            "of least utility per missing slot over all short services; 'cover' drops at every "
            "short service at once its cheapest tasks covering its shortage (fewer rounds)"
        },
    )

    readmit: bool = field(
        default=True,
        metadata={
            "doc": "after dropping, try every dropped task once more, highest utility first, "
            "with the idle robots recalled; keeps those that fit (a maximal set of tasks)"
        },
    )

    def __post_init__(self) -> None:
        floor = _SETUP_ROUNDS + _FINISH_ROUNDS
        if self.max_rounds < floor:
            raise InvalidParameterError(f"max_rounds must be >= {floor}, got {self.max_rounds}")


class _ServiceFlowRun(RunState[ServiceFlowParams]):
    """The state of every agent of one run, one set of arrays per agent kind.

    Robot arrays (``r_``) are indexed by robot, task arrays (``t_``) by task, service arrays
    (``s_``) by service; the service agents' registries (``s_member``, ``s_caps``) are indexed by
    robot, but entry ``i`` is only ever read or written by the service that holds robot ``i``'s
    registration. The demand records the service agents hold (``s_rec_*``, one per task asking a
    service) are indexed by record; record ``q`` belongs to service ``s_rec_svc[q]``.
    """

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
        self.mt = message_types(self.words)
        self.complete_net = engine.topology.complete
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
        self.s_caps = np.zeros((n, S), dtype=bool)
        self.s_excess = np.zeros(S, dtype=_I64)  # own excess, as of the last relabel round
        self.relabels = 0
        self.pushed = 0
        self.released = 0
        self.dropped = 0
        self.drop_phases = 0
        self.readmitted = 0
        self.attempts = 0

    # ------------------------------------------------------------------ helpers
    def _to_peers(
        self, st: MessageType, senders: NDArray[np.int64], f: Mapping[str, NDArray[Any]]
    ) -> None:
        """Every sender tells every other service agent."""
        if not len(senders):
            return
        if self.complete_net:  # one shared-medium transmission reaches every service
            self.engine.broadcast(st, senders, scope="all", fields=f)
        else:  # flooding would cost n transmissions: unicast to the S - 1 peers instead
            peers = np.arange(self.S, dtype=_I64)
            src = np.repeat(senders, self.S)
            dst = np.tile(peers, len(senders))
            keep = src != dst
            self.engine.send(
                st,
                src[keep],
                dst[keep],
                fields={k: np.repeat(v, self.S)[keep] for k, v in f.items()},
            )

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
        r, c = np.nonzero(caps)
        cnt = np.bincount(u[r] * S + c, minlength=S * S).reshape(S, S).astype(_I64)
        np.fill_diagonal(cnt, 0)
        return cnt

    # ------------------------------------------------------------------ phases
    def _setup(self) -> None:
        eng, mt, S = self.engine, self.mt, self.S
        # round 0 -- each task agent, from its own requirements: one demand per service needed
        with eng.compute(_T, work=(self.t_req > 0).sum(1)):
            tj, ts = np.nonzero(self.t_req)
        eng.send(mt["demand"], tj, ts, fields={"count": self.t_req[tj, ts]})
        b = eng.deliver().get(mt["demand"])
        # round 1 -- each service agent sums the counts it received and broadcasts D_s
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            self.s_rec_task, self.s_rec_svc = b.src.astype(_I64), b.dst.astype(_I64)
            self.s_rec_count = b.fields["count"].astype(_I64)
            self.s_rec_live = np.ones(len(b), dtype=bool)
            self.s_rec_util = np.full(len(b), np.nan)
            self.s_rec_dropped_here = np.zeros(len(b), dtype=bool)
            self.s_rec_index[self.s_rec_svc, self.s_rec_task] = np.arange(len(b), dtype=_I64)
            self.s_demand = np.bincount(
                self.s_rec_svc, weights=self.s_rec_count, minlength=S
            ).astype(_I64)
            open_s = np.flatnonzero(self.s_demand > 0)
        eng.broadcast(mt["open"], open_s, scope="all", fields={"demand": self.s_demand[open_s]})
        b = eng.deliver().get(mt["open"])
        # round 2 -- each robot draws one of its own services among those in demand, from what
        # it heard, and registers there with its service set
        with eng.compute(_R):
            self.r_heard[b.src] = b.fields["demand"]
            weight = self.r_caps * (
                self.r_heard if self.params.initial == "demand" else (self.r_heard > 0)
            ).astype(float)
            choice = weighted_choice(self.rng, weight)
            joins = np.flatnonzero(choice >= 0)
            choice = choice[joins]
            self.r_service[joins] = choice
        eng.send(mt["join"], joins, choice, fields=_encode(self.r_caps[joins], self.words))
        inbox = eng.deliver()
        b = inbox.get(mt["join"])
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            self.s_member[b.src] = b.dst
            self.s_caps[b.src] = _decode(b.fields, S, self.words)

    def _absorb(self, inbox: Inbox) -> None:
        """Services take in handovers, withdrawals and re-registrations delivered at the end of
        the last round."""
        mt, S = self.mt, self.S
        h = inbox.get(mt["handover"])
        w = inbox.get(mt["withdraw"])
        j = inbox.get(mt["join"])
        with self.engine.compute(_S, work=np.bincount(h.dst[h.item_message()], minlength=S)):
            if len(j):  # recalled robots registering again
                self.s_member[j.src] = j.dst
                self.s_caps[j.src] = _decode(j.fields, S, self.words)
            if len(h):
                robots = np.asarray(h.items["robot"], dtype=_I64)
                self.s_member[robots] = h.dst[h.item_message()]
                self.s_caps[robots] = _decode(dict(h.items), S, self.words)
            if len(w):
                rec = self.s_rec_index[w.dst, w.src]
                rec = rec[(rec >= 0) & self.s_rec_live[rec]]
                self.s_rec_live[rec] = False
                np.subtract.at(self.s_demand, self.s_rec_svc[rec], self.s_rec_count[rec])

    def _relabel_round(self) -> None:
        """Every active service (more registrations than demand) without an admissible edge
        relabels; one that can reach no short service releases its excess; statuses go out."""
        eng, S = self.engine, self.S
        with eng.compute(_S, work=self._members() + 1):
            members = self._members()
            excess = members - self.s_demand
            cnt = self._residual()
            active = excess > 0
            adm = (cnt > 0) & (self.s_view_h == (self.s_height[:, None] - 1))
            stuck = active & ~adm.any(axis=1)
            reach = np.where(cnt > 0, self.s_view_h, np.iinfo(_I64).max // 2).min(axis=1)
            new_h = np.where(stuck, np.minimum(reach + 1, S), self.s_height)
            new_h = np.where(active & (self.s_height >= S), S, new_h)
            changed = new_h != self.s_height
            self.relabels += int(changed.sum())
            self.s_height = new_h
            dead = np.flatnonzero(active & (new_h >= S))
            rel: list[NDArray[np.int64]] = []
            for u in dead:  # no residual path to any short service: these robots are surplus
                mem = np.flatnonzero(self.s_member == u)
                out = self.rng.permutation(mem)[: int(excess[u])]
                self.s_member[out] = -1
                rel.append(out)
                excess[u] = 0
            senders = np.flatnonzero((excess != 0) | changed)
            self.s_excess = excess
        if rel:
            robots = np.concatenate(rel)
            src = np.repeat(dead, [len(r) for r in rel])
            self.released += len(robots)
            eng.send(self.mt["release"], src, robots)
        self._to_peers(
            self.mt["status"],
            senders,
            {"height": self.s_height[senders], "excess": excess[senders]},
        )
        inbox = eng.deliver()
        self._hear_status(inbox)
        rb = inbox.get(self.mt["release"])
        with eng.compute(_R):
            self.r_service[rb.dst] = UNASSIGNED

    def _hear_status(self, inbox: Inbox) -> None:
        b = inbox.get(self.mt["status"])
        with self.engine.compute(_S):
            self.s_view_x[:] = 0
            if len(b):
                msg, recv = b.heard()
                self.s_view_h[recv, b.src[msg]] = b.fields["height"][msg]
                self.s_view_x[recv, b.src[msg]] = b.fields["excess"][msg]
            own = np.arange(self.S)
            self.s_view_h[own, own] = self.s_height
            self.s_view_x[own, own] = self.s_excess

    def _mode(self) -> str:
        """What every service concludes from the statuses it heard (all hear the same)."""
        pos = (self.s_view_x > 0).any(axis=1)
        neg = (self.s_view_x < 0).any(axis=1)
        modes = np.where(pos, 2, np.where(neg, 1, 0))
        if modes.min() != modes.max():
            raise RuntimeError("service agents disagree on the phase: statuses were lost")
        return ("assign", "drop", "push")[int(modes[0])]

    def _push_round(self) -> Inbox:
        """Every active service pushes registrations to admissible services, most short first."""
        eng, S = self.engine, self.S
        excess = self._members() - self.s_demand
        with eng.compute(_S, work=np.maximum(excess, 0) + 1):
            cnt = self._residual()
            src_l, dst_l, rob_l = [], [], []
            for u in np.flatnonzero((excess > 0) & (self.s_height < S)):
                hu = self.s_height[u]
                targets = np.flatnonzero((cnt[u] > 0) & (self.s_view_h[u] == hu - 1))
                if not len(targets):
                    continue
                targets = targets[np.argsort(self.s_view_x[u, targets], kind="stable")]
                mem = self.rng.permutation(np.flatnonzero(self.s_member == u))
                taken = np.zeros(len(mem), dtype=bool)
                left = int(excess[u])
                for v in targets:
                    pick = np.flatnonzero(self.s_caps[mem, v] & ~taken)[:left]
                    if not len(pick):
                        continue
                    taken[pick] = True
                    left -= len(pick)
                    src_l.append(int(u))
                    dst_l.append(int(v))
                    rob_l.append(mem[pick])
                    if left == 0:
                        break
            if rob_l:
                robots = np.concatenate(rob_l)
                self.s_member[robots] = -1
                self.pushed += len(robots)
        if rob_l:
            items = {"robot": robots, **_encode(self.s_caps[robots], self.words)}
            eng.send(self.mt["handover"], src_l, dst_l, items=items, counts=[len(r) for r in rob_l])
        return eng.deliver()

    def _drop_phase(self) -> Inbox:
        """Short services learn their tasks' utilities (asked once) and drop tasks: the single
        cheapest per missing slot over all short services (``drop=cheapest``), or at every
        short service the cheapest ones covering its shortage (``drop=cover``)."""
        eng, mt, S = self.engine, self.mt, self.S
        self.drop_phases += 1
        short = self.s_demand - self._members()
        with eng.compute(_S):
            rec = np.flatnonzero(
                self.s_rec_live & (short[self.s_rec_svc] > 0) & np.isnan(self.s_rec_util)
            )
        eng.send(mt["shortage"], self.s_rec_svc[rec], self.s_rec_task[rec])
        b = eng.deliver().get(mt["shortage"])
        with eng.compute(_T):  # each asked task answers with its own utility
            util = self.t_util[b.dst]
        eng.send(mt["bid"], b.dst, b.src, fields={"utility": util})
        b = eng.deliver().get(mt["bid"])
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            self.s_rec_util[self.s_rec_index[b.dst, b.src]] = b.fields["utility"]
            cand_s, cand_t, cand_x, drop_src, drop_dst = [], [], [], [], []
            for s in np.flatnonzero(short > 0):
                recs = np.flatnonzero(self.s_rec_live & (self.s_rec_svc == s))
                score = self.s_rec_util[recs] / self.s_rec_count[recs]
                order = np.lexsort((self.s_rec_task[recs], score))
                if self.params.drop == "cheapest":
                    cand_s.append(s)
                    cand_t.append(self.s_rec_task[recs[order[0]]])
                    cand_x.append(score[order[0]])
                    continue
                cum = np.cumsum(self.s_rec_count[recs][order])
                chosen = recs[order[: int(np.searchsorted(cum, short[s])) + 1]]
                drop_src.append(np.full(len(chosen), s, dtype=_I64))
                drop_dst.append(self.s_rec_task[chosen])
        if self.params.drop == "cheapest":
            src = np.asarray(cand_s, dtype=_I64)
            f = {"task": np.asarray(cand_t, dtype=_I64), "score": np.asarray(cand_x)}
            self._to_peers(mt["candidate"], src, f)
            b = eng.deliver().get(mt["candidate"])
            with eng.compute(_S):  # every service hears every candidate (and knows its own)
                tasks = np.concatenate([b.fields["task"], f["task"]])
                scores = np.concatenate([b.fields["score"], f["score"]])
                best = np.lexsort((tasks, scores))[0]
                worst_task = tasks[best]
                mine = src[f["task"] == worst_task]
                drop_src, drop_dst = [mine], [np.full(len(mine), worst_task, dtype=_I64)]
        dsrc = np.concatenate(drop_src) if drop_src else np.zeros(0, dtype=_I64)
        ddst = np.concatenate(drop_dst) if drop_dst else np.zeros(0, dtype=_I64)
        with eng.compute(_S):
            recs = self.s_rec_index[dsrc, ddst]
            self.s_rec_live[recs] = False
            self.s_rec_dropped_here[recs] = True
            np.subtract.at(self.s_demand, dsrc, self.s_rec_count[recs])
        eng.send(mt["drop"], dsrc, ddst)
        b = eng.deliver().get(mt["drop"])
        with eng.compute(_T):  # a dropped task tells its other services to forget it
            new = np.unique(b.dst[~self.t_dropped[b.dst]])
            self.t_dropped[new] = True
            self.dropped += len(new)
            need = self.t_req[new] > 0
            told = np.zeros((self.m, S), dtype=bool)
            told[b.dst, b.src] = True
            need &= ~told[new]
            wj, ws = np.nonzero(need)
        eng.send(mt["withdraw"], new[wj], ws)
        return eng.deliver()

    def _readmit_phase(self) -> tuple[int, Inbox]:
        """Try one dropped task again (the one of highest utility not tried yet): its services
        take its demand back, reset their heights, and recall every idle robot that offers a
        service in demand to register again (so that heights 0 are a valid labelling).

        Returns the task being tried (``-1`` when no dropped task is left to try) and the inbox
        holding the recalled robots' registrations.
        """
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S):  # each service proposes the best task it dropped itself
            open_ = self.s_rec_dropped_here & ~self.s_rec_live & ~self.s_tried[self.s_rec_task]
            src, tasks, utils = [], [], []
            for s in np.flatnonzero(np.bincount(self.s_rec_svc[open_], minlength=S)):
                recs = np.flatnonzero(open_ & (self.s_rec_svc == s))
                best = recs[np.lexsort((self.s_rec_task[recs], -self.s_rec_util[recs]))[0]]
                src.append(s)
                tasks.append(self.s_rec_task[best])
                utils.append(self.s_rec_util[best])
            f = {"task": np.asarray(tasks, dtype=_I64), "score": np.asarray(utils, dtype=float)}
            src_a = np.asarray(src, dtype=_I64)
        self._to_peers(mt["candidate"], src_a, f)
        inbox = eng.deliver()
        b = inbox.get(mt["candidate"])
        with eng.compute(_S):  # every service hears every proposal and knows its own
            all_t = np.concatenate([b.fields["task"], f["task"]])
            all_u = np.concatenate([b.fields["score"], f["score"]])
            if not len(all_t):
                return -1, inbox
            chosen = int(all_t[np.lexsort((all_t, -all_u))[0]])
            self.s_tried[chosen] = True
            self.attempts += 1
            mine = src_a[f["task"] == chosen]
            recs = self.s_rec_index[mine, chosen]
            self.s_rec_live[recs] = True
            self.s_rec_dropped_here[recs] = False
            np.add.at(self.s_demand, mine, self.s_rec_count[recs])
        eng.send(mt["readmit"], mine, chosen)
        b = eng.deliver().get(mt["readmit"])
        with eng.compute(_T):  # the task asks its other services to take it back
            told = np.zeros(S, dtype=bool)
            told[b.src] = True
            self.t_dropped[chosen] = False
            others = np.flatnonzero((self.t_req[chosen] > 0) & ~told)
        eng.send(mt["reinstate"], chosen, others)
        b = eng.deliver().get(mt["reinstate"])
        with eng.compute(_S):
            recs = self.s_rec_index[b.dst, b.src]
            self.s_rec_live[recs] = True
            np.add.at(self.s_demand, b.dst, self.s_rec_count[recs])
            # a new flow problem: heights 0 everywhere are a valid labelling again
            self.s_height[:] = 0
            self.s_view_h[:] = 0
            short = self.s_demand - self._members()
            calling = np.flatnonzero(short > 0)
        eng.broadcast(mt["recall"], calling, scope="all", fields={"demand": short[calling]})
        b = eng.deliver().get(mt["recall"])
        # each idle robot, from its own services and what it heard (this recall and the open
        # broadcasts of the setup): every idle robot offering a service in demand registers
        # again, not only those offering a recalling service. The reset heights are a valid
        # labelling only if no idle robot is left out: one offering only a full service v is an
        # augmenting path (idle robot -> v -> ... -> short service) that the flow would never
        # see. A robot offering a recalling service joins one of those, in proportion to the
        # shortfall; any other joins one of its open services, in proportion to D_s heard at
        # the setup (the flow pushes it on, or releases it again at height S).
        with eng.compute(_R):
            heard = np.zeros(S)
            heard[b.src] = b.fields["demand"]
            idle = np.flatnonzero(self.r_service == UNASSIGNED)
            recalled = self.r_caps[idle] * heard
            opened = self.r_caps[idle] * self.r_heard.astype(float)
            direct = recalled.sum(axis=1) > 0
            weight = np.where(direct[:, None], recalled, opened)
            choice = weighted_choice(self.rng, weight)
            go = choice >= 0
            joins, choice = idle[go], choice[go]
            self.r_service[joins] = choice
        eng.send(mt["join"], joins, choice, fields=_encode(self.r_caps[joins], self.words))
        return chosen, eng.deliver()

    def _forced_drop(self, task: int) -> Inbox:
        """The task being tried cannot be staffed with the rest: every service forgets it (all
        know which task it is) and the first of them tells the task."""
        eng = self.engine
        with eng.compute(_S):
            recs = np.flatnonzero(self.s_rec_live & (self.s_rec_task == task))
            self.s_rec_live[recs] = False
            self.s_rec_dropped_here[recs[:1]] = True
            np.subtract.at(self.s_demand, self.s_rec_svc[recs], self.s_rec_count[recs])
        eng.send(self.mt["drop"], self.s_rec_svc[recs[:1]], task)
        b = eng.deliver().get(self.mt["drop"])
        with eng.compute(_T):
            self.t_dropped[b.dst] = True
        return Inbox(eng.round, {})

    def _finish(self) -> None:
        """Services fill their tasks' slots with their robots; incomplete tasks dismiss theirs."""
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S, work=self._members() + 1):
            a_src, a_dst, a_task, r_src, r_dst, r_cnt, r_rob, x_src, x_dst = ([] for _ in range(9))
            for s in range(S):
                mem = self.rng.permutation(np.flatnonzero(self.s_member == s))
                recs = np.flatnonzero(self.s_rec_live & (self.s_rec_svc == s))
                counts = self.s_rec_count[recs]
                fits = np.cumsum(counts) <= len(mem)  # whole tasks only (all, unless capped)
                recs, counts = recs[fits], counts[fits]
                slots = np.repeat(self.s_rec_task[recs], counts)
                used = mem[: len(slots)]
                a_src.append(np.full(len(used), s, dtype=_I64))
                a_dst.append(used)
                a_task.append(slots)
                r_src.append(np.full(len(recs), s, dtype=_I64))
                r_dst.append(self.s_rec_task[recs])
                r_cnt.append(counts)
                r_rob.append(used)
                extra = mem[len(slots) :]
                x_src.append(np.full(len(extra), s, dtype=_I64))
                x_dst.append(extra)
        cat = np.concatenate
        eng.send(mt["assign"], cat(a_src), cat(a_dst), fields={"task": cat(a_task)})
        eng.send(
            mt["roster"], cat(r_src), cat(r_dst), items={"robot": cat(r_rob)}, counts=cat(r_cnt)
        )
        eng.send(mt["release"], cat(x_src), cat(x_dst))
        inbox = eng.deliver()
        a, ro, rel = inbox.get(mt["assign"]), inbox.get(mt["roster"]), inbox.get(mt["release"])
        with eng.compute(_R):  # each robot learns its task; the service is the sender
            self.r_task[a.dst] = a.fields["task"]
            self.r_service[a.dst] = a.src
            self.r_service[rel.dst] = UNASSIGNED
        with eng.compute(_T, work=np.bincount(ro.dst, minlength=self.m) if len(ro) else None):
            robots = np.asarray(ro.items["robot"], dtype=_I64)
            owner = ro.dst[ro.item_message()]
            np.add.at(self.t_got, (ro.dst, ro.src), ro.counts)
            self.t_roster[robots] = owner
            complete = (self.t_got == self.t_req).all(axis=1) & ~self.t_dropped
            bad = ~complete[owner]
        eng.send(mt["dismiss"], owner[bad], robots[bad])
        b = eng.deliver().get(mt["dismiss"])
        with eng.compute(_R):
            self.r_task[b.dst] = UNASSIGNED
            self.r_service[b.dst] = UNASSIGNED

    # ------------------------------------------------------------------ driver
    def run(self) -> RunResult:
        eng, cap = self.engine, self.params.max_rounds
        self._setup()
        inbox = Inbox(eng.round, {})
        cap_hit = False
        trying = -1  # the dropped task being tried again, if any
        while True:
            self._absorb(inbox)
            if eng.round + _PULSE_ROUNDS + _FINISH_ROUNDS > cap:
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
                if eng.round + _DROP_ROUNDS + _PULSE_ROUNDS + _FINISH_ROUNDS > cap:
                    cap_hit = True
                    break
                inbox = self._drop_phase()
            else:
                if trying >= 0:
                    self.readmitted += 1
                trying = -1
                if not self.params.readmit or not self.drop_phases:
                    break
                if eng.round + _READMIT_ROUNDS + _PULSE_ROUNDS + _FINISH_ROUNDS > cap:
                    cap_hit = True
                    break
                trying, inbox = self._readmit_phase()
                if trying < 0:
                    break
        self._finish()
        task = self.r_task.copy()
        service = np.where(task >= 0, self.r_service, UNASSIGNED)
        if cap_hit:
            log.info("service-flow stopped at the round cap (%d rounds)", cap)
        message = (
            f"round cap {cap} reached"
            if cap_hit
            else f"dropped {int(self.t_dropped.sum())} task(s)"
            if self.t_dropped.any()
            else ""
        )
        extras = {
            "relabels": self.relabels,
            "pushed_registrations": self.pushed,
            "released_robots": self.released,
            "dropped_tasks": int(self.t_dropped.sum()),
            "drop_phases": self.drop_phases,
            "readmit_attempts": self.attempts,
            "readmitted_tasks": self.readmitted,
        }
        return RunResult(Allocation(task, service), cap_hit, message, extras)


class ServiceFlow(Algorithm[ServiceFlowParams]):
    """Distributed push-relabel among service agents; optimal on achievable missions.

    Guarantees: it always terminates (within ``max_rounds``, and by its own rule within the
    bound in ``docs/service-flow.md``); the allocation only ever staffs complete tasks; when
    every task can be staffed at once (the paper's missions) every task is complete, so the
    utility is optimal. Otherwise the service flow is maximal and short services drop the tasks
    with the least utility per missing slot until the rest can all be staffed.

    ``RunResult.extras`` (hence ``Outcome.extras``): ``relabels`` (height increases, summed over
    services), ``pushed_registrations`` (registrations moved between services),
    ``released_robots`` (registrations a service gave up at height ``S``), ``dropped_tasks``
    (tasks left unstaffed), ``drop_phases``, ``readmit_attempts`` and ``readmitted_tasks``
    (dropped tasks tried again, and kept).

    Examples
    --------
    >>> from coalform.problem import generate
    >>> from coalform.solve import solve
    >>> out = solve(generate(60, 10, 5, 2, seed=1), "service-flow", seed=3)
    >>> out.status.value, out.percent_utility
    ('ok', 100.0)
    """

    name = "service-flow"
    summary = "push-relabel among service agents, then slot filling; optimal on achievable missions"
    source = "coalform"
    applies_to = "any services-model problem (optimal whenever all tasks can be staffed at once)"
    Params = ServiceFlowParams
    State = _ServiceFlowRun

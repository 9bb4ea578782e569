"""Warm start (docs/service-flow.md, "Warm start"): a re-formation after a mission event that
resumes from the agents' state after their last run instead of from nothing.

The agents keep what they knew: every robot its registration and its task, every service its
demand records, the robots registered with it and the utilities it has learnt, every task its
rosters. Only the agents the event concerns send anything before the flow resumes:

* a task that arrived sends ``demand`` to each service it needs;
* a task that left is announced to each service that staffed it by one of its robots
  (``sf-leave``, 12 bytes); its robots stay registered, now in excess;
* a robot that joined (or was released by the last run) registers with one of its services
  (``join``), drawn uniformly: the leader's plan moves it if it is needed elsewhere;
* a robot that failed leaves its service's registry and its task's roster (failure detection
  belongs to the network layer, as the event itself: no message here); its task is short.

Every present task is live again (a task left out earlier may fit now). Heights restart at 0,
a valid labelling because every present robot is registered. A relabel round's statuses show
whether any service is short. If none is, the surplus is set aside at once. If one is, the
leader's plan runs instead of flow pulses (:mod:`~coalform.algorithms.service_flow.plan`): a
census of the changes, counting robots by holder, service set and the task they stand at;
among the selections of optimal utility one that moves the fewest robots, and the
minimum-cost flow that moves them; orders to the services holding robots to move, which hand
them over or set them aside. Then an incremental finish keeps every robot whose task still
has room for it at its service, tells only the robots whose task or service changed
(``assign`` / ``release``), sends rosters only for the (service, task) pairs that changed,
and keeps idle robots registered for the next event.

The warm start needs ``drop=exact`` (the default). The lossless driver runs these phases on
the perfect deployment, the fault-tolerant one on an unreliable deployment
(:mod:`~coalform.algorithms.service_flow.warm_lossy`). Elsewhere
:meth:`ServiceFlow.warm_start` returns ``None`` and the mission runner starts from scratch,
which it records per event.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.arrays import unique_rows, weighted_choice
from coalform.algorithms.base import WarmStart
from coalform.algorithms.service_flow.finish import Finish
from coalform.algorithms.service_flow.messages import decode, encode
from coalform.algorithms.service_flow.params import ServiceFlowParams
from coalform.algorithms.service_flow.plan import Census, churn_plan, fits_all
from coalform.allocation import UNASSIGNED
from coalform.network.engine import Engine, Inbox
from coalform.network.message import AgentKind, FieldKind, MessageType, message_type
from coalform.problem.model import Problem

__all__ = ["WarmPhases", "leave_message", "warm_messages"]

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE


@functools.lru_cache(maxsize=16)
def warm_messages(mask_words: int = 1) -> dict[str, MessageType]:
    """The warm start's own types beside the lossless protocol's (``sf-leave``,
    ``sf-census-standing``, ``sf-plan``); service sets as ``mask_words`` bitmask words."""
    masks: dict[str, FieldKind] = {f"mask{w}": "int" for w in range(mask_words)}
    specs = [
        leave_message(),
        message_type(
            "sf-census-standing",
            _S,
            _S,
            items={**masks, "task": "int", "count": "int"},
            doc="warm start: service -> the leader: changed counts of the robots it holds, by "
            "service set and the task they stand at (-1: idle; a count of 0 retracts one)",
        ),
        message_type(
            "sf-plan",
            _S,
            _S,
            items={**masks, "task": "int", "to": "int", "count": "int"},
            doc="warm start: the leader -> a service: how many of its robots of a service set "
            "and standing task go to which service (-1: set aside)",
        ),
    ]
    return {t.name.removeprefix("sf-"): t for t in specs}


@functools.lru_cache(maxsize=1)
def leave_message() -> MessageType:
    """``sf-leave``: a robot of a task that left -> a service that staffed it."""
    return message_type(
        "sf-leave",
        _R,
        _S,
        fields={"task": "int"},
        doc="robot of a task that left -> each service that staffed it: forget the task",
    )


class WarmPhases(Finish):
    """The phases a warm start changes: its setup, the order robots are given up in, the
    surplus without shortage, a shortage through the leader's plan, the incremental finish.
    The lossless driver runs them (``drivers.WarmRun``)."""

    def __init__(
        self,
        problem: Problem,
        params: ServiceFlowParams,
        *,
        engine: Engine,
        rng: np.random.Generator,
        warm: WarmStart,
    ) -> None:
        super().__init__(problem, params, engine=engine, rng=rng)
        self.warm = warm
        self.r_old_service = np.full(self.n, UNASSIGNED, dtype=_I64)
        self.t_roster_svc = np.full(self.n, UNASSIGNED, dtype=_I64)  # robot -> its roster's service
        # the census the leader keeps (= what every other service last sent it), by task id
        self.census_rec: dict[tuple[int, int], tuple[int, float, bool]] = dict(
            warm.memory.get("census_rec", {})
        )
        self.census_rob: dict[tuple[int, ...], int] = dict(warm.memory.get("census_rob", {}))
        self.planned = False  # the leader's plan ran in this run
        # the utilities the leader has asked for (by task id), kept from run to run
        self.leader_util: dict[int, float] = dict(warm.memory.get("leader_util", {}))

    def _give_up_order(self, u: int) -> NDArray[np.int64]:
        mem = self.rng.permutation(np.flatnonzero(self.s_member == u))
        conf = self.s_conf[mem]
        rec = self.s_rec_index[u, np.maximum(conf, 0)]  # u's own record of the robot's task
        busy = (conf >= 0) & (rec >= 0) & self.s_rec_live[np.maximum(rec, 0)]
        return mem[np.argsort(busy, kind="stable")]  # robots without a live task first

    def _send_census(self, lead: int) -> tuple[Any, ...]:
        """The census as a difference: each service sends the leader only the records and
        robot counts that changed since its last census (a count of 0 retracts one), by task
        id; robots are counted by service set and by the task they stand at
        (``sf-census-standing``). The leader keeps the census it has (:attr:`census_rec`,
        :attr:`census_rob`)."""
        eng, mt, S = self.engine, self.mt, self.S
        ids = np.asarray(self.problem.task_ids, dtype=_I64)
        with eng.compute(_S, work=np.bincount(self.s_rec_svc, minlength=S) + 1):
            away_rec = np.flatnonzero(self.s_rec_svc != lead)
            util = np.where(np.isnan(self.s_rec_util), -1.0, self.s_rec_util)
            now_keys = np.stack([self.s_rec_svc[away_rec], ids[self.s_rec_task[away_rec]]], 1)
            now_vals = np.stack(
                [self.s_rec_count[away_rec], util[away_rec], self.s_rec_live[away_rec]], 1
            ).astype(float)
            old_keys, old_vals = _dict_arrays(self.census_rec, 2, 3)
            rec_keys, rec_vals = _changes(old_keys, old_vals, now_keys, now_vals, (0, -1.0, 0))
            stand = np.where(self.s_conf >= 0, ids[np.maximum(self.s_conf, 0)], -1)
            groups, per, away = self._robot_groups(lead, stand)
            old_rk, old_rc = _dict_arrays(self.census_rob, self.words + 2, 1)
            rob_keys, rob_vals = _changes(
                old_rk, old_rc, groups[away], per[away].astype(float)[:, None], (0,)
            )
        senders, per_sender = np.unique(rec_keys[:, 0], return_counts=True)
        self.net.send(
            mt["census"],
            senders,
            lead,
            items={
                "task": rec_keys[:, 1],
                "count": rec_vals[:, 0].astype(_I64),
                "utility": rec_vals[:, 1],
                "live": rec_vals[:, 2].astype(bool),
            },
            counts=per_sender,
        )
        rsenders, rper = np.unique(rob_keys[:, 0], return_counts=True)
        wt = warm_messages(self.words)
        self.net.send(
            wt["census-standing"],
            rsenders,
            lead,
            items={
                **{f"mask{w}": rob_keys[:, 1 + w] for w in range(self.words)},
                "task": rob_keys[:, -1],
                "count": rob_vals[:, 0].astype(_I64),
            },
            counts=rper,
        )
        inbox = self.net.exchange()
        c, r = inbox.get(mt["census"]), inbox.get(wt["census-standing"])
        work = np.zeros(S)
        work[lead] = 1.0
        with eng.compute(_S, work=work):  # the leader updates the census it keeps
            if len(c):
                c_src = c.src[c.item_message()].tolist()
                for s, t, n, u, v in zip(
                    c_src,
                    np.asarray(c.items["task"]).tolist(),
                    np.asarray(c.items["count"]).tolist(),
                    np.asarray(c.items["utility"]).tolist(),
                    np.asarray(c.items["live"]).tolist(),
                    strict=True,
                ):
                    if n == 0:
                        self.census_rec.pop((s, t), None)
                    else:
                        self.census_rec[(s, t)] = (n, u, bool(v))
            if len(r):
                r_src = r.src[r.item_message()].tolist()
                cols = [np.asarray(r.items[f"mask{w}"]).tolist() for w in range(self.words)]
                cols.append(np.asarray(r.items["task"]).tolist())
                for k, (s, n) in enumerate(
                    zip(r_src, np.asarray(r.items["count"]).tolist(), strict=True)
                ):
                    gkey = (s, *(col[k] for col in cols))
                    if n == 0:
                        self.census_rob.pop(gkey, None)
                    else:
                        self.census_rob[gkey] = n
        return groups, per, away

    def _leader_census(
        self, lead: int, census: tuple[Any, ...]
    ) -> tuple[
        NDArray[np.int64],
        NDArray[np.float64],
        NDArray[np.bool_],
        NDArray[np.int64],
        Census,
    ]:
        """The leader's view from its own records and the census it keeps: per task the
        requirements, the utility and whether it was live, the robot counts per type, and the
        robots by group (holder, type, standing task as a position, ``-1`` idle)."""
        S = self.S
        groups, per, away = census
        ids = np.asarray(self.problem.task_ids, dtype=_I64)
        mine = np.flatnonzero(self.s_rec_svc == lead)
        h_keys, h_vals = _dict_arrays(self.census_rec, 2, 3)
        h_task = _positions(ids, h_keys[:, 1])
        if (h_task < 0).any():
            raise KeyError(f"census records of tasks not in the mission: {h_keys[h_task < 0]}")
        records = (
            np.concatenate([h_task, self.s_rec_task[mine]]).astype(_I64),
            np.concatenate([h_keys[:, 0], np.full(len(mine), lead, _I64)]),
            np.concatenate([h_vals[:, 0].astype(_I64), self.s_rec_count[mine]]),
            np.concatenate([h_vals[:, 1], self.s_rec_util[mine]]).astype(float),
            np.concatenate([h_vals[:, 2].astype(bool), self.s_rec_live[mine]]),
        )
        r_keys, r_cnt = _dict_arrays(self.census_rob, self.words + 2, 1)
        rows = np.concatenate([r_keys, groups[~away]])
        cnt = np.concatenate([r_cnt[:, 0].astype(_I64), per[~away].astype(_I64)])
        caps = decode({f"mask{w}": rows[:, 1 + w] for w in range(self.words)}, S, self.words)
        req, _, was_live, types, tcount = self._census_view(records, caps, cnt)
        util = np.full(self.m, -1.0)  # per task, any record that knows it (-1: none does)
        np.maximum.at(util, records[0], np.nan_to_num(records[3], nan=-1.0))
        _, inv, _ = unique_rows(caps)
        # a robot standing at a task no longer in the mission (its retraction lost on a
        # faulty network) stands nowhere: the task freed it
        stand = np.where(rows[:, -1] >= 0, _positions(ids, rows[:, -1]), -1).astype(_I64)
        cen = Census(types, inv.reshape(-1).astype(_I64), rows[:, 0].astype(_I64), stand, cnt)
        return req, util, was_live, tcount, cen

    def _leader_view(
        self, lead: int, census: tuple[Any, ...]
    ) -> tuple[
        NDArray[np.int64],
        NDArray[np.float64],
        NDArray[np.bool_],
        NDArray[np.bool_],
        NDArray[np.int64],
    ]:
        """The leader's view for the lossless selection (:meth:`Selection._select_phase`)."""
        req, util, was_live, tcount, cen = self._leader_census(lead, census)
        return req, util, was_live, cen.types, tcount

    def _select_phase(self) -> Inbox:
        """The leader's plan (docs/service-flow.md, "Warm start"): the census, then among the
        selections of optimal utility one that moves the fewest robots, and the moves
        (:func:`~coalform.algorithms.service_flow.plan.churn_plan`). The leader tells every
        service the tasks left out (``select``), each task whose status changed (``drop`` /
        ``readmit``), and each service holding robots to move how many of which service set
        and standing task go where (``plan``); the services hand those robots over and set
        aside those the plan leaves idle, so that every service holds exactly its demand.
        A second shortage in one run (which the lossless network cannot cause) runs the
        lossless protocol's selection instead."""
        if self.planned:
            return super()._select_phase()
        self.planned = True
        eng, mt, S, m = self.engine, self.mt, self.S, self.m
        lead = 0
        self.drop_phases += 1
        self.selections += 1
        census = self._send_census(lead)
        work = np.zeros(S)
        work[lead] = 1.0
        ids = np.asarray(self.problem.task_ids, dtype=_I64)
        with eng.compute(_S, work=work):  # the leader alone: its own records and the census
            req, util, was_live, _, cen = self._leader_census(lead, census)
            cand = np.flatnonzero(req.any(axis=1))
            row = np.full(m, -1, dtype=_I64)
            row[cand] = np.arange(len(cand), dtype=_I64)
            on_cand = Census(
                cen.types, cen.type, cen.holder, np.where(cen.task >= 0, row[cen.task], -1),
                cen.count,
            )  # fmt: skip
            for j in np.flatnonzero(util < 0).tolist():
                util[j] = self.leader_util.get(int(ids[j]), -1.0)
            unknown = cand[util[cand] < 0]
            # utilities matter only when not every task fits: then the leader asks the
            # tasks whose utility it does not know yet, once per task
            ask = unknown if len(unknown) and not fits_all(on_cand, req[cand]) else unknown[:0]
        if len(ask):
            self.net.send(mt["shortage"], lead, ask)
            b = self.net.exchange().get(mt["shortage"])
            with eng.compute(_T):
                answer = self.t_util[b.dst]
            self.net.send(mt["bid"], b.dst, b.src, fields={"utility": answer})
            b = self.net.exchange().get(mt["bid"])
            with eng.compute(_S, work=work):
                util[b.src] = b.fields["utility"]
                learnt = np.asarray(b.fields["utility"]).tolist()
                self.leader_util.update(zip(ids[b.src].tolist(), learnt, strict=True))
        with eng.compute(_S, work=work):
            plan = churn_plan(
                on_cand,
                req[cand],
                np.maximum(util[cand], 0.0),
                time_limit=self.params.select_time,
                node_limit=self.params.select_nodes,
            )
            self.selections_unproven += int(plan is None or not plan.solved)
        if plan is None:  # nothing found in the budget: the lossless protocol carries on
            return Inbox(eng.round, {})
        keep = plan.keep
        out_tasks = self._send_selection(lead, cand, keep, was_live)
        ids = np.asarray(self.problem.task_ids, dtype=_I64)
        g = plan.group
        holder = cen.holder[g]
        words = encode(cen.types[cen.type[g]], self.words)
        stand = np.where(cen.task[g] >= 0, ids[np.maximum(cen.task[g], 0)], -1)
        away = np.flatnonzero(holder != lead)
        order = away[np.argsort(holder[away], kind="stable")]
        dst, per_dst = np.unique(holder[order], return_counts=True)
        wt = warm_messages(self.words)
        self.net.send(
            wt["plan"],
            lead,
            dst,
            items={
                **{f"mask{w}": words[f"mask{w}"][order] for w in range(self.words)},
                "task": stand[order],
                "to": plan.to[order],
                "count": plan.count[order],
            },
            counts=per_dst,
        )
        inbox = self.net.exchange()
        self._apply_selection(inbox, lead, out_tasks)
        p = inbox.get(wt["plan"])
        mine = np.flatnonzero(holder == lead)
        pos = self.problem.task_index
        orders = (  # (holder, mask words..., standing task id, to, count) per order
            np.concatenate([p.dst[p.item_message()], holder[mine]]),
            *(
                np.concatenate([np.asarray(p.items[f"mask{w}"], _I64), words[f"mask{w}"][mine]])
                for w in range(self.words)
            ),
            np.concatenate([np.asarray(p.items["task"], _I64), stand[mine]]),
            np.concatenate([np.asarray(p.items["to"], _I64), plan.to[mine]]),
            np.concatenate([np.asarray(p.items["count"], _I64), plan.count[mine]]),
        )
        with eng.compute(_S, work=np.bincount(orders[0], minlength=S) + 1):
            src_l, dst_l, rob_l = [], [], []
            caps_code = encode(self.s_caps, self.words)
            taken = np.zeros(self.n, dtype=bool)
            for row_ in zip(*(o.tolist() for o in orders), strict=True):
                u, task_id, to, count = row_[0], row_[-3], row_[-2], row_[-1]
                j = pos[task_id] if task_id >= 0 else -1
                match = (self.s_member == u) & (self.s_conf == j) & ~taken
                for w in range(self.words):
                    match &= caps_code[f"mask{w}"] == row_[1 + w]
                robots = np.flatnonzero(match)[:count]
                taken[robots] = True
                self.s_member[robots] = -1
                if to < 0:
                    self.s_spare[robots] = u
                    continue
                src_l.append(u)
                dst_l.append(to)
                rob_l.append(robots)
                self.pushed += len(robots)
        if rob_l:  # one handover per (holder, service): a receiver keeps one copy per sender
            pair = np.asarray(src_l, dtype=_I64) * S + np.asarray(dst_l, dtype=_I64)
            pairs, which = np.unique(pair, return_inverse=True)
            per_pair = [
                np.concatenate([rob_l[k] for k in np.flatnonzero(which == i)])
                for i in range(len(pairs))
            ]
            robots = np.concatenate(per_pair)
            items = {"robot": robots, **encode(self.s_caps[robots], self.words)}
            self.net.send(
                mt["handover"], pairs // S, pairs % S, items=items,
                counts=[len(r) for r in per_pair],
            )  # fmt: skip
        return self.net.exchange()

    def _mode(self) -> str:
        """As the lossless protocol decides, except that a surplus with no shortage anywhere
        (every service heard every non-zero excess, and none is negative) is set aside at
        once: the flow could only push it around until the heights reach ``S``; and that a
        shortage goes to the leader's plan at once (:meth:`_select_phase`), not to the flow,
        whose pushes need not move the fewest robots."""
        if (self.s_view_x > 0).any() and not (self.s_view_x < 0).any():
            with self.engine.compute(_S):
                for u in np.flatnonzero(self.s_excess > 0):
                    out = self._give_up_order(int(u))[: int(self.s_excess[u])]
                    self.s_member[out] = -1
                    self.s_spare[out] = u
                self.s_excess[:] = 0
            return "assign"
        if not self.planned and (self.s_view_x < 0).any():
            return "drop"
        return super()._mode()

    def _memory(self) -> dict[str, Any]:
        out = super()._memory()
        out["census_rec"] = dict(self.census_rec)
        out["census_rob"] = dict(self.census_rob)
        out["leader_util"] = dict(self.leader_util)
        return out

    def _setup(self) -> None:
        """The agents' remembered state, and the messages of the agents the event concerns."""
        eng, mt, S, m = self.engine, self.mt, self.S, self.m
        mem: dict[str, Any] = self.warm.memory
        p = self.problem
        old_robots = np.asarray(mem["robot_ids"], dtype=_I64)
        old_tasks = np.asarray(mem["task_ids"], dtype=_I64)
        rpos = _positions(np.asarray(p.robot_ids), old_robots)  # old robot -> new position
        tpos = _positions(np.asarray(p.task_ids), old_tasks)  # old task -> new position
        alive = rpos >= 0
        reg = np.asarray(mem["registered"], dtype=_I64)
        old_task_id = np.asarray(mem["task_id"], dtype=_I64)
        old_tpos = np.where(
            old_task_id >= 0, _positions(np.asarray(p.task_ids), old_task_id), UNASSIGNED
        )
        # robots: their registration and task, as they remember them
        with eng.compute(_R):
            here = rpos[alive]
            self.r_service[here] = reg[alive]
            self.r_task[here] = np.where(reg[alive] >= 0, old_tpos[alive], UNASSIGNED)
            held = np.flatnonzero(self.r_service >= 0)  # a robot back with other services
            bad = held[~self.r_caps[held, self.r_service[held]]]  # registers afresh
            self.r_service[bad] = UNASSIGNED
            self.r_task[bad] = UNASSIGNED
            self.r_old_service = self.r_service.copy()
        # a task that left: one robot per (task, service) that staffed it tells the service
        gone = np.flatnonzero(alive & (old_task_id >= 0) & (old_tpos < 0) & (reg >= 0))
        key = old_task_id[gone] * S + reg[gone]
        _, first = np.unique(key, return_index=True)
        leave = gone[first]
        self.net.send(leave_message(), rpos[leave], reg[leave], fields={"task": old_task_id[leave]})
        # a task that arrived: its demand
        new_tasks = np.flatnonzero(~np.isin(np.asarray(p.task_ids), old_tasks, assume_unique=True))
        with eng.compute(_T, work=(self.t_req > 0).sum(1)):
            tj, ts = np.nonzero(self.t_req[new_tasks])
            tj = new_tasks[tj]
        self.net.send(mt["demand"], tj, ts, fields=self._demand_fields(tj, ts))
        # a robot not registered (joined, or released by the last run): it registers
        with eng.compute(_R):
            joins = np.flatnonzero(self.r_service < 0)
            pick = weighted_choice(self.rng, self.r_caps[joins].astype(float)).astype(_I64)
            self.r_service[joins] = pick
            self.r_task[joins] = UNASSIGNED
        self.net.send(mt["join"], joins, pick, fields=encode(self.r_caps[joins], self.words))
        self.net.exchange()
        # services: records of every present task (kept, or from the demands just heard),
        # utilities learnt before, every present robot registered; tasks: their rosters
        with eng.compute(_S, work=np.bincount(self.r_service, minlength=S) + 1):
            rj, rs = np.nonzero(self.t_req)
            q = len(rj)
            self.s_rec_task, self.s_rec_svc = rj.astype(_I64), rs.astype(_I64)
            self.s_rec_count = self.t_req[rj, rs].astype(_I64)
            self.s_rec_live = np.ones(q, dtype=bool)
            self.s_rec_dropped_here = np.zeros(q, dtype=bool)
            self.s_rec_index[:] = -1
            self.s_rec_index[rs, rj] = np.arange(q, dtype=_I64)
            util = np.full(q, np.nan)
            known = np.asarray(mem["utility_known"], dtype=float)
            kept = tpos >= 0
            if kept.any():
                table = np.full((m, S), np.nan)
                table[tpos[kept]] = known[kept]
                util = table[rj, rs]
            self.s_rec_util = util
            self.s_demand = np.bincount(rs, weights=self.s_rec_count, minlength=S).astype(_I64)
            self.s_member[:] = self.r_service
            self.s_caps[:] = self.r_caps
            self.s_conf[:] = self.r_task
        with eng.compute(_T):
            on = self.r_task >= 0
            np.add.at(self.t_got, (self.r_task[on], self.r_service[on]), 1)
            self.t_roster[on] = self.r_task[on]
            self.t_roster_svc[on] = self.r_service[on]
        self.r_heard[:] = self.s_demand
        self.registry = self.s_member.copy()

    def _registered(self) -> NDArray[np.int64]:
        return self.registry

    def _staffing(
        self, s: int, confirmed_at: NDArray[np.int64]
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.int64]]:
        """Service ``s``'s staffing of its live tasks (whole tasks only, in record order) from
        its registrations: the robots it holds, which of them keep their task (a robot whose
        task ``s`` confirmed, ``confirmed_at[robot] == s``, while the task has room), and the
        slots per task left to fill."""
        mem = np.flatnonzero(self.s_member == s)
        recs = np.flatnonzero(self.s_rec_live & (self.s_rec_svc == s))
        counts = self.s_rec_count[recs]
        fits = np.cumsum(counts) <= len(mem)
        recs, counts = recs[fits], counts[fits]
        quota = np.zeros(self.m, dtype=_I64)
        quota[self.s_rec_task[recs]] = counts
        conf = self.s_conf[mem]
        stay = np.zeros(len(mem), dtype=bool)
        ok = (conf >= 0) & (confirmed_at[mem] == s)
        if ok.any():  # confirmed robots keep their task while it has room
            idx = np.flatnonzero(ok)
            order = idx[np.argsort(conf[idx], kind="stable")]
            ct = conf[order]
            rank = np.arange(len(order)) - np.searchsorted(ct, ct, side="left")
            stay[order[rank < quota[ct]]] = True
            np.subtract.at(quota, conf[stay], 1)
        return mem, stay, quota

    def _finish(self) -> None:
        """Incremental staffing: a robot keeps its task while the task has room for it at its
        service; only changed robots and changed (service, task) rosters are told."""
        eng, mt, S, m = self.engine, self.mt, self.S, self.m
        new_task = np.full(self.n, UNASSIGNED, dtype=_I64)
        with eng.compute(_S, work=self._members() + 1):
            for s in range(S):
                mem, stay, quota = self._staffing(s, self.r_old_service)
                conf = self.s_conf[mem]
                new_task[mem[stay]] = conf[stay]
                free = self.rng.permutation(mem[~stay])
                slots = np.repeat(np.arange(m, dtype=_I64), quota)
                new_task[free[: len(slots)]] = slots
            spare = np.flatnonzero(self.s_spare >= 0)
            holder = np.where(self.s_member >= 0, self.s_member, self.s_spare)
            changed = (new_task != self.s_conf) | ((new_task >= 0) & (holder != self.r_old_service))
            assign = np.flatnonzero(changed & (new_task >= 0))
            release = np.flatnonzero(changed & (new_task < 0) & (self.s_conf >= 0))
            self.registry = holder.copy()  # every present robot stays registered
            # rosters: the (service, task) pairs whose robots changed
            before = self.s_conf >= 0
            touched = np.zeros((m, S), dtype=bool)
            touched[self.s_conf[before & changed], self.r_old_service[before & changed]] = True
            touched[new_task[assign], holder[assign]] = True
            self.s_conf = new_task.copy()
            self.s_member[spare] = self.s_spare[spare]  # idle robots stay registered
            self.s_spare[:] = -1
            tj, ts = np.nonzero(touched)
            rost = [
                np.flatnonzero((new_task == j) & (holder == s)) for j, s in zip(tj, ts, strict=True)
            ]
        self.net.send(mt["assign"], holder[assign], assign, fields={"task": new_task[assign]})
        self.net.send(mt["release"], holder[release], release)
        cat = np.concatenate
        self.net.send(
            mt["roster"],
            ts,
            tj,
            items={"robot": cat(rost) if rost else np.zeros(0, _I64)},
            counts=[len(r) for r in rost],
        )
        inbox = self.net.exchange()
        a, ro, rel = inbox.get(mt["assign"]), inbox.get(mt["roster"]), inbox.get(mt["release"])
        with eng.compute(_R):
            self.r_task[a.dst] = a.fields["task"]
            self.r_service[a.dst] = a.src
            self.r_task[rel.dst] = UNASSIGNED  # still registered with its service
        with eng.compute(_T, work=np.bincount(ro.dst, minlength=m) if len(ro) else None):
            self.t_got[ro.dst, ro.src] = ro.counts
            robots = np.asarray(ro.items["robot"], dtype=_I64)
            msg = ro.item_message()
            heard = np.zeros((m, S), dtype=bool)
            heard[ro.dst, ro.src] = True
            listed = np.flatnonzero(self.t_roster >= 0)
            stale = listed[heard[self.t_roster[listed], self.t_roster_svc[listed]]]
            self.t_roster[stale] = UNASSIGNED  # a new roster replaces the pair's old one
            self.t_roster[robots] = ro.dst[msg]
            self.t_roster_svc[robots] = ro.src[msg]
            complete = (self.t_got == self.t_req).all(axis=1) & ~self.t_dropped
            bad = np.flatnonzero((self.t_roster >= 0) & ~complete[np.maximum(self.t_roster, 0)])
        self.net.send(mt["dismiss"], self.t_roster[bad], bad)
        b = self.net.exchange().get(mt["dismiss"])
        with eng.compute(_R):
            self.r_task[b.dst] = UNASSIGNED


def _positions(ids: NDArray[np.int64], query: NDArray[np.int64]) -> NDArray[np.int64]:
    """The position of each ``query`` id in ``ids`` (``-1`` where absent)."""
    if not len(ids):
        return np.full(len(query), -1, dtype=_I64)
    order = np.argsort(ids, kind="stable")
    ranked = ids[order]
    at = np.minimum(np.searchsorted(ranked, query), len(ids) - 1)
    return np.where(ranked[at] == query, order[at], -1).astype(_I64)


def _dict_arrays(
    table: Mapping[Any, Any], width: int, values: int
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """A census kept as a dict (key tuple -> value or tuple of values) as two arrays: the
    keys, ``width`` columns, and the values as floats, ``values`` columns."""
    keys = np.asarray(list(table.keys()), dtype=_I64).reshape(len(table), width)
    vals = np.asarray(list(table.values()), dtype=float).reshape(len(table), values)
    return keys, vals


def _changes(
    old_keys: NDArray[np.int64],
    old_vals: NDArray[np.float64],
    new_keys: NDArray[np.int64],
    new_vals: NDArray[np.float64],
    retract: tuple[float, ...],
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The difference from the census ``old`` to ``new`` (keys unique in each), in key order:
    every key of ``new`` whose value is not the one ``old`` has, and every key of ``old``
    absent from ``new`` with the value ``retract``."""
    both = np.concatenate([old_keys, new_keys])
    uniq, inv, _ = unique_rows(both)
    u = len(uniq)
    at_old = np.full(u, -1, dtype=_I64)
    at_old[inv[: len(old_keys)]] = np.arange(len(old_keys), dtype=_I64)
    at_new = np.full(u, -1, dtype=_I64)
    at_new[inv[len(old_keys) :]] = np.arange(len(new_keys), dtype=_I64)
    vals = np.empty((u, new_vals.shape[1]), dtype=float)
    has_new = at_new >= 0
    vals[has_new] = new_vals[at_new[has_new]]
    vals[~has_new] = retract
    same = has_new & (at_old >= 0)
    same[same] = (old_vals[at_old[same]] == new_vals[at_new[same]]).all(axis=1)
    out = ~same
    return uniq[out].astype(_I64), vals[out]

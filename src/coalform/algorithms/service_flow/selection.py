"""Shortage and task selection (docs/service-flow.md, "When the demand cannot all be met"):
the leader's exact selection (``drop=exact``), the greedy drop rules (``cheapest``, ``cover``),
re-admission of dropped tasks and the recall of idle robots that starts a new flow problem."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.arrays import unique_rows, weighted_choice
from coalform.algorithms.service_flow.flow import FlowPulses
from coalform.algorithms.service_flow.messages import decode, encode
from coalform.allocation import UNASSIGNED
from coalform.network.batch import Batch
from coalform.network.engine import Inbox
from coalform.network.message import AgentKind

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE


class Selection(FlowPulses):
    """Drop phases, the leader's selection, re-admission, recall."""

    def _drop_phase(self) -> Inbox:
        """Short services learn their tasks' utilities (asked once) and drop tasks: the single
        cheapest per missing slot over all short services (``drop=cheapest``), or at every
        short service the cheapest ones covering its shortage (``drop=cover``)."""
        eng, mt, S = self.engine, self.mt, self.S
        self.drop_phases += 1
        self.greedy_phases += 1
        rule = "cheapest" if self.exact else self.params.drop  # exact falls back to cheapest
        short = self.s_demand - self._members()
        with eng.compute(_S):
            rec = np.flatnonzero(
                self.s_rec_live & (short[self.s_rec_svc] > 0) & np.isnan(self.s_rec_util)
            )
        self.net.send(mt["shortage"], self.s_rec_svc[rec], self.s_rec_task[rec])
        b = self.net.exchange().get(mt["shortage"])
        with eng.compute(_T):  # each asked task answers with its own utility
            util = self.t_util[b.dst]
        self.net.send(mt["bid"], b.dst, b.src, fields={"utility": util})
        b = self.net.exchange().get(mt["bid"])
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            self.s_rec_util[self.s_rec_index[b.dst, b.src]] = b.fields["utility"]
            cand_s, cand_t, cand_x, drop_src, drop_dst = [], [], [], [], []
            for s in np.flatnonzero(short > 0):
                recs = np.flatnonzero(self.s_rec_live & (self.s_rec_svc == s))
                score = self.s_rec_util[recs] / self.s_rec_count[recs]
                order = np.lexsort((self.s_rec_task[recs], score))
                if rule == "cheapest":
                    cand_s.append(s)
                    cand_t.append(self.s_rec_task[recs[order[0]]])
                    cand_x.append(score[order[0]])
                    continue
                cum = np.cumsum(self.s_rec_count[recs][order])
                chosen = recs[order[: int(np.searchsorted(cum, short[s])) + 1]]
                drop_src.append(np.full(len(chosen), s, dtype=_I64))
                drop_dst.append(self.s_rec_task[chosen])
        if rule == "cheapest":
            src = np.asarray(cand_s, dtype=_I64)
            f = {"task": np.asarray(cand_t, dtype=_I64), "score": np.asarray(cand_x)}
            self.net.multicast(mt["candidate"], src, fields=f)
            b = self.net.exchange().get(mt["candidate"])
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
            self._dropped_anew(ddst)
            np.subtract.at(self.s_demand, dsrc, self.s_rec_count[recs])
        self.net.send(mt["drop"], dsrc, ddst)
        b = self.net.exchange().get(mt["drop"])
        with eng.compute(_T):  # a dropped task tells its other services to forget it
            new = np.unique(b.dst[~self.t_dropped[b.dst]])
            self.t_dropped[new] = True
            self.dropped += len(new)
            need = self.t_req[new] > 0
            told = np.zeros((self.m, S), dtype=bool)
            told[b.dst, b.src] = True
            need &= ~told[new]
            wj, ws = np.nonzero(need)
        self.net.send(mt["withdraw"], new[wj], ws)
        return self.net.exchange()

    def _unspare(self) -> None:
        """drop=exact: the services take their spare robots back into the flow (a new flow
        problem starts at heights 0, valid only with every robot in the network)."""
        spare = np.flatnonzero(self.s_spare >= 0)
        self.s_member[spare] = self.s_spare[spare]
        self.s_spare[spare] = -1

    def _select_phase(self) -> Inbox:
        """``drop=exact``: the leader service (service 0) chooses the tasks to staff.

        Every other service sends it its demand records (task, count, utility, live) and the
        robots it holds (registered or spare) counted by service set. The leader solves the
        selection exactly (:func:`coalform.optimum.selection_program`: the best set of tasks
        these robots can staff at once), tells every service which tasks are left out, and
        tells each task whose status changed (``drop`` or ``readmit``). Every service then
        starts a new flow problem: demand of the live tasks, heights 0, spares back in. The
        selection is feasible for the robots counted, so the flow saturates it.

        The leader needs every task's utility: :meth:`_learn_utilities` asks those not known
        yet (``shortage`` / ``bid``, once per record). A selection that changes nothing (a
        census that missed robots the flow cannot reach) marks the selection ``stale``: the
        next drop phase uses the greedy rule instead, so the run always makes progress.
        """
        from coalform.optimum.selection import selection_program  # scipy, loaded on first use

        eng, S = self.engine, self.S
        lead = 0
        self.drop_phases += 1
        self.selections += 1
        self._learn_utilities()
        census = self._send_census(lead)
        work = np.zeros(S)
        work[lead] = 1.0
        with eng.compute(_S, work=work):  # the leader alone: its own records and the census
            req, util, was_live, types, tcount = self._leader_view(lead, census)
            cand = np.flatnonzero(req.any(axis=1))
            keep, _, solved, _ = selection_program(
                types.astype(bool),
                tcount,
                req[cand],
                util[cand],
                time_limit=self.params.select_time,
                node_limit=self.params.select_nodes,
            )
            self.selections_unproven += int(not solved)
            # nothing found in the budget, or a selection that changes nothing: the next drop
            # phase uses the greedy rule
            self.stale = keep is None or bool(np.array_equal(keep, was_live[cand]))
        if keep is None or self.stale:
            return Inbox(eng.round, {})
        out_tasks = self._send_selection(lead, cand, keep, was_live)
        inbox = self.net.exchange()
        self._apply_selection(inbox, lead, out_tasks)
        return Inbox(eng.round, {})

    def _send_selection(
        self,
        lead: int,
        cand: NDArray[np.int64],
        keep: NDArray[np.bool_],
        was_live: NDArray[np.bool_],
    ) -> NDArray[np.int64]:
        """The leader tells every other service the tasks of ``cand`` left out (``select``)
        and each task agent whose task it drops or re-admits; returns the tasks left out."""
        mt, S = self.mt, self.S
        out_tasks = cand[~keep]
        to_drop = cand[~keep & was_live[cand]]
        to_readmit = cand[keep & ~was_live[cand]]
        peers = np.setdiff1d(np.arange(S, dtype=_I64), [lead])
        self.net.send(
            mt["select"],
            lead,
            peers,
            items={"task": np.tile(out_tasks, len(peers))},
            counts=np.full(len(peers), len(out_tasks)),
        )
        self.net.send(mt["drop"], lead, to_drop)
        self.net.send(mt["readmit"], lead, to_readmit)
        return out_tasks

    def _apply_selection(self, inbox: Inbox, lead: int, out_tasks: NDArray[np.int64]) -> None:
        """Every service that heard the leader's selection (``select``; the leader itself,
        which chose ``out_tasks``) marks its records of the tasks left out not live, sets its
        demand from its live records and starts its heights again; each task agent told
        ``drop`` or ``readmit`` records it."""
        eng, mt, S, m = self.engine, self.mt, self.S, self.m
        b = inbox.get(mt["select"])
        with eng.compute(_S):  # every service that heard the selection applies it
            out = np.zeros((S, m), dtype=bool)
            if len(b):
                out[b.dst[b.item_message()], np.asarray(b.items["task"], _I64)] = True
            out[lead, out_tasks] = True
            told = np.zeros(S, dtype=bool)
            told[b.dst] = True
            told[lead] = True
            recs = np.flatnonzero(told[self.s_rec_svc])
            self.s_rec_live[recs] = ~out[self.s_rec_svc[recs], self.s_rec_task[recs]]
            self.s_rec_dropped_here[recs] = False
            live_w = np.where(self.s_rec_live, self.s_rec_count, 0)
            demand = np.bincount(self.s_rec_svc, weights=live_w, minlength=S).astype(_I64)
            self.s_demand = np.where(told, demand, self.s_demand)
            self.s_height[told] = 0
            self.s_view_h[told] = 0
            self._unspare()
        d, a = inbox.get(mt["drop"]), inbox.get(mt["readmit"])
        with eng.compute(_T):
            fresh = d.dst[~self.t_dropped[d.dst]]
            self.dropped += len(np.unique(fresh))
            self.t_dropped[d.dst] = True
            self.readmitted += int((self.t_dropped[a.dst]).sum())
            self.t_dropped[a.dst] = False

    def _send_census(self, lead: int) -> tuple[Any, ...]:
        """Every other service sends the leader its demand records and its robots counted by
        service set (``sf-census``, ``sf-census-robots``); returns what the leader's view is
        built from (:meth:`_leader_view`)."""
        eng, mt, S = self.engine, self.mt, self.S
        # the census: each service its demand records and its robots by service set
        with eng.compute(_S, work=np.bincount(self.s_rec_svc, minlength=S) + 1):
            order = np.argsort(self.s_rec_svc, kind="stable")
            order = order[self.s_rec_svc[order] != lead]
            rsvc = self.s_rec_svc[order]
            groups, per, away = self._robot_groups(lead)
        senders, rec_counts = np.unique(rsvc, return_counts=True)
        self.net.send(
            mt["census"],
            senders,
            lead,
            items={
                "task": self.s_rec_task[order],
                "count": self.s_rec_count[order],
                "utility": self.s_rec_util[order],
                "live": self.s_rec_live[order],
            },
            counts=rec_counts,
        )
        rob_src, rob_counts = np.unique(groups[away, 0], return_counts=True)
        self.net.send(
            mt["census-robots"],
            rob_src,
            lead,
            items={
                **{f"mask{w}": groups[away, 1 + w] for w in range(self.words)},
                "count": per[away],
            },
            counts=rob_counts,
        )
        inbox = self.net.exchange()
        c, r = inbox.get(mt["census"]), inbox.get(mt["census-robots"])
        return c, r, groups, per, away

    def _robot_groups(
        self, lead: int, stand: NDArray[np.int64] | None = None
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """Each service's robots (registered or spare) counted by group: rows (holder, mask
        words..., and ``stand[robot]`` when given), their counts, and which rows are held away
        from the leader ``lead``."""
        held = np.flatnonzero((self.s_member >= 0) | (self.s_spare >= 0))
        holder = np.where(self.s_member[held] >= 0, self.s_member[held], self.s_spare[held])
        masks = encode(self.s_caps[held], self.words)
        cols = [holder] + [masks[f"mask{w}"] for w in range(self.words)]
        if stand is not None:
            cols.append(stand[held])
        groups, _, per = unique_rows(np.stack(cols, axis=1))
        return groups, per, groups[:, 0] != lead

    def _leader_view(
        self, lead: int, census: tuple[Any, ...]
    ) -> tuple[
        NDArray[np.int64],
        NDArray[np.float64],
        NDArray[np.bool_],
        NDArray[np.bool_],
        NDArray[np.int64],
    ]:
        """The leader's view from its own records and the census: per task the requirements,
        the utility and whether it was live; the robot types and their counts."""
        S = self.S
        c, r, groups, per, away = census
        mine = self.s_rec_svc == lead
        c_svc = c.src[c.item_message()] if len(c) else np.zeros(0, dtype=_I64)
        records = (
            np.concatenate([np.asarray(c.items["task"], _I64), self.s_rec_task[mine]]),
            np.concatenate([c_svc.astype(_I64), np.full(int(mine.sum()), lead, _I64)]),
            np.concatenate([np.asarray(c.items["count"], _I64), self.s_rec_count[mine]]),
            np.concatenate([np.asarray(c.items["utility"], float), self.s_rec_util[mine]]),
            np.concatenate([np.asarray(c.items["live"], bool), self.s_rec_live[mine]]),
        )
        own = groups[~away]
        words = range(self.words)
        heard = {f"mask{w}": np.asarray(r.items[f"mask{w}"], _I64) for w in words}
        kept = {f"mask{w}": own[:, 1 + w] for w in words}
        caps = np.concatenate([decode(heard, S, self.words), decode(kept, S, self.words)])
        cnt = np.concatenate([np.asarray(r.items["count"], _I64), per[~away].astype(_I64)])
        return self._census_view(records, caps, cnt)

    def _census_view(
        self,
        records: tuple[NDArray[Any], ...],
        caps: NDArray[np.bool_],
        counts: NDArray[np.int64],
    ) -> tuple[
        NDArray[np.int64],
        NDArray[np.float64],
        NDArray[np.bool_],
        NDArray[np.bool_],
        NDArray[np.int64],
    ]:
        """The leader's view from a census, whatever its source: ``records`` the demand
        records ``(task, service, count, utility, live)`` as arrays, ``caps`` and ``counts``
        the robots counted by service set. Returns per task the requirements, the utility and
        whether it was live; the robot types and their counts."""
        S, m = self.S, self.m
        tasks, svcs, counts_, utils, live = records
        req = np.zeros((m, S), dtype=_I64)
        req[tasks, svcs] = counts_
        util = np.zeros(m)
        util[tasks] = utils
        was_live = np.zeros(m, dtype=bool)
        was_live[tasks] = True
        was_live[tasks[~live]] = False
        types, inv, _ = unique_rows(caps)
        tcount = np.bincount(inv, weights=counts, minlength=len(types)).astype(_I64)
        return req, util, was_live, types, tcount

    def _dropped_anew(self, tasks: NDArray[np.int64]) -> None:
        """Tasks just dropped by the greedy rule (nothing more to note on the lossless
        protocol: each dropped task is tried once)."""

    def _learn_utilities(self) -> None:
        """The services ask the utilities they do not know yet (``shortage`` / ``bid``)."""
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S):
            rec = np.flatnonzero(np.isnan(self.s_rec_util))
        self.net.send(mt["shortage"], self.s_rec_svc[rec], self.s_rec_task[rec])
        b = self.net.exchange().get(mt["shortage"])
        with eng.compute(_T):
            util = self.t_util[b.dst]
        self.net.send(mt["bid"], b.dst, b.src, fields={"utility": util})
        b = self.net.exchange().get(mt["bid"])
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            self.s_rec_util[self.s_rec_index[b.dst, b.src]] = b.fields["utility"]

    def _recall_weights(
        self, b: Batch, idle: NDArray[np.int64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Each idle robot's weights over its services from the recall broadcasts ``b``
        (``recalled``) and from the setup's open broadcasts (``opened``); every robot heard the
        same ones."""
        heard = np.zeros(self.S)
        heard[b.src] = b.fields["demand"]
        recalled: NDArray[np.float64] = self.r_caps[idle] * heard
        opened: NDArray[np.float64] = self.r_caps[idle] * self.r_heard.astype(float)
        return recalled, opened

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
        self.net.multicast(mt["candidate"], src_a, fields=f)
        inbox = self.net.exchange()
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
        self.net.send(mt["readmit"], mine, chosen)
        b = self.net.exchange().get(mt["readmit"])
        with eng.compute(_T):  # the task asks its other services to take it back
            told = np.zeros(S, dtype=bool)
            told[b.src] = True
            self.t_dropped[chosen] = False
            others = np.flatnonzero((self.t_req[chosen] > 0) & ~told)
        self.net.send(mt["reinstate"], chosen, others)
        b = self.net.exchange().get(mt["reinstate"])
        with eng.compute(_S):
            # a record still live (its withdraw never came, or a re-hosted service rebuilt it
            # live) already counts in the demand; a service without the record has none
            recs = self.s_rec_index[b.dst, b.src]
            recs = recs[(recs >= 0) & ~self.s_rec_live[np.maximum(recs, 0)]]
            self.s_rec_live[recs] = True
            np.add.at(self.s_demand, self.s_rec_svc[recs], self.s_rec_count[recs])
        return chosen, self._recall()

    def _recall(self) -> Inbox:
        """A new flow problem: heights 0 everywhere, the short services recall the idle robots,
        and every idle robot offering a service in demand registers again. Returns the inbox
        holding the registrations."""
        eng, mt = self.engine, self.mt
        with eng.compute(_S):
            # heights 0 everywhere are a valid labelling again
            self.s_height[:] = 0
            self.s_view_h[:] = 0
            self._unspare()
            short = self.s_demand - self._members()
            calling = np.flatnonzero(short > 0)
        self.net.broadcast(mt["recall"], calling, fields={"demand": short[calling]})
        b = self.net.exchange().get(mt["recall"])
        # each idle robot, from its own services and what it heard (this recall and the open
        # broadcasts of the setup): every idle robot offering a service in demand registers
        # again, not only those offering a recalling service. The reset heights are a valid
        # labelling only if no idle robot is left out: one offering only a full service v is an
        # augmenting path (idle robot -> v -> ... -> short service) that the flow would never
        # see. A robot offering a recalling service joins one of those, in proportion to the
        # shortfall; any other joins one of its open services, in proportion to D_s heard at
        # the setup (the flow pushes it on, or releases it again at height S).
        with eng.compute(_R):
            idle = np.flatnonzero(self.r_service == UNASSIGNED)
            recalled, opened = self._recall_weights(b, idle)
            direct = recalled.sum(axis=1) > 0
            weight = np.where(direct[:, None], recalled, opened)
            choice = weighted_choice(self.rng, weight)
            go = choice >= 0
            joins, choice = idle[go], choice[go]
            self.r_service[joins] = choice
        self.net.send(mt["join"], joins, choice, fields=encode(self.r_caps[joins], self.words))
        inbox = self.net.exchange()
        self._joins_unacked()
        return inbox

    def _forced_drop(self, task: int) -> Inbox:
        """The task being tried cannot be staffed with the rest: every service forgets it (all
        know which task it is) and the first of them tells the task."""
        eng = self.engine
        with eng.compute(_S):
            recs = np.flatnonzero(self.s_rec_live & (self.s_rec_task == task))
            self.s_rec_live[recs] = False
            self.s_rec_dropped_here[recs[:1]] = True
            np.subtract.at(self.s_demand, self.s_rec_svc[recs], self.s_rec_count[recs])
        self.net.send(self.mt["drop"], self.s_rec_svc[recs[:1]], task)
        b = self.net.exchange().get(self.mt["drop"])
        with eng.compute(_T):
            self.t_dropped[b.dst] = True
        return Inbox(eng.round, {})

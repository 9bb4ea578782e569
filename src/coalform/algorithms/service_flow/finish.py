"""Finish (docs/service-flow.md, "Finish"): the services fill their live tasks' slots, whole
tasks only, and tell every robot its task; the tasks check their rosters and an incomplete one
dismisses its robots. The lossless finish does it in one pass; the fault-tolerant one staffs
incrementally (confirmed robots stay, only changed robots are told, a silent robot is declared
failed) until nothing changes, then sends the rosters."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.base import RunResult
from coalform.algorithms.service_flow.selection import Selection
from coalform.allocation import UNASSIGNED, Allocation
from coalform.network.message import AgentKind

log = logging.getLogger("coalform.algorithms.service_flow")

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE


class Finish(Selection):
    """Staffing, rosters, dismissals, and the run's result."""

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
                extra = np.concatenate([mem[len(slots) :], np.flatnonzero(self.s_spare == s)])
                x_src.append(np.full(len(extra), s, dtype=_I64))
                x_dst.append(extra)
            self.s_spare[:] = -1  # spares are released with the surplus
        cat = np.concatenate
        self.net.send(mt["assign"], cat(a_src), cat(a_dst), fields={"task": cat(a_task)})
        self.net.send(
            mt["roster"], cat(r_src), cat(r_dst), items={"robot": cat(r_rob)}, counts=cat(r_cnt)
        )
        self.net.send(mt["release"], cat(x_src), cat(x_dst))
        inbox = self.net.exchange()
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
        self.net.send(mt["dismiss"], owner[bad], robots[bad])
        b = self.net.exchange().get(mt["dismiss"])
        with eng.compute(_R):
            self.r_task[b.dst] = UNASSIGNED
            self.r_service[b.dst] = UNASSIGNED

    def _staff(self) -> tuple[bool, bool]:
        """Incremental staffing (the fault-tolerant protocol's finish step): every service
        staffs its live tasks (whole tasks only) from its registrations, keeping the robots it
        already confirmed where they are, and tells only the robots whose task changes
        (``assign``) or that it no longer needs (``release``). A robot that never acknowledges
        its assignment is declared failed and leaves the registry (its task is then short and
        is repaired).

        Returns ``(stable, failed)``: nothing needed telling, and some robot was found silent.
        """
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S, work=self._members() + 1):
            a_src, a_dst, a_task, x_src, x_dst = ([] for _ in range(5))
            for s in range(S):
                mem = np.flatnonzero(self.s_member == s)
                recs = np.flatnonzero(self.s_rec_live & (self.s_rec_svc == s))
                counts = self.s_rec_count[recs]
                fits = np.cumsum(counts) <= len(mem)
                recs, counts = recs[fits], counts[fits]
                quota = np.zeros(self.m, dtype=_I64)
                quota[self.s_rec_task[recs]] = counts
                conf = self.s_conf[mem]
                stay = np.zeros(len(mem), dtype=bool)
                ok = conf >= 0
                if ok.any():  # confirmed robots keep their task while it has room
                    idx = np.flatnonzero(ok)
                    order = idx[np.argsort(conf[idx], kind="stable")]
                    ct = conf[order]
                    start = np.searchsorted(ct, ct, side="left")
                    rank = np.arange(len(order)) - start
                    stay[order[rank < quota[ct]]] = True
                    np.subtract.at(quota, conf[stay], 1)
                free = self.rng.permutation(mem[~stay])
                slots = np.repeat(np.arange(self.m, dtype=_I64), quota)
                used = free[: len(slots)]
                a_src.append(np.full(len(used), s, dtype=_I64))
                a_dst.append(used)
                a_task.append(slots[: len(used)])
                extra = np.concatenate([free[len(slots) :], np.flatnonzero(self.s_spare == s)])
                x_src.append(np.full(len(extra), s, dtype=_I64))
                x_dst.append(extra)
            self.s_spare[:] = -1  # spares are released with the surplus
        cat = np.concatenate
        asrc, adst, atask, xsrc, xdst = cat(a_src), cat(a_dst), cat(a_task), cat(x_src), cat(x_dst)
        if not len(adst) and not len(xdst):
            return True, False
        self.net.send(mt["assign"], asrc, adst, fields={"task": atask})
        self.net.send(mt["release"], xsrc, xdst)
        inbox = self.net.exchange()
        a, rel = inbox.get(mt["assign"]), inbox.get(mt["release"])
        with eng.compute(_R):
            self.r_task[a.dst] = a.fields["task"]
            self.r_service[a.dst] = a.src
            self.r_task[rel.dst] = UNASSIGNED
            self.r_service[rel.dst] = UNASSIGNED
        with eng.compute(_S):
            self.s_conf[adst] = atask
            self.s_conf[xdst] = UNASSIGNED
            self.s_member[xdst] = -1  # released: idle, until a recall
            lost = self.net.gave_up(mt["assign"])[1]
            self.s_member[lost] = -1
            self.s_conf[lost] = UNASSIGNED
            self.declared_failed[lost] = True
            self.repaired += len(lost)
        return False, bool(len(lost))

    def _roster(self, cap: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The fault-tolerant protocol's last steps: every service sends each of its tasks the
        robots it confirmed there; a task whose rosters do not add up to its requirements (only
        at the round cap) dismisses its robots. Returns the allocation: per robot its task and
        service, from the task agents' rosters."""
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S):
            held = np.flatnonzero((self.s_member >= 0) & (self.s_conf >= 0))
            svc, task = self.s_member[held], self.s_conf[held]
            order = np.lexsort((held, task, svc))
            held, svc, task = held[order], svc[order], task[order]
            key = svc * self.m + task
            uk, cnt = np.unique(key, return_counts=True)
        self.net.send(
            mt["roster"],
            uk // self.m,
            uk % self.m,
            items={"robot": held},
            counts=cnt,
        )
        ro = self.net.exchange().get(mt["roster"])
        self.net.deadline = cap
        with eng.compute(_T):
            robots = np.asarray(ro.items["robot"], dtype=_I64)
            msg = ro.item_message()
            owner, via = ro.dst[msg], ro.src[msg]
            got = np.zeros((self.m, S), dtype=_I64)
            np.add.at(got, (ro.dst, ro.src), ro.counts)
            complete = (got == self.t_req).all(axis=1) & ~self.t_dropped
            bad = ~complete[owner]
        self.net.send(mt["dismiss"], owner[bad], robots[bad])
        b = self.net.exchange().get(mt["dismiss"])
        with eng.compute(_R):
            self.r_task[b.dst] = UNASSIGNED
            self.r_service[b.dst] = UNASSIGNED
        task_of = np.full(self.n, UNASSIGNED, dtype=_I64)
        svc_of = np.full(self.n, UNASSIGNED, dtype=_I64)
        task_of[robots[~bad]] = owner[~bad]
        svc_of[robots[~bad]] = via[~bad]
        return task_of, svc_of

    def _result(
        self, task: NDArray[np.int64], service: NDArray[np.int64], cap_hit: bool
    ) -> RunResult:
        cap = self.params.max_rounds
        if cap_hit:
            log.info("service-flow stopped at the round cap (%d rounds)", cap)
        message = (
            f"round cap {cap} reached"
            if cap_hit
            else f"dropped {int(self.t_dropped.sum())} task(s)"
            if self.t_dropped.any()
            else ""
        )
        extras: dict[str, Any] = {
            "relabels": self.relabels,
            "pushed_registrations": self.pushed,
            "released_robots": self.released,
            "dropped_tasks": int(self.t_dropped.sum()),
            "drop_phases": self.drop_phases,
            "readmit_attempts": self.attempts,
            "readmitted_tasks": self.readmitted,
        }
        if self.exact:
            extras["selections"] = self.selections
            extras["selections_unproven"] = self.selections_unproven
        extras.update(self._extras())
        return RunResult(Allocation(task, service), cap_hit, message, extras, memory=self._memory())

    def _registered(self) -> NDArray[np.int64]:
        """Per robot, the service its registration is with after the run (``-1``: none). After
        a run from scratch only robots with a task are: the others were released."""
        return self.r_service.copy()

    def _memory(self) -> dict[str, Any]:
        """What the agents keep for a warm start (docs/service-flow.md, "Warm start"), by id:
        each robot's registration (:meth:`_registered`) and task, and the utilities each
        service has learnt (per task and service, NaN where unknown)."""
        util = np.full((self.m, self.S), np.nan)
        util[self.s_rec_task, self.s_rec_svc] = self.s_rec_util
        task_ids = np.asarray(self.problem.task_ids)
        return {
            "robot_ids": np.asarray(self.problem.robot_ids).copy(),
            "registered": self._registered(),
            "task_id": np.where(self.r_task >= 0, task_ids[np.maximum(self.r_task, 0)], -1),
            "task_ids": task_ids.copy(),
            "utility_known": util,
        }

    def _extras(self) -> dict[str, Any]:
        """The variant's own entries of ``RunResult.extras`` (none for the lossless one)."""
        return {}

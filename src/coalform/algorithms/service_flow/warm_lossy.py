"""Warm start on an unreliable deployment (docs/service-flow.md, "Warm start", "On a lossy or
faulty network"): the fault-tolerant protocol resumed from the agents' memory after a mission
event (the driver ``drivers.WarmFaultTolerantRun``), as ``drivers.WarmRun`` resumes the
lossless one.

The warm start's phases (:class:`~coalform.algorithms.service_flow.warm.WarmPhases`: the
event's messages only, the leader's census as a difference, robots without a task given up
first, a surplus without shortage set aside at once) run under the fault-tolerant driver, so
every step goes over the reliable layer (acknowledged, resent, deduplicated) and the repair
applies unchanged: a robot that never acknowledges its assignment is declared failed and its
slots repaired, a silent service agent is re-hosted and rebuilds its own state
(``recover=partial``). What this module adds is what the memory changes in the driver's last
steps:

* staffing is incremental: a robot keeps its task while the task has room for it at the
  service that confirmed it; ``assign`` goes only to robots whose task or service changes,
  ``release`` only to robots that lose their task, and idle robots stay registered (set aside)
  for the next event; one staffing whose assignments were all acknowledged ends the run;
* rosters are incremental: each service sends a task the roster of a (service, task) pair
  only when its robots changed, and the task agents keep the rosters they hold, so the
  allocation is read from what the task agents hold after the last roster step;
* a re-hosted service agent lost what it told its tasks and a re-hosted task agent what it
  was told: every roster of theirs is sent again, and the leader forgets the census of a
  re-hosted service (all of it when the leader itself was re-hosted).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.base import WarmStart
from coalform.algorithms.service_flow.params import ServiceFlowParams
from coalform.algorithms.service_flow.repair import FaultTolerance
from coalform.algorithms.service_flow.warm import WarmPhases
from coalform.allocation import UNASSIGNED
from coalform.network.engine import Engine, Inbox
from coalform.network.message import AgentKind
from coalform.problem.model import Problem

__all__ = ["WarmFaultTolerance"]

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE


class WarmFaultTolerance(WarmPhases, FaultTolerance):
    """The warm start's phases as the fault-tolerant protocol runs them, with incremental
    staffing and rosters (module docstring); the fault-tolerant driver runs them
    (``drivers.WarmFaultTolerantRun``)."""

    def __init__(
        self,
        problem: Problem,
        params: ServiceFlowParams,
        *,
        engine: Engine,
        rng: np.random.Generator,
        warm: WarmStart,
    ) -> None:
        super().__init__(problem, params, engine=engine, rng=rng, warm=warm)
        # robot -> the service that confirmed its task (its task stands only there)
        self.s_conf_svc = np.full(self.n, UNASSIGNED, dtype=_I64)
        # agents re-hosted in this run: their rosters are all sent again
        self.resend_svc = np.zeros(self.S, dtype=bool)
        self.resend_task = np.zeros(self.m, dtype=bool)
        self.final_task = np.full(self.n, UNASSIGNED, dtype=_I64)
        self.s_host = np.zeros(self.S, dtype=_I64)  # the service agents' robots (set up at _setup)
        # the next status exchange is a heartbeat (see _relabel_round): at once after an event
        changes = (warm.arrived_tasks, warm.left_tasks, warm.joined_robots, warm.failed_robots)
        self.beat_next = any(len(c) for c in changes)

    def _setup(self) -> None:
        """The warm start's setup over the reliable layer; a robot whose ``join`` was given up
        (its service's robot is down) is not registered."""
        super()._setup()
        lost, _ = self.net.gave_up(self.mt["join"])
        self.s_host = self.engine.host(_S, np.arange(self.S)).copy()  # known to every service
        with self.engine.compute(_R):
            self.r_service[lost] = UNASSIGNED
            # every robot knows the demands (the lossless warm start's robots do too): a robot
            # idle after a repair registers with a service in demand
            self.r_heard_own[:] = self.s_demand
        with self.engine.compute(_S):
            self.s_member[lost] = -1
            self.registry[lost] = -1
            self.s_conf_svc = np.where(self.s_conf >= 0, self.r_old_service, UNASSIGNED)
            # the new tasks' utilities, carried by their demands (fault-tolerant demands do)
            unknown = np.isnan(self.s_rec_util)
            self.s_rec_util[unknown] = self.t_util[self.s_rec_task[unknown]]

    def _relabel_round(self, full: bool = False) -> None:
        """A relabel round whose statuses come from every service (a heartbeat) when it is
        the first of a re-formation after a mission event (every agent takes part in it), or
        the first after the leader's plan: an event that ends in a shortage needs a heartbeat
        before the census (the leader must be alive, and every service whose census it needs)
        and another before the staffing, and these rounds carry them, so that neither costs a
        status exchange of its own. The phase every service concludes is the same (a service
        that sends no status is heard as zero excess). A warm start told of no change (no
        event) sends nothing unless something is short."""
        full = full or self.beat_next
        self.beat_next = False
        super()._relabel_round(full)

    def _select_phase(self) -> Inbox:
        planned = self.planned
        inbox = super()._select_phase()
        if not planned and self.planned:
            self.beat_next = True
        return inbox

    def _staff(self) -> tuple[bool, bool]:
        """Incremental staffing: every service staffs its live tasks (whole tasks only) from
        its registrations, keeping each robot it confirmed where it is while the task has room;
        it tells the robots whose task or service changes (``assign``) and those that lose
        their task (``release``); idle robots stay registered, set aside. A robot that never
        acknowledges its assignment is declared failed and leaves the registry.

        Returns ``(stable, failed)``: every assignment was acknowledged, and some robot was
        found silent (a repair follows)."""
        eng, mt, S, m = self.engine, self.mt, self.S, self.m
        with eng.compute(_S, work=self._members() + 1):
            a_src, a_dst, a_task = [], [], []
            for s in range(S):
                mem, stay, quota = self._plan(s)
                free = self.rng.permutation(mem[~stay])
                slots = np.repeat(np.arange(m, dtype=_I64), quota)
                used = free[: len(slots)]
                a_src.append(np.full(len(used), s, dtype=_I64))
                a_dst.append(used)
                a_task.append(slots[: len(used)])
                idle = free[len(slots) :]
                self.s_member[idle] = -1  # registered, set aside until the next event
                self.s_spare[idle] = s
            cat = np.concatenate
            asrc, adst, atask = cat(a_src), cat(a_dst), cat(a_task)
            xdst = np.flatnonzero((self.s_spare >= 0) & (self.s_conf >= 0))  # lose their task
            xsrc = self.s_spare[xdst]
        if not len(adst) and not len(xdst):
            return True, False
        self.net.send(mt["assign"], asrc, adst, fields={"task": atask})
        self.net.send(mt["release"], xsrc, xdst)
        inbox = self.net.exchange()
        a, rel = inbox.get(mt["assign"]), inbox.get(mt["release"])
        with eng.compute(_R):
            self.r_task[a.dst] = a.fields["task"]
            self.r_service[a.dst] = a.src
            self.r_task[rel.dst] = UNASSIGNED  # still registered with its service
        with eng.compute(_S):
            self.s_conf[adst] = atask
            self.s_conf_svc[adst] = asrc
            self.s_conf[xdst] = UNASSIGNED
            self.s_conf_svc[xdst] = UNASSIGNED
            lost = self.net.gave_up(mt["assign"])[1]
            self.s_member[lost] = -1
            self.s_conf[lost] = UNASSIGNED
            self.s_conf_svc[lost] = UNASSIGNED
            self.declared_failed[lost] = True
            self.repaired += len(lost)
        return not len(lost), bool(len(lost))

    def _plan(self, s: int) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.int64]]:
        """Service ``s``'s staffing (:meth:`~WarmPhases._staffing`), a robot keeping its task
        only at the service that confirmed it."""
        return self._staffing(s, self.s_conf_svc)

    def _settled(self) -> bool:
        """Every service's robots stand where its live tasks need them: no slot to fill, no
        robot to release (a staffing that sends nothing needs no heartbeat before it)."""
        with self.engine.compute(_S, work=self._members() + 1):
            for s in range(self.S):
                mem, stay, quota = self._plan(s)
                if quota.any() or (self.s_conf[mem[~stay]] >= 0).any():
                    return False
            return not ((self.s_spare >= 0) & (self.s_conf >= 0)).any()

    def _roster(self, cap: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Incremental rosters: each service sends a task the roster of every (service, task)
        pair whose robots changed (all of them for re-hosted agents; an empty roster clears a
        pair), the task agents replace those pairs, and a task whose rosters do not add up to
        its requirements dismisses its robots. Returns the allocation the task agents hold."""
        eng, mt, S, m = self.engine, self.mt, self.S, self.m
        with eng.compute(_S):
            staffed = (self.s_member >= 0) & (self.s_conf >= 0)
            cur_t = np.where(staffed, self.s_conf, UNASSIGNED)
            cur_s = np.where(staffed, self.s_member, UNASSIGNED)
            # what each service last told its tasks: what they hold, unless either was re-hosted
            moved = np.flatnonzero((cur_t != self.t_roster) | (cur_s != self.t_roster_svc))
            touched = np.zeros((m, S), dtype=bool)
            old = moved[self.t_roster[moved] >= 0]
            touched[self.t_roster[old], self.t_roster_svc[old]] = True
            new = moved[cur_t[moved] >= 0]
            touched[cur_t[new], cur_s[new]] = True
            again = self.resend_svc[self.s_rec_svc] | self.resend_task[self.s_rec_task]
            touched[self.s_rec_task[again], self.s_rec_svc[again]] = True
            tj, ts = np.nonzero(touched)
            pair = tj * S + ts  # ascending
            key = np.where(staffed, cur_t * S + cur_s, -1)
            listed = np.flatnonzero(np.isin(key, pair))
            listed = listed[np.argsort(key[listed], kind="stable")]
            per = np.searchsorted(key[listed], pair, side="right") - np.searchsorted(
                key[listed], pair, side="left"
            )
        self.net.send(mt["roster"], ts, tj, items={"robot": listed}, counts=per)
        ro = self.net.exchange().get(mt["roster"])
        self.net.deadline = cap
        with eng.compute(_T, work=np.bincount(ro.dst, minlength=m) if len(ro) else None):
            heard = np.zeros((m, S), dtype=bool)
            heard[ro.dst, ro.src] = True
            held = np.flatnonzero(self.t_roster >= 0)
            stale = held[heard[self.t_roster[held], self.t_roster_svc[held]]]
            self.t_roster[stale] = UNASSIGNED  # a new roster replaces the pair's old one
            self.t_roster_svc[stale] = UNASSIGNED
            robots = np.asarray(ro.items["robot"], dtype=_I64)
            msg = ro.item_message()
            self.t_roster[robots] = ro.dst[msg]
            self.t_roster_svc[robots] = ro.src[msg]
            on = self.t_roster >= 0
            got = np.zeros((m, S), dtype=_I64)
            np.add.at(got, (self.t_roster[on], self.t_roster_svc[on]), 1)
            self.t_got = got
            complete = (got == self.t_req).all(axis=1) & ~self.t_dropped
            bad = np.flatnonzero(on & ~complete[np.maximum(self.t_roster, 0)])
        self.net.send(mt["dismiss"], self.t_roster[bad], bad)
        b = self.net.exchange().get(mt["dismiss"])
        with eng.compute(_R):
            self.r_task[b.dst] = UNASSIGNED
        with eng.compute(_T):
            self.t_roster[bad] = UNASSIGNED
            self.t_roster_svc[bad] = UNASSIGNED
        task_of = self.t_roster.copy()
        svc_of = np.where(task_of >= 0, self.t_roster_svc, UNASSIGNED)
        self.final_task = task_of
        return task_of, svc_of

    def _recover(self, dead: NDArray[np.int64], moved: NDArray[np.int64]) -> Inbox:
        """The fault-tolerant recovery, plus what the memory adds: the robots that hosted the
        silent services are down as well (declared failed: they leave the registries, their
        slots are repaired), the re-hosted task agents lost the rosters they held, the
        re-hosted services what they told (both are sent again at the end), and the leader
        forgets the census of every re-hosted service."""
        down_hosts = self.s_host[dead]
        self.s_host = self.engine.host(_S, np.arange(self.S)).copy()
        with self.engine.compute(_S):
            self.s_member[down_hosts] = -1
            self.s_spare[down_hosts] = -1
            self.s_conf[down_hosts] = UNASSIGNED
            self.s_conf_svc[down_hosts] = UNASSIGNED
            self.declared_failed[down_hosts] = True
        with self.engine.compute(_T):
            lost = np.isin(self.t_roster, moved)
            self.t_roster[lost] = UNASSIGNED
            self.t_roster_svc[lost] = UNASSIGNED
            self.t_got[moved] = 0
        with self.engine.compute(_S):
            self.resend_svc[dead] = True
            self.resend_task[moved] = True
            gone = np.isin(self.s_member, dead) | np.isin(self.s_spare, dead)
            self.s_conf_svc[gone] = UNASSIGNED
            lead_lost = bool((dead == 0).any())
            down = set(dead.tolist())
            for k in [k for k in self.census_rec if lead_lost or k[0] in down]:
                del self.census_rec[k]
            for g in [g for g in self.census_rob if lead_lost or g[0] in down]:
                del self.census_rob[g]
            if lead_lost:  # the re-hosted leader knows no task's utility yet
                self.leader_util = {}
        return super()._recover(dead, moved)

    def _leader_census(self, lead: int, census: tuple[Any, ...]) -> Any:
        """The leader's census as the warm start builds it (for its plan and for the
        selection), without the census records of tasks no longer in the mission (their
        retraction was lost with a service that went silent, e.g. cut off by crashed
        relays)."""
        present = set(np.asarray(self.problem.task_ids).tolist())
        for k in [k for k in self.census_rec if k[1] not in present]:
            del self.census_rec[k]
        return super()._leader_census(lead, census)

    def _registered(self) -> NDArray[np.int64]:
        """Per robot, the service holding its registration (registered or set aside)."""
        return np.where(self.s_member >= 0, self.s_member, self.s_spare)

    def _memory(self) -> dict[str, Any]:
        out = super()._memory()
        task_ids = np.asarray(self.problem.task_ids)
        t = self.final_task
        out["task_id"] = np.where(t >= 0, task_ids[np.maximum(t, 0)], -1)
        return out

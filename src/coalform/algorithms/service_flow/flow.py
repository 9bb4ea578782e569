"""Flow pulses (docs/service-flow.md, "Flow pulses"): push-relabel on the service graph, a
relabel round (statuses) and a push round (handovers) per pulse, and the phase every service
concludes from the statuses it heard."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.service_flow.messages import decode, encode
from coalform.algorithms.service_flow.registration import Registration
from coalform.allocation import UNASSIGNED
from coalform.network.engine import Inbox
from coalform.network.message import AgentKind

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE
_MODES = ("assign", "drop", "push")


class FlowPulses(Registration):
    """Flow pulses: relabel round, push round."""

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
                self.s_caps[j.src] = decode(j.fields, S, self.words)
            if len(h):
                robots = np.asarray(h.items["robot"], dtype=_I64)
                self.s_member[robots] = h.dst[h.item_message()]
                self.s_caps[robots] = decode(dict(h.items), S, self.words)
            if len(w):
                rec = self.s_rec_index[w.dst, w.src]
                rec = rec[(rec >= 0) & self.s_rec_live[rec]]
                self.s_rec_live[rec] = False
                np.subtract.at(self.s_demand, self.s_rec_svc[rec], self.s_rec_count[rec])

    def _relabel_round(self, full: bool = False) -> None:
        """Every active service (more registrations than demand) without an admissible edge
        relabels; one that can reach no short service releases its excess; statuses go out
        (``full``: from every service, a heartbeat)."""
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
            new_h = self._cut_off(new_h, active)
            changed = new_h != self.s_height
            self.relabels += int(changed.sum())
            self.s_height = new_h
            dead = np.flatnonzero(active & (new_h >= S))
            rel: list[NDArray[np.int64]] = []
            for u in dead:  # no residual path to any short service: these robots are surplus
                out = self._give_up_order(int(u))[: int(excess[u])]
                self.s_member[out] = -1
                excess[u] = 0
                if self.exact:  # kept aside, not released: the leader's census counts them,
                    self.s_spare[out] = u  # and another selection may need them
                    continue
                rel.append(out)
            senders = (
                np.arange(S, dtype=_I64)  # a heartbeat: silence reveals a failed service
                if full
                else np.flatnonzero((excess != 0) | changed)
            )
            self.full_status = full
            self.s_excess = excess
        if rel:
            robots = np.concatenate(rel)
            src = np.repeat(dead, [len(r) for r in rel])
            self.released += len(robots)
            self.net.send(self.mt["release"], src, robots)
        self.net.multicast(
            self.mt["status"],
            senders,
            fields={"height": self.s_height[senders], "excess": excess[senders]},
        )
        inbox = self.net.exchange()
        self._hear_status(inbox)
        rb = inbox.get(self.mt["release"])
        with eng.compute(_R):
            self.r_service[rb.dst] = UNASSIGNED

    def _give_up_order(self, u: int) -> NDArray[np.int64]:
        """The order in which service ``u`` gives up its registrations (pushed on, or set
        aside as surplus): a uniform random order of its own registry. A warm start
        (:mod:`~coalform.algorithms.service_flow.warm`) gives up robots without a task first."""
        return self.rng.permutation(np.flatnonzero(self.s_member == u))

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
            return self._disagreement(modes)
        return _MODES[int(modes[0])]

    def _cut_off(self, new_h: NDArray[np.int64], active: NDArray[np.bool_]) -> NDArray[np.int64]:
        """New heights after the services that can reach no short service are recognised
        (here: those that relabelled up to ``S``)."""
        return new_h

    def _disagreement(self, modes: NDArray[np.int64]) -> str:
        """The services concluded different phases: on the lossless protocol only a lost
        status can cause that."""
        raise RuntimeError("service agents disagree on the phase: statuses were lost")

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
                mem = self._give_up_order(int(u))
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
            items = {"robot": robots, **encode(self.s_caps[robots], self.words)}
            self.net.send(
                self.mt["handover"], src_l, dst_l, items=items, counts=[len(r) for r in rob_l]
            )
        return self.net.exchange()

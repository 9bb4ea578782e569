"""RACHNA and RACHNA_dt: the ascending combinatorial auction of service agents and task agents.

Service agents (one per service type) sell robots and track their salaries; task agents bid for
the bundle of robots they still need; robots keep their own salary and take the best offer. Every
message goes through the engine. ``rachna`` uses ``eps_inc = 1``, ``rachna-dt`` ``eps_inc = 1/n``.

The sources do not fix every rule; these are reconstructions (``algorithms.md``: DECIDE), each a
parameter or a named constant below, defaults as there:

* one salary per robot, shared by all its service agents, initially :data:`INITIAL_SALARY`; the
  robot owns it and tells each of its service agents when it changes (``rachna.salary``);
* ``|S|`` in the acceptance rule is the number of robots in the bundle; a task bids exactly the
  threshold (:data:`BID_AT_MINIMUM`) and never more than its utility minus what it pays already;
* a task picks, per service (:data:`SERVICE_ORDER`), the cheapest robots in that service agent's
  ranking (:data:`RANKING`), never one robot for two services; the bid is split into one part
  per service, and each service agent accepts or rejects its part as a whole;
* service agents accept greedily, best surplus first (:data:`ACCEPTANCE_ORDER`, ties by the
  ``tie_break`` parameter); a robot offered jobs by several of its service agents takes the best
  by the same key; its salary rises by ``eps_inc``; it tells its old task, which rebids;
* a task that cannot afford what it still needs withdraws and releases its robots, which keep
  their salaries (:data:`RELEASED_ROBOT_KEEPS_SALARY`); a task that holds nothing and cannot
  afford its whole bundle retires for good;
* the auction ends at the first round with no bids (parameter ``end``: also no withdrawals, by
  default), or at the round cap ``max_rounds`` (default: the proven :func:`round_bound`);
* only fully staffed tasks count; robots of incomplete tasks are reported unassigned.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.base import Algorithm, RunResult
from coalform.allocation import UNASSIGNED, Allocation
from coalform.network.engine import Engine
from coalform.network.message import AgentKind, message_type
from coalform.problem.model import Problem

__all__ = [
    "BID",
    "HIRE",
    "JOINED",
    "LEFT",
    "LISTING",
    "MESSAGE_TYPES",
    "REGISTER",
    "RELEASE",
    "REQUEST",
    "SALARY",
    "Auction",
    "BidTrace",
    "HireTrace",
    "Rachna",
    "RachnaDT",
    "RoundTrace",
    "round_bound",
]

log = logging.getLogger(__name__)

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE

# ---------------------------------------------------------------------------- message types
REGISTER = message_type(
    "rachna.register",
    _R,
    _S,
    fields={"services": "int", "salary": "float"},
    doc="Once, robot -> each of its service agents: how many services it offers, its salary.",
)
REQUEST = message_type(
    "rachna.request",
    _T,
    _S,
    fields={"need": "int", "limit": "int"},
    doc="Task -> service agent: it still needs `need` robots of this service; with listing="
    "'prefix' the service agent sends only the `limit` cheapest (the task's size).",
)
LISTING = message_type(
    "rachna.listing",
    _S,
    _T,
    items={"robot": "int", "salary": "float"},
    doc="Service agent -> task: its robots ranked cheapest first, with salaries (O(n) size).",
)
BID = message_type(
    "rachna.bid",
    _T,
    _S,
    fields={"surplus": "float", "order": "int"},
    items={"robot": "int", "service": "int", "price": "float"},
    doc="Task -> service agent: the part of its bundle this agent sells, a price per robot; "
    "`surplus` is what the task keeps (utility - salaries paid - bid), `order` its tie-break.",
)
HIRE = message_type(
    "rachna.hire",
    _S,
    _R,
    fields={"task": "int", "service": "int", "price": "float", "surplus": "float", "order": "int"},
    doc="Service agent -> robot: an accepted bid offers the robot `price` to join `task`.",
)
JOINED = message_type(
    "rachna.joined",
    _R,
    _T,
    fields={"service": "int", "salary": "float"},
    doc="Robot -> task: it took the task's offer and performs `service` at `salary`.",
)
LEFT = message_type(
    "rachna.left", _R, _T, doc="Robot -> its old task: it was hired away (the task rebids)."
)
SALARY = message_type(
    "rachna.salary",
    _R,
    _S,
    fields={"salary": "float"},
    doc="Robot -> each of its service agents: its salary changed (keeps one salary everywhere).",
)
RELEASE = message_type(
    "rachna.release", _T, _R, doc="Task -> member robot: the task withdrew; the robot is free."
)
MESSAGE_TYPES = (REGISTER, REQUEST, LISTING, BID, HIRE, JOINED, LEFT, SALARY, RELEASE)
"""Every message type RACHNA sends, in the order of a round."""

PHASES_PER_ROUND = 5
"""Engine rounds (deliveries) per auction round: request, listing, bid/release, hire, notices."""

# ---------------------------------------------------------------------------- policies
Listing = Literal["full", "prefix"]
"""What a listing carries: all the service agent's robots, or the task's size worth of them."""
TieBreak = Literal["index", "random"]
"""Order among bids of equal surplus: task index, or a lottery drawn from the run's rng."""
End = Literal["quiet", "no-bids"]
"""When the auction stops: no bid and no withdrawal in a round, or no bid."""

INITIAL_SALARY = 0.0
"""Reconstruction (DECIDE): every robot's salary before the auction."""

RANKING = ("salary", "services", "index")
"""Reconstruction (DECIDE): how a service agent ranks its robots, cheapest first: by salary, then
fewer services (keep versatile robots for later), then robot index (the O(n log n) step)."""

ACCEPTANCE_ORDER = "surplus"
"""Reconstruction (DECIDE): service agents consider bids in decreasing surplus (utility minus the
salaries the task pays and bids), ties by the ``tie_break`` order; a bid sharing a robot with an
accepted one is rejected. Robots choose among offers by the same key."""

RELEASED_ROBOT_KEEPS_SALARY = True
"""Reconstruction (DECIDE): a robot released by a withdrawing task keeps its salary. Salaries
therefore never fall, which is what bounds the number of rounds (see :func:`round_bound`)."""

BID_AT_MINIMUM = True
"""Reconstruction (DECIDE): a task bids exactly the acceptance threshold, its bundle's salaries
plus ``|S| * eps_inc`` (one ``eps_inc`` per robot); an accepted robot's new salary is its old
salary plus ``eps_inc``, so a task's payment is always the sum of its members' salaries."""

SERVICE_ORDER = "ascending"
"""Reconstruction (DECIDE): a task picks its robots service by service in ascending service
index, each time the cheapest robots of that service agent's ranking that it neither holds nor
already picked for another service (never one robot for two services)."""


def round_bound(problem: Problem, eps_inc: float) -> int:
    """The proven bound on auction rounds: ``2 * n * B + 1`` with ``B = floor(u_max / eps_inc)``.

    Salaries are whole multiples of ``eps_inc`` that never fall; a robot is hired at most ``B``
    times (its salary never exceeds the utility of the task that pays it). A round with a bid
    hires at least one robot (each service agent accepts its best valid bid, and a robot offered
    several jobs takes one); a round without bids either ends the auction or has a withdrawal,
    and a task withdraws only while holding robots, i.e. at most once per hire. Hence at most
    ``n * B`` rounds with bids, ``n * B`` with only withdrawals, plus the final round.

    Examples
    --------
    >>> p = Problem.from_arrays(np.ones((2, 1), bool), np.array([[2]]), [3])
    >>> round_bound(p, 1.0), round_bound(p, 0.5)
    (13, 25)
    """
    ticks = _budget_ticks(problem.utilities, eps_inc)
    return int(2 * problem.n_robots * int(ticks.max(initial=0)) + 1)


def _budget_ticks(utilities: NDArray[Any], eps_inc: float) -> NDArray[np.int64]:
    # Salaries are kept as exact integer numbers of eps_inc ("ticks"); floats go on the wire.
    return np.floor(np.asarray(utilities, dtype=float) / eps_inc + 1e-9).astype(_I64)


def _ranges(starts: NDArray[np.int64], lengths: NDArray[np.int64]) -> NDArray[np.int64]:
    """Concatenated ``arange(start, start + length)`` for every pair, vectorised."""
    lengths = np.asarray(lengths, dtype=_I64)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=_I64)
    ends = np.cumsum(lengths)
    base = np.repeat(np.asarray(starts, dtype=_I64) - (ends - lengths), lengths)
    return base + np.arange(total, dtype=_I64)


# ---------------------------------------------------------------------------- trace records
@dataclass(frozen=True)
class BidTrace:
    """One part of a task's bid, as sent to the service agent of ``service``."""

    task: int
    service: int
    robots: tuple[int, ...]
    prices: tuple[float, ...]
    surplus: float


@dataclass(frozen=True)
class HireTrace:
    """A robot that took an offer: its new task, service and salary, and the task it left."""

    robot: int
    task: int
    service: int
    salary: float
    left: int


@dataclass(frozen=True)
class RoundTrace:
    """What happened in one auction round (recorded when ``trace`` is on).

    ``accepted``/``rejected`` are the bid parts ``(task, service)`` each service agent accepted
    or rejected; ``declined`` the offers ``(robot, task)`` a robot turned down for a better one;
    ``withdrawals`` the tasks that could not afford what they still need, with the robots they
    released; ``retired`` the tasks that could not afford their whole bundle and stop bidding.
    """

    round: int
    requests: tuple[tuple[int, int, int], ...]
    bids: tuple[BidTrace, ...]
    accepted: tuple[tuple[int, int], ...]
    rejected: tuple[tuple[int, int], ...]
    hires: tuple[HireTrace, ...]
    declined: tuple[tuple[int, int], ...]
    withdrawals: tuple[tuple[int, tuple[int, ...]], ...]
    retired: tuple[int, ...]


# ---------------------------------------------------------------------------- the auction
class Auction:
    """One RACHNA auction on an engine, run round by round.

    Agents and their state (each kind in its own arrays):

    * robots: their salary (``rb_ticks``, in units of ``eps_inc``), employer and service. The
      robot owns its salary: it is the only one that changes it, and it tells every service agent
      it is listed with (a counted ``rachna.salary`` message each), so all its listings agree;
    * service agents: ``sa_ticks[s, r]``/``sa_services[s, r]``, what agent ``s`` was told about
      the robots registered with it, from which it ranks its robots cheapest first (salary, then
      fewer services, then robot index);
    * task agents: their requirements and budget (local knowledge), and their members (stored
      robot-indexed, ``ta_holder[r]``: member lists of different tasks are disjoint), the service
      each member performs and the salary it was hired at.

    One :meth:`step` is one auction round of :data:`PHASES_PER_ROUND` engine rounds:

    1. every task still short of robots (and not retired) sends a request to the service agent
       of each service it needs;
    2. each service agent answers with its ranked listing (robots with salaries);
    3. each task picks, per service in ascending order, the cheapest listed robots it does not
       hold or already picked, and bids the threshold ``sum(salary + eps_inc)`` when its members'
       salaries plus the bid fit in its utility; otherwise it withdraws (releases its robots) or,
       holding none, retires for good;
    4. each service agent accepts valid bid parts greedily, best surplus first (then the tie-break
       order), rejecting parts that share a robot with an accepted one, and sends hire offers;
    5. each robot takes its best offer (same key), its salary rises by ``eps_inc``, it tells the
       new task, its old task (which rebids next round) and its service agents.

    The auction ends at the first round with no bid (``end="no-bids"``) or with no bid and no
    withdrawal (``end="quiet"``, the default: a task that just released its robots gets one more
    round to bid for its whole bundle), or at the round cap.

    Service agents send no rejection notices: a task learns what it won from the robots'
    ``rachna.joined`` notices, and rebids next round for whatever it still lacks.

    Parameters
    ----------
    problem, engine
        The problem and the engine every message goes through.
    eps_inc
        The wage increase (positive).
    listing, tie_break, end
        The policies :data:`Listing`, :data:`TieBreak` and :data:`End`.
    rng
        The run's generator (used by ``tie_break="random"`` only).
    max_rounds
        Auction-round cap (default :func:`round_bound`, never reached).
    trace
        Record a :class:`RoundTrace` per round in :attr:`history` (and return it from
        :meth:`step`).

    Examples
    --------
    >>> p = Problem.from_arrays(np.ones((2, 1), bool), np.array([[1], [1]]), [5, 3])
    >>> eng = Engine(n_robots=2, n_tasks=2, n_services=1)
    >>> auc = Auction(p, eng, eps_inc=1.0, trace=True)
    >>> t = auc.step()
    >>> [(b.task, b.robots) for b in t.bids], t.accepted, t.rejected
    ([(0, (0,)), (1, (0,))], ((0, 0),), ((1, 0),))
    >>> t = auc.step()
    >>> [(h.robot, h.task, h.salary) for h in t.hires]
    [(1, 1, 1.0)]
    >>> auc.step().bids, auc.finished
    ((), True)
    """

    def __init__(
        self,
        problem: Problem,
        engine: Engine,
        *,
        eps_inc: float,
        listing: Listing = "full",
        tie_break: TieBreak = "index",
        rng: np.random.Generator | None = None,
        max_rounds: int | None = None,
        trace: bool = False,
        end: End = "quiet",
    ) -> None:
        if not (math.isfinite(eps_inc) and eps_inc > 0):
            raise ValueError(f"eps_inc must be a positive number, got {eps_inc!r}")
        self.problem = problem
        self.engine = engine
        self.eps = float(eps_inc)
        self.listing = listing
        self.trace = trace
        self.end = end
        n, m, S = problem.n_robots, problem.n_tasks, problem.service_types
        self.n, self.m, self.S = n, m, S
        self.max_rounds = round_bound(problem, eps_inc) if max_rounds is None else int(max_rounds)
        self.rounds = 0
        self.finished = False
        self.round_cap_hit = False
        self.hires = 0
        self.withdrawals = 0
        self.history: list[RoundTrace] = []

        # robots: local knowledge (own services) and own state
        self.rb_cap = problem.capability
        self.rb_nserv = self.rb_cap.sum(axis=1).astype(_I64)
        self.rb_ticks = np.full(n, round(INITIAL_SALARY / self.eps), dtype=_I64)
        self.rb_task = np.full(n, UNASSIGNED, dtype=_I64)
        self.rb_service = np.full(n, UNASSIGNED, dtype=_I64)

        # service agents: what they were told
        self.sa_known = np.zeros((S, n), dtype=bool)
        self.sa_ticks = np.zeros((S, n), dtype=_I64)
        self.sa_services = np.zeros((S, n), dtype=_I64)
        self._ranked: list[NDArray[np.int64]] = [np.zeros(0, dtype=_I64)] * S
        self._dirty = np.ones(S, dtype=bool)

        # task agents: local knowledge (own requirements, utility) and own state
        self.ta_req = problem.requirements.astype(_I64)
        self.ta_size = self.ta_req.sum(axis=1)
        self.ta_budget = _budget_ticks(problem.utilities, self.eps)
        if tie_break == "random":
            if rng is None:
                raise ValueError("tie_break='random' needs an rng")
            self.ta_order = rng.permutation(m).astype(_I64)
        else:
            self.ta_order = np.arange(m, dtype=_I64)
        self.ta_count = np.zeros((m, S), dtype=_I64)
        self.ta_committed = np.zeros(m, dtype=_I64)
        self.ta_retired = np.zeros(m, dtype=bool)
        self.ta_holder = np.full(n, UNASSIGNED, dtype=_I64)
        self.ta_role = np.full(n, UNASSIGNED, dtype=_I64)
        self.ta_paid = np.zeros(n, dtype=_I64)
        self._picked = np.zeros(m * n, dtype=bool)
        self._register()

    # ------------------------------------------------------------------ setup
    def _register(self) -> None:
        """Every robot registers with the service agent of each of its services."""
        eng = self.engine
        rr, ss = np.nonzero(self.rb_cap)
        with eng.compute(_R):
            eng.send(
                REGISTER,
                src=rr,
                dst=ss,
                fields={"services": self.rb_nserv[rr], "salary": self.rb_ticks[rr] * self.eps},
            )
        b = eng.deliver().get(REGISTER)
        with eng.compute(_S):
            # each service agent s stores what its own registrations said
            self.sa_known[b.dst, b.src] = True
            self.sa_services[b.dst, b.src] = b.fields["services"]
            self.sa_ticks[b.dst, b.src] = np.rint(b.fields["salary"] / self.eps).astype(_I64)
            self._dirty[:] = True

    def _ranking(self, s: int) -> NDArray[np.int64]:
        """Service agent ``s``'s robots, cheapest first (salary, fewer services, index)."""
        if self._dirty[s]:
            robots = np.flatnonzero(self.sa_known[s])
            order = np.lexsort((robots, self.sa_services[s, robots], self.sa_ticks[s, robots]))
            self._ranked[s] = robots[order]
            self._dirty[s] = False
        return self._ranked[s]

    # ------------------------------------------------------------------ one round
    def step(self) -> RoundTrace | None:
        """Run one auction round; the round's trace when tracing, else None.

        Does nothing once :attr:`finished` (the auction ended or hit its round cap).
        """
        if self.finished:
            return None
        if self.rounds >= self.max_rounds:
            self.finished = self.round_cap_hit = True
            log.info("rachna: round cap %d reached", self.max_rounds)
            return None
        self.rounds += 1
        eng, eps = self.engine, self.eps
        tr: dict[str, Any] = {}

        # 1. requests: each open task agent, from its own counts ----------------------------
        with eng.compute(_T):
            need = self.ta_req - self.ta_count
            need[self.ta_retired] = 0
            tj, ts = np.nonzero(need > 0)
            eng.send(
                REQUEST,
                src=tj,
                dst=ts,
                fields={"need": need[tj, ts], "limit": self.ta_size[tj]},
            )
        if self.trace:
            tr["requests"] = tuple(
                (int(j), int(s), int(need[j, s])) for j, s in zip(tj, ts, strict=True)
            )
        req = eng.deliver().get(REQUEST)

        # 2. listings: each service agent answers its requests from its own ranking -----------
        with eng.compute(_S):
            self._post_listings(req.src, req.dst, req.fields["limit"])
        lst = eng.deliver().get(LISTING)

        # 3. bids, withdrawals, retirements: each task agent on its own listings and state ----
        with eng.compute(_T):
            n_bids, n_withdrawn = self._bid(lst, need, tr)
        inbox = eng.deliver()

        # 4. robots obey releases; service agents resolve the bids they received -------------
        rel = inbox.get(RELEASE)
        with eng.compute(_R):
            mine = self.rb_task[rel.dst] == rel.src
            self.rb_task[rel.dst[mine]] = UNASSIGNED
            self.rb_service[rel.dst[mine]] = UNASSIGNED
        with eng.compute(_S):
            self._resolve(inbox.get(BID), tr)
        hires = eng.deliver().get(HIRE)

        # 5. robots take their best offer and tell everyone concerned ------------------------
        with eng.compute(_R):
            self._accept(hires, tr)
        inbox = eng.deliver()
        with eng.compute(_T):
            self._task_notices(inbox.get(LEFT), inbox.get(JOINED))
        with eng.compute(_S):
            sal = inbox.get(SALARY)
            self.sa_ticks[sal.dst, sal.src] = np.rint(sal.fields["salary"] / eps).astype(_I64)
            self._dirty[np.unique(sal.dst)] = True

        if n_bids == 0 and (n_withdrawn == 0 or self.end == "no-bids"):
            self.finished = True
        if not self.trace:
            return None
        record = RoundTrace(
            round=self.rounds,
            requests=tr["requests"],
            bids=tr.get("bids", ()),
            accepted=tr.get("accepted", ()),
            rejected=tr.get("rejected", ()),
            hires=tr.get("hires", ()),
            declined=tr.get("declined", ()),
            withdrawals=tr.get("withdrawals", ()),
            retired=tr.get("retired", ()),
        )
        self.history.append(record)
        return record

    def run(self) -> None:
        """Step until the auction ends or hits its round cap."""
        while not self.finished:
            self.step()

    # ------------------------------------------------------------------ phase 2
    def _post_listings(
        self, tasks: NDArray[np.int64], services: NDArray[np.int64], limits: NDArray[np.int64]
    ) -> None:
        if not len(tasks):
            return
        order = np.argsort(services, kind="stable")
        tasks, services, limits = tasks[order], services[order], limits[order]
        bounds = np.flatnonzero(np.diff(services)) + 1
        groups = list(zip(np.r_[0, bounds], np.r_[bounds, len(services)], strict=True))
        ranked = {int(services[lo]): self._ranking(int(services[lo])) for lo, _ in groups}
        size_of = np.zeros(self.S, dtype=_I64)
        for s, rs in ranked.items():
            size_of[s] = len(rs)
        sizes = size_of[services]
        counts = sizes if self.listing == "full" else np.minimum(limits, sizes)
        # One allocation for all records (these listings are most of RACHNA's traffic); robot
        # ids are held as 4-byte ints, their size on the wire.
        offsets = np.r_[0, np.cumsum(counts)]
        robots = np.empty(int(offsets[-1]), dtype=np.int32)
        salaries = np.empty(int(offsets[-1]), dtype=np.float64)
        for lo, hi in groups:
            s = int(services[lo])
            rs = ranked[s]
            sal = self.sa_ticks[s, rs] * self.eps
            a, b = int(offsets[lo]), int(offsets[hi])
            if self.listing == "full":
                robots[a:b].reshape(hi - lo, len(rs))[:] = rs
                salaries[a:b].reshape(hi - lo, len(rs))[:] = sal
            else:
                idx = _ranges(np.zeros(hi - lo, dtype=_I64), counts[lo:hi])
                robots[a:b] = rs[idx]
                salaries[a:b] = sal[idx]
        self.engine.send(
            LISTING,
            src=services,
            dst=tasks,
            items={"robot": robots, "salary": salaries},
            counts=counts,
        )

    # ------------------------------------------------------------------ phase 3
    def _bid(self, lst: Any, need: NDArray[np.int64], tr: dict[str, Any]) -> tuple[int, int]:
        """Every task agent's decision, vectorised; each uses only its own listings and state."""
        eng, eps, n = self.engine, self.eps, self.n
        k = len(lst)
        tasks_k, svc_k = lst.dst, lst.src
        # A task reads only the first n_j records of a listing: it excludes at most
        # n_j - need_s robots there (members and picks for other services), so n_j suffice.
        length = np.minimum(lst.counts, self.ta_size[tasks_k])
        rec = _ranges(lst.offsets[:-1], length)
        rec_msg = np.repeat(np.arange(k, dtype=_I64), length)
        robot = lst.items["robot"][rec]
        ticks = np.rint(lst.items["salary"][rec] / eps).astype(_I64)
        rec_task = tasks_k[rec_msg]
        need_k = need[tasks_k, svc_k]
        excluded = self.ta_holder[robot] == rec_task
        key = rec_task * n + robot
        chosen = np.zeros(len(rec), dtype=bool)
        rec_svc = svc_k[rec_msg]
        mark = self._picked  # row j (keys j*n .. j*n+n-1) is task j's scratch of its own picks
        for s in np.unique(svc_k):
            cand = np.flatnonzero((rec_svc == s) & ~excluded)
            cand = cand[~mark[key[cand]]]
            msgs = rec_msg[cand]  # ascending: records are grouped by message, in rank order
            pos = np.arange(len(cand), dtype=_I64)
            run = np.r_[True, msgs[1:] != msgs[:-1]] if len(cand) else np.zeros(0, dtype=bool)
            rank = pos - np.maximum.accumulate(np.where(run, pos, 0)) + 1
            take = cand[rank <= need_k[msgs]]
            chosen[take] = True
            mark[key[take]] = True
        mark[key[chosen]] = False
        got = np.bincount(rec_msg[chosen], minlength=k)
        short = np.bincount(tasks_k[got < need_k], minlength=self.m) > 0
        price = np.bincount(rec_task[chosen], weights=ticks[chosen] + 1, minlength=self.m)
        price = np.rint(price).astype(_I64)
        asking = np.zeros(self.m, dtype=bool)
        asking[tasks_k] = True
        affordable = self.ta_committed + price <= self.ta_budget
        bidding = asking & ~short & affordable
        failing = asking & ~bidding
        holds = self.ta_count.sum(axis=1) > 0
        withdraw = failing & holds
        retire = failing & ~holds

        # bids: one message per (task, service) part, to that service's agent
        part = bidding[tasks_k]
        sel = chosen & part[rec_msg]
        surplus = (self.ta_budget - self.ta_committed - price) * eps
        pk = np.flatnonzero(part)
        eng.send(
            BID,
            src=tasks_k[pk],
            dst=svc_k[pk],
            fields={"surplus": surplus[tasks_k[pk]], "order": self.ta_order[tasks_k[pk]]},
            items={
                "robot": robot[sel],
                "service": svc_k[rec_msg[sel]],
                "price": (ticks[sel] + 1) * eps,
            },
            counts=np.bincount(rec_msg[sel], minlength=k)[pk],
        )
        # withdrawals: release every member
        members = np.flatnonzero((self.ta_holder >= 0) & withdraw[np.maximum(self.ta_holder, 0)])
        eng.send(RELEASE, src=self.ta_holder[members], dst=members)
        if self.trace:
            tr["bids"] = tuple(
                BidTrace(
                    int(tasks_k[q]),
                    int(svc_k[q]),
                    tuple(int(r) for r in robot[sel & (rec_msg == q)]),
                    tuple(float(p) for p in (ticks[sel & (rec_msg == q)] + 1) * eps),
                    float(surplus[tasks_k[q]]),
                )
                for q in pk
            )
            tr["withdrawals"] = tuple(
                (int(j), tuple(int(r) for r in members[self.ta_holder[members] == j]))
                for j in np.flatnonzero(withdraw)
            )
            tr["retired"] = tuple(int(j) for j in np.flatnonzero(retire))
        # the withdrawing tasks forget their members; retired tasks stop for good
        self.ta_holder[members] = UNASSIGNED
        self.ta_role[members] = UNASSIGNED
        self.ta_paid[members] = 0
        self.ta_count[withdraw] = 0
        self.ta_committed[withdraw] = 0
        self.ta_retired |= retire
        nw = int(withdraw.sum())
        self.withdrawals += nw
        return len(pk), nw

    # ------------------------------------------------------------------ phase 4
    def _resolve(self, bids: Any, tr: dict[str, Any]) -> None:
        """Every service agent resolves the bids it received, greedily best surplus first.

        Computed for all service agents at once; conflicts are keyed by (service, robot), so an
        agent's decision depends only on its own bids and its own salary records.
        """
        eps, n = self.eps, self.n
        k = len(bids)
        if k == 0:
            return
        svc = bids.dst
        msg = bids.item_message()
        robot = bids.items["robot"]
        price = np.rint(bids.items["price"] / eps).astype(_I64)
        surplus = np.rint(bids.fields["surplus"] / eps).astype(_I64)
        order = bids.fields["order"].astype(_I64)
        rsvc = svc[msg]
        valid_rec = self.sa_known[rsvc, robot] & (price >= self.sa_ticks[rsvc, robot] + 1)
        valid = np.bincount(msg[~valid_rec], minlength=k) == 0
        prio = np.empty(k, dtype=_I64)
        prio[np.lexsort((order, -surplus))] = np.arange(k)
        key = rsvc * n + robot
        alive = valid.copy()
        accepted = np.zeros(k, dtype=bool)
        # The lexicographically first greedy selection, computed in parallel rounds: a part
        # wins when it is the best living claimant of every robot it bids for; winners and the
        # parts that share a robot with them leave; repeat. Same result as the sequential greedy.
        size = self.S * n
        while alive.any():
            live = alive[msg]
            best = np.full(size, k, dtype=_I64)
            np.minimum.at(best, key[live], prio[msg[live]])
            loses = live & (best[key] != prio[msg])
            win = alive & (np.bincount(msg[loses], minlength=k) == 0)
            accepted |= win
            taken = np.zeros(size, dtype=bool)
            taken[key[win[msg]]] = True
            clash = np.bincount(msg[live & taken[key]], minlength=k) > 0
            alive &= ~win & ~clash
        acc_rec = accepted[msg]
        t = bids.src[msg[acc_rec]]
        self.engine.send(
            HIRE,
            src=rsvc[acc_rec],
            dst=robot[acc_rec],
            fields={
                "task": t,
                "service": rsvc[acc_rec],
                "price": price[acc_rec] * eps,
                "surplus": surplus[msg[acc_rec]] * eps,
                "order": order[msg[acc_rec]],
            },
        )
        if self.trace:
            tr["accepted"] = tuple(
                (int(bids.src[q]), int(svc[q])) for q in np.flatnonzero(accepted)
            )
            tr["rejected"] = tuple(
                (int(bids.src[q]), int(svc[q])) for q in np.flatnonzero(~accepted)
            )

    # ------------------------------------------------------------------ phase 5
    def _accept(self, hires: Any, tr: dict[str, Any]) -> None:
        """Every robot takes its best offer (largest surplus, then tie-break order)."""
        eps = self.eps
        if not len(hires):
            return
        f = hires.fields
        r = hires.dst
        surplus = np.rint(f["surplus"] / eps).astype(_I64)
        order = np.lexsort((f["order"], -surplus, r))
        r_sorted = r[order]
        first = np.r_[True, r_sorted[1:] != r_sorted[:-1]]
        best = order[first]
        robots = r[best]
        task = f["task"][best].astype(_I64)
        service = f["service"][best].astype(_I64)
        ticks = np.rint(f["price"][best] / eps).astype(_I64)
        ok = ticks >= self.rb_ticks[robots] + 1  # the robot's own check of the offer
        robots, task, service, ticks = robots[ok], task[ok], service[ok], ticks[ok]
        old = self.rb_task[robots].copy()
        self.rb_ticks[robots] = ticks
        self.rb_task[robots] = task
        self.rb_service[robots] = service
        self.hires += len(robots)
        eng = self.engine
        eng.send(JOINED, src=robots, dst=task, fields={"service": service, "salary": ticks * eps})
        moved = old >= 0
        eng.send(LEFT, src=robots[moved], dst=old[moved])
        rr, ss = np.nonzero(self.rb_cap[robots])
        eng.send(SALARY, src=robots[rr], dst=ss, fields={"salary": ticks[rr] * eps})
        if self.trace:
            tr["hires"] = tuple(
                HireTrace(int(a), int(b), int(c), float(d) * eps, int(e))
                for a, b, c, d, e in zip(robots, task, service, ticks, old, strict=True)
            )
            lost = np.ones(len(r), dtype=bool)
            lost[best[ok]] = False
            tr["declined"] = tuple(
                (int(a), int(b)) for a, b in zip(r[lost], f["task"][lost], strict=True)
            )

    def _task_notices(self, left: Any, joined: Any) -> None:
        """Task agents update their member lists: departures first, then arrivals."""
        r, j = left.src, left.dst
        mine = self.ta_holder[r] == j
        r, j = r[mine], j[mine]
        np.subtract.at(self.ta_count, (j, self.ta_role[r]), 1)
        np.subtract.at(self.ta_committed, j, self.ta_paid[r])
        self.ta_holder[r] = UNASSIGNED
        self.ta_role[r] = UNASSIGNED
        self.ta_paid[r] = 0
        r, j = joined.src, joined.dst
        s = joined.fields["service"].astype(_I64)
        paid = np.rint(joined.fields["salary"] / self.eps).astype(_I64)
        self.ta_holder[r] = j
        self.ta_role[r] = s
        self.ta_paid[r] = paid
        np.add.at(self.ta_count, (j, s), 1)
        np.add.at(self.ta_committed, j, paid)

    # ------------------------------------------------------------------ results
    @property
    def salaries(self) -> NDArray[np.float64]:
        """Every robot's current salary (its own record)."""
        return np.asarray(self.rb_ticks * self.eps, dtype=np.float64)

    @property
    def complete(self) -> NDArray[np.bool_]:
        """Tasks whose agents hold every robot they need."""
        return np.asarray(np.all(self.ta_count >= self.ta_req, axis=1), dtype=bool)

    def allocation(self) -> Allocation:
        """Robots of fully staffed tasks with their service; every other robot unassigned."""
        done = self.complete
        task = self.rb_task.copy()
        service = self.rb_service.copy()
        keep = (task >= 0) & done[np.maximum(task, 0)]
        task[~keep] = UNASSIGNED
        service[~keep] = UNASSIGNED
        return Allocation(task, service)


# ---------------------------------------------------------------------------- the plugins
_DOC_EPS = "wage increase per robot per accepted bid"
_DOC_LISTING = (
    "full: each listing carries all of the service agent's robots (the paper's O(n) messages); "
    "prefix: only the task's size worth of cheapest robots (same bids, less traffic)"
)
_DOC_TIE = "order among bids of equal surplus: index (task index) or random (seeded lottery)"
_DOC_CAP = "auction-round cap; None: the proven bound 2 n floor(u_max / eps_inc) + 1"
_DOC_END = (
    "quiet: stop at the first round with no bid and no withdrawal; "
    "no-bids: at the first round with no bid"
)
_DOC_TRACE = "record every round's requests, bids, decisions and hires in extras['trace']"


class _RachnaBase(Algorithm[Any]):
    applies_to: ClassVar[str] = "any services-model problem"
    source: ClassVar[str] = (
        "Vig & Adams, Market-based multi-robot coalition formation, DARS 2006; "
        "Vig & Adams, Coalition formation: from software agents to robots, JIRS 2007"
    )

    def _eps(self, problem: Problem) -> float:
        return float(self.params.eps_inc)

    def run(self, problem: Problem, *, engine: Engine, rng: np.random.Generator) -> RunResult:
        """Run the auction to its end (or round cap) and return the fully staffed tasks."""
        p = self.params
        eps = self._eps(problem)
        auction = Auction(
            problem,
            engine,
            eps_inc=eps,
            listing=p.listing,
            tie_break=p.tie_break,
            rng=rng,
            max_rounds=p.max_rounds,
            trace=p.trace,
            end=p.end,
        )
        auction.run()
        message = f"round cap {auction.max_rounds} reached" if auction.round_cap_hit else ""
        extras: dict[str, Any] = {
            "eps_inc": eps,
            "auction_rounds": auction.rounds,
            "hires": auction.hires,
            "withdrawals": auction.withdrawals,
            "retired": int(auction.ta_retired.sum()),
            "max_salary": float(auction.salaries.max(initial=0.0)),
        }
        if p.trace:
            extras["trace"] = tuple(auction.history)
        return RunResult(auction.allocation(), auction.round_cap_hit, message, extras)


def _check_common(max_rounds: int | None) -> None:
    if max_rounds is not None and max_rounds < 0:
        raise ValueError(f"max_rounds must be >= 0, got {max_rounds}")


class Rachna(_RachnaBase):
    """RACHNA with a fixed wage increase (``eps_inc = 1`` by default).

    Service agents sell robots, task agents bid on bundles; a bid is accepted when it is at
    least the bundle's salaries plus ``|S| * eps_inc`` (``|S|``: robots in the bundle, a
    reconstruction) and a task never bids more than its utility. The rules the sources leave
    open are reconstructions, named and documented in :class:`Auction`, in the module constants
    and in the parameters below. Termination is guaranteed within :func:`round_bound` rounds.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> from coalform.solve import solve
    >>> out = solve(generate(20, 25, 2, 1, seed=3), "rachna")
    >>> out.status.value, out.round_cap_hit
    ('ok', False)
    """

    name: ClassVar[str] = "rachna"
    summary: ClassVar[str] = "RACHNA ascending combinatorial auction, eps_inc = 1"

    @dataclass(frozen=True)
    class Params:
        """Parameters of ``rachna``."""

        eps_inc: float = field(default=1.0, metadata={"doc": _DOC_EPS})
        listing: Listing = field(default="full", metadata={"doc": _DOC_LISTING})
        tie_break: TieBreak = field(default="index", metadata={"doc": _DOC_TIE})
        max_rounds: int | None = field(default=None, metadata={"doc": _DOC_CAP})
        end: End = field(default="quiet", metadata={"doc": _DOC_END})
        trace: bool = field(default=False, metadata={"doc": _DOC_TRACE})

        def __post_init__(self) -> None:
            if not (math.isfinite(self.eps_inc) and self.eps_inc > 0):
                raise ValueError(f"eps_inc must be a positive number, got {self.eps_inc}")
            _check_common(self.max_rounds)


class RachnaDT(_RachnaBase):
    """RACHNA_dt: RACHNA with the wage increase scaled to the collective, ``eps_inc = 1/n``.

    With ``eps_inc = 1/n`` no task is priced out by its coalition size alone (``|S| / n <= 1 <=
    u_j``), the paper's motivation. Everything else is :class:`Rachna`.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> from coalform.solve import solve
    >>> out = solve(generate(20, 25, 2, 2, seed=3), "rachna-dt")
    >>> out.status.value, out.percent_utility > 0
    ('ok', True)
    """

    name: ClassVar[str] = "rachna-dt"
    summary: ClassVar[str] = "RACHNA_dt ascending combinatorial auction, eps_inc = 1/n"

    @dataclass(frozen=True)
    class Params:
        """Parameters of ``rachna-dt``."""

        eps_inc: float | None = field(
            default=None, metadata={"doc": _DOC_EPS + "; None: 1/n (n robots)"}
        )
        listing: Listing = field(default="full", metadata={"doc": _DOC_LISTING})
        tie_break: TieBreak = field(default="index", metadata={"doc": _DOC_TIE})
        max_rounds: int | None = field(default=None, metadata={"doc": _DOC_CAP})
        end: End = field(default="quiet", metadata={"doc": _DOC_END})
        trace: bool = field(default=False, metadata={"doc": _DOC_TRACE})

        def __post_init__(self) -> None:
            if self.eps_inc is not None and not (math.isfinite(self.eps_inc) and self.eps_inc > 0):
                raise ValueError(f"eps_inc must be a positive number, got {self.eps_inc}")
            _check_common(self.max_rounds)

    def _eps(self, problem: Problem) -> float:
        eps = self.params.eps_inc
        return 1.0 / problem.n_robots if eps is None else float(eps)

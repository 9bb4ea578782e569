"""Simultaneous descending auction (Service, Sen & Adams 2014): SDA_SCO and SDA_M.

One salary for every robot starts at ``u_max + eps_dec`` and falls by ``eps_dec`` each round;
task agents that still need robots buy a complete bundle from the service agents as soon as they
can afford it. ``sda-sco`` finds a task's cheapest bundle by enumerating every coalition,
``sda-m`` by weighted bipartite matching. Every message goes through the engine.
"""

from __future__ import annotations

import logging
import math
import time
from abc import abstractmethod
from dataclasses import dataclass
from typing import Any, Literal, TypeVar, get_args

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.arrays import first_of_runs, segment_ids
from coalform.algorithms.base import Algorithm, RunResult, RunState
from coalform.algorithms.bundles import (
    cheapest_coalition,
    combination_blocks,
    matching_bundle,
    staffing_roles,
)
from coalform.algorithms.params import param
from coalform.algorithms.recovery import RecoveryParams, gather, roll_call
from coalform.algorithms.transport import Transport, over, transport_param
from coalform.allocation import UNASSIGNED, Allocation
from coalform.errors import InvalidParameterError
from coalform.network.engine import Engine, Inbox
from coalform.network.message import AgentKind, message_type
from coalform.problem.model import Problem

__all__ = ["SdaM", "SdaParams", "SdaSco", "SdaScoParams"]

log = logging.getLogger(__name__)

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE

TieBreak = Literal["fewest-services", "random", "least-contended", "lowest-id"]
EndRule = Literal["exhausted", "at-floor"]
CoalitionBids = Literal["bundle", "evaluated"]
COALITION_BIDS: tuple[str, ...] = get_args(CoalitionBids)
"""What an ``sda-sco`` task agent sends about the coalitions it enumerates (``coalition_bids``)."""
END_RULES: tuple[str, ...] = get_args(EndRule)
"""How the auction ends at its floor salary (see the ``end`` parameter)."""
TIE_BREAKS: tuple[str, ...] = get_args(TieBreak)
"""The tie-break policies that decide *which* robots a task takes among equally cheap bundles."""

MAX_SERVICE_TYPES = 32
"""A robot's service set travels as one 32-bit mask (the ``int`` of the size model)."""

# ---------------------------------------------------------------------------- message types
REGISTER = message_type(
    "sda.register",
    _R,
    _S,
    fields={"services": "int"},
    doc="Once, robot -> each of its service agents: its service set (a bit mask).",
)
NEED = message_type(
    "sda.need",
    _T,
    _S,
    fields={"count": "int", "utility": "float"},
    doc="Once, task agent -> every service agent: robots it needs of that service, its utility.",
)
LISTING = message_type(
    "sda.listing",
    _S,
    _T,
    items={"robot": "int", "services": "int"},
    doc="Once, service agent -> each task agent needing its service: the robots it sells.",
)
SYNC = message_type(
    "sda.sync",
    _S,
    _S,
    fields={"unsold": "int", "active": "int"},
    doc="Every round, service agent -> all service agents: unsold robots it homes, active tasks.",
)
PRICE = message_type(
    "sda.price",
    _S,
    _T,
    fields={"price": "float", "scarcity": "float"},
    doc="Every round, service agent -> every active task agent: the salary, demand/supply.",
)
SALARY = message_type(
    "sda.salary",
    _S,
    _R,
    fields={"salary": "float"},
    doc="Every round, home service agent -> each unsold robot it homes: the robot's salary.",
)
BID = message_type(
    "sda.bid",
    _T,
    _S,
    fields={
        "robot": "int",
        "service": "int",
        "surplus": "float",
        "utility": "float",
        "key": "float",
    },
    doc="Purchase request for one robot of a bundle, to the robot's home service agent.",
)
STATUS = message_type(
    "sda.status",
    _S,
    _T,
    fields={"robot": "int", "top": "bool"},
    doc="Home agent -> bidder: its request is the best live one (top) or the robot was sold.",
)
BUY = message_type(
    "sda.buy",
    _T,
    _S,
    fields={"robot": "int", "service": "int"},
    doc="Task agent -> home agent: buy the robot (final), for this service.",
)
WITHDRAW = message_type(
    "sda.withdraw",
    _T,
    _S,
    fields={"robot": "int"},
    doc="Task agent -> home agent: drop my request (my bundle lost elsewhere).",
)
DONE = message_type(
    "sda.done",
    _T,
    _S,
    fields={"staffed": "bool"},
    doc="Task agent -> every service agent: I stop bidding (staffed, or no bundle exists).",
)
CONFIRM = message_type(
    "sda.confirm",
    _S,
    _R,
    fields={"task": "int", "service": "int"},
    doc="Home agent -> robot: you were bought by this task, for this service.",
)
LEAVE = message_type(
    "sda.leave",
    _R,
    _S,
    doc="Sold robot -> each of its other service agents: drop me from your list.",
)
SOLD = message_type(
    "sda.sold",
    _S,
    _T,
    fields={"robot": "int"},
    doc="Home agent -> all task agents (one broadcast): this robot is no longer available.",
)
POLL = message_type(
    "sda.poll",
    _T,
    _R,
    fields={"service": "int"},
    doc="Roll call (unreliable networks, recovery != none): task agent -> each robot it bought, "
    "for this service: are you there?",
)
READY = message_type(
    "sda.ready",
    _R,
    _T,
    doc="Roll call: robot -> the task agent that polled it: here, and serving you.",
)
COALITION = message_type(
    "sda.coalition",
    _T,
    _S,
    items={"robot": "int"},
    doc="sda-sco with coalition_bids=evaluated only: one coalition the task agent evaluated this "
    "round (its robots), to the service agent of the task's first required service.",
)
MESSAGE_TYPES = (
    REGISTER,
    NEED,
    LISTING,
    SYNC,
    PRICE,
    SALARY,
    BID,
    STATUS,
    BUY,
    WITHDRAW,
    DONE,
    CONFIRM,
    LEAVE,
    SOLD,
    POLL,
    READY,
    COALITION,
)
"""Every message type of the auction, in protocol order."""

_ACTIVE, _STAFFED, _STUCK = 0, 1, 2

_SETUP_ENGINE_ROUNDS = 2
"""Engine rounds before the first auction round: registrations and needs, then listings."""
_ENGINE_ROUNDS_PER_AUCTION_ROUND = 4
"""The fewest engine rounds one auction round takes: salaries, bids, one clearing step, sync."""


# ---------------------------------------------------------------------------- parameters
_MIN_ENGINE_ROUNDS = _SETUP_ENGINE_ROUNDS + _ENGINE_ROUNDS_PER_AUCTION_ROUND
"""The fewest engine rounds any run takes: setup and one auction round."""


@dataclass(frozen=True)
class SdaParams(RecoveryParams):
    """Parameters of ``sda-m`` (and the ones ``sda-sco`` shares), with the auctions' recovery
    knobs (:class:`~coalform.algorithms.recovery.RecoveryParams`).

    :meth:`SdaM.check_params` also refuses an ``eps_dec`` whose descent from
    ``u_max + eps_dec`` to the floor salary needs more engine rounds than ``max_rounds``.
    """

    eps_dec: float = param(1.0, gt=0, doc="salary decrement per round (the paper: 1)")
    tie_break: TieBreak = param(
        "fewest-services",
        doc="which robots a task takes among equally cheap bundles (every task ranks robots "
        "and takes the staffable bundle of least total rank): fewest-services (fewer services "
        "first, then the task's own random order), random (the task's own random order), "
        "least-contended (lowest sum of demand/supply over the robot's services, then fewer "
        "services, then random), lowest-id (lowest robot index)",
    )
    bid_at_zero: bool = param(
        True, doc="hold a last round at salary 0, where every task can afford any bundle"
    )
    end: EndRule = param(
        "exhausted",
        doc="how the auction ends at its floor salary (0, or the last positive salary with "
        "bid_at_zero=false): exhausted (default; further sub-rounds at the floor, every task "
        "re-planning from the unsold robots, until no task bids) or at-floor (after one round "
        "at the floor)",
    )
    max_rounds: int = param(
        1_000_000,
        ge=_MIN_ENGINE_ROUNDS,
        doc="safety cap on engine rounds (strict; a bundle is bought whole or not at all; "
        "parameters whose descent to the floor needs more are refused before the run)",
    )
    trace: bool = param(
        False, doc="record every round (price, bids, purchases) in RunResult.extras['trace']"
    )
    transport: Transport = transport_param()


@dataclass(frozen=True)
class SdaScoParams(SdaParams):
    """Parameters of ``sda-sco``: those of ``sda-m`` and the enumeration's safety valve."""

    max_coalitions: int | None = param(
        None,
        ge=1,
        doc="safety valve: coalitions examined per search at most (None: all; with a cap the "
        "search is no longer exact)",
    )
    coalition_bids: CoalitionBids = param(
        "bundle",
        doc="what a task agent sends about the coalitions it enumerates: bundle (default; only "
        "its chosen bundle, as purchase requests, the paper's O((m+n)|S|) per round) or "
        "evaluated (also every coalition it evaluated, one sda.coalition message each, every "
        "round it is active; a model of the paper's measured SDA_SCO communication, "
        "docs/sda.md)",
    )


def descent_rounds(u_max: float, eps_dec: float, *, bid_at_zero: bool = True) -> int:
    """Auction rounds from the first salary ``u_max + eps_dec`` down to the floor salary.

    The salary of round ``t`` is ``u_max + eps_dec - t * eps_dec``; the rounds at a positive
    salary, plus the round at salary 0 with ``bid_at_zero`` (the paper's ``u_max / eps_dec``
    iterations, rounded up).

    Examples
    --------
    >>> descent_rounds(50, 1), descent_rounds(50, 1, bid_at_zero=False), descent_rounds(4, 0.5)
    (51, 50, 9)
    """
    steps = (u_max + eps_dec) / eps_dec
    if not math.isfinite(steps):
        return 2**63
    positive = max(math.ceil(steps * (1 - 1e-12)) - 1, 0)
    return positive + int(bid_at_zero)


def min_engine_rounds(u_max: float, params: SdaParams) -> int:
    """The fewest engine rounds an auction that descends to its floor salary takes."""
    rounds = descent_rounds(u_max, params.eps_dec, bid_at_zero=params.bid_at_zero)
    return _SETUP_ENGINE_ROUNDS + _ENGINE_ROUNDS_PER_AUCTION_ROUND * rounds


# ---------------------------------------------------------------------------- the auction
@dataclass
class _Bid:
    task: int
    robots: NDArray[np.int64]
    services: NDArray[np.int64]
    cost: float


class _SdaRun(RunState[SdaParams]):
    """One run of the auction, one method per agent kind and phase (``_r_`` robots, ``_s_``
    service agents, ``_t_`` task agents); each reads only its own kind's arrays and its inbox.
    The two variants differ only in the task agents' bundle search (:meth:`_t_find`)."""

    def __init__(
        self, problem: Problem, params: SdaParams, *, engine: Engine, rng: np.random.Generator
    ) -> None:
        # transport=reliable: the same protocol through the reliable-delivery layer
        engine = over(engine, params.transport)
        super().__init__(problem, params, engine=engine, rng=rng)
        self.n, self.m, self.S = problem.n_robots, problem.n_tasks, problem.service_types
        self.trace: list[dict[str, Any]] | None = [] if params.trace else None
        self.stats: dict[str, int] = {"bundle_searches": 0, "bids": 0, "lost_bids": 0}
        # recovery (module docstring of coalform.algorithms.recovery): inert on the perfect
        # network, where every phase's replies arrive in its round and every bid is answered
        self.recover = params.recovery != "none"
        self.wait = params.timeout if self.recover else 0
        self.t_silent: dict[int, int] = {}
        self.t_members: dict[int, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}
        self.t_forgot = np.zeros(self.m, dtype=_I64)
        self.s_bids_received = 0
        self.robots_timed_out = 0
        self._t_answered: set[tuple[int, int]] = set()
        self._t_top_seen: set[tuple[int, int]] = set()

    def _deliver(self) -> Inbox:
        """End the round; with recovery, wait (at most ``timeout`` rounds, within the round
        cap) for the replies still in flight."""
        room = min(self.wait, self.params.max_rounds - self.engine.round - 1)
        return gather(self.engine, room)

    # ------------------------------------------------------------------ bundle search
    @abstractmethod
    def _t_find(
        self, j: int, cand: NDArray[np.int64], salary: float
    ) -> tuple[NDArray[np.int64] | None, bool, float]:
        """Task ``j``'s chosen bundle among ranked candidates: ``(bundle, capped, work)``."""

    def _t_needs_search(self, j: int, afford: bool) -> bool:
        """Whether task ``j`` runs its bundle search this round."""
        return afford

    def extra_stats(self) -> dict[str, Any]:
        """Variant-specific entries of ``RunResult.extras``."""
        return {}

    # ------------------------------------------------------------------ setup
    def _r_register(self) -> None:
        cap = self.problem.capability
        self.r_mask = (cap.astype(_I64) << np.arange(self.S, dtype=_I64)).sum(axis=1)
        self.r_cap = cap
        self.r_task = np.full(self.n, UNASSIGNED, dtype=_I64)
        self.r_service = np.full(self.n, UNASSIGNED, dtype=_I64)
        self.r_salary = np.full(self.n, np.nan)
        with self.engine.compute(_R):
            rr, ss = np.nonzero(cap)
            self.engine.send(REGISTER, rr, ss, fields={"services": self.r_mask[rr]})

    def _t_announce_needs(self) -> None:
        p, m, S = self.problem, self.m, self.S
        self.t_req = p.requirements
        self.t_util = p.utilities.astype(float)
        self.t_size = p.task_sizes
        self.t_state = np.full(m, _ACTIVE, dtype=np.int8)
        self.t_price = np.full(m, np.nan)
        self.t_scarcity = np.zeros((m, S))
        jj = np.repeat(np.arange(m, dtype=_I64), S)
        sj = np.tile(np.arange(S, dtype=_I64), m)
        self.engine.send(
            NEED, jj, sj, fields={"count": self.t_req.reshape(-1), "utility": self.t_util[jj]}
        )

    def _s_list(self, inbox: Inbox) -> None:
        """Service agents: store registrations and needs, list their robots to the tasks."""
        n, m, S = self.n, self.m, self.S
        # copies of one robot's registration held by its several agents are identical, so one
        # array stores them (s_listed says who holds it)
        reg = inbox.get(REGISTER)
        self.s_listed = np.zeros((S, n), dtype=bool)
        self.s_listed[reg.dst, reg.src] = True
        self.s_robot_mask = np.zeros(n, dtype=_I64)
        self.s_robot_mask[reg.src] = reg.fields["services"]
        # a robot's home agent (its lowest service) sells it; every agent computes the same
        self.s_home = _lowest_bit(self.s_robot_mask)
        self.s_sold = np.zeros(n, dtype=bool)
        self.s_supply = self.s_listed.sum(axis=1).astype(_I64)
        need = inbox.get(NEED)
        self.s_need = np.zeros((S, m), dtype=_I64)
        self.s_need[need.dst, need.src] = need.fields["count"]
        self.s_util = np.zeros((S, m))
        self.s_util[need.dst, need.src] = need.fields["utility"]
        self.s_done = np.zeros((S, m), dtype=bool)
        self.s_umax = self.s_util.max(axis=1) if m else np.zeros(S)
        ps, pj = np.nonzero(self.s_need > 0)
        lists = [np.flatnonzero(self.s_listed[s]) for s in range(S)]
        counts = np.array([len(lists[s]) for s in ps], dtype=_I64)
        robots = np.concatenate([lists[s] for s in ps]) if len(ps) else np.zeros(0, _I64)
        self.engine.send(
            LISTING,
            ps,
            pj,
            items={"robot": robots, "services": self.s_robot_mask[robots]},
            counts=counts,
        )

    def _t_listed(self, inbox: Inbox) -> None:
        """Task agents: the robots they were listed (all copies of a robot's listing are
        identical, so the robot's data is stored once; t_known says which tasks hold it)."""
        n, m, S = self.n, self.m, self.S
        lst = inbox.get(LISTING)
        self.t_known = np.zeros((m, n), dtype=bool)
        who = lst.dst[lst.item_message()]
        rob = lst.items["robot"].astype(_I64)
        self.t_known[who, rob] = True
        self.t_robot_mask = np.zeros(n, dtype=_I64)
        self.t_robot_mask[rob] = lst.items["services"]
        self.t_robot_cap = ((self.t_robot_mask[:, None] >> np.arange(S)) & 1).astype(bool)
        self.t_robot_nserv = self.t_robot_cap.sum(axis=1)
        # sold notices are broadcasts: every task agent hears the same ones
        self.t_heard_sold = np.zeros(n, dtype=bool)
        self.t_order_version = 0
        self.t_score = np.zeros(n)
        # each task agent draws a random salt once; its random order of the robots is a
        # scrambling hash of (salt, robot), so no per-robot table is kept
        self.t_salt = self.rng.integers(0, 2**64, size=m, dtype=np.uint64, endpoint=False)

    def _setup(self) -> None:
        self._r_register()
        self._t_announce_needs()
        inbox = self._deliver()
        self._s_list(inbox)
        self._s_post_sync()
        inbox = self._deliver()
        self._t_listed(inbox)
        self._s_recv_sync(inbox)

    # ------------------------------------------------------------------ service agents
    def _s_post_sync(self) -> None:
        S = self.S
        homes = np.zeros(S, dtype=_I64)
        unsold = ~self.s_sold & self.s_listed.any(axis=0)
        np.add.at(homes, self.s_home[unsold], 1)
        active = (~self.s_done).sum(axis=1)
        self.engine.broadcast(
            SYNC, np.arange(S, dtype=_I64), fields={"unsold": homes, "active": active}
        )
        self._s_own_sync = (homes, active)

    def _s_recv_sync(self, inbox: Inbox) -> None:
        # every agent adds the others' reports (the broadcast skips the sender) to its own
        b = inbox.get(SYNC)
        homes, active = self._s_own_sync
        total = np.zeros(self.S, dtype=_I64)
        # the latest report of each agent (late ones may arrive together with newer ones)
        last = np.unique(b.src[::-1], return_index=True)[1]
        for k in (len(b) - 1 - last).tolist():
            total[np.arange(self.S) != b.src[k]] += b.fields["unsold"][k]
        self.s_global_unsold = total + homes
        self.s_global_active = active  # identical views: every task tells every agent

    def _s_announce(self, price: float) -> None:
        """Service agents: the salary to every active task (with demand/supply) and robot."""
        active = ~self.s_done
        demand = (self.s_need * active).sum(axis=1)
        scarcity = demand / np.maximum(self.s_supply, 1)
        ss, jj = np.nonzero(active)
        self.engine.send(PRICE, ss, jj, fields={"price": price, "scarcity": scarcity[ss]})
        homed = np.flatnonzero(~self.s_sold & self.s_listed.any(axis=0))
        self.engine.send(SALARY, self.s_home[homed], homed, fields={"salary": price})

    def _s_inbox(self, inbox: Inbox) -> None:
        done = inbox.get(DONE)
        self.s_done[done.dst, done.src] = True
        leave = inbox.get(LEAVE)
        if len(leave):
            self.s_listed[leave.dst, leave.src] = False
            np.subtract.at(self.s_supply, leave.dst, 1)

    def _s_open_requests(self, inbox: Inbox) -> None:
        """Home agents: the table of this round's purchase requests on their robots."""
        b = inbox.get(BID)
        self.s_bids_received = len(b)
        self.s_req_task = b.src.copy()
        self.s_req_home = b.dst.copy()
        self.s_req_robot = b.fields["robot"].astype(_I64)
        self.s_req_prio = (b.fields["surplus"], b.fields["utility"], b.fields["key"])
        self.s_req_live = np.ones(len(b), dtype=bool)
        self.s_req_told = np.zeros(len(b), dtype=bool)

    def _s_clear(self, inbox: Inbox) -> None:
        """Home agents, one clearing step: withdrawals and purchases, then ``top`` notices."""
        self._s_inbox(inbox)
        n = self.n
        q_task, q_robot, q_home = self.s_req_task, self.s_req_robot, self.s_req_home
        wd = inbox.get(WITHDRAW)
        if len(wd):
            gone = np.isin(q_task * n + q_robot, wd.src * n + wd.fields["robot"])
            self.s_req_live &= ~gone
        buy = inbox.get(BUY)
        if len(buy) and self.recover:
            # a late purchase request on a robot already sold (only a delayed status can cause
            # one) is refused: the robot stays with its first buyer
            rob = buy.fields["robot"].astype(_I64)
            first = np.zeros(len(rob), dtype=bool)
            first[np.unique(rob, return_index=True)[1]] = True
            buy = buy.select(first & ~self.s_sold[rob])
        if len(buy):
            rob = buy.fields["robot"].astype(_I64)
            self.s_sold[rob] = True
            np.subtract.at(self.s_supply, buy.dst, 1)
            self.s_listed[buy.dst, rob] = False
            self.engine.send(
                CONFIRM, buy.dst, rob, fields={"task": buy.src, "service": buy.fields["service"]}
            )
            self.engine.broadcast(SOLD, buy.dst, fields={"robot": rob})
            on_sold = self.s_req_live & np.isin(q_robot, rob)
            mine = on_sold & np.isin(q_task * n + q_robot, buy.src * n + rob)
            lost = on_sold & ~mine
            if lost.any():
                self.engine.send(
                    STATUS,
                    q_home[lost],
                    q_task[lost],
                    fields={"robot": q_robot[lost], "top": False},
                )
            self.s_req_live &= ~on_sold
        live = np.flatnonzero(self.s_req_live)
        if live.size:
            prio = self.s_req_prio
            o = live[
                np.lexsort(
                    (
                        q_task[live],
                        -prio[2][live],
                        -prio[1][live],
                        -prio[0][live],
                        q_robot[live],
                    )
                )
            ]
            top = o[first_of_runs(q_robot[o])]
            new = top[~self.s_req_told[top]]
            if new.size:
                self.s_req_told[new] = True
                self.engine.send(
                    STATUS, q_home[new], q_task[new], fields={"robot": q_robot[new], "top": True}
                )

    # ------------------------------------------------------------------ robots
    def _r_hear_salary(self, inbox: Inbox) -> None:
        sal = inbox.get(SALARY)
        self.r_salary[sal.dst] = sal.fields["salary"]

    def _r_confirm(self, inbox: Inbox) -> None:
        """Robots bought this step: record the task and tell their other service agents."""
        conf = inbox.get(CONFIRM)
        if len(conf):
            with self.engine.compute(_R, work=np.ones(len(conf))):
                r = conf.dst
                self.r_task[r] = conf.fields["task"]
                self.r_service[r] = conf.fields["service"]
                others = self.r_cap[r].copy()
                others[np.arange(len(r)), _lowest_bit(self.r_mask[r])] = False
                rr, ss = np.nonzero(others)
                self.engine.send(LEAVE, r[rr], ss)

    # ------------------------------------------------------------------ task agents
    def _t_hear_price(self, inbox: Inbox) -> None:
        pr = inbox.get(PRICE)
        self.t_price[pr.dst] = pr.fields["price"]
        self.t_scarcity[pr.dst, pr.src] = pr.fields["scarcity"]

    def _t_rank(self) -> None:
        """The policy's robot scores, from each task agent's own data: the listings and the
        announced scarcities (identical for all active task agents, so computed once)."""
        if self.params.tie_break == "least-contended":
            active = np.flatnonzero(self.t_state == _ACTIVE)
            scar = self.t_scarcity[active[0]] if len(active) else np.zeros(self.S)
            score = self.t_robot_cap.astype(float) @ scar
            if not np.array_equal(score, self.t_score):
                self.t_score = score
                self.t_order_version += 1

    def _t_order(self, j: int, cand: NDArray[np.int64]) -> NDArray[np.int64]:
        """Task ``j``'s ranking of its candidates (best first) under the tie-break policy."""
        policy = self.params.tie_break
        if policy == "lowest-id":
            return cand
        tag = _scramble(self.t_salt[j] + cand.astype(np.uint64) * _GOLDEN)
        if policy == "random":
            keys: tuple[NDArray[Any], ...] = (tag,)
        elif policy == "fewest-services":
            keys = (tag, self.t_robot_nserv[cand])
        else:
            keys = (tag, self.t_robot_nserv[cand], self.t_score[cand])
        return cand[np.lexsort(keys)]

    def _t_plan(
        self, rec: dict[str, Any] | None, work: NDArray[np.float64]
    ) -> tuple[list[_Bid], list[int]]:
        """Task agents: who can afford a bundle, and its bundle; the tasks that found none.
        ``work[j]`` gets task ``j``'s search time."""
        bids: list[_Bid] = []
        stuck: list[int] = []
        self._t_rank()
        for j in np.flatnonzero(self.t_state == _ACTIVE).tolist():
            salary = float(self.t_price[j])
            k = int(self.t_size[j])
            # a minimal bundle costs k salaries (all unsold robots share one price)
            afford = salary * k <= self.t_util[j] * (1 + 1e-12) + 1e-12
            if not self._t_needs_search(j, afford):
                continue
            t0 = time.perf_counter()
            cand = np.flatnonzero(self.t_known[j] & ~self.t_heard_sold)
            cand = self._t_order(j, cand)
            bundle, capped, _ = self._t_find(j, cand, salary)
            work[j] = time.perf_counter() - t0
            if not afford:
                continue
            if rec is not None:
                rec["affordable"].append(j)
            if bundle is None:
                if not capped:  # robots only leave: no bundle now means none ever
                    stuck.append(j)
                continue
            cost = float(np.full(k, salary).sum())
            if cost > self.t_util[j]:
                continue
            need = self.t_req[j]
            R = np.flatnonzero(need)
            roles = staffing_roles(self.t_robot_cap[bundle][:, R], need[R])
            if roles is None:  # pragma: no cover - the search only returns staffable sets
                raise RuntimeError(f"task {j}: bundle without a role assignment")
            bids.append(_Bid(j, bundle, R[roles], cost))
        return bids, stuck

    def _t_bid(self, rec: dict[str, Any] | None) -> list[_Bid]:
        """Task agents: plan, then send one purchase request per robot of every bundle."""
        work = np.zeros(self.m)
        with self.engine.compute(_T, work=work):
            bids, stuck = self._t_plan(rec, work)
        keys = self.rng.random(len(bids))
        if bids:
            # one request per robot of every bundle: the bid's values repeated over its robots
            of_bid = segment_ids([len(b.robots) for b in bids])
            bidder = np.array([b.task for b in bids], dtype=_I64)
            task = bidder[of_bid]
            robots = np.concatenate([b.robots for b in bids])
            services = np.concatenate([b.services for b in bids])
            surplus = (self.t_util[bidder] - np.array([b.cost for b in bids]))[of_bid]
            key = keys[of_bid]
            self.engine.send(
                BID,
                task,
                _lowest_bit(self.t_robot_mask[robots]),
                fields={
                    "robot": robots,
                    "service": services,
                    "surplus": surplus,
                    "utility": self.t_util[task],
                    "key": key,
                },
            )
        if stuck:
            st = np.array(stuck, dtype=_I64)
            self.t_state[st] = _STUCK
            self.engine.send(
                DONE,
                np.repeat(st, self.S),
                np.tile(np.arange(self.S, dtype=_I64), len(st)),
                fields={"staffed": False},
            )
        self.stats["bids"] += len(bids)
        if rec is not None:
            rec["bids"] = {b.task: b.robots.tolist() for b in bids}
            rec["keys"] = {b.task: float(x) for b, x in zip(bids, keys, strict=True)}
            rec["stuck"] = stuck
        self.t_bid = {b.task: b for b in bids}
        self.t_tops = np.zeros(self.m, dtype=_I64)
        self._t_answered = set()
        self._t_top_seen = set()
        self.t_dead = np.zeros(self.m, dtype=bool)
        return bids

    def _t_clear(self, inbox: Inbox, rec: dict[str, Any] | None, may_buy: bool = True) -> None:
        """Task agents, one clearing step: sold notices, statuses; withdraw a lost bundle's
        other requests, buy a bundle top at every robot (only when ``may_buy``: the round cap
        leaves room for the purchase to complete)."""
        sold = inbox.get(SOLD)
        self.t_heard_sold[sold.fields["robot"].astype(_I64)] = True
        st = inbox.get(STATUS)
        with self.engine.compute(_T):
            if len(st):
                top = st.fields["top"].astype(bool)
                lost_tasks = np.unique(st.dst[~top])
                lost_pairs = set(
                    zip(st.dst[~top].tolist(), st.fields["robot"][~top].tolist(), strict=True)
                )
                for j in lost_tasks.tolist():
                    if self.t_dead[j] or self.t_state[j] != _ACTIVE:
                        continue
                    self.t_dead[j] = True
                    self.stats["lost_bids"] += 1
                    keep = [r for r in self.t_bid[j].robots.tolist() if (j, r) not in lost_pairs]
                    if keep:
                        kr = np.array(keep, dtype=_I64)
                        self.engine.send(
                            WITHDRAW, j, _lowest_bit(self.t_robot_mask[kr]), fields={"robot": kr}
                        )
                if self.recover:
                    self._t_count_tops(st, top)
                else:
                    np.add.at(self.t_tops, st.dst[top], 1)
                ready = np.flatnonzero((self.t_tops > 0) & ~self.t_dead & (self.t_state == _ACTIVE))
                for j in ready.tolist() if may_buy else []:
                    bid = self.t_bid[j]
                    if self.t_tops[j] < len(bid.robots):
                        continue
                    self.t_state[j] = _STAFFED
                    self.t_members[j] = (bid.robots.copy(), bid.services.copy())
                    self.engine.send(
                        BUY,
                        j,
                        _lowest_bit(self.t_robot_mask[bid.robots]),
                        fields={"robot": bid.robots, "service": bid.services},
                    )
                    self.engine.send(
                        DONE, j, np.arange(self.S, dtype=_I64), fields={"staffed": True}
                    )
                    if rec is not None:
                        rec["bought"][j] = bid.robots.tolist()

    def _t_count_tops(self, st: Any, top: NDArray[np.bool_]) -> None:
        """With recovery: a task counts each robot of its current bid once, however many
        (possibly late) ``top`` statuses name it; every status answers its request."""
        robots = st.fields["robot"].astype(_I64)
        self._t_answered.update(zip(st.dst.tolist(), robots.tolist(), strict=True))
        for j, r in zip(st.dst[top].tolist(), robots[top].tolist(), strict=True):
            bid = self.t_bid.get(j)
            if bid is None or (j, r) in self._t_top_seen or not (bid.robots == r).any():
                continue
            self._t_top_seen.add((j, r))
            self.t_tops[j] += 1

    def _t_time_out_silent(self) -> None:
        """With recovery, after a clearing: an active task whose bid was neither bought nor
        lost waited on silence (a request or status lost, or a robot's home agent down). A
        robot that has not answered ``timeout`` bids in a row is presumed gone: the task forgets
        it. On the perfect network every request of such a task is answered (the highest live
        request overall is top everywhere and buys), so this never fires."""
        limit = self.params.timeout
        for j, bid in self.t_bid.items():
            if self.t_state[j] != _ACTIVE or self.t_dead[j]:
                continue
            for r in bid.robots.tolist():
                key = j * self.n + r
                if (j, r) in self._t_answered or self.t_heard_sold[r]:
                    self.t_silent.pop(key, None)
                    continue
                count = self.t_silent.get(key, 0) + 1
                if count >= limit:
                    self.t_silent.pop(key, None)
                    self.t_known[j, r] = False
                    self.t_forgot[j] += 1
                    self.robots_timed_out += 1
                else:
                    self.t_silent[key] = count

    def _roll_call(self) -> tuple[Allocation, list[int], int]:
        """Unreliable network, recovery != none: every task agent polls the robots it bought
        (:func:`~coalform.algorithms.recovery.roll_call`); a task keeps its bundle only if every
        robot answers. Returns the allocation, the tasks lost to presumed crashes (bought, by
        their agent's or their robots' record, but not whole now) and the polls made."""
        n = self.n
        items = sorted(self.t_members.items())
        none = [np.zeros(0, _I64)]
        task = np.concatenate([np.full(len(r), j, _I64) for j, (r, _) in items] or none)
        robot = np.concatenate([r for _, (r, _) in items] or none)
        service = np.concatenate([s for _, (_, s) in items] or none)
        p = self.params
        rc = roll_call(
            self.engine,
            POLL,
            READY,
            task=task,
            robot=robot,
            service=service,
            robot_task=self.r_task,
            robot_service=self.r_service,
            tries=p.tries(),
            wait=p.timeout,
            cap=p.max_rounds,
        )
        missing = np.bincount(task[~rc.confirmed], minlength=self.m)
        whole = np.zeros(self.m, dtype=bool)
        whole[task] = True
        whole &= missing == 0
        keep = rc.confirmed & whole[task]
        a_task = np.full(n, UNASSIGNED, dtype=_I64)
        a_service = np.full(n, UNASSIGNED, dtype=_I64)
        a_task[robot[keep]] = task[keep]
        a_service[robot[keep]] = service[keep]
        believed = set(task.tolist()) | set(self.r_task[self.r_task >= 0].tolist())
        lost = sorted(j for j in believed if not whole[j])
        return Allocation(a_task, a_service), lost, rc.tries

    # ------------------------------------------------------------------ one round
    def _clearing(self, rec: dict[str, Any] | None) -> bool:
        """Resolve the round's bids: greedy by (surplus, utility, random key), computed
        distributedly: a request that is the best live one at its robot is told ``top``; a
        task top at all its robots buys; a robot's sale kills the other requests on it and
        their tasks withdraw their remaining requests. This converges to the sequential greedy
        (iterated local maxima of a fixed priority).

        The engine-round cap is strict: a task buys only when two engine rounds remain for its
        purchase to reach the home agents and their confirmations to reach the robots (all of a
        bundle's in the same round), and a clearing step starts only when it can complete, so
        a capped run never leaves a bundle half bought. Returns False when the cap stopped the
        clearing."""
        cap = self.params.max_rounds
        inbox = self._deliver()
        self._s_open_requests(inbox)
        while True:
            with self.engine.compute(_S):
                self._s_clear(inbox)
            inbox = self._deliver()
            self._r_confirm(inbox)
            self._t_clear(inbox, rec, may_buy=self.engine.round + 2 <= cap)
            if self.engine.idle:
                break
            if self.engine.round + 2 > cap:
                return False
            inbox = self._deliver()
        if rec is not None:
            rec["lost"] = sorted(int(j) for j in np.flatnonzero(self.t_dead))
        if self.recover:
            self._t_time_out_silent()
        return True

    def _auction_round(self, price: float, rec: dict[str, Any] | None) -> bool:
        """One auction round at salary ``price``: announce, bid, clear, synchronise. Returns
        False when the engine-round cap stopped the round."""
        with self.engine.compute(_S):
            self._s_announce(price)
        inbox = self._deliver()
        self._r_hear_salary(inbox)
        self._t_hear_price(inbox)
        self._t_bid(rec)
        if not self._clearing(rec) or self.engine.round + 1 > self.params.max_rounds:
            return False
        with self.engine.compute(_S):
            self._s_post_sync()
        self._s_recv_sync(self._deliver())
        return True

    # ------------------------------------------------------------------ main loop
    def _running(self) -> bool:
        return bool(
            self.s_global_unsold.max(initial=0) > 0 and self.s_global_active.max(initial=0) > 0
        )

    def run(self) -> RunResult:
        params = self.params
        self._setup()
        eps = float(params.eps_dec)
        umax = float(self.s_umax.max()) if self.S else 0.0
        exhaust = params.end == "exhausted"
        # the auction's own bound: the descent, plus one floor sub-round per staffed task
        bound = descent_rounds(umax, eps, bid_at_zero=params.bid_at_zero) + 2
        bound += self.m if exhaust else 0
        if self.recover:  # each presumed-gone robot costs a task up to `timeout` sub-rounds
            bound += params.timeout * (self.n + self.m)
        t = 0
        floor_rounds = 0
        price = umax + eps
        last = False
        cap_hit = False
        ended = "no task to staff"
        while self._running():
            if self.engine.round + _ENGINE_ROUNDS_PER_AUCTION_ROUND > params.max_rounds:
                cap_hit = True
                ended = f"round cap: max_rounds={params.max_rounds} engine rounds"
                break
            if t >= bound:  # pragma: no cover - the auction's own rule ends it before this
                cap_hit = True
                ended = "auction round bound"
                break
            t += 1
            if last:
                floor_rounds += 1  # end=exhausted: another sub-round at the floor salary
            else:
                price = umax + eps - t * eps
                if price <= eps * 1e-9:
                    if not params.bid_at_zero:
                        ended = "salaries reached zero"
                        break
                    price, last = 0.0, True
                elif exhaust and not params.bid_at_zero and price - eps <= eps * 1e-9:
                    last = True  # the last positive salary is this auction's floor
            rec: dict[str, Any] | None = None
            if self.trace is not None:
                rec = {"round": t, "price": price, "affordable": [], "bought": {}}
            finished = self._auction_round(price, rec)
            if self.trace is not None and rec is not None:
                self.trace.append(rec)
            if not finished:
                cap_hit = True
                ended = f"round cap: max_rounds={params.max_rounds} engine rounds"
                break
            # the end rule reads what the service agents received (bids of a crashed task agent,
            # or lost on the way, never arrive); on the perfect network the same as `not bids`
            if last and (not exhaust or not self.s_bids_received):
                ended = (
                    "no task can buy a bundle from the unsold robots at the floor salary"
                    if exhaust
                    else "salaries reached zero"
                )
                break
        else:
            if self.s_global_unsold.max(initial=0) == 0:
                ended = "all robots bought"
            elif t:
                ended = "no task agent is still bidding"
        alloc = Allocation(self.r_task, np.where(self.r_task >= 0, self.r_service, UNASSIGNED))
        lost_to_crash: list[int] = []
        polls = 0
        if self.recover and not self.engine.reliable:
            alloc, lost_to_crash, polls = self._roll_call()
        staffed = int((self.t_state == _STAFFED).sum())
        stuck = int((self.t_state == _STUCK).sum())
        message = (
            f"auction ended ({ended}) after {t} rounds at salary {max(price, 0.0):g}: "
            f"{staffed}/{self.m} tasks bought their bundle, {stuck} found none"
        )
        extras: dict[str, Any] = {
            "auction_rounds": t,
            "floor_rounds": floor_rounds,
            "final_salary": max(price, 0.0),
            "tasks_staffed": staffed,
            "tasks_stuck": stuck,
            "ended": ended,
            "tasks_lost_to_crash": lost_to_crash,
            "robots_timed_out": self.robots_timed_out,
            "roll_call_polls": polls,
            **self.stats,
            **self.extra_stats(),
        }
        if self.trace is not None:
            extras["trace"] = self.trace
        if extras.get("coalition_cap_hits"):
            message += f"; max_coalitions reached {extras['coalition_cap_hits']} times (inexact)"
        if lost_to_crash:
            message += f"; {len(lost_to_crash)} lost to presumed crashes"
        return RunResult(alloc, round_cap_hit=cap_hit, message=message, extras=extras)


class _MatchingRun(_SdaRun):
    """SDA_M's run: bundles by weighted bipartite matching."""

    def _t_find(
        self, j: int, cand: NDArray[np.int64], salary: float
    ) -> tuple[NDArray[np.int64] | None, bool, float]:
        self.stats["bundle_searches"] += 1
        need = self.t_req[j]
        R = np.flatnonzero(need)
        chosen = matching_bundle(self.t_robot_cap[cand][:, R], need[R])
        return (None if chosen is None else cand[chosen]), False, 0.0


class _EnumerationRun(_SdaRun):
    """SDA_SCO's run: bundles by enumerating every coalition."""

    params: SdaScoParams

    def __init__(
        self, problem: Problem, params: SdaParams, *, engine: Engine, rng: np.random.Generator
    ) -> None:
        super().__init__(problem, params, engine=engine, rng=rng)
        self.t_cache: dict[int, tuple[tuple[int, int], NDArray[np.int64] | None, bool]] = {}
        self.coalitions = 0
        self.cap_hits = 0
        self.coalitions_sent = 0
        self.send_evaluated = self.params.coalition_bids == "evaluated"

    def _t_cache_key(self, j: int) -> tuple[int, int]:
        # known robots only ever leave, so how many have left identifies the available set
        # (and how many it forgot as presumed gone, with recovery)
        known_gone = int((self.t_known[j] & self.t_heard_sold).sum()) + int(self.t_forgot[j])
        return known_gone, self.t_order_version

    def _t_needs_search(self, j: int, afford: bool) -> bool:
        # SDA_SCO searches every round its view changed, affordable or not (the paper's
        # O(m n^k) per round); an unchanged view gives the same coalition. Sending what it
        # evaluated, it evaluates every round it is active.
        if self.send_evaluated:
            return True
        hit = self.t_cache.get(j)
        return afford or hit is None or hit[0] != self._t_cache_key(j)

    def _t_send_evaluated(self, j: int, cand: NDArray[np.int64]) -> None:
        """coalition_bids=evaluated: every coalition task ``j`` evaluates this round travels,
        one message each (the same coalitions, in the same order, as the search examines)."""
        k = int(self.t_size[j])
        lead = int(np.flatnonzero(self.t_req[j])[0])
        limit = self.params.max_coalitions
        sent = 0
        for block in combination_blocks(len(cand), k):
            rows = block if limit is None else block[: max(limit - sent, 0)]
            if not len(rows):
                break
            self.engine.send(
                COALITION,
                np.full(len(rows), j, dtype=_I64),
                lead,
                items={"robot": cand[rows].reshape(-1)},
                counts=np.full(len(rows), k, dtype=_I64),
            )
            sent += len(rows)
        self.coalitions_sent += sent

    def _t_find(
        self, j: int, cand: NDArray[np.int64], salary: float
    ) -> tuple[NDArray[np.int64] | None, bool, float]:
        if self.send_evaluated:
            self._t_send_evaluated(j, cand)
        key = self._t_cache_key(j)
        hit = self.t_cache.get(j)
        if hit is not None and hit[0] == key:
            return hit[1], hit[2], 0.0
        self.stats["bundle_searches"] += 1
        need = self.t_req[j]
        R = np.flatnonzero(need)
        members, examined, capped = cheapest_coalition(
            self.t_robot_cap[cand][:, R],
            need[R],
            np.full(len(cand), salary),
            limit=self.params.max_coalitions,
        )
        self.coalitions += examined
        self.cap_hits += int(capped)
        bundle = None if members is None else cand[members]
        self.t_cache[j] = (key, bundle, capped)
        return bundle, capped, float(examined)

    def extra_stats(self) -> dict[str, Any]:
        return {
            "coalitions_enumerated": self.coalitions,
            "coalition_cap_hits": self.cap_hits,
            "coalitions_sent": self.coalitions_sent,
        }


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _scramble(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """The splitmix64 finaliser: a bijection of 64-bit integers that scrambles its input, so
    distinct robots get distinct, random-looking tags under one salt."""
    x = x ^ (x >> np.uint64(30))
    x = x * np.uint64(0xBF58476D1CE4E5B9)
    x = x ^ (x >> np.uint64(27))
    x = x * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def _count(x: int) -> str:
    """A round count for a message: ``1,234`` or, when huge, ``5e+301``."""
    return f"{x:,}" if x < 10**12 else f"{float(x):.3g}"


def _lowest_bit(mask: NDArray[np.int64]) -> NDArray[np.int64]:
    """Index of the lowest set bit of every mask (the robot's home service agent)."""
    mask = np.asarray(mask, dtype=_I64)
    low = mask & -mask
    return np.where(mask > 0, np.log2(np.maximum(low, 1)).astype(_I64), 0)


# ---------------------------------------------------------------------------- the algorithms
_DOCSTRING_COMMON = """

    Protocol, per round ``t`` (salary ``p_t = u_max + eps_dec - t * eps_dec``):

    1. Service agents announce the salary to every active task agent (with their service's
       demand/supply ratio) and to the unsold robots they home (a robot's *home* agent is its
       lowest service; it alone sells the robot, so every conflict over a robot meets there).
    2. A task agent that can afford a bundle (``u_j >= n_j * p_t``: all unsold robots share one
       salary, so a minimal bundle costs ``n_j * p_t``) finds its cheapest bundle among the
       robots it knows to be available and bids: one purchase request per robot, with its
       surplus ``u_j - cost``, its utility and a random key it draws from the given rng. A task
       that can afford a bundle but finds none withdraws for good (robots only ever leave).
    3. Clearing (DECIDE; fixed rules, not parameters): requests are ranked by (surplus,
       utility, random key, lower task index); a home agent tells the best live request on
       each robot that it is ``top``; a task top at all its robots buys the whole bundle at
       once, and purchases are final (no resale);
       a sale kills the other requests on that robot, whose tasks withdraw the rest of their
       bundle and bid again next round. This is the sequential greedy, run distributedly.
    4. Bought robots are confirmed to the robot (which tells its other service agents) and
       announced to all task agents by one broadcast; service agents exchange their unsold and
       active counts. The auction ends when all robots are bought, when no task agent is
       still bidding (our addition, which changes nothing), or at the floor salary (0 with
       ``bid_at_zero``, otherwise the last positive salary) by the ``end`` rule.

    End rule (DECIDE, ``end``): the paper stops "when all robots have been purchased or all
    salaries are zero" and says nothing of a task that loses a conflict in that last round.
    ``exhausted`` (default) holds further sub-rounds at the floor salary, each a full auction
    round through the engine in which every task re-plans its bundle from the unsold robots,
    until a sub-round without a bid (no active task can form, or afford, a complete bundle);
    each sub-round with a bid staffs a task, so there are at most ``m``
    (``extras['floor_rounds']``). ``at-floor`` stops after one round at the floor (a single
    round). **The paper's results need** ``exhausted``: at 1 % tasks a bundle is
    affordable only at salary 0, every task bids in that one round, and ``at-floor`` leaves
    most of them unstaffed (500 robots, (10,5): median 35 % of the optimum, against the
    paper's 100 % success and near-optimal utility); in a homogeneous achievable mission
    ``exhausted`` staffs every task (docs/sda.md has both measured on the paper grid).

    Tie-break inside the bundle (DECIDE, ``tie_break``): every task agent ranks the robots by
    the policy (a strict order: its own random tags, drawn once from the rng, break the
    remaining ties) and takes the staffable bundle of least total rank. That bundle is unique
    (the staffable bundles are the bases of a transversal matroid), so ``sda-sco`` and
    ``sda-m`` choose the same bundles and, from the same seed, produce the same allocation.
    Policies that give all task agents the same order (``lowest-id``, and in practice
    ``least-contended``, whose scores rarely tie) make every bidder of a round want the same
    robots, so about one task wins per round: measured, far lower utility at 1,000 robots.
    With ``trace=true``, ``extras['trace']`` lists every auction round as a dict: ``round``,
    ``price``, ``affordable`` (tasks whose budget covered a bundle and that searched),
    ``bids`` (task -> robots, in the task's rank order), ``keys`` (task -> random key),
    ``bought`` (task -> robots), ``lost`` (tasks that lost a conflict and bid again next round)
    and ``stuck`` (tasks that found no bundle and withdrew); tasks and robots by position.

    Imperfect networks (DECIDE, ``recovery``; :mod:`coalform.algorithms.recovery`): the
    published auction (``none``) does nothing about a lost or late message, and a robot that
    crashes after its purchase stays in the allocation. ``retransmit`` (default): every phase
    waits up to ``timeout`` engine rounds for messages in flight; a task that bid and was
    neither told ``top`` nor ``sold`` on a robot in ``timeout`` bids in a row forgets it
    (presumed gone: lost requests, or its home agent down); at the floor the end rule reads the
    bids that arrived (a crashed task agent's never do); a late purchase of an already sold
    robot is refused; and on an unreliable network the run ends with a roll call: every task
    agent polls the robots it bought (up to ``roll_call_tries`` times; ``timeout``: once) and
    keeps its bundle only if all answer. Agents are not re-hosted: a crashed task agent's task
    is lost, a crashed service agent's robots cannot be sold. ``extras['tasks_lost_to_crash']``
    lists the bought tasks the roll call found short, ``robots_timed_out`` and
    ``roll_call_polls`` count the rest. On the perfect network nothing of this fires: every
    policy gives the published result.

    Auction rounds are at most ``ceil(u_max / eps_dec) + 1`` plus the floor sub-rounds; each
    takes at least 4 engine rounds (``extras['auction_rounds']`` has the auction's own count).
    ``max_rounds`` caps engine rounds strictly (a purchase starts only when the rounds it needs
    remain, so no bundle is left half bought); ``check_params``
    refuses an ``eps_dec`` whose descent would need more. Parameter ranges: ``eps_dec`` finite
    and > 0, ``max_rounds`` an integer >= 6. Everything marked DECIDE is a reconstruction: the
    original paper was not available to us.
    """


_P = TypeVar("_P", bound=SdaParams)


class _SdaBase(Algorithm[_P]):
    source = "Service, Sen & Adams 2014 (simultaneous descending auction), as in the paper"
    applies_to = f"any services-model problem with at most {MAX_SERVICE_TYPES} service types"
    lazy_imports = ("scipy.optimize",)  # linear_sum_assignment in coalform.algorithms.bundles

    def not_applicable(self, problem: Problem) -> str | None:
        if problem.service_types > MAX_SERVICE_TYPES:
            return (
                f"{self.name} sends a robot's service set as one 32-bit mask: at most "
                f"{MAX_SERVICE_TYPES} service types, this problem has {problem.service_types}"
            )
        return None

    def check_params(self, problem: Problem) -> None:
        """Refuse an ``eps_dec`` whose descent to the floor salary needs more engine rounds
        than ``max_rounds`` allows (e.g. ``eps_dec=1e-300`` would never end)."""
        p = self.params
        umax = float(problem.utilities.max()) if problem.n_tasks else 0.0
        rounds = descent_rounds(umax, p.eps_dec, bid_at_zero=p.bid_at_zero)
        need = min_engine_rounds(umax, p)
        if need > p.max_rounds:
            raise InvalidParameterError(
                f"{self.name}: eps_dec={p.eps_dec:g} needs {_count(rounds)} auction rounds to "
                f"descend from u_max + eps_dec = {umax + p.eps_dec:g} to the floor salary, at "
                f"least {_count(need)} engine rounds, but max_rounds={p.max_rounds:,}: raise "
                "eps_dec or max_rounds"
            )


class SdaM(_SdaBase[SdaParams]):
    __doc__ = (
        """SDA_M: the simultaneous descending auction, bundles by weighted bipartite matching.

    A task agent matches its required slots to the ranked available robots with
    ``scipy.optimize.linear_sum_assignment`` (cost = rank), pruned to the first ``n_j``
    candidates of each required service, which returns the same bundle as the full matching.
    It searches only in rounds where it can afford a bundle."""
        + _DOCSTRING_COMMON
        + """
    Examples
    --------
    >>> from coalform.problem import generate
    >>> from coalform.pipeline import solve
    >>> out = solve(generate(40, 10, 3, 2, seed=1), "sda-m")
    >>> out.status.value, out.success
    ('ok', True)
    """
    )

    Params = SdaParams
    State = _MatchingRun
    name = "sda-m"
    summary = "Simultaneous descending auction, bundles by weighted bipartite matching (SDA_M)."


class SdaSco(_SdaBase[SdaScoParams]):
    __doc__ = (
        """SDA_SCO: the simultaneous descending auction, bundles by enumerating coalitions.

    A task agent enumerates *every* coalition of ``n_j`` available robots it was listed (in
    lexicographic order of rank), keeps those that can be staffed (Hall's condition, checked
    with bitsets) and takes the cheapest, the first on ties: ``C(c, n_j)`` coalitions per
    search, exponential in the coalition size by design (the paper: O(m n^k) per round). It
    searches in every round its view (available robots, ranking) changed. Run it under
    ``coalform solve --time-limit S --memory-limit SIZE``: a search past the limits ends as a
    ``timeout`` or ``memory`` outcome. ``max_coalitions`` (None or >= 1) is a safety valve, not
    part of the algorithm: with it a search stops early and takes the best coalition found so
    far.

    What travels about the coalitions (DECIDE, ``coalition_bids``): ``bundle`` (default) sends
    only the chosen bundle's purchase requests, so ``sda-sco`` and ``sda-m`` send identical
    messages, as the paper's text says (the same O((m+n)|S|) per round for both). The paper's
    *measured* SDA_SCO communication (tens of MB at 25 robots, hundreds at 50) is far larger;
    ``evaluated`` is the model that reproduces those magnitudes: every round, every active task
    agent evaluates its coalitions and sends each as one ``sda.coalition`` message (its robot
    list) to the service agent of its first required service. Allocation and rounds are
    unchanged; ``extras['coalitions_sent']`` counts them (docs/sda.md)."""
        + _DOCSTRING_COMMON
        + """
    Examples
    --------
    >>> from coalform.problem import generate
    >>> from coalform.pipeline import solve
    >>> out = solve(generate(20, 50, 3, 2, seed=1), "sda-sco")
    >>> out.status.value, out.success
    ('ok', True)
    """
    )

    Params = SdaScoParams
    State = _EnumerationRun
    name = "sda-sco"
    summary = "Simultaneous descending auction, bundles by enumerating all coalitions (SDA_SCO)."
    applies_to = (
        f"any services-model problem with at most {MAX_SERVICE_TYPES} service types "
        "(exponential in coalition size: the paper ran it up to 50 robots)"
    )

"""RACHNA and RACHNA_dt: the ascending combinatorial auction of service agents and task agents.

Service agents (one per service type) sell robots and track their salaries; task agents bid for
the bundle of robots they still need; robots keep their own salary and take the best offer. Every
message goes through the engine. ``rachna`` uses ``eps_inc = 1``, ``rachna-dt`` ``eps_inc = 1/n``.

The sources do not fix every rule; these are reconstructions (``algorithms.md``: DECIDE), each a
parameter of :class:`RachnaParams` or a documented fixed rule (``docs/policies.md``):

* one salary per robot, shared by all its service agents, initially :data:`INITIAL_SALARY`; the
  robot owns it and tells each of its service agents when it changes (``rachna.salary``);
* ``|S|`` in the acceptance rule is the number of robots in the bundle; a task bids exactly the
  threshold, its bundle's salaries plus one ``eps_inc`` per robot, and never more than its
  utility minus what it pays already; an accepted robot's new salary is its bid price;
* the bundle (``pick``): by default the cheapest complete assignment of the task's open slots to
  the robots it reads in its listings, by weighted bipartite matching
  (:func:`~coalform.algorithms.bundles.matching_assignment`, shared with SDA_M), ties in salary by
  robot index; ``pick="greedy"`` is the earlier rule, per service in ascending index the
  cheapest robots of that service agent's ranking (salary, fewer services, index), never one
  robot for two services, which can miss a complete bundle that exists;
* acceptance (``acceptance``): by default all or nothing: each service agent accepts parts
  greedily, best surplus first, and offers them to the robots; each robot reserves its best
  offer; a task whose every robot reserved commits them, else it cancels every reservation, so
  no task ever gains part of a bundle. ``acceptance="per-service"`` is the earlier rule (each
  service agent's decision and each robot's choice stand on their own);
* a task that cannot afford what it still needs withdraws and releases its robots, which keep
  their salaries (salaries never fall: that bounds the rounds, :func:`round_bound`); a task that
  holds nothing and cannot afford its whole bundle retires for good;
* the auction ends at the first round with no bids (``end``: also no withdrawals, by default),
  at ``max_auction_rounds`` (default: the proven :func:`round_bound`) or at ``max_rounds``
  engine rounds;
* only fully staffed tasks count; robots of incomplete tasks are reported unassigned.

Imperfect networks (``recovery``; :mod:`coalform.algorithms.recovery`). The published
auction is lockstep: a lost or late message is missing from its phase, and a crashed robot that
had joined a task stays in the allocation (``recovery="none"``). ``retransmit`` (default) adds
the least it needs to end by its own rule with robots that are up: every phase waits up to
``timeout`` rounds for messages still in flight; a task missing a listing it asked for waits
and, after ``timeout`` rounds, presumes that service agent gone; the end rule reads the bids
and releases that arrived (a crashed task agent's never do) and, on an unreliable network,
needs ``timeout`` quiet rounds in a row; a robot offered a job that it does not take (its
reservation was cancelled, or the offer was below its salary because its agent missed a
salary notice) answers that service agent with its salary (``rachna.salary``), so that a
service agent that hears nothing from a robot offered a job ``timeout`` rounds in a row can
presume it down and stop listing it (listed again when it speaks); and the run ends with a
roll call (task agents poll their members, ``roll_call_tries`` copies at once, the run's last
exchange; a task keeps them only if the answering members staff it). ``timeout`` is the same
with one copy of each poll. Task and service agents are not re-hosted: a crashed task agent's
task is lost (its members are never polled), a crashed service agent sells nobody.

A crash also leaves a market the survivors cannot clear when the mission needed every robot
(the generated missions do): the auction then runs until salaries price the weakest tasks out,
and with ``eps_inc = 1/n`` that takes ``O(n u / eps_inc)`` hires (a 1,000-robot RACHNA_dt run
that ends in 708 rounds without the crash was still bidding after 8 minutes with 10 robots
down). ``rebid="double"`` (default; only on an unreliable network with recovery) is a jump
bid: a task a member is hired away from (told by ``rachna.outbid``, which carries the raise
the rival paid, in place of ``rachna.left``) bids, per robot, the salary plus twice the larger
of its own last step and that raise, so the step doubles along every chain of robberies and a
task whose step it cannot afford withdraws (or retires), as the published rule has it for the
threshold. Bids stay at least the threshold, the acceptance rules are unchanged, and salaries
still never fall, so :func:`round_bound` holds; ``rebid="threshold"`` is the published bid.
``extras``: ``tasks_lost_to_crash``, ``roll_call_polls``, ``salaries_resent`` (salary answers
to offers not taken), ``robots_timed_out``. On the perfect network no timeout fires, every bid
is the threshold and no roll call is made: every policy gives the published result (tested
against recorded values).

The paper's results (RACHNA_dt staffs every task of every achievable mission it reports) need
``pick="matching"``: the greedy pick can miss a bundle that exists, so RACHNA_dt fails on
tight missions (docs/guide/algorithms.md has the measurements).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.arrays import first_of_runs, ranges, rank_within_runs, segment_ids
from coalform.algorithms.base import Algorithm, RunResult, RunState
from coalform.algorithms.bundles import matching_assignment
from coalform.algorithms.params import param
from coalform.algorithms.recovery import RecoveryParams, gather, roll_call
from coalform.algorithms.transport import Transport, over, transport_param
from coalform.allocation import UNASSIGNED, Allocation
from coalform.errors import InvalidParameterError
from coalform.network.engine import Batch, Engine
from coalform.network.message import AgentKind, message_type
from coalform.problem.model import Problem

__all__ = ["Rachna", "RachnaDT", "RachnaDtParams", "RachnaParams"]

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
RESERVE = message_type(
    "rachna.reserve",
    _R,
    _T,
    fields={"service": "int", "salary": "float"},
    doc="acceptance='atomic': robot -> task: it holds itself for the task's offer, its best.",
)
COMMIT = message_type(
    "rachna.commit",
    _T,
    _R,
    doc="acceptance='atomic': task -> reserved robot: every robot of the bundle reserved; join.",
)
CANCEL = message_type(
    "rachna.cancel",
    _T,
    _R,
    doc="acceptance='atomic': task -> reserved robot: the bundle is incomplete; stay as you are.",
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
OUTBID = message_type(
    "rachna.outbid",
    _R,
    _T,
    fields={"raise": "float"},
    doc="rebid='double' on an unreliable network, in place of rachna.left: robot -> its old "
    "task: it was hired away for `raise` more than that task paid it.",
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
POLL = message_type(
    "rachna.poll",
    _T,
    _R,
    fields={"service": "int"},
    doc="Roll call (unreliable networks, recovery != none): task -> member: are you there?",
)
READY = message_type(
    "rachna.ready", _R, _T, doc="Roll call: member -> the task that polled it: here, serving you."
)
MESSAGE_TYPES = (
    REGISTER,
    REQUEST,
    LISTING,
    BID,
    RELEASE,
    HIRE,
    RESERVE,
    COMMIT,
    CANCEL,
    JOINED,
    LEFT,
    OUTBID,
    SALARY,
    POLL,
    READY,
)
"""Every message type RACHNA sends, in the order of a round."""

# ---------------------------------------------------------------------------- policies
Pick = Literal["matching", "greedy"]
"""How a task chooses its bundle: cheapest complete matching, or the per-service greedy pick."""
Acceptance = Literal["atomic", "per-service"]
"""Whether a task gains its whole bundle or nothing, or whatever parts were accepted."""
Listing = Literal["full", "prefix"]
"""What a listing carries: all the service agent's robots, or the task's size worth of them."""
TieBreak = Literal["index", "random"]
"""Order among bids of equal surplus: task index, or a lottery drawn from the run's rng."""
End = Literal["quiet", "no-bids"]
"""When the auction stops: no bid and no withdrawal in a round, or no bid."""
Rebid = Literal["double", "threshold"]
"""How a task bids after a member is hired away, on an unreliable network: a jump bid whose step
doubles along chains of robberies, or the threshold (the published bid, always on the perfect
network)."""

PHASES_PER_ROUND: dict[str, int] = {"atomic": 7, "per-service": 5}
"""Engine rounds (deliveries) per auction round, by ``acceptance``: request, listing,
bid/release, offers, [reservations, commit/cancel,] notices."""

INITIAL_SALARY = 0.0
"""Reconstruction (DECIDE): every robot's salary before the auction."""

ROUND_LIMIT = 2**53
"""The largest round count (and salary in units of ``eps_inc``) that is exact in a float64;
parameters whose proven round bound exceeds it are refused (:meth:`Rachna.check_params`)."""


def round_bound(problem: Problem, eps_inc: float) -> int:
    """The proven bound on auction rounds: ``2 * n * B + 1`` with ``B = floor(u_max / eps_inc)``.

    Salaries are whole multiples of ``eps_inc`` that never fall; a robot is hired at most ``B``
    times (its salary never exceeds the utility of the task that pays it). A round with a bid
    hires at least one robot (the best bid, by surplus and tie-break order, is first at each of
    its service agents and the best offer of each of its robots, so it is accepted whole); a
    round without bids either ends the auction or has a withdrawal, and a task withdraws only
    while holding robots, i.e. at most once per hire. Hence at most ``n * B`` rounds with bids,
    ``n * B`` with only withdrawals, plus the final round. Exact for any ``eps_inc`` (Python
    integers); :data:`ROUND_LIMIT` caps what a run accepts.

    Examples
    --------
    >>> p = Problem.from_arrays(np.ones((2, 1), bool), np.array([[2]]), [3])
    >>> round_bound(p, 1.0), round_bound(p, 0.5)
    (13, 25)
    """
    u_max = float(np.max(problem.utilities, initial=0.0))
    ratio = u_max / eps_inc
    if not math.isfinite(ratio):
        return 2 * problem.n_robots * ROUND_LIMIT + 1  # beyond any cap: refused by the checks
    return 2 * problem.n_robots * math.floor(ratio + 1e-9) + 1


def check_eps(name: str, problem: Problem, eps_inc: float) -> None:
    """Raise :class:`InvalidParameterError` when ``round_bound`` exceeds :data:`ROUND_LIMIT`.

    Salaries are counted in whole ``eps_inc`` steps up to ``u_max / eps_inc``; beyond ``2**53``
    neither the step counts nor the round bound are exact, and no round cap could cover the
    auction.

    Examples
    --------
    >>> p = Problem.from_arrays(np.ones((2, 1), bool), np.array([[2]]), [3])
    >>> check_eps("rachna", p, 1e-300)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: rachna: eps_inc=1e-300 would need up to 1.2e+301 ...
    """
    bound = round_bound(problem, eps_inc)
    if bound > ROUND_LIMIT:
        u_max = float(np.max(problem.utilities, initial=0.0))
        smallest = u_max * 2 * problem.n_robots / (ROUND_LIMIT - 1)
        raise InvalidParameterError(
            f"{name}: eps_inc={eps_inc:g} would need up to {float(bound):.3g} auction rounds "
            f"(2 n floor(u_max / eps_inc) + 1 with n={problem.n_robots}, u_max={u_max:g}), "
            f"more than the 2**53 any round cap allows; use eps_inc >= {smallest:.3g}"
        )


def _budget_ticks(utilities: NDArray[Any], eps_inc: float) -> NDArray[np.int64]:
    # Salaries are kept as exact integer numbers of eps_inc ("ticks"); floats go on the wire.
    ticks: NDArray[np.int64] = np.floor(np.asarray(utilities, dtype=float) / eps_inc + 1e-9).astype(
        _I64
    )
    return ticks


# ---------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class RachnaParams(RecoveryParams):
    """Parameters of ``rachna`` (``eps_inc = 1``), with the auctions' recovery knobs
    (:class:`~coalform.algorithms.recovery.RecoveryParams`); :class:`RachnaDtParams` for
    ``rachna-dt``. :meth:`Rachna.check_params` also refuses an ``eps_inc`` whose round bound
    exceeds ``2**53`` on the problem (:func:`check_eps`)."""

    eps_inc: float | None = param(
        1.0,
        gt=0,
        doc="wage increase per robot per accepted bid, with 2 n floor(u_max / eps_inc) + 1 <= "
        "2**53 (checked per problem); None: 1/n (n robots)",
    )
    pick: Pick = param(
        "matching",
        doc="matching: the cheapest complete assignment of the open slots (weighted bipartite "
        "matching; the paper's results need it); greedy: per service, cheapest first",
    )
    acceptance: Acceptance = param(
        "atomic",
        doc="atomic: a task gains its whole bundle or nothing (robots reserve, the task commits "
        "or cancels); per-service: each service agent's acceptance stands on its own",
    )
    listing: Listing = param(
        "full",
        doc="full: each listing carries all of the service agent's robots (the paper's O(n) "
        "messages); prefix: only the task's size worth of cheapest robots (same bids, less "
        "traffic)",
    )
    tie_break: TieBreak = param(
        "index",
        doc="order among bids of equal surplus: index (task index) or random (seeded lottery)",
    )
    end: End = param(
        "quiet",
        doc="quiet: stop at the first round with no bid and no withdrawal; no-bids: at the "
        "first round with no bid",
    )
    max_auction_rounds: int | None = param(
        None,
        ge=0,
        le=ROUND_LIMIT,
        doc="auction-round cap; None: the proven bound 2 n floor(u_max / eps_inc) + 1 (never "
        "reached)",
    )
    max_rounds: int | None = param(
        None,
        ge=1,
        le=ROUND_LIMIT,
        doc="engine-round cap (registration included); None: no cap beyond the auction's",
    )
    trace: bool = param(
        False,
        doc="record every round's requests, bids, decisions and hires in extras['trace']",
    )
    rebid: Rebid = param(
        "double",
        doc="how a task bids after a member is hired away, on an unreliable network with "
        "recovery != none: double (default: a jump bid, each robot's salary plus twice the "
        "larger of the task's last step and the raise its rival paid, so the step doubles along "
        "a chain of robberies and the bidding war a crash starts, when the survivors cannot "
        "staff every task, ends in O(log(u / eps_inc)) hires instead of O(n u / eps_inc)); "
        "threshold (the published bid, exactly the threshold); the perfect network always bids "
        "the threshold",
    )
    transport: Transport = transport_param()

    def eps_for(self, problem: Problem) -> float:
        """The wage increase on ``problem``: ``eps_inc``, or ``1/n`` when it is None."""
        return 1.0 / max(problem.n_robots, 1) if self.eps_inc is None else float(self.eps_inc)


@dataclass(frozen=True)
class RachnaDtParams(RachnaParams):
    """Parameters of ``rachna-dt``: those of :class:`RachnaParams`, ``eps_inc`` = 1/n."""

    eps_inc: float | None = param(
        None,
        gt=0,
        doc="wage increase per robot per accepted bid, with 2 n floor(u_max / eps_inc) + 1 <= "
        "2**53 (checked per problem); None (default here): 1/n (n robots)",
    )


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

    ``bids`` are sorted by (task, service); ``accepted``/``rejected`` are the bid parts
    ``(task, service)`` each service agent accepted or rejected; ``declined`` the offers
    ``(robot, task)`` a robot turned down for a better one; ``reserved`` (atomic acceptance) the
    ``(robot, task)`` reservations and ``cancelled`` the tasks whose bundle was not reserved
    whole (they gain nothing); ``withdrawals`` the tasks that could not afford what they still
    need, with the robots they released; ``retired`` the tasks that could not afford their whole
    bundle and stop bidding.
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
    reserved: tuple[tuple[int, int], ...] = ()
    cancelled: tuple[int, ...] = ()


# ---------------------------------------------------------------------------- the auction
class Auction(RunState[RachnaParams]):
    """One RACHNA auction on an engine (the run state), run round by round.

    Agents and their state (each kind in its own arrays):

    * robots (``r_``): their salary (``r_ticks``, in units of ``eps_inc``), employer and
      service. The robot owns its salary: it is the only one that changes it, and it tells every
      service agent it is listed with (a counted ``rachna.salary`` message each);
    * service agents (``s_``): ``s_ticks[s, r]``/``s_services[s, r]``, what agent ``s`` was told
      about the robots registered with it, from which it ranks its robots cheapest first
      (salary, then fewer services, then robot index);
    * task agents (``t_``): their requirements and budget (local knowledge), and their members
      (stored robot-indexed, ``t_holder[r]``: member lists of different tasks are disjoint), the
      service each member performs and the salary it was hired at.

    One :meth:`step` is one auction round of ``PHASES_PER_ROUND[acceptance]`` engine rounds:

    1. every task still short of robots (and not retired) sends a request to the service agent
       of each service it needs;
    2. each service agent answers with its ranked listing (robots with salaries);
    3. each task reads the first ``n_j`` records of each listing (the cheapest; enough, since
       only its ``n_j`` cheapest non-members of a service can be in its cheapest bundle) and
       picks its bundle (``pick``); it bids the threshold ``sum(salary + eps_inc)`` when its
       members' salaries plus the bid fit in its utility; otherwise it withdraws (releases its
       robots) or, holding none, retires for good;
    4. each service agent accepts valid bid parts greedily, best surplus first (then the
       tie-break order), rejecting parts that share a robot with an accepted one, and sends
       offers (``rachna.hire``);
    5. ``acceptance="atomic"``: each robot reserves its best offer (same key) and tells the task;
       6. a task all of whose robots reserved commits them, any other cancels its reservations;
       7. each committed robot joins: its salary becomes the price, it tells the new task, its
       old task (which rebids next round) and its service agents.
       ``acceptance="per-service"``: 5. each robot takes its best offer at once (and tells
       everyone concerned), whatever became of the rest of that bid.

    The auction ends at the first round with no bid (``end="no-bids"``) or with no bid and no
    withdrawal (``end="quiet"``, the default: a task that just released its robots gets one more
    round to bid for its whole bundle), or at a round cap.

    Examples
    --------
    >>> p = Problem.from_arrays(np.ones((2, 1), bool), np.array([[1], [1]]), [5, 3])
    >>> eng = Engine(n_robots=2, n_tasks=2, n_services=1)
    >>> auc = Auction(p, RachnaParams(trace=True), engine=eng, rng=np.random.default_rng(0))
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
        params: RachnaParams,
        *,
        engine: Engine,
        rng: np.random.Generator,
    ) -> None:
        # transport=reliable: the same protocol through the reliable-delivery layer
        engine = over(engine, params.transport)
        super().__init__(problem, params, engine=engine, rng=rng)
        self.eps = params.eps_for(problem)
        check_eps("rachna", problem, self.eps)
        n, m, S = problem.n_robots, problem.n_tasks, problem.service_types
        self.n, self.m, self.S = n, m, S
        self.phases = PHASES_PER_ROUND[params.acceptance]
        bound = round_bound(problem, self.eps)
        cap = params.max_auction_rounds
        self.max_auction_rounds = bound if cap is None else int(cap)
        self.rounds = 0
        self.finished = False
        self.round_cap_hit = False
        self.cap_reason = ""
        self.hires = 0
        self.withdrawals = 0
        self.cancelled = 0
        self.history: list[RoundTrace] = []

        # robots: local knowledge (own services) and own state
        self.r_cap = problem.capability
        self.r_nserv = self.r_cap.sum(axis=1).astype(_I64)
        self.r_ticks = np.full(n, round(INITIAL_SALARY / self.eps), dtype=_I64)
        self.r_task = np.full(n, UNASSIGNED, dtype=_I64)
        self.r_service = np.full(n, UNASSIGNED, dtype=_I64)

        # service agents: what they were told
        self.s_known = np.zeros((S, n), dtype=bool)
        self.s_ticks = np.zeros((S, n), dtype=_I64)
        self.s_services = np.zeros((S, n), dtype=_I64)
        self._ranked: list[NDArray[np.int64]] = [np.zeros(0, dtype=_I64)] * S
        self._dirty = np.ones(S, dtype=bool)

        # task agents: local knowledge (own requirements, utility) and own state
        self.t_req = problem.requirements.astype(_I64)
        self.t_size = self.t_req.sum(axis=1)
        self.t_budget = _budget_ticks(problem.utilities, self.eps)
        if params.tie_break == "random":
            self.t_order = rng.permutation(m).astype(_I64)
        else:
            self.t_order = np.arange(m, dtype=_I64)
        self.t_count = np.zeros((m, S), dtype=_I64)
        self.t_committed = np.zeros(m, dtype=_I64)
        self.t_retired = np.zeros(m, dtype=bool)
        self.t_bid_size = np.zeros(m, dtype=_I64)
        self.t_holder = np.full(n, UNASSIGNED, dtype=_I64)
        self.t_role = np.full(n, UNASSIGNED, dtype=_I64)
        self.t_paid = np.zeros(n, dtype=_I64)
        self._picked = np.zeros(m * n, dtype=bool)
        # recovery (coalform.algorithms.recovery): inert on the perfect network
        self.recover = params.recovery != "none"
        self.wait = params.timeout if self.recover else 0
        self.t_wait = np.zeros(m, dtype=_I64)
        # each task's increment per robot, in ticks (1: the threshold bid; `rebid`)
        self.t_step = np.ones(m, dtype=_I64)
        self.quiet = 0
        self.salaries_resent = 0
        self.robots_timed_out = 0
        self.s_silent = np.zeros((S, n), dtype=np.int32) if self.recover else np.zeros((0, 0))
        self._register()

    def _deliver(self) -> Any:
        """End the round; with recovery, wait (at most ``timeout`` rounds, within the round
        cap) for the replies still in flight."""
        cap = self.params.max_rounds
        room = self.wait if cap is None else min(self.wait, cap - self.engine.round - 1)
        return gather(self.engine, room)

    # ------------------------------------------------------------------ setup
    def _register(self) -> None:
        """Every robot registers with the service agent of each of its services."""
        eng = self.engine
        rr, ss = np.nonzero(self.r_cap)
        with eng.compute(_R):
            eng.send(
                REGISTER,
                src=rr,
                dst=ss,
                fields={"services": self.r_nserv[rr], "salary": self.r_ticks[rr] * self.eps},
            )
        b = self._deliver().get(REGISTER)
        with eng.compute(_S):
            # each service agent s stores what its own registrations said
            self.s_known[b.dst, b.src] = True
            self.s_services[b.dst, b.src] = b.fields["services"]
            self.s_ticks[b.dst, b.src] = np.rint(b.fields["salary"] / self.eps).astype(_I64)
            self._dirty[:] = True

    def _ranking(self, s: int) -> NDArray[np.int64]:
        """Service agent ``s``'s robots, cheapest first (salary, fewer services, index)."""
        if self._dirty[s]:
            robots = np.flatnonzero(self.s_known[s])
            order = np.lexsort((robots, self.s_services[s, robots], self.s_ticks[s, robots]))
            self._ranked[s] = robots[order]
            self._dirty[s] = False
        return self._ranked[s]

    # ------------------------------------------------------------------ one round
    def _cap_reached(self) -> bool:
        if self.rounds >= self.max_auction_rounds:
            self.cap_reason = f"auction-round cap {self.max_auction_rounds} reached"
        elif (
            self.params.max_rounds is not None
            and self.engine.round + self.phases > self.params.max_rounds
        ):
            self.cap_reason = f"engine-round cap {self.params.max_rounds} reached"
        else:
            return False
        self.finished = self.round_cap_hit = True
        log.info("rachna: %s", self.cap_reason)
        return True

    def step(self) -> RoundTrace | None:
        """Run one auction round; the round's trace when tracing, else None.

        Does nothing once :attr:`finished` (the auction ended or hit a round cap).
        """
        if self.finished or self._cap_reached():
            return None
        self.rounds += 1
        eng, eps = self.engine, self.eps
        tr: dict[str, Any] = {}

        # 1. requests: each open task agent, from its own counts ----------------------------
        with eng.compute(_T):
            need = self.t_req - self.t_count
            need[self.t_retired] = 0
            tj, ts = np.nonzero(need > 0)
            eng.send(
                REQUEST,
                src=tj,
                dst=ts,
                fields={"need": need[tj, ts], "limit": self.t_size[tj]},
            )
        if self.params.trace:
            tr["requests"] = tuple(
                (int(j), int(s), int(need[j, s])) for j, s in zip(tj, ts, strict=True)
            )
        req = self._deliver().get(REQUEST)

        # 2. listings: each service agent answers its requests from its own ranking -----------
        with eng.compute(_S):
            self._post_listings(req.src, req.dst, req.fields["limit"])
        lst = self._deliver().get(LISTING)

        # 3. bids, withdrawals, retirements: each task agent on its own listings and state ----
        with eng.compute(_T):
            self._bid(lst, need, tr)
        inbox = self._deliver()
        # the end rule reads what arrived (a crashed task agent's bids never do); on the
        # perfect network the bids and withdrawals sent
        n_bids, n_withdrawn = len(inbox.get(BID)), len(inbox.get(RELEASE))

        # 4. robots obey releases; service agents resolve the bids they received -------------
        rel = inbox.get(RELEASE)
        with eng.compute(_R):
            mine = self.r_task[rel.dst] == rel.src
            self.r_task[rel.dst[mine]] = UNASSIGNED
            self.r_service[rel.dst[mine]] = UNASSIGNED
        with eng.compute(_S):
            self._resolve(inbox.get(BID), tr)
        offers = self._deliver().get(HIRE)

        # 5.-7. robots take (or reserve, and on commit take) their best offer ----------------
        with eng.compute(_R):
            best = self._best_offers(offers, tr)
        if self.params.acceptance == "atomic":
            with eng.compute(_R):
                self._reserve(offers, best)
            reservations = self._deliver().get(RESERVE)
            with eng.compute(_T):
                self._commit_or_cancel(reservations, tr)
            decisions = self._deliver()
            with eng.compute(_R):
                best = self._committed(offers, best, decisions.get(COMMIT))
        with eng.compute(_R):
            self._join(offers, best, tr)
        inbox = self._deliver()
        with eng.compute(_T):
            self._task_notices(inbox.get(LEFT), inbox.get(JOINED), inbox.get(OUTBID))
        with eng.compute(_S):
            sal = inbox.get(SALARY)
            self.s_ticks[sal.dst, sal.src] = np.rint(sal.fields["salary"] / eps).astype(_I64)
            self._dirty[np.unique(sal.dst)] = True
            if self._unreliable:  # a robot that speaks is up: listed again, silence forgiven
                self.s_known[sal.dst, sal.src] = True
                self.s_silent[sal.dst, sal.src] = 0

        if n_bids == 0 and (n_withdrawn == 0 or self.params.end == "no-bids"):
            # with recovery on an unreliable network, `timeout` quiet rounds in a row (a round
            # can be quiet because its bids were lost)
            self.quiet += 1
            if self.quiet >= (self.params.timeout if self._unreliable else 1):
                self.finished = True
        else:
            self.quiet = 0
        if not self.params.trace:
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
            reserved=tr.get("reserved", ()),
            cancelled=tr.get("cancelled", ()),
        )
        self.history.append(record)
        return record

    def run(self) -> RunResult:
        """Step until the auction ends or hits a round cap; the fully staffed tasks."""
        while not self.finished:
            self.step()
        extras: dict[str, Any] = {
            "eps_inc": self.eps,
            "auction_rounds": self.rounds,
            "hires": self.hires,
            "withdrawals": self.withdrawals,
            "cancelled_bids": self.cancelled,
            "retired": int(self.t_retired.sum()),
            "max_salary": float(self.salaries.max(initial=0.0)),
        }
        alloc = self.allocation()
        lost: list[int] = []
        polls = 0
        if self._unreliable:
            alloc, lost, polls = self._roll_call()
        extras["tasks_lost_to_crash"] = lost
        extras["roll_call_polls"] = polls
        extras["salaries_resent"] = self.salaries_resent
        extras["robots_timed_out"] = self.robots_timed_out
        if self.params.trace:
            extras["trace"] = [dataclasses.asdict(t) for t in self.history]
        message = self.cap_reason
        if lost:
            message = "; ".join(m for m in (message, f"{len(lost)} lost to presumed crashes") if m)
        return RunResult(alloc, self.round_cap_hit, message, extras)

    def _s_time_out_silent(self, svc: NDArray[np.int64], robot: NDArray[np.int64]) -> None:
        """Service agents on an unreliable network: a robot offered a job in `timeout` auction
        rounds in a row without a salary notice from it (it joined nothing) is presumed down
        and no longer listed, until it speaks again. Armed only there: on a perfect network a
        contended robot may stay silent for long, and must stay listed."""
        self.s_silent[svc, robot] += 1
        gone = self.s_silent[svc, robot] >= self.params.timeout
        if gone.any():
            self.s_known[svc[gone], robot[gone]] = False
            self.s_silent[svc[gone], robot[gone]] = 0
            self._dirty[np.unique(svc[gone])] = True
            self.robots_timed_out += int(gone.sum())

    @property
    def _unreliable(self) -> bool:
        return self.recover and not self.engine.reliable

    @property
    def _escalate(self) -> bool:
        return self._unreliable and self.params.rebid == "double"

    def _roll_call(self) -> tuple[Allocation, list[int], int]:
        """Unreliable network, recovery != none: every task agent polls its members
        (:func:`~coalform.algorithms.recovery.roll_call`); a task stays staffed only if the
        members that answer still staff it. Returns the allocation, the tasks lost to presumed
        crashes (staffed in their agent's view before, not now) and the polls made."""
        robot = np.flatnonzero(self.t_holder >= 0)
        task, service = self.t_holder[robot], self.t_role[robot]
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
            schedule="at-once",
        )
        count = np.zeros((self.m, self.S), dtype=_I64)
        np.add.at(count, (task[rc.confirmed], service[rc.confirmed]), 1)
        whole = np.all(count >= self.t_req, axis=1)
        keep = rc.confirmed & whole[task]
        a_task = np.full(self.n, UNASSIGNED, dtype=_I64)
        a_service = np.full(self.n, UNASSIGNED, dtype=_I64)
        a_task[robot[keep]] = task[keep]
        a_service[robot[keep]] = service[keep]
        lost = [int(j) for j in np.flatnonzero(self.complete & ~whole)]
        return Allocation(a_task, a_service), lost, rc.tries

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
        full = self.params.listing == "full"
        counts = sizes if full else np.minimum(limits, sizes)
        # One allocation for all records (these listings are most of RACHNA's traffic); robot
        # ids are held as 4-byte ints, their size on the wire.
        offsets = np.r_[0, np.cumsum(counts)]
        robots = np.empty(int(offsets[-1]), dtype=np.int32)
        salaries = np.empty(int(offsets[-1]), dtype=np.float64)
        for lo, hi in groups:
            s = int(services[lo])
            rs = ranked[s]
            sal = self.s_ticks[s, rs] * self.eps
            a, b = int(offsets[lo]), int(offsets[hi])
            if full:
                robots[a:b].reshape(hi - lo, len(rs))[:] = rs
                salaries[a:b].reshape(hi - lo, len(rs))[:] = sal
            else:
                idx = ranges(np.zeros(hi - lo, dtype=_I64), counts[lo:hi])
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
    def _read_listings(
        self, lst: Batch
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """The records each task reads: ``(message, task, robot, ticks)`` in listing order.

        A task reads only the first ``n_j`` records of a listing: it excludes at most
        ``n_j - need_s`` robots there (its members), so its ``need_s`` cheapest others of that
        service are among them, and no other robot of the service is in its cheapest bundle.
        """
        length = np.minimum(lst.counts, self.t_size[lst.dst])
        rec = ranges(lst.offsets[:-1], length)
        rec_msg = segment_ids(length)
        robot = lst.items["robot"][rec].astype(_I64)
        ticks = np.rint(lst.items["salary"][rec] / self.eps).astype(_I64)
        return rec_msg, lst.dst[rec_msg], robot, ticks

    def _pick_greedy(
        self, lst: Batch, need: NDArray[np.int64]
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """Per service in ascending order, each task's cheapest listed robots not yet picked.

        Returns the picked ``(task, robot, role, ticks)`` of every task that found all it needs,
        grouped by (task, role) in ranking order.
        """
        n = self.n
        k = len(lst)
        tasks_k, svc_k = lst.dst, lst.src
        rec_msg, rec_task, robot, ticks = self._read_listings(lst)
        need_k = need[tasks_k, svc_k]
        excluded = self.t_holder[robot] == rec_task
        key = rec_task * n + robot
        chosen = np.zeros(len(rec_msg), dtype=bool)
        rec_svc = svc_k[rec_msg]
        mark = self._picked  # row j (keys j*n .. j*n+n-1) is task j's scratch of its own picks
        for s in np.unique(svc_k):
            cand = np.flatnonzero((rec_svc == s) & ~excluded)
            cand = cand[~mark[key[cand]]]
            msgs = rec_msg[cand]  # ascending: records are grouped by message, in rank order
            take = cand[rank_within_runs(msgs) < need_k[msgs]]
            chosen[take] = True
            mark[key[take]] = True
        mark[key[chosen]] = False
        got = np.bincount(rec_msg[chosen], minlength=k)
        short = np.bincount(tasks_k[got < need_k], minlength=self.m) > 0
        sel = np.flatnonzero(chosen & ~short[rec_task])
        order = np.lexsort((np.arange(len(sel)), rec_svc[sel], rec_task[sel]))
        sel = sel[order]
        return rec_task[sel], robot[sel], rec_svc[sel], ticks[sel]

    def _pick_matching(
        self, lst: Batch, need: NDArray[np.int64]
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """Each task's cheapest complete assignment of its open slots to the robots it read.

        Candidates of a task are ordered by (salary, robot index); its bundle is the first
        staffable one in that order (the least-salary bundle, by the matroid argument of
        :func:`~coalform.algorithms.bundles.matching_bundle`). Two vectorised cases need no
        matching: the task's first ``N`` (its open slots) candidates each offer every service
        it needs (they are that bundle), or each open service's own first candidates are
        disjoint (they meet the per-service lower bound, so they are that bundle); otherwise
        :func:`~coalform.algorithms.bundles.matching_assignment` finds it. Same return as
        :meth:`_pick_greedy`.
        """
        n, S = self.n, self.S
        svc_k = lst.src
        rec_msg, rec_task, robot, ticks = self._read_listings(lst)
        keep = self.t_holder[robot] != rec_task
        rec_msg, rec_task, robot, ticks = rec_msg[keep], rec_task[keep], robot[keep], ticks[keep]
        # one candidate per (task, robot): the services of the task it offers, its salary
        key, inv = np.unique(rec_task * n + robot, return_inverse=True)
        c_task, c_robot = key // n, key % n
        c_cap = np.zeros((len(key), S), dtype=bool)
        c_cap[inv, svc_k[rec_msg]] = True
        c_ticks = np.zeros(len(key), dtype=_I64)
        c_ticks[inv] = ticks
        order = np.lexsort((c_robot, c_ticks, c_task))
        c_task, c_robot, c_cap, c_ticks = (
            c_task[order],
            c_robot[order],
            c_cap[order],
            c_ticks[order],
        )
        slots = need.sum(axis=1)
        start = np.searchsorted(c_task, np.arange(self.m + 1))
        pos = np.arange(len(c_task), dtype=_I64) - start[c_task]
        # fast path: the first N candidates can each fill every open slot
        needed = need > 0
        versatile = (c_cap | ~needed[c_task]).all(axis=1)
        first_gap = np.full(self.m, np.iinfo(_I64).max, dtype=_I64)
        np.minimum.at(first_gap, c_task[~versatile], pos[~versatile])
        asking = np.zeros(self.m, dtype=bool)
        asking[lst.dst] = True
        size = np.diff(start)
        fast = asking & (first_gap >= slots) & (size >= slots)
        take = fast[c_task] & (pos < slots[c_task])
        cum = np.cumsum(need, axis=1)
        role = (pos[:, None] >= cum[c_task]).sum(axis=1)
        parts_t = [c_task[take]]
        parts_r = [c_robot[take]]
        parts_s = [role[take]]
        parts_k = [c_ticks[take]]
        # second fast path: each open service's own cheapest candidates, when no candidate is
        # among them for two services, are a bundle meeting the per-service lower bound
        ci, cs = np.nonzero(c_cap & needed[c_task])
        o = np.lexsort((ci, cs, c_task[ci]))
        ci, cs = ci[o], cs[o]
        sel = rank_within_runs(c_task[ci] * S + cs) < need[c_task[ci], cs]
        ci, cs = ci[sel], cs[sel]
        twice = np.bincount(ci, minlength=len(c_task)) > 1
        clash = np.bincount(c_task[twice], minlength=self.m) > 0
        got = np.bincount(c_task[ci], minlength=self.m)
        fast2 = asking & ~fast & ~clash & (got == slots)
        sel = fast2[c_task[ci]]
        parts_t.append(c_task[ci[sel]])
        parts_r.append(c_robot[ci[sel]])
        parts_s.append(cs[sel])
        parts_k.append(c_ticks[ci[sel]])
        for j in np.flatnonzero(asking & ~fast & ~fast2 & (size >= slots)):
            a, b = int(start[j]), int(start[j + 1])
            services = np.flatnonzero(needed[j])
            found = matching_assignment(c_cap[a:b][:, services], need[j, services])
            if found is None:
                continue
            members, roles = found
            parts_t.append(np.full(len(members), j, dtype=_I64))
            parts_r.append(c_robot[a + members])
            parts_s.append(services[roles])
            parts_k.append(c_ticks[a + members])
        task, rob, svc, tk = (
            np.concatenate(x).astype(_I64) for x in (parts_t, parts_r, parts_s, parts_k)
        )
        order = np.lexsort((rob, tk, svc, task))
        return task[order], rob[order], svc[order], tk[order]

    def _increments(self) -> NDArray[np.int64]:
        """Each task's increment per robot of its bundle, in ticks: 1 (the threshold bid), or
        with ``rebid="double"`` on an unreliable network its step (:meth:`_task_notices`);
        a task that cannot afford it withdraws or retires as for the threshold."""
        if not self._escalate:
            return np.ones(self.m, dtype=_I64)
        return self.t_step

    def _bid(self, lst: Batch, need: NDArray[np.int64], tr: dict[str, Any]) -> tuple[int, int]:
        """Every task agent's decision, vectorised; each uses only its own listings and state."""
        eng, eps = self.engine, self.eps
        pick = self._pick_matching if self.params.pick == "matching" else self._pick_greedy
        task, robot, role, ticks = pick(lst, need)
        inc = self._increments()
        price = np.bincount(task, weights=ticks + inc[task], minlength=self.m)
        price = np.rint(price).astype(_I64)
        asking = np.zeros(self.m, dtype=bool)
        asking[lst.dst] = True
        found = np.zeros(self.m, dtype=bool)
        found[task] = True
        affordable = self.t_committed + price <= self.t_budget
        bidding = asking & found & affordable
        failing = asking & ~bidding
        if self.recover:
            # a task that misses a listing it asked for waits (its request or the listing was
            # lost, or arrived late); after `timeout` such rounds in a row it presumes that
            # service agent gone and gives up as if no bundle existed
            got = np.zeros((self.m, self.S), dtype=bool)
            got[lst.dst, lst.src] = True
            short = ((need > 0) & ~got).any(axis=1)
            self.t_wait = np.where(short, self.t_wait + 1, 0)
            failing = (failing & ~short) | (short & (self.t_wait >= self.params.timeout))
        holds = self.t_count.sum(axis=1) > 0
        withdraw = failing & holds
        retire = failing & ~holds

        # bids: one message per (task, service) part, to that service's agent
        sel = bidding[task]
        task, robot, role, ticks = task[sel], robot[sel], role[sel], ticks[sel]
        self.t_bid_size[:] = np.bincount(task, minlength=self.m)
        part_start = np.flatnonzero(first_of_runs(task * self.S + role))
        counts = np.diff(np.r_[part_start, len(task)])
        p_task, p_svc = task[part_start], role[part_start]
        surplus = (self.t_budget - self.t_committed - price) * eps
        eng.send(
            BID,
            src=p_task,
            dst=p_svc,
            fields={"surplus": surplus[p_task], "order": self.t_order[p_task]},
            items={"robot": robot, "service": role, "price": (ticks + inc[task]) * eps},
            counts=counts,
        )
        # withdrawals: release every member
        members = np.flatnonzero((self.t_holder >= 0) & withdraw[np.maximum(self.t_holder, 0)])
        eng.send(RELEASE, src=self.t_holder[members], dst=members)
        if self.params.trace:
            ends = part_start + counts
            tr["bids"] = tuple(
                BidTrace(
                    int(p_task[q]),
                    int(p_svc[q]),
                    tuple(int(r) for r in robot[a:b]),
                    tuple(float(x) for x in (ticks[a:b] + inc[p_task[q]]) * eps),
                    float(surplus[p_task[q]]),
                )
                for q, (a, b) in enumerate(zip(part_start, ends, strict=True))
            )
            tr["withdrawals"] = tuple(
                (int(j), tuple(int(r) for r in members[self.t_holder[members] == j]))
                for j in np.flatnonzero(withdraw)
            )
            tr["retired"] = tuple(int(j) for j in np.flatnonzero(retire))
        # the withdrawing tasks forget their members; retired tasks stop for good
        self.t_holder[members] = UNASSIGNED
        self.t_role[members] = UNASSIGNED
        self.t_paid[members] = 0
        self.t_count[withdraw] = 0
        self.t_committed[withdraw] = 0
        self.t_retired |= retire
        nw = int(withdraw.sum())
        self.withdrawals += nw
        return len(part_start), nw

    # ------------------------------------------------------------------ phase 4
    def _resolve(self, bids: Batch, tr: dict[str, Any]) -> None:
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
        valid_rec = self.s_known[rsvc, robot] & (price >= self.s_ticks[rsvc, robot] + 1)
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
        if self._unreliable:
            self._s_time_out_silent(rsvc[acc_rec], robot[acc_rec].astype(_I64))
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
        if self.params.trace:
            tr["accepted"] = tuple(
                (int(bids.src[q]), int(svc[q])) for q in np.flatnonzero(accepted)
            )
            tr["rejected"] = tuple(
                (int(bids.src[q]), int(svc[q])) for q in np.flatnonzero(~accepted)
            )

    # ------------------------------------------------------------------ phases 5-7
    def _best_offers(self, offers: Batch, tr: dict[str, Any]) -> NDArray[np.int64]:
        """Each robot's best offer (largest surplus, then tie-break order) it may take."""
        if not len(offers):
            return np.zeros(0, dtype=_I64)
        f = offers.fields
        r = offers.dst
        surplus = np.rint(f["surplus"] / self.eps).astype(_I64)
        order = np.lexsort((f["order"], -surplus, r))
        first = order[first_of_runs(r[order])]
        ticks = np.rint(f["price"][first] / self.eps).astype(_I64)
        fresh = ticks >= self.r_ticks[r[first]] + 1  # the robot's own check of the offer
        best: NDArray[np.int64] = first[fresh]
        if self.params.trace:
            lost = np.ones(len(r), dtype=bool)
            lost[best] = False
            tr["declined"] = tuple(
                (int(a), int(b)) for a, b in zip(r[lost], f["task"][lost], strict=True)
            )
        return best

    def _reserve(self, offers: Batch, best: NDArray[np.int64]) -> None:
        """Each robot holds itself for its best offer and tells that task (atomic acceptance)."""
        f = offers.fields
        self.engine.send(
            RESERVE,
            src=offers.dst[best],
            dst=f["task"][best],
            fields={"service": f["service"][best], "salary": f["price"][best]},
        )

    def _commit_or_cancel(self, reservations: Batch, tr: dict[str, Any]) -> None:
        """A task reserved by every robot it bid for commits them all; any other cancels."""
        j = reservations.dst
        got = np.bincount(j, minlength=self.m)
        whole = (got == self.t_bid_size) & (self.t_bid_size > 0)
        ok = whole[j]
        self.engine.send(COMMIT, src=j[ok], dst=reservations.src[ok])
        self.engine.send(CANCEL, src=j[~ok], dst=reservations.src[~ok])
        broken = np.flatnonzero((self.t_bid_size > 0) & ~whole)
        self.cancelled += len(broken)
        if self.params.trace:
            tr["reserved"] = tuple(
                (int(a), int(b)) for a, b in zip(reservations.src, j, strict=True)
            )
            tr["cancelled"] = tuple(int(x) for x in broken)

    def _committed(
        self, offers: Batch, best: NDArray[np.int64], commits: Batch
    ) -> NDArray[np.int64]:
        """The reserved offers whose task committed (a cancelled reservation simply lapses)."""
        told = np.zeros(self.n, dtype=bool)
        told[commits.dst] = True
        return best[told[offers.dst[best]]]

    def _join(self, offers: Batch, best: NDArray[np.int64], tr: dict[str, Any]) -> None:
        """Each robot takes its offer: new salary, task and service; tells everyone concerned."""
        eps = self.eps
        f = offers.fields
        robots = offers.dst[best]
        task = f["task"][best].astype(_I64)
        service = f["service"][best].astype(_I64)
        ticks = np.rint(f["price"][best] / eps).astype(_I64)
        old = self.r_task[robots].copy()
        old_ticks = self.r_ticks[robots].copy()
        self.r_ticks[robots] = ticks
        self.r_task[robots] = task
        self.r_service[robots] = service
        self.hires += len(robots)
        eng = self.engine
        eng.send(JOINED, src=robots, dst=task, fields={"service": service, "salary": ticks * eps})
        moved = old >= 0
        if self._escalate:
            raised = (ticks[moved] - old_ticks[moved]) * eps
            eng.send(OUTBID, src=robots[moved], dst=old[moved], fields={"raise": raised})
        else:
            eng.send(LEFT, src=robots[moved], dst=old[moved])
        rr, ss = np.nonzero(self.r_cap[robots])
        eng.send(SALARY, src=robots[rr], dst=ss, fields={"salary": ticks[rr] * eps})
        if self._unreliable:
            # a robot that heard an offer and joins nothing (its reservation was cancelled, or
            # the offer was below its salary: its agent missed a salary message) answers the
            # agent with its salary, so that silence means down (`_s_time_out_silent`)
            joined = np.zeros(self.n, dtype=bool)
            joined[robots] = True
            idle = ~joined[offers.dst]
            r_idle = offers.dst[idle]
            eng.send(
                SALARY,
                src=r_idle,
                dst=f["service"][idle],
                fields={"salary": self.r_ticks[r_idle] * eps},
            )
            self.salaries_resent += len(r_idle)
        if self.params.trace:
            tr["hires"] = tuple(
                HireTrace(int(a), int(b), int(c), float(d) * eps, int(e))
                for a, b, c, d, e in zip(robots, task, service, ticks, old, strict=True)
            )

    def _task_notices(self, left: Batch, joined: Batch, outbid: Batch) -> None:
        """Task agents update their member lists: departures first, then arrivals."""
        r, j = np.r_[left.src, outbid.src], np.r_[left.dst, outbid.dst]
        mine = self.t_holder[r] == j
        if len(outbid):
            # hired away by a rival that paid `raise` above this task's salary (rebid="double"):
            # the task's step becomes twice the larger of its own and that raise, so along a
            # chain of robberies it doubles with every hire; doubled in floats, which cannot
            # overflow (a step above the budget is never affordable anyway)
            lost = mine[len(left) :]
            j_out = outbid.dst[lost]
            step = self.t_step.copy()
            raised = np.rint(outbid.fields["raise"][lost] / self.eps).astype(_I64)
            np.maximum.at(step, j_out, raised)
            doubled = np.minimum(2.0 * step, self.t_budget + 1.0).astype(_I64)
            hit = np.zeros(self.m, dtype=bool)
            hit[j_out] = True
            self.t_step = np.where(hit, doubled, self.t_step)
        r, j = r[mine], j[mine]
        np.subtract.at(self.t_count, (j, self.t_role[r]), 1)
        np.subtract.at(self.t_committed, j, self.t_paid[r])
        self.t_holder[r] = UNASSIGNED
        self.t_role[r] = UNASSIGNED
        self.t_paid[r] = 0
        r, j = joined.src, joined.dst
        s = joined.fields["service"].astype(_I64)
        paid = np.rint(joined.fields["salary"] / self.eps).astype(_I64)
        self.t_holder[r] = j
        self.t_role[r] = s
        self.t_paid[r] = paid
        np.add.at(self.t_count, (j, s), 1)
        np.add.at(self.t_committed, j, paid)

    # ------------------------------------------------------------------ results
    @property
    def salaries(self) -> NDArray[np.float64]:
        """Every robot's current salary (its own record)."""
        return np.asarray(self.r_ticks * self.eps, dtype=np.float64)

    @property
    def complete(self) -> NDArray[np.bool_]:
        """Tasks whose agents hold every robot they need."""
        return np.asarray(np.all(self.t_count >= self.t_req, axis=1), dtype=bool)

    @property
    def partial(self) -> NDArray[np.bool_]:
        """Tasks holding some robots but not all they need (part of a bundle)."""
        return np.asarray(~self.complete & (self.t_count.sum(axis=1) > 0), dtype=bool)

    def allocation(self) -> Allocation:
        """Robots of fully staffed tasks with their service; every other robot unassigned."""
        done = self.complete
        task = self.r_task.copy()
        service = self.r_service.copy()
        keep = (task >= 0) & done[np.maximum(task, 0)]
        task[~keep] = UNASSIGNED
        service[~keep] = UNASSIGNED
        return Allocation(task, service)


# ---------------------------------------------------------------------------- the plugins
class Rachna(Algorithm[RachnaParams]):
    """RACHNA with a fixed wage increase (``eps_inc = 1`` by default).

    Service agents sell robots, task agents bid on bundles; a bid is accepted when it is at
    least the bundle's salaries plus ``|S| * eps_inc`` (``|S|``: robots in the bundle, a
    reconstruction) and a task never bids more than its utility. The rules the sources leave
    open are reconstructions, named and documented in :class:`Auction` and the parameters
    (:class:`RachnaParams`). Termination is guaranteed within :func:`round_bound` rounds.

    ``pick="matching"`` (default) is what the paper's results need: with ``pick="greedy"`` a
    task can miss a complete bundle that exists. ``extras``: ``eps_inc``, ``auction_rounds``,
    ``hires``, ``withdrawals``, ``cancelled_bids`` (bundles not reserved whole), ``retired``,
    ``max_salary`` and, with ``trace``, ``trace`` (one dict per round, :class:`RoundTrace`).

    Examples
    --------
    >>> from coalform.problem import generate
    >>> from coalform.pipeline import solve
    >>> out = solve(generate(20, 25, 2, 1, seed=3), "rachna")
    >>> out.status.value, out.round_cap_hit
    ('ok', False)
    """

    name: ClassVar[str] = "rachna"
    summary: ClassVar[str] = "RACHNA ascending combinatorial auction, eps_inc = 1"
    applies_to: ClassVar[str] = "any services-model problem"
    lazy_imports: ClassVar[tuple[str, ...]] = ("scipy.optimize",)  # bundles' matching
    source: ClassVar[str] = (
        "Vig & Adams, Market-based multi-robot coalition formation, DARS 2006; "
        "Vig & Adams, Coalition formation: from software agents to robots, JIRS 2007"
    )
    Params: ClassVar[type[Any]] = RachnaParams
    State: ClassVar[type[RunState[Any]]] = Auction

    def check_params(self, problem: Problem) -> None:
        """Refuse an ``eps_inc`` whose proven round bound exceeds :data:`ROUND_LIMIT`."""
        check_eps(self.name, problem, self.params.eps_for(problem))


class RachnaDT(Rachna):
    """RACHNA_dt: RACHNA with the wage increase scaled to the collective, ``eps_inc = 1/n``.

    With ``eps_inc = 1/n`` no task is priced out by its coalition size alone (``|S| / n <= 1 <=
    u_j``), the paper's motivation. Everything else is :class:`Rachna`.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> from coalform.pipeline import solve
    >>> out = solve(generate(20, 25, 2, 2, seed=3), "rachna-dt")
    >>> out.status.value, out.percent_utility > 0
    ('ok', True)
    """

    name: ClassVar[str] = "rachna-dt"
    summary: ClassVar[str] = "RACHNA_dt ascending combinatorial auction, eps_inc = 1/n"
    Params: ClassVar[type[Any]] = RachnaDtParams

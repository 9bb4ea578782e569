"""GRAPE (Jang, Shin & Tsourdos, IEEE T-RO 2018): a distributed anonymous hedonic game.

Every robot holds a belief ``Pi_i`` about the whole partition (the task of every robot, or the
void coalition), an evolution number ``r_i``, a uniform time stamp ``s_i`` and a ``satisfied``
flag. A round (``algorithms.md``, SOURCE):

1. *Decision* (each robot, on its own belief): evaluate every allowed coalition with the
   coalition size taken from ``Pi_i``, the robot itself counted; move only on a strict
   improvement (beyond ``tolerance``); a move updates ``Pi_i[i]``, increments ``r_i`` and draws
   a new ``s_i``. Then ``satisfied_i = true``.
2. *Broadcast* ``{r_i, s_i, Pi_i}`` to the network neighbours (one transmission each;
   ``12 + 4 + 8 + 4 + 4 n`` bytes by the size model).
3. *Distributed mutex*: each robot adopts the received state with the largest ``(r, s)`` when
   it beats its own (all read the states from before this step); adopting a different
   partition sets ``satisfied_i = false``.

The run stops when every robot is satisfied and none moved: the partition is then Nash stable
under the active rule. That stopping test is the simulator's global view (as in the authors'
code); the robots themselves only act on their own state and what they heard.

Policies (the sources leave both open; ``algorithms.md`` and the issue):

``reward="equal-share"`` (default, eq. 1 of the paper)
    a member of coalition ``C_j`` earns ``u_j / n_j * exp(1 - |C_j| / n_j)``; decreasing in
    ``|C_j|``, so the game has single-peaked-at-one preferences (GRAPE's convergence setting).
``reward="marginal"``
    a member earns what its presence adds to the coalition's peaked reward
    ``R_j(c) = u_j (c / n_j) exp(1 - c / n_j)``, i.e. ``R_j(c) - R_j(c - 1)``; negative past the
    peak ``c = n_j``, so a robot prefers the void (worth 0) to an over-staffed coalition.
``join="any"`` (default, eq. 1 as printed)
    a robot may join any coalition (or the void).
``join="open"``
    a robot only considers coalitions still below their required size (``|C_j| < n_j``
    without it), plus the void and staying put.

Termination under every combination: a robot's payoff depends only on its task and that
task's coalition size, so the game is a singleton congestion game with Rosenthal potential
``sum_j sum_{c=1}^{|C_j|} f_j(c)``; every accepted move strictly increases it (for the marginal
reward the potential is the total peaked reward), the mutex accepts at most one lineage of
moves, and the partition space is finite. ``max_rounds`` is a safeguard.

Implementation (speed without changing what any robot computes): beliefs are references to a
few immutable partition versions (copy-on-write). Robot ``i``'s belief is version ``r_ver[i]``
with its own entry replaced by ``r_own[i]``; robots sharing a version share its coalition
sizes, so each distinct version's value table is computed once and every robot then decides
from the table of its own belief. Broadcasts carry the versions by reference through the engine
(:class:`~coalform.network.engine.SharedItems`), counted as full ``n``-entry messages.
Critical path: work is declared per acting agent as a real collective does it, whatever the
simulation shares: every robot computes the value table of its own belief and its choice (one
unit each), scans the states it heard (its degree) and, when it adopts, copies one partition
(one unit per adopter). The engine apportions each phase's simulated wall time by those shares,
so ``critical_path_s`` is the simulation's time divided as the collective would divide it.

Policy effect on achievable missions (``sum_j n_j <= n``; the generator's have ``= n``):

* ``reward="marginal"`` (either join rule): *every* Nash-stable partition staffs each task
  exactly. A member of an over-full coalition earns ``R_j(c) - R_j(c - 1) < 0`` and strictly
  prefers the void; with no over-full coalition, an under-full one leaves a robot void, and
  that robot strictly gains ``R_j(c + 1) - R_j(c) > 0`` by joining it.
* ``join="open"`` with ``equal-share``: *not* every Nash-stable partition is exact (an
  over-full coalition on a high ``u_j / n_j`` task can be stable: its members gain nothing by
  moving to an under-full low-value task, and under ``open`` nobody may join a full one). The
  run reaches an exact partition anyway because of the path it takes from the void: every move
  is made on a partition, to a coalition below its size, so no belief ever holds an over-full
  coalition; at the end an under-full coalition would leave a void robot that gains by
  joining it. So ``open`` staffs every task exactly *from GRAPE's start*, on every topology.
* ``equal-share`` with ``any`` (eq. 1 as printed, ``grape``) lets robots crowd high-utility
  tasks: a median of about 86 % of the optimum over the paper's 300 single-service trials;
  the authors' own code gives the same coalition sizes (``docs/grape.md``).

``grape-paper`` (:class:`GrapePaper`) is GRAPE with ``join="open"``: it keeps eq. 1's reward
(the paper: the peaked reward "divided evenly among coalition members") and reproduces the
paper's reported results (optimal in all of the paper's 300 single-service trials, each in
exactly ``n + 1`` engine rounds on the complete network: one accepted join per round, the
paper's "about n iterations"). ``marginal`` does as well there, but replaces the reward the
paper states; ``docs/grape.md`` has the evidence.

Imperfect networks (``recovery``; docs/network.md). The mutex is already robust to loss and delay:
a lost or late state is stale and loses to a newer one (higher evolution number), and every
robot re-broadcasts its whole state every round, so there is nothing to retransmit. What GRAPE
as published lacks is any notion of a robot that stops: a crashed robot keeps its place in
every belief (its coalition looks staffed), and its last choice stays in the allocation,
which the checker then rejects (``recovery="none"``). The stop test stays the simulator's
global check (every robot satisfied, none moved); a crashed robot is frozen, so it never blocks
it. ``recovery="timeout"`` (default) adds: a robot that hears nothing from a radio neighbour
for ``timeout`` rounds (default 10: with loss ``p`` a live neighbour is missed that long with
probability ``p^10``) presumes it failed and moves it to the void in its own belief, as a move
(new evolution number and stamp), so the mutex spreads it and the robots re-decide (another
robot can take the free place); a presumed robot that speaks again adopts the newer partition,
finds itself void and re-decides. Once any robot has missed a broadcast, the run stops only
after ``timeout + 1`` quiet rounds, so a robot that crashes during them is presumed failed
first (a robot that crashes less than ``timeout`` rounds before the stop can remain: no
protocol detects it in time; the harness's crash window, the first half of the lossless run,
keeps crashes far from the end). The allocation is then the survivors' partition: each robot
heard within ``timeout`` rounds, where the partition most robots hold puts it. On the perfect
network nothing is ever missed, so every result is the published one. (GRAPE has no task
or service agents.)

Outcome extras: ``moves_attempted`` (decisions to move, summed over rounds, including moves the
mutex later overrode), ``round_cap`` (the engine-round cap in force), ``max_distinct_beliefs``
(the most distinct partition versions held at once: 1 or 2 on the complete network) and
``void_robots`` (robots in no coalition at the end), ``presumed_failed`` (robots some neighbour
presumed failed) and ``tasks_lost_to_crash`` (tasks that had a member presumed failed and end
below their size).

Measured (``benchmarks/bench_grape.py``): at 1,000 robots and 500 tasks, fully connected, every
robot joins once and no robot ever moves twice, so the run takes ``n + 1`` rounds and
``(n + 1) n`` broadcasts of ``4,028`` bytes, about 4 GB.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.arrays import segment_ids
from coalform.algorithms.base import Algorithm, RunResult, RunState
from coalform.algorithms.params import Params, param
from coalform.algorithms.transport import Transport, over, transport_param
from coalform.allocation import Allocation
from coalform.network.engine import Batch, Engine, SharedItems
from coalform.network.message import AgentKind, message_type
from coalform.problem.model import Problem

__all__ = ["Grape", "GrapePaper", "GrapePaperParams", "GrapeParams"]

log = logging.getLogger(__name__)

VOID = -1
"""The void coalition (no task)."""

STATE = message_type(
    "grape_state",
    AgentKind.ROBOT,
    AgentKind.ROBOT,
    fields={"evolution": "int", "stamp": "float"},
    items={"task": "int"},
    doc="A robot's {r_i, s_i, Pi_i}: evolution number, time stamp, partition belief.",
)

JoinPolicy = Literal["any", "open"]
RewardPolicy = Literal["equal-share", "marginal"]
GrapeRecovery = Literal["timeout", "none"]


def coalition_reward(
    utility: NDArray[np.floating] | float,
    size: NDArray[np.floating] | float,
    c: NDArray[np.floating] | float,
    reward: RewardPolicy = "equal-share",
) -> NDArray[np.float64]:
    """A member's reward in a coalition of ``c`` robots (itself counted) for a task.

    ``equal-share``: ``u / n * exp(1 - c / n)`` (eq. 1); ``marginal``:
    ``R(c) - R(c - 1)`` with ``R(c) = u (c / n) exp(1 - c / n)``.

    Examples
    --------
    >>> float(coalition_reward(10, 2, 2))
    5.0
    >>> round(float(coalition_reward(10, 2, 3, "marginal")), 4)
    -0.902
    """
    u = np.asarray(utility, dtype=float)
    n = np.asarray(size, dtype=float)
    c = np.asarray(c, dtype=float)
    if reward == "equal-share":
        return np.asarray(u / n * np.exp(1.0 - c / n))
    peak = u * (c / n) * np.exp(1.0 - c / n)
    before = u * ((c - 1.0) / n) * np.exp(1.0 - (c - 1.0) / n)
    return np.asarray(peak - before)


class _Versions:
    """Immutable partition versions with their coalition sizes (the copy-on-write store)."""

    def __init__(self, n_tasks: int) -> None:
        self.m = n_tasks
        self.arrays: dict[int, NDArray[np.int64]] = {}
        self.counts: dict[int, NDArray[np.int64]] = {}
        self._by_obj: dict[int, int] = {}
        self._next = 0

    def add(self, arr: NDArray[np.int64]) -> int:
        known = self._by_obj.get(id(arr))
        if known is not None and self.arrays.get(known) is arr:
            return known
        arr.flags.writeable = False
        vid = self._next
        self._next += 1
        self.arrays[vid] = arr
        on = arr[arr != VOID]
        self.counts[vid] = np.bincount(on, minlength=self.m).astype(np.int64)
        self._by_obj[id(arr)] = vid
        return vid

    def add_rows(self, rows: NDArray[np.int64]) -> NDArray[np.int64]:
        """Add every row of ``rows`` (a fresh matrix) as a version; returns their ids."""
        rows.flags.writeable = False
        k, n = rows.shape
        # one bincount over every row at once: row r's tasks (void shifted to 0) at r (m + 1) + t
        flat = segment_ids(np.full(k, n)) * (self.m + 1) + (rows + 1).reshape(-1)
        counts = np.bincount(flat, minlength=k * (self.m + 1)).reshape(k, self.m + 1)[:, 1:]
        ids = np.arange(self._next, self._next + k, dtype=np.int64)
        self._next += k
        for vid, arr, c in zip(ids.tolist(), rows, counts, strict=True):
            self.arrays[vid] = arr
            self.counts[vid] = c
            self._by_obj[id(arr)] = vid
        return ids

    def prune(self, alive: NDArray[np.int64]) -> None:
        if len(self.arrays) == 1:
            return
        lo = int(alive.min()) if len(alive) else -1
        keep = {lo} if len(alive) and lo == alive.max() else set(np.unique(alive).tolist())
        for vid in [v for v in self.arrays if v not in keep]:
            del self._by_obj[id(self.arrays[vid])]
            del self.arrays[vid]
            del self.counts[vid]


@dataclass(frozen=True)
class GrapeParams(Params):
    """Parameters of ``grape`` (eq. 1 as printed: any coalition may be joined, equal shares)."""

    join: JoinPolicy = param(
        "any", doc="any: join any coalition (eq. 1); open: only under-sized ones"
    )
    reward: RewardPolicy = param(
        "equal-share", doc="equal-share: eq. 1; marginal: change in coalition peaked reward"
    )
    max_rounds: int | None = param(
        None, ge=1, doc="engine round cap (None: 4 n^2 ecc + 100, ecc >= diameter / 2)"
    )
    tolerance: float = param(
        1e-9, ge=0, lt=1, doc="a move needs a gain above tolerance x max(1, |v|)"
    )
    recovery: GrapeRecovery = param(
        "timeout",
        doc="timeout (default): a robot presumes a neighbour silent for `timeout` rounds "
        "failed and moves it to the void in its belief; once a silence was heard the run "
        "stops after timeout + 1 quiet rounds; none: GRAPE as published (a crashed robot "
        "keeps its place)",
    )
    timeout: int = param(10, ge=1, doc="rounds of silence before a neighbour is presumed failed")
    transport: Transport = transport_param()


@dataclass(frozen=True)
class GrapePaperParams(GrapeParams):
    """Parameters of ``grape-paper``: as ``grape`` but ``join="open"`` by default."""

    join: JoinPolicy = param(
        "open", doc="open (default here): only under-sized coalitions; any: eq. 1 as printed"
    )


class _GrapeRun(RunState[GrapeParams]):
    """One run: every robot's copy-on-write belief, evolution number, stamp and flag.

    Robot ``i``'s belief ``Pi_i`` is version ``r_ver[i]`` of :attr:`store` with its own entry
    replaced by ``r_own[i]``; ``r_counted[i]`` is that version's entry for robot ``i`` (where the
    version counts it, which may be stale after a move).
    """

    def __init__(
        self, problem: Problem, params: GrapeParams, *, engine: Engine, rng: np.random.Generator
    ) -> None:
        # transport=reliable: the same protocol through the reliable-delivery layer
        engine = over(engine, params.transport)
        super().__init__(problem, params, engine=engine, rng=rng)
        n, m = problem.n_robots, problem.n_tasks
        self.n, self.m = n, m
        # Task data every robot knows (the mission: utilities and required sizes).
        self.t_util = problem.utilities.astype(float)
        self.t_size = problem.task_sizes.astype(float)
        self.t_size_i = problem.task_sizes.astype(np.int64)
        self.cap = params.max_rounds if params.max_rounds is not None else _default_cap(engine, n)
        self.store = _Versions(m)
        v0 = self.store.add(np.full(n, VOID, dtype=np.int64))
        self.r_ver = np.full(n, v0, dtype=np.int64)
        self.r_own = np.full(n, VOID, dtype=np.int64)
        self.r_counted = np.full(n, VOID, dtype=np.int64)
        self.r_evo = np.zeros(n, dtype=np.int64)
        self.r_stamp = rng.random(n) if m and n else np.zeros(n)
        self.r_satisfied = np.zeros(n, dtype=bool)
        self.robots = np.arange(n, dtype=np.int64)
        self.max_versions = 1
        # recovery=timeout: rounds since each robot was last heard by anyone (the allocation's
        # test), and per listener: on the complete network a broadcast is heard by every robot
        # up or by none, so one count per sender; elsewhere one per (listener, neighbour)
        self.recover = params.recovery == "timeout"
        self.r_unheard = np.zeros(n, dtype=np.int64)
        self.pair_silent: NDArray[np.int32] | None = None
        self.pair_heard: NDArray[np.bool_] | None = None
        self._links: tuple[object, NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]] | None
        self._links = None
        self.silence_seen = False
        self.presumed_failed = 0
        self.t_lost_members = np.zeros(m, dtype=bool)

    def run(self) -> RunResult:
        n, m, engine = self.n, self.m, self.engine
        if m == 0 or n == 0:
            return RunResult(Allocation.empty(n), message="no tasks: every robot stays void")
        moves_total = 0
        stopped = False
        quiet = 0
        while engine.round < self.cap:
            moved = self.decide_and_move()
            moves_total += moved
            batch = self.broadcast()
            self.mutex(batch)
            if self.recover:
                moved += self.watch(batch)
            self.store.prune(self.r_ver)
            if moved == 0 and self.r_satisfied.all():
                # the published stop test (the simulator's global check); once a robot has
                # missed a broadcast, timeout + 1 quiet rounds, so that a robot that crashed
                # just before is presumed failed (a move) before the run stops
                quiet += 1
                if quiet >= (self.params.timeout + 1 if self.silence_seen else 1):
                    stopped = True
                    break
            else:
                quiet = 0

        cap = self.cap
        cap_hit = not stopped
        if cap_hit:
            log.warning("grape: round cap %d reached before Nash stability", cap)
        task = self.r_own.copy()
        if self.recover and self.silence_seen:
            task = self._survivors_partition(task)
        service = np.where(task != VOID, 0, VOID)
        msg = "Nash stable" if stopped else f"round cap {cap} reached (not known to be stable)"
        return RunResult(
            Allocation(task, service),
            round_cap_hit=cap_hit,
            message=msg,
            extras={
                "moves_attempted": moves_total,
                "round_cap": cap,
                "max_distinct_beliefs": self.max_versions,
                "void_robots": int((task == VOID).sum()),
                "presumed_failed": self.presumed_failed,
                "tasks_lost_to_crash": self._tasks_lost(task),
            },
        )

    # ------------------------------------------------------------------ 1. decision
    def decide_and_move(self) -> int:
        """Every robot decides on its own belief and moves; returns the number of movers."""
        move_to = self.decide()
        movers = np.flatnonzero(move_to != self.r_own)
        self.r_own[movers] = move_to[movers]
        self.r_evo[movers] += 1
        self.r_stamp[movers] = self.rng.random(len(movers))
        self.r_satisfied[:] = True
        return len(movers)

    def decide(self) -> NDArray[np.int64]:
        """Every robot's choice (its own task when it does not move), from its own belief."""
        p = self.params
        util, size, size_i = self.t_util, self.t_size, self.t_size_i
        uniq, row = _distinct(self.r_ver)
        cnt = np.stack([self.store.counts[int(v)] for v in uniq])  # (V, m) coalition sizes
        # The simulation computes one value table per distinct belief; in a collective every
        # robot computes the table of its own belief, so the work is declared per robot.
        with self.engine.compute(AgentKind.ROBOT, work=np.ones(self.n)):
            # joining task j (not counted there yet) makes a coalition of cnt_j + 1 ...
            val0 = coalition_reward(util, size, cnt + 1.0, p.reward)
            if p.join == "open":
                val0 = np.where(cnt < size_i, val0, -np.inf)
            # ... and in the task where the belief already counts the robot, of cnt_j
            val1 = coalition_reward(util, size, cnt.astype(float), p.reward)
            open1 = (cnt - 1) < size_i
            top = np.argsort(-val0, axis=1, kind="stable")[:, : min(3, len(util))]
        with self.engine.compute(AgentKind.ROBOT, work=np.ones(self.n)):
            return self._choose(row, cnt, val0, val1, open1, top)

    def _choose(
        self,
        row: NDArray[np.int64],
        cnt: NDArray[np.int64],
        val0: NDArray[np.float64],
        val1: NDArray[np.float64],
        open1: NDArray[np.bool_],
        top: NDArray[np.int64],
    ) -> NDArray[np.int64]:
        # Each robot i, from its own belief only (table row[i]): a = where the belief counts i,
        # o = its own current task; the others' coalition sizes are cnt minus i at a.
        p = self.params
        util, size = self.t_util, self.t_size
        a, o = self.r_counted, self.r_own
        o_safe = np.where(o == VOID, 0, o)
        others_o = cnt[row, o_safe] - (a == o)
        cur = np.where(
            o == VOID,
            0.0,
            coalition_reward(util[o_safe], size[o_safe], others_o + 1.0, p.reward),
        )
        # best alternative task j != o: the first of the top-3 table entries not in {a, o}
        best_v = np.full(len(o), -np.inf)
        best_j = np.full(len(o), VOID, dtype=np.int64)
        for col in range(top.shape[1] - 1, -1, -1):  # last assignment wins: 3rd best to best
            t = top[row, col]
            v = val0[row, t]
            ok = (t != a) & (t != o) & np.isfinite(v)
            best_v = np.where(ok, v, best_v)
            best_j = np.where(ok, t, best_j)
        # the entry for a (when a is a task other than o) uses the size with i counted
        a_safe = np.where(a == VOID, 0, a)
        use_a = (a != VOID) & (a != o)
        if p.join == "open":
            use_a &= open1[row, a_safe]
        va = np.where(use_a, val1[row, a_safe], -np.inf)
        better_a = (va > best_v) | ((va == best_v) & use_a & (a_safe < best_j))
        best_v = np.where(better_a, va, best_v)
        best_j = np.where(better_a, a, best_j)
        # the void is always allowed (worth 0) for a robot in a coalition
        void_better = (o != VOID) & (best_v < 0.0)
        best_v = np.where(void_better, 0.0, best_v)
        best_j = np.where(void_better, VOID, best_j)
        gain = best_v - cur
        moves = np.isfinite(best_v) & (gain > p.tolerance * np.maximum(1.0, np.abs(cur)))
        return np.where(moves, best_j, o)

    # ------------------------------------------------------------------ 2. broadcast
    def broadcast(self) -> Batch:
        """Every robot broadcasts ``{r_i, s_i, Pi_i}`` to its neighbours (beliefs by reference)."""
        n, engine = self.n, self.engine
        ver = self.r_ver
        if ver.min() == ver.max():
            uniq, local = ver[:1], np.zeros(n, dtype=np.int64)
        else:
            uniq, local = np.unique(ver, return_inverse=True)
        self.max_versions = max(self.max_versions, len(uniq))
        shared = SharedItems(
            tuple({"task": self.store.arrays[int(v)]} for v in uniq),
            ref=local.reshape(-1),
            patch_at=self.robots,
            patch={"task": self.r_own},
        )
        engine.broadcast(
            STATE,
            self.robots,
            scope="neighbours",
            fields={"evolution": self.r_evo, "stamp": self.r_stamp},
            shared=shared,
        )
        return engine.deliver().get(STATE)

    # ------------------------------------------------------------------ 3. mutex
    def mutex(self, batch: Batch) -> None:
        """Adopt the best heard state where it beats one's own pre-step state."""
        engine, store = self.engine, self.store
        ver, counted, own = self.r_ver, self.r_counted, self.r_own
        evo, stamp = self.r_evo, self.r_stamp
        if not len(batch):  # everything lost or still delayed: nobody adopts
            return
        sh = batch.shared
        assert sh is not None and sh.patch is not None
        patch = sh.patch["task"]
        r_msg = batch.fields["evolution"]
        s_msg = batch.fields["stamp"]
        # every robot scans the states it heard (its degree), however the simulation shares
        with engine.compute(AgentKind.ROBOT, work=engine.topology.degree().astype(float)):
            # exact lexicographic rank of (r, s) per message
            order = np.lexsort((s_msg, r_msg))
            rank = np.empty(len(order), dtype=np.int64)
            rank[order] = np.arange(len(order))
            best = batch.best_heard(rank)
            # own pre-step state vs the best heard one
            has = best >= 0
            b = np.where(has, best, 0)
            beats = has & ((r_msg[b] > evo) | ((r_msg[b] == evo) & (s_msg[b] > stamp)))
        adopters = np.flatnonzero(beats)
        if len(adopters) == 0:
            return
        msgs, q = np.unique(best[adopters], return_inverse=True)
        q = q.reshape(-1)
        # every adopter copies the partition it received (the simulation makes one copy per
        # distinct message; the work is each adopter's)
        with engine.compute(AgentKind.ROBOT, work=np.ones(len(adopters))):
            senders = batch.src[msgs]
            received = np.stack([sh.payloads[int(sh.ref[k])]["task"] for k in msgs])
            received[np.arange(len(msgs)), senders] = patch[msgs]
            vids = store.add_rows(received)
            # did the adopted partition differ from the adopter's own belief (ver, own)?
            old_uniq, old_row = _distinct(ver[adopters])
            pair = q * len(old_uniq) + old_row
            pairs, p_inv = np.unique(pair, return_inverse=True)
            old_rows = np.stack([store.arrays[int(v)] for v in old_uniq])
            n_diff = np.count_nonzero(
                received[pairs // len(old_uniq)] != old_rows[pairs % len(old_uniq)], axis=1
            )
            new_own = received[q, adopters]
            at_i = (counted[adopters] != new_own).astype(np.int64)
            differs = ((n_diff[p_inv.reshape(-1)] - at_i) > 0) | (own[adopters] != new_own)
            # a sender that neither moved nor adopted since sending (same (r, s), beaten by
            # nothing) holds exactly the partition it sent: share that version
            keep = ~beats[senders] & (r_msg[msgs] == evo[senders]) & (s_msg[msgs] == stamp[senders])
            ver[senders[keep]] = vids[keep]
            counted[senders[keep]] = own[senders[keep]]
            ver[adopters] = vids[q]
            counted[adopters] = new_own
            own[adopters] = new_own
            evo[adopters] = r_msg[best[adopters]]
            stamp[adopters] = s_msg[best[adopters]]
            self.r_satisfied[adopters[differs]] = False

    # ------------------------------------------------------------------ 4. recovery
    def watch(self, batch: Batch) -> int:
        """recovery=timeout: count each neighbour's silence; a robot that has not heard a
        neighbour (in its radio range) for ``timeout`` rounds presumes it failed and moves it to
        the void in its own belief, as a move (evolution number up, new stamp), so the mutex
        spreads the change. A robot never presumes itself failed; a presumed robot that speaks
        again adopts the newer partition, finds itself void and re-decides. Returns the number
        of robots that changed their belief this way."""
        n, limit = self.n, self.params.timeout
        heard = np.zeros(n, dtype=bool)
        heard[batch.src] = True
        self.r_unheard = np.where(heard, 0, self.r_unheard + 1)
        # a robot nobody heard (lost, or down: a crashed robot out of everyone's range too)
        self.silence_seen |= not heard.all()
        topo = self.engine.topology
        if topo.complete:
            gone = np.flatnonzero(self.r_unheard == limit)
            if not len(gone):
                return 0
            listeners = np.setdiff1d(self.robots, gone)
            pairs_i = np.repeat(listeners, len(gone))
            pairs_j = np.tile(gone, len(listeners))
        else:
            if self.pair_silent is None:
                self.pair_silent = np.zeros(n * n, dtype=np.int32)  # (listener, neighbour)
                self.pair_heard = np.zeros(n * n, dtype=bool)
            assert self.pair_heard is not None
            adj = topo.adjacency
            if self._links is None or self._links[0] is not adj:
                coo = adj.tocoo()  # kept while the links stay (every round unless robots move)
                ii, jj = coo.row.astype(np.int64), coo.col.astype(np.int64)
                self._links = (adj, ii, jj, ii * n + jj)
            _, ii, jj, link = self._links
            msg, recv = batch.heard()
            # which links (i, j) carried a delivery to i from j this round: a pair that is no
            # link now (the robots moved apart since sending) counts for none
            heard_at = recv * n + batch.src[msg]
            self.pair_heard[heard_at] = True
            got = self.pair_heard[link]
            self.pair_heard[heard_at] = False
            # a link's silence: reset where heard, one more round where not
            silent = np.where(got, 0, self.pair_silent[link] + 1).astype(np.int32)
            self.pair_silent[link] = silent
            self.silence_seen |= bool((~got).any())
            hit = silent == limit
            pairs_i, pairs_j = ii[hit], jj[hit]
        return self._presume_failed(pairs_i, pairs_j)

    def _presume_failed(self, who: NDArray[np.int64], whom: NDArray[np.int64]) -> int:
        """Listener ``who[k]`` moves ``whom[k]`` to the void in its belief, where it counts it."""
        store = self.store
        counted = (
            np.array(
                [store.arrays[int(v)][j] for v, j in zip(self.r_ver[who], whom, strict=True)],
                dtype=np.int64,
            )
            if len(who)
            else np.zeros(0, dtype=np.int64)
        )
        live = counted != VOID
        who, whom, counted = who[live], whom[live], counted[live]
        if not len(who):
            return 0
        self.t_lost_members[counted] = True
        self.presumed_failed += len(np.unique(whom))
        # one new version per (listener's version, set of robots it voids): usually one
        groups: dict[tuple[int, tuple[int, ...]], list[int]] = {}
        for i in np.unique(who).tolist():
            key = (int(self.r_ver[i]), tuple(sorted(whom[who == i].tolist())))
            groups.setdefault(key, []).append(i)
        with self.engine.compute(AgentKind.ROBOT, work=np.ones(len(np.unique(who)))):
            for (v, js), members in groups.items():
                arr = store.arrays[v].copy()
                arr[list(js)] = VOID
                vid = store.add(arr)
                idx = np.array(members, dtype=np.int64)
                self.r_ver[idx] = vid
                self.r_evo[idx] += 1
                self.r_stamp[idx] = self.rng.random(len(idx))
                self.r_satisfied[idx] = False
        return len(np.unique(who))

    def _survivors_partition(self, task: NDArray[np.int64]) -> NDArray[np.int64]:
        """The allocation once silences were heard: a robot counts where it believes it
        works only if it was heard within ``timeout`` rounds and the partition most robots hold
        puts it there too (its peers know it); a crashed robot is neither."""
        vals, counts = np.unique(self.r_ver, return_counts=True)
        common = self.store.arrays[int(vals[np.argmax(counts)])]
        ok = (self.r_unheard < self.params.timeout) & (common == task)
        return np.where(ok, task, VOID)

    def _tasks_lost(self, task: NDArray[np.int64]) -> list[int]:
        """Tasks that had a member presumed failed and end below their required size."""
        size = np.bincount(task[task != VOID], minlength=self.m)
        return [int(j) for j in np.flatnonzero(self.t_lost_members & (size < self.t_size_i))]

    def belief(self, i: int) -> NDArray[np.int64]:
        """Robot ``i``'s belief ``Pi_i`` as a plain array (a copy)."""
        out = self.store.arrays[int(self.r_ver[i])].copy()
        out[i] = self.r_own[i]
        return out


class Grape(Algorithm[GrapeParams]):
    """GRAPE: anonymous hedonic game with a distributed mutex (one service type only).

    ``join="any"``, ``reward="equal-share"`` by default: eq. 1 as printed. See
    :class:`GrapePaper` for the variant that reproduces the paper's reported results.
    """

    Params = GrapeParams
    State = _GrapeRun

    name = "grape"
    summary = "GRAPE: distributed anonymous hedonic game, peaked reward, evolution-number mutex."
    source = (
        "Jang, Shin & Tsourdos, Anonymous hedonic game for task allocation in a large-scale "
        "multiple agent system, IEEE T-RO 34(6), 2018"
    )
    applies_to = "problems with one service type (GRAPE has no services model)"

    def not_applicable(self, problem: Problem) -> str | None:
        if problem.service_types != 1:
            return (
                f"GRAPE has no services model: it applies only to problems with one service "
                f"type, this one has {problem.service_types}"
            )
        return None


class GrapePaper(Grape):
    """GRAPE as the paper's results need it: eq. 1's reward, joining only open coalitions.

    The same algorithm as :class:`Grape` with ``join="open"`` by default (see the module
    docstring and ``docs/grape.md`` for the evidence and why ``open`` rather than
    ``marginal``).
    """

    Params = GrapePaperParams

    name = "grape-paper"
    summary = (
        "GRAPE with join=open (eq. 1's reward, only under-sized coalitions): the paper's "
        "reported optimality in about n rounds."
    )


def _distinct(keys: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(unique values, index of each key among them)``, fast when all keys are equal."""
    if len(keys) and keys.min() == keys.max():
        return keys[:1].copy(), np.zeros(len(keys), dtype=np.int64)
    uniq, inv = np.unique(keys, return_inverse=True)
    return uniq, inv.reshape(-1).astype(np.int64)


def _default_cap(engine: Engine, n: int) -> int:
    """``4 n^2 ecc + 100``: GRAPE's O(n^2 d_G) rounds with room (``ecc``, the eccentricity of
    robot 0, is at least half the diameter ``d_G``)."""
    topo = engine.topology
    if topo.complete or n <= 1:
        ecc = 1
    else:
        ecc = max(1, int(topo.distances_from(np.array([0]))[0].max()))
    return 4 * n * n * ecc + 100

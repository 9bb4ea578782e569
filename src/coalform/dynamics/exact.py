"""Exact shortcuts for the runner's two measurements, the optimum of a state and its minimum
churn, through a relaxation that is solved exactly by dynamic programming and then realised.

Both integer programs (:mod:`coalform.optimum.selection`, :func:`coalform.dynamics.churn.
min_churn`) constrain a task selection ``Y`` by flows from robot types to services. Dropping
every flow constraint but the total one (a selection uses at most ``n`` robots, one per slot)
leaves a 0-1 knapsack over the tasks, with weights ``w_j = sum_s n_{j,s}``, that a dynamic
program over the robots used solves exactly in ``O(m n)``:

* **optimum**: the knapsack's best utility is an upper bound on the optimum. When the flow
  staffs the knapsack's selection (one max-flow), the bound is reached: it is the optimum.
* **minimum churn**: every staffing of ``Y`` keeps at most ``K_j = sum_s min(n_{j,s}, g_{j,s})``
  robots in place at task ``j`` (``g``: the robots standing at ``(j, s)`` that offer ``s``) and
  uses ``w(Y)`` robots; with ``a`` robots assigned in the standing assignment, at most ``a -
  K(Y)`` of them can be reused elsewhere, so its churn is at least ``a - K(Y) + max(0, w(Y) -
  a)``. A knapsack whose value is ``(a + 1) u_j + K_j`` orders selections by utility first and
  keepers second, so it finds the least bound over the selections of optimal utility. Two
  max-flows staff the selection it found with that churn, or else every selection whose
  bound is below the best churn known is listed (the dynamic program's table prunes the
  listing exactly) and each one's least churn is taken, the least of which is the minimum.

Either answer is exact or absent (``None``): where the relaxation's best utility is above the
optimum or its selection cannot be staffed, or the listing is too long, the caller solves the
integer program. On the benchmark's missions, whose robots offer half the services each, the
total is the only binding constraint and the programs are almost never needed.

The knapsack, the listing and the flows are :mod:`coalform.optimum.relaxation`'s, which
service-flow's warm-start plan shares.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coalform.allocation import UNASSIGNED, Allocation
from coalform.arrays import rank_within_runs
from coalform.optimum.relaxation import UNREACHED as _UNREACHED
from coalform.optimum.relaxation import flow_value, knapsack, max_flow, selection
from coalform.optimum.relaxation import knapsack_rows as _rows
from coalform.optimum.relaxation import list_subsets as _subsets
from coalform.problem.model import Problem

__all__ = [
    "flow_value",
    "knapsack",
    "max_flow",
    "relaxed_min_churn",
    "relaxed_optimum",
    "relaxed_selection",
    "selection",
]

_I64 = np.int64
_NONE = np.iinfo(np.int64).max
_ROWS_LIMIT = 4_000_000  # the listing of candidate selections keeps the whole table
_SUBSETS_LIMIT = 200
_PROGRAMS_LIMIT = 2  # each costs about as much as the integer program over every selection


def _realise(problem: Problem, chosen: NDArray[np.bool_], f: NDArray[np.int64]) -> Allocation:
    """The allocation that staffs the ``chosen`` tasks with the type flow ``f`` (which meets
    their demand exactly): robots of each type take ``f``'s services, lowest positions first,
    and each service's robots fill the chosen tasks' slots in task order."""
    _, type_of, _ = problem.robot_types
    n, S = problem.n_robots, problem.service_types
    order = np.argsort(type_of, kind="stable")
    rank = np.empty(n, dtype=_I64)
    rank[order] = rank_within_runs(type_of[order])
    # the robot of rank k in type t takes the service whose cumulative count first exceeds k
    ends = np.cumsum(f, axis=1)[type_of]
    service = (ends <= rank[:, None]).sum(axis=1).astype(_I64)
    service[service >= S] = UNASSIGNED
    task = np.full(n, UNASSIGNED, dtype=_I64)
    req = np.where(chosen[:, None], problem.requirements, 0)
    for s in range(S):
        slots = np.repeat(np.arange(problem.n_tasks), req[:, s])
        robots = np.flatnonzero(service == s)
        task[robots[: len(slots)]] = slots[: len(robots)]
    service[task == UNASSIGNED] = UNASSIGNED
    return Allocation(task, service)


def relaxed_selection(problem: Problem) -> tuple[int, NDArray[np.bool_]] | None:
    """The optimum of ``problem`` and the tasks of an exact staffing that reaches it, when
    the knapsack relaxation's best selection can be staffed (module docstring); else ``None``.

    Examples
    --------
    >>> cap, req = np.ones((3, 1), bool), np.array([[2], [2], [1]])
    >>> value, chosen = relaxed_selection(Problem.from_arrays(cap, req, [3, 5, 1]))
    >>> value, chosen.tolist()
    (6, [False, True, True])
    """
    types, _, counts = problem.robot_types
    req = np.asarray(problem.requirements, dtype=_I64)
    util = np.asarray(problem.utilities, dtype=_I64)
    w = req.sum(axis=1)
    n = problem.n_robots
    if int(w.sum()) <= n:  # every task fits the total: the relaxation takes them all
        chosen = util >= 0
    else:
        best, take = knapsack(w, util, n)
        chosen = selection(take, w, int(np.argmax(best)))
    demand = req[chosen].sum(axis=0)
    if flow_value(types, counts, demand) != int(demand.sum()):
        return None
    return int(util[chosen].sum()), chosen


def relaxed_optimum(problem: Problem) -> tuple[int, Allocation] | None:
    """:func:`relaxed_selection` with an allocation that staffs the selection.

    Examples
    --------
    >>> cap, req = np.ones((3, 1), bool), np.array([[2], [2], [1]])
    >>> value, alloc = relaxed_optimum(Problem.from_arrays(cap, req, [3, 5, 1]))
    >>> value, alloc.task.tolist()
    (6, [1, 1, 2])
    """
    found = relaxed_selection(problem)
    if found is None:
        return None
    value, chosen = found
    types, _, counts = problem.robot_types
    _, f = max_flow(types, counts, problem.requirements[chosen].sum(axis=0))
    return value, _realise(problem, chosen, f)


def relaxed_min_churn(
    problem: Problem,
    task: NDArray[np.int64],
    service: NDArray[np.int64],
    optimum: int,
    *,
    upper: int | None = None,
) -> int | None:
    """The minimum churn from the standing pairs ``(task, service)`` to an exact staffing of
    utility ``optimum`` (the optimum of ``problem``), when the relaxation's bound is reached
    (module docstring) or equals ``upper`` (the churn of a known optimal staffing); else
    ``None``.

    Examples
    --------
    >>> p = Problem.from_arrays(np.array([[1, 1], [1, 0]], bool), np.array([[1, 1]]), [5])
    >>> relaxed_min_churn(p, np.array([0, -1]), np.array([1, -1]), 5)  # robot 1 joins at 0
    1
    >>> # robot 0 keeps service 0 in the bound (1), but only it can do 1: both move
    >>> relaxed_min_churn(p, np.array([0, -1]), np.array([0, -1]), 5)
    2
    """
    req = np.asarray(problem.requirements, dtype=_I64)
    util = np.asarray(problem.utilities, dtype=_I64)
    cap = np.asarray(problem.capability, dtype=bool)
    m, S = req.shape
    n = problem.n_robots
    task = np.asarray(task, dtype=_I64)
    service = np.asarray(service, dtype=_I64)
    on = task >= 0
    a = int(on.sum())
    scale = a + 1  # keepers never reach it: (value // scale, value % scale) = (utility, keepers)
    if float(np.abs(util).sum()) * scale >= 2.0**61:
        return None
    placed = np.zeros(n, dtype=bool)
    placed[on] = cap[np.flatnonzero(on), np.maximum(service[on], 0)] & (service[on] >= 0)
    g = np.zeros((m, S), dtype=_I64)
    np.add.at(g, (task[placed], service[placed]), 1)
    keep = np.minimum(req, g)
    w = req.sum(axis=1)
    best, take = knapsack(w, util * scale + keep.sum(axis=1), n)
    reached = best > _UNREACHED // 2
    u_of = np.where(reached, best // scale, np.iinfo(np.int64).min)
    if int(u_of.max()) != optimum:  # the relaxation is above the optimum: it orders nothing
        return None
    weight = np.arange(n + 1, dtype=_I64)
    bound = a - best % scale + np.maximum(0, weight - a)
    bound = np.where(u_of == optimum, bound, np.iinfo(np.int64).max)
    c = int(np.argmin(bound))
    lower = int(bound[c])
    if upper is not None and upper <= lower:
        return lower
    try:
        churn_of = _StaffingChurn(problem, task, service, placed, keep)
        found = churn_of(selection(take, w, c))
        if found == lower:
            return lower  # the selection's staffing reaches the bound
        best_known = min(x for x in (upper, found, _NONE) if x is not None)
        if best_known == _NONE or (m + 1) * (n + 1) > _ROWS_LIMIT:
            return None
        # Every selection whose bound is below the best churn known is a candidate: list them all
        # (within a limit) and take each one's exact churn, the least of which is the minimum.
        values = util * scale + keep.sum(axis=1)
        need = optimum * scale + np.maximum(0, a + np.maximum(0, weight - a) - best_known + 1)
        below = np.flatnonzero(bound < best_known)
        rows = _rows(w, values, n)
        candidates = _subsets(w, values, rows, below, need[below], limit=_SUBSETS_LIMIT)
        if len(candidates) > _SUBSETS_LIMIT:
            return None
        for chosen in candidates:
            found = churn_of(chosen)
            if found is not None:
                best_known = min(best_known, found)
        return best_known
    except _TooMany:
        return None


class _StaffingChurn:
    """The least churn of an exact staffing of one selection (``None`` when none staffs it).

    First with the most robots kept in place, the other assigned robots reused where their
    types allow, idle robots last: two max-flows. Keeping the most is never worse (releasing
    ``k`` keepers adds ``k`` moves and at most ``2k`` reuses, one per released robot and slot),
    so that churn is the least whenever those staffings exist and the keepers are not a choice
    (no more robots stand at a slot than it needs, or every assigned robot is reused).
    Otherwise :func:`~coalform.dynamics.churn.selection_churn`, a min-cost flow, answers.
    """

    def __init__(
        self,
        problem: Problem,
        task: NDArray[np.int64],
        service: NDArray[np.int64],
        placed: NDArray[np.bool_],
        keep: NDArray[np.int64],
    ) -> None:
        self.problem, self.task, self.service = problem, task, service
        self.placed, self.keep = placed, keep
        self.on = task >= 0
        self.a = int(self.on.sum())
        self.types, self.type_of, self.counts = problem.robot_types
        self.idle = np.bincount(self.type_of[~self.on], minlength=len(self.types)).astype(_I64)
        self.known: dict[bytes, int | None] = {}
        self.programs = 0  # min-cost flows solved

    def __call__(self, chosen: NDArray[np.bool_]) -> int | None:
        key = np.packbits(chosen).tobytes()
        if key not in self.known:
            self.known[key] = self._churn(chosen)
        return self.known[key]

    def _churn(self, chosen: NDArray[np.bool_]) -> int | None:
        req, task, S = self.problem.requirements, self.task, self.problem.service_types
        n = len(task)
        # keep the first min(n_js, g_js) placed robots of every chosen (j, s), reuse the rest
        cand = np.flatnonzero(self.placed & chosen[np.maximum(task, 0)])
        key = task[cand] * S + self.service[cand]
        order = np.argsort(key, kind="stable")
        cand, key = cand[order], key[order]
        rank = rank_within_runs(key)
        kept = np.zeros(n, dtype=bool)
        kept[cand[rank < req[key // S, key % S]]] = True
        pool = np.bincount(self.type_of[self.on & ~kept], minlength=len(self.types))
        pool = pool.astype(_I64)
        rest = req[chosen].sum(axis=0) - self.keep[chosen].sum(axis=0)
        total = int(rest.sum())
        reused = flow_value(self.types, pool, rest)
        staffed = reused == total or flow_value(self.types, pool + self.idle, rest) == total
        crowded = bool((rank >= req[key // S, key % S]).any())
        if staffed and (reused == min(int(pool.sum()), total) or not crowded):
            return self.a - int(self.keep[chosen].sum()) + total - reused
        demand = req[chosen].sum(axis=0)
        if flow_value(self.types, self.counts, demand) < int(demand.sum()):
            return None  # no staffing of this selection at all
        if self.programs >= _PROGRAMS_LIMIT:
            raise _TooMany
        self.programs += 1
        from coalform.dynamics.churn import selection_churn

        return selection_churn(self.problem, task, self.service, chosen)


class _TooMany(Exception):
    """More min-cost flows than the integer program over every selection would cost."""

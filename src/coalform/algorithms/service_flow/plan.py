"""The warm start's plan (docs/service-flow.md, "Warm start"): the leader's choice, among the
task selections of optimal utility, of one that moves the fewest robots from where they stand,
and the minimum-cost flow of robots that realises it, from the leader's census alone.

The census counts the robots by *group*: the service holding their registration, their service
set (type) and the task they stand at (``-1``: idle). A robot standing at task ``j`` held by
service ``s`` stands at the pair ``(j, s)``. A re-formation moves a robot when its pair changes:

* a robot that stays at its pair is a *keeper* (cost 0);
* an idle robot given a slot costs 1;
* a standing robot not kept costs 1, whether it goes elsewhere or idles.

With ``a`` standing robots, ``K`` keepers and ``I`` idle robots used, the moves are
``a - K + I``. For a fixed selection ``y`` this is a minimum-cost flow on the type/service
network (pools of idle and standing robots per type -> services, keepers through their pair at
cost -1, idle robots at cost 1), whose polytope is integral. Over the selections it is one
integer program whose only integers are the ``y``: maximise ``(M + 1) * utility - moves`` with
``M`` the number of robots (an upper bound on the moves), so that utility comes first and the
moves break the ties exactly. A knapsack relaxation of that program (:func:`_relaxed_plan`)
answers first, with maximum flows and, rarely, minimum-cost flows, wherever it proves its
plan; the integer program runs only where it does not.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.optimum.relaxation import (
    UNREACHED,
    flow_value,
    knapsack,
    knapsack_rows,
    list_subsets,
    max_flow,
    selection,
)

__all__ = ["Census", "Plan", "churn_plan", "fits_all"]

_I64 = np.int64
_NONE = np.iinfo(np.int64).max
_LIST_LIMIT = 8  # min-cost flows of listed selections tried before the integer program


@dataclass(frozen=True)
class Census:
    """The leader's census of the robots, one row per group.

    ``types[T]`` is the service set of type ``T``; group ``g`` has ``count[g]`` robots of type
    ``type[g]`` held by service ``holder[g]`` and standing at task ``task[g]`` (a row of the
    requirements, ``-1``: idle).
    """

    types: NDArray[np.bool_]
    type: NDArray[np.int64]
    holder: NDArray[np.int64]
    task: NDArray[np.int64]
    count: NDArray[np.int64]


@dataclass(frozen=True)
class Plan:
    """The leader's plan: the tasks to staff and the robots to move.

    ``keep[j]``: task ``j`` is staffed. Order ``o`` sends ``count[o]`` robots of census group
    ``group[o]`` to service ``to[o]`` (``-1``: set aside, idle); every other robot stays with
    the service holding it. ``moves`` is the number of robots whose pair changes, ``solved``
    whether the solver proved the plan optimal.
    """

    keep: NDArray[np.bool_]
    group: NDArray[np.int64]
    to: NDArray[np.int64]
    count: NDArray[np.int64]
    moves: int
    solved: bool


def churn_plan(
    census: Census,
    requirements: NDArray[np.int64],
    utilities: NDArray[np.float64],
    *,
    time_limit: float | None,
    node_limit: int | None = None,
    relaxation: bool = True,
) -> Plan | None:
    """Among the selections of optimal utility, one with the fewest moves, and its moves.

    The knapsack relaxation answers first where it proves its plan (:func:`_relaxed_plan`),
    the integer program everywhere else; both answers are exact.

    Parameters
    ----------
    census
        The robots by group (:class:`Census`).
    requirements, utilities
        The tasks' robots per service and their (integer) utilities.
    time_limit, node_limit
        Budget of the integer program (``None``: none).
    relaxation
        Whether the relaxation answers first (``False``: the integer program, or the flow when
        every task fits, always; the reference the relaxation is tested against).

    Returns
    -------
    Plan or None
        ``None`` when the solver found no selection within its budget (or no integral flow
        for it, which the integral polytope rules out).

    Examples
    --------
    Two robots offering both services stand at task 0 (service 0) and task 1 (service 1); task
    1 leaves its place to task 2, which needs service 0 twice and pays more. One robot must move
    (from task 1 to task 2), the other stays:

    >>> c = Census(np.array([[True, True]]), np.array([0, 0]), np.array([0, 1]),
    ...            np.array([0, 1]), np.array([1, 1]))
    >>> req = np.array([[1, 0], [0, 1], [1, 0]])
    >>> p = churn_plan(c, req, np.array([5.0, 1.0, 5.0]), time_limit=None)
    >>> p.keep.tolist(), p.moves, p.group.tolist(), p.to.tolist()
    ([True, False, True], 1, [1], [0])
    """
    m, S = requirements.shape
    types = np.asarray(census.types, dtype=bool)
    T = len(types)
    g_t, g_u, g_j = census.type, census.holder, census.task
    g_n = census.count.astype(_I64)
    on = g_j >= 0
    idle_t = np.bincount(g_t[~on], weights=g_n[~on], minlength=T).astype(_I64)
    asg_t = np.bincount(g_t[on], weights=g_n[on], minlength=T).astype(_I64)
    a = int(asg_t.sum())
    big = float(g_n.sum() + 1)  # more than any number of moves
    keepers = np.flatnonzero(on & types[g_t, g_u] & (requirements[np.maximum(g_j, 0), g_u] > 0))
    quick = _fill_holes(census, requirements, idle_t, keepers)
    if quick is not None:
        return _orders(census, np.ones(m, dtype=bool), quick[0], quick[1], quick[2], a, True)
    every = fits_all(census, requirements)  # staffing every task is the most utility there is
    listed: _Listing | None = None
    if relaxation:
        fast = _relaxed_plan(census, requirements, utilities, idle_t, asg_t, keepers, every)
        if isinstance(fast, _Listing):
            listed = fast
        elif fast is not None:
            return _orders(census, *fast, a, True)
    # the program (scipy.optimize, imported only when the relaxation does not answer)
    import scipy.sparse as sp
    from scipy.optimize import Bounds, LinearConstraint, milp

    # arcs (type, service) of each pool, only for the types the pool has robots of
    it, is_ = np.nonzero(types & (idle_t > 0)[:, None])
    at, as_ = np.nonzero(types & (asg_t > 0)[:, None])
    ni, na, nk = len(it), len(at), len(keepers)
    o_fi, o_fa, o_k, o_y = 0, ni, ni + na, ni + na + nk
    nv = o_y + m
    util = np.asarray(utilities, dtype=float)
    c = np.zeros(nv)
    c[o_fi : o_fi + ni] = 1.0
    c[o_k : o_k + nk] = -1.0
    c[o_y:] = -big * util
    ar_i, ar_a, ar_k = np.arange(ni), np.arange(na), np.arange(nk)
    k_t, k_j, k_s = g_t[keepers], g_j[keepers], g_u[keepers]
    a_idle = sp.csr_array((np.ones(ni), (it, o_fi + ar_i)), shape=(T, nv))
    a_asg = sp.csr_array(
        (np.ones(na + nk), (np.concatenate([at, k_t]), np.concatenate([o_fa + ar_a, o_k + ar_k]))),
        shape=(T, nv),
    )
    jj, ss = np.nonzero(requirements)
    a_svc = sp.csr_array(
        (
            np.concatenate([np.ones(ni + na + nk), -requirements[jj, ss].astype(float)]),
            (
                np.concatenate([is_, as_, k_s, ss]),
                np.concatenate([o_fi + ar_i, o_fa + ar_a, o_k + ar_k, o_y + jj]),
            ),
        ),
        shape=(S, nv),
    )
    pair = k_j * S + k_s
    up, inv = np.unique(pair, return_inverse=True)
    a_pair = sp.csr_array(
        (
            np.concatenate([np.ones(nk), -requirements[up // S, up % S].astype(float)]),
            (
                np.concatenate([inv.reshape(-1), np.arange(len(up))]),
                np.concatenate([o_k + ar_k, o_y + up // S]),
            ),
        ),
        shape=(len(up), nv),
    )
    upper = np.concatenate(
        [idle_t[it].astype(float), asg_t[at].astype(float), g_n[keepers].astype(float), np.ones(m)]
    )
    # exact: HiGHS's default relative gap (1e-4) would accept a selection up to 1e-4 of
    # (M + 1) * utility short, i.e. many moves (or even utility) away from the best
    # presolve off: on these programs (one root node) it costs more than it saves
    options: dict[str, Any] = {"disp": False, "mip_rel_gap": 0.0, "presolve": False}
    if time_limit is not None:
        options["time_limit"] = float(time_limit)
    if node_limit is not None:
        options["node_limit"] = int(node_limit)
    fx = slice(0, o_y)

    def flow_for(keep: NDArray[np.bool_]) -> NDArray[np.int64] | None:
        y = keep.astype(float)
        a_ub = sp.vstack([a_idle[:, fx], a_asg[:, fx], a_pair[:, fx]])
        b_ub = np.concatenate([idle_t, asg_t, -(a_pair[:, o_y:] @ y)]).astype(float)
        return _min_cost_flow(c[fx], a_ub, b_ub, a_svc[:, fx], -(a_svc[:, o_y:] @ y), upper[fx])

    keep: NDArray[np.bool_] | None = None
    flow: NDArray[np.int64] | None = None
    solved = True
    if every:
        keep = np.ones(m, dtype=bool)
        flow = flow_for(keep)
    elif listed is not None:
        least = listed.least(flow_for, c[fx])
        if least is not None:
            keep, flow = least
    if keep is None:
        res = milp(
            c,
            integrality=np.concatenate([np.zeros(o_y), np.ones(m)]),
            bounds=Bounds(np.zeros(nv), upper),
            constraints=[
                LinearConstraint(a_idle, -np.inf, idle_t.astype(float)),
                LinearConstraint(a_asg, -np.inf, asg_t.astype(float)),
                LinearConstraint(a_svc, 0.0, 0.0),
                LinearConstraint(a_pair, -np.inf, 0.0),
            ],
            options=options,
        )
        if res.x is None:
            return None
        keep = np.asarray(np.rint(res.x[o_y:]) > 0, dtype=bool)
        flow = np.rint(res.x[fx]).astype(_I64)
        solved = bool(res.status == 0)
        if not solved or np.abs(res.x[fx] - flow).max(initial=0.0) > 1e-6:  # re-solve the flow
            flow = flow_for(keep)
    if flow is None:
        return None
    x = flow
    f_idle = np.zeros((T, S), dtype=_I64)
    f_asg = np.zeros((T, S), dtype=_I64)
    f_idle[it, is_] = x[o_fi : o_fi + ni]
    f_asg[at, as_] = x[o_fa : o_fa + na]
    kept = np.zeros(len(g_n), dtype=_I64)
    kept[keepers] = x[o_k : o_k + nk]
    return _orders(census, keep, f_idle, f_asg, kept, a, solved)


def _type_flow(
    types: NDArray[np.bool_], supply: NDArray[np.int64], demand: NDArray[np.int64]
) -> tuple[int, NDArray[np.int64]]:
    """A maximum flow from robot types (``supply`` each) to the services they offer (``demand``
    each): its value and, per type and service, its flow."""
    from scipy.sparse import csr_array
    from scipy.sparse.csgraph import maximum_flow

    T, S = types.shape
    tt, ts = np.nonzero(types & (supply > 0)[:, None])
    # nodes: 0 source, 1..T types, T+1..T+S services, T+S+1 sink
    src = np.concatenate([np.zeros(T, _I64), 1 + tt, 1 + T + np.arange(S)])
    dst = np.concatenate([1 + np.arange(T), 1 + T + ts, np.full(S, 1 + T + S)])
    cap = np.concatenate([supply, supply[tt], demand]).astype(np.int32)
    n_nodes = T + S + 2
    # maximum_flow needs int32 indices, which scipy before 1.12 does not choose by itself
    graph = csr_array((cap, (src.astype(np.int32), dst.astype(np.int32))), shape=(n_nodes, n_nodes))
    res = maximum_flow(graph, 0, n_nodes - 1)
    flow = np.zeros((T, S), dtype=_I64)
    flow[tt, ts] = np.asarray(res.flow.tocsr()[1 + tt, 1 + T + ts]).reshape(-1)
    return int(res.flow_value), flow


def fits_all(census: Census, requirements: NDArray[np.int64]) -> bool:
    """Whether the census's robots can staff every task at once (a maximum flow, robot
    types -> services; no utility needed).

    Examples
    --------
    >>> c = Census(np.array([[True, False]]), np.array([0]), np.array([0]), np.array([-1]),
    ...            np.array([2]))
    >>> fits_all(c, np.array([[1, 0], [1, 0]])), fits_all(c, np.array([[1, 1]]))
    (True, False)
    """
    types = np.asarray(census.types, dtype=bool)
    demand = np.asarray(requirements, dtype=_I64).sum(axis=0)
    count = np.bincount(census.type, weights=census.count, minlength=len(types)).astype(_I64)
    if int(demand.sum()) > int(count.sum()):
        return False
    return _type_flow(types, count, demand)[0] == int(demand.sum())


def _fill_holes(
    census: Census,
    requirements: NDArray[np.int64],
    idle_t: NDArray[np.int64],
    keepers: NDArray[np.int64],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]] | None:
    """The plan without a program, where it exists: every task staffed (the most utility
    there is), every standing robot kept, and every empty slot (a *hole*) filled by an idle
    robot. Each hole needs a robot from outside its pair, at a cost of at least 1, so no plan
    moves fewer. A small maximum flow (idle types -> services) decides whether the idle robots
    can fill the holes. Returns the flows and keepers as :func:`churn_plan` has them, or
    ``None``."""
    types = np.asarray(census.types, dtype=bool)
    T, S = types.shape
    m = len(requirements)
    g_j, g_u, g_n = census.task, census.holder, census.count
    standing = np.zeros((m, S), dtype=_I64)
    np.add.at(standing, (g_j[keepers], g_u[keepers]), g_n[keepers])
    if (standing > requirements).any():
        return None
    holes = (requirements - standing).sum(axis=0)
    need = int(holes.sum())
    if need > int(idle_t.sum()):
        return None
    value, f_idle = _type_flow(types, idle_t, holes)
    if value < need:
        return None
    kept = np.zeros(len(g_n), dtype=_I64)
    kept[keepers] = g_n[keepers]
    return f_idle, np.zeros((T, S), dtype=_I64), kept


def _relaxed_plan(
    census: Census,
    requirements: NDArray[np.int64],
    utilities: NDArray[np.float64],
    idle_t: NDArray[np.int64],
    asg_t: NDArray[np.int64],
    keepers: NDArray[np.int64],
    every: bool,
) -> (
    tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]
    | _Listing
    | None
):
    """The plan by the knapsack relaxation (:mod:`coalform.optimum.relaxation`), where it
    proves it: the selection, the flows and the keepers as :func:`churn_plan` has them; a
    :class:`_Listing` where its selection is optimal in utility but not proven in moves; or
    ``None`` (the caller solves the integer program).

    Every staffing of a selection ``Y`` keeps at most ``K_j = sum_s min(n_{j,s}, g_{j,s})``
    robots at task ``j`` (``g``: the keepers standing at ``(j, s)``) and uses ``w(Y)`` robots;
    at most ``a - K(Y)`` of the ``a`` standing robots can be reused elsewhere, so it moves at
    least ``a - K(Y) + max(0, w(Y) - a)`` robots. A knapsack over the robots (capacity: all of
    them) whose values are ``(a + 1) u_j + K_j`` orders selections by utility first and
    keepers second, its best utility is at least the optimum, and the least bound over the
    weights of best utility is at most the fewest moves of an optimal selection. When the
    selection found is staffed at its bound (:func:`_staff_at_bound`), its utility is the
    optimum and its moves the fewest: the plan is exact. When every task fits, the selection
    is every task and only its staffing is asked for.
    """
    m = len(requirements)
    a = int(asg_t.sum())
    if every:
        chosen = np.ones(m, dtype=bool)
        staffed = _staff_at_bound(census, requirements, chosen, idle_t, asg_t, keepers)
        return None if staffed is None else (chosen, *staffed)
    util = np.asarray(utilities, dtype=float)
    u = np.rint(util)
    scale = a + 1  # keepers never reach it: (value // scale, value % scale) = (utility, K)
    if (u != util).any() or float(np.abs(u).sum()) * scale >= 2.0**61:
        return None  # the order by utility first needs integer utilities
    S = requirements.shape[1]
    g_j, g_u, g_n = census.task, census.holder, census.count
    standing = np.zeros((m, S), dtype=_I64)
    np.add.at(standing, (g_j[keepers], g_u[keepers]), g_n[keepers])
    values = u.astype(_I64) * scale + np.minimum(requirements, standing).sum(axis=1)
    w = requirements.sum(axis=1).astype(_I64)
    n = int(census.count.sum())
    best, take = knapsack(w, values, n)
    u_of = np.where(best > UNREACHED // 2, best // scale, np.iinfo(np.int64).min)
    top = int(u_of.max())
    weight = np.arange(n + 1, dtype=_I64)
    bound = np.where(u_of == top, a - best % scale + np.maximum(0, weight - a), _NONE)
    chosen = selection(take, w, int(np.argmin(bound)))
    staffed = _staff_at_bound(census, requirements, chosen, idle_t, asg_t, keepers)
    if staffed is not None:
        return chosen, *staffed
    types = np.asarray(census.types, dtype=bool)
    demand = requirements[chosen].sum(axis=0)
    if flow_value(types, idle_t + asg_t, demand) < int(demand.sum()):
        return None  # the relaxation's utility may be above the optimum: the program decides
    return _Listing(chosen, w, values, bound, top, scale, a, n)


@dataclass(frozen=True)
class _Listing:
    """The relaxation's selection where its bound does not prove it, and the means to list
    the other selections that could move fewer robots.

    ``chosen`` is staffed and of the relaxation's best utility ``top``, so ``top`` is the
    optimum. The knapsack's ``values`` are ``scale * u_j + K_j`` over the tasks' ``weights``,
    and ``bound[c]`` the least bound on the moves of a selection of utility ``top`` and total
    weight ``c`` (``a`` standing robots, ``n`` in all).
    """

    chosen: NDArray[np.bool_]
    weights: NDArray[np.int64]
    values: NDArray[np.int64]
    bound: NDArray[np.int64]
    top: int
    scale: int
    a: int
    n: int

    def below(self, moves: int) -> list[NDArray[np.bool_]] | None:
        """Every selection of utility ``top`` whose bound is below ``moves``, listed exactly
        by the knapsack's table, or ``None`` when there are more than ``_LIST_LIMIT``.
        Its bound ``a - K + max(0, c - a)`` is below ``moves`` exactly when its value is at
        least ``scale * top + a + max(0, c - a) - moves + 1`` (``K < scale``)."""
        at = np.flatnonzero(self.bound < moves)
        if not len(at):
            return []
        lowest = self.a + np.maximum(0, at - self.a) - (moves - 1)
        need = self.scale * self.top + np.maximum(0, lowest)
        rows = knapsack_rows(self.weights, self.values, self.n)
        found = list_subsets(self.weights, self.values, rows, at, need, limit=_LIST_LIMIT)
        return None if len(found) > _LIST_LIMIT else found

    def least(
        self,
        flow_for: Callable[[NDArray[np.bool_]], NDArray[np.int64] | None],
        cost: NDArray[np.float64],
    ) -> tuple[NDArray[np.bool_], NDArray[np.int64]] | None:
        """The selection moving the fewest robots and its flow: ``chosen``'s min-cost flow
        (``flow_for``, of cost ``cost`` per unit, the moves less ``a``), then that of every
        selection whose bound is below its moves, the least of which is the answer. ``None``
        when a flow is missing or the listing too long (the caller solves the program)."""
        best = flow_for(self.chosen)
        if best is None:
            return None
        keep, moves = self.chosen, self.a + round(float(cost @ best))
        others = self.below(moves)
        if others is None:
            return None
        for other in others:
            if (other == self.chosen).all():
                continue
            flow = flow_for(other)  # None: this selection cannot be staffed
            if flow is not None and self.a + round(float(cost @ flow)) < moves:
                keep, best, moves = other, flow, self.a + round(float(cost @ flow))
        return keep, best


def _staff_at_bound(
    census: Census,
    requirements: NDArray[np.int64],
    chosen: NDArray[np.bool_],
    idle_t: NDArray[np.int64],
    asg_t: NDArray[np.int64],
    keepers: NDArray[np.int64],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]] | None:
    """A staffing of the ``chosen`` tasks that moves only :func:`_relaxed_plan`'s bound of
    robots, where two max-flows find one: every pair keeps as many of its keepers as it needs
    (census groups in order), the standing robots left over fill the most slots they can (a
    maximum flow: all of them, or every slot), and idle robots the rest. ``None`` when the
    standing robots fill fewer or the idle ones cannot fill the rest (another staffing may
    still reach the bound: the caller solves the program). Returns ``(f_idle, f_asg, kept)``
    as :func:`churn_plan` has them."""
    types = np.asarray(census.types, dtype=bool)
    T, S = types.shape
    g_t, g_u, g_j, g_n = census.type, census.holder, census.task, census.count.astype(_I64)
    kk = keepers[chosen[g_j[keepers]]]
    pair = g_j[kk] * S + g_u[kk]
    order = np.argsort(pair, kind="stable")
    kk, pair = kk[order], pair[order]
    cnt = g_n[kk]
    before = np.cumsum(cnt) - cnt  # robots of the groups ahead, then within the pair's run
    first = np.ones(len(kk), dtype=bool)
    first[1:] = pair[1:] != pair[:-1]
    before -= np.maximum.accumulate(np.where(first, before, 0))
    kept_k = np.clip(requirements[pair // S, pair % S] - before, 0, cnt)
    kept = np.zeros(len(g_n), dtype=_I64)
    kept[kk] = kept_k
    got = np.zeros(requirements.shape, dtype=_I64)
    np.add.at(got, (g_j[kk], g_u[kk]), kept_k)
    rest = (np.where(chosen[:, None], requirements, 0) - got).sum(axis=0).astype(_I64)
    pool = asg_t - np.bincount(g_t[kk], weights=kept_k, minlength=T).astype(_I64)
    if int(pool.sum()) >= int(rest.sum()):  # the bound moves no idle robot
        reused, f_asg = max_flow(types, pool, rest)
        if reused < int(rest.sum()):
            return None
        return np.zeros((T, S), dtype=_I64), f_asg, kept
    flows = _reuse_all(types, pool, idle_t, rest)
    if flows is None:
        return None
    return flows[1], flows[0], kept


def _reuse_all(
    types: NDArray[np.bool_],
    pool: NDArray[np.int64],
    idle: NDArray[np.int64],
    demand: NDArray[np.int64],
) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
    """A flow from robot types to services that meets ``demand`` exactly with every robot of
    ``pool`` and ``demand - pool`` of ``idle`` (per type; ``pool.sum() <= demand.sum()``): a
    maximum flow whose source gives each ``pool`` type its robots and a shared node the
    robots still missing, which it spreads over the ``idle`` types; the demand is met exactly
    when the flow reaches its total. Returns the flows ``(from pool, from idle)`` per type and
    service, or ``None``.

    Examples
    --------
    >>> types = np.array([[1, 1], [1, 0]], bool)
    >>> f_pool, f_idle = _reuse_all(types, np.array([1, 0]), np.array([0, 1]), np.array([1, 1]))
    >>> f_pool.tolist(), f_idle.tolist()
    ([[0, 1], [0, 0]], [[0, 0], [1, 0]])
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import maximum_flow

    T, S = types.shape
    total = int(demand.sum())
    lp, li = np.flatnonzero(pool > 0), np.flatnonzero(idle > 0)
    P, L = len(lp), len(li)
    # nodes: 0 source, 1 the shared node, pool types, idle types, services, sink
    o_p, o_i, o_s = 2, 2 + P, 2 + P + L
    sink = o_s + S
    pt, ps = np.nonzero(types[lp])
    it, is_ = np.nonzero(types[li])
    big = total + 1
    src = np.concatenate(
        [np.zeros(P + 1, _I64), np.ones(L, _I64), o_p + pt, o_i + it, o_s + np.arange(S)]
    )
    dst = np.concatenate(
        [o_p + np.arange(P), [1], o_i + np.arange(L), o_s + ps, o_s + is_, np.full(S, sink)]
    )
    cap = np.concatenate(
        [pool[lp], [total - int(pool.sum())], idle[li], np.full(len(pt) + len(it), big), demand]
    )
    graph = sp.csr_array(
        (np.minimum(cap, big).astype(np.int32), (src.astype(np.int32), dst.astype(np.int32))),
        shape=(sink + 1, sink + 1),
    )
    res = maximum_flow(graph, 0, sink)
    if int(res.flow_value) < total:
        return None
    flow = res.flow.tocsr()
    f_pool = np.zeros((T, S), dtype=_I64)
    f_idle = np.zeros((T, S), dtype=_I64)
    f_pool[lp[pt], ps] = np.asarray(flow[o_p + pt, o_s + ps]).reshape(-1)
    f_idle[li[it], is_] = np.asarray(flow[o_i + it, o_s + is_]).reshape(-1)
    return f_pool, f_idle


def _min_cost_flow(
    cost: NDArray[np.float64],
    a_ub: Any,
    b_ub: NDArray[np.float64],
    a_eq: Any,
    b_eq: NDArray[np.float64],
    upper: NDArray[np.float64],
) -> NDArray[np.int64] | None:
    """The flow part of the program with the selection fixed: a minimum-cost flow, solved by
    the dual simplex, whose basic solutions are integral (a network matrix, integer data);
    ``None`` if the solver returns no integral solution."""
    from scipy.optimize import linprog

    res = linprog(
        cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq,
        bounds=np.stack([np.zeros(len(upper)), upper], axis=1), method="highs-ds",
    )  # fmt: skip
    x = np.rint(res.x).astype(_I64) if res.x is not None else None
    if x is None or res.status != 0 or np.abs(res.x - x).max(initial=0.0) > 1e-6:
        return None
    return np.asarray(x, dtype=_I64)


def _orders(
    census: Census,
    keep: NDArray[np.bool_],
    f_idle: NDArray[np.int64],
    f_asg: NDArray[np.int64],
    kept: NDArray[np.int64],
    a: int,
    solved: bool,
) -> Plan:
    """The flow per type as orders per census group: a slot at service ``s`` is filled from a
    group held by ``s`` where one is left (no handover), else from the first group of the type;
    robots left over are set aside."""
    g_t, g_u, g_j = census.type, census.holder, census.task
    left = census.count.astype(_I64) - kept
    grp, to, cnt = [], [], []
    for pool, flow in ((g_j < 0, f_idle), (g_j >= 0, f_asg)):
        for t, s in zip(*np.nonzero(flow), strict=True):
            need = int(flow[t, s])
            mine = np.flatnonzero(pool & (g_t == t))
            mine = mine[np.argsort(g_u[mine] != s, kind="stable")]  # held by s first
            for g in mine.tolist():
                take = min(need, int(left[g]))
                if take <= 0:
                    continue
                left[g] -= take
                need -= take
                if g_u[g] != s:
                    grp.append(g)
                    to.append(int(s))
                    cnt.append(take)
                if need == 0:
                    break
    for g in np.flatnonzero(left > 0).tolist():
        grp.append(g)
        to.append(-1)
        cnt.append(int(left[g]))
    used_idle = int(f_idle.sum())
    moves = a - int(kept.sum()) + used_idle
    return Plan(
        keep,
        np.asarray(grp, dtype=_I64),
        np.asarray(to, dtype=_I64),
        np.asarray(cnt, dtype=_I64),
        moves,
        solved,
    )

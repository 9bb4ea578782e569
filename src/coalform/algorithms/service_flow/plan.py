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
moves break the ties exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Census", "Plan", "churn_plan", "fits_all"]

_I64 = np.int64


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
) -> Plan | None:
    """Among the selections of optimal utility, one with the fewest moves, and its moves.

    Parameters
    ----------
    census
        The robots by group (:class:`Census`).
    requirements, utilities
        The tasks' robots per service and their (integer) utilities.
    time_limit, node_limit
        Budget of the integer program (``None``: none).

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
    import scipy.sparse as sp
    from scipy.optimize import Bounds, LinearConstraint, milp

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

    if fits_all(census, requirements):  # staffing every task is the most utility there is
        keep = np.ones(m, dtype=bool)
        flow, solved = flow_for(keep), True
    else:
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
    res = maximum_flow(csr_array((cap, (src, dst)), shape=(n_nodes, n_nodes)), 0, n_nodes - 1)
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

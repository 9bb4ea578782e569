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

__all__ = ["Census", "Plan", "churn_plan"]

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
        ``None`` when the solver found no selection within its budget.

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
    tt, ts = np.nonzero(types)
    nf, nk = len(tt), len(keepers)
    o_fi, o_fa, o_k, o_y = 0, nf, 2 * nf, 2 * nf + nk
    nv = o_y + m
    util = np.asarray(utilities, dtype=float)
    c = np.zeros(nv)
    c[o_fi : o_fi + nf] = 1.0
    c[o_k : o_k + nk] = -1.0
    c[o_y:] = -big * util
    ar_f, ar_k = np.arange(nf), np.arange(nk)
    k_t, k_j, k_s = g_t[keepers], g_j[keepers], g_u[keepers]
    a_idle = sp.csr_array((np.ones(nf), (tt, o_fi + ar_f)), shape=(T, nv))
    a_asg = sp.csr_array(
        (np.ones(nf + nk), (np.concatenate([tt, k_t]), np.concatenate([o_fa + ar_f, o_k + ar_k]))),
        shape=(T, nv),
    )
    jj, ss = np.nonzero(requirements)
    a_svc = sp.csr_array(
        (
            np.concatenate([np.ones(2 * nf + nk), -requirements[jj, ss].astype(float)]),
            (
                np.concatenate([ts, ts, k_s, ss]),
                np.concatenate([o_fi + ar_f, o_fa + ar_f, o_k + ar_k, o_y + jj]),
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
        [idle_t[tt].astype(float), asg_t[tt].astype(float), g_n[keepers].astype(float), np.ones(m)]
    )
    # exact: HiGHS's default relative gap (1e-4) would accept a selection up to 1e-4 of
    # (M + 1) * utility short, i.e. many moves (or even utility) away from the best
    options: dict[str, Any] = {"disp": False, "mip_rel_gap": 0.0}
    if time_limit is not None:
        options["time_limit"] = float(time_limit)
    if node_limit is not None:
        options["node_limit"] = int(node_limit)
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
    flow = _min_cost_flow(census, requirements, keep)
    f_idle, f_asg, kept = flow
    return _orders(census, keep, f_idle, f_asg, kept, a, bool(res.status == 0))


def _min_cost_flow(
    census: Census, requirements: NDArray[np.int64], keep: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The fewest moves that staff exactly the tasks ``keep``: a minimum-cost flow (network
    simplex, integral) on the type/service network. Returns per type and service the idle and
    the standing robots given a slot (not as keepers), and per census group its keepers."""
    import networkx as nx

    types = np.asarray(census.types, dtype=bool)
    T, S = types.shape
    g_t, g_u, g_j, g_n = census.type, census.holder, census.task, census.count
    on = g_j >= 0
    demand = (requirements * keep[:, None]).sum(axis=0)
    total = int(g_n.sum())
    G = nx.DiGraph()
    for t in range(T):
        G.add_node(("i", t), demand=-int(g_n[(g_t == t) & ~on].sum()))
        G.add_node(("a", t), demand=-int(g_n[(g_t == t) & on].sum()))
        G.add_edge(("i", t), "idle", weight=0)
        G.add_edge(("a", t), "idle", weight=0)
        for s in np.flatnonzero(types[t]).tolist():
            G.add_edge(("i", t), ("s", s), weight=1)
            G.add_edge(("a", t), ("s", s), weight=0)
    for s in range(S):
        G.add_node(("s", s), demand=int(demand[s]))
    G.add_node("idle", demand=total - int(demand.sum()))
    keepers = np.flatnonzero(on & types[g_t, g_u] & keep[np.maximum(g_j, 0)])
    for g in keepers.tolist():
        j, s = int(g_j[g]), int(g_u[g])
        if requirements[j, s] <= 0:
            continue
        G.add_edge(("a", int(g_t[g])), ("g", g), weight=-1, capacity=int(g_n[g]))
        G.add_edge(("g", g), ("p", j, s), weight=0)
        G.add_edge(("p", j, s), ("s", s), weight=0, capacity=int(requirements[j, s]))
    _, flow = nx.network_simplex(G)
    f_idle = np.zeros((T, S), dtype=_I64)
    f_asg = np.zeros((T, S), dtype=_I64)
    kept = np.zeros(len(g_n), dtype=_I64)
    for t in range(T):
        for node, x in flow[("i", t)].items():
            if node != "idle":
                f_idle[t, node[1]] = x
        for node, x in flow[("a", t)].items():
            if node != "idle" and node[0] == "s":
                f_asg[t, node[1]] = x
            elif node != "idle":
                kept[node[1]] = x
    return f_idle, f_asg, kept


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

"""Churn: the robots whose assignment a re-formation changed, and the fewest changes that reach
the optimum of the new state from the standing assignment (minimum churn), exactly.

A robot's *assignment* is its (task, service) pair, or idle. The standing assignment is what
the robots do right after an event took effect: a failed robot is gone, a robot whose task left
is idle (that change is forced by the event, not by the algorithm, so it is no churn), every
other robot keeps its pair. Churn counts the present robots whose pair then differs in the
allocation the re-formation adopts.

Minimum churn is the least churn of an *exact* staffing (every staffed task gets exactly its
robots, every other robot idle) whose utility is the optimum of the new state. With ``y_j``
whether task ``j`` is staffed, it is a small integer program on the type/service network:
robots grouped by (type, standing pair) supply the services; a robot standing at ``(j, s)``
may stay there for free (a *keeper*, at most ``n_{j,s} y_j`` of them), any other use costs 1
per moved robot and an assigned robot left idle costs 1 as well. With ``a`` assigned robots,
churn = ``a - keepers + idle robots used``, minimised subject to ``sum_j u_j y_j >= opt``.
When every task can be staffed (``y = 1``, the paper's missions) the program is a min-cost
flow (an LP on a network matrix, integral); otherwise only the ``y`` are integers, as in
:func:`coalform.optimum.selection_program`, and the minimum is over *every* optimal selection.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.allocation import UNASSIGNED
from coalform.problem.model import Problem

__all__ = ["churn", "effective", "min_churn", "selection_churn"]


def effective(
    problem: Problem, task: NDArray[np.int64], service: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The pairs that count: a robot on a task that is not complete is idle.

    Examples
    --------
    >>> p = Problem.from_arrays(np.array([[1], [1]], bool), np.array([[2], [1]]), [3, 1])
    >>> [a.tolist() for a in effective(p, np.array([0, 1]), np.array([0, 0]))]
    [[-1, 1], [-1, 0]]
    """
    task = np.asarray(task, dtype=np.int64)
    service = np.asarray(service, dtype=np.int64)
    on = task >= 0
    got = np.zeros(problem.requirements.shape, dtype=np.int64)
    np.add.at(got, (task[on], service[on]), 1)
    complete = np.asarray((got >= problem.requirements).all(axis=1), dtype=bool)
    keep = on & complete[np.maximum(task, 0)]
    return np.where(keep, task, UNASSIGNED), np.where(keep, service, UNASSIGNED)


def churn(
    before: tuple[NDArray[np.int64], NDArray[np.int64]],
    after: tuple[NDArray[np.int64], NDArray[np.int64]],
) -> int:
    """Robots whose (task, service) pair differs between two assignments of the same robots."""
    bt, bs = before
    at, as_ = after
    idle_b, idle_a = bt < 0, at < 0
    same = (idle_b & idle_a) | (~idle_b & ~idle_a & (bt == at) & (bs == as_))
    return int((~same).sum())


def min_churn(
    problem: Problem,
    task: NDArray[np.int64],
    service: NDArray[np.int64],
    optimum: int,
    *,
    upper: int | None = None,
    time_limit: float | None = 60.0,
) -> int:
    """The fewest robots to move from the standing pairs ``(task, service)`` (positions in
    ``problem``; ``-1`` idle) to an exact staffing of utility ``optimum``.

    ``optimum`` must be the optimum of ``problem`` (:func:`coalform.optimum.optimal`). See the
    module docstring for the program. ``upper``, when given, must be the churn of some exact
    staffing of utility ``optimum`` (e.g. the one a re-formation adopted): an upper bound, so
    that 0 needs no program; the answer is the same either way.

    Examples
    --------
    >>> p = Problem.from_arrays(np.array([[1, 1], [1, 0]], bool), np.array([[1, 1]]), [5])
    >>> min_churn(p, np.array([0, -1]), np.array([0, -1]), 5)  # robot 0 must do service 1
    2
    >>> min_churn(p, np.array([0, 0]), np.array([1, 0]), 5)
    0
    """
    task = np.asarray(task, dtype=np.int64)
    service = np.asarray(service, dtype=np.int64)
    if optimum <= 0:  # the best is to staff nothing: every assigned robot becomes idle
        return int((task >= 0).sum())
    if upper == 0:
        return 0
    req, util = problem.requirements, problem.utilities
    m, S = req.shape
    on = task >= 0
    got = np.zeros((m, S), dtype=np.int64)
    np.add.at(got, (task[on], service[on]), 1)
    exact = (got == req).all(axis=1)
    offers = np.asarray(problem.capability)[np.flatnonzero(on), service[on]].all()
    if offers and exact[task[on]].all() and int(util[exact].sum()) == optimum:
        return 0  # the standing assignment is an exact staffing of optimal utility already
    return _program(problem, task, service, optimum, None, time_limit)


def selection_churn(
    problem: Problem,
    task: NDArray[np.int64],
    service: NDArray[np.int64],
    chosen: NDArray[np.bool_],
    *,
    time_limit: float | None = 60.0,
) -> int:
    """The fewest robots to move from the standing pairs to an exact staffing of the
    ``chosen`` tasks (which some staffing must reach): the program of :func:`min_churn` with
    the selection fixed, a min-cost flow (an LP whose polytope is integral).

    Examples
    --------
    >>> p = Problem.from_arrays(np.array([[1, 1], [1, 0]], bool), np.array([[1, 1]]), [5])
    >>> selection_churn(p, np.array([0, -1]), np.array([0, -1]), np.array([True]))
    2
    """
    task = np.asarray(task, dtype=np.int64)
    service = np.asarray(service, dtype=np.int64)
    return _program(problem, task, service, 0, np.asarray(chosen, dtype=bool), time_limit)


def _program(
    problem: Problem,
    task: NDArray[np.int64],
    service: NDArray[np.int64],
    optimum: int,
    chosen: NDArray[np.bool_] | None,
    time_limit: float | None,
) -> int:
    """The integer program of the module docstring; with ``chosen``, for that selection only."""
    import scipy.sparse as sp
    from scipy.optimize import Bounds, LinearConstraint, milp

    req, util = problem.requirements, problem.utilities
    m, S = req.shape
    on = task >= 0
    _, type_of, counts = problem.robot_types
    types = problem.robot_types[0]
    T = len(counts)
    # supplies: (type, idle) and (type, assigned) pools; keepers: groups (type, j, s) standing
    idle_cnt = np.bincount(type_of[~on], minlength=T)
    asg_cnt = np.bincount(type_of[on], minlength=T)
    a = int(on.sum())
    gkey = (type_of[on] * m + task[on]) * S + service[on]
    gk, gc = np.unique(gkey, return_counts=True)
    g_t, g_j, g_s = gk // (m * S), (gk // S) % m, gk % S
    valid = types[g_t, g_s]  # a robot can only stay at a service it offers
    gk, gc, g_t, g_j, g_s = gk[valid], gc[valid], g_t[valid], g_j[valid], g_s[valid]
    tt, ts = np.nonzero(types)
    nf = len(tt)
    ng = len(gk)
    # variables: f_idle[nf], f_asg[nf], k[ng], y[m]
    nv = 2 * nf + ng + m
    o_fi, o_fa, o_k, o_y = 0, nf, 2 * nf, 2 * nf + ng
    c = np.zeros(nv)
    c[o_fi : o_fi + nf] = 1.0
    c[o_k : o_k + ng] = -1.0
    rows: list[Any] = []
    # pools: sum_s f_idle[T, s] <= idle(T); sum_s f_asg[T, s] + sum k[T, ...] <= assigned(T)
    a_idle = sp.csr_array((np.ones(nf), (tt, o_fi + np.arange(nf))), shape=(T, nv))
    a_asg = sp.csr_array(
        (
            np.ones(nf + ng),
            (
                np.concatenate([tt, g_t]),
                np.concatenate([o_fa + np.arange(nf), o_k + np.arange(ng)]),
            ),
        ),
        shape=(T, nv),
    )
    rows.append(LinearConstraint(a_idle, -np.inf, idle_cnt.astype(float)))
    rows.append(LinearConstraint(a_asg, -np.inf, asg_cnt.astype(float)))
    # per service: everything doing s = sum_j n_{j,s} y_j
    jj, ss = np.nonzero(req)
    a_svc = sp.csr_array(
        (
            np.concatenate([np.ones(2 * nf + ng), -req[jj, ss].astype(float)]),
            (
                np.concatenate([ts, ts, g_s, ss]),
                np.concatenate(
                    [o_fi + np.arange(nf), o_fa + np.arange(nf), o_k + np.arange(ng), o_y + jj]
                ),
            ),
        ),
        shape=(S, nv),
    )
    rows.append(LinearConstraint(a_svc, 0.0, 0.0))
    # keepers at (j, s): at most n_{j,s} y_j in all
    pair = g_j * S + g_s
    up, inv = np.unique(pair, return_inverse=True)
    a_keep = sp.csr_array(
        (
            np.concatenate([np.ones(ng), -req[up // S, up % S].astype(float)]),
            (
                np.concatenate([inv, np.arange(len(up))]),
                np.concatenate([o_k + np.arange(ng), o_y + up // S]),
            ),
        ),
        shape=(len(up), nv),
    )
    rows.append(LinearConstraint(a_keep, -np.inf, 0.0))
    if chosen is not None:
        y_lo = y_hi = chosen.astype(float)
        fixed = True
    else:
        fixed = int(util.sum()) == optimum  # every task staffed: no choice left
        y_lo, y_hi = (np.ones(m) if fixed else np.zeros(m)), np.ones(m)
    if not fixed:
        a_opt = sp.csr_array(
            (util.astype(float), (np.zeros(m, int), o_y + np.arange(m))), shape=(1, nv)
        )
        rows.append(LinearConstraint(a_opt, float(optimum) - 0.5, np.inf))
    caps = np.concatenate(
        [counts[tt].astype(float), counts[tt].astype(float), gc.astype(float), y_hi]
    )
    options: dict[str, Any] = {"disp": False, "mip_rel_gap": 0.0}
    if time_limit is not None:
        options["time_limit"] = float(time_limit)
    bounds = Bounds(np.concatenate([np.zeros(nv - m), y_lo]), caps)
    res = milp(
        c,
        integrality=np.concatenate([np.zeros(nv - m), np.zeros(m) if fixed else np.ones(m)]),
        bounds=bounds,
        constraints=rows,
        options=options,
    )
    if res.x is None:
        what = "the selection" if chosen is not None else f"the optimum {optimum}"
        raise RuntimeError(f"min_churn: no staffing reaches {what}: {res.message}")
    return a + round(float(res.fun))

"""The survivors' optimum fast: the exact optimum over the robots still up after failures.

After a few crashes the survivors' mission is usually just out of reach, and the exact MILP of
:mod:`coalform.optimal` can take a minute to prove what is nearly obvious. Two cheap bounds
usually meet first: a feasible *lower* bound (drop the cheapest tasks until the rest can all be
staffed, by max-flow, then re-admit dropped tasks, most valuable first, while they still fit)
and the *upper* bound of the linear relaxation of the same integer program (rounded down,
utilities being integers). When they meet the value is proven; otherwise the MILP decides.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from coalform.optimal import optimal, type_service_flow
from coalform.problem.model import Problem

__all__ = ["BOUNDS_MAX_TASKS", "greedy_lower_bound", "lp_upper_bound", "survivors_optimum"]

BOUNDS_MAX_TASKS = 500
"""Up to this many tasks the bounds are tried before the MILP. Measured (load 8-12, 5 % of
the robots failed): 1,000 robots, (10,5), 100 tasks: bounds prove 2364 in 3.8 s where the
MILP needs 56 s; at 10,000 robots (1,000+ tasks) the LP and the re-admission loop cost more
than they save (250 s against the MILP's 78 s), so the MILP goes first there."""


def _fits(problem: Problem, keep: NDArray[np.bool_]) -> bool:
    req = problem.requirements[keep]
    if not len(req):
        return True
    sub = Problem.from_arrays(problem.capability, req, problem.utilities[keep])
    value, _ = type_service_flow(sub)
    return value == int(req.sum())


def greedy_lower_bound(problem: Problem) -> int:
    """A utility some allocation reaches: drop the fewest cheapest tasks (binary search) so that
    the rest fit, then re-admit dropped ones, most valuable first, while all still fit.

    Examples
    --------
    >>> p = Problem.from_arrays(np.array([[1], [1]], bool), np.array([[1], [2]]), [3, 5])
    >>> greedy_lower_bound(p)
    5
    """
    util = problem.utilities
    m = len(util)
    order = np.argsort(util, kind="stable")
    lo, hi = 0, m
    while lo < hi:
        mid = (lo + hi) // 2
        keep = np.ones(m, dtype=bool)
        keep[order[:mid]] = False
        if _fits(problem, keep):
            hi = mid
        else:
            lo = mid + 1
    keep = np.ones(m, dtype=bool)
    keep[order[:lo]] = False
    for j in order[:lo][::-1].tolist():
        keep[j] = True
        if not _fits(problem, keep):
            keep[j] = False
    return int(util[keep].sum())


def lp_upper_bound(problem: Problem) -> float:
    """The linear relaxation of the optimum's integer program (robots aggregated by type:
    ``x[T, (j, s)]`` robots of type ``T`` on service ``s`` of task ``j``, ``0 <= y_j <= 1``,
    ``sum_T x[T, (j, s)] = n_{j,s} y_j``, each type's robots at most once): an upper bound.

    Examples
    --------
    >>> p = Problem.from_arrays(np.array([[1], [1]], bool), np.array([[1], [2]]), [3, 5])
    >>> round(lp_upper_bound(p), 6)  # y = (1, 1/2) reaches 3 + 2.5
    5.5
    """
    from scipy.optimize import linprog

    types, _, counts = problem.robot_types
    req, util = problem.requirements, problem.utilities
    m = problem.n_tasks
    tj, ts = np.nonzero(req)
    pt, pp = np.nonzero(types[:, ts])
    nx_ = len(pt)
    c = np.concatenate([np.zeros(nx_), -util.astype(float)])
    a_type = sp.csr_array((np.ones(nx_), (pt, np.arange(nx_))), shape=(len(counts), nx_ + m))
    rows = np.concatenate([pp, np.arange(len(tj))])
    cols = np.concatenate([np.arange(nx_), nx_ + tj])
    vals = np.concatenate([np.ones(nx_), -req[tj, ts].astype(float)])
    a_pair = sp.csr_array((vals, (rows, cols)), shape=(len(tj), nx_ + m))
    ub = np.concatenate([np.minimum(counts[pt], req[tj[pp], ts[pp]]), np.ones(m)]).astype(float)
    res = linprog(
        c,
        A_ub=a_type,
        b_ub=counts.astype(float),
        A_eq=a_pair,
        b_eq=np.zeros(len(tj)),
        bounds=np.stack([np.zeros(nx_ + m), ub], axis=1),
        method="highs",
    )
    if res.status != 0 or res.fun is None:
        return float(util.sum())
    return float(-res.fun)


def survivors_optimum(
    problem: Problem, *, time_limit: float | None = 60.0
) -> tuple[float, bool, str]:
    """``(value, proven, method)`` of ``problem``'s optimum (the survivors' problem): max-flow
    when every task can be staffed, else ``bounds`` when the greedy lower bound meets the
    rounded-down LP bound, else the MILP (``value`` its bound when not proven in time).

    Examples
    --------
    >>> p = Problem.from_arrays(np.array([[1], [1]], bool), np.array([[1], [2]]), [3, 5])
    >>> survivors_optimum(p)
    (5.0, True, 'bounds')
    """
    if problem.n_tasks == 0 or _fits(problem, np.ones(problem.n_tasks, dtype=bool)):
        return float(problem.utilities.sum()), True, "flow"
    if problem.n_tasks > BOUNDS_MAX_TASKS:
        sol = optimal(problem, time_limit=time_limit)
        return float(sol.utility if sol.proven else sol.bound), bool(sol.proven), "milp"
    lower = greedy_lower_bound(problem)
    upper = math.floor(lp_upper_bound(problem) + 1e-6)
    if lower >= upper:
        return float(lower), True, "bounds"
    sol = optimal(problem, time_limit=time_limit)
    if sol.proven:
        return float(sol.utility), True, "milp"
    return float(min(sol.bound, upper)), False, "milp"

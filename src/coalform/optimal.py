"""The exact optimum of any services-model problem, and the ``optimal`` reference algorithm.

* Achievable missions (every task can be staffed at once): a max-flow over robots aggregated by
  identical service sets (source -> robot type -> service -> sink) saturates the total demand;
  the optimum is then the sum of all utilities, proven, in polynomial time.
* Otherwise: an exact integer program (scipy's HiGHS MILP) over the same aggregation,
  ``x[T, j, s]`` robots of type ``T`` doing service ``s`` for task ``j`` and ``y[j]`` whether
  task ``j`` is complete, maximising ``sum u_j y_j``; with a time limit, reporting whether the
  value is proven optimal or only bounded.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse.csgraph import maximum_flow

from coalform.algorithms.base import Algorithm, RunResult
from coalform.allocation import UNASSIGNED, Allocation
from coalform.network.engine import Engine
from coalform.problem.model import Problem

__all__ = ["Optimal", "OptimalSolution", "optimal", "type_service_flow"]


@dataclass(frozen=True, eq=False)
class OptimalSolution:
    """An optimal (or best found) solution.

    ``proven`` is True when ``utility`` is the proven optimum; otherwise ``bound`` is an upper
    bound on it. ``method`` is ``"flow"`` or ``"milp"``.
    """

    utility: float
    proven: bool
    bound: float
    method: str
    allocation: Allocation = field(repr=False)
    message: str = ""


def type_service_flow(problem: Problem) -> tuple[int, NDArray[np.int64]]:
    """Max-flow from robot types to services against the total demand per service.

    Returns ``(flow_value, f)`` with ``f[T, s]`` the robots of type ``T`` doing service ``s``.
    """
    types, _, counts = problem.robot_types
    T, S = types.shape
    demand = problem.requirements.sum(axis=0)
    src, sink = 0, T + S + 1
    t_nodes = 1 + np.arange(T)
    s_nodes = 1 + T + np.arange(S)
    tt, ss = np.nonzero(types)
    big = int(counts.sum()) + 1
    rows = np.concatenate([np.full(T, src), t_nodes[tt], s_nodes])
    cols = np.concatenate([t_nodes, s_nodes[ss], np.full(S, sink)])
    caps = np.concatenate([counts, np.full(len(tt), big), demand]).astype(np.int32)
    graph = sp.csr_array((caps, (rows, cols)), shape=(sink + 1, sink + 1))
    res = maximum_flow(graph, src, sink)
    flow = sp.csr_array(res.flow)
    f = np.asarray(flow[t_nodes[:, None], s_nodes[None, :]].toarray(), dtype=np.int64)
    return int(res.flow_value), np.maximum(f, 0)


def _allocate_from_type_flow(problem: Problem, f: NDArray[np.int64]) -> Allocation:
    _, type_of, _ = problem.robot_types
    n, S = problem.n_robots, problem.service_types
    service = np.full(n, UNASSIGNED, dtype=np.int64)
    order = np.argsort(type_of, kind="stable")
    starts = np.searchsorted(type_of[order], np.arange(f.shape[0]))
    for t in range(f.shape[0]):
        robots = order[starts[t] : starts[t] + int(f[t].sum())]
        service[robots] = np.repeat(np.arange(S), f[t])
    task = np.full(n, UNASSIGNED, dtype=np.int64)
    req = problem.requirements
    for s in range(S):
        slots = np.repeat(np.arange(problem.n_tasks), req[:, s])
        robots = np.flatnonzero(service == s)[: len(slots)]
        task[robots] = slots[: len(robots)]
    service[task == UNASSIGNED] = UNASSIGNED
    return Allocation(task, service)


def _milp(problem: Problem, time_limit: float | None) -> OptimalSolution:
    types, type_of, counts = problem.robot_types
    req, util = problem.requirements, problem.utilities
    m = problem.n_tasks
    tj, ts = np.nonzero(req)  # demanded (task, service) pairs
    # x variables: (type, pair) where the type offers the pair's service
    pt, pp = np.nonzero(types[:, ts])
    nx_, ny = len(pt), m
    c = np.concatenate([np.zeros(nx_), -util.astype(float)])
    ub = np.concatenate([np.minimum(counts[pt], req[tj[pp], ts[pp]]), np.ones(ny)])
    a_type = sp.csr_array((np.ones(nx_), (pt, np.arange(nx_))), shape=(len(counts), nx_ + ny))
    rows = np.concatenate([pp, np.arange(len(tj))])
    cols = np.concatenate([np.arange(nx_), nx_ + tj])
    vals = np.concatenate([np.ones(nx_), -req[tj, ts].astype(float)])
    a_pair = sp.csr_array((vals, (rows, cols)), shape=(len(tj), nx_ + ny))
    constraints = [
        LinearConstraint(a_type, -np.inf, counts.astype(float)),
        LinearConstraint(a_pair, 0.0, 0.0),
    ]
    options = {"disp": False}
    if time_limit is not None:
        options["time_limit"] = float(time_limit)
    res = milp(
        c,
        integrality=np.ones(nx_ + ny),
        bounds=Bounds(np.zeros(nx_ + ny), ub),
        constraints=constraints,
        options=options,
    )
    if res.x is None:
        return OptimalSolution(
            0.0,
            False,
            float(util.sum()),
            "milp",
            Allocation.empty(problem.n_robots),
            str(res.message),
        )
    x = np.rint(res.x).astype(np.int64)
    y = x[nx_:] > 0
    proven = res.status == 0
    bound = (
        float(-res.mip_dual_bound)
        if getattr(res, "mip_dual_bound", None) is not None
        else float(util.sum())
    )
    utility = float(util[y].sum())
    # Realise the aggregated solution robot by robot: type t gives x robots to each pair.
    n = problem.n_robots
    task = np.full(n, UNASSIGNED, dtype=np.int64)
    service = np.full(n, UNASSIGNED, dtype=np.int64)
    order = np.argsort(type_of, kind="stable")
    starts = np.searchsorted(type_of[order], np.arange(len(counts)))
    used = np.zeros(len(counts), dtype=np.int64)
    for k in np.flatnonzero(x[:nx_]):
        t, pair = pt[k], pp[k]
        if not y[tj[pair]]:
            continue
        robots = order[starts[t] + used[t] : starts[t] + used[t] + x[k]]
        used[t] += x[k]
        task[robots], service[robots] = tj[pair], ts[pair]
    return OptimalSolution(
        utility,
        bool(proven),
        max(bound, utility) if not proven else utility,
        "milp",
        Allocation(task, service),
        str(res.message),
    )


def optimal(
    problem: Problem,
    *,
    time_limit: float | None = 60.0,
    method: Literal["auto", "flow", "milp"] = "auto",
) -> OptimalSolution:
    """The exact optimum of ``problem``.

    ``method="auto"`` tries the max-flow first (proves optimality when every task can be staffed
    at once) and falls back to the MILP; ``"milp"`` always solves the integer program.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> p = generate(50, 10, 5, 2, seed=1)
    >>> sol = optimal(p)
    >>> sol.proven, sol.method, sol.utility == int(p.utilities.sum())
    (True, 'flow', True)
    """
    if method != "milp":
        value, f = type_service_flow(problem)
        if value == int(problem.requirements.sum()):
            total = float(problem.utilities.sum())
            return OptimalSolution(total, True, total, "flow", _allocate_from_type_flow(problem, f))
        if method == "flow":
            raise ValueError("the mission is not achievable: the max-flow cannot prove optimality")
    return _milp(problem, time_limit)


class Optimal(Algorithm):
    """The exact optimum (a centralised oracle, not a distributed algorithm: no messages)."""

    @dataclass(frozen=True)
    class Params:
        """Parameters of ``optimal``."""

        time_limit: float | None = field(
            default=60.0, metadata={"doc": "MILP seconds (None: no limit)"}
        )
        method: Literal["auto", "flow", "milp"] = field(
            default="auto", metadata={"doc": "auto: max-flow then MILP; flow; milp"}
        )

    name = "optimal"
    summary = "Exact optimum: max-flow on achievable missions, HiGHS MILP otherwise (centralised)."
    source = "coalform (exact reference: max-flow / integer programming)"
    applies_to = "any services-model problem (centralised oracle; communication not modelled)"

    def run(self, problem: Problem, *, engine: Engine, rng: np.random.Generator) -> RunResult:
        sol = optimal(problem, time_limit=self.params.time_limit, method=self.params.method)
        return RunResult(
            sol.allocation,
            message=f"{sol.method}: "
            + ("proven optimal" if sol.proven else f"upper bound {sol.bound:g}"),
            extras={"optimal_proven": sol.proven, "bound": sol.bound},
        )

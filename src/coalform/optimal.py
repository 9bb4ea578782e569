"""The exact optimum of any services-model problem, and the ``optimal`` reference algorithm.

* Achievable missions (every task can be staffed at once): a max-flow over robots aggregated by
  identical service sets (source -> robot type -> service -> sink) saturates the total demand;
  the optimum is then the sum of all utilities, proven, in polynomial time.
* Otherwise: an exact integer program (scipy's HiGHS MILP) over the same aggregation: ``y[j]``
  whether task ``j`` is staffed (binary) and ``f[T, s]`` robots of type ``T`` doing service
  ``s`` (continuous), maximising ``sum u_j y_j`` subject to ``sum_s f[T, s] <= |T|`` and
  ``sum_T f[T, s] = sum_j n_{j,s} y_j``. Slots of one service are interchangeable, so these
  per-service totals are all a selection must satisfy, and for fixed ``y`` the rest is a
  transportation problem with an integral polytope: only the ``y`` need be integers. (An
  earlier formulation with one variable per type and *(task, service) pair* had the same
  relaxation but hundreds of times the variables: 10 to 28 s against 0.05 to 0.2 s at 1,000
  robots, (10,5), 5 % of the robots removed.) With a time limit, it reports whether the value
  is proven optimal or only bounded.
"""

from __future__ import annotations

import logging
import math
import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.arrays import group_by
from coalform.algorithms.base import Algorithm, RunResult, RunState
from coalform.allocation import UNASSIGNED, Allocation
from coalform.errors import InvalidParameterError, NotApplicableError
from coalform.problem.model import Problem

if TYPE_CHECKING:
    pass

__all__ = [
    "Optimal",
    "OptimalParams",
    "OptimalSolution",
    "optimal",
    "selection_program",
    "type_service_flow",
]

Method = Literal["auto", "flow", "milp"]

log = logging.getLogger(__name__)


def milp(*args: Any, **kwargs: Any) -> Any:
    """scipy's HiGHS ``milp``, imported on first use: ``scipy.optimize`` costs about as much
    to import as the whole max-flow path at 10,000 robots, and achievable missions never
    need it."""
    from scipy.optimize import milp as scipy_milp

    return scipy_milp(*args, **kwargs)


@dataclass(frozen=True, eq=False)
class OptimalSolution:
    """An optimal (or best found) solution.

    ``utility`` is the value of ``allocation`` (integer, as utilities are). ``proven`` is True
    when it is the proven optimum; otherwise ``bound`` is an upper bound on the optimum (the
    MILP's dual bound rounded down, utilities being integers). ``method`` is ``"flow"`` or
    ``"milp"``.
    """

    utility: int
    proven: bool
    bound: int
    method: str
    allocation: Allocation = field(repr=False)
    message: str = ""


# Solutions already computed for a problem (problems are immutable): ``solve`` computes the
# optimum for percent utility and the ``optimal`` algorithm then asks again; the second call
# must not redo a max-flow or an integer program.
_CACHE: weakref.WeakKeyDictionary[Problem, dict[str, Any]] = weakref.WeakKeyDictionary()


def type_service_flow(problem: Problem) -> tuple[int, NDArray[np.int64]]:
    """Max-flow from robot types to services against the total demand per service.

    Tasks only count robots per service, so every task can be staffed at once iff the flow
    source -> robot type (capacity: robots of the type) -> service it offers -> sink (capacity:
    total demand for the service) saturates the demand.

    Returns ``(flow_value, f)`` with ``f[T, s]`` the robots of type ``T`` doing service ``s``.

    Examples
    --------
    >>> p = Problem.from_arrays(np.array([[1, 0], [1, 1]], bool), np.array([[1, 1]]), [5])
    >>> value, f = type_service_flow(p)
    >>> value, f.tolist()
    (2, [[1, 0], [0, 1]])
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import maximum_flow

    types, _, counts = problem.robot_types
    T, S = types.shape
    n = int(counts.sum())
    # A demand above n can never be met; clipping keeps capacities within int32.
    demand = np.minimum(problem.requirements.sum(axis=0), n + 1)
    src, sink = 0, T + S + 1
    t_nodes = 1 + np.arange(T)
    s_nodes = 1 + T + np.arange(S)
    tt, ss = np.nonzero(types)
    rows = np.concatenate([np.full(T, src), t_nodes[tt], s_nodes])
    cols = np.concatenate([t_nodes, s_nodes[ss], np.full(S, sink)])
    caps = np.concatenate([counts, np.full(len(tt), n + 1), demand]).astype(np.int32)
    # maximum_flow needs int32 indices, which scipy before 1.12 does not choose by itself
    graph = sp.csr_array(
        (caps, (rows.astype(np.int32), cols.astype(np.int32))), shape=(sink + 1, sink + 1)
    )
    res = maximum_flow(graph, src, sink)
    flow = sp.csr_array(res.flow)
    f = np.asarray(flow[t_nodes[:, None], s_nodes[None, :]].toarray(), dtype=np.int64)
    return int(res.flow_value), np.maximum(f, 0)


def _allocate_from_type_flow(problem: Problem, f: NDArray[np.int64]) -> Allocation:
    """Robots of type ``T`` take the services of ``f[T]``; then each service's robots fill that
    service's slots task by task."""
    _, type_of, _ = problem.robot_types
    n, S = problem.n_robots, problem.service_types
    service = np.full(n, UNASSIGNED, dtype=np.int64)
    order, starts = group_by(type_of, f.shape[0])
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


def selection_program(
    types: NDArray[np.bool_],
    counts: NDArray[np.int64],
    requirements: NDArray[np.int64],
    utilities: NDArray[np.float64] | NDArray[np.int64],
    *,
    time_limit: float | None,
    node_limit: int | None = None,
) -> tuple[NDArray[np.bool_] | None, int, bool, str]:
    """Which tasks to staff, exactly: the integer program aggregated by robot type and by
    service (the module docstring), solved by HiGHS.

    ``types[T]`` is the service set of robot type ``T`` and ``counts[T]`` its number of robots.
    Returns ``(keep, bound, solved, message)``: the tasks of the best selection found (``None``
    when the solver found none), the proven upper bound on its utility (rounded down, utilities
    being integers) and whether the solver reports the selection optimal. ``node_limit`` bounds
    the branch-and-bound nodes (deterministic, unlike ``time_limit``). The ``y`` are the only
    integer variables: for a fixed selection the flow constraints are a transportation problem
    with integer data, whose polytope is integral, so a fractional ``f`` can always be realised
    robot by robot (:func:`type_service_flow` on the selected tasks does it).
    """
    import scipy.sparse as sp
    from scipy.optimize import Bounds, LinearConstraint

    m, S = requirements.shape
    util = np.asarray(utilities, dtype=float)
    total = math.floor(float(util.sum()) + 1e-6)
    tt, ts = np.nonzero(types)  # f[T, s]: robots of type T doing service s (T offers s)
    nf = len(tt)
    # scipy minimises: the objective is -sum u_j y_j; variables [f..., y...].
    c = np.concatenate([np.zeros(nf), -util])
    a_type = sp.csr_array((np.ones(nf), (tt, np.arange(nf))), shape=(len(counts), nf + m))
    # per service s: sum_T f[T, s] = sum_j n_{j,s} y_j (the staffed tasks get exactly their robots)
    jj, ss = np.nonzero(requirements)
    rows = np.concatenate([ts, ss])
    cols = np.concatenate([np.arange(nf), nf + jj])
    vals = np.concatenate([np.ones(nf), -requirements[jj, ss].astype(float)])
    a_svc = sp.csr_array((vals, (rows, cols)), shape=(S, nf + m))
    # mip_rel_gap=0: HiGHS's default relative gap (1e-4) would call a solution "optimal" that
    # may be a few utility units short on large problems; we only report proofs.
    options: dict[str, Any] = {"disp": False, "mip_rel_gap": 0.0}
    if time_limit is not None:
        options["time_limit"] = float(time_limit)
    if node_limit is not None:
        options["node_limit"] = int(node_limit)
    res = milp(
        c,
        integrality=np.concatenate([np.zeros(nf), np.ones(m)]),
        bounds=Bounds(np.zeros(nf + m), np.concatenate([counts[tt].astype(float), np.ones(m)])),
        constraints=[
            LinearConstraint(a_type, -np.inf, counts.astype(float)),
            LinearConstraint(a_svc, 0.0, 0.0),
        ],
        options=options,
    )
    # mip_dual_bound is a lower bound on the minimised -utility: its negation bounds the
    # optimum from above; utilities are integers, so it rounds down (with a float tolerance).
    dual = getattr(res, "mip_dual_bound", None)
    bound = total
    if dual is not None and math.isfinite(float(dual)):
        bound = min(total, math.floor(-float(dual) + 1e-6))
    if res.x is None:
        return None, bound, False, str(res.message)
    keep = np.asarray(np.rint(res.x[nf:]) > 0, dtype=bool)
    return keep, bound, res.status == 0, str(res.message)


def _milp(problem: Problem, time_limit: float | None) -> OptimalSolution:
    """The integer program over robot types and services; see the module docstring."""
    types, _, counts = problem.robot_types
    req, util = problem.requirements, problem.utilities
    keep, bound, solved, message = selection_program(
        types, counts, req, util, time_limit=time_limit
    )
    if keep is None or not keep.any():
        proven = keep is not None and solved and bound <= 0
        return OptimalSolution(
            0, proven, 0 if proven else bound, "milp", Allocation.empty(problem.n_robots), message
        )
    # Realise the selection robot by robot: a max-flow over the selected tasks' demand.
    sub = Problem.from_arrays(problem.capability, req[keep], util[keep])
    value, f = type_service_flow(sub)
    sub_alloc = _allocate_from_type_flow(sub, f)
    kept = np.flatnonzero(keep)
    task = np.where(sub_alloc.task >= 0, kept[np.maximum(sub_alloc.task, 0)], UNASSIGNED)
    # Value what was realised, not what the solver's y says: a rounding slip would otherwise
    # report a utility that the allocation does not reach.
    staffed = np.zeros_like(req)
    on = task != UNASSIGNED
    np.add.at(staffed, (task[on], sub_alloc.service[on]), 1)
    complete = np.all(staffed >= req, axis=1)
    utility = int(util[complete].sum())
    if value != int(req[keep].sum()) or utility != int(util[keep].sum()):
        log.warning(
            "MILP selection realised to %d utility, solver said %d", utility, util[keep].sum()
        )
        solved = False
    task[on & ~complete[np.maximum(task, 0)]] = UNASSIGNED
    service = np.where(task >= 0, sub_alloc.service, UNASSIGNED)
    proven = solved and utility >= bound
    return OptimalSolution(
        utility,
        bool(proven),
        utility if proven else max(bound, utility),
        "milp",
        Allocation(task.astype(np.int64), service.astype(np.int64)),
        message,
    )


def _cached_milp(problem: Problem, time_limit: float | None, cache: bool) -> OptimalSolution:
    if not cache:
        return _milp(problem, time_limit)
    entry = _CACHE.setdefault(problem, {})
    known: tuple[float, OptimalSolution] | None = entry.get("milp")
    limit = math.inf if time_limit is None else float(time_limit)
    if known is not None and (known[1].proven or known[0] >= limit):
        return known[1]
    sol = _milp(problem, time_limit)
    entry["milp"] = (limit, sol)
    return sol


def optimal(
    problem: Problem,
    *,
    time_limit: float | None = 60.0,
    method: Method = "auto",
    cache: bool = True,
) -> OptimalSolution:
    """The exact optimum of ``problem``.

    ``method="auto"`` tries the max-flow first (proves optimality when every task can be staffed
    at once) and falls back to the MILP; ``"flow"`` raises :class:`NotApplicableError` on a
    mission that is not achievable; ``"milp"`` always solves the integer program.
    ``time_limit`` (seconds, ``None`` for none) bounds the MILP only. With ``cache`` (default)
    results are kept per problem object, so asking twice costs nothing; the ``optimal``
    algorithm passes ``cache=False`` so that its measured runtime is its own.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> p = generate(50, 10, 5, 2, seed=1)
    >>> sol = optimal(p)
    >>> sol.proven, sol.method, sol.utility == int(p.utilities.sum())
    (True, 'flow', True)
    >>> optimal(p, method="milp").utility == sol.utility
    True
    """
    if method not in ("auto", "flow", "milp"):
        raise InvalidParameterError(f"optimal: method must be auto, flow or milp, got {method!r}")
    if time_limit is not None and not time_limit > 0:
        raise InvalidParameterError(f"optimal: time_limit must be > 0 seconds, got {time_limit}")
    if method != "milp":
        entry = _CACHE.setdefault(problem, {}) if cache else {}
        if "flow" not in entry:
            value, f = type_service_flow(problem)
            flow_sol = None
            if value == int(problem.requirements.sum()):
                total = int(problem.utilities.sum())
                allocation = _allocate_from_type_flow(problem, f)
                flow_sol = OptimalSolution(total, True, total, "flow", allocation)
            entry["flow"] = flow_sol
        if entry["flow"] is not None:
            return entry["flow"]  # type: ignore[no-any-return]
        if method == "flow":
            raise NotApplicableError(
                "the mission is not achievable (the max-flow does not saturate the demand): "
                "use method milp or auto"
            )
    return _cached_milp(problem, time_limit, cache)


@dataclass(frozen=True)
class OptimalParams:
    """Parameters of ``optimal``."""

    time_limit: float | None = field(
        default=60.0, metadata={"doc": "MILP seconds (None: no limit)"}
    )
    method: Method = field(default="auto", metadata={"doc": "auto: max-flow then MILP; flow; milp"})

    def __post_init__(self) -> None:
        if self.time_limit is not None and not self.time_limit > 0:
            raise InvalidParameterError(f"time_limit must be > 0, got {self.time_limit}")
        if self.method not in ("auto", "flow", "milp"):
            raise InvalidParameterError(f"method must be auto, flow or milp: {self.method!r}")


class _OptimalRun(RunState[OptimalParams]):
    """One call of the exact solver (no agents: the engine is left unused)."""

    def run(self) -> RunResult:
        sol = optimal(
            self.problem, time_limit=self.params.time_limit, method=self.params.method, cache=False
        )
        return RunResult(
            sol.allocation,
            message=f"{sol.method}: "
            + ("proven optimal" if sol.proven else f"upper bound {sol.bound:g}"),
            extras={"optimal_proven": sol.proven, "bound": sol.bound},
            optimal_proven=sol.proven,
        )


class Optimal(Algorithm[OptimalParams]):
    """The exact optimum (a centralised oracle, not a distributed algorithm: no messages).

    ``RunResult.extras``: ``optimal_proven`` (the solver proved its allocation optimal) and
    ``bound`` (its upper bound on the utility; equal to the utility when proven). An unproven
    run also sets ``RunResult.optimal_proven = False``, which marks the outcome's
    ``optimal_proven`` False.
    """

    name = "optimal"
    summary = "Exact optimum: max-flow on achievable missions, HiGHS MILP otherwise (centralised)."
    source = "coalform"
    applies_to = (
        "any services-model problem (centralised oracle; communication not modelled; not under "
        "robot failures, where the outcome's optimal_utility_survivors is the reference)"
    )
    distributed = False
    Params = OptimalParams
    State = _OptimalRun

    def not_applicable(self, problem: Problem) -> str | None:
        """With ``method=flow``, missions that are not achievable (the flow proves nothing)."""
        if self.params.method == "flow":
            value, _ = type_service_flow(problem)
            if value != int(problem.requirements.sum()):
                return "method=flow: the mission is not achievable; use method=auto or milp"
        return None

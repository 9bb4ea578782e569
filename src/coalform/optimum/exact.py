"""The exact optimum of any services-model problem: max-flow on achievable missions, the
selection program otherwise, with solutions kept per problem object.

* Achievable missions (every task can be staffed at once): the max-flow of
  :mod:`coalform.optimum.flow` saturates the total demand; the optimum is then the sum of all
  utilities, proven, in polynomial time.
* Otherwise: the integer program of :mod:`coalform.optimum.selection` chooses the tasks, and a
  max-flow over the chosen tasks realises the choice robot by robot. With a time limit, the
  solution says whether its value is proven optimal or only bounded.
"""

from __future__ import annotations

import logging
import math
import weakref
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from coalform.allocation import UNASSIGNED, Allocation
from coalform.errors import InvalidParameterError, NotApplicableError
from coalform.optimum.flow import allocate_type_flow, type_service_flow
from coalform.optimum.selection import selection_program
from coalform.problem.model import Problem

__all__ = ["Method", "OptimalSolution", "optimal"]

Method = Literal["auto", "flow", "milp"]
"""How :func:`optimal` solves: max-flow then MILP, max-flow only, MILP only."""

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class OptimalSolution:
    """An optimal (or best found) solution.

    ``utility`` is the value of ``allocation`` (integer, as utilities are). ``proven`` is True
    when it is the proven optimum; otherwise ``bound`` is an upper bound on the optimum (the
    MILP's dual bound rounded down, utilities being integers). ``method`` is ``"flow"`` or
    ``"milp"``; ``message`` is the solver's.
    """

    utility: int
    proven: bool
    bound: int
    method: str
    allocation: Allocation = field(repr=False)
    message: str = ""


# Solutions already computed for a problem (problems are immutable): ``solve`` computes the
# optimum for percent utility and the ``optimal`` algorithm then asks again; the second call
# must not redo a max-flow or an integer program. Weak keys: an entry lives as long as its
# problem.
_CACHE: weakref.WeakKeyDictionary[Problem, dict[str, Any]] = weakref.WeakKeyDictionary()


def _milp(problem: Problem, time_limit: float | None) -> OptimalSolution:
    """The selection program over robot types and services, realised robot by robot."""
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
    sub_alloc = allocate_type_flow(sub, f)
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
                allocation = allocate_type_flow(problem, f)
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

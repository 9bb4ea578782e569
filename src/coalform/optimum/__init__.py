"""The exact optimum, a layer below the algorithms: it imports only the problem, the
allocation, the errors and the array helpers.

* :mod:`~coalform.optimum.flow`: the max-flow from robot types to services, which proves the
  optimum of an achievable mission;
* :mod:`~coalform.optimum.selection`: the selection program (HiGHS MILP) for the others;
* :mod:`~coalform.optimum.exact`: :func:`optimal`, the two combined, kept per problem;
* :mod:`~coalform.optimum.relaxation`: the knapsack relaxation of a selection and its flows,
  exact pieces that the mission runner and service-flow's warm-start plan share;
* :mod:`~coalform.optimum.survivors`: the survivors' optimum after failures, with its cache.

The ``optimal`` algorithm (:class:`coalform.algorithms.optimal.Optimal`) is a thin adapter of
:func:`optimal`; ``coalform.optimal`` is the same function.
"""

from __future__ import annotations

from coalform.optimum.exact import Method, OptimalSolution, optimal
from coalform.optimum.flow import allocate_type_flow, type_service_flow
from coalform.optimum.selection import selection_program
from coalform.optimum.survivors import (
    optimal_utility,
    optimal_utility_survivors,
    survivors_optimum,
)

__all__ = [
    "Method",
    "OptimalSolution",
    "allocate_type_flow",
    "optimal",
    "optimal_utility",
    "optimal_utility_survivors",
    "selection_program",
    "survivors_optimum",
    "type_service_flow",
]

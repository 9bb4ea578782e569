"""The survivors' optimum: the exact optimum over the robots still up after failures.

After a few crashes the survivors' mission is usually just out of reach, so the max-flow of
:mod:`coalform.optimal` (which proves the optimum when every task can still be staffed) fails
and the exact integer program decides which tasks to staff. That program is aggregated by robot
type and by service (:func:`coalform.optimal.selection_program`), so it proves the survivors'
optimum in about 0.05 to 0.2 s at 1,000 robots and 0.2 to 2.3 s at 10,000 (5 % of the robots
removed). An earlier version needed a greedy lower bound and the LP bound to meet first,
because the integer program it fell back on took up to a minute.
"""

from __future__ import annotations

from coalform.optimal import optimal, type_service_flow
from coalform.problem.model import Problem

__all__ = ["survivors_optimum"]


def survivors_optimum(
    problem: Problem, *, time_limit: float | None = 60.0
) -> tuple[float, bool, str]:
    """``(value, proven, method)`` of ``problem``'s optimum (the survivors' problem): max-flow
    when every task can be staffed, else the MILP (``value`` its bound when not proven within
    ``time_limit`` seconds).

    Examples
    --------
    >>> import numpy as np
    >>> p = Problem.from_arrays(np.array([[1], [1]], bool), np.array([[1], [2]]), [3, 5])
    >>> survivors_optimum(p)
    (5.0, True, 'milp')
    """
    if problem.n_tasks == 0:
        return 0.0, True, "flow"
    value, _ = type_service_flow(problem)
    if value == int(problem.requirements.sum()):
        return float(problem.utilities.sum()), True, "flow"
    sol = optimal(problem, time_limit=time_limit, method="milp")
    return float(sol.utility if sol.proven else sol.bound), bool(sol.proven), "milp"

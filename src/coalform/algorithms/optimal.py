"""The ``optimal`` reference algorithm: a thin adapter of :func:`coalform.optimum.optimal`,
registered like any other algorithm (a centralised oracle: no agents, no messages)."""

from __future__ import annotations

from dataclasses import dataclass

from coalform.algorithms.base import Algorithm, RunResult, RunState
from coalform.algorithms.params import Params, param
from coalform.optimum import Method, optimal, type_service_flow
from coalform.problem.model import Problem

__all__ = ["Optimal", "OptimalParams"]


@dataclass(frozen=True)
class OptimalParams(Params):
    """Parameters of ``optimal``."""

    time_limit: float | None = param(60.0, gt=0, doc="MILP seconds (None: no limit)")
    method: Method = param("auto", doc="auto: max-flow then MILP; flow; milp")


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

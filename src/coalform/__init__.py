"""coalform: coalition formation for robotic collectives.

The robot services model (:mod:`coalform.problem`), an independent checker
(:mod:`coalform.allocation`), exact optima (:mod:`coalform.optimal`), a counted message-passing
engine (:mod:`coalform.network`), distributed algorithms behind one protocol
(:mod:`coalform.algorithms`) and the pipeline that runs them (:func:`solve`).
"""

from coalform.algorithms import Algorithm, RunResult, available, create, get, register
from coalform.allocation import Allocation, CheckResult, check
from coalform.errors import CoalformError
from coalform.optimal import optimal
from coalform.outcome import Outcome, Status
from coalform.problem import Problem, Robot, Task, generate
from coalform.solve import solve

__version__ = "0.1.0"

__all__ = [
    "Algorithm",
    "Allocation",
    "CheckResult",
    "CoalformError",
    "Outcome",
    "Problem",
    "Robot",
    "RunResult",
    "Status",
    "Task",
    "__version__",
    "available",
    "check",
    "create",
    "generate",
    "get",
    "optimal",
    "register",
    "solve",
]

"""coalform: coalition formation for robotic collectives.

The robot services model (:mod:`coalform.problem`), an independent checker
(:mod:`coalform.allocation`), exact optima (:mod:`coalform.optimum`), a counted message-passing
engine (:mod:`coalform.network`), distributed algorithms behind one protocol
(:mod:`coalform.algorithms`) and the pipeline that runs them (:func:`solve`, of
:mod:`coalform.pipeline`).

The public names are imported on first use (PEP 562), so ``import coalform`` and the command
line start without loading numpy, scipy or networkx.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from coalform.algorithms import Algorithm, RunResult, available, create, get, register
    from coalform.allocation import Allocation, CheckResult, check
    from coalform.errors import CoalformError
    from coalform.optimum import optimal
    from coalform.outcome import Outcome, Status
    from coalform.pipeline import solve
    from coalform.problem import Problem, Robot, Task, generate

__version__ = "0.1.0"

_LAZY: dict[str, str] = {
    "Algorithm": "coalform.algorithms",
    "RunResult": "coalform.algorithms",
    "available": "coalform.algorithms",
    "create": "coalform.algorithms",
    "get": "coalform.algorithms",
    "register": "coalform.algorithms",
    "Allocation": "coalform.allocation",
    "CheckResult": "coalform.allocation",
    "check": "coalform.allocation",
    "CoalformError": "coalform.errors",
    "optimal": "coalform.optimum",
    "Outcome": "coalform.outcome",
    "Status": "coalform.outcome",
    "Problem": "coalform.problem",
    "Robot": "coalform.problem",
    "Task": "coalform.problem",
    "generate": "coalform.problem",
    "solve": "coalform.pipeline",
}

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


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'coalform' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

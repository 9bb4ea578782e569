"""coalform: coalition formation for robotic collectives.

The robot services model (:mod:`coalform.problem`), an independent checker
(:mod:`coalform.allocation`), exact optima (:mod:`coalform.optimum`), a counted message-passing
engine (:mod:`coalform.network`), distributed algorithms behind one protocol
(:mod:`coalform.algorithms`) and the pipeline that runs them (:func:`solve`).

The public names are imported on first use (PEP 562), so ``import coalform`` and the command
line start without loading numpy, scipy or networkx.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from coalform.algorithms import Algorithm, RunResult, available, create, get, register
    from coalform.allocation import Allocation, CheckResult, check
    from coalform.errors import CoalformError
    from coalform.optimum import optimal
    from coalform.outcome import Outcome, Status
    from coalform.problem import Problem, Robot, Task, generate
    from coalform.solve import solve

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
    "solve": "coalform.solve",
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


class _Package(types.ModuleType):
    """``coalform``: importing the submodule ``coalform.solve`` must not replace the function
    ``coalform.solve`` (the import system sets a package attribute per submodule). The one
    module that shares its name with a public function; no other public name is guarded."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "solve" and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'coalform' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

"""Coalition formation algorithms: the protocol, the registry and the built-in plugins.

The registry (:mod:`coalform.algorithms.registry`) is cheap to import; the base classes load
on first use of their names here.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from coalform.algorithms.registry import available, create, get, register

if TYPE_CHECKING:
    from coalform.algorithms.base import Algorithm, NoParams, RunResult

__all__ = ["Algorithm", "NoParams", "RunResult", "available", "create", "get", "register"]


def __getattr__(name: str) -> Any:
    if name in ("Algorithm", "NoParams", "RunResult"):
        value = getattr(importlib.import_module("coalform.algorithms.base"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'coalform.algorithms' has no attribute {name!r}")

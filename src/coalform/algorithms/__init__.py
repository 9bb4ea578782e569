"""Coalition formation algorithms: the protocol, the registry and the built-in plugins."""

from coalform.algorithms.base import Algorithm, NoParams, RunResult
from coalform.algorithms.registry import available, create, get, register

__all__ = ["Algorithm", "NoParams", "RunResult", "available", "create", "get", "register"]

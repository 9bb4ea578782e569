"""Coalition formation algorithms: the protocol, the registry, the built-in plugins, and in one
place every name a plugin needs.

A plugin imports from here only::

    from coalform.algorithms import Algorithm, RunResult, RunState, AgentKind, message_type

* the template: :class:`Algorithm`, :class:`RunState`, :class:`RunResult`, :class:`NoParams`
  (:mod:`coalform.algorithms.base`), and :class:`Params` with :func:`param`, the declarative
  parameters (:mod:`coalform.algorithms.params`);
* the registry: :func:`register`, :func:`get`, :func:`create`, :func:`available`
  (:mod:`coalform.algorithms.registry`);
* messages and the engine: :class:`AgentKind`, :func:`message_type`, :class:`MessageType`,
  :class:`Engine`, :class:`Inbox`, :class:`Batch`, :class:`SharedItems`
  (:mod:`coalform.network`);
* the problem and the result: :class:`Problem`, :class:`Allocation`, :data:`UNASSIGNED`, and
  :class:`InvalidParameterError` for refused parameters;
* the array helpers: :func:`offsets`, :func:`segment_ids`, :func:`ranges`,
  :func:`first_of_runs`, :func:`rank_within_runs`, :func:`group_by`, :func:`weighted_choice`
  (:mod:`coalform.arrays`).

The registry is cheap to import; every other name loads on first use.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from coalform.algorithms.registry import available, create, get, register

if TYPE_CHECKING:
    from coalform.algorithms.base import Algorithm, NoParams, RunResult, RunState
    from coalform.algorithms.params import Params, param
    from coalform.allocation import UNASSIGNED, Allocation
    from coalform.arrays import (
        first_of_runs,
        group_by,
        offsets,
        ranges,
        rank_within_runs,
        segment_ids,
        weighted_choice,
    )
    from coalform.errors import InvalidParameterError
    from coalform.network.engine import Batch, Engine, Inbox, SharedItems
    from coalform.network.message import AgentKind, MessageType, message_type
    from coalform.problem.model import Problem

_LAZY: dict[str, str] = {
    "Algorithm": "coalform.algorithms.base",
    "NoParams": "coalform.algorithms.base",
    "RunResult": "coalform.algorithms.base",
    "RunState": "coalform.algorithms.base",
    "Params": "coalform.algorithms.params",
    "param": "coalform.algorithms.params",
    "UNASSIGNED": "coalform.allocation",
    "Allocation": "coalform.allocation",
    "first_of_runs": "coalform.arrays",
    "group_by": "coalform.arrays",
    "offsets": "coalform.arrays",
    "ranges": "coalform.arrays",
    "rank_within_runs": "coalform.arrays",
    "segment_ids": "coalform.arrays",
    "weighted_choice": "coalform.arrays",
    "InvalidParameterError": "coalform.errors",
    "Batch": "coalform.network.engine",
    "Engine": "coalform.network.engine",
    "Inbox": "coalform.network.engine",
    "SharedItems": "coalform.network.engine",
    "AgentKind": "coalform.network.message",
    "MessageType": "coalform.network.message",
    "message_type": "coalform.network.message",
    "Problem": "coalform.problem.model",
}

__all__ = [
    "UNASSIGNED",
    "AgentKind",
    "Algorithm",
    "Allocation",
    "Batch",
    "Engine",
    "Inbox",
    "InvalidParameterError",
    "MessageType",
    "NoParams",
    "Params",
    "Problem",
    "RunResult",
    "RunState",
    "SharedItems",
    "available",
    "create",
    "first_of_runs",
    "get",
    "group_by",
    "message_type",
    "offsets",
    "param",
    "ranges",
    "rank_within_runs",
    "register",
    "segment_ids",
    "weighted_choice",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'coalform.algorithms' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

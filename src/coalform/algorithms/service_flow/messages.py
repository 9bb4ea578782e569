"""The message catalogue of ``service-flow`` (docs/service-flow.md, "Message types and sizes")
and the service-set bitmask encoding its registrations travel in."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.network.message import AgentKind, FieldKind, MessageType, message_type
from coalform.network.reliable import ack_type, stamped

__all__ = ["ACK_PREFIX", "MASK_BITS", "catalogue", "decode", "encode", "message_types"]

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE
MASK_BITS = 32
"""Service types per 4-byte ``int`` word of a service-set bitmask."""
ACK_PREFIX = "sf-"
"""The reliable layer's acknowledgements are named ``sf-ack-xy``."""
_ACK_PAIRS = ((_R, _S), (_S, _R), (_S, _S), (_T, _S), (_S, _T), (_T, _R), (_R, _T))


@functools.lru_cache(maxsize=16)
def message_types(mask_words: int = 1, reliable: bool = False) -> dict[str, MessageType]:
    """The protocol's message types as they go on the air; service sets travel as
    ``mask_words`` 4-byte bitmasks.

    ``reliable`` (the fault-tolerant protocol): every type carries the reliable layer's
    ``step`` number (4 bytes, :func:`coalform.network.reliable.stamped`), ``sf-demand`` also
    the task's utility, and ``ack-xy`` types acknowledge a message of kind ``x`` to kind ``y``
    by its ``step`` and type ``code``.

    Examples
    --------
    >>> mt = message_types(1)
    >>> mt["join"].size(), mt["handover"].size(3), mt["assign"].size()
    (16, 40, 16)
    >>> ft = message_types(1, reliable=True)
    >>> ft["join"].size(), ft["ack-sr"].size()
    (20, 20)
    """
    if not reliable:
        return _message_types(mask_words)
    out = {key: stamped(t) for key, t in catalogue(mask_words, utility_in_demand=True).items()}
    for a, b in _ACK_PAIRS:
        ack = ack_type(a, b, ACK_PREFIX)
        out[ack.name.removeprefix(ACK_PREFIX)] = ack
    return out


@functools.lru_cache(maxsize=16)
def catalogue(mask_words: int = 1, *, utility_in_demand: bool = False) -> dict[str, MessageType]:
    """The types a protocol variant posts (before the reliable layer stamps them): the lossless
    protocol's, and the repair's ``redemand``, ``reopen`` and ``restart``; with
    ``utility_in_demand`` (the fault-tolerant protocol) ``sf-demand`` carries the task's
    utility, so no ``shortage`` / ``bid`` exchange is needed.

    Examples
    --------
    >>> c = catalogue(1, utility_in_demand=True)
    >>> c["demand"].size(), c["redemand"].size(), c["restart"].size(2)
    (24, 25, 24)
    """
    out = dict(_message_types(mask_words))
    if utility_in_demand:
        d = out["demand"]
        out["demand"] = message_type(
            d.name,
            d.sender,
            d.receiver,
            fields={"count": "int", "utility": "float"},
            doc=d.doc + ", and the task's utility",
        )
    out["redemand"] = message_type(
        "sf-redemand",
        _T,
        _S,
        fields={"count": "int", "utility": "float", "live": "bool"},
        doc="task -> a re-hosted service (recover=partial): its demand again, and whether it "
        "is live",
    )
    out["reopen"] = message_type(
        "sf-reopen",
        _S,
        _R,
        fields={"demand": "int"},
        doc="re-hosted service -> all robots (broadcast, recover=partial): its registry was "
        "lost; the robots registered with it register again",
    )
    out["restart"] = message_type(
        "sf-restart",
        _S,
        _S,
        items={"service": "int"},
        doc="service -> services: the peer services that went silent (declared failed); "
        "re-host them on the sender with the lowest index and recover",
    )
    return out


@functools.lru_cache(maxsize=8)
def _message_types(mask_words: int = 1) -> dict[str, MessageType]:
    masks: dict[str, FieldKind] = {f"mask{w}": "int" for w in range(mask_words)}
    specs = [
        message_type(
            "sf-demand",
            _T,
            _S,
            fields={"count": "int"},
            doc="task -> each service it needs: robots required for that service",
        ),
        message_type(
            "sf-open",
            _S,
            _R,
            fields={"demand": "int"},
            doc="service -> all robots (broadcast): its total demand D_s, when > 0",
        ),
        message_type(
            "sf-join",
            _R,
            _S,
            fields=masks,
            doc="robot -> the service it first chooses: registration + its services",
        ),
        message_type(
            "sf-status",
            _S,
            _S,
            fields={"height": "int", "excess": "int"},
            doc="service -> services: height and excess, when either is non-zero "
            "or the height changed",
        ),
        message_type(
            "sf-handover",
            _S,
            _S,
            items={"robot": "int", **masks},
            doc="service -> service: registrations pushed downhill, with services",
        ),
        message_type("sf-release", _S, _R, doc="service -> robot: no slot for you"),
        message_type("sf-shortage", _S, _T, doc="short service -> its tasks: bid to stay"),
        message_type(
            "sf-bid",
            _T,
            _S,
            fields={"utility": "float"},
            doc="task -> short service: the task's utility",
        ),
        message_type(
            "sf-candidate",
            _S,
            _S,
            fields={"task": "int", "score": "float"},
            doc="short service -> services: its cheapest task per missing slot",
        ),
        message_type("sf-drop", _S, _T, doc="short service -> task: you are dropped"),
        message_type("sf-withdraw", _T, _S, doc="dropped task -> its other services"),
        message_type("sf-readmit", _S, _T, doc="service that dropped a task -> it: try again"),
        message_type("sf-reinstate", _T, _S, doc="re-admitted task -> its other services"),
        message_type(
            "sf-recall",
            _S,
            _R,
            fields={"demand": "int"},
            doc="short service -> all robots (broadcast): idle robots, register",
        ),
        message_type(
            "sf-assign",
            _S,
            _R,
            fields={"task": "int"},
            doc="service -> robot: your task (the service is the sender)",
        ),
        message_type(
            "sf-roster",
            _S,
            _T,
            items={"robot": "int"},
            doc="service -> task: the robots doing this service for it",
        ),
        message_type("sf-dismiss", _T, _R, doc="incomplete task -> its robots: released"),
        message_type(
            "sf-census",
            _S,
            _S,
            items={"task": "int", "count": "int", "utility": "float", "live": "bool"},
            doc="drop=exact: service -> the leader service: its demand records",
        ),
        message_type(
            "sf-census-robots",
            _S,
            _S,
            items={**masks, "count": "int"},
            doc="drop=exact: service -> the leader service: the robots it holds, counted by "
            "service set",
        ),
        message_type(
            "sf-select",
            _S,
            _S,
            items={"task": "int"},
            doc="drop=exact: the leader -> every service: the tasks left out (the rest are live)",
        ),
    ]
    return {t.name.removeprefix("sf-"): t for t in specs}


def encode(caps: NDArray[np.bool_], words: int) -> dict[str, NDArray[np.int64]]:
    """Service sets ``(k, S)`` as ``words`` bitmask fields ``mask0..``."""
    k, s = caps.shape
    out: dict[str, NDArray[np.int64]] = {}
    for w in range(words):
        block = caps[:, w * MASK_BITS : min(s, (w + 1) * MASK_BITS)]
        weights = np.int64(1) << np.arange(block.shape[1], dtype=_I64)
        # only the real service columns, no (k, 32) padded temporary: 10^6 robots in 0.05 s
        out[f"mask{w}"] = block.astype(_I64) @ weights if block.shape[1] else np.zeros(k, _I64)
    return out


def decode(fields: Mapping[str, NDArray[Any]], s: int, words: int) -> NDArray[np.bool_]:
    """Inverse of :func:`encode`: ``(k, S)`` service sets from the bitmask fields."""
    parts = []
    for w in range(words):
        width = min(s, (w + 1) * MASK_BITS) - w * MASK_BITS
        if width <= 0:
            break
        col = np.asarray(fields[f"mask{w}"], dtype=_I64)
        parts.append(((col[:, None] >> np.arange(width, dtype=_I64)) & 1).astype(bool))
    if not parts:
        n = len(np.asarray(fields["mask0"])) if "mask0" in fields else 0
        return np.zeros((n, s), dtype=bool)
    return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)

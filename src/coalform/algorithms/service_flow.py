"""``service-flow``: coalform's own distributed coalition formation, by push-relabel among the
service agents, with tasks bidding their utility only when a service is short.

Mechanism (design note: ``docs/service-flow.md``). Robots register with one of their own services;
the service agents then move robot registrations among themselves, downhill along *heights*, by
the push-relabel method on the small graph of services (an edge ``u -> v`` while ``u`` holds a
robot that also offers ``v``), until every service holds exactly its demand ``D_s``, the total of
its tasks' requirements. Robots of one service are interchangeable, so each service agent then
fills its tasks' slots in any order and tells every robot its task. On the paper's achievable
missions this is a perfect matching of robots to slots, so every task is complete and the
utility is optimal. Where the demand cannot be met (any other problem), the flow is maximal;
the leader service then chooses the tasks to staff from the services' census (``drop=exact``:
an integer program over the demand records and the robots counted by service set, so the
result is the optimum over the registered robots), or each short service drops its tasks worth
least per missing slot (``drop=cheapest``), and the flow resumes; only complete tasks are ever
staffed.

Agents and what they know: robot ``i`` knows its services (row ``i`` of the capability matrix);
task agent ``j`` knows its requirements and utility; service agent ``s`` knows its service type
and only what it is sent (its tasks' counts for ``s``, the robots registered with it and their
service sets, the other services' heights). Every message goes through the engine.

Imperfect networks (``recovery=retransmit``, the default): every step's messages are
acknowledged and resent, silent robots are declared failed and their slots re-staffed, and a
service agent whose robot crashed is re-hosted; on multi-hop networks the unicasts travel with
custody transfer (``transport=auto``: every hop acknowledged and resent, so a message is lost
only where one hop lost every copy), so that acknowledgements come back from robots many lossy
hops away.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.arrays import ranges, weighted_choice
from coalform.algorithms.base import Algorithm, RunResult, RunState
from coalform.allocation import UNASSIGNED, Allocation
from coalform.errors import InvalidParameterError
from coalform.network.batch import Batch, concat_batches
from coalform.network.engine import Engine, Inbox
from coalform.network.message import AgentKind, FieldKind, MessageType, message_type
from coalform.problem.model import Problem

__all__ = ["ServiceFlow", "ServiceFlowParams"]

log = logging.getLogger(__name__)

_I64 = np.int64
_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE
MASK_BITS = 32
"""Service types per 4-byte ``int`` word of a service-set bitmask."""
_SETUP_ROUNDS = 3  # demand, open, join
_FINISH_ROUNDS = 3  # assign + roster, dismiss, last delivery
_PULSE_ROUNDS = 2  # relabel round, push round
_DROP_ROUNDS = 5  # shortage, bid, candidate, drop, withdraw
_READMIT_ROUNDS = 5  # candidate, readmit, reinstate, recall, join


_ACK_PAIRS = ((_R, _S), (_S, _R), (_S, _S), (_T, _S), (_S, _T), (_T, _R), (_R, _T))


def _ack_name(sender: AgentKind, receiver: AgentKind) -> str:
    return f"ack-{sender.value[0]}{receiver.value[0]}"


@functools.lru_cache(maxsize=16)
def message_types(mask_words: int = 1, reliable: bool = False) -> dict[str, MessageType]:
    """The protocol's message types; service sets travel as ``mask_words`` 4-byte bitmasks.

    ``reliable`` (``recovery=retransmit``): every type carries a ``step`` number (4 bytes) that
    makes duplicates and late copies recognisable, and ``ack-xy`` types acknowledge a message
    of kind ``x`` to kind ``y`` by its ``step`` and type ``code``.

    Examples
    --------
    >>> mt = message_types(1)
    >>> mt["join"].size(), mt["handover"].size(3), mt["assign"].size()
    (16, 40, 16)
    >>> ft = message_types(1, reliable=True)
    >>> ft["join"].size(), ft["ack-sr"].size()
    (20, 20)
    """
    base = _message_types(mask_words)
    if not reliable:
        return base
    out: dict[str, MessageType] = {}
    for key, t in base.items():
        fields: dict[str, FieldKind] = {f.name: f.kind for f in t.fields}
        items: dict[str, FieldKind] = {f.name: f.kind for f in t.items}
        out[key] = message_type(
            t.name,
            t.sender,
            t.receiver,
            fields={**fields, **({"utility": "float"} if key == "demand" else {}), "step": "int"},
            items=items or None,
            doc=t.doc + " (+ step number)",
        )
    out["redemand"] = message_type(
        "sf-redemand",
        _T,
        _S,
        fields={"count": "int", "utility": "float", "live": "bool", "step": "int"},
        doc="task -> a re-hosted service (recover=partial): its demand again, and whether it "
        "is live",
    )
    out["reopen"] = message_type(
        "sf-reopen",
        _S,
        _R,
        fields={"demand": "int", "step": "int"},
        doc="re-hosted service -> all robots (broadcast, recover=partial): its registry was "
        "lost; the robots registered with it register again",
    )
    out["restart"] = message_type(
        "sf-restart",
        _S,
        _S,
        fields={"step": "int"},
        items={"service": "int"},
        doc="service -> services: the peer services that went silent (declared failed); "
        "re-host them on the sender with the lowest index and recover",
    )
    for a, b in _ACK_PAIRS:
        name = _ack_name(a, b)
        out[name] = message_type(
            f"sf-{name}",
            a,
            b,
            fields={"step": "int", "code": "int"},
            doc=f"{a.value} -> {b.value}: acknowledges a message by its step and type code",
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


def _encode(caps: NDArray[np.bool_], words: int) -> dict[str, NDArray[np.int64]]:
    """Service sets ``(k, S)`` as ``words`` bitmask fields ``mask0..``."""
    k, s = caps.shape
    out: dict[str, NDArray[np.int64]] = {}
    for w in range(words):
        block = caps[:, w * MASK_BITS : min(s, (w + 1) * MASK_BITS)]
        weights = np.int64(1) << np.arange(block.shape[1], dtype=_I64)
        # only the real service columns, no (k, 32) padded temporary: 10^6 robots in 0.05 s
        out[f"mask{w}"] = block.astype(_I64) @ weights if block.shape[1] else np.zeros(k, _I64)
    return out


def _decode(fields: Mapping[str, NDArray[Any]], s: int, words: int) -> NDArray[np.bool_]:
    """Inverse of :func:`_encode`: ``(k, S)`` service sets from the bitmask fields."""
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


@dataclass(frozen=True)
class ServiceFlowParams:
    """Parameters of ``service-flow``."""

    max_rounds: int = field(
        default=100_000,
        metadata={
            "doc": "safety round cap (engine rounds); at the cap the services staff what they "
            "hold, incomplete tasks release their robots, and round_cap_hit is reported"
        },
    )
    initial: Literal["demand", "uniform"] = field(
        default="demand",
        metadata={
            "doc": "a robot's first service: 'demand' draws among its services in proportion "
            "to their broadcast demand D_s; 'uniform' draws uniformly among those with D_s > 0"
        },
    )

    drop: Literal["exact", "cheapest", "cover"] = field(
        default="exact",
        metadata={
            "doc": "when the demand cannot all be met: 'exact' (default) has the leader service "
            "choose the best set of tasks its registered robots can staff (an integer program "
            "over the services' demand records and robot counts by service set); 'cheapest' "
            "drops, per phase, the one task of least utility per missing slot over all short "
            "services; 'cover' drops at every short service at once its cheapest tasks covering "
            "its shortage (fewer rounds)"
        },
    )
    select_nodes: int = field(
        default=20_000,
        metadata={
            "doc": "drop=exact: branch-and-bound nodes the leader's integer program may explore "
            "(a deterministic budget); past it the best selection found is used"
        },
    )
    select_time: float = field(
        default=60.0,
        metadata={
            "doc": "drop=exact: wall-clock seconds the leader's integer program may take, a "
            "safety net behind select_nodes (the only limit that depends on the machine)"
        },
    )

    readmit: bool = field(
        default=True,
        metadata={
            "doc": "after dropping, try every dropped task once more, highest utility first, "
            "with the idle robots recalled; keeps those that fit (a maximal set of tasks)"
        },
    )

    recovery: Literal["none", "timeout", "retransmit"] = field(
        default="retransmit",
        metadata={
            "doc": "fault tolerance: 'retransmit' (default) acknowledges every message, resends "
            "it every rto rounds up to retries times, declares a silent agent failed, repairs "
            "and re-hosts (docs/service-flow.md); 'timeout' the same without resending; 'none' "
            "the lossless protocol exactly as it was (it relies on a perfect network)"
        },
    )
    recover: Literal["partial", "epoch"] = field(
        default="partial",
        metadata={
            "doc": "recovery: what a re-hosted service agent does. 'partial' (default) rebuilds "
            "only its own state (its tasks send their demand again, the robots registered with "
            "it register again, then a repair); 'epoch' restarts every agent from the mission"
        },
    )
    rto: int = field(
        default=4,
        metadata={"doc": "recovery: rounds a sender waits for an acknowledgement before resending"},
    )
    retries: int = field(
        default=40,
        metadata={
            "doc": "recovery=retransmit: resends of an unacknowledged message before its "
            "receiver is declared failed"
        },
    )
    repeats: int = field(
        default=3,
        metadata={"doc": "recovery: rounds in which each broadcast (open, recall) is repeated"},
    )
    transport: Literal["auto", "custody", "end-to-end"] = field(
        default="auto",
        metadata={
            "doc": "recovery=retransmit: how unicasts travel. 'custody' relays them hop by hop, "
            "each hop acknowledged and resent up to hop_retries times (custody transfer); "
            "'end-to-end' sends them over the route and only the receiver acknowledges; "
            "'auto' (default) is custody on a multi-hop network, end-to-end on the complete one "
            "(one hop: the two are the same there, less the hop acknowledgement)"
        },
    )
    hop_retries: int = field(
        default=3,
        metadata={
            "doc": "transport=custody: resends per radio hop before the hop gives the message "
            "up (3: IEEE 802.15.4's macMaxFrameRetries)"
        },
    )

    def __post_init__(self) -> None:
        for name in ("rto", "repeats"):
            if getattr(self, name) < 1:
                raise InvalidParameterError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.retries < 0:
            raise InvalidParameterError(f"retries must be >= 0, got {self.retries}")
        if self.hop_retries < 0:
            raise InvalidParameterError(f"hop_retries must be >= 0, got {self.hop_retries}")
        if self.select_nodes < 1:
            raise InvalidParameterError(f"select_nodes must be >= 1, got {self.select_nodes}")
        if not self.select_time > 0:
            raise InvalidParameterError(f"select_time must be > 0, got {self.select_time}")
        floor = _SETUP_ROUNDS + _FINISH_ROUNDS
        if self.max_rounds < floor:
            raise InvalidParameterError(f"max_rounds must be >= {floor}, got {self.max_rounds}")


class _ServiceFlowRun(RunState[ServiceFlowParams]):
    """The state of every agent of one run, one set of arrays per agent kind.

    Robot arrays (``r_``) are indexed by robot, task arrays (``t_``) by task, service arrays
    (``s_``) by service; the service agents' registries (``s_member``, ``s_caps``) are indexed by
    robot, but entry ``i`` is only ever read or written by the service that holds robot ``i``'s
    registration. The demand records the service agents hold (``s_rec_*``, one per task asking a
    service) are indexed by record; record ``q`` belongs to service ``s_rec_svc[q]``.
    """

    def __init__(
        self,
        problem: Problem,
        params: ServiceFlowParams,
        *,
        engine: Engine,
        rng: np.random.Generator,
    ) -> None:
        super().__init__(problem, params, engine=engine, rng=rng)
        n, m, S = problem.n_robots, problem.n_tasks, problem.service_types
        self.n, self.m, self.S = n, m, S
        self.words = max(1, math.ceil(S / MASK_BITS))
        self.ft = params.recovery != "none"
        self.mt = message_types(self.words, reliable=self.ft)
        self.codes = {t.name: c for c, t in enumerate(self.mt.values())}
        self.by_code = list(self.mt.values())
        self.retries = params.retries if params.recovery == "retransmit" else 0
        # the reliable layer (recovery != none): logical messages of the current step
        self.step = 0
        self._out: list[tuple[MessageType, dict[str, Any]]] = []
        self._bout: list[tuple[MessageType, NDArray[np.int64], dict[str, Any]]] = []
        self.gave_up: dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}
        self.resent = 0
        self.deadline = params.max_rounds  # no step of the reliable layer runs past it
        self.rtt = 0  # the longest round trip timed so far (rounds)
        self.ss_heard = np.zeros((S, S), dtype=bool)  # [s, p]: s heard p in the last step
        self.full_status = False  # the last status exchange came from every service
        self.restarts = 0
        self.placed = np.zeros(0, dtype=_I64)  # the service agents' hosts at deployment
        self.repaired = 0
        self.r_heard_own = np.zeros((n, S), dtype=_I64)  # per robot: the open demands it heard
        self.s_conf = np.full(n, UNASSIGNED, dtype=_I64)  # robot -> task its service confirmed
        self.declared_failed = np.zeros(n, dtype=bool)  # robots some service found silent
        self.complete_net = engine.topology.complete
        custody = params.transport == "custody" or (
            params.transport == "auto" and not self.complete_net
        )
        # unicasts of the reliable layer: relayed with custody transfer, or end to end
        self.hop_retries = (
            params.hop_retries if custody and params.recovery == "retransmit" else None
        )
        # robots: own services (local knowledge), what they hear and what they are told
        self.r_caps = np.asarray(problem.capability)
        self.r_heard = np.zeros(S, dtype=_I64)  # open broadcasts: identical at every robot
        self.r_service = np.full(n, UNASSIGNED, dtype=_I64)
        self.r_task = np.full(n, UNASSIGNED, dtype=_I64)
        # task agents: own requirements and utility (local knowledge), state
        self.t_req = np.asarray(problem.requirements)
        self.t_util = np.asarray(problem.utilities, dtype=float)
        self.t_dropped = np.zeros(m, dtype=bool)
        self.t_got = np.zeros((m, S), dtype=_I64)
        self.t_roster = np.full(n, UNASSIGNED, dtype=_I64)  # robot -> task whose roster has it
        # service agents: demand records received (one per task asking), heights, registries
        self.s_rec_task = np.zeros(0, dtype=_I64)
        self.s_rec_svc = np.zeros(0, dtype=_I64)
        self.s_rec_count = np.zeros(0, dtype=_I64)
        self.s_rec_live = np.zeros(0, dtype=bool)
        self.s_rec_util = np.zeros(0)  # utilities learnt from bids (NaN: not asked yet)
        self.s_rec_dropped_here = np.zeros(0, dtype=bool)  # this service dropped the task itself
        self.s_tried = np.zeros(m, dtype=bool)  # tasks tried again (same at every service)
        self.s_rec_index = np.full((S, m), -1, dtype=_I64)  # service s's record of task j
        self.s_demand = np.zeros(S, dtype=_I64)
        self.s_height = np.zeros(S, dtype=_I64)
        self.s_view_h = np.zeros((S, S), dtype=_I64)  # row s: the heights s has heard
        self.s_view_x = np.zeros((S, S), dtype=_I64)  # row s: the excesses s heard this round
        self.s_member = np.full(n, -1, dtype=_I64)
        self.s_spare = np.full(n, -1, dtype=_I64)  # drop=exact: robot -> service holding it spare
        self.s_caps = np.zeros((n, S), dtype=bool)
        self.s_excess = np.zeros(S, dtype=_I64)  # own excess, as of the last relabel round
        self.relabels = 0
        self.pushed = 0
        self.released = 0
        self.dropped = 0
        self.drop_phases = 0
        self.readmitted = 0
        self.attempts = 0
        self.exact = params.drop == "exact"
        self.greedy_phases = 0  # drop phases by the greedy rules (readmission follows them)
        self.selections = 0  # drop=exact: selections made by the leader
        self.selections_unproven = 0  # ... of which the integer program did not prove optimal
        self.stale = False  # drop=exact: the last selection changed nothing (greedy next)

    # ------------------------------------------------------------------ the reliable layer
    def _send(
        self,
        mt: MessageType,
        src: Any,
        dst: Any,
        *,
        fields: Mapping[str, Any] | None = None,
        items: Mapping[str, Any] | None = None,
        counts: Any = None,
    ) -> None:
        """Post unicasts: straight to the engine (recovery=none), else as logical messages of
        the current step, sent reliably by :meth:`_deliver`."""
        if not self.ft:
            self.engine.send(mt, src, dst, fields=fields, items=items, counts=counts)
            return
        src_a, dst_a = np.broadcast_arrays(np.asarray(src, dtype=_I64), np.asarray(dst, _I64))
        src_a, dst_a = src_a.reshape(-1).copy(), dst_a.reshape(-1).copy()
        k = len(src_a)
        if not k:
            return
        f = {
            name: np.array(np.broadcast_to(np.asarray(v), (k,)))
            for name, v in (fields or {}).items()
        }
        rec: dict[str, Any] = {"src": src_a, "dst": dst_a, "fields": f}
        if items is not None:
            cnt = np.broadcast_to(np.asarray(counts, dtype=_I64), (k,)).copy()
            rec["items"] = {name: np.asarray(v).reshape(-1) for name, v in items.items()}
            rec["counts"] = cnt
        self._out.append((mt, rec))

    def _bcast(self, mt: MessageType, src: Any, *, fields: Mapping[str, Any]) -> None:
        """Post ``all`` broadcasts (repeated ``repeats`` times under recovery)."""
        if not self.ft:
            self.engine.broadcast(mt, src, scope="all", fields=fields)
            return
        src_a = np.asarray(src, dtype=_I64).reshape(-1)
        if len(src_a):
            self._bout.append((mt, src_a, {k: np.asarray(v) for k, v in fields.items()}))

    def _deliver(self) -> Inbox:
        """End the step: one round on the lossless protocol; under recovery, rounds until
        every unicast of the step is acknowledged or its sender gave up (``gave_up``: the
        unacknowledged ones, by type), each broadcast repeated ``repeats`` times. Receivers
        acknowledge every copy and keep the first (duplicates and late copies of older steps,
        recognised by their step number, are harmless); the inbox holds the first copies."""
        eng = self.engine
        if not self.ft:
            return eng.deliver()
        self.step += 1
        step, retries = self.step, self.retries
        rto = max(self.params.rto, self.rtt + 1)  # adaptive: never below the slowest answer
        outs, bouts = self._out, self._bout
        self._out, self._bout = [], []
        state: list[dict[str, Any]] = []
        for mt, rec in outs:
            k = len(rec["src"])
            state.append(
                {
                    "acked": np.zeros(k, dtype=bool),
                    "att": np.zeros(k, dtype=_I64),
                    "due": np.full(k, eng.round, dtype=_I64),
                    "sent": np.zeros(k, dtype=_I64),
                    "code": self.codes[mt.name],
                }
            )
        got: dict[str, list[Batch]] = {}
        seen: dict[str, NDArray[np.int64]] = {}
        self.ss_heard[:] = False
        # open broadcasts go once (a robot that hears none still joins, or keeps its state);
        # recalls are repeated: a robot that misses every copy stays out of the flow
        reps = 1 if bouts and bouts[0][0] is self.mt["open"] else self.params.repeats
        last_b = next_b = 0
        sizes = eng.sizes
        sent_b = 0
        while True:
            now = eng.round
            if now >= self.deadline:  # the round cap: whatever is unacknowledged is given up
                break
            for (mt, rec), st in zip(outs, state, strict=True):
                go = ~st["acked"] & (st["att"] <= retries) & (st["due"] <= now)
                if not go.any():
                    continue
                self.resent += int((go & (st["att"] > 0)).sum())
                st["att"][go] += 1
                st["due"][go] = now + rto
                st["sent"][go] = now
                f = {k: v[go] for k, v in rec["fields"].items()}
                f["step"] = np.full(int(go.sum()), step, dtype=_I64)
                if "items" in rec:
                    per = np.repeat(go, rec["counts"])
                    eng.send(
                        mt,
                        rec["src"][go],
                        rec["dst"][go],
                        fields=f,
                        items={k: v[per] for k, v in rec["items"].items()},
                        counts=rec["counts"][go],
                        hop_retries=self.hop_retries,
                    )
                else:
                    eng.send(
                        mt, rec["src"][go], rec["dst"][go], fields=f, hop_retries=self.hop_retries
                    )
            if sent_b < reps and now >= next_b:  # repeats spaced by the timeout: a loss
                # burst at the sender's radio does not swallow them all
                for mt, src, f in bouts:
                    eng.broadcast(
                        mt, src, scope="all", fields={**f, "step": np.full(len(src), step)}
                    )
                sent_b += 1
                next_b = now + rto
                last_b = now
            inbox = eng.deliver()
            for name, b in inbox.batches.items():
                if not len(b):
                    continue
                b = b.select(b.fields["step"] == step)
                if not len(b):
                    continue
                mt = b.type
                if mt.sender is _S and mt.receiver is _S:
                    self.ss_heard[b.dst, b.src] = True
                if name.startswith("sf-ack-"):
                    for (omt, rec), st in zip(outs, state, strict=True):
                        mine = b.fields["code"] == st["code"]
                        if not mine.any() or omt.sender is not mt.receiver:
                            continue
                        keys = rec["src"] * sizes[omt.receiver] + rec["dst"]
                        akeys = b.dst[mine] * sizes[omt.receiver] + b.src[mine]
                        new = np.isin(keys, akeys) & ~st["acked"]
                        first = new & (st["att"] == 1)  # Karn: time only unrepeated sends
                        if first.any():
                            self.rtt = max(self.rtt, int(eng.round - st["sent"][first].min()))
                        st["acked"] |= new
                    continue
                if b.scope == "unicast":
                    ack = self.mt[_ack_name(mt.receiver, mt.sender)]
                    eng.send(
                        ack,
                        b.dst,
                        b.src,
                        fields={"step": step, "code": self.codes[name]},
                        hop_retries=self.hop_retries,
                    )
                    keys = b.src * sizes[mt.receiver] + b.dst
                    _, first = np.unique(keys, return_index=True)
                    fresh = np.zeros(len(b), dtype=bool)
                    fresh[first] = True
                    old = seen.get(name)
                    if old is not None:
                        fresh &= ~np.isin(keys, old)
                    seen[name] = keys[fresh] if old is None else np.concatenate([old, keys[fresh]])
                    b = b.select(fresh)
                    if not len(b):
                        continue
                got.setdefault(name, []).append(b)
            # a broadcast step lasts until delayed copies of its last repeat are in: a one-way
            # delay is at most the longest round trip timed less one round (the answer's)
            done = not bouts or (sent_b >= reps and eng.round > last_b + max(self.rtt - 1, 0))
            for st in state:
                done = done and bool(
                    (st["acked"] | ((st["att"] > retries) & (st["due"] <= eng.round))).all()
                )
            if done:
                break
        self.gave_up = {}
        for (mt, rec), st in zip(outs, state, strict=True):
            lost = ~st["acked"]
            if lost.any():
                prev = self.gave_up.get(mt.name)
                pair = (rec["src"][lost], rec["dst"][lost])
                self.gave_up[mt.name] = (
                    pair
                    if prev is None
                    else (np.concatenate([prev[0], pair[0]]), np.concatenate([prev[1], pair[1]]))
                )
        return Inbox(
            eng.round,
            {name: concat_batches(parts) for name, parts in got.items()},
            eng.topology,
            eng.sizes,
        )

    def _unacked(self, mt: MessageType) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """``(src, dst)`` of the messages of ``mt`` in the last step that were never
        acknowledged (their receivers are presumed failed)."""
        e = np.zeros(0, dtype=_I64)
        return self.gave_up.get(mt.name, (e, e))

    # ------------------------------------------------------------------ helpers
    def _to_peers(
        self, st: MessageType, senders: NDArray[np.int64], f: Mapping[str, NDArray[Any]]
    ) -> None:
        """Every sender tells every other service agent."""
        if not len(senders):
            return
        if self.complete_net and not self.ft:  # one transmission reaches every service
            self.engine.broadcast(st, senders, scope="all", fields=f)
        else:  # flooding would cost n transmissions: unicast to the S - 1 peers instead
            peers = np.arange(self.S, dtype=_I64)
            src = np.repeat(senders, self.S)
            dst = np.tile(peers, len(senders))
            keep = src != dst
            self._send(
                st,
                src[keep],
                dst[keep],
                fields={k: np.repeat(v, self.S)[keep] for k, v in f.items()},
            )

    def _members(self) -> NDArray[np.int64]:
        held = self.s_member >= 0
        return np.bincount(self.s_member[held], minlength=self.S).astype(_I64)

    def _residual(self) -> NDArray[np.int64]:
        """``cnt[u, v]``: robots registered with ``u`` that also offer ``v`` (each row is one
        service's own count over its own registry)."""
        S = self.S
        held = np.flatnonzero(self.s_member >= 0)
        u = self.s_member[held]
        caps = self.s_caps[held]
        if S <= 64:  # one counting pass per service: no (robots x services) index arrays
            cnt = np.empty((S, S), dtype=_I64)
            for v in range(S):
                cnt[:, v] = np.bincount(u[caps[:, v]], minlength=S)
        else:
            r, c = np.nonzero(caps)
            cnt = np.bincount(u[r] * S + c, minlength=S * S).reshape(S, S).astype(_I64)
        np.fill_diagonal(cnt, 0)
        return cnt

    # ------------------------------------------------------------------ phases
    def _setup(self) -> None:
        eng, mt, S = self.engine, self.mt, self.S
        # round 0 -- each task agent, from its own requirements: one demand per service needed
        with eng.compute(_T, work=(self.t_req > 0).sum(1)):
            tj, ts = np.nonzero(self.t_req)
        f: dict[str, Any] = {"count": self.t_req[tj, ts]}
        if self.ft:  # recovery: the utility travels with the demand (no shortage/bid steps)
            f["utility"] = self.t_util[tj]
        self._send(mt["demand"], tj, ts, fields=f)
        b = self._deliver().get(mt["demand"])
        # round 1 -- each service agent sums the counts it received and broadcasts D_s
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            self.s_rec_task, self.s_rec_svc = b.src.astype(_I64), b.dst.astype(_I64)
            self.s_rec_count = b.fields["count"].astype(_I64)
            self.s_rec_live = np.ones(len(b), dtype=bool)
            self.s_rec_util = (
                b.fields["utility"].astype(float) if self.ft else np.full(len(b), np.nan)
            )
            self.s_rec_dropped_here = np.zeros(len(b), dtype=bool)
            self.s_rec_index[self.s_rec_svc, self.s_rec_task] = np.arange(len(b), dtype=_I64)
            self.s_demand = np.bincount(
                self.s_rec_svc, weights=self.s_rec_count, minlength=S
            ).astype(_I64)
            open_s = np.flatnonzero(self.s_demand > 0)
        self._bcast(mt["open"], open_s, fields={"demand": self.s_demand[open_s]})
        b = self._deliver().get(mt["open"])
        # round 2 -- each robot draws one of its own services among those in demand, from what
        # it heard, and registers there with its service set
        with eng.compute(_R):
            if self.ft:  # each robot from what it heard itself; one that heard no open
                # broadcast (all its copies lost) draws among all its services in the first
                # epoch (a service without demand releases it), and keeps its state in a later
                # one (it does not know that a new epoch began)
                msg, recv = b.heard()
                heard_r = np.zeros((self.n, S), dtype=_I64)
                heard_r[recv, b.src[msg]] = b.fields["demand"][msg]
                told = heard_r.any(axis=1)
                self.r_heard_own[told] = heard_r[told]
                self.r_service[told] = UNASSIGNED
                self.r_task[told] = UNASSIGNED
                src = heard_r if self.params.initial == "demand" else (heard_r > 0)
                weight = (self.r_caps * src).astype(float)
                # no open heard at all (first epoch), or none for its own services (their
                # broadcasts lost, or no demand): it registers with one of its own services
                # anyway; a service without demand passes it on or keeps it spare
                none_own = told & (weight.sum(axis=1) == 0)
                fallback = (~told & (self.restarts == 0)) | none_own
                weight[fallback] = self.r_caps[fallback]
                weight[~told & ~fallback] = 0.0
            else:
                self.r_heard[b.src] = b.fields["demand"]
                weight = self.r_caps * (
                    self.r_heard if self.params.initial == "demand" else (self.r_heard > 0)
                ).astype(float)
            choice = weighted_choice(self.rng, weight)
            joins = np.flatnonzero(choice >= 0)
            choice = choice[joins]
            self.r_service[joins] = choice
        self._send(mt["join"], joins, choice, fields=_encode(self.r_caps[joins], self.words))
        inbox = self._deliver()
        self._joins_unacked()
        b = inbox.get(mt["join"])
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            self.s_member[b.src] = b.dst
            self.s_caps[b.src] = _decode(b.fields, S, self.words)

    def _absorb(self, inbox: Inbox) -> None:
        """Services take in handovers, withdrawals and re-registrations delivered at the end of
        the last round."""
        mt, S = self.mt, self.S
        h = inbox.get(mt["handover"])
        w = inbox.get(mt["withdraw"])
        j = inbox.get(mt["join"])
        with self.engine.compute(_S, work=np.bincount(h.dst[h.item_message()], minlength=S)):
            if len(j):  # recalled robots registering again
                self.s_member[j.src] = j.dst
                self.s_caps[j.src] = _decode(j.fields, S, self.words)
            if len(h):
                robots = np.asarray(h.items["robot"], dtype=_I64)
                self.s_member[robots] = h.dst[h.item_message()]
                self.s_caps[robots] = _decode(dict(h.items), S, self.words)
            if len(w):
                rec = self.s_rec_index[w.dst, w.src]
                rec = rec[(rec >= 0) & self.s_rec_live[rec]]
                self.s_rec_live[rec] = False
                np.subtract.at(self.s_demand, self.s_rec_svc[rec], self.s_rec_count[rec])

    def _relabel_round(self, full: bool = False) -> None:
        """Every active service (more registrations than demand) without an admissible edge
        relabels; one that can reach no short service releases its excess; statuses go out
        (``full``, recovery only: from every service, a heartbeat)."""
        eng, S = self.engine, self.S
        with eng.compute(_S, work=self._members() + 1):
            members = self._members()
            excess = members - self.s_demand
            cnt = self._residual()
            active = excess > 0
            adm = (cnt > 0) & (self.s_view_h == (self.s_height[:, None] - 1))
            stuck = active & ~adm.any(axis=1)
            reach = np.where(cnt > 0, self.s_view_h, np.iinfo(_I64).max // 2).min(axis=1)
            new_h = np.where(stuck, np.minimum(reach + 1, S), self.s_height)
            new_h = np.where(active & (self.s_height >= S), S, new_h)
            if (
                self.ft and S > 1
            ):  # gap rule: no service at some height k < h_u cuts u off every sink
                present = np.zeros((S, S + 2), dtype=bool)
                present[np.arange(S)[:, None], np.minimum(self.s_view_h, S + 1)] = True
                present[np.arange(S), np.minimum(new_h, S + 1)] = True
                gaps = ~present[:, 1:S]
                first_gap = np.where(gaps.any(axis=1), gaps.argmax(axis=1) + 1, S)
                new_h = np.where(active & (new_h > first_gap), S, new_h)
            changed = new_h != self.s_height
            self.relabels += int(changed.sum())
            self.s_height = new_h
            dead = np.flatnonzero(active & (new_h >= S))
            rel: list[NDArray[np.int64]] = []
            for u in dead:  # no residual path to any short service: these robots are surplus
                mem = np.flatnonzero(self.s_member == u)
                out = self.rng.permutation(mem)[: int(excess[u])]
                self.s_member[out] = -1
                excess[u] = 0
                if self.exact:  # kept aside, not released: the leader's census counts them,
                    self.s_spare[out] = u  # and another selection may need them
                    continue
                rel.append(out)
            senders = (
                np.arange(S, dtype=_I64)  # a heartbeat: silence reveals a failed service
                if full
                else np.flatnonzero((excess != 0) | changed)
            )
            self.full_status = full
            self.s_excess = excess
        if rel:
            robots = np.concatenate(rel)
            src = np.repeat(dead, [len(r) for r in rel])
            self.released += len(robots)
            self._send(self.mt["release"], src, robots)
        self._to_peers(
            self.mt["status"],
            senders,
            {"height": self.s_height[senders], "excess": excess[senders]},
        )
        inbox = self._deliver()
        self._hear_status(inbox)
        rb = inbox.get(self.mt["release"])
        with eng.compute(_R):
            self.r_service[rb.dst] = UNASSIGNED

    def _hear_status(self, inbox: Inbox) -> None:
        b = inbox.get(self.mt["status"])
        with self.engine.compute(_S):
            self.s_view_x[:] = 0
            if len(b):
                msg, recv = b.heard()
                self.s_view_h[recv, b.src[msg]] = b.fields["height"][msg]
                self.s_view_x[recv, b.src[msg]] = b.fields["excess"][msg]
            own = np.arange(self.S)
            self.s_view_h[own, own] = self.s_height
            self.s_view_x[own, own] = self.s_excess

    def _mode(self) -> str:
        """What every service concludes from the statuses it heard (all hear the same)."""
        pos = (self.s_view_x > 0).any(axis=1)
        neg = (self.s_view_x < 0).any(axis=1)
        modes = np.where(pos, 2, np.where(neg, 1, 0))
        if self.ft and modes.min() != modes.max():
            # only a failed (not yet detected) service can disagree: it hears nothing, so its
            # view is stale; the sim follows the view most services hold (the live ones agree,
            # every status having been acknowledged)
            votes = np.bincount(modes, minlength=3)
            return ("assign", "drop", "push")[int(np.flatnonzero(votes == votes.max())[-1])]
        if modes.min() != modes.max():
            raise RuntimeError("service agents disagree on the phase: statuses were lost")
        return ("assign", "drop", "push")[int(modes[0])]

    def _push_round(self) -> Inbox:
        """Every active service pushes registrations to admissible services, most short first."""
        eng, S = self.engine, self.S
        excess = self._members() - self.s_demand
        with eng.compute(_S, work=np.maximum(excess, 0) + 1):
            cnt = self._residual()
            src_l, dst_l, rob_l = [], [], []
            for u in np.flatnonzero((excess > 0) & (self.s_height < S)):
                hu = self.s_height[u]
                targets = np.flatnonzero((cnt[u] > 0) & (self.s_view_h[u] == hu - 1))
                if not len(targets):
                    continue
                targets = targets[np.argsort(self.s_view_x[u, targets], kind="stable")]
                mem = self.rng.permutation(np.flatnonzero(self.s_member == u))
                taken = np.zeros(len(mem), dtype=bool)
                left = int(excess[u])
                for v in targets:
                    pick = np.flatnonzero(self.s_caps[mem, v] & ~taken)[:left]
                    if not len(pick):
                        continue
                    taken[pick] = True
                    left -= len(pick)
                    src_l.append(int(u))
                    dst_l.append(int(v))
                    rob_l.append(mem[pick])
                    if left == 0:
                        break
            if rob_l:
                robots = np.concatenate(rob_l)
                self.s_member[robots] = -1
                self.pushed += len(robots)
        if rob_l:
            items = {"robot": robots, **_encode(self.s_caps[robots], self.words)}
            self._send(
                self.mt["handover"], src_l, dst_l, items=items, counts=[len(r) for r in rob_l]
            )
        return self._deliver()

    def _drop_phase(self) -> Inbox:
        """Short services learn their tasks' utilities (asked once) and drop tasks: the single
        cheapest per missing slot over all short services (``drop=cheapest``), or at every
        short service the cheapest ones covering its shortage (``drop=cover``)."""
        eng, mt, S = self.engine, self.mt, self.S
        self.drop_phases += 1
        self.greedy_phases += 1
        rule = "cheapest" if self.exact else self.params.drop  # exact falls back to cheapest
        short = self.s_demand - self._members()
        with eng.compute(_S):
            rec = np.flatnonzero(
                self.s_rec_live & (short[self.s_rec_svc] > 0) & np.isnan(self.s_rec_util)
            )
        self._send(mt["shortage"], self.s_rec_svc[rec], self.s_rec_task[rec])
        b = self._deliver().get(mt["shortage"])
        with eng.compute(_T):  # each asked task answers with its own utility
            util = self.t_util[b.dst]
        self._send(mt["bid"], b.dst, b.src, fields={"utility": util})
        b = self._deliver().get(mt["bid"])
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            self.s_rec_util[self.s_rec_index[b.dst, b.src]] = b.fields["utility"]
            cand_s, cand_t, cand_x, drop_src, drop_dst = [], [], [], [], []
            for s in np.flatnonzero(short > 0):
                recs = np.flatnonzero(self.s_rec_live & (self.s_rec_svc == s))
                score = self.s_rec_util[recs] / self.s_rec_count[recs]
                order = np.lexsort((self.s_rec_task[recs], score))
                if rule == "cheapest":
                    cand_s.append(s)
                    cand_t.append(self.s_rec_task[recs[order[0]]])
                    cand_x.append(score[order[0]])
                    continue
                cum = np.cumsum(self.s_rec_count[recs][order])
                chosen = recs[order[: int(np.searchsorted(cum, short[s])) + 1]]
                drop_src.append(np.full(len(chosen), s, dtype=_I64))
                drop_dst.append(self.s_rec_task[chosen])
        if rule == "cheapest":
            src = np.asarray(cand_s, dtype=_I64)
            f = {"task": np.asarray(cand_t, dtype=_I64), "score": np.asarray(cand_x)}
            self._to_peers(mt["candidate"], src, f)
            b = self._deliver().get(mt["candidate"])
            with eng.compute(_S):  # every service hears every candidate (and knows its own)
                tasks = np.concatenate([b.fields["task"], f["task"]])
                scores = np.concatenate([b.fields["score"], f["score"]])
                best = np.lexsort((tasks, scores))[0]
                worst_task = tasks[best]
                mine = src[f["task"] == worst_task]
                drop_src, drop_dst = [mine], [np.full(len(mine), worst_task, dtype=_I64)]
        dsrc = np.concatenate(drop_src) if drop_src else np.zeros(0, dtype=_I64)
        ddst = np.concatenate(drop_dst) if drop_dst else np.zeros(0, dtype=_I64)
        with eng.compute(_S):
            recs = self.s_rec_index[dsrc, ddst]
            self.s_rec_live[recs] = False
            self.s_rec_dropped_here[recs] = True
            if self.ft:  # dropped anew (after a repair): worth trying again
                self.s_tried[ddst] = False
            np.subtract.at(self.s_demand, dsrc, self.s_rec_count[recs])
        self._send(mt["drop"], dsrc, ddst)
        b = self._deliver().get(mt["drop"])
        with eng.compute(_T):  # a dropped task tells its other services to forget it
            new = np.unique(b.dst[~self.t_dropped[b.dst]])
            self.t_dropped[new] = True
            self.dropped += len(new)
            need = self.t_req[new] > 0
            told = np.zeros((self.m, S), dtype=bool)
            told[b.dst, b.src] = True
            need &= ~told[new]
            wj, ws = np.nonzero(need)
        self._send(mt["withdraw"], new[wj], ws)
        return self._deliver()

    def _unspare(self) -> None:
        """drop=exact: the services take their spare robots back into the flow (a new flow
        problem starts at heights 0, valid only with every robot in the network)."""
        spare = np.flatnonzero(self.s_spare >= 0)
        self.s_member[spare] = self.s_spare[spare]
        self.s_spare[spare] = -1

    def _select_phase(self) -> Inbox:
        """``drop=exact``: the leader service (service 0) chooses the tasks to staff.

        Every other service sends it its demand records (task, count, utility, live) and the
        robots it holds (registered or spare) counted by service set. The leader solves the
        selection exactly (:func:`coalform.optimum.selection_program`: the best set of tasks
        these robots can staff at once), tells every service which tasks are left out, and
        tells each task whose status changed (``drop`` or ``readmit``). Every service then
        starts a new flow problem: demand of the live tasks, heights 0, spares back in. The
        selection is feasible for the robots counted, so the flow saturates it.

        Recovery=none asks the utilities first (``shortage`` / ``bid``, once per record);
        under recovery they travel with the demands. A selection that changes nothing (a
        census that missed robots the flow cannot reach) marks the selection ``stale``: the
        next drop phase uses the greedy rule instead, so the run always makes progress.
        """
        from coalform.optimum.selection import selection_program

        eng, mt, S, m = self.engine, self.mt, self.S, self.m
        lead = 0
        self.drop_phases += 1
        self.selections += 1
        if not self.ft:  # the leader needs every task's utility: ask those not asked yet
            with eng.compute(_S):
                rec = np.flatnonzero(np.isnan(self.s_rec_util))
            self._send(mt["shortage"], self.s_rec_svc[rec], self.s_rec_task[rec])
            b = self._deliver().get(mt["shortage"])
            with eng.compute(_T):
                util = self.t_util[b.dst]
            self._send(mt["bid"], b.dst, b.src, fields={"utility": util})
            b = self._deliver().get(mt["bid"])
            with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
                self.s_rec_util[self.s_rec_index[b.dst, b.src]] = b.fields["utility"]
        # the census: each service its demand records and its robots by service set
        with eng.compute(_S, work=np.bincount(self.s_rec_svc, minlength=S) + 1):
            order = np.argsort(self.s_rec_svc, kind="stable")
            order = order[self.s_rec_svc[order] != lead]
            rsvc = self.s_rec_svc[order]
            held = np.flatnonzero((self.s_member >= 0) | (self.s_spare >= 0))
            holder = np.where(self.s_member[held] >= 0, self.s_member[held], self.s_spare[held])
            masks = _encode(self.s_caps[held], self.words)
            key = np.stack([holder] + [masks[f"mask{w}"] for w in range(self.words)], axis=1)
            groups, per = np.unique(key, axis=0, return_counts=True)
            away = groups[:, 0] != lead
        senders, rec_counts = np.unique(rsvc, return_counts=True)
        self._send(
            mt["census"],
            senders,
            lead,
            items={
                "task": self.s_rec_task[order],
                "count": self.s_rec_count[order],
                "utility": self.s_rec_util[order],
                "live": self.s_rec_live[order],
            },
            counts=rec_counts,
        )
        rob_src, rob_counts = np.unique(groups[away, 0], return_counts=True)
        self._send(
            mt["census-robots"],
            rob_src,
            lead,
            items={
                **{f"mask{w}": groups[away, 1 + w] for w in range(self.words)},
                "count": per[away],
            },
            counts=rob_counts,
        )
        inbox = self._deliver()
        c, r = inbox.get(mt["census"]), inbox.get(mt["census-robots"])
        work = np.zeros(S)
        work[lead] = 1.0
        with eng.compute(_S, work=work):  # the leader alone: its own records and the census
            mine = self.s_rec_svc == lead
            c_svc = c.src[c.item_message()] if len(c) else np.zeros(0, dtype=_I64)
            tasks = np.concatenate([np.asarray(c.items["task"], _I64), self.s_rec_task[mine]])
            svcs = np.concatenate([c_svc.astype(_I64), np.full(int(mine.sum()), lead, _I64)])
            counts = np.concatenate([np.asarray(c.items["count"], _I64), self.s_rec_count[mine]])
            utils = np.concatenate([np.asarray(c.items["utility"], float), self.s_rec_util[mine]])
            live = np.concatenate([np.asarray(c.items["live"], bool), self.s_rec_live[mine]])
            req = np.zeros((m, S), dtype=_I64)
            req[tasks, svcs] = counts
            util = np.zeros(m)
            util[tasks] = utils
            was_live = np.zeros(m, dtype=bool)
            was_live[tasks] = True
            was_live[tasks[~live]] = False
            own = groups[~away]
            words = range(self.words)
            heard = {f"mask{w}": np.asarray(r.items[f"mask{w}"], _I64) for w in words}
            kept = {f"mask{w}": own[:, 1 + w] for w in words}
            caps = np.concatenate([_decode(heard, S, self.words), _decode(kept, S, self.words)])
            cnt = np.concatenate([np.asarray(r.items["count"], _I64), per[~away].astype(_I64)])
            types, inv = np.unique(caps, axis=0, return_inverse=True)
            tcount = np.bincount(inv.reshape(-1), weights=cnt, minlength=len(types)).astype(_I64)
            cand = np.flatnonzero(req.any(axis=1))
            keep, _, solved, _ = selection_program(
                types.astype(bool),
                tcount,
                req[cand],
                util[cand],
                time_limit=self.params.select_time,
                node_limit=self.params.select_nodes,
            )
            self.selections_unproven += int(not solved)
            # nothing found in the budget, or a selection that changes nothing: the next drop
            # phase uses the greedy rule
            self.stale = keep is None or bool(np.array_equal(keep, was_live[cand]))
        if keep is None or self.stale:
            return Inbox(eng.round, {})
        out_tasks = cand[~keep]
        to_drop = cand[~keep & was_live[cand]]
        to_readmit = cand[keep & ~was_live[cand]]
        peers = np.setdiff1d(np.arange(S, dtype=_I64), [lead])
        self._send(
            mt["select"],
            lead,
            peers,
            items={"task": np.tile(out_tasks, len(peers))},
            counts=np.full(len(peers), len(out_tasks)),
        )
        self._send(mt["drop"], lead, to_drop)
        self._send(mt["readmit"], lead, to_readmit)
        inbox = self._deliver()
        b = inbox.get(mt["select"])
        with eng.compute(_S):  # every service that heard the selection applies it
            out = np.zeros((S, m), dtype=bool)
            if len(b):
                out[b.dst[b.item_message()], np.asarray(b.items["task"], _I64)] = True
            out[lead, out_tasks] = True
            told = np.zeros(S, dtype=bool)
            told[b.dst] = True
            told[lead] = True
            recs = np.flatnonzero(told[self.s_rec_svc])
            self.s_rec_live[recs] = ~out[self.s_rec_svc[recs], self.s_rec_task[recs]]
            self.s_rec_dropped_here[recs] = False
            live_w = np.where(self.s_rec_live, self.s_rec_count, 0)
            demand = np.bincount(self.s_rec_svc, weights=live_w, minlength=S).astype(_I64)
            self.s_demand = np.where(told, demand, self.s_demand)
            self.s_height[told] = 0
            self.s_view_h[told] = 0
            self._unspare()
        d, a = inbox.get(mt["drop"]), inbox.get(mt["readmit"])
        with eng.compute(_T):
            fresh = d.dst[~self.t_dropped[d.dst]]
            self.dropped += len(np.unique(fresh))
            self.t_dropped[d.dst] = True
            self.readmitted += int((self.t_dropped[a.dst]).sum())
            self.t_dropped[a.dst] = False
        return Inbox(eng.round, {})

    def _readmit_phase(self) -> tuple[int, Inbox]:
        """Try one dropped task again (the one of highest utility not tried yet): its services
        take its demand back, reset their heights, and recall every idle robot that offers a
        service in demand to register again (so that heights 0 are a valid labelling).

        Returns the task being tried (``-1`` when no dropped task is left to try) and the inbox
        holding the recalled robots' registrations.
        """
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S):  # each service proposes the best task it dropped itself
            open_ = self.s_rec_dropped_here & ~self.s_rec_live & ~self.s_tried[self.s_rec_task]
            src, tasks, utils = [], [], []
            for s in np.flatnonzero(np.bincount(self.s_rec_svc[open_], minlength=S)):
                recs = np.flatnonzero(open_ & (self.s_rec_svc == s))
                best = recs[np.lexsort((self.s_rec_task[recs], -self.s_rec_util[recs]))[0]]
                src.append(s)
                tasks.append(self.s_rec_task[best])
                utils.append(self.s_rec_util[best])
            f = {"task": np.asarray(tasks, dtype=_I64), "score": np.asarray(utils, dtype=float)}
            src_a = np.asarray(src, dtype=_I64)
        self._to_peers(mt["candidate"], src_a, f)
        inbox = self._deliver()
        b = inbox.get(mt["candidate"])
        with eng.compute(_S):  # every service hears every proposal and knows its own
            all_t = np.concatenate([b.fields["task"], f["task"]])
            all_u = np.concatenate([b.fields["score"], f["score"]])
            if not len(all_t):
                return -1, inbox
            chosen = int(all_t[np.lexsort((all_t, -all_u))[0]])
            self.s_tried[chosen] = True
            self.attempts += 1
            mine = src_a[f["task"] == chosen]
            recs = self.s_rec_index[mine, chosen]
            self.s_rec_live[recs] = True
            self.s_rec_dropped_here[recs] = False
            np.add.at(self.s_demand, mine, self.s_rec_count[recs])
        self._send(mt["readmit"], mine, chosen)
        b = self._deliver().get(mt["readmit"])
        with eng.compute(_T):  # the task asks its other services to take it back
            told = np.zeros(S, dtype=bool)
            told[b.src] = True
            self.t_dropped[chosen] = False
            others = np.flatnonzero((self.t_req[chosen] > 0) & ~told)
        self._send(mt["reinstate"], chosen, others)
        b = self._deliver().get(mt["reinstate"])
        with eng.compute(_S):
            recs = self.s_rec_index[b.dst, b.src]
            self.s_rec_live[recs] = True
            np.add.at(self.s_demand, b.dst, self.s_rec_count[recs])
        return chosen, self._recall()

    def _recall(self) -> Inbox:
        """A new flow problem: heights 0 everywhere, the short services recall the idle robots,
        and every idle robot offering a service in demand registers again. Returns the inbox
        holding the registrations."""
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S):
            # heights 0 everywhere are a valid labelling again
            self.s_height[:] = 0
            self.s_view_h[:] = 0
            self._unspare()
            short = self.s_demand - self._members()
            calling = np.flatnonzero(short > 0)
        self._bcast(mt["recall"], calling, fields={"demand": short[calling]})
        b = self._deliver().get(mt["recall"])
        # each idle robot, from its own services and what it heard (this recall and the open
        # broadcasts of the setup): every idle robot offering a service in demand registers
        # again, not only those offering a recalling service. The reset heights are a valid
        # labelling only if no idle robot is left out: one offering only a full service v is an
        # augmenting path (idle robot -> v -> ... -> short service) that the flow would never
        # see. A robot offering a recalling service joins one of those, in proportion to the
        # shortfall; any other joins one of its open services, in proportion to D_s heard at
        # the setup (the flow pushes it on, or releases it again at height S).
        with eng.compute(_R):
            idle = np.flatnonzero(self.r_service == UNASSIGNED)
            if self.ft:  # each robot from what it heard itself
                msg, recv = b.heard()
                heard_r = np.zeros((self.n, S))
                heard_r[recv, b.src[msg]] = b.fields["demand"][msg]
                recalled = self.r_caps[idle] * heard_r[idle]
                opened = self.r_caps[idle] * self.r_heard_own[idle].astype(float)
            else:
                heard = np.zeros(S)
                heard[b.src] = b.fields["demand"]
                recalled = self.r_caps[idle] * heard
                opened = self.r_caps[idle] * self.r_heard.astype(float)
            direct = recalled.sum(axis=1) > 0
            weight = np.where(direct[:, None], recalled, opened)
            choice = weighted_choice(self.rng, weight)
            go = choice >= 0
            joins, choice = idle[go], choice[go]
            self.r_service[joins] = choice
        self._send(mt["join"], joins, choice, fields=_encode(self.r_caps[joins], self.words))
        inbox = self._deliver()
        self._joins_unacked()
        return inbox

    def _joins_unacked(self) -> None:
        """Robots whose registration was never acknowledged know they are not registered."""
        if self.ft:
            robots, _ = self._unacked(self.mt["join"])
            with self.engine.compute(_R):
                self.r_service[robots] = UNASSIGNED

    def _forced_drop(self, task: int) -> Inbox:
        """The task being tried cannot be staffed with the rest: every service forgets it (all
        know which task it is) and the first of them tells the task."""
        eng = self.engine
        with eng.compute(_S):
            recs = np.flatnonzero(self.s_rec_live & (self.s_rec_task == task))
            self.s_rec_live[recs] = False
            self.s_rec_dropped_here[recs[:1]] = True
            np.subtract.at(self.s_demand, self.s_rec_svc[recs], self.s_rec_count[recs])
        self._send(self.mt["drop"], self.s_rec_svc[recs[:1]], task)
        b = self._deliver().get(self.mt["drop"])
        with eng.compute(_T):
            self.t_dropped[b.dst] = True
        return Inbox(eng.round, {})

    def _finish(self) -> None:
        """Services fill their tasks' slots with their robots; incomplete tasks dismiss theirs."""
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S, work=self._members() + 1):
            a_src, a_dst, a_task, r_src, r_dst, r_cnt, r_rob, x_src, x_dst = ([] for _ in range(9))
            for s in range(S):
                mem = self.rng.permutation(np.flatnonzero(self.s_member == s))
                recs = np.flatnonzero(self.s_rec_live & (self.s_rec_svc == s))
                counts = self.s_rec_count[recs]
                fits = np.cumsum(counts) <= len(mem)  # whole tasks only (all, unless capped)
                recs, counts = recs[fits], counts[fits]
                slots = np.repeat(self.s_rec_task[recs], counts)
                used = mem[: len(slots)]
                a_src.append(np.full(len(used), s, dtype=_I64))
                a_dst.append(used)
                a_task.append(slots)
                r_src.append(np.full(len(recs), s, dtype=_I64))
                r_dst.append(self.s_rec_task[recs])
                r_cnt.append(counts)
                r_rob.append(used)
                extra = np.concatenate([mem[len(slots) :], np.flatnonzero(self.s_spare == s)])
                x_src.append(np.full(len(extra), s, dtype=_I64))
                x_dst.append(extra)
            self.s_spare[:] = -1  # spares are released with the surplus
        cat = np.concatenate
        self._send(mt["assign"], cat(a_src), cat(a_dst), fields={"task": cat(a_task)})
        self._send(
            mt["roster"], cat(r_src), cat(r_dst), items={"robot": cat(r_rob)}, counts=cat(r_cnt)
        )
        self._send(mt["release"], cat(x_src), cat(x_dst))
        inbox = self._deliver()
        a, ro, rel = inbox.get(mt["assign"]), inbox.get(mt["roster"]), inbox.get(mt["release"])
        with eng.compute(_R):  # each robot learns its task; the service is the sender
            self.r_task[a.dst] = a.fields["task"]
            self.r_service[a.dst] = a.src
            self.r_service[rel.dst] = UNASSIGNED
        with eng.compute(_T, work=np.bincount(ro.dst, minlength=self.m) if len(ro) else None):
            robots = np.asarray(ro.items["robot"], dtype=_I64)
            owner = ro.dst[ro.item_message()]
            np.add.at(self.t_got, (ro.dst, ro.src), ro.counts)
            self.t_roster[robots] = owner
            complete = (self.t_got == self.t_req).all(axis=1) & ~self.t_dropped
            bad = ~complete[owner]
        self._send(mt["dismiss"], owner[bad], robots[bad])
        b = self._deliver().get(mt["dismiss"])
        with eng.compute(_R):
            self.r_task[b.dst] = UNASSIGNED
            self.r_service[b.dst] = UNASSIGNED

    # ------------------------------------------------------------------ recovery
    def _restart_needed(self) -> Inbox | None:
        """After a status exchange: services whose status a peer never acknowledged declare
        that peer failed and tell every service (themselves included). A delivered
        ``restart`` re-hosts the failed services (with their task agents) on the robot of the
        lowest declarer not itself declared failed, and they recover (``recover=partial``:
        :meth:`_recover`) or the run starts a new epoch (``recover=epoch``). Returns the inbox
        the run goes on from, or ``None`` when nothing was detected."""
        eng, mt = self.engine, self.mt
        src, dst = self._unacked(mt["status"])
        silent = ~self.ss_heard[src, dst]  # heard nothing at all from it in the whole step
        src, dst = src[silent], dst[silent]
        if not len(src):
            return None
        pairs = np.unique(src * self.S + dst)  # sorted by declarer, then by silent peer
        dsrc, ddead = pairs // self.S, pairs % self.S
        declarers, per = np.unique(dsrc, return_counts=True)
        peers = np.arange(self.S, dtype=_I64)
        # one message per (declarer, peer) listing every peer the declarer found silent
        starts = np.repeat(np.cumsum(per) - per, self.S)
        count = np.repeat(per, self.S)
        self._send(
            mt["restart"],
            np.repeat(declarers, self.S),
            np.tile(peers, len(declarers)),
            items={"service": ddead[ranges(starts, count)]},
            counts=count,
        )
        b = self._deliver().get(mt["restart"])
        if not len(b):  # every declarer was down itself: nobody heard
            return None
        with eng.compute(_S):
            dead = np.unique(b.items["service"])
            # the new host: a declarer's robot (a declarer was up: it just sent), the lowest
            # declarer not itself declared failed; else the lowest service not declared
            alive = np.setdiff1d(np.unique(b.src), dead)
            if not len(alive):
                alive = np.setdiff1d(np.arange(self.S, dtype=_I64), dead)
            if not len(alive):
                return None
            new_host = int(eng.host(_S, alive[:1])[0])
            eng.rehost(_S, dead, new_host)
            moved = np.flatnonzero(np.isin(np.arange(self.m) % self.S, dead))
            eng.rehost(_T, moved, new_host)
        self.restarts += 1
        if self.params.recover == "partial":
            return self._recover(dead, moved)
        self._reset_epoch()
        self._setup()
        return Inbox(eng.round, {})

    def _recover(self, dead: NDArray[np.int64], moved: NDArray[np.int64]) -> Inbox:
        """``recover=partial``: the re-hosted service agents rebuild their own state; nobody
        else starts again. Their records are rebuilt from their tasks (every task that needs
        one of them sends its demand again, with whether it is live), the robots registered
        with them register again when they hear the ``reopen`` broadcast, and a repair follows
        (heights 0, recall, every idle robot registers): the flow goes on from the other
        services' registries. The re-hosted task agents restart from their definition."""
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S):  # the re-hosted agents start empty
            gone = np.isin(self.s_rec_svc, dead)
            keep = ~gone
            self.s_rec_index[dead] = -1
            self.s_rec_task = self.s_rec_task[keep]
            self.s_rec_svc = self.s_rec_svc[keep]
            self.s_rec_count = self.s_rec_count[keep]
            self.s_rec_live = self.s_rec_live[keep]
            self.s_rec_util = self.s_rec_util[keep]
            self.s_rec_dropped_here = self.s_rec_dropped_here[keep]
            self.s_rec_index[self.s_rec_svc, self.s_rec_task] = np.arange(
                len(self.s_rec_svc), dtype=_I64
            )
            lost = np.isin(self.s_member, dead) | np.isin(self.s_spare, dead)
            self.s_member[lost] = -1
            self.s_spare[lost] = -1
            self.s_conf[lost] = UNASSIGNED
            self.s_caps[lost] = False
            self.s_demand[dead] = 0
            self.s_height[:] = 0
            self.s_view_h[:] = 0
            self.s_view_x[:] = 0
        with eng.compute(_T):  # every task needing a re-hosted service tells it its demand,
            # and every re-hosted task tells all its services (it does not know which of its
            # demands arrived before its robot crashed)
            self.t_dropped[moved] = False
            ask = np.zeros_like(self.t_req, dtype=bool)
            ask[:, dead] = True
            ask[moved] = True
            tj, ts = np.nonzero(ask & (self.t_req > 0))
        self._send(
            mt["redemand"],
            tj,
            ts,
            fields={
                "count": self.t_req[tj, ts],
                "utility": self.t_util[tj],
                "live": ~self.t_dropped[tj],
            },
        )
        b = self._deliver().get(mt["redemand"])
        with eng.compute(_S, work=np.bincount(b.dst, minlength=S)):
            b = b.select(self.s_rec_index[b.dst, b.src] < 0)  # a record known stays as it is
            base = len(self.s_rec_svc)
            self.s_rec_task = np.concatenate([self.s_rec_task, b.src.astype(_I64)])
            self.s_rec_svc = np.concatenate([self.s_rec_svc, b.dst.astype(_I64)])
            self.s_rec_count = np.concatenate([self.s_rec_count, b.fields["count"].astype(_I64)])
            self.s_rec_live = np.concatenate([self.s_rec_live, b.fields["live"].astype(bool)])
            self.s_rec_util = np.concatenate([self.s_rec_util, b.fields["utility"].astype(float)])
            self.s_rec_dropped_here = np.concatenate(
                [self.s_rec_dropped_here, np.zeros(len(b), dtype=bool)]
            )
            self.s_rec_index[b.dst, b.src] = base + np.arange(len(b), dtype=_I64)
            live_w = np.where(self.s_rec_live, self.s_rec_count, 0)
            self.s_demand = np.bincount(self.s_rec_svc, weights=live_w, minlength=S).astype(_I64)
        self._bcast(mt["reopen"], dead, fields={"demand": self.s_demand[dead]})
        b = self._deliver().get(mt["reopen"])
        with eng.compute(_R):  # robots registered with a re-hosted service are idle again
            msg, recv = b.heard()
            mine = self.r_service[recv] == b.src[msg]
            robots = recv[mine]
            self.r_heard_own[robots, b.src[msg][mine]] = b.fields["demand"][msg][mine]
            self.r_service[robots] = UNASSIGNED
            self.r_task[robots] = UNASSIGNED
        self.s_tried[:] = False
        self.stale = False
        self.full_status = False
        return self._recall()

    def _reset_epoch(self) -> None:
        """A new epoch: every service and task agent starts again from its definition (the
        mission); robots restart when they hear the new epoch's open broadcasts."""
        n, m, S = self.n, self.m, self.S
        self.t_dropped[:] = False
        self.t_got[:] = 0
        self.t_roster[:] = UNASSIGNED
        self.s_tried[:] = False
        self.s_rec_index[:] = -1
        self.s_height[:] = 0
        self.s_view_h[:] = 0
        self.s_view_x[:] = 0
        self.s_member[:] = -1
        self.s_spare[:] = -1
        self.s_caps[:] = False
        self.s_excess[:] = 0
        self.s_conf[:] = UNASSIGNED
        self.drop_phases = 0
        self.greedy_phases = 0
        self.stale = False
        assert self.s_member.shape == (n,) and self.t_dropped.shape == (m,) and S > 0

    def _assign_ft(self) -> tuple[bool, bool]:
        """Recovery's finish step: every service staffs its live tasks (whole tasks only) from
        its registrations, keeping the robots it already confirmed where they are, and tells
        only the robots whose task changes (``assign``) or that it no longer needs
        (``release``). A robot that never acknowledges its assignment is declared failed and
        leaves the registry (its task is then short and is repaired).

        Returns ``(stable, failed)``: nothing needed telling, and some robot was found silent.
        """
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S, work=self._members() + 1):
            a_src, a_dst, a_task, x_src, x_dst = ([] for _ in range(5))
            for s in range(S):
                mem = np.flatnonzero(self.s_member == s)
                recs = np.flatnonzero(self.s_rec_live & (self.s_rec_svc == s))
                counts = self.s_rec_count[recs]
                fits = np.cumsum(counts) <= len(mem)
                recs, counts = recs[fits], counts[fits]
                quota = np.zeros(self.m, dtype=_I64)
                quota[self.s_rec_task[recs]] = counts
                conf = self.s_conf[mem]
                stay = np.zeros(len(mem), dtype=bool)
                ok = conf >= 0
                if ok.any():  # confirmed robots keep their task while it has room
                    idx = np.flatnonzero(ok)
                    order = idx[np.argsort(conf[idx], kind="stable")]
                    ct = conf[order]
                    start = np.searchsorted(ct, ct, side="left")
                    rank = np.arange(len(order)) - start
                    stay[order[rank < quota[ct]]] = True
                    np.subtract.at(quota, conf[stay], 1)
                free = self.rng.permutation(mem[~stay])
                slots = np.repeat(np.arange(self.m, dtype=_I64), quota)
                used = free[: len(slots)]
                a_src.append(np.full(len(used), s, dtype=_I64))
                a_dst.append(used)
                a_task.append(slots[: len(used)])
                extra = np.concatenate([free[len(slots) :], np.flatnonzero(self.s_spare == s)])
                x_src.append(np.full(len(extra), s, dtype=_I64))
                x_dst.append(extra)
            self.s_spare[:] = -1  # spares are released with the surplus
        cat = np.concatenate
        asrc, adst, atask, xsrc, xdst = cat(a_src), cat(a_dst), cat(a_task), cat(x_src), cat(x_dst)
        if not len(adst) and not len(xdst):
            return True, False
        self._send(mt["assign"], asrc, adst, fields={"task": atask})
        self._send(mt["release"], xsrc, xdst)
        inbox = self._deliver()
        a, rel = inbox.get(mt["assign"]), inbox.get(mt["release"])
        with eng.compute(_R):
            self.r_task[a.dst] = a.fields["task"]
            self.r_service[a.dst] = a.src
            self.r_task[rel.dst] = UNASSIGNED
            self.r_service[rel.dst] = UNASSIGNED
        with eng.compute(_S):
            self.s_conf[adst] = atask
            self.s_conf[xdst] = UNASSIGNED
            self.s_member[xdst] = -1  # released: idle, until a recall
            lost = self._unacked(mt["assign"])[1]
            self.s_member[lost] = -1
            self.s_conf[lost] = UNASSIGNED
            self.declared_failed[lost] = True
            self.repaired += len(lost)
        return False, bool(len(lost))

    def _roster_ft(self, cap: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Recovery's last steps: every service sends each of its tasks the robots it confirmed
        there; a task whose rosters do not add up to its requirements (only at the round cap)
        dismisses its robots. Returns the allocation: per robot its task and service, from the
        task agents' rosters."""
        eng, mt, S = self.engine, self.mt, self.S
        with eng.compute(_S):
            held = np.flatnonzero((self.s_member >= 0) & (self.s_conf >= 0))
            svc, task = self.s_member[held], self.s_conf[held]
            order = np.lexsort((held, task, svc))
            held, svc, task = held[order], svc[order], task[order]
            key = svc * self.m + task
            uk, cnt = np.unique(key, return_counts=True)
        self._send(
            mt["roster"],
            uk // self.m,
            uk % self.m,
            items={"robot": held},
            counts=cnt,
        )
        ro = self._deliver().get(mt["roster"])
        self.deadline = cap
        with eng.compute(_T):
            robots = np.asarray(ro.items["robot"], dtype=_I64)
            msg = ro.item_message()
            owner, via = ro.dst[msg], ro.src[msg]
            got = np.zeros((self.m, S), dtype=_I64)
            np.add.at(got, (ro.dst, ro.src), ro.counts)
            complete = (got == self.t_req).all(axis=1) & ~self.t_dropped
            bad = ~complete[owner]
        self._send(mt["dismiss"], owner[bad], robots[bad])
        b = self._deliver().get(mt["dismiss"])
        with eng.compute(_R):
            self.r_task[b.dst] = UNASSIGNED
            self.r_service[b.dst] = UNASSIGNED
        task_of = np.full(self.n, UNASSIGNED, dtype=_I64)
        svc_of = np.full(self.n, UNASSIGNED, dtype=_I64)
        task_of[robots[~bad]] = owner[~bad]
        svc_of[robots[~bad]] = via[~bad]
        return task_of, svc_of

    def _place(self) -> None:
        """Recovery's placement, fixed at deployment from the links then: on a multi-hop
        network the service agents go to a central robot and the robots nearest to it (one
        agent per robot), so that the services' own exchanges travel few lossy hops and every
        robot is about half a diameter from them; task ``j`` lives with service ``j mod S``,
        so a service agent's failure detection covers the task agents and they move with it."""
        eng, S = self.engine, self.S
        topo = eng.topology
        if not topo.complete and self.n > S:
            d0 = topo.distances_from(np.array([0]))[0].astype(np.int64)
            d0 = np.where(d0 < 0, -1, d0)
            a = int(np.argmax(d0))
            da = topo.distances_from(np.array([a]))[0].astype(np.int64)
            b = int(np.argmax(da))
            db = topo.distances_from(np.array([b]))[0].astype(np.int64)
            far = np.where((da < 0) | (db < 0), np.iinfo(np.int64).max, np.maximum(da, db))
            c = int(np.argmin(far))
            dc = topo.distances_from(np.array([c]))[0].astype(np.int64)
            dc = np.where(dc < 0, np.iinfo(np.int64).max, dc)
            hosts = np.lexsort((np.arange(self.n), dc))[:S]
            eng.rehost(_S, np.arange(S), hosts)
        eng.rehost(_T, np.arange(self.m), eng.host(_S, np.arange(self.m) % S))

    def _run_ft(self) -> RunResult:
        """The fault-tolerant protocol (recovery != none): the same phases over the reliable
        layer, plus failure detection, repair, re-hosting and epochs (docs/service-flow.md)."""
        eng, cap = self.engine, self.params.max_rounds
        step_max = (self.retries + 1) * self.params.rto + 2
        reserve = min(3 * step_max, cap // 2)  # kept for the finish (assign, roster, dismiss)
        self.deadline = cap - reserve
        self._place()
        self.placed = self.engine.host(_S, np.arange(self.S))
        self._setup()
        inbox = Inbox(eng.round, {})
        cap_hit = False
        trying = -1
        while True:
            self._absorb(inbox)
            inbox = Inbox(eng.round, {})
            if eng.round >= self.deadline:
                cap_hit = True
                break
            self._relabel_round()
            resumed = self._restart_needed()
            if resumed is not None:
                trying = -1
                inbox = resumed
                continue
            mode = self._mode()
            if mode == "push":
                inbox = self._push_round()
                continue
            if mode == "drop" and trying >= 0:
                inbox = self._forced_drop(trying)
                trying = -1
                continue
            if mode == "drop" and self.exact and not self.stale:
                if not self.full_status:  # the leader must be alive: a heartbeat first
                    self._relabel_round(full=True)
                    resumed = self._restart_needed()
                    if resumed is not None:
                        inbox = resumed
                        continue
                inbox = self._select_phase()
                continue
            if mode == "drop":
                self.stale = False
                inbox = self._drop_phase()
                continue
            if trying >= 0:
                self.readmitted += 1
            trying = -1
            if self.params.readmit and self.greedy_phases:
                trying, inbox = self._readmit_phase()
                if trying >= 0:
                    continue
            if not self.full_status:  # before staffing: a heartbeat from every service
                self._relabel_round(full=True)
                resumed = self._restart_needed()
                if resumed is not None:
                    inbox = resumed
                    continue
            stable, failed = self._assign_ft()
            if stable:
                break
            if failed:  # a repair: a kept task may now be dropped, freeing robots, so every
                # dropped task is worth one more try (repairs are finite: robots are)
                self.s_tried[:] = False
                inbox = self._recall()
        if cap_hit:
            self.deadline = cap - 2 * reserve // 3
            self._assign_ft()
        self.deadline = cap - reserve // 3
        task, service = self._roster_ft(cap)
        return self._result(task, service, cap_hit)

    def _result(
        self, task: NDArray[np.int64], service: NDArray[np.int64], cap_hit: bool
    ) -> RunResult:
        cap = self.params.max_rounds
        if cap_hit:
            log.info("service-flow stopped at the round cap (%d rounds)", cap)
        message = (
            f"round cap {cap} reached"
            if cap_hit
            else f"dropped {int(self.t_dropped.sum())} task(s)"
            if self.t_dropped.any()
            else ""
        )
        extras: dict[str, Any] = {
            "relabels": self.relabels,
            "pushed_registrations": self.pushed,
            "released_robots": self.released,
            "dropped_tasks": int(self.t_dropped.sum()),
            "drop_phases": self.drop_phases,
            "readmit_attempts": self.attempts,
            "readmitted_tasks": self.readmitted,
        }
        if self.exact:
            extras["selections"] = self.selections
            extras["selections_unproven"] = self.selections_unproven
        if self.ft:
            extras.update(
                {
                    "recovery": self.params.recovery,
                    "transport": "end-to-end" if self.hop_retries is None else "custody",
                    "resent_messages": self.resent,
                    "restarts": self.restarts,
                    "service_hosts": self.placed.tolist(),
                    "robots_declared_failed": int(self.declared_failed.sum()),
                    "repaired_slots": self.repaired,
                }
            )
        return RunResult(Allocation(task, service), cap_hit, message, extras)

    # ------------------------------------------------------------------ driver
    def run(self) -> RunResult:
        if self.ft:
            return self._run_ft()
        eng, cap = self.engine, self.params.max_rounds
        self._setup()
        inbox = Inbox(eng.round, {})
        cap_hit = False
        trying = -1  # the dropped task being tried again, if any
        while True:
            self._absorb(inbox)
            if eng.round + _PULSE_ROUNDS + _FINISH_ROUNDS > cap:
                cap_hit = True
                break
            self._relabel_round()
            mode = self._mode()
            if mode == "push":
                inbox = self._push_round()
            elif mode == "drop" and trying >= 0:
                inbox = self._forced_drop(trying)
                trying = -1
            elif mode == "drop":
                if eng.round + _DROP_ROUNDS + _PULSE_ROUNDS + _FINISH_ROUNDS > cap:
                    cap_hit = True
                    break
                if self.exact and not self.stale:
                    inbox = self._select_phase()
                else:
                    self.stale = False
                    inbox = self._drop_phase()
            else:
                if trying >= 0:
                    self.readmitted += 1
                trying = -1
                if not self.params.readmit or not self.greedy_phases:
                    break
                if eng.round + _READMIT_ROUNDS + _PULSE_ROUNDS + _FINISH_ROUNDS > cap:
                    cap_hit = True
                    break
                trying, inbox = self._readmit_phase()
                if trying < 0:
                    break
        self._finish()
        task = self.r_task.copy()
        service = np.where(task >= 0, self.r_service, UNASSIGNED)
        return self._result(task, service, cap_hit)


class ServiceFlow(Algorithm[ServiceFlowParams]):
    """Distributed push-relabel among service agents; optimal on achievable missions.

    Guarantees: it always terminates (within ``max_rounds``, and by its own rule within the
    bound in ``docs/service-flow.md``); the allocation only ever staffs complete tasks; when
    every task can be staffed at once (the paper's missions) every task is complete, so the
    utility is optimal. Otherwise the service flow is maximal and the leader service selects
    the best set of tasks the registered robots can staff (``drop=exact``), or short services
    drop the tasks with the least utility per missing slot until the rest can all be staffed.

    ``RunResult.extras`` (hence ``Outcome.extras``): ``relabels`` (height increases, summed over
    services), ``pushed_registrations`` (registrations moved between services),
    ``released_robots`` (registrations a service gave up at height ``S``), ``dropped_tasks``
    (tasks left unstaffed), ``drop_phases``, ``readmit_attempts`` and ``readmitted_tasks``
    (dropped tasks tried again, and kept); with ``drop=exact`` also ``selections`` (the
    leader's selections) and ``selections_unproven`` (those not proven optimal in budget);
    under recovery also ``recovery``, ``transport`` (``custody`` or ``end-to-end``),
    ``resent_messages``, ``restarts`` (re-hostings of crashed service agents),
    ``service_hosts`` (the robots the service agents were placed on at deployment),
    ``robots_declared_failed`` and ``repaired_slots``.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> from coalform.solve import solve
    >>> out = solve(generate(60, 10, 5, 2, seed=1), "service-flow", seed=3)
    >>> out.status.value, out.percent_utility
    ('ok', 100.0)
    """

    name = "service-flow"
    summary = "push-relabel among service agents, then slot filling; optimal on achievable missions"
    source = "coalform"
    applies_to = "any services-model problem (optimal whenever all tasks can be staffed at once)"
    Params = ServiceFlowParams
    State = _ServiceFlowRun

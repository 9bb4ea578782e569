"""The synchronous message-passing engine: the only way agents communicate, and where every
message is counted.

Agents are robots, task agents and service agents, addressed by ``(kind, index)``. During a
round, agents *post* messages (vectorised batches: one call posts many messages of one type);
:meth:`Engine.deliver` ends the round and hands every posted message to its receivers as an
:class:`Inbox`. Counting happens at posting, with sizes from :mod:`coalform.network.message`:

* a unicast travels ``max(1, hops)`` transmissions between the sender's and the receiver's host
  nodes (one on the fully connected network); every hop is counted;
* a ``neighbours`` broadcast (robots only) is one transmission heard by the sender's neighbours;
* an ``all`` broadcast reaches every agent of the receiving kind: one transmission on the
  complete network, ``n`` (flooding) on any other topology.

Hosts (policy ``spread``): robot ``i`` is node ``i``; task agent ``j`` of ``m`` lives on robot
``floor(j * n / m)``; service agent ``s`` of ``S`` on robot ``floor(s * n / S)``.

Compute time: algorithms wrap each phase of agent computation in :meth:`Engine.compute`; the
engine adds the phase's wall time, scaled by the busiest agent's share of the work, to the
round's critical path (the time a collective computing in parallel would need).

A :class:`Channel` sits between posting and delivery, so message loss, delay or robot failure
can be added without touching the algorithms; :class:`PerfectChannel` delivers everything in
the next round.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections import defaultdict
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coalform.network.message import AgentKind, MessageType
from coalform.network.topology import Topology

__all__ = ["Batch", "Channel", "CommStats", "Engine", "Inbox", "PerfectChannel"]

Scope = Literal["unicast", "neighbours", "all"]
_I64 = np.int64


@dataclass(frozen=True, eq=False)
class Batch:
    """Messages of one type delivered in one round.

    ``src`` and ``dst`` are agent indices within the type's sender and receiver kinds (``dst``
    is ``-1`` for broadcasts; see ``scope``). ``fields[name][k]`` is message ``k``'s field;
    records of message ``k`` are ``items[name][offsets[k]:offsets[k + 1]]``.
    """

    type: MessageType
    scope: Scope
    src: NDArray[np.int64]
    dst: NDArray[np.int64]
    fields: Mapping[str, NDArray[Any]]
    items: Mapping[str, NDArray[Any]]
    offsets: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.src.shape[0])

    @property
    def counts(self) -> NDArray[np.int64]:
        """Records per message."""
        return np.diff(self.offsets)

    def item_message(self) -> NDArray[np.int64]:
        """For every record, the index of the message that carries it."""
        return np.repeat(np.arange(len(self), dtype=_I64), self.counts)

    @classmethod
    def empty(cls, mtype: MessageType, scope: Scope = "unicast") -> Batch:
        """A batch with no messages (what the inbox returns for a type nobody sent)."""
        z = np.zeros(0, dtype=_I64)
        return cls(
            mtype,
            scope,
            z,
            z,
            {f.name: np.zeros(0) for f in mtype.fields},
            {f.name: np.zeros(0) for f in mtype.items},
            np.zeros(1, dtype=_I64),
        )

    def select(self, mask: NDArray[np.bool_]) -> Batch:
        """The messages where ``mask`` is true (used by channels that lose messages)."""
        keep = np.flatnonzero(mask)
        counts = self.counts[keep]
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(_I64)
        item_keep = (
            np.concatenate([np.arange(self.offsets[k], self.offsets[k + 1]) for k in keep]).astype(
                _I64
            )
            if len(keep)
            else np.zeros(0, dtype=_I64)
        )
        return Batch(
            self.type,
            self.scope,
            self.src[keep],
            self.dst[keep],
            {k: v[keep] for k, v in self.fields.items()},
            {k: v[item_keep] for k, v in self.items.items()},
            offsets,
        )


@dataclass(frozen=True, eq=False)
class Inbox:
    """Everything delivered at the end of one round, by message type name."""

    round: int
    batches: Mapping[str, Batch]

    def get(self, mtype: MessageType) -> Batch:
        """The batch of ``mtype`` (an empty batch when none was delivered)."""
        batch = self.batches.get(mtype.name)
        return batch if batch is not None else Batch.empty(mtype)

    def __contains__(self, mtype: object) -> bool:
        return isinstance(mtype, MessageType) and mtype.name in self.batches

    @property
    def empty(self) -> bool:
        """True when nothing was delivered."""
        return not any(len(b) for b in self.batches.values())


class Channel(ABC):
    """What happens to messages between posting and delivery (loss, delay, failures)."""

    @abstractmethod
    def transmit(self, batch: Batch, round: int) -> list[tuple[int, Batch]]:
        """Return ``(delivery_round, batch)`` pairs for a batch posted in ``round``."""


class PerfectChannel(Channel):
    """Every message arrives, intact, at the end of the round it was posted in."""

    def transmit(self, batch: Batch, round: int) -> list[tuple[int, Batch]]:
        return [(round, batch)]


@dataclass(frozen=True)
class CommStats:
    """Communication and time counters of one run."""

    bytes: int
    messages: int
    transmissions: int
    rounds: int
    critical_path_s: float
    bytes_by_kind: Mapping[str, int]
    bytes_by_type: Mapping[str, int]
    messages_by_type: Mapping[str, int]


@dataclass
class _Counters:
    bytes: int = 0
    messages: int = 0
    transmissions: int = 0
    bytes_by_kind: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    bytes_by_type: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    messages_by_type: dict[str, int] = field(default_factory=lambda: defaultdict(int))


class Engine:
    """Delivers and counts the messages of one run.

    Parameters
    ----------
    n_robots, n_tasks, n_services
        How many agents of each kind exist.
    topology
        The network over the robots (default: fully connected).
    channel
        Loss/delay model (default: :class:`PerfectChannel`).

    Examples
    --------
    >>> from coalform.network.message import message_type
    >>> hello = message_type("hello", AgentKind.ROBOT, AgentKind.TASK, fields={"x": "int"})
    >>> eng = Engine(n_robots=3, n_tasks=1, n_services=1)
    >>> eng.send(hello, src=[0, 1, 2], dst=0, fields={"x": [5, 6, 7]})
    >>> inbox = eng.deliver()
    >>> inbox.get(hello).fields["x"].tolist(), eng.stats().bytes
    ([5, 6, 7], 48)
    """

    def __init__(
        self,
        *,
        n_robots: int,
        n_tasks: int,
        n_services: int,
        topology: Topology | None = None,
        channel: Channel | None = None,
    ) -> None:
        self.sizes: dict[AgentKind, int] = {
            AgentKind.ROBOT: n_robots,
            AgentKind.TASK: n_tasks,
            AgentKind.SERVICE: n_services,
        }
        self.topology = topology if topology is not None else Topology(n_robots)
        if self.topology.n != n_robots:
            raise ValueError(f"topology has {self.topology.n} nodes for {n_robots} robots")
        self.channel = channel if channel is not None else PerfectChannel()
        self._round = 0
        self._pending: dict[int, dict[str, list[Batch]]] = defaultdict(lambda: defaultdict(list))
        self._c = _Counters()
        self._critical = 0.0
        n = max(n_robots, 1)
        self._hosts: dict[AgentKind, NDArray[np.int64]] = {
            AgentKind.ROBOT: np.arange(n_robots, dtype=_I64),
            AgentKind.TASK: (np.arange(n_tasks, dtype=_I64) * n) // max(n_tasks, 1),
            AgentKind.SERVICE: (np.arange(n_services, dtype=_I64) * n) // max(n_services, 1),
        }

    # ------------------------------------------------------------------ properties
    @property
    def round(self) -> int:
        """The current round (number of completed :meth:`deliver` calls)."""
        return self._round

    def host(self, kind: AgentKind, index: ArrayLike) -> NDArray[np.int64]:
        """The robot node(s) hosting agents ``index`` of ``kind``."""
        return self._hosts[kind][np.asarray(index, dtype=_I64)]

    # ------------------------------------------------------------------ posting
    def send(
        self,
        mtype: MessageType,
        src: ArrayLike,
        dst: ArrayLike,
        *,
        fields: Mapping[str, ArrayLike] | None = None,
        items: Mapping[str, ArrayLike] | None = None,
        counts: ArrayLike | None = None,
    ) -> None:
        """Post unicast messages ``src[k] -> dst[k]`` (scalars broadcast over the batch).

        ``fields`` holds one value per message, ``items`` the records of all messages
        concatenated, ``counts`` the records per message.
        """
        src_a, dst_a = np.broadcast_arrays(np.asarray(src, dtype=_I64), np.asarray(dst, _I64))
        src_a, dst_a = src_a.reshape(-1), dst_a.reshape(-1)
        batch = self._make(mtype, "unicast", src_a, dst_a, fields, items, counts)
        if not len(batch):
            return
        hops = self.topology.hops(
            self.host(mtype.sender, batch.src), self.host(mtype.receiver, batch.dst)
        )
        self._count(batch, np.maximum(hops, 1))
        self._queue(batch)

    def broadcast(
        self,
        mtype: MessageType,
        src: ArrayLike,
        *,
        scope: Literal["neighbours", "all"] = "all",
        fields: Mapping[str, ArrayLike] | None = None,
        items: Mapping[str, ArrayLike] | None = None,
        counts: ArrayLike | None = None,
    ) -> None:
        """Post broadcasts from every agent in ``src``.

        ``scope="all"``: every agent of the receiving kind gets it (1 transmission on the
        complete network, ``n`` by flooding elsewhere). ``scope="neighbours"``: robots only;
        one transmission heard by the sender's topology neighbours.
        """
        src_a = np.asarray(src, dtype=_I64).reshape(-1)
        if scope == "neighbours" and (
            mtype.sender is not AgentKind.ROBOT or mtype.receiver is not AgentKind.ROBOT
        ):
            raise ValueError(f"{mtype.name}: neighbour broadcasts are between robots only")
        dst = np.full(src_a.shape, -1, dtype=_I64)
        batch = self._make(mtype, scope, src_a, dst, fields, items, counts)
        if not len(batch):
            return
        per = 1 if scope == "neighbours" else self.topology.flood_transmissions()
        self._count(batch, np.full(len(batch), per, dtype=_I64))
        self._queue(batch)

    def _make(
        self,
        mtype: MessageType,
        scope: Scope,
        src: NDArray[np.int64],
        dst: NDArray[np.int64],
        fields: Mapping[str, ArrayLike] | None,
        items: Mapping[str, ArrayLike] | None,
        counts: ArrayLike | None,
    ) -> Batch:
        k = len(src)
        self._check_range(mtype.name, mtype.sender, src)
        if scope == "unicast":
            self._check_range(mtype.name, mtype.receiver, dst)
        fields = dict(fields or {})
        want = {f.name for f in mtype.fields}
        if set(fields) != want:
            raise ValueError(f"{mtype.name}: fields {sorted(fields)} != declared {sorted(want)}")
        fvals = {
            name: np.array(np.broadcast_to(np.asarray(v), (k,)), copy=True)
            for name, v in fields.items()
        }
        items = dict(items or {})
        iwant = {f.name for f in mtype.items}
        if set(items) != iwant:
            raise ValueError(f"{mtype.name}: items {sorted(items)} != declared {sorted(iwant)}")
        if iwant:
            if counts is None:
                raise ValueError(f"{mtype.name}: carries records, so counts are required")
            cnt = np.broadcast_to(np.asarray(counts, dtype=_I64), (k,))
            if (cnt < 0).any():
                raise ValueError(f"{mtype.name}: negative record count")
            total = int(cnt.sum())
            ivals = {name: np.array(v, copy=True).reshape(-1) for name, v in items.items()}
            for name, v in ivals.items():
                if v.shape[0] != total:
                    raise ValueError(
                        f"{mtype.name}: item {name!r} has {v.shape[0]} values for {total} records"
                    )
            offsets = np.concatenate([[0], np.cumsum(cnt)]).astype(_I64)
        else:
            ivals = {}
            offsets = np.zeros(k + 1, dtype=_I64)
        return Batch(mtype, scope, src.copy(), dst.copy(), fvals, ivals, offsets)

    def _check_range(self, name: str, kind: AgentKind, idx: NDArray[np.int64]) -> None:
        if len(idx) and (idx.min() < 0 or idx.max() >= self.sizes[kind]):
            raise ValueError(f"{name}: {kind.value} index out of range 0..{self.sizes[kind] - 1}")

    def _count(self, batch: Batch, transmissions: NDArray[np.int64]) -> None:
        mtype = batch.type
        sizes = mtype.fixed_size + batch.counts * mtype.item_size
        total = int((sizes * transmissions).sum())
        c = self._c
        c.bytes += total
        c.messages += len(batch)
        c.transmissions += int(transmissions.sum())
        c.bytes_by_kind[mtype.sender.value] += total
        c.bytes_by_type[mtype.name] += total
        c.messages_by_type[mtype.name] += len(batch)

    def _queue(self, batch: Batch) -> None:
        for when, delivered in self.channel.transmit(batch, self._round):
            self._pending[max(when, self._round)][batch.type.name].append(delivered)

    # ------------------------------------------------------------------ rounds
    def deliver(self) -> Inbox:
        """End the current round: return what arrives now, start the next round."""
        due = self._pending.pop(self._round, {})
        batches = {name: _concat(parts) for name, parts in due.items()}
        inbox = Inbox(self._round, batches)
        self._round += 1
        return inbox

    @property
    def idle(self) -> bool:
        """True when no message is in flight."""
        return not self._pending

    # ------------------------------------------------------------------ compute time
    @contextmanager
    def compute(self, kind: AgentKind, work: ArrayLike | None = None) -> Iterator[None]:
        """Time one phase of computation by agents of ``kind``.

        ``work`` (optional, one non-negative number per acting agent) apportions the phase's
        wall time; without it the work is taken as spread evenly over all agents of ``kind``.
        """
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            if work is None:
                share = 1.0 / max(self.sizes[kind], 1)
            else:
                w = np.asarray(work, dtype=float).reshape(-1)
                tot = float(w.sum())
                share = float(w.max()) / tot if tot > 0 else 0.0
            self._critical += dt * share

    # ------------------------------------------------------------------ results
    def stats(self) -> CommStats:
        """Counters so far."""
        c = self._c
        return CommStats(
            bytes=c.bytes,
            messages=c.messages,
            transmissions=c.transmissions,
            rounds=self._round,
            critical_path_s=self._critical,
            bytes_by_kind=dict(c.bytes_by_kind),
            bytes_by_type=dict(c.bytes_by_type),
            messages_by_type=dict(c.messages_by_type),
        )


def _concat(parts: list[Batch]) -> Batch:
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    offsets = [np.zeros(1, dtype=_I64)]
    base = 0
    for p in parts:
        offsets.append(p.offsets[1:] + base)
        base += int(p.offsets[-1])
    return Batch(
        first.type,
        first.scope,
        np.concatenate([p.src for p in parts]),
        np.concatenate([p.dst for p in parts]),
        {k: np.concatenate([p.fields[k] for p in parts]) for k in first.fields},
        {k: np.concatenate([p.items[k] for p in parts]) for k in first.items},
        np.concatenate(offsets),
    )

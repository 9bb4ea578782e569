"""Message batches: what the engine delivers, and who heard what.

A :class:`Batch` holds the messages of one type delivered in one round (vectorised: fields per
message, records concatenated with offsets); :class:`SharedItems` lets many messages carry the
same long record list by reference; :class:`Inbox` is everything delivered at the end of a
round. Who hears a message: a unicast, its receiver; a ``neighbours`` broadcast, the sender's
topology neighbours (never non-neighbours); an ``all`` broadcast, every agent of the receiving
kind but the sender itself. :meth:`Batch.heard` lists these deliveries and
:meth:`Batch.best_heard` finds, for every receiver, the heard message with the largest key
without listing them.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coalform.arrays import offsets as _offsets
from coalform.arrays import ranges, segment_ids
from coalform.network.message import AgentKind, MessageType
from coalform.network.topology import Topology

__all__ = ["Batch", "Inbox", "Reach", "Scope", "SharedItems", "concat_batches"]

Scope = Literal["unicast", "neighbours", "all"]
_I64 = np.int64
_DTYPES: Mapping[str, type] = {"int": np.int64, "float": np.float64, "bool": np.bool_}


@dataclass(frozen=True, eq=False)
class SharedItems:
    """Record lists of many messages, given by reference to a few distinct immutable payloads.

    Message ``k`` carries the records ``payloads[ref[k]]`` (a mapping from item field name to
    an array, all of one length), with, when ``patch_at[k] >= 0``, the record at position
    ``patch_at[k]`` replaced by ``patch[name][k]``. The engine marks payload arrays read-only
    when they are posted (copy-on-write: make a new array to change one).

    Examples
    --------
    >>> sh = SharedItems(({"t": np.array([5, 6, 7])},), ref=[0, 0], patch_at=[-1, 2],
    ...                  patch={"t": [0, 9]})
    >>> sh.counts.tolist(), sh.records(1)["t"].tolist()
    ([3, 3], [5, 6, 9])
    """

    payloads: Sequence[Mapping[str, NDArray[Any]]]
    ref: NDArray[np.int64]
    patch_at: NDArray[np.int64] | None = None
    patch: Mapping[str, NDArray[Any]] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "payloads", tuple(self.payloads))
        ref = np.array(self.ref, dtype=_I64, copy=True).reshape(-1)
        object.__setattr__(self, "ref", ref)
        lengths = []
        for p in self.payloads:
            sizes = {np.shape(v)[0] for v in p.values()}
            if len(sizes) > 1:
                raise ValueError(f"shared payload item arrays differ in length: {sorted(sizes)}")
            lengths.append(sizes.pop() if sizes else 0)
        object.__setattr__(self, "_lengths", np.array(lengths, dtype=_I64))
        if len(ref) and (ref.min() < 0 or ref.max() >= len(self.payloads)):
            raise ValueError("shared payload reference out of range")
        if self.patch_at is not None:
            at = np.array(self.patch_at, dtype=_I64, copy=True).reshape(-1)
            if at.shape != ref.shape:
                raise ValueError("patch_at needs one position per message")
            if np.any(at >= self.counts):
                raise ValueError("patch position beyond the payload's length")
            patch = {k: np.array(v, copy=True).reshape(-1) for k, v in (self.patch or {}).items()}
            if any(v.shape != ref.shape for v in patch.values()):
                raise ValueError("patch needs one value per message and item field")
            object.__setattr__(self, "patch_at", at)
            object.__setattr__(self, "patch", patch)

    def __len__(self) -> int:
        return int(self.ref.shape[0])

    @property
    def names(self) -> tuple[str, ...]:
        """Item field names (those of the first payload)."""
        return tuple(self.payloads[0]) if self.payloads else ()

    @property
    def counts(self) -> NDArray[np.int64]:
        """Records per message."""
        return self._lengths[self.ref]  # type: ignore[attr-defined,no-any-return]

    def records(self, k: int) -> dict[str, NDArray[Any]]:
        """Message ``k``'s records (a fresh copy when patched, else a read-only view)."""
        base = self.payloads[int(self.ref[k])]
        at = -1 if self.patch_at is None else int(self.patch_at[k])
        if at < 0:
            return dict(base)
        out = {name: np.array(v, copy=True) for name, v in base.items()}
        assert self.patch is not None
        for name, v in out.items():
            v[at] = self.patch[name][k]
        return out

    def take(self, keep: NDArray[np.int64]) -> SharedItems:
        """The messages ``keep`` (same payloads)."""
        return SharedItems(
            self.payloads,
            self.ref[keep],
            None if self.patch_at is None else self.patch_at[keep],
            None if self.patch is None else {k: v[keep] for k, v in self.patch.items()},
        )

    def materialise(self) -> dict[str, NDArray[Any]]:
        """Every message's records concatenated (what a plain batch's ``items`` holds)."""
        out: dict[str, NDArray[Any]] = {}
        counts = self.counts
        starts = _offsets(counts)[:-1]
        for name in self.names:
            parts = [self.payloads[int(r)][name] for r in self.ref]
            flat = (
                np.concatenate(parts)
                if parts
                else np.zeros(0, dtype=self.payloads[0][name].dtype if self.payloads else float)
            )
            if self.patch_at is not None and self.patch is not None:
                on = self.patch_at >= 0
                flat[starts[on] + self.patch_at[on]] = self.patch[name][on]
            out[name] = flat
        return out

    def freeze(self) -> None:
        """Mark every payload array read-only (called by the engine at posting)."""
        for p in self.payloads:
            for v in p.values():
                if isinstance(v, np.ndarray):
                    v.flags.writeable = False


def _concat_shared(parts: Sequence[SharedItems]) -> SharedItems:
    payloads: list[Mapping[str, NDArray[Any]]] = []
    refs, ats, patches = [], [], []
    names = next((p.names for p in parts if p.names), ())
    any_patch = any(p.patch_at is not None for p in parts)
    for p in parts:
        refs.append(p.ref + len(payloads))
        payloads.extend(p.payloads)
        if any_patch:
            k = len(p)
            ats.append(p.patch_at if p.patch_at is not None else np.full(k, -1, dtype=_I64))
            patches.append(
                p.patch
                if p.patch is not None and p.patch_at is not None
                else {n: np.zeros(k, dtype=p.payloads[0][n].dtype) for n in names}
                if p.payloads
                else {n: np.zeros(k, dtype=_I64) for n in names}
            )
    return SharedItems(
        payloads,
        np.concatenate(refs),
        np.concatenate(ats) if any_patch else None,
        {n: np.concatenate([q[n] for q in patches]) for n in names} if any_patch else None,
    )


class _LazyItems(Mapping[str, NDArray[Any]]):
    """``Batch.items`` of a shared batch: materialised on first access, then cached."""

    def __init__(self, shared: SharedItems) -> None:
        self._shared = shared
        self._cache: dict[str, NDArray[Any]] | None = None

    def _get(self) -> dict[str, NDArray[Any]]:
        if self._cache is None:
            self._cache = self._shared.materialise()
        return self._cache

    def __getitem__(self, key: str) -> NDArray[Any]:
        return self._get()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._shared.names)

    def __len__(self) -> int:
        return len(self._shared.names)


@dataclass(frozen=True, eq=False)
class Reach:
    """Who could hear each broadcast of a batch on a degraded network (robots down,
    partitions), set by the engine only when the network can degrade.

    Message ``k`` was transmitted in epoch ``epoch[k]``: ``topologies[e]`` is the routing
    topology then (links among the robots up) and ``labels[e][v]`` node ``v``'s connected
    component in it (``-1``: down). ``src_node[k]`` is the sender's host node. At delivery the
    engine adds, per agent of the receiving kind, its host node ``recv_node`` and whether that
    host is up (``recv_up``). Message ``k`` is heard by receiver ``r`` when ``r`` is up and: for
    ``all``, ``r``'s host is in the sender's component; for ``neighbours``, ``r`` was a
    neighbour of the sender in ``topologies[epoch[k]]`` (on the complete network: any robot up);
    never the sender itself.
    """

    epoch: NDArray[np.int64]
    topologies: tuple[Topology, ...]
    labels: tuple[NDArray[np.int64], ...]
    src_node: NDArray[np.int64]
    recv_node: NDArray[np.int64] | None = None
    recv_up: NDArray[np.bool_] | None = None

    def take(self, keep: NDArray[np.int64]) -> Reach:
        """The messages ``keep``."""
        return Reach(
            self.epoch[keep],
            self.topologies,
            self.labels,
            self.src_node[keep],
            self.recv_node,
            self.recv_up,
        )

    def receivers(self, node: NDArray[np.int64], up: NDArray[np.bool_]) -> Reach:
        """The same reach with the receivers' hosts and states at delivery."""
        return Reach(self.epoch, self.topologies, self.labels, self.src_node, node, up)

    def recv_label(self, e: int) -> NDArray[np.int64]:
        """Per receiver: the component of its host in epoch ``e`` (``-1``: cannot hear)."""
        assert self.recv_node is not None and self.recv_up is not None
        lab = self.labels[e][self.recv_node]
        return np.where(self.recv_up, lab, -1)


def _concat_reach(parts: Sequence[Reach]) -> Reach:
    topologies: list[Topology] = []
    labels: list[NDArray[np.int64]] = []
    epochs = []
    for p in parts:
        epochs.append(p.epoch + len(topologies))
        topologies.extend(p.topologies)
        labels.extend(p.labels)
    last = parts[-1]
    return Reach(
        np.concatenate(epochs),
        tuple(topologies),
        tuple(labels),
        np.concatenate([p.src_node for p in parts]),
        last.recv_node,
        last.recv_up,
    )


def _adjacent_pairs(
    topology: Topology, src: NDArray[np.int64], ks: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(message, receiver)`` for messages ``ks`` sent by nodes ``src`` to their neighbours."""
    adj = topology.adjacency
    deg = np.diff(adj.indptr).astype(_I64)[src]
    msg = np.repeat(ks, deg)
    recv = adj.indices[ranges(adj.indptr[src], deg)].astype(_I64)
    return msg, recv


def _adjacent_best(
    topology: Topology, src: NDArray[np.int64], rank: NDArray[np.int64], n_recv: int
) -> NDArray[np.int64]:
    """Per receiver node, the largest ``rank`` among messages its neighbours sent (-1: none)."""
    node = np.full(topology.n, -1, dtype=_I64)
    np.maximum.at(node, src, rank)
    adj = topology.adjacency
    vals = node[adj.indices]
    deg = np.diff(adj.indptr)
    top = np.full(n_recv, -1, dtype=_I64)
    has = deg > 0
    if vals.size:
        red = np.maximum.reduceat(vals, adj.indptr[:-1][has])
        top[np.flatnonzero(has)] = red
    return top


@dataclass(frozen=True, eq=False)
class Batch:
    """Messages of one type delivered in one round.

    ``src`` and ``dst`` are agent indices within the type's sender and receiver kinds (``dst``
    is ``-1`` for broadcasts; see ``scope``). ``fields[name][k]`` is message ``k``'s field;
    records of message ``k`` are ``items[name][offsets[k]:offsets[k + 1]]``.

    ``shared`` is set when the records travel by reference (:class:`SharedItems`); ``items``
    then materialises them on first access (costly: prefer ``shared`` or :meth:`records`).
    ``topology`` and ``n_receivers`` (set by the engine) tell who heard a broadcast, and
    ``reach`` (:class:`Reach`, only on a network that can degrade) who could hear it there:
    :meth:`heard` and :meth:`best_heard` honour it, so algorithms should find a broadcast's
    hearers through them rather than assume everyone heard it.
    """

    type: MessageType
    scope: Scope
    src: NDArray[np.int64]
    dst: NDArray[np.int64]
    fields: Mapping[str, NDArray[Any]]
    items: Mapping[str, NDArray[Any]]
    offsets: NDArray[np.int64]
    shared: SharedItems | None = None
    topology: Topology | None = None
    n_receivers: int = -1
    reach: Reach | None = None

    def __len__(self) -> int:
        return int(self.src.shape[0])

    @cached_property
    def counts(self) -> NDArray[np.int64]:
        """Records per message (computed once: a batch does not change)."""
        return np.diff(self.offsets)

    def item_message(self) -> NDArray[np.int64]:
        """For every record, the index of the message that carries it."""
        return segment_ids(self.counts)

    def records(self, k: int) -> dict[str, NDArray[Any]]:
        """The records of message ``k`` by item field name."""
        if self.shared is not None:
            return self.shared.records(k)
        a, b = int(self.offsets[k]), int(self.offsets[k + 1])
        return {name: v[a:b] for name, v in self.items.items()}

    @classmethod
    def empty(
        cls,
        mtype: MessageType,
        scope: Scope = "unicast",
        *,
        topology: Topology | None = None,
        n_receivers: int = -1,
    ) -> Batch:
        """A batch with no messages (what the inbox returns for a type nobody sent)."""
        z = np.zeros(0, dtype=_I64)
        return cls(
            mtype,
            scope,
            z,
            z,
            {f.name: np.zeros(0, dtype=_DTYPES[f.kind]) for f in mtype.fields},
            {f.name: np.zeros(0, dtype=_DTYPES[f.kind]) for f in mtype.items},
            np.zeros(1, dtype=_I64),
            None,
            topology,
            n_receivers,
        )

    def select(self, mask: NDArray[np.bool_]) -> Batch:
        """The messages where ``mask`` is true (used by channels that lose messages)."""
        keep = np.flatnonzero(mask)
        if len(keep) == len(self):  # every message: the batch itself (batches do not change)
            return self
        if self.shared is not None:
            counts = self.counts[keep]
            offsets = _offsets(counts)
            shared: SharedItems | None = self.shared.take(keep)
            items: Mapping[str, NDArray[Any]] = _LazyItems(shared)  # type: ignore[arg-type]
        elif not self.items:  # no records: every offset is 0
            shared = None
            offsets = np.zeros(len(keep) + 1, dtype=_I64)
            items = self.items
        else:
            shared = None
            counts = self.counts[keep]
            offsets = _offsets(counts)
            starts = self.offsets[keep]
            item_keep = ranges(starts, counts)  # positions of the kept records
            items = {k: v[item_keep] for k, v in self.items.items()}
        return Batch(
            self.type,
            self.scope,
            self.src[keep],
            self.dst[keep],
            {k: v[keep] for k, v in self.fields.items()},
            items,
            offsets,
            shared,
            self.topology,
            self.n_receivers,
            None if self.reach is None else self.reach.take(keep),
        )

    # ------------------------------------------------------------------ who heard what
    def _n_recv(self) -> int:
        if self.n_receivers >= 0:
            return self.n_receivers
        return int(self.dst.max()) + 1 if len(self) and self.scope == "unicast" else 0

    def _same_kind(self) -> bool:
        return self.type.sender is self.type.receiver

    def heard(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Every delivery as ``(message index, receiver index)`` pairs.

        Unicast: the addressee; ``neighbours``: the sender's topology neighbours; ``all``: every
        agent of the receiving kind except the sender itself. (On the complete network a
        broadcast is heard by ``n - 1`` robots: prefer :meth:`best_heard` at scale.)
        """
        k = len(self)
        if self.scope == "unicast":
            return np.arange(k, dtype=_I64), self.dst.copy()
        n_recv = self._n_recv()
        if self.reach is not None:
            return self._heard_reach(self.reach)
        if self.scope == "neighbours" and self.topology is not None and not self.topology.complete:
            return _adjacent_pairs(self.topology, self.src, np.arange(k, dtype=_I64))
        msg = np.repeat(np.arange(k, dtype=_I64), n_recv)
        recv = np.tile(np.arange(n_recv, dtype=_I64), k)
        if self._same_kind() or self.scope == "neighbours":
            own = recv == np.repeat(self.src, n_recv)
            msg, recv = msg[~own], recv[~own]
        return msg, recv

    def _heard_reach(self, reach: Reach) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        msgs, recvs = [], []
        excl_self = self._same_kind() or self.scope == "neighbours"
        for e in np.unique(reach.epoch).tolist():
            ks = np.flatnonzero(reach.epoch == e).astype(_I64)
            topo = reach.topologies[e]
            rl = reach.recv_label(e)
            if self.scope == "neighbours" and not topo.complete:
                msg, recv = _adjacent_pairs(topo, self.src[ks], ks)
                ok = rl[recv] >= 0
                msg, recv = msg[ok], recv[ok]
            else:
                sl = reach.labels[e][reach.src_node[ks]]
                order = np.argsort(rl, kind="stable")
                srt = rl[order]
                lo = np.searchsorted(srt, sl, side="left")
                hi = np.searchsorted(srt, sl, side="right")
                hi = np.where(sl >= 0, hi, lo)
                cnt = hi - lo
                msg = np.repeat(ks, cnt)
                recv = order[ranges(lo, cnt)].astype(_I64)
            if excl_self:
                own = recv == self.src[msg]
                msg, recv = msg[~own], recv[~own]
            msgs.append(msg)
            recvs.append(recv)
        if not msgs:
            return np.zeros(0, dtype=_I64), np.zeros(0, dtype=_I64)
        msg, recv = np.concatenate(msgs), np.concatenate(recvs)
        order = np.argsort(msg, kind="stable")
        return msg[order], recv[order]

    def _best_reach(self, reach: Reach, rank: NDArray[np.int64], n_recv: int) -> NDArray[np.int64]:
        top = np.full(n_recv, -1, dtype=_I64)
        excl_self = self._same_kind() or self.scope == "neighbours"
        for e in np.unique(reach.epoch).tolist():
            ks = np.flatnonzero(reach.epoch == e)
            topo = reach.topologies[e]
            rl = reach.recv_label(e)
            src, rk = self.src[ks], rank[ks]
            if self.scope == "neighbours" and not topo.complete:
                t = _adjacent_best(topo, src, rk, n_recv)
                t[rl < 0] = -1
            else:
                sl = reach.labels[e][reach.src_node[ks]]
                n_lab = int(max(sl.max(initial=-1), rl.max(initial=-1))) + 1
                first = np.full(n_lab + 1, -1, dtype=_I64)  # slot n_lab: label -1
                np.maximum.at(first, sl, rk)
                rl_i = np.where(rl >= 0, rl, n_lab)
                t = first[rl_i]
                if excl_self:
                    # the best message's own sender hears the best from anyone else instead
                    is_first = rk == first[sl]
                    first_src = np.full(n_lab + 1, -1, dtype=_I64)
                    first_src[sl[is_first]] = src[is_first]
                    other = src != first_src[sl]
                    second = np.full(n_lab + 1, -1, dtype=_I64)
                    np.maximum.at(second, sl[other], rk[other])
                    mine = np.arange(n_recv, dtype=_I64) == first_src[rl_i]
                    t = np.where(mine, second[rl_i], t)
                t[rl < 0] = -1
            top = np.maximum(top, t)
        return top

    def best_heard(self, key: ArrayLike) -> NDArray[np.int64]:
        """For every receiver, the index of the heard message with the largest ``key``.

        ``key`` has one number per message (ties: the lower message index wins); the result has
        one entry per agent of the receiving kind, ``-1`` where nothing was heard. Costs
        ``O(messages + receivers)`` on the complete network and ``O(edges)`` elsewhere.

        Examples
        --------
        >>> from coalform.network.engine import Engine
        >>> from coalform.network.message import message_type
        >>> t = message_type("t", AgentKind.ROBOT, AgentKind.ROBOT, fields={"x": "int"})
        >>> eng = Engine(n_robots=3, n_tasks=0, n_services=0)
        >>> eng.broadcast(t, [0, 2], scope="neighbours", fields={"x": [1, 2]})
        >>> eng.deliver().get(t).best_heard([1.0, 2.0]).tolist()
        [1, 1, 0]
        """
        k = len(self)
        n_recv = self._n_recv()
        best = np.full(n_recv, -1, dtype=_I64)
        if k == 0 or n_recv == 0:
            return best
        key_a = np.asarray(key, dtype=float).reshape(-1)
        if key_a.shape[0] != k:
            raise ValueError(f"best_heard: {key_a.shape[0]} keys for {k} messages")
        # rank: 0..k-1, larger key first-class; among equal keys the lower index ranks higher
        order = np.lexsort((-np.arange(k), key_a))
        rank = np.empty(k, dtype=_I64)
        rank[order] = np.arange(k, dtype=_I64)
        if self.scope == "unicast":
            top = np.full(n_recv, -1, dtype=_I64)
            np.maximum.at(top, self.dst, rank)
        elif self.reach is not None:
            top = self._best_reach(self.reach, rank, n_recv)
        else:
            excl_self = self._same_kind() or self.scope == "neighbours"
            sparse = (
                self.scope == "neighbours"
                and self.topology is not None
                and not self.topology.complete
            )
            n_nodes = n_recv if excl_self else 0
            if sparse:
                assert self.topology is not None
                top = _adjacent_best(self.topology, self.src, rank, n_recv)
            elif excl_self:
                # everyone hears everyone but themselves: the best, or the second best for the
                # best message's own sender
                node = np.full(max(n_nodes, int(self.src.max()) + 1), -1, dtype=_I64)
                np.maximum.at(node, self.src, rank)
                node = node[:n_nodes]
                first = int(np.argmax(node))
                second_vals = node.copy()
                second_vals[first] = -1
                top = np.full(n_recv, node[first], dtype=_I64)
                top[first] = second_vals.max() if n_recv > 1 else -1
            else:
                top = np.full(n_recv, rank.max(), dtype=_I64)
        ok = top >= 0
        best[ok] = order[top[ok]]
        return best


@dataclass(frozen=True, eq=False)
class Inbox:
    """Everything delivered at the end of one round, by message type name."""

    round: int
    batches: Mapping[str, Batch]
    topology: Topology | None = None
    sizes: Mapping[AgentKind, int] | None = None

    def get(self, mtype: MessageType) -> Batch:
        """The batch of ``mtype`` (an empty batch when none was delivered)."""
        batch = self.batches.get(mtype.name)
        if batch is not None:
            return batch
        n_recv = self.sizes[mtype.receiver] if self.sizes is not None else -1
        return Batch.empty(mtype, topology=self.topology, n_receivers=n_recv)

    def __contains__(self, mtype: object) -> bool:
        return isinstance(mtype, MessageType) and mtype.name in self.batches

    @property
    def empty(self) -> bool:
        """True when nothing was delivered."""
        return not any(len(b) for b in self.batches.values())


def concat_batches(parts: Sequence[Batch]) -> Batch:
    """One batch of the messages of ``parts`` (one type, one scope), in order."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    scopes = {p.scope for p in parts}
    if len(scopes) > 1:
        raise ValueError(
            f"{first.type.name}: posted with scopes {sorted(scopes)} in one round; use one"
            " message type per scope"
        )
    offsets = [np.zeros(1, dtype=_I64)]
    base = 0
    for p in parts:
        offsets.append(p.offsets[1:] + base)
        base += int(p.offsets[-1])
    shared: SharedItems | None = None
    if all(p.shared is not None for p in parts):
        shared = _concat_shared([p.shared for p in parts if p.shared is not None])
        items: Mapping[str, NDArray[Any]] = _LazyItems(shared)
    else:
        items = {k: np.concatenate([p.items[k] for p in parts]) for k in first.items}
    return Batch(
        first.type,
        first.scope,
        np.concatenate([p.src for p in parts]),
        np.concatenate([p.dst for p in parts]),
        {k: np.concatenate([p.fields[k] for p in parts]) for k in first.fields},
        items,
        np.concatenate(offsets),
        shared,
        first.topology,
        first.n_receivers,
        _concat_reach([p.reach for p in parts if p.reach is not None])
        if all(p.reach is not None for p in parts)
        else None,
    )

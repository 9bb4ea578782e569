"""How an algorithm's messages travel: the named policy ``transport = raw | reliable`` of the
paper's algorithms (``grape``, ``grape-paper``, ``rachna``, ``rachna-dt``, ``sda-sco``,
``sda-m``).

``raw`` (default)
    the published protocol on the bare channel: a lost message is missing, a late one arrives
    late; the algorithm's own ``recovery`` rules are all it has.
``reliable``
    the same protocol over the network's reliable-delivery layer
    (:mod:`coalform.network.reliable`): acknowledgements, adaptive retransmission, duplicate
    suppression, custody on multi-hop networks, repeated broadcasts. The protocol's code is
    the same; only the object it posts and receives through changes: :func:`over` gives it a
    :class:`ReliableEngine`, on which one :meth:`~ReliableEngine.deliver` is one *step* of
    :class:`~coalform.network.reliable.ReliableTransport` (engine rounds until every unicast
    of the step is acknowledged or given up) and :attr:`~ReliableEngine.round` counts steps.
    The protocol therefore sees the rounds of the perfect network: without crashes every
    unicast arrives, once, in the round it was sent for, whatever the loss and delay.

What the layer does not make exact. A broadcast is not acknowledged: it is sent ``repeats``
times (``ReliableSpec.repeats``, 3), and a receiver that misses every copy misses it (at loss
``P`` on the complete network, ``P^3`` per receiver and broadcast). ``all`` broadcasts go
through the layer (:meth:`~coalform.network.reliable.ReliableTransport.broadcast`, copies of
the current step only); a ``neighbours`` broadcast, or one carrying records (GRAPE's state), is
not supported by the layer yet, so :class:`ReliableEngine` repeats it itself ``repeats`` times
in consecutive engine rounds and hands over every copy heard (GRAPE orders states by their
evolution numbers, so extra and late copies are harmless to it). Copies of a broadcast are in
the inbox as often as they were heard: receivers must be idempotent (SDA's ``sync`` keeps each
agent's latest report, its ``sold`` marks a robot sold). With crashes, a message to a robot
that is down is given up after ``ReliableSpec.retries`` resends and is simply missing, as on
the perfect network with that robot removed; the protocol's own recovery (timeouts, the final
roll call: :attr:`Engine.reliable <coalform.network.engine.Engine.reliable>` stays the
deployment's fact) handles it.

On the perfect deployment the layer passes through (``engine.reliable``): :func:`over` returns
the engine itself, and ``transport=reliable`` is byte for byte ``raw``.

The experiment grid's ``transport`` key (:mod:`coalform.experiments.grid_toml`) runs each such
algorithm under both, as ``<label>`` and ``<label>+reliable``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any, Literal, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coalform.algorithms.params import param
from coalform.errors import InvalidParameterError
from coalform.network.batch import Batch, Inbox, SharedItems, concat_batches
from coalform.network.engine import CommStats, Engine
from coalform.network.message import AgentKind, MessageType, message_type
from coalform.network.reliable import ReliableSpec, ReliableTransport, stamped
from coalform.network.topology import Topology

__all__ = [
    "SPEC",
    "TRANSPORTS",
    "ReliableEngine",
    "Transport",
    "check_transport",
    "over",
    "transport_param",
]

Transport = Literal["raw", "reliable"]
"""The transports of the paper's algorithms (see the module docstring)."""
TRANSPORTS: tuple[str, ...] = get_args(Transport)


def transport_param() -> Transport:
    """The ``transport`` field of the paper's algorithms' parameters (``raw`` by default).

    Examples
    --------
    >>> import dataclasses
    >>> @dataclasses.dataclass(frozen=True)
    ... class Demo:
    ...     transport: Transport = transport_param()
    >>> dataclasses.fields(Demo)[0].metadata["doc"].split(":")[0]
    'raw (default)'
    """
    return param(
        "raw",
        doc="raw (default): the published protocol on the bare channel; reliable: the same "
        "messages over the network's reliable-delivery layer (acknowledged, retransmitted, "
        "deduplicated; custody on multi-hop networks), so a lost message only delays",
    )


def check_transport(transport: str) -> None:
    """Raise :class:`~coalform.errors.InvalidParameterError` unless ``transport`` is one of
    :data:`TRANSPORTS`.

    Examples
    --------
    >>> check_transport("reliable")
    >>> check_transport("tcp")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: parameter transport: must be one of raw, reliable, ...
    """
    if transport not in TRANSPORTS:
        reason = f"must be one of {', '.join(TRANSPORTS)}, got {transport!r}"
        raise InvalidParameterError(
            f"parameter transport: {reason}", param="transport", value=transport, reason=reason
        )


SPEC = ReliableSpec(retries=10)
"""How the paper's algorithms use the layer: its defaults (timeout 4 rounds, adapting to the
longest round trip; 3 repeats per broadcast; custody on multi-hop networks, 3 resends per hop)
with 10 resends per unicast before it is given up. On the complete network at loss 0.1 a
sending's round trip fails with probability 0.19, so a live receiver is given up with
probability ``0.19^11``, about 1e-8 per message; a message to a crashed robot costs at most
11 timeouts of its step."""


def over(engine: Engine, transport: str, spec: ReliableSpec = SPEC) -> Engine:
    """The engine a protocol posts and receives through under ``transport``: ``engine`` itself
    for ``raw``, and for ``reliable`` too on the perfect deployment (``engine.reliable``: the
    layer would pass through); else a :class:`ReliableEngine` over it.

    Examples
    --------
    >>> eng = Engine(n_robots=3, n_tasks=1, n_services=1)
    >>> over(eng, "reliable") is eng  # the perfect network: nothing to add
    True
    """
    check_transport(transport)
    if transport == "raw" or engine.reliable:
        return engine
    return ReliableEngine(engine, spec)


class ReliableEngine(Engine):
    """The engine as a protocol sees it when its messages travel over the reliable layer (see
    the module docstring). It posts nothing itself: every copy and acknowledgement goes
    through the wrapped engine, which counts it; :meth:`stats` are that engine's.

    Parameters
    ----------
    engine
        The run's engine (on an unreliable deployment).
    spec
        The layer's timeouts, retries, repeats and custody.

    Examples
    --------
    >>> from coalform.network.model import Network
    >>> from coalform.network.channel import ChannelSpec
    >>> from coalform.network.message import message_type
    >>> import numpy as np
    >>> ping = message_type("ping", AgentKind.ROBOT, AgentKind.ROBOT, fields={"x": "int"})
    >>> topo = Topology(3)
    >>> net = Network(topo, channel=ChannelSpec(loss=0.5), channel_rng=np.random.default_rng(0))
    >>> eng = ReliableEngine(Engine(n_robots=3, n_tasks=0, n_services=0, topology=topo,
    ...                             network=net))
    >>> eng.send(ping, src=[0, 1], dst=[2, 2], fields={"x": [7, 8]})
    >>> sorted(eng.deliver().get(ping).fields["x"].tolist()), eng.round  # one step
    ([7, 8], 1)
    """

    def __init__(self, engine: Engine, spec: ReliableSpec = SPEC) -> None:
        # (no Engine.__init__: this is a view; every call below goes to the wrapped engine)
        self.inner = engine
        self.transport = ReliableTransport(engine, spec, passthrough=False)
        self.sizes = engine.sizes
        self._steps = 0
        self._posted = False  # something went to the layer this step
        # the layer keeps one message per (type, sender, receiver) and step; a protocol may
        # send several (SDA: a task's requests for several robots of one home agent), so the
        # k-th of a pair travels as type "<name>#k" and the inbox restores name and order
        self._keys: dict[str, list[Any]] = {}  # per type: the step's (src, dst) keys, in order
        self._variant: dict[str, tuple[MessageType, int]] = {}  # "<name>#k" -> (type, k)
        self._repeat: list[tuple[MessageType, Any, dict[str, Any]]] = []

    # -------------------------------------------------------------- what the protocol reads
    @property
    def round(self) -> int:
        """Steps completed (the protocol's rounds)."""
        return self._steps

    @property
    def topology(self) -> Topology:
        """The wrapped engine's current links."""
        return self.inner.topology

    @property
    def reliable(self) -> bool:
        """The deployment's fact (False here: the layer does not make the network perfect)."""
        return self.inner.reliable

    @property
    def idle(self) -> bool:
        """True when nothing was posted since the last step (a step ends with every unicast
        acknowledged or given up; copies still in flight belong to finished steps, and the
        layer drops them), as the perfect engine is idle when nothing is queued."""
        return not (self._posted or self._repeat)

    def host(self, kind: AgentKind, index: ArrayLike) -> Any:
        """The wrapped engine's hosts."""
        return self.inner.host(kind, index)

    def rehost(self, kind: AgentKind, index: ArrayLike, robot: ArrayLike) -> None:
        """Re-host agents on the wrapped engine."""
        self.inner.rehost(kind, index, robot)

    def observe(self, callback: Callable[[Batch, Any], None]) -> None:
        """Observe the wrapped engine (every copy and acknowledgement)."""
        self.inner.observe(callback)

    @contextmanager
    def compute(self, kind: AgentKind, work: ArrayLike | None = None) -> Iterator[None]:
        """Time a phase on the wrapped engine."""
        with self.inner.compute(kind, work):
            yield

    def stats(self) -> CommStats:
        """The wrapped engine's counters."""
        return self.inner.stats()

    # -------------------------------------------------------------- posting and the step
    def send(
        self,
        mtype: MessageType,
        src: ArrayLike,
        dst: ArrayLike,
        *,
        fields: Mapping[str, ArrayLike] | None = None,
        items: Mapping[str, ArrayLike] | None = None,
        counts: ArrayLike | None = None,
        hop_retries: int | None = None,
    ) -> None:
        """Post unicasts for this step (acknowledged, resent, deduplicated by the layer;
        custody is the layer's choice, so ``hop_retries`` must be None)."""
        if hop_retries is not None:
            raise ValueError(f"{mtype.name}: the reliable transport chooses custody itself")
        s_a, d_a = np.broadcast_arrays(np.asarray(src, dtype=np.int64), np.asarray(dst, np.int64))
        s_a, d_a = s_a.reshape(-1), d_a.reshape(-1)
        k = len(s_a)
        if not k:
            return
        keys = s_a * self.sizes[mtype.receiver] + d_a
        before = self._keys.setdefault(mtype.name, [])
        prior = np.concatenate(before) if before else np.zeros(0, dtype=np.int64)
        before.append(keys)
        ordinal = _occurrence(keys, prior)
        f = {n: np.broadcast_to(np.asarray(v), (k,)) for n, v in (fields or {}).items()}
        cnt = None if counts is None else np.broadcast_to(np.asarray(counts, np.int64), (k,))
        starts = None if cnt is None else np.concatenate([[0], np.cumsum(cnt)])
        for o in np.unique(ordinal).tolist():
            at = np.flatnonzero(ordinal == o)
            sub_items, sub_counts = None, None
            if items is not None and cnt is not None and starts is not None:
                per = np.concatenate([np.arange(starts[i], starts[i + 1]) for i in at])
                sub_items = {n: np.asarray(v).reshape(-1)[per] for n, v in items.items()}
                sub_counts = cnt[at]
            self.transport.send(
                self._ordinal_type(mtype, o),
                s_a[at],
                d_a[at],
                fields={n: v[at] for n, v in f.items()},
                items=sub_items,
                counts=sub_counts,
            )
        self._posted = True

    def broadcast(
        self,
        mtype: MessageType,
        src: ArrayLike,
        *,
        scope: Literal["neighbours", "all"] = "all",
        fields: Mapping[str, ArrayLike] | None = None,
        items: Mapping[str, ArrayLike] | None = None,
        counts: ArrayLike | None = None,
        shared: SharedItems | None = None,
    ) -> None:
        """Post broadcasts for this step: ``all`` ones with fields only through the layer
        (repeated), the others repeated here (see the module docstring)."""
        if scope == "all" and items is None and shared is None:
            self.transport.broadcast(mtype, src, fields=fields)
            self._posted = True
            return
        kw = {"scope": scope, "fields": fields, "items": items, "counts": counts}
        self._repeat.append((mtype, src, {**kw, "shared": shared}))

    def deliver(self) -> Inbox:
        """End the step: the repeated broadcasts' rounds, then the layer's step; the inbox of
        everything the step delivered."""
        got: dict[str, list[Batch]] = {}
        pending, self._repeat = self._repeat, []
        for _ in range(self.transport.spec.repeats if pending else 0):
            for mtype, src, kw in pending:
                self.inner.broadcast(mtype, src, **kw)
            for name, batch in self.inner.deliver().batches.items():
                if len(batch):
                    got.setdefault(name, []).append(batch)
        if self._posted or not pending:  # (a step with nothing posted still takes a round)
            for name, batch in self._in_posting_order(self.transport.exchange()).items():
                got.setdefault(name, []).append(batch)
        self._posted = False
        self._keys = {}
        step, self._steps = self._steps, self._steps + 1
        batches = {name: concat_batches(parts) for name, parts in got.items()}
        return Inbox(step, batches, self.inner.topology, self.inner.sizes)

    def _ordinal_type(self, mtype: MessageType, k: int) -> MessageType:
        """``mtype`` for the first message of a pair in a step, ``"<name>#k"`` for the k-th
        after it (same kinds, fields and records: the same size)."""
        if k == 0:
            return mtype
        variant = _ordinal_variant(mtype, k)
        self._variant[variant.name] = (mtype, k)
        return variant

    def _in_posting_order(self, inbox: Inbox) -> dict[str, Batch]:
        """The step's unicasts under their own type names, each batch in posting order (as
        the perfect engine delivers them); broadcasts as they came."""
        groups: dict[str, list[tuple[int, Batch]]] = {}
        for name, batch in inbox.batches.items():
            mtype, k = self._variant.get(name, (batch.type, 0))
            groups.setdefault(mtype.name, []).append((k, batch))
        out: dict[str, Batch] = {}
        for base, parts in groups.items():
            posted = self._keys.get(base)
            if posted is None or parts[0][1].scope != "unicast":
                out[base] = concat_batches([b for _, b in parts])
                continue
            keys = np.concatenate(posted)
            ordinal = _occurrence(keys, np.zeros(0, dtype=np.int64))
            slot = {
                (int(o), int(key)): i for i, (o, key) in enumerate(zip(ordinal, keys, strict=True))
            }
            pieces, index = [], []
            for k, b in parts:
                n_recv = self.sizes[b.type.receiver]
                got = b.src * n_recv + b.dst
                index.append(np.array([slot[(k, int(g))] for g in got.tolist()], np.int64))
                base_type = stamped(self._variant[b.type.name][0]) if k else b.type
                pieces.append(dataclasses.replace(b, type=base_type))
            merged = concat_batches(pieces)
            out[base] = _permuted(merged, np.argsort(np.concatenate(index), kind="stable"))
        return out

    def gave_up(self, mtype: MessageType) -> tuple[Any, Any]:
        """``(src, dst)`` of the last step's unicasts of ``mtype`` never acknowledged."""
        return self.transport.gave_up(mtype)


def _occurrence(keys: NDArray[np.int64], prior: NDArray[np.int64]) -> NDArray[np.int64]:
    """How many times each ``keys[i]`` occurred before it: in ``prior``, then in ``keys[:i]``.

    Examples
    --------
    >>> _occurrence(np.array([5, 7, 5, 5]), np.array([7])).tolist()
    [0, 1, 1, 2]
    """
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    start = np.flatnonzero(np.concatenate([[True], sk[1:] != sk[:-1]]))
    run = np.arange(len(sk)) - np.repeat(start, np.diff(np.append(start, len(sk))))
    within = np.empty(len(keys), dtype=np.int64)
    within[order] = run
    if len(prior):
        u, c = np.unique(prior, return_counts=True)
        pos = np.searchsorted(u, keys)
        hit = (pos < len(u)) & (u[np.minimum(pos, len(u) - 1)] == keys)
        within += np.where(hit, c[np.minimum(pos, len(u) - 1)], 0)
    return within


@functools.lru_cache(maxsize=256)
def _ordinal_variant(mtype: MessageType, k: int) -> MessageType:
    fields: dict[str, Any] = {f.name: f.kind for f in mtype.fields}
    items: dict[str, Any] = {f.name: f.kind for f in mtype.items}
    return message_type(
        f"{mtype.name}#{k}",
        mtype.sender,
        mtype.receiver,
        fields=fields,
        items=items or None,
        doc=f"{mtype.doc} (the {k + 1}-th of one sender to one receiver in a step)",
    )


def _permuted(batch: Batch, order: NDArray[np.int64]) -> Batch:
    """A unicast batch (records not shared) with its messages in ``order``."""
    counts = batch.counts[order]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    starts = batch.offsets[order]
    pos = np.repeat(starts - offsets[:-1], counts) + np.arange(int(offsets[-1]), dtype=np.int64)
    return dataclasses.replace(
        batch,
        src=batch.src[order],
        dst=batch.dst[order],
        fields={k: v[order] for k, v in batch.fields.items()},
        items={k: v[pos] for k, v in batch.items.items()},
        offsets=offsets,
    )

"""Reliable delivery over the engine: acknowledgements, retransmission with an adaptive timeout,
duplicate suppression, hop-by-hop custody and repeated broadcasts, for any algorithm.

A protocol written in *steps* posts its logical messages of a step on a
:class:`ReliableTransport` (vectorised batches, as on the :class:`~coalform.network.engine.Engine`)
and calls :meth:`ReliableTransport.exchange`, which runs engine rounds until every unicast of
the step is acknowledged or given up, and returns one :class:`~coalform.network.batch.Inbox`
holding the first copy of every message delivered in the step. Everything goes through the
engine, which counts every copy and every acknowledgement as it counts any message.

How a step travels (``spec`` is a :class:`ReliableSpec`):

* every message carries the step number (a 4-byte ``step`` field added to its type by
  :func:`stamped`); its receiver **acknowledges every copy** with an ``ack-xy`` message (``x``,
  ``y`` the receiver's and the sender's kinds; 20 bytes: ``step`` and the type's ``code``) and
  keeps the first copy of each ``(type, sender, receiver)`` of the step: **duplicates** and
  late copies of older steps are dropped, so receivers act once per step, on the first copies,
  whatever order the copies arrived in;
* the sender **retransmits** an unacknowledged message every ``rto`` rounds, at most
  ``spec.retries`` times. The timeout **adapts**: at the start of every step it is
  ``max(spec.rto, rtt + 1)``, ``rtt`` being the longest round trip timed so far on messages
  acknowledged at their first sending (Karn's rule), so a delay once seen causes no spurious
  resends afterwards;
* a message still unacknowledged after its last timeout is **given up**
  (:meth:`ReliableTransport.gave_up`): its receiver is presumably down or cut off, which is for
  the protocol to act on;
* on a multi-hop network unicasts and acknowledgements may travel with **custody transfer**
  (``spec.transport``; :meth:`Engine.send` with ``hop_retries``,
  :meth:`~coalform.network.model.Network.custody_unicast`): every radio hop is acknowledged
  (``custody-ack``) and resent up to ``hop_retries`` times within the round, so a message
  over ``h`` hops at loss ``P`` arrives with probability ``(1 - P^(R+1))^h`` per sending;
* a **broadcast** (scope ``all``) is sent ``repeats`` times, ``rto`` rounds apart (a loss burst
  at the sender's radio does not swallow every copy); it is not acknowledged, and the step
  lasts until delayed copies of its last repeat are in (``rtt - 1`` rounds after it). Every
  copy heard is in the inbox (receivers read them with ``Batch.heard()``; repeated copies are
  harmless there);
* the step ends when every unicast is acknowledged or given up, and every broadcast's repeats
  are in; no round of a step runs at or past :attr:`ReliableTransport.deadline`.

**Pass-through.** With ``passthrough=True`` (default: when ``engine.reliable``, the perfect
deployment, where nothing can be lost, delayed or crash) the transport adds nothing: messages go
to the engine unstamped, unacknowledged and once, :meth:`~ReliableTransport.exchange` is one
:meth:`Engine.deliver`, and nothing is ever given up. A protocol written on the transport then
costs, on the perfect network, exactly what it costs written on the engine.

Costs, per unicast of a step over ``h`` hops at loss ``P`` per hop (end to end: ``R`` absent):
``E[copies] = sum_{a=0}^{retries} q^a`` with ``q`` the probability that a sending's round trip
fails (end to end ``1 - (1 - P)^(2h)``), each copy ``max(1, h)`` transmissions when it arrives
(the hops it made, if lost); one acknowledgement per copy received. Custody adds per hop and
copy ``E[min(Geometric((1 - P)^2), R + 1)]`` data transmissions and one ``custody-ack`` per copy
received by the next robot. A broadcast costs ``repeats`` times its engine cost.

Examples
--------
>>> from coalform.network.engine import Engine
>>> from coalform.network.message import AgentKind, message_type
>>> ping = message_type("ping", AgentKind.ROBOT, AgentKind.ROBOT, fields={"x": "int"})
>>> eng = Engine(n_robots=3, n_tasks=0, n_services=0)
>>> tr = ReliableTransport(eng, ReliableSpec(), passthrough=False)
>>> tr.send(ping, src=[0, 1], dst=[2, 2], fields={"x": [7, 8]})
>>> inbox = tr.exchange()
>>> inbox.get(ping).fields["x"].tolist(), eng.stats().bytes_by_type
([7, 8], {'ping': 40, 'ack-rr': 40})
>>> tr.gave_up(ping)[0].tolist(), eng.round  # all acknowledged; message round, ack round
([], 2)
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coalform.errors import InvalidParameterError
from coalform.network.batch import Batch, Inbox, concat_batches
from coalform.network.engine import Engine
from coalform.network.message import AgentKind, FieldKind, MessageType, message_type
from coalform.network.topology import Topology

__all__ = ["ReliableSpec", "ReliableTransport", "ack_type", "stamped"]

_I64 = np.int64

Transport = Literal["auto", "custody", "end-to-end"]


@dataclass(frozen=True)
class ReliableSpec:
    """How a :class:`ReliableTransport` delivers: one validated value.

    Parameters
    ----------
    rto
        Rounds a sender waits for an acknowledgement before resending (the timeout's floor;
        it adapts upwards to the longest round trip seen).
    retries
        Resends of an unacknowledged unicast before it is given up (0: send once, wait, give
        up).
    repeats
        Sendings of each broadcast, ``rto`` rounds apart.
    transport
        How unicasts travel: ``"custody"`` hop by hop with custody transfer, ``"end-to-end"``
        over the whole route, ``"auto"`` custody on a multi-hop network and end to end on the
        complete one (where a route is one hop and the hop acknowledgement would only repeat
        the receiver's).
    hop_retries
        Custody transfer: resends per radio hop (3: IEEE 802.15.4's ``macMaxFrameRetries``).

    Examples
    --------
    >>> from coalform.network.topology import Topology
    >>> ReliableSpec().hop_retries_on(Topology(4)) is None  # complete: end to end
    True
    >>> ReliableSpec(transport="custody").hop_retries_on(Topology(4))
    3
    """

    rto: int = 4
    retries: int = 40
    repeats: int = 3
    transport: Transport = "auto"
    hop_retries: int = 3

    def __post_init__(self) -> None:
        for name in ("rto", "repeats"):
            if getattr(self, name) < 1:
                raise InvalidParameterError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("retries", "hop_retries"):
            if getattr(self, name) < 0:
                raise InvalidParameterError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.transport not in ("auto", "custody", "end-to-end"):
            raise InvalidParameterError(
                f"transport must be auto, custody or end-to-end, got {self.transport!r}"
            )

    def hop_retries_on(self, topology: Topology) -> int | None:
        """The ``hop_retries`` for :meth:`Engine.send` on ``topology`` (``None``: end to end)."""
        custody = self.transport == "custody" or (
            self.transport == "auto" and not topology.complete
        )
        return self.hop_retries if custody else None


@functools.lru_cache(maxsize=512)
def stamped(mtype: MessageType) -> MessageType:
    """``mtype`` with the 4-byte ``step`` number the transport fills in (same name, kinds and
    records; ``mtype`` itself when it already has a ``step`` field).

    Examples
    --------
    >>> from coalform.network.message import message_type
    >>> join = message_type("join", AgentKind.ROBOT, AgentKind.SERVICE, fields={"mask0": "int"})
    >>> join.size(), stamped(join).size(), stamped(join).name
    (16, 20, 'join')
    """
    if any(f.name == "step" for f in mtype.fields):
        return mtype
    fields: dict[str, FieldKind] = {f.name: f.kind for f in mtype.fields}
    items: dict[str, FieldKind] = {f.name: f.kind for f in mtype.items}
    return message_type(
        mtype.name,
        mtype.sender,
        mtype.receiver,
        fields={**fields, "step": "int"},
        items=items or None,
        doc=mtype.doc + " (+ step number)",
    )


@functools.lru_cache(maxsize=64)
def ack_type(sender: AgentKind, receiver: AgentKind, prefix: str = "") -> MessageType:
    """The acknowledgement a ``sender``-kind agent returns to a ``receiver``-kind one, named
    ``{prefix}ack-xy`` (the kinds' initials): the step and the acknowledged type's code, 20
    bytes.

    Examples
    --------
    >>> ack_type(AgentKind.SERVICE, AgentKind.ROBOT, "sf-").name, ack_type(AgentKind.ROBOT,
    ...     AgentKind.TASK).size()
    ('sf-ack-sr', 20)
    """
    return message_type(
        f"{prefix}ack-{sender.value[0]}{receiver.value[0]}",
        sender,
        receiver,
        fields={"step": "int", "code": "int"},
        doc=f"{sender.value} -> {receiver.value}: acknowledges a message by its step and type code",
    )


@dataclass
class _Outgoing:
    """One batch of logical unicasts of the current step and its delivery state."""

    mtype: MessageType
    src: NDArray[np.int64]
    dst: NDArray[np.int64]
    fields: dict[str, NDArray[Any]]
    items: dict[str, NDArray[Any]] | None
    counts: NDArray[np.int64] | None
    code: int
    acked: NDArray[np.bool_]
    attempts: NDArray[np.int64]
    due: NDArray[np.int64]
    sent: NDArray[np.int64]
    # no message is due for a (re)send before this round (a bound: kept exact when it passes)
    next_due: int = 0
    # every message acknowledged or given up (final: both only ever become true)
    finished: bool = False
    all_acked: bool = False  # every message acknowledged (final)


class ReliableTransport:
    """Reliable delivery of one protocol's steps over ``engine`` (see the module docstring).

    Parameters
    ----------
    engine
        The run's engine: every copy and acknowledgement is posted and counted there.
    spec
        Timeouts, retries, repeats and custody (default :class:`ReliableSpec`).
    passthrough
        ``True``: add nothing (the engine's raw delivery); ``False``: the reliable step;
        ``None`` (default): pass through exactly when ``engine.reliable``.
    ack_prefix
        Prefix of the acknowledgement types' names (``"sf-"``: ``sf-ack-sr``), so that a
        protocol's counters by type keep its own names.
    track
        ``(sender kind, receiver kind)`` pairs whose senders' every copy is noted per step
        (:meth:`heard`): silence detection.
    deadline
        No round of a step runs at or past it (the protocol's round cap; changeable between
        steps through :attr:`deadline`). Default: no limit.

    Attributes
    ----------
    step
        Steps exchanged so far (the step number the last step's messages carried).
    rtt
        The longest round trip timed so far, in rounds (Karn's rule).
    resent
        Retransmissions so far (copies after a message's first).
    hop_retries
        What unicasts use (``None``: end to end), fixed at construction from the topology.
    """

    def __init__(
        self,
        engine: Engine,
        spec: ReliableSpec | None = None,
        *,
        passthrough: bool | None = None,
        ack_prefix: str = "",
        track: tuple[tuple[AgentKind, AgentKind], ...] = (),
        deadline: int | None = None,
    ) -> None:
        self.engine = engine
        self.spec = spec if spec is not None else ReliableSpec()
        self.passthrough = engine.reliable if passthrough is None else bool(passthrough)
        self.ack_prefix = ack_prefix
        self.hop_retries = None if self.passthrough else self.spec.hop_retries_on(engine.topology)
        self.deadline = deadline if deadline is not None else np.iinfo(np.int64).max
        self.step = 0
        self.rtt = 0
        self.resent = 0
        self._codes: dict[str, int] = {}
        self._out: list[_Outgoing] = []
        self._bout: list[tuple[MessageType, NDArray[np.int64], dict[str, NDArray[Any]], int]] = []
        self._gave_up: dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}
        self._track = tuple(track)
        self._heard: dict[tuple[AgentKind, AgentKind], NDArray[np.bool_]] = {
            pair: np.zeros((engine.sizes[pair[1]], engine.sizes[pair[0]]), dtype=bool)
            for pair in self._track
        }

    # ------------------------------------------------------------------ posting
    def code(self, mtype: MessageType) -> int:
        """The number by which acknowledgements name ``mtype`` (by its name; stable per run)."""
        return self._codes.setdefault(mtype.name, len(self._codes))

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
        """Post unicasts ``src[k] -> dst[k]`` for the current step (arguments as
        :meth:`Engine.send`; scalars broadcast over the batch). Passing through, they go to the
        engine at once."""
        if self.passthrough:
            self.engine.send(mtype, src, dst, fields=fields, items=items, counts=counts)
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
        its = cnt = None
        if items is not None:
            if counts is None:
                raise ValueError(f"{mtype.name}: carries records, so counts are required")
            cnt = np.broadcast_to(np.asarray(counts, dtype=_I64), (k,)).copy()
            its = {name: np.asarray(v).reshape(-1) for name, v in items.items()}
        # a receiver keeps one copy per (sender, type, step), and an acknowledgement names
        # the pair: two unicasts of one type between one pair in one step would lose one
        n_recv = self.engine.sizes[mtype.receiver]
        keys = [src_a * n_recv + dst_a]
        keys += [o.src * n_recv + o.dst for o in self._out if o.mtype.name == mtype.name]
        flat = np.concatenate(keys) if len(keys) > 1 else keys[0]
        if len(np.unique(flat)) < len(flat):
            raise ValueError(
                f"{mtype.name}: two unicasts between one pair of agents in one step (a receiver "
                "keeps one copy per sender and step): merge them into one message"
            )
        now = self.engine.round
        self._out.append(
            _Outgoing(
                stamped(mtype),
                src_a,
                dst_a,
                f,
                its,
                cnt,
                self.code(mtype),
                np.zeros(k, dtype=bool),
                np.zeros(k, dtype=_I64),
                np.full(k, now, dtype=_I64),
                np.zeros(k, dtype=_I64),
            )
        )

    def broadcast(
        self,
        mtype: MessageType,
        src: ArrayLike,
        *,
        fields: Mapping[str, ArrayLike] | None = None,
        repeats: int | None = None,
    ) -> None:
        """Post ``all`` broadcasts from every agent in ``src`` for the current step, each sent
        ``repeats`` times (default ``spec.repeats``; once when passing through)."""
        if self.passthrough:
            self.engine.broadcast(mtype, src, scope="all", fields=fields)
            return
        reps = self.spec.repeats if repeats is None else int(repeats)
        if reps < 1:
            raise ValueError(f"{mtype.name}: repeats must be >= 1, got {reps}")
        src_a = np.asarray(src, dtype=_I64).reshape(-1)
        if len(src_a):
            f = {k: np.asarray(v) for k, v in (fields or {}).items()}
            self._bout.append((stamped(mtype), src_a, f, reps))

    def multicast(
        self, mtype: MessageType, src: ArrayLike, *, fields: Mapping[str, ArrayLike]
    ) -> None:
        """Every sender in ``src`` tells every other agent of its own kind (``fields``: one
        value per sender). Reliably: acknowledged unicasts to the others. Passing through: one
        ``all`` broadcast on the complete network (one transmission reaches everyone), else the
        same unicasts (flooding would cost ``n`` transmissions)."""
        src_a = np.asarray(src, dtype=_I64).reshape(-1)
        if not len(src_a):
            return
        if mtype.sender is not mtype.receiver:
            raise ValueError(f"{mtype.name}: multicast is among agents of one kind")
        if self.passthrough and self.engine.topology.complete:
            self.engine.broadcast(mtype, src_a, scope="all", fields=fields)
            return
        n = self.engine.sizes[mtype.receiver]
        peers = np.arange(n, dtype=_I64)
        s = np.repeat(src_a, n)
        d = np.tile(peers, len(src_a))
        keep = s != d
        self.send(
            mtype,
            s[keep],
            d[keep],
            fields={k: np.repeat(np.asarray(v), n)[keep] for k, v in fields.items()},
        )

    # ------------------------------------------------------------------ the step
    def exchange(self) -> Inbox:
        """End the step: run rounds until every unicast posted since the last exchange is
        acknowledged or given up and every broadcast's repeats are in (or the deadline comes);
        return the first copy of every unicast delivered and every copy of every broadcast.
        Passing through: one :meth:`Engine.deliver`."""
        eng = self.engine
        if self.passthrough:
            return eng.deliver()
        self.step += 1
        step, retries = self.step, self.spec.retries
        rto = max(self.spec.rto, self.rtt + 1)
        outs, bouts = self._out, self._bout
        self._out, self._bout = [], []
        for o in outs:
            o.due[:] = eng.round
            o.next_due = eng.round
        got: dict[str, list[Batch]] = {}
        seen: dict[str, NDArray[np.int64]] = {}
        for h in self._heard.values():
            h[:] = False
        reps = max((b[3] for b in bouts), default=0)
        last_b = next_b = 0
        sent_b = 0
        sizes = eng.sizes
        while True:
            now = eng.round
            if now >= self.deadline:  # the round cap: whatever is unacknowledged is given up
                break
            for o in outs:
                if o.finished or now < o.next_due:
                    continue
                wait = ~o.acked & (o.attempts <= retries)
                go = wait & (o.due <= now)
                if not go.any():
                    o.next_due = int(o.due[wait].min()) if wait.any() else np.iinfo(_I64).max
                    continue
                o.next_due = now + rto  # (those not due now are due before: kept exact below)
                later = wait & ~go
                if later.any():
                    o.next_due = min(o.next_due, int(o.due[later].min()))
                self.resent += int((go & (o.attempts > 0)).sum())
                o.attempts[go] += 1
                o.due[go] = now + rto
                o.sent[go] = now
                f = {k: v[go] for k, v in o.fields.items()}
                f["step"] = np.full(int(go.sum()), step, dtype=_I64)
                if o.items is not None and o.counts is not None:
                    per = np.repeat(go, o.counts)
                    eng.send(
                        o.mtype,
                        o.src[go],
                        o.dst[go],
                        fields=f,
                        items={k: v[per] for k, v in o.items.items()},
                        counts=o.counts[go],
                        hop_retries=self.hop_retries,
                    )
                else:
                    eng.send(o.mtype, o.src[go], o.dst[go], fields=f, hop_retries=self.hop_retries)
            if sent_b < reps and now >= next_b:
                for mt, src, f, r in bouts:
                    if sent_b < r:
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
                pair = (mt.sender, mt.receiver)
                if pair in self._heard:
                    self._heard[pair][b.dst, b.src] = True
                if name.startswith(self.ack_prefix + "ack-") and "code" in b.fields:
                    self._take_acks(outs, b, sizes)
                    continue
                if b.scope == "unicast":
                    eng.send(
                        ack_type(mt.receiver, mt.sender, self.ack_prefix),
                        b.dst,
                        b.src,
                        fields={"step": step, "code": self._codes.get(name, -1)},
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
            for o in outs:
                if not o.finished:
                    o.finished = bool(
                        (o.acked | ((o.attempts > retries) & (o.due <= eng.round))).all()
                    )
                done = done and o.finished
            if done:
                break
        self._gave_up = {}
        for o in outs:
            lost = ~o.acked
            if lost.any():
                prev = self._gave_up.get(o.mtype.name)
                pair_ = (o.src[lost], o.dst[lost])
                self._gave_up[o.mtype.name] = (
                    pair_
                    if prev is None
                    else (np.concatenate([prev[0], pair_[0]]), np.concatenate([prev[1], pair_[1]]))
                )
        return Inbox(
            eng.round,
            {name: concat_batches(parts) for name, parts in got.items()},
            eng.topology,
            eng.sizes,
        )

    def _take_acks(self, outs: list[_Outgoing], b: Batch, sizes: Mapping[AgentKind, int]) -> None:
        """Mark the messages ``b``'s acknowledgements name, and time the unrepeated ones."""
        eng = self.engine
        for o in outs:
            if o.all_acked or o.mtype.sender is not b.type.receiver:
                continue
            mine = b.fields["code"] == o.code
            if not mine.any():
                continue
            keys = o.src * sizes[o.mtype.receiver] + o.dst
            akeys = b.dst[mine] * sizes[o.mtype.receiver] + b.src[mine]
            new = np.isin(keys, akeys) & ~o.acked
            first = new & (o.attempts == 1)  # Karn: time only unrepeated sends
            if first.any():
                self.rtt = max(self.rtt, int(eng.round - o.sent[first].min()))
            o.acked |= new
            o.all_acked = bool(o.acked.all())

    # ------------------------------------------------------------------ results of a step
    def gave_up(self, mtype: MessageType) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """``(src, dst)`` of the unicasts of ``mtype`` in the last step that were never
        acknowledged (their receivers are presumed down or cut off). Empty when passing
        through."""
        e = np.zeros(0, dtype=_I64)
        return self._gave_up.get(mtype.name, (e, e))

    def heard(self, sender: AgentKind, receiver: AgentKind) -> NDArray[np.bool_]:
        """``[r, s]``: receiver ``r`` got some copy (message or acknowledgement) from sender
        ``s`` in the last step, for a pair given in ``track``."""
        return self._heard[(sender, receiver)]

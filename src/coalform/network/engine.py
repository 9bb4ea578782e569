"""The synchronous message-passing engine: the only way agents communicate, and where every
message is counted.

Agents are robots, task agents and service agents, addressed by ``(kind, index)``. During a
round, agents *post* messages (vectorised batches: one call posts many messages of one type);
:meth:`Engine.deliver` ends the round and hands every posted message to its receivers as an
:class:`Inbox`. Counting happens at posting, with sizes from :mod:`coalform.network.message`:

* a unicast travels ``max(1, hops)`` transmissions between the sender's and the receiver's host
  nodes (one on the fully connected network); every hop is counted; between two agents on one
  robot (0 hops) it is counted once in ``bytes`` (the paper's count) and not at all in
  ``radio_bytes`` (nothing goes on the air);
* a ``neighbours`` broadcast (robots only) is one transmission heard by the sender's neighbours;
* an ``all`` broadcast reaches every agent of the receiving kind: one transmission on the
  complete network, ``n`` (flooding) on any other topology;
* a unicast sent with ``hop_retries=R`` is relayed with custody transfer: every hop is
  acknowledged (``custody-ack``, 12 bytes) and resent up to ``R`` times, each copy counted
  (:meth:`Engine.send`, :meth:`~coalform.network.model.Network.custody_unicast`).

Hosts (policy ``spread``): robot ``i`` is node ``i``; task agent ``j`` of ``m`` lives on robot
``floor(j * n / m)``; service agent ``s`` of ``S`` on robot ``floor(s * n / S)``.

Compute time: algorithms wrap each phase of agent computation in :meth:`Engine.compute`; the
engine adds the phase's wall time, scaled by the busiest agent's share of the work, to the
round's critical path (the time a collective computing in parallel would need).

A :class:`Channel` sits between posting and delivery, so message loss, delay or robot failure
can be added without touching the algorithms; :class:`PerfectChannel` delivers everything at
the end of the round it was posted in. Counting happens at posting (what was transmitted), so a
lossy channel still counts what it loses.

Batches, shared payloads and who hears what live in :mod:`coalform.network.batch` (re-exported
here).

Shared payloads: when many messages carry the same long record list (a belief vector that
only a few agents changed), :meth:`Engine.broadcast` accepts ``shared=SharedItems(...)``: the
records are delivered by reference to a few immutable payloads (plus an optional one-record
patch per message), and counted exactly as if every message carried its full list.

A message type is posted with one scope per round (unicast, ``neighbours`` or ``all``): mixing
scopes of one type in a round is an error, since the delivered batch has one scope.
:meth:`Engine.observe` registers callbacks that see every counted batch (tracing, tests).
"""

from __future__ import annotations

import dataclasses
import time
from abc import ABC, abstractmethod
from collections import defaultdict
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coalform.network.batch import (
    Batch,
    Inbox,
    Reach,
    Scope,
    SharedItems,
    _LazyItems,
    concat_batches,
)
from coalform.network.message import AgentKind, MessageType, message_type
from coalform.network.model import Network
from coalform.network.radio import RadioSpec, round_time
from coalform.network.topology import Topology

__all__ = ["Batch", "Channel", "CommStats", "Engine", "Inbox", "PerfectChannel", "SharedItems"]

_I64 = np.int64

CUSTODY_ACK = message_type(
    "custody-ack",
    AgentKind.ROBOT,
    AgentKind.ROBOT,
    doc="A radio hop's acknowledgement of a message relayed with custody transfer "
    "(Engine.send(..., hop_retries=R)): header only, 12 bytes per transmission.",
)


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
    """Communication and time counters of one run.

    ``bytes`` counts every transmission of every message (each hop of a relayed one, up to the
    hop where a lost one was lost; a message between two agents on one robot once: the
    paper's count); ``radio_bytes`` is what went on the air: the same, but a message between
    two agents on one robot costs nothing; ``bytes_by_kind`` splits ``bytes`` by the
    *sender's* agent kind;
    ``rounds`` counts :meth:`Engine.deliver` calls; ``critical_path_s`` is the parallel-time
    estimate. ``messages_lost`` counts messages posted by an agent that was up but never
    delivered (lost on the channel, no route, receiver down, sender down while queued);
    ``network_time_s`` is the radio model's time (:mod:`coalform.network.radio`).
    These are results for the harness: an algorithm must not read them to decide anything.
    """

    bytes: int
    messages: int
    transmissions: int
    rounds: int
    critical_path_s: float
    bytes_by_kind: Mapping[str, int]
    bytes_by_type: Mapping[str, int]
    messages_by_type: Mapping[str, int]
    messages_lost: int = 0
    network_time_s: float = 0.0
    radio_bytes: int = 0


@dataclass
class _Counters:
    bytes: int = 0
    radio_bytes: int = 0
    messages: int = 0
    transmissions: int = 0
    bytes_by_kind: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    bytes_by_type: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    messages_by_type: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    messages_lost: int = 0


class Engine:
    """Delivers and counts the messages of one run.

    Parameters
    ----------
    n_robots, n_tasks, n_services
        How many agents of each kind exist.
    topology
        The network over the robots (default: fully connected).
    channel
        A custom :class:`Channel` hook applied to what the network delivers (default:
        :class:`PerfectChannel`; tests and tracing).
    network
        The imperfect network (:class:`~coalform.network.model.Network`: channel loss, bursts,
        delay, rate, failures, mobility); ``None`` (default) is the perfect network, on which
        every message is delivered at the end of the round it was posted in, and nothing fails
        or moves.
    radio
        The radio model for ``network_time_s`` (default: 2 ms per hop, 250 kbit/s).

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
        network: Network | None = None,
        radio: RadioSpec | None = None,
    ) -> None:
        self.sizes: dict[AgentKind, int] = {
            AgentKind.ROBOT: n_robots,
            AgentKind.TASK: n_tasks,
            AgentKind.SERVICE: n_services,
        }
        self._topology = topology if topology is not None else Topology(n_robots)
        if self._topology.n != n_robots:
            raise ValueError(f"topology has {self._topology.n} nodes for {n_robots} robots")
        if network is not None and network.base is not self._topology:
            raise ValueError("network: built over another topology than the engine's")
        self.channel = channel if channel is not None else PerfectChannel()
        self._net = network
        self._radio = radio if radio is not None else RadioSpec()
        self._outbox: list[tuple[Batch, int | None]] = []
        self._load_nodes: list[NDArray[np.int64]] = []
        self._load_bytes: list[NDArray[np.int64]] = []
        self._max_hops = 0
        self._network_time = 0.0
        self._round = 0
        self._pending: dict[int, dict[str, list[Batch]]] = defaultdict(lambda: defaultdict(list))
        self._c = _Counters()
        self._critical = 0.0
        self._observers: list[Callable[[Batch, NDArray[np.int64]], None]] = []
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

    @property
    def topology(self) -> Topology:
        """The links between the robots in the current round (what their radios show them):
        the static topology, or with moving robots the geometric links of the current
        positions. It says nothing of which robots are down."""
        if self._net is not None and self._net.walk is not None:
            return self._net.physical()
        return self._topology

    @property
    def reliable(self) -> bool:
        """True exactly on the perfect deployment (the paper's simulator), where every message
        posted arrives, once, at the end of the round it was posted in:

        * no network model, or one whose channel changes nothing (loss 0, no delay, no rate
          limit; ``ChannelSpec.perfect``), with no failure schedule and no mobility;
        * and the engine's channel hook is the :class:`PerfectChannel` (a custom hook may lose
          or delay).

        A failure schedule makes the deployment unreliable even if no crash happens to strike
        during the run. It is a fact of the deployment, like the topology, that an algorithm may
        use to skip recovery it cannot need there (a final roll call, acknowledgements: the
        :class:`~coalform.network.reliable.ReliableTransport` passes through); it says nothing
        of what happened in the run (which robots are down, which messages were lost): detect
        that by silence and timeouts."""
        if not isinstance(self.channel, PerfectChannel):
            return False
        net = self._net
        return net is None or (net.channel.perfect and net.failures is None and net.walk is None)

    def host(self, kind: AgentKind, index: ArrayLike) -> NDArray[np.int64]:
        """The robot node(s) hosting agents ``index`` of ``kind``."""
        return self._hosts[kind][np.asarray(index, dtype=_I64)]

    def rehost(self, kind: AgentKind, index: ArrayLike, robot: ArrayLike) -> None:
        """Move task or service agents ``index`` to robot(s) ``robot`` from now on.

        An agent is up exactly when its host robot is; an algorithm that has detected (by
        silence) that an agent's host went down re-hosts the agent on a robot it believes up,
        and restores the agent's state itself (the engine moves no state). Later posts leave
        from the new host, and messages still in flight to the agent are delivered to it there.

        Examples
        --------
        >>> eng = Engine(n_robots=4, n_tasks=2, n_services=1)
        >>> eng.rehost(AgentKind.TASK, [1], [3]); eng.host(AgentKind.TASK, [0, 1]).tolist()
        [0, 3]
        """
        if kind is AgentKind.ROBOT:
            raise ValueError("rehost: robots are their own hosts")
        idx = np.asarray(index, dtype=_I64).reshape(-1)
        to = np.broadcast_to(np.asarray(robot, dtype=_I64), idx.shape)
        self._check_range("rehost", kind, idx)
        self._check_range("rehost", AgentKind.ROBOT, to)
        hosts = self._hosts[kind].copy()
        hosts[idx] = to
        self._hosts[kind] = hosts

    def observe(self, callback: Callable[[Batch, NDArray[np.int64]], None]) -> None:
        """Call ``callback(batch, transmissions)`` for every batch as it is counted.

        ``transmissions[k]`` is how many times message ``k`` went on the air. For tracing and
        for tests that recompute the totals independently; observers must not alter batches.
        """
        self._observers.append(callback)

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
        hop_retries: int | None = None,
    ) -> None:
        """Post unicast messages ``src[k] -> dst[k]`` (scalars broadcast over the batch).

        ``fields`` holds one value per message, ``items`` the records of all messages
        concatenated, ``counts`` the records per message.

        ``hop_retries`` (``None``: end to end, the default) relays the messages with **custody
        transfer**: every radio hop is acknowledged by the next robot (a 12-byte
        ``custody-ack``, counted like any message), and the holder sends the message again, at
        most ``hop_retries`` more times per hop, until it is; the retries happen within the
        round (a link-layer timeout is milliseconds, a round is a protocol step). A message
        is lost only at a hop where every attempt was lost. On the perfect network this costs
        one acknowledgement per hop and changes nothing else.
        """
        src_a, dst_a = np.broadcast_arrays(np.asarray(src, dtype=_I64), np.asarray(dst, _I64))
        src_a, dst_a = src_a.reshape(-1), dst_a.reshape(-1)
        if hop_retries is not None and hop_retries < 0:
            raise ValueError(f"{mtype.name}: hop_retries must be >= 0, got {hop_retries}")
        batch = self._make(mtype, "unicast", src_a, dst_a, fields, items, counts)
        if not len(batch):
            return
        if self._net is not None:
            self._post(batch, hop_retries)
            return
        src_node = self.host(mtype.sender, batch.src)
        dst_node = self.host(mtype.receiver, batch.dst)
        hops = self._topology.hops(src_node, dst_node)
        self._count(batch, np.maximum(hops, 1), air=hops)
        on_air = (hops > 0).astype(_I64)
        latency = hops
        if hop_retries is not None:  # one acknowledgement per hop, the destination's last
            self._count_hop_acks(src_node, dst_node, hops)
            self._note_acks(dst_node, on_air)
            latency = 2 * hops
        self._note_radio(src_node, batch, int(latency.max(initial=0)), on_air)
        self._queue(batch, self._round)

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
        """Post broadcasts from every agent in ``src``.

        ``scope="all"``: every agent of the receiving kind gets it (1 transmission on the
        complete network, ``n`` by flooding elsewhere). ``scope="neighbours"``: robots only;
        one transmission heard by the sender's topology neighbours.

        ``shared`` (instead of ``items`` and ``counts``) gives the records by reference
        (:class:`SharedItems`); they are counted exactly like a plain batch's records.
        """
        src_a = np.asarray(src, dtype=_I64).reshape(-1)
        if scope not in ("neighbours", "all"):
            raise ValueError(f"{mtype.name}: unknown broadcast scope {scope!r}")
        if scope == "neighbours" and (
            mtype.sender is not AgentKind.ROBOT or mtype.receiver is not AgentKind.ROBOT
        ):
            raise ValueError(f"{mtype.name}: neighbour broadcasts are between robots only")
        dst = np.full(src_a.shape, -1, dtype=_I64)
        if shared is not None:
            batch = self._make_shared(mtype, scope, src_a, dst, fields, items, counts, shared)
        else:
            batch = self._make(mtype, scope, src_a, dst, fields, items, counts)
        if not len(batch):
            return
        if self._net is not None:
            self._post(batch, None)
            return
        topo = self._topology
        per = 1 if scope == "neighbours" else topo.flood_transmissions()
        self._count(batch, np.full(len(batch), per, dtype=_I64))
        flood = scope == "all" and not topo.complete
        hops = topo.diameter_estimate() if flood else 1
        self._note_radio(self.host(mtype.sender, batch.src), batch, hops)
        self._queue(batch, self._round)

    def _fields(
        self, mtype: MessageType, k: int, fields: Mapping[str, ArrayLike] | None
    ) -> dict[str, NDArray[Any]]:
        fields = dict(fields or {})
        want = mtype.field_names
        if fields.keys() != want:
            raise ValueError(f"{mtype.name}: fields {sorted(fields)} != declared {sorted(want)}")
        return {
            name: v.copy()
            if isinstance(v, np.ndarray) and v.shape == (k,)
            else np.array(np.broadcast_to(np.asarray(v), (k,)), copy=True)
            for name, v in fields.items()
        }

    def _make_shared(
        self,
        mtype: MessageType,
        scope: Scope,
        src: NDArray[np.int64],
        dst: NDArray[np.int64],
        fields: Mapping[str, ArrayLike] | None,
        items: Mapping[str, ArrayLike] | None,
        counts: ArrayLike | None,
        shared: SharedItems,
    ) -> Batch:
        if items is not None or counts is not None:
            raise ValueError(f"{mtype.name}: give either shared or items/counts, not both")
        k = len(src)
        self._check_range(mtype.name, mtype.sender, src)
        if len(shared) != k:
            raise ValueError(f"{mtype.name}: shared has {len(shared)} messages for {k} senders")
        iwant = {f.name for f in mtype.items}
        for p in shared.payloads:
            if set(p) != iwant:
                raise ValueError(f"{mtype.name}: payload items {sorted(p)} != {sorted(iwant)}")
        if shared.patch is not None and set(shared.patch) != iwant:
            raise ValueError(f"{mtype.name}: patch items {sorted(shared.patch)} != {sorted(iwant)}")
        shared.freeze()
        offsets = np.concatenate([[0], np.cumsum(shared.counts)]).astype(_I64)
        return Batch(
            mtype,
            scope,
            src.copy(),
            dst.copy(),
            self._fields(mtype, k, fields),
            _LazyItems(shared),
            offsets,
            shared,
            self.topology,
            self.sizes[mtype.receiver],
        )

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
        fvals = self._fields(mtype, k, fields)
        items = dict(items or {})
        iwant = mtype.item_names
        if items.keys() != iwant:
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
        return Batch(
            mtype,
            scope,
            src.copy(),
            dst.copy(),
            fvals,
            ivals,
            offsets,
            None,
            self.topology,
            self.sizes[mtype.receiver],
        )

    def _check_range(self, name: str, kind: AgentKind, idx: NDArray[np.int64]) -> None:
        if len(idx) and (idx.min() < 0 or idx.max() >= self.sizes[kind]):
            raise ValueError(f"{name}: {kind.value} index out of range 0..{self.sizes[kind] - 1}")

    def _count(
        self,
        batch: Batch,
        transmissions: NDArray[np.int64],
        *,
        air: NDArray[np.int64] | None = None,
    ) -> None:
        """Count ``transmissions[k]`` copies of message ``k`` (the paper's count, at least one
        per message); ``air[k]`` (default: the same) of them went on the air."""
        mtype = batch.type
        sizes = mtype.fixed_size + batch.counts * mtype.item_size
        total = int((sizes * transmissions).sum())
        c = self._c
        c.bytes += total
        c.radio_bytes += total if air is None else int((sizes * air).sum())
        c.messages += len(batch)
        c.transmissions += int(transmissions.sum())
        c.bytes_by_kind[mtype.sender.value] += total
        c.bytes_by_type[mtype.name] += total
        c.messages_by_type[mtype.name] += len(batch)
        for observer in self._observers:
            observer(batch, transmissions)

    def _count_hop_acks(
        self, src_node: NDArray[np.int64], dst_node: NDArray[np.int64], acks: NDArray[np.int64]
    ) -> None:
        """Count the custody acknowledgements of relayed messages (``acks[k]`` transmissions
        for message ``k``), as one ``custody-ack`` message per message that had any."""
        has = np.flatnonzero(acks > 0)
        if not len(has):
            return
        ack = self._make(CUSTODY_ACK, "unicast", dst_node[has], src_node[has], None, None, None)
        self._count(ack, acks[has].astype(_I64))  # (only radio hops are acknowledged)

    def _note_acks(self, dst_node: NDArray[np.int64], acks: NDArray[np.int64]) -> None:
        """Remember the custody acknowledgements the destinations transmit this round
        (``acks[k]`` of 12 bytes by robot ``dst_node[k]``), for the radio model."""
        self._load_nodes.append(dst_node)
        self._load_bytes.append(acks * CUSTODY_ACK.fixed_size)

    def _queue(self, batch: Batch, round: int) -> None:
        for when, delivered in self.channel.transmit(batch, round):
            self._pending[max(when, self._round)][batch.type.name].append(delivered)

    def _note_radio(
        self,
        src_node: NDArray[np.int64],
        batch: Batch,
        hops: int,
        times: NDArray[np.int64] | None = None,
    ) -> None:
        """Remember what each sender transmits this round (``times[k]`` copies of message
        ``k`` on the air, default one) and the longest route's transmissions (``hops``), for
        the radio model."""
        mtype = batch.type
        size = mtype.fixed_size + batch.counts * mtype.item_size
        self._load_nodes.append(src_node)
        self._load_bytes.append(size if times is None else size * times)
        self._max_hops = max(self._max_hops, hops)

    # ------------------------------------------------------------------ the imperfect network
    def _post(self, batch: Batch, hop_retries: int | None) -> None:
        """Posting on the network model: senders down send nothing; the rest is transmitted
        now, or queued behind the sender's rate limit."""
        net = self._net
        assert net is not None
        src_node = self.host(batch.type.sender, batch.src)
        if net.any_down:
            up = ~net.down[src_node]
            if not up.all():
                batch = batch.select(up)
                if not len(batch):
                    return
                src_node = src_node[up]
        if net.credit is not None:
            self._outbox.append((batch, hop_retries))
        else:
            self._transmit(batch, hop_retries, src_node)

    def _transmit(
        self, batch: Batch, hop_retries: int | None, src_node: NDArray[np.int64] | None = None
    ) -> None:
        """Put ``batch`` on the air this round: count it, lose some, delay the rest
        (``src_node``: the senders' robots, when the caller has them)."""
        net = self._net
        assert net is not None
        mtype = batch.type
        k = len(batch)
        if src_node is None:
            src_node = self.host(mtype.sender, batch.src)
        ep = net.epoch()
        route = ep.topology
        own: NDArray[np.int64] | None = None  # the sender's own copies on the air
        air: NDArray[np.int64] | None = None
        if batch.scope == "unicast":
            dst_node = self.host(mtype.receiver, batch.dst)
            hops = route.hops(src_node, dst_node)
            if net.any_down:
                hops = np.where(net.down[dst_node], -1, hops)
            no_route = hops < 0
            radio = hops > 0  # (0 hops: two agents on one robot, nothing on the air)
            if hop_retries is None:
                lost, tx = net.lose_unicast(src_node, np.maximum(hops, 0))
                tx = np.where(no_route, 0, tx)
                own = radio.astype(_I64)
                latency = np.where(radio, tx, 0)
            else:  # (a message with no route was given 0 hops: no acknowledgement)
                cus = net.custody_unicast(src_node, np.maximum(hops, 0), hop_retries)
                lost, tx = cus.lost, np.where(no_route, 0, cus.data)
                own = np.where(radio, cus.first, 0)
                self._count_hop_acks(src_node, dst_node, cus.acks)
                self._note_acks(dst_node, cus.last)
                # every attempt and acknowledgement along the route, one after another
                latency = np.where(radio, tx + cus.acks, 0)
            air = np.where(radio, tx, 0)
            lost |= no_route
            reach = None
            max_hops = int(latency.max(initial=0))
        else:
            lost = net.lose_broadcast(src_node)
            if batch.scope == "neighbours" or route.complete:
                per = np.ones(k, dtype=_I64)
            else:  # a flood: every robot up in the sender's component rebroadcasts once
                sizes = np.bincount(ep.labels[ep.labels >= 0])
                per = sizes[ep.labels[src_node]].astype(_I64)
            tx = np.where(lost, 1, per)
            reach = (
                Reach(np.zeros(k, dtype=_I64), (route,), (ep.labels,), src_node)
                if net.degrades
                else None
            )
            flood = batch.scope == "all" and not route.complete
            max_hops = route.diameter_estimate() if flood else 1
        self._count(batch, tx, air=air)
        self._note_radio(src_node, batch, max_hops, own)
        sent = np.flatnonzero(~lost)
        self._c.messages_lost += k - len(sent)
        if not len(sent):
            return
        if reach is not None or route is not batch.topology or len(sent) < k:
            b = batch.select(~lost) if len(sent) < k else batch
            batch = Batch(  # (one construction: dataclasses.replace costs several)
                b.type, b.scope, b.src, b.dst, b.fields, b.items, b.offsets, b.shared, route,
                b.n_receivers, None if reach is None else reach.take(sent),
            )  # fmt: skip
        delay = net.delays(len(batch))
        if not delay.any():
            self._queue(batch, self._round)
            return
        for d in np.unique(delay).tolist():
            self._queue(batch.select(delay == d), self._round + d)

    def _drain_outbox(self) -> None:
        """The rate limit: every robot transmits its queued messages in posting order while
        its credit lasts (see :mod:`coalform.network.channel`)."""
        net = self._net
        assert net is not None and net.credit is not None
        n = self.sizes[AgentKind.ROBOT]
        ahead = np.zeros(n)
        spent = np.zeros(n)
        keep: list[tuple[Batch, int | None]] = []
        for batch, hop_retries in self._outbox:
            mtype = batch.type
            nodes = self.host(mtype.sender, batch.src)
            up = ~net.down[nodes]
            if not up.all():  # a sender that went down loses its queue
                self._c.messages_lost += int((~up).sum())
                batch, nodes = batch.select(up), nodes[up]
                if not len(batch):
                    continue
            size = (mtype.fixed_size + batch.counts * mtype.item_size).astype(float)
            order = np.argsort(nodes, kind="stable")
            cum = np.cumsum(size[order])
            sn = nodes[order]
            start = np.flatnonzero(np.concatenate([[True], sn[1:] != sn[:-1]]))
            base = np.repeat(cum[start] - size[order][start], np.diff(np.append(start, len(sn))))
            before = np.empty(len(size))
            before[order] = cum - size[order] - base
            go = before + ahead[nodes] < net.credit[nodes]
            ahead += np.bincount(nodes, weights=size, minlength=n)
            spent += np.bincount(nodes[go], weights=size[go], minlength=n)
            if go.any():
                self._transmit(batch.select(go) if not go.all() else batch, hop_retries)
            if not go.all():
                keep.append((batch.select(~go), hop_retries))
        net.credit = net.credit - spent
        self._outbox = keep

    def _arrive(self, parts: list[Batch]) -> Batch:
        """What of ``parts`` reaches receivers up now (unicasts to a down host are lost)."""
        net = self._net
        if net is None:
            return concat_batches(parts)
        out = []
        for b in parts:
            kind = b.type.receiver
            if b.scope == "unicast":
                if not net.any_down:
                    out.append(b)
                    continue
                ok = ~net.down[self.host(kind, b.dst)]
                if not ok.all():
                    self._c.messages_lost += int((~ok).sum())
                    b = b.select(ok)
            elif b.reach is not None:
                nodes = self._hosts[kind]
                b = dataclasses.replace(b, reach=b.reach.receivers(nodes, ~net.down[nodes]))
            out.append(b)
        return concat_batches(out)

    # ------------------------------------------------------------------ rounds
    def deliver(self) -> Inbox:
        """End the current round: return what arrives now, start the next round."""
        if self._net is not None and self._outbox:
            self._drain_outbox()
        due = self._pending.pop(self._round, {})
        batches = {name: self._arrive(parts) for name, parts in due.items()}
        inbox = Inbox(self._round, batches, self.topology, self.sizes)
        self._close_radio_round()
        self._round += 1
        if self._net is not None:
            self._net.begin(self._round)
        return inbox

    def _open_round_time(self) -> float:
        """The radio time of what the current (unfinished) round has transmitted so far."""
        if not self._load_nodes:
            return 0.0
        nodes = np.concatenate(self._load_nodes)
        load = np.bincount(nodes, weights=np.concatenate(self._load_bytes))
        return round_time(self._radio, float(load.max()), self._max_hops)

    def _close_radio_round(self) -> None:
        self._network_time += self._open_round_time()
        self._load_nodes, self._load_bytes, self._max_hops = [], [], 0

    @property
    def idle(self) -> bool:
        """True when no message is in flight (none queued, none delayed)."""
        return not self._pending and not self._outbox

    # ------------------------------------------------------------------ compute time
    @contextmanager
    def compute(self, kind: AgentKind, work: ArrayLike | None = None) -> Iterator[None]:
        """Time one phase of computation by agents of ``kind``.

        ``work`` (optional, one non-negative number per acting agent) apportions the phase's
        wall time: the phase adds ``wall * max(work) / sum(work)`` to the critical path. Without
        it the work is taken as spread evenly over all agents of ``kind``.

        Contract: ``work`` is read when the block *ends*, not when it starts, so a phase that
        learns its work while it runs may pass an array and fill it in inside the block (as
        SDA's bid phase does); the values it holds at exit are what counts. Pass a fresh array
        per phase (or a copy): mutating it after the block has no effect.

        Examples
        --------
        >>> eng = Engine(n_robots=2, n_tasks=0, n_services=0)
        >>> work = np.zeros(2)
        >>> with eng.compute(AgentKind.ROBOT, work=work):
        ...     work[0] = 1.0  # only robot 0 turned out to act: all the time is its own
        >>> eng.stats().critical_path_s > 0
        True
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
            messages_lost=c.messages_lost,
            network_time_s=self._network_time + self._open_round_time(),
            radio_bytes=c.radio_bytes,
        )

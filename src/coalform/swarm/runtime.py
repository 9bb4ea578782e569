"""The event loop of one OS process hosting robots, with the transports under it.

A :class:`Runtime` hosts robots (each with its agents), runs their reactions one at a time on
its own thread, batches what each robot sends to each other robot within one turn of the loop
into one frame, and counts every message by type. Its optional **reliable layer**
(:class:`ReliableSpec`) numbers each robot-to-robot frame, acknowledges cumulatively,
resends on wall-clock timeouts and delivers in order, so each robot pair is a FIFO link even
under loss; when a frame stays unacknowledged past its last retry, the sender's agents hear
``on_peer_down``: silence is the only failure signal. The **loss wrapper** drops each frame a
robot receives with probability ``loss`` (seeded), at the transport adapter.

Transports: :class:`InProcTransport` (every robot in this process) and
:class:`coalform.swarm.zenoh_transport.ZenohTransport` (one Zenoh session per process).
"""

from __future__ import annotations

import heapq
import itertools
import math
import queue
import random
import time
from abc import ABC, abstractmethod
from collections import defaultdict, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from coalform.swarm.agent import Address, Agent, Kind, Message
from coalform.swarm.wire import (
    ACK,
    BCAST,
    DATA,
    FRAME_HEADER,
    MACK,
    MCAST,
    MNAK,
    MPROBE,
    PROBE,
    RDATA,
    RMCAST,
    Catalogue,
    decode_frame,
    encode_messages,
    frame_header,
)

__all__ = [
    "ALL_ROBOTS",
    "Counters",
    "InProcTransport",
    "ReliableSpec",
    "Runtime",
    "Transport",
    "VirtualClock",
]

ALL_ROBOTS = Address(Kind.ROBOT, (1 << 30) - 1)
"""The receiver of a broadcast: every robot agent."""
FALLBACK = Address(Kind.SERVICE, (1 << 30) - 2)
"""The address of a host's fallback agent."""
_BCAST_DST = -1
_MCAST_DST = -2
ALL_SERVICES = Address(Kind.SERVICE, (1 << 30) - 1)
"""The receiver of a multicast to the service agents."""
_GEN_SHIFT, _GEN_MASK, _N_MASK = 20, (1 << 12) - 1, (1 << 20) - 1


@dataclass(frozen=True)
class ReliableSpec:
    """The reliable layer's wall-clock settings: first timeout ``rto`` seconds until a round
    trip to the receiver is measured, then the measured one (at least ``min_rto``), multiplied
    by ``backoff`` per retry up to ``max_rto`` (up to ``probe_gap`` from the second retry on:
    the probes); a robot is given up after ``retries`` retries of one frame and ``give_up_s``
    seconds in which nothing at all was heard from it (silence, not loss: a robot that answers
    a probe is alive, and one more probe follows).
    A receiver acknowledges ``ack_delay`` seconds after the first frame it has not yet
    acknowledged (one cumulative acknowledgement covers what arrives meanwhile); the layer's
    timers run every ``tick`` seconds.

    The defaults give a live robot up only when about ``retries + 1`` round trips in a row
    fail: with loss ``p`` on each way, ``(1 - (1 - p)^2)^17``, 3e-8 per frame at ``p = 0.2``."""

    rto: float = 0.3
    backoff: float = 1.5
    max_rto: float = 1.0
    retries: int = 16
    tick: float = 0.05
    ack_delay: float = 0.05
    min_rto: float = 0.1
    probe_gap: float = 0.3

    def timeout(self, rto: float, retry: int) -> float:
        """The timeout after retry number ``retry`` (0: the first sending) from a first
        timeout of ``rto``."""
        return min(rto * self.backoff**retry, self.max_rto if retry <= 1 else self.probe_gap)

    @property
    def give_up_s(self) -> float:
        """Seconds from a frame's first sending to its giving up (without a measured round
        trip)."""
        return sum(self.timeout(self.rto, k) for k in range(self.retries + 1))


LAYERS = ("payload", "headers", "acks", "resends")
"""Where the wire bytes go: the messages' own bytes in their first transmission between two
robots, the frame headers of those transmissions, the acknowledgements (positive and
negative), and every resent frame (headers and messages)."""


@dataclass
class Counters:
    """What one runtime sent: messages and their encoded bytes by type (also between agents
    on one robot), ``wire_bytes`` the frames between robots (each broadcast or multicast
    once, as a radio carries it), split by layer (:data:`LAYERS`) in ``wire_by_layer`` and,
    for the messages' first transmissions, by type in ``wire_by_type``; ``local_bytes`` the
    messages between agents on one robot (on no wire); ``transport_bytes`` what went through
    the transport to other processes; the frames the loss wrapper dropped and the frames
    resent."""

    messages_by_type: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    bytes_by_type: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    wire_by_type: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    wire_by_layer: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LAYERS, 0))
    wire_bytes: int = 0
    local_bytes: int = 0
    frames: int = 0
    transport_bytes: int = 0
    frames_lost: int = 0
    resent: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "messages_by_type": dict(self.messages_by_type),
            "bytes_by_type": dict(self.bytes_by_type),
            "wire_by_type": dict(self.wire_by_type),
            "wire_by_layer": dict(self.wire_by_layer),
            "wire_bytes": self.wire_bytes,
            "local_bytes": self.local_bytes,
            "frames": self.frames,
            "transport_bytes": self.transport_bytes,
            "frames_lost": self.frames_lost,
            "resent": self.resent,
        }

    def frame(self, layer: str, nbytes: int) -> None:
        """Count one frame of ``nbytes`` on the wire, all of it in ``layer``."""
        self.wire_bytes += nbytes
        self.wire_by_layer[layer] += nbytes
        self.frames += 1

    def data_frame(
        self, cat: Catalogue, frame: bytes, messages: list[Message], *, group: bool = False
    ) -> None:
        """Count the first transmission of ``frame``: its header, and each message by type
        (``group``: in a broadcast or multicast frame, without their receivers)."""
        body = 0
        for m in messages:
            n = cat[m.type].size(len(m.items), addressed=not group)
            self.wire_by_type[m.type] += n
            body += n
        self.wire_by_layer["payload"] += body
        self.wire_by_layer["headers"] += len(frame) - body
        self.wire_bytes += len(frame)
        self.frames += 1


class VirtualClock:
    """A clock for a runtime whose robots all live in one process (:class:`InProcTransport`):
    it stands still while anything is to be done and jumps to the next timer when nothing
    is, so a run takes no waiting, every frame arrives at once, and the run (every timer,
    loss draw and byte) is reproducible from its seed."""

    def __init__(self, start: float = 0.0) -> None:
        self.t = start

    def __call__(self) -> float:
        return self.t

    def advance(self, t: float) -> None:
        """Move to ``t`` (never back)."""
        self.t = max(self.t, t)


class Transport(ABC):
    """Moves frames between robots; each transport (in-process, Zenoh) implements the three
    ways to send."""

    runtime: Runtime

    def attach(self, runtime: Runtime) -> None:
        self.runtime = runtime

    @abstractmethod
    def send(self, dst: int, frame: bytes) -> None:
        """Hand ``frame`` to robot ``dst``."""

    @abstractmethod
    def broadcast(self, frame: bytes) -> None:
        """Hand ``frame`` to every robot."""

    @abstractmethod
    def multicast(self, frame: bytes) -> None:
        """Hand ``frame`` to every robot that hosts service agents."""

    def multicast_to(self, receivers: Iterable[int], frame: bytes) -> None:
        """Hand ``frame``, one transmission on a radio, to robots ``receivers``, in order with
        the unicasts to each of them (as one radio's frames reach a receiver in the order sent):
        by default, a copy to each."""
        for dst in receivers:
            self.send(dst, frame)

    def close(self) -> None:  # noqa: B027 - optional hook: most transports hold nothing
        """Release the transport's resources (nothing by default)."""


class InProcTransport(Transport):
    """Every robot lives in this process: a frame goes straight into the runtime's queue."""

    def send(self, dst: int, frame: bytes) -> None:
        self.runtime.inbox.put((dst, frame))

    def broadcast(self, frame: bytes) -> None:
        self.runtime.inbox.put((_BCAST_DST, frame))

    def multicast(self, frame: bytes) -> None:
        self.runtime.inbox.put((_MCAST_DST, frame))


class _Ctx:
    """An agent's :class:`~coalform.swarm.agent.Context`."""

    __slots__ = ("_h", "_rt", "address", "host")

    def __init__(self, rt: Runtime, h: _Host, address: Address) -> None:
        self._rt, self._h, self.host, self.address = rt, h, h.id, address

    def now(self) -> float:
        return self._rt.clock()

    def send(self, host: int, message: Message) -> None:
        self._rt._post(self._h, host, message)

    def broadcast(self, message: Message) -> None:
        self._rt._post(self._h, _BCAST_DST, message)

    def multicast(self, message: Message, receivers: Iterable[int] | None = None) -> None:
        self._rt._post_multicast(self._h, message, receivers)

    def set_timer(self, delay: float, key: str) -> None:
        rt = self._rt
        heapq.heappush(
            rt._timers, (rt.clock() + delay, next(rt._tseq), self.host, self.address, key)
        )


class _Host:
    """One robot of this process: its agents, outbox and reliable-layer state."""

    def __init__(self, hid: int) -> None:
        self.id = hid
        self.agents: dict[Address, Agent] = {}
        self.ctx: dict[Address, _Ctx] = {}
        self.outbox: dict[int, list[Message]] = defaultdict(list)
        self.next_seq: dict[int, int] = defaultdict(int)
        self.outstanding: dict[int, dict[int, list[Any]]] = defaultdict(dict)
        self.expected: dict[int, int] = defaultdict(int)
        self.early: dict[int, dict[int, bytes]] = defaultdict(dict)
        self.ack_due: dict[int, float] = {}
        self.rtt: dict[int, list[float]] = {}  # robot -> [smoothed round trip, its variation]
        self.down: set[int] = set()
        self.heard: dict[int, float] = {}  # robot -> when a frame of it last arrived
        self.fallback: Agent | None = None
        # the reliable multicast, as a sender: the stream's generation (a new one whenever its
        # receivers change), receivers and next number; the frames some receiver has not
        # acknowledged: word -> [frame, {receiver still missing it: [deadline, resends, silent
        # since]}, sent]; a unicast's is [frame, deadline, resends, silent since, sent]
        self.mgen = -1
        self.mgroup: frozenset[int] | None = None
        self.mnext = 0
        self.mout: dict[int, list[Any]] = {}
        # as a receiver, per (sender, generation): [watermark, numbers heard above it, time
        # before which no new negative acknowledgement goes out]
        self.mrecv: dict[tuple[int, int], list[Any]] = {}
        self.mack_due: dict[tuple[int, int], float] = {}


def _word(gen: int, n: int) -> int:
    return (gen & _GEN_MASK) << _GEN_SHIFT | n


class Runtime:
    """The robots of one process and their event loop.

    Parameters
    ----------
    transport
        Where frames to robots go.
    catalogue
        The message types.
    reliable
        The reliable layer's settings, or ``None`` for plain frames (a transport that loses
        nothing: the lossless protocol, as on the simulator's perfect deployment).
    loss, seed
        The loss wrapper: each frame a robot receives is dropped with probability ``loss``,
        drawn from a generator seeded with ``seed``.
    """

    def __init__(
        self,
        transport: Transport,
        catalogue: Catalogue,
        *,
        reliable: ReliableSpec | None = None,
        loss: float = 0.0,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.transport, self.cat, self.reliable, self.loss = transport, catalogue, reliable, loss
        self.clock = clock
        self._loss_rng = random.Random(seed)
        self.hosts: dict[int, _Host] = {}
        self.inbox: queue.SimpleQueue[tuple[int, bytes]] = queue.SimpleQueue()
        self._local: deque[tuple[_Host, Message]] = deque()
        self._timers: list[tuple[float, int, int, Address | None, str]] = []
        self._tseq = itertools.count()
        self._dirty: set[int] = set()
        self._bcast: dict[int, list[Message]] = defaultdict(list)
        self._mcast: dict[int, list[Message]] = defaultdict(list)
        self._mgroup: dict[int, frozenset[int]] = {}
        self._by_kind: dict[Kind, list[tuple[int, Address]]] = defaultdict(list)
        self.counters = Counters()
        self.last_activity = clock()
        self._next_tick = clock()
        self.stopped = False
        transport.attach(self)

    # -- hosting -------------------------------------------------------------------------
    def add_agent(self, host: int, agent: Agent, *, start: bool = True) -> _Ctx:
        """Host ``agent`` on robot ``host`` of this process (and start it); its context."""
        h = self.hosts.get(host)
        if h is None:
            h = self.hosts[host] = _Host(host)
        ctx = _Ctx(self, h, agent.address)
        if agent.address not in h.agents:
            self._by_kind[agent.address.kind].append((host, agent.address))
        h.agents[agent.address] = agent
        h.ctx[agent.address] = ctx
        if start:
            agent.on_start(ctx)
        return ctx

    def set_fallback(self, host: int, agent: Agent) -> None:
        """``agent`` receives what arrives at robot ``host`` for an agent not hosted there
        (yet): a host that may take over agents of a silent robot buffers it."""
        h = self.hosts.get(host)
        if h is None:
            h = self.hosts[host] = _Host(host)
        h.fallback = agent
        h.ctx[FALLBACK] = _Ctx(self, h, FALLBACK)
        agent.on_start(h.ctx[FALLBACK])

    def agents(self) -> Iterable[tuple[int, Agent]]:
        for h in self.hosts.values():
            for a in h.agents.values():
                yield h.id, a

    def kill(self, hosts: Iterable[int]) -> None:
        """Robots ``hosts`` crash: their agents stop, frames to them vanish."""
        gone = set(hosts)
        for hid in gone:
            self.hosts.pop(hid, None)
        for k, lst in self._by_kind.items():
            self._by_kind[k] = [(h, a) for h, a in lst if h not in gone]

    def pending(self) -> int:
        """Frames sent and not yet acknowledged (0 without the reliable layer)."""
        return sum(
            len(h.mout) + sum(len(o) for o in h.outstanding.values()) for h in self.hosts.values()
        )

    # -- sending -------------------------------------------------------------------------
    def _post(self, h: _Host, dst: int, m: Message) -> None:
        c = self.counters
        c.messages_by_type[m.type] += 1
        size = self.cat[m.type].size(len(m.items), addressed=dst != _BCAST_DST)
        c.bytes_by_type[m.type] += size
        if dst == h.id:
            c.local_bytes += size
            m.via = h.id
            self._local.append((h, m))
        elif dst == _BCAST_DST:
            self._bcast[h.id].append(m)
            self._dirty.add(h.id)
        elif dst not in h.down:
            h.outbox[dst].append(m)
            self._dirty.add(h.id)

    def _post_multicast(self, h: _Host, m: Message, receivers: Iterable[int] | None) -> None:
        c = self.counters
        c.messages_by_type[m.type] += 1
        c.bytes_by_type[m.type] += self.cat[m.type].size(len(m.items), addressed=False)
        self._mcast[h.id].append(m)
        self._dirty.add(h.id)
        if receivers is not None:
            group = frozenset(receivers) - {h.id} - h.down
            # one frame per turn: a batch goes to every receiver any of its messages names
            self._mgroup[h.id] = self._mgroup.get(h.id, frozenset()) | group

    def _flush(self) -> None:
        c, tr, rel, cat = self.counters, self.transport, self.reliable, self.cat
        now = self.clock()
        for hid in self._dirty:
            h = self.hosts.get(hid)
            if h is None:
                continue
            for dst, msgs in h.outbox.items():
                body = encode_messages(cat, msgs)
                if rel is None:
                    frame = frame_header(DATA, hid) + body
                else:
                    seq = h.next_seq[dst]
                    h.next_seq[dst] = seq + 1
                    frame = frame_header(RDATA, hid, seq) + body
                    h.outstanding[dst][seq] = [frame, now + self._rto(h, dst), 0, now, now]
                c.data_frame(cat, frame, msgs)
                tr.send(dst, frame)
            h.outbox.clear()
            # after the unicasts: a multicast status follows the handovers it closes
            msgs = self._bcast.pop(hid, [])
            if msgs:
                frame = frame_header(BCAST, hid) + encode_messages(cat, msgs, group=True)
                c.data_frame(cat, frame, msgs, group=True)
                tr.broadcast(frame)
            msgs = self._mcast.pop(hid, [])
            if not msgs:
                continue
            group = self._mgroup.pop(hid, None)
            if group is None:  # to every service agent
                frame = frame_header(MCAST, hid) + encode_messages(cat, msgs, group=True)
                c.data_frame(cat, frame, msgs, group=True)
                tr.multicast(frame)
                continue
            for m in msgs:  # the other service agents on this robot hear it at once
                m.via = hid
                self._local.append((h, m))
            if not group:
                continue
            body = encode_messages(cat, msgs, group=True)
            if rel is None:
                frame = frame_header(MCAST, hid) + body
            else:
                if group != h.mgroup:
                    h.mgen, h.mnext, h.mgroup = h.mgen + 1, 0, group
                word = _word(h.mgen, h.mnext)
                h.mnext += 1
                frame = frame_header(RMCAST, hid, word) + body
                h.mout[word] = [frame, {v: [now + self._rto(h, v), 0, now] for v in group}, now]
            c.data_frame(cat, frame, msgs, group=True)
            tr.multicast_to(sorted(group), frame)
        self._dirty.clear()

    def _control(self, h: _Host, kind: int, dst: int, word: int) -> None:
        """Send an acknowledgement (or a negative one) of ``kind`` from ``h`` to ``dst``."""
        frame = frame_header(kind, h.id, word)
        c = self.counters
        name = "ack" if kind == ACK else "mack" if kind == MACK else "mnak"
        c.messages_by_type[name] += 1
        c.bytes_by_type[name] += len(frame)
        c.frame("acks", len(frame))
        self.transport.send(dst, frame)

    # -- receiving -----------------------------------------------------------------------
    def _receive(self, dst: int, frame: bytes) -> None:
        if dst < 0:  # decoded once, heard (or lost) by every robot here on its own
            kind, src, _, it = decode_frame(self.cat, frame)
            msgs = list(it)
            want = Kind.ROBOT if kind == BCAST else Kind.SERVICE
            self.last_activity = self.clock()
            for m in msgs:
                m.via = src
            hosts, loss, draw = self.hosts, self.loss, self._loss_rng.random
            heard: dict[int, bool] = {}
            for hid, addr in list(self._by_kind[want]):
                h = hosts.get(hid)
                if h is None:
                    continue
                if loss:
                    if hid not in heard:  # the sender's own robot hears it without the radio
                        heard[hid] = hid == src or draw() >= loss
                        self.counters.frames_lost += not heard[hid]
                    if not heard[hid]:
                        continue
                a, ctx = h.agents[addr], h.ctx[addr]
                for m in msgs:
                    a.on_message(ctx, m)
            return
        if self.loss and self._loss_rng.random() < self.loss:
            self.counters.frames_lost += 1
            return
        h = self.hosts.get(dst)
        if h is not None:
            self._deliver_frame(h, frame)

    def _to_services(self, h: _Host, msgs: list[Message]) -> None:
        for addr, a in list(h.agents.items()):
            if addr.kind is Kind.SERVICE:
                for m in msgs:
                    a.on_message(h.ctx[addr], m)

    def _multicast_in(self, h: _Host, src: int, word: int, msgs: list[Message]) -> None:
        """Robot ``h`` heard frame ``word`` of ``src``'s reliable multicast: delivered once
        (in any order: the receivers' messages carry their own pulse numbers), acknowledged
        cumulatively ``ack_delay`` later, and a gap asked for at once."""
        rel = self.reliable
        assert rel is not None
        gen, n = word >> _GEN_SHIFT, word & _N_MASK
        key = (src, gen)
        st = h.mrecv.get(key)
        if st is None:
            st = h.mrecv[key] = [0, set(), 0.0]
        now = self.clock()
        if key not in h.mack_due:
            h.mack_due[key] = now + rel.ack_delay
        if n < st[0] or n in st[1]:
            return  # a duplicate: acknowledged again
        self.last_activity = now
        self._to_services(h, msgs)
        if n == st[0]:
            wm, seen = n + 1, st[1]
            while wm in seen:
                seen.discard(wm)
                wm += 1
            st[0] = wm
            return
        st[1].add(n)
        if now >= st[2]:  # frames before this one are missing: resend them from the watermark
            st[2] = now + rel.rto
            self._control(h, MNAK, src, _word(gen, st[0]))

    def _deliver_frame(self, h: _Host, frame: bytes) -> None:
        kind, src, seq, msgs = decode_frame(self.cat, frame)
        h.heard[src] = self.clock()
        if kind == ACK:
            out = h.outstanding.get(src)
            if out:
                done = [s for s in out if s < seq]  # type: ignore[operator]
                now = self.clock()
                if done and out[done[-1]][2] == 0:  # a round trip, of a frame never resent
                    self._sample(h, src, now - out[done[-1]][4])
                for s in done:
                    del out[s]
                if done and out:  # progress: the next one's turn, its silence counted anew
                    head = out[next(iter(out))]
                    head[1], head[3] = now + self._rto(h, src), now
                elif not done and seq in out and out[seq][2] > 0:
                    self._resend(src, out[seq][0])  # the answer to a probe: the head is lost
            return
        if kind == PROBE:  # answered at once
            h.ack_due.pop(src, None)
            self._control(h, ACK, src, h.expected[src])
            return
        if kind == MPROBE:
            assert seq is not None
            key = (src, seq >> _GEN_SHIFT)
            h.mack_due.pop(key, None)
            self._control(h, MACK, src, _word(key[1], h.mrecv[key][0] if key in h.mrecv else 0))
            return
        if kind == MACK or kind == MNAK:
            assert seq is not None
            self._multicast_feedback(h, src, kind, seq)
            return
        self.last_activity = self.clock()
        if kind == DATA:
            for m in msgs:
                m.via = src
                self._deliver(h, m, False)
            return
        if kind == RMCAST:
            assert seq is not None
            lst = list(msgs)
            for m in lst:
                m.via = src
            self._multicast_in(h, src, seq, lst)
            return
        if kind == BCAST or kind == MCAST:
            want = Kind.ROBOT if kind == BCAST else Kind.SERVICE
            for m in msgs:
                m.via = src
                for addr, a in list(h.agents.items()):
                    if addr.kind is want:
                        a.on_message(h.ctx[addr], m)
            return
        assert seq is not None and self.reliable is not None
        # acknowledged ``ack_delay`` later, cumulatively: one acknowledgement covers every
        # frame from ``src`` that arrived meanwhile
        h.ack_due.setdefault(src, self.clock() + self.reliable.ack_delay)
        exp = h.expected[src]
        if seq > exp:
            h.early[src][seq] = frame
            return
        if seq < exp:
            return  # a duplicate: acknowledged again
        for m in msgs:
            m.via = src
            self._deliver(h, m, False)
        exp += 1
        early = h.early[src]
        while exp in early:
            for m in decode_frame(self.cat, early.pop(exp))[3]:
                m.via = src
                self._deliver(h, m, False)
            exp += 1
        h.expected[src] = exp

    def _multicast_feedback(self, h: _Host, src: int, kind: int, word: int) -> None:
        """Robot ``src`` acknowledged ``h``'s multicast frames before ``word`` (``MACK``) or
        asks for those from ``word`` on (``MNAK``: resent to it alone)."""
        gen, n = word >> _GEN_SHIFT, word & _N_MASK
        mine = [w for w in h.mout if w >> _GEN_SHIFT == gen & _GEN_MASK]
        if kind == MACK:
            now = self.clock()
            last: list[Any] | None = None
            for w in mine:
                if w & _N_MASK < n and src in h.mout[w][1]:
                    rec = h.mout[w]
                    last = [rec[1].pop(src), rec[2]]
                    if not rec[1]:
                        del h.mout[w]
            for w, rec in h.mout.items():  # the head for ``src``
                if src in rec[1]:
                    if last is not None:  # progress: the next one's turn
                        rec[1][src][0], rec[1][src][2] = now + self._rto(h, src), now
                    elif w == _word(gen, n) and rec[1][src][1] > 0:
                        self._resend(src, rec[0])  # the answer to a probe: the head is lost
                    break
            if last is not None and last[0][1] == 0:  # a round trip, of a frame never resent
                self._sample(h, src, now - last[1])
            return
        for w in mine:
            rec = h.mout[w]
            if w & _N_MASK >= n and src in rec[1]:
                self._resend(src, rec[0])

    def _resend(self, dst: int, frame: bytes) -> None:
        self.counters.resent += 1
        self.counters.frame("resends", len(frame))
        self.transport.send(dst, frame)

    def _deliver(self, h: _Host, m: Message, broadcast: bool) -> None:
        if m.dst.index == ALL_SERVICES.index and m.dst.kind is Kind.SERVICE:
            self._to_services(h, [m])
            return
        a = h.agents.get(m.dst)
        if a is not None:
            a.on_message(h.ctx[m.dst], m)
        elif h.fallback is not None:
            h.fallback.on_message(h.ctx[FALLBACK], m)

    # -- the loop ------------------------------------------------------------------------
    def _tick(self) -> None:
        rel = self.reliable
        assert rel is not None
        now = self.clock()
        for h in list(self.hosts.values()):
            if h.ack_due:
                for src in [s for s, due in h.ack_due.items() if due <= now]:
                    del h.ack_due[src]
                    self._control(h, ACK, src, h.expected[src])
            if h.mack_due:
                for key in [k for k, due in h.mack_due.items() if due <= now]:
                    del h.mack_due[key]
                    self._control(h, MACK, key[0], _word(key[1], h.mrecv[key][0]))
            # one timer per receiver, on the oldest frame it has not acknowledged (the later
            # ones are resent when their turn comes, if the acknowledgements say they are lost)
            # (resent once; after that a 9-byte probe asks for the acknowledgement, and only
            # an answer that shows the frame missing has it resent: a silent robot costs
            # probes, not copies)
            for dst in [d for d, o in h.outstanding.items() if o]:
                seq, rec = next(iter(h.outstanding[dst].items()))
                if now >= rec[1] and self._retry(h, dst, rec, rel, now, 1):
                    self._resend_or_probe(h, dst, rec[0], rec[2], PROBE, seq)
            heads: set[int] = set()
            for w, rec in list(h.mout.items()):
                for dst in [v for v in rec[1] if v not in heads]:
                    heads.add(dst)
                    timer = rec[1][dst]
                    if now >= timer[0] and self._retry(h, dst, timer, rel, now, 0):
                        self._resend_or_probe(h, dst, rec[0], timer[1], MPROBE, w)

    def _resend_or_probe(
        self, h: _Host, dst: int, frame: bytes, resends: int, probe: int, word: int
    ) -> None:
        if resends <= 1:
            self._resend(dst, frame)
            return
        self.counters.resent += 1
        self.counters.frame("resends", FRAME_HEADER + 4)
        self.transport.send(dst, frame_header(probe, h.id, word))

    def _retry(
        self, h: _Host, dst: int, rec: list[Any], rel: ReliableSpec, now: float, at: int
    ) -> bool:
        """A frame's timer ran out (its deadline at ``rec[at]``, then its resends and the time
        since which ``dst`` is silent): resend it, or give up on ``dst`` once it has had every
        retry and ``give_up_s`` of silence: since the frame's turn came, nothing at all heard
        from ``dst`` (so a shorter measured timeout never gives up on a robot sooner, and an
        answered probe keeps a robot that lost the frame or its acknowledgements alive)."""
        silent = now - max(rec[at + 2], h.heard.get(dst, -math.inf))
        if rec[at + 1] >= rel.retries and silent >= rel.give_up_s:
            self._give_up(h, dst)
            return False
        rec[at + 1] += 1
        rec[at] = now + rel.timeout(self._rto(h, dst), rec[at + 1])
        return True

    def _rto(self, h: _Host, dst: int) -> float:
        """The first timeout towards ``dst``: ``rto`` until a round trip was measured, then
        the smoothed round trip plus four times its variation, within ``[min_rto, max_rto]``
        (RFC 6298)."""
        rel = self.reliable
        assert rel is not None
        est = h.rtt.get(dst)
        if est is None:
            return rel.rto
        return min(max(est[0] + 4 * est[1], rel.min_rto), rel.max_rto)

    def _sample(self, h: _Host, dst: int, rtt: float) -> None:
        est = h.rtt.get(dst)
        if est is None:
            h.rtt[dst] = [rtt, rtt / 2]
        else:
            est[1] = 0.75 * est[1] + 0.25 * abs(est[0] - rtt)
            est[0] = 0.875 * est[0] + 0.125 * rtt

    def _give_up(self, h: _Host, dst: int) -> None:
        if dst in h.down:
            return
        h.outstanding.pop(dst, None)
        h.down.add(dst)
        for w, rec in list(h.mout.items()):
            rec[1].pop(dst, None)
            if not rec[1]:
                del h.mout[w]
        for addr, a in list(h.agents.items()):
            a.on_peer_down(h.ctx[addr], dst)

    def run(self, until: Callable[[], bool], *, poll: float = 0.05) -> None:
        """Run the loop until ``until()`` is true (checked at least every ``poll`` seconds)."""
        self._next_tick = self.clock()
        while not self.stopped:
            self.step(poll)
            if until():
                break
            if self.reliable is not None and self.clock() >= self._next_tick:
                self._tick()
                self._flush()
                self._next_tick = self.clock() + self.reliable.tick

    def step(self, wait: float) -> None:
        """One turn: the frames that arrived, local messages, due timers, then the flush;
        blocks up to ``wait`` seconds when nothing is to be done."""
        busy = False
        for _ in range(10_000):
            try:
                dst, frame = self.inbox.get_nowait()
            except queue.Empty:
                break
            busy = True
            self._receive(dst, frame)
            self._drain_local()
        self._drain_local()
        now = self.clock()
        timers = self._timers
        while timers and timers[0][0] <= now:
            _, _, hid, addr, key = heapq.heappop(timers)
            h = self.hosts.get(hid)
            if h is None or addr is None or addr not in h.agents:
                continue
            busy = True
            h.agents[addr].on_timer(h.ctx[addr], key)
            self._drain_local()
        if self._dirty:
            self._flush()
            self.last_activity = self.clock()
            busy = True
        if busy:
            return
        if isinstance(self.clock, VirtualClock):  # idle: time jumps to what happens next
            nxt = min(timers[0][0] if timers else math.inf, self.clock() + wait)
            if self.reliable is not None:
                nxt = min(nxt, self._next_tick)
            self.clock.advance(nxt)
            return
        timeout = wait if not timers else max(0.0, min(wait, timers[0][0] - self.clock()))
        try:
            dst, frame = self.inbox.get(timeout=timeout)
        except queue.Empty:
            return
        self._receive(dst, frame)
        self._drain_local()
        if self._dirty:
            self._flush()

    def _drain_local(self) -> None:
        local = self._local
        while local:
            h, m = local.popleft()
            if h.id in self.hosts:
                self.last_activity = self.clock()
                self._deliver(h, m, False)


def frame_overhead() -> int:
    """Bytes of a frame header (without a sequence number)."""
    return FRAME_HEADER

"""The compact binary encoding of the swarm's messages and frames (``struct``, little endian).

A *frame* is what one robot hands the transport for one other robot (or for all, a broadcast):
a 5-byte frame header (kind, sender robot) and, for the reliable layer's frames, a 4-byte
sequence number (for a reliable multicast: its stream's generation in the top 12 bits, the
frame's number in the stream below), followed by messages. A *message* has an 11-byte
header: type code (1 byte), epoch (2), sender and receiver agents (4 each: the kind in the top
two bits, the index below), then its fixed fields and, for a type with records, a 4-byte
record count and the records.
``int`` fields are 4 bytes, ``float`` 8, ``bool`` 1, as in the simulator's size model; a few
fields are narrower (heights and pulse numbers: 2 bytes). :func:`size_table` compares every
type with the simulator's size model (docs/guide/deploying.md has the table).
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Iterator
from dataclasses import dataclass

from coalform.swarm.agent import Address, Kind, Message

__all__ = [
    "ACK",
    "BCAST",
    "DATA",
    "FRAME_HEADER",
    "GROUP_KINDS",
    "MACK",
    "MCAST",
    "MNAK",
    "MPROBE",
    "MSG_HEADER",
    "PROBE",
    "RDATA",
    "RMCAST",
    "Catalogue",
    "MsgSpec",
    "catalogue",
    "decode_frame",
    "encode_messages",
    "frame_header",
]

DATA, RDATA, ACK, BCAST, MCAST, RMCAST, MACK, MNAK, PROBE, MPROBE = range(10)
"""Frame kinds: plain data, reliable data (sequence number), acknowledgement, broadcast to the
robots, multicast to the service agents; reliable multicast (generation and number), its
cumulative acknowledgement and its negative acknowledgement (a gap: resend from here); and the
probes that ask a receiver at once for its acknowledgement of a robot pair's frames or of a
multicast stream."""
_SEQUENCED = frozenset((RDATA, ACK, RMCAST, MACK, MNAK, PROBE, MPROBE))
GROUP_KINDS = frozenset((BCAST, MCAST, RMCAST))
"""Frame kinds whose messages carry no receiver: every robot agent (a broadcast) or every
service agent (a multicast)."""
_FRAME = struct.Struct("<BI")
_SEQ = struct.Struct("<I")
_HDR = struct.Struct("<BHII")
_GROUP_HDR = struct.Struct("<BHI")
_LEN = struct.Struct("<I")
FRAME_HEADER = _FRAME.size
MSG_HEADER = _HDR.size
_KIND_SHIFT = 30
_GROUP_INDEX = (1 << _KIND_SHIFT) - 1
_ALL_ROBOTS = (int(Kind.ROBOT) << _KIND_SHIFT) | _GROUP_INDEX
_ALL_SERVICES = (int(Kind.SERVICE) << _KIND_SHIFT) | _GROUP_INDEX


@dataclass(frozen=True)
class MsgSpec:
    """One message type on the wire: its code, fixed fields and record fields (struct codes)."""

    name: str
    code: int
    fields: tuple[tuple[str, str], ...] = ()
    items: tuple[tuple[str, str], ...] = ()

    @functools.cached_property
    def fixed(self) -> struct.Struct:
        return struct.Struct("<" + "".join(c for _, c in self.fields))

    @functools.cached_property
    def item(self) -> struct.Struct:
        return struct.Struct("<" + "".join(c for _, c in self.items))

    def size(self, n_items: int = 0, *, addressed: bool = True) -> int:
        """Encoded bytes of one message with ``n_items`` records (without the frame header);
        ``addressed=False``: in a broadcast or multicast frame, whose receiver is implied."""
        body = (MSG_HEADER if addressed else _GROUP_HDR.size) + self.fixed.size
        return body + (_LEN.size + n_items * self.item.size if self.items else 0)


class Catalogue:
    """The message types of a protocol, by name and by code."""

    def __init__(self, specs: list[MsgSpec]) -> None:
        self.by_name = {s.name: s for s in specs}
        self.by_code = {s.code: s for s in specs}
        if len(self.by_name) != len(specs) or len(self.by_code) != len(specs):
            raise ValueError("duplicate message names or codes")

    def __getitem__(self, name: str) -> MsgSpec:
        return self.by_name[name]


def _addr(a: Address) -> int:
    return (int(a.kind) << _KIND_SHIFT) | a.index


@functools.lru_cache(maxsize=1 << 16)
def _unaddr(v: int) -> Address:
    return Address(Kind(v >> _KIND_SHIFT), v & ((1 << _KIND_SHIFT) - 1))


def encode_messages(cat: Catalogue, messages: list[Message], *, group: bool = False) -> bytes:
    """The messages' bytes, one after the other (a frame's body); ``group``: for a broadcast
    or multicast frame, without the receiver (every robot agent, every service agent)."""
    out = bytearray()
    for m in messages:
        spec = cat.by_name[m.type]
        if group:
            out += _GROUP_HDR.pack(spec.code, m.epoch, _addr(m.src))
        else:
            out += _HDR.pack(spec.code, m.epoch, _addr(m.src), _addr(m.dst))
        if spec.fields:
            out += spec.fixed.pack(*(m.fields[k] for k, _ in spec.fields))
        if spec.items:
            out += _LEN.pack(len(m.items))
            pack = spec.item.pack
            for rec in m.items:
                out += pack(*rec)
    return bytes(out)


def frame_header(kind: int, src: int, seq: int | None = None) -> bytes:
    """A frame's header: kind and sending robot, and the sequence number of reliable data."""
    head = _FRAME.pack(kind, src)
    return head if seq is None else head + _SEQ.pack(seq)


def decode_frame(cat: Catalogue, frame: bytes) -> tuple[int, int, int | None, Iterator[Message]]:
    """``(kind, sender robot, sequence number or acknowledged number, messages)``."""
    kind, src = _FRAME.unpack_from(frame, 0)
    pos = _FRAME.size
    seq = None
    if kind in _SEQUENCED:
        (seq,) = _SEQ.unpack_from(frame, pos)
        pos += _SEQ.size
    group = None if kind not in GROUP_KINDS else _ALL_ROBOTS if kind == BCAST else _ALL_SERVICES
    return kind, src, seq, _messages(cat, frame, pos, group)


def _messages(cat: Catalogue, buf: bytes, pos: int, group: int | None) -> Iterator[Message]:
    end = len(buf)
    while pos < end:
        if group is None:
            code, epoch, src, dst = _HDR.unpack_from(buf, pos)
            pos += _HDR.size
        else:
            code, epoch, src = _GROUP_HDR.unpack_from(buf, pos)
            dst = group
            pos += _GROUP_HDR.size
        spec = cat.by_code[code]
        fields = {}
        if spec.fields:
            vals = spec.fixed.unpack_from(buf, pos)
            pos += spec.fixed.size
            fields = {k: v for (k, _), v in zip(spec.fields, vals, strict=True)}
        items: list[tuple[object, ...]] = []
        if spec.items:
            (n,) = _LEN.unpack_from(buf, pos)
            pos += _LEN.size
            it = spec.item
            items = list(it.iter_unpack(buf[pos : pos + n * it.size])) if n else []
            pos += n * it.size
        yield Message(spec.name, _unaddr(src), _unaddr(dst), epoch, fields, items)


@functools.lru_cache(maxsize=8)
def catalogue(mask_words: int = 1) -> Catalogue:
    """The swarm's message types (service-flow's and GRAPE's); a robot's service set travels
    as ``mask_words`` 4-byte bitmask words.

    Examples
    --------
    >>> cat = catalogue(1)
    >>> cat["join"].size(), cat["handover"].size(3), cat["assign"].size()
    (15, 41, 15)
    """
    masks = tuple((f"mask{w}", "I") for w in range(mask_words))
    specs = [
        MsgSpec("demand", 1, (("count", "i"), ("utility", "d"))),
        MsgSpec("open", 2, (("demand", "i"),)),
        MsgSpec("join", 3, masks),
        MsgSpec(
            "status",
            4,
            (("pulse", "H"), ("height", "H"), ("excess", "i"), ("held", "i"), ("closed", "?")),
        ),
        MsgSpec("handover", 5, (("pulse", "H"),), items=(("robot", "I"), *masks)),
        MsgSpec("release", 6),
        MsgSpec("assign", 7, (("task", "i"),)),
        MsgSpec("roster", 8, items=(("robot", "I"),)),
        MsgSpec("dismiss", 9),
        MsgSpec(
            "census",
            10,
            items=(("task", "I"), ("count", "i"), ("utility", "d"), ("live", "?")),
        ),
        MsgSpec("census-robots", 11, items=(*masks, ("count", "I"))),
        MsgSpec("select", 12, (("final", "?"),), items=(("task", "I"),)),
        MsgSpec("drop", 13),
        MsgSpec("readmit", 14),
        MsgSpec("restart", 15, items=(("host", "I"),)),
        # a reserve robot's watch over the service hosts: answered by the acknowledgement
        MsgSpec("probe", 30),
        # the greedy drop rules and re-admission: a service's proposals of a pulse, and the
        # recall of the released robots after a re-admission
        MsgSpec("candidate", 31, (("pulse", "H"),), items=(("task", "I"), ("score", "d"))),
        MsgSpec("recall", 32, (("pulse", "H"), ("demand", "i"))),
        # GRAPE: a robot's belief about the partition (every robot's task, -1 void), with the
        # evolution number and time stamp of the distributed mutex
        MsgSpec("grape_state", 40, (("evolution", "I"), ("stamp", "d")), items=(("task", "i"),)),
    ]
    return Catalogue(specs)


def size_table(mask_words: int = 1) -> list[tuple[str, int, int | None, str]]:
    """``(type, swarm bytes, simulator bytes, records)`` for every service-flow type that the
    simulator's size model also has (records: a message's size grows by that per record).

    Examples
    --------
    >>> rows = {r[0]: r for r in size_table()}
    >>> rows["join"][1:3]
    (15, 16)
    """
    from coalform.algorithms.service_flow.messages import catalogue as sim_catalogue

    sim = sim_catalogue(mask_words, utility_in_demand=True)
    cat = catalogue(mask_words)
    rows = []
    for name, spec in cat.by_name.items():
        s = sim.get(name)
        per = f"+{spec.item.size} (simulator +{s.item_size})" if spec.items and s else ""
        rows.append((name, spec.size(), None if s is None else s.size(), per))
    return rows

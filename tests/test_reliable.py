"""Tests of the reliable-delivery layer (:mod:`coalform.network.reliable`) on its own, with no
algorithm: delivery probability with custody transfer (statistical), expected copies and
acknowledgements per hop, duplicate suppression, reordering under delay, give-up reporting,
repeated broadcasts, the deadline, the adaptive timeout and the pass-through."""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import networkx as nx
import numpy as np
import pytest

from coalform.errors import InvalidParameterError
from coalform.network.channel import ChannelSpec
from coalform.network.engine import Engine
from coalform.network.failures import FailureSchedule
from coalform.network.message import AgentKind, message_type
from coalform.network.model import Network
from coalform.network.reliable import ReliableSpec, ReliableTransport, ack_type, stamped
from coalform.network.topology import Topology

_R, _T, _S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE
PING = message_type("ping", _R, _T, fields={"x": "int"})
LIST = message_type("list", _R, _T, items={"v": "int"})
HELLO = message_type("hello", _S, _R, fields={"d": "int"})
PEER = message_type("peer", _S, _S, fields={"h": "int"})


def within(count: float, n: int, p: float, sigmas: float = 5.0) -> bool:
    """``count`` successes of ``n`` trials is plausible for probability ``p``."""
    sd = max((n * p * (1 - p)) ** 0.5, 1.0)
    return abs(count - n * p) <= sigmas * sd


def path(n: int) -> Topology:
    return Topology(n, "path", nx.path_graph(n))


def engine(
    topology: Topology,
    *,
    m: int = 1,
    services: int = 1,
    seed: int = 0,
    channel: ChannelSpec | None = None,
    failures: FailureSchedule | None = None,
) -> Engine:
    net = None
    if channel is not None or failures is not None:
        net = Network(
            topology,
            channel=channel,
            failures=failures,
            channel_rng=np.random.default_rng(seed),
        )
    return Engine(
        n_robots=topology.n, n_tasks=m, n_services=services, topology=topology, network=net
    )


class Transmissions:
    """Counts transmissions by type through the engine's observer hook."""

    def __init__(self, eng: Engine) -> None:
        self.by_type: dict[str, int] = defaultdict(int)
        eng.observe(self._see)

    def _see(self, batch: Any, tx: np.ndarray) -> None:
        self.by_type[batch.type.name] += int(tx.sum())


def far_tasks(eng: Engine, m: int, node: int) -> None:
    """Host every task agent on robot ``node`` (so robot 0 -> task j travels ``node`` hops)."""
    eng.rehost(_T, np.arange(m), node)


# ---------------------------------------------------------------- message types
def test_stamped_adds_a_step_number_and_keeps_the_name():
    s = stamped(LIST)
    assert s.name == "list" and s.size(3) == LIST.size(3) + 4
    assert stamped(s) is s
    assert ack_type(_S, _R, "sf-").name == "sf-ack-sr" and ack_type(_S, _R).size() == 20


def test_spec_is_validated_once():
    with pytest.raises(InvalidParameterError):
        ReliableSpec(rto=0)
    with pytest.raises(InvalidParameterError):
        ReliableSpec(retries=-1)
    with pytest.raises(InvalidParameterError):
        ReliableSpec(transport="carrier-pigeon")  # type: ignore[arg-type]
    assert ReliableSpec().hop_retries_on(path(3)) == 3
    assert ReliableSpec(transport="end-to-end").hop_retries_on(path(3)) is None


# ---------------------------------------------------------------- pass-through
def _raw_and_layered(layered: bool) -> tuple[Any, ...]:
    """A small script of sends and broadcasts, on the engine itself or through the layer."""
    eng = Engine(n_robots=4, n_tasks=1, n_services=1)
    tr = ReliableTransport(eng)
    assert tr.passthrough  # engine.reliable
    if layered:
        tr.send(PING, [0, 1, 2], 0, fields={"x": [1, 2, 3]})
        tr.broadcast(HELLO, [0], fields={"d": [5]})
        first = tr.exchange()
        tr.send(LIST, [3], [0], items={"v": [1, 2]}, counts=[2])
        tr.exchange()
        assert tr.gave_up(PING)[0].size == 0 and tr.step == 0
    else:
        eng.send(PING, [0, 1, 2], 0, fields={"x": [1, 2, 3]})
        eng.broadcast(HELLO, [0], scope="all", fields={"d": [5]})
        first = eng.deliver()
        eng.send(LIST, [3], [0], items={"v": [1, 2]}, counts=[2])
        eng.deliver()
    s = eng.stats()
    return s.bytes, s.rounds, dict(s.bytes_by_type), first.get(PING).fields["x"].tolist()


def test_passthrough_costs_exactly_the_raw_engine():
    """On the perfect network the layer is the engine: same bytes, types and rounds."""
    assert _raw_and_layered(True) == _raw_and_layered(False)


def test_multicast_is_one_broadcast_passing_through_on_the_complete_network():
    eng = Engine(n_robots=4, n_tasks=0, n_services=3)
    tr = ReliableTransport(eng)
    tr.multicast(PEER, [0, 2], fields={"h": [1, 2]})
    inbox = tr.exchange()
    assert eng.stats().messages_by_type["peer"] == 2  # two broadcasts
    msg, recv = inbox.get(PEER).heard()
    pairs = sorted(zip(msg.tolist(), recv.tolist(), strict=True))
    assert pairs == [(0, 1), (0, 2), (1, 0), (1, 1)]  # each heard by the others
    eng = Engine(n_robots=4, n_tasks=0, n_services=3)
    tr = ReliableTransport(eng, passthrough=False)
    tr.multicast(PEER, [0, 2], fields={"h": [1, 2]})
    b = tr.exchange().get(PEER)
    assert sorted(zip(b.src.tolist(), b.dst.tolist(), b.fields["h"].tolist(), strict=True)) == [
        (0, 1, 1),
        (0, 2, 1),
        (2, 0, 2),
        (2, 1, 2),
    ]
    assert eng.stats().messages_by_type["ack-ss"] == 4


# ---------------------------------------------------------------- the reliable step
def test_perfect_network_one_copy_and_one_ack_each_in_two_rounds():
    eng = Engine(n_robots=5, n_tasks=5, n_services=1)
    tr = ReliableTransport(eng, passthrough=False)
    tr.send(LIST, [0, 1, 2], [4, 3, 2], items={"v": [1, 2, 3, 4, 5, 6]}, counts=[1, 2, 3])
    b = tr.exchange().get(LIST)
    s = eng.stats()
    assert s.rounds == 2 and tr.step == 1 and tr.resent == 0
    # (16 + 4 step) per message + 4 per record; a 20-byte acknowledgement each
    assert s.bytes_by_type == {"list": 3 * 20 + 6 * 4, "ack-tr": 3 * 20}
    assert b.counts.tolist() == [1, 2, 3] and b.fields["step"].tolist() == [1, 1, 1]
    assert np.asarray(b.items["v"]).tolist() == [1, 2, 3, 4, 5, 6]


@pytest.mark.parametrize(("loss", "retries_hop", "hops"), [(0.3, 1, 4), (0.2, 3, 6), (0.4, 0, 2)])
def test_custody_delivery_probability_per_sending(loss, retries_hop, hops):
    """One sending (retries=0) over ``h`` hops with custody transfer arrives with probability
    ``(1 - P^(R+1))^h``; its acknowledgement, also relayed with custody, comes back with
    ``(1 - P^(R+1))^(2h)``: the rest are given up."""
    m = 3000
    eng = engine(path(hops + 1), m=m, seed=hops, channel=ChannelSpec(loss=loss))
    far_tasks(eng, m, hops)
    spec = ReliableSpec(retries=0, transport="custody", hop_retries=retries_hop)
    tr = ReliableTransport(eng, spec)
    assert not tr.passthrough and tr.hop_retries == retries_hop
    tr.send(PING, 0, np.arange(m), fields={"x": np.arange(m)})
    b = tr.exchange().get(PING)
    hop_ok = 1 - loss ** (retries_hop + 1)
    assert within(len(b), m, hop_ok**hops)
    _, lost = tr.gave_up(PING)
    assert within(m - len(lost), m, hop_ok ** (2 * hops))
    assert set(lost.tolist()) | set(b.dst.tolist()) == set(range(m))  # delivered or reported
    assert np.array_equal(b.fields["x"], b.dst)


def test_end_to_end_delivery_probability_per_sending():
    m, loss, hops = 3000, 0.1, 5
    eng = engine(path(hops + 1), m=m, seed=1, channel=ChannelSpec(loss=loss))
    far_tasks(eng, m, hops)
    tr = ReliableTransport(eng, ReliableSpec(retries=0, transport="auto"))
    assert tr.hop_retries == 3  # auto: custody on the multi-hop path
    tr = ReliableTransport(eng, ReliableSpec(retries=0, transport="end-to-end"))
    assert tr.hop_retries is None
    tr.send(PING, 0, np.arange(m), fields={"x": 0})
    assert within(len(tr.exchange().get(PING)), m, (1 - loss) ** hops)


def test_expected_copies_and_acks_end_to_end_one_hop():
    """Sendings until a round trip succeeds: ``E[T] = sum_{a<=retries} q^a`` with ``q = 1 -
    (1 - P)^2``; each copy that arrives is acknowledged (``E[T] (1 - P)`` acks, Wald)."""
    m, loss, retries = 4000, 0.3, 2
    eng = engine(Topology(2), m=m, seed=3, channel=ChannelSpec(loss=loss))
    far_tasks(eng, m, 1)
    tr = ReliableTransport(eng, ReliableSpec(retries=retries, rto=2))  # a round trip: 2
    tr.send(PING, 0, np.arange(m), fields={"x": 0})
    b = tr.exchange().get(PING)
    q = 1 - (1 - loss) ** 2
    copies = sum(q**a for a in range(retries + 1))
    got = eng.stats().messages_by_type
    assert abs(got["ping"] / m - copies) < 5 * np.sqrt(2.0 / m)
    assert abs(got["ack-tr"] / m - copies * (1 - loss)) < 5 * np.sqrt(2.0 / m)
    assert tr.resent == got["ping"] - m
    lost = tr.gave_up(PING)[1]
    assert within(len(lost), m, q ** (retries + 1))
    # every message acknowledged was delivered (a given-up one may have been, its acks lost)
    assert set(range(m)) - set(lost.tolist()) <= set(b.dst.tolist())
    assert within(len(b), m, 1 - loss ** (retries + 1))


def test_expected_custody_transmissions_and_hop_acks_per_hop():
    """Per hop and sending: ``E[min(Geometric((1 - P)^2), R + 1)]`` data transmissions and one
    ``custody-ack`` per copy the next robot received."""
    m, loss, r = 4000, 0.2, 3
    eng = engine(Topology(2, "pair", nx.path_graph(2)), m=m, seed=4, channel=ChannelSpec(loss=loss))
    far_tasks(eng, m, 1)
    tx = Transmissions(eng)
    tr = ReliableTransport(eng, ReliableSpec(retries=0, transport="custody", hop_retries=r))
    tr.send(PING, 0, np.arange(m), fields={"x": 0})
    delivered = len(tr.exchange().get(PING))
    q = (1 - loss) ** 2
    want = sum((1 - q) ** a for a in range(r + 1))  # E[min(T, R + 1)]
    assert abs(tx.by_type["ping"] / m - want) < 5 * np.sqrt(1.0 / m)
    # every copy and acknowledgement is counted by the engine, in bytes too
    s = eng.stats()
    assert s.bytes_by_type["ping"] == 20 * tx.by_type["ping"]
    assert s.bytes_by_type["custody-ack"] == 12 * tx.by_type["custody-ack"]
    # hop acknowledgements: every copy the next robot got, ``E[min(T, R + 1)] (1 - P)`` per
    # relayed message (Wald); relayed are the data and, for each delivered, its acknowledgement
    relayed = m + delivered
    assert abs(tx.by_type["custody-ack"] / (relayed * want * (1 - loss)) - 1) < 0.05


def test_duplicates_suppressed_and_every_copy_acknowledged():
    """A timeout shorter than the delay resends before the acknowledgement is back: several
    copies arrive, each acknowledged, the inbox holds one per message."""
    m = 50
    eng = engine(Topology(2), m=m, seed=5, channel=ChannelSpec(delay=(2, 2)))
    far_tasks(eng, m, 1)
    tr = ReliableTransport(eng, ReliableSpec(rto=1, retries=5))
    tr.send(PING, 0, np.arange(m), fields={"x": np.arange(m) * 10})
    b = tr.exchange().get(PING)
    assert sorted(b.dst.tolist()) == list(range(m))
    assert np.array_equal(b.fields["x"], b.dst * 10)
    got = eng.stats().messages_by_type
    assert got["ping"] == 6 * m and tr.resent == 5 * m  # resent every round until acked
    assert got["ack-tr"] == 4 * m  # the copies of rounds 0 to 3 arrived by round 5
    assert tr.gave_up(PING)[0].size == 0
    assert tr.rtt == 0  # Karn: every message was resent, so no round trip was timed
    # the late copies of step 1 still in flight are not step 2's messages
    tr.send(PING, 0, [0], fields={"x": 7})
    b2 = tr.exchange().get(PING)
    assert b2.fields["x"].tolist() == [7] and b2.fields["step"].tolist() == [2]


def test_two_unicasts_of_one_type_between_one_pair_in_one_step_are_refused():
    """The receiver keeps one copy per (sender, type, step) and an acknowledgement names the
    pair, so a second message between the same pair would be dropped as a duplicate: the
    transport refuses it (in one call or across calls) instead of losing it silently."""
    eng = engine(Topology(2), m=2, channel=ChannelSpec(loss=0.1))
    tr = ReliableTransport(eng)
    with pytest.raises(ValueError, match="merge them"):
        tr.send(PING, [0, 0], [1, 1], fields={"x": [1, 2]})
    tr.send(PING, 0, 1, fields={"x": 1})
    with pytest.raises(ValueError, match="merge them"):
        tr.send(PING, 0, 1, fields={"x": 2})
    tr.send(PING, 0, 0, fields={"x": 3})  # another receiver: fine
    tr.send(LIST, 0, 1, items={"v": [4]}, counts=[1])  # another type: fine
    got = tr.exchange()
    assert sorted(got.get(PING).fields["x"].tolist()) == [1, 3] and len(got.get(LIST)) == 1


def test_reordering_under_delay_is_harmless():
    """Copies overtake each other (delay 0-3): each message arrives once, with its own fields
    and records, in another order than it was posted."""
    m = 400
    eng = engine(Topology(3), m=m, seed=6, channel=ChannelSpec(delay=(0, 3)))
    far_tasks(eng, m, 2)
    tr = ReliableTransport(eng, ReliableSpec(rto=2, retries=20))
    order = np.random.default_rng(0).permutation(m)
    tr.send(PING, 0, order, fields={"x": order + 1000})
    tr.send(LIST, 1, order, items={"v": np.repeat(order, 2)}, counts=2)
    inbox = tr.exchange()
    b, li = inbox.get(PING), inbox.get(LIST)
    assert sorted(b.dst.tolist()) == list(range(m)) and not np.array_equal(b.dst, order)
    assert np.array_equal(b.fields["x"], b.dst + 1000)
    assert np.array_equal(np.asarray(li.items["v"]), np.repeat(li.dst, 2))


def test_adaptive_timeout_grows_to_the_longest_round_trip():
    """Round trips take 4 to 8 rounds (delay 1-3 each way, plus the two deliveries). From
    ``rto = 4`` every step times the messages acknowledged before their first timeout, so the
    timeout grows by one per step until it exceeds every round trip; then nothing is resent."""
    m = 400
    eng = engine(Topology(2), m=m, seed=9, channel=ChannelSpec(delay=(1, 3)))
    far_tasks(eng, m, 1)
    tr = ReliableTransport(eng, ReliableSpec(rto=4, retries=20))
    rtts, resent = [], []
    for _ in range(6):
        before = tr.resent
        tr.send(PING, 0, np.arange(m), fields={"x": 0})
        tr.exchange()
        rtts.append(tr.rtt)
        resent.append(tr.resent - before)
    assert rtts == [4, 5, 6, 7, 8, 8]
    assert resent[0] > 0 and resent[-1] == 0


def test_give_up_reports_exactly_the_silent_receivers():
    down = [2, 4]
    sched = FailureSchedule(
        6, np.array(down), np.zeros(2, dtype=np.int64), np.full(2, -1, dtype=np.int64)
    )
    eng = engine(Topology(6), m=6, failures=sched)
    eng.rehost(_T, np.arange(6), np.arange(6))  # task j on robot j
    tr = ReliableTransport(eng, ReliableSpec(rto=2, retries=3))
    assert not tr.passthrough  # a failure schedule: the deployment is not reliable
    tr.send(PING, 0, np.arange(1, 6), fields={"x": 0})
    b = tr.exchange().get(PING)
    src, dst = tr.gave_up(PING)
    assert sorted(dst.tolist()) == down and (src == 0).all()
    assert sorted(b.dst.tolist()) == [1, 3, 5]
    # each silent receiver got retries + 1 sendings; the step lasted until the last timeout
    assert eng.stats().messages_by_type["ping"] == 3 + 2 * 4
    assert eng.round == 4 * 2
    assert tr.gave_up(LIST)[0].size == 0


def test_repeated_broadcasts_and_heard_tracking():
    eng = Engine(n_robots=4, n_tasks=1, n_services=2)
    tr = ReliableTransport(
        eng, ReliableSpec(rto=3, repeats=3), passthrough=False, track=((_S, _S),)
    )
    tr.broadcast(HELLO, [0, 1], fields={"d": [4, 5]})
    tr.broadcast(HELLO, [1], fields={"d": [6]}, repeats=1)
    tr.send(PEER, 0, 1, fields={"h": 1})
    b = tr.exchange().get(HELLO)
    assert eng.stats().messages_by_type["hello"] == 3 * 2 + 1
    assert len(b) == 7  # every copy heard is delivered (receivers read them with heard())
    assert tr.heard(_S, _S).tolist() == [[False, True], [True, False]]  # message, ack
    # repeats at rounds 0, 3 and 6; then the step waits for delayed copies, rtt - 1 = 1 round
    assert tr.rtt == 2 and eng.round == 8


def test_deadline_gives_up_what_is_unacknowledged():
    eng = engine(Topology(2), m=1, seed=8, channel=ChannelSpec(delay=(3, 3)))
    far_tasks(eng, 1, 1)
    tr = ReliableTransport(eng, ReliableSpec(rto=10, retries=5), deadline=2)
    tr.send(PING, 0, 0, fields={"x": 1})
    tr.exchange()
    assert eng.round == 2 and tr.gave_up(PING)[1].tolist() == [0]
    tr.deadline = 100
    tr.send(PING, 0, 0, fields={"x": 1})
    assert len(tr.exchange().get(PING)) == 1


def test_engine_reliable_is_the_perfect_deployment():
    topo = Topology(3)
    assert Engine(n_robots=3, n_tasks=0, n_services=0).reliable
    assert engine(topo, channel=ChannelSpec()).reliable  # a model that changes nothing
    assert not engine(topo, channel=ChannelSpec(loss=0.1)).reliable
    assert not engine(topo, channel=ChannelSpec(delay=(0, 1))).reliable
    one = np.ones(1, np.int64)
    sched = FailureSchedule(3, one, 100 * one, -one)  # nobody down before round 100
    assert not engine(topo, failures=sched).reliable
    from coalform.network.engine import Channel

    class Drop(Channel):
        def transmit(self, batch: Any, round: int) -> list[Any]:
            return []

    assert not Engine(n_robots=3, n_tasks=0, n_services=0, channel=Drop()).reliable

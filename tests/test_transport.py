"""transport = raw | reliable for the paper's algorithms (coalform.algorithms.transport)."""

from __future__ import annotations

import numpy as np
import pytest

from coalform.algorithms.transport import ReliableEngine, over
from coalform.errors import InvalidParameterError
from coalform.network import AgentKind, Engine, Topology, message_type
from coalform.network.channel import ChannelSpec
from coalform.network.model import Network
from coalform.pipeline import solve
from coalform.problem import generate

PAPER = ("grape", "grape-paper", "rachna", "rachna-dt", "sda-sco", "sda-m")
R, T = AgentKind.ROBOT, AgentKind.TASK
BID = message_type("bid", T, R, fields={"x": "int"}, items={"r": "int"})


def problem(name: str, n: int = 24, seed: int = 0):  # type: ignore[no-untyped-def]
    s, k = (1, 1) if name.startswith("grape") else (3, 2)
    return generate(n, 20, s, k, seed=seed)


def signature(out):  # type: ignore[no-untyped-def]
    a = out.allocation
    alloc = None if a is None else (a.task.tolist(), a.service.tolist())
    return (out.status.value, alloc, out.utility, out.rounds, out.communication_bytes, out.messages)


@pytest.mark.parametrize("name", PAPER)
def test_reliable_is_raw_byte_for_byte_on_the_perfect_network(name: str) -> None:
    p = problem(name)
    for topo in ("complete", "ring"):
        raw = solve(p, name, seed=2, topology=topo)
        rel = solve(p, name, seed=2, topology=topo, params={"transport": "reliable"})
        assert signature(rel) == signature(raw), (name, topo)
        assert rel.params["transport"] == "reliable" and raw.params["transport"] == "raw"


@pytest.mark.parametrize("name", PAPER)
@pytest.mark.parametrize("topology", ["complete", "geometric:0.45"])
def test_with_reliable_transport_a_lost_message_only_delays(name: str, topology: str) -> None:
    # no crashes: under loss=0.1,delay=1-3 the auctions see the perfect network's rounds (every
    # message acknowledged, resent, deduplicated, in posting order), so they end with the
    # lossless allocation, in more engine rounds; GRAPE's neighbour broadcasts are repeated,
    # not acknowledged, and late copies reorder its gossip: another stable partition, of the
    # same utility here (coalform.algorithms.transport)
    n = 16 if name == "sda-sco" else 20
    for seed in (0, 1) if topology == "complete" else (0,):
        p = problem(name, n, seed)
        lossless = solve(p, name, seed=seed, topology=topology)
        lossy = {"channel": "loss=0.1,delay=1-3", "seed": seed, "topology": topology}
        rel = solve(p, name, params={"transport": "reliable"}, **lossy)  # type: ignore[arg-type]
        assert rel.status.value == lossless.status.value, (name, seed, rel.message)
        assert rel.utility == lossless.utility, (name, seed)
        assert rel.allocation is not None and lossless.allocation is not None
        if not name.startswith("grape"):  # the auctions' every message is acknowledged
            assert rel.allocation.task.tolist() == lossless.allocation.task.tolist(), (name, seed)
        assert rel.rounds > lossless.rounds
        assert rel.communication_bytes > lossless.communication_bytes  # acks, resends


def test_reliable_transport_parameter_is_checked() -> None:
    with pytest.raises(InvalidParameterError, match="transport: must be one of raw, reliable"):
        solve(problem("rachna"), "rachna", params={"transport": "tcp"})
    eng = Engine(n_robots=2, n_tasks=1, n_services=1)
    assert over(eng, "raw") is eng and over(eng, "reliable") is eng  # perfect: pass-through


def lossy_engine(loss: float, seed: int, n: int = 4, m: int = 2) -> Engine:
    topo = Topology(n)
    net = Network(
        topo, channel=ChannelSpec(loss=loss, delay=(0, 2)), channel_rng=np.random.default_rng(seed)
    )
    return Engine(n_robots=n, n_tasks=m, n_services=1, topology=topo, network=net)


def test_several_messages_of_one_pair_in_a_step_all_arrive_once_in_posting_order() -> None:
    # the layer keeps one message per (type, sender, receiver) and step; the view sends the
    # k-th of a pair as its own type and restores the name and the posting order
    for seed in range(20):
        inner = lossy_engine(0.3, seed)
        eng = over(inner, "reliable")
        assert isinstance(eng, ReliableEngine)
        eng.send(BID, src=[0, 1, 0], dst=[2, 2, 2], fields={"x": [1, 2, 3]},
                 items={"r": [10, 11, 20, 30, 31, 32]}, counts=[2, 1, 3])  # fmt: skip
        assert not eng.idle
        eng.send(BID, src=0, dst=2, fields={"x": 4}, items={"r": [40]}, counts=1)
        inbox = eng.deliver()
        assert eng.idle and eng.round == 1 and inner.round > 1
        got = inbox.get(BID)
        assert got.type.name == "bid"
        assert got.fields["x"].tolist() == [1, 2, 3, 4]
        assert got.src.tolist() == [0, 1, 0, 0] and got.dst.tolist() == [2, 2, 2, 2]
        assert got.counts.tolist() == [2, 1, 3, 1]
        assert got.items["r"].tolist() == [10, 11, 20, 30, 31, 32, 40]
        assert eng.stats().messages_lost >= 0 and eng.stats() == inner.stats()


def test_the_view_counts_every_copy_on_the_wrapped_engine() -> None:
    inner = lossy_engine(0.0, 0)
    eng = ReliableEngine(inner)  # forced over a channel without loss: 1 copy, 1 ack each
    eng.send(BID, src=[0, 1], dst=[2, 3], fields={"x": 0}, items={"r": [1, 2]}, counts=1)
    eng.deliver()
    st = inner.stats()
    size = BID.fixed_size + 4 + BID.item_size  # the layer's 4-byte step number
    assert st.messages_by_type == {"bid": 2, "ack-rt": 2}
    assert st.bytes_by_type["bid"] == 2 * size and st.bytes_by_type["ack-rt"] == 2 * 20

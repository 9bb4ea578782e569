"""The message engine: accounting checked by hand, multi-hop relaying, scopes, channel hook."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from coalform.network import (
    AgentKind,
    Batch,
    Channel,
    Engine,
    SharedItems,
    Topology,
    message_type,
)

R, T, S = AgentKind.ROBOT, AgentKind.TASK, AgentKind.SERVICE

PING = message_type("ping", R, T, fields={"x": "int"})  # 12 + 4 = 16 bytes
OFFER = message_type("offer", T, R, fields={"price": "float"}, items={"r": "int", "w": "float"})
# offer: 12 + 8 + 4 (length) = 24 bytes, plus 12 per record
CHAT = message_type("chat", R, R, fields={"b": "bool"})  # 13 bytes
BELIEF = message_type("belief", R, R, fields={"e": "int"}, items={"t": "int"})  # 20 + 4/record


def path_engine(n: int, m: int = 1, s: int = 1) -> Engine:
    return Engine(
        n_robots=n, n_tasks=m, n_services=s, topology=Topology(n, "path", nx.path_graph(n))
    )


def test_unicast_accounting_by_hand() -> None:
    eng = Engine(n_robots=3, n_tasks=2, n_services=1)
    eng.send(PING, src=[0, 1, 2], dst=[0, 0, 1], fields={"x": [7, 8, 9]})
    eng.send(
        OFFER, src=1, dst=2, fields={"price": 2.5}, items={"r": [0, 1], "w": [1.0, 2.0]}, counts=2
    )
    st_ = eng.stats()
    assert st_.bytes == 3 * 16 + (24 + 2 * 12)
    assert st_.messages == 4 and st_.transmissions == 4 and st_.rounds == 0
    assert st_.bytes_by_kind == {"robot": 48, "task": 48}
    assert st_.bytes_by_type == {"ping": 48, "offer": 48}
    assert st_.messages_by_type == {"ping": 3, "offer": 1}
    inbox = eng.deliver()
    assert eng.stats().rounds == 1 and inbox.round == 0
    ping = inbox.get(PING)
    assert ping.src.tolist() == [0, 1, 2] and ping.dst.tolist() == [0, 0, 1]
    assert ping.fields["x"].tolist() == [7, 8, 9]
    offer = inbox.get(OFFER)
    assert offer.records(0)["r"].tolist() == [0, 1] and offer.counts.tolist() == [2]
    # delivered once: the next round is empty
    assert eng.deliver().empty


def test_sender_arrays_are_copied() -> None:
    eng = Engine(n_robots=2, n_tasks=1, n_services=1)
    x = np.array([1, 2])
    eng.send(PING, src=[0, 1], dst=0, fields={"x": x})
    x[:] = 0
    assert eng.deliver().get(PING).fields["x"].tolist() == [1, 2]


def test_multi_hop_relaying_on_a_path_counts_every_hop() -> None:
    n = 6
    eng = path_engine(n, m=1, s=2)  # task 0 on robot 0; service agents on robots 0 and 3
    eng.send(CHAT, src=0, dst=5, fields={"b": True})  # 5 hops
    assert eng.stats().transmissions == 5 and eng.stats().bytes == 5 * 13
    eng.send(PING, src=[5, 0, 2], dst=0, fields={"x": 1})  # 5 hops, same node (1), 2 hops
    assert eng.stats().transmissions == 5 + 5 + 1 + 2
    assert eng.stats().messages == 4
    assert eng.stats().bytes == 5 * 13 + (5 + 1 + 2) * 16
    svc = message_type("svc", S, T, fields={"x": "int"})
    before = eng.stats().transmissions
    eng.send(svc, src=1, dst=0, fields={"x": 0})  # service 1 lives on robot 3: 3 hops
    assert eng.stats().transmissions - before == 3
    assert eng.host(S, [0, 1]).tolist() == [0, 3]


def test_multi_hop_grid_and_ring_hops() -> None:
    ring = Engine(
        n_robots=8, n_tasks=1, n_services=1, topology=Topology(8, "ring", nx.cycle_graph(8))
    )
    ring.send(CHAT, src=[0, 0, 0], dst=[4, 7, 2], fields={"b": False})
    assert ring.stats().transmissions == 4 + 1 + 2


def test_broadcast_neighbours_one_transmission_reaches_neighbours_only() -> None:
    eng = path_engine(5)
    eng.broadcast(CHAT, [2, 0], scope="neighbours", fields={"b": [True, False]})
    assert eng.stats().transmissions == 2 and eng.stats().bytes == 2 * 13
    batch = eng.deliver().get(CHAT)
    msg, recv = batch.heard()
    pairs = sorted(zip(msg.tolist(), recv.tolist(), strict=True))
    assert pairs == [(0, 1), (0, 3), (1, 1)]


def test_broadcast_neighbours_complete_network() -> None:
    eng = Engine(n_robots=4, n_tasks=0, n_services=0)
    eng.broadcast(CHAT, [1], scope="neighbours", fields={"b": True})
    assert eng.stats().transmissions == 1
    msg, recv = eng.deliver().get(CHAT).heard()
    assert sorted(recv.tolist()) == [0, 2, 3] and set(msg.tolist()) == {0}


def test_broadcast_all_floods_on_a_graph_one_transmission_on_complete() -> None:
    tell = message_type("tell", T, R, fields={"x": "int"})
    full = Engine(n_robots=5, n_tasks=2, n_services=1)
    full.broadcast(tell, [0, 1], scope="all", fields={"x": 3})
    assert full.stats().transmissions == 2 and full.stats().bytes == 2 * 16
    _msg, recv = full.deliver().get(tell).heard()
    assert len(recv) == 10  # every robot hears both (different kinds: nobody excluded)
    path = path_engine(5, m=2)
    path.broadcast(tell, [0], scope="all", fields={"x": 3})
    assert path.stats().transmissions == 5 and path.stats().bytes == 5 * 16
    path.broadcast(CHAT, [2], scope="all", fields={"b": True})
    _msg, recv = path.deliver().get(CHAT).heard()
    assert sorted(recv.tolist()) == [0, 1, 3, 4]


def test_scope_errors() -> None:
    eng = Engine(n_robots=3, n_tasks=1, n_services=1)
    with pytest.raises(ValueError, match="between robots only"):
        eng.broadcast(PING, [0], scope="neighbours", fields={"x": 1})
    with pytest.raises(ValueError, match="scope"):
        eng.broadcast(CHAT, [0], scope="everyone", fields={"b": True})  # type: ignore[arg-type]
    eng.send(CHAT, 0, 1, fields={"b": True})
    eng.broadcast(CHAT, [0], scope="all", fields={"b": True})
    with pytest.raises(ValueError, match="scopes"):
        eng.deliver()


def test_validation_errors() -> None:
    eng = Engine(n_robots=3, n_tasks=1, n_services=1)
    with pytest.raises(ValueError, match="out of range"):
        eng.send(PING, 3, 0, fields={"x": 1})
    with pytest.raises(ValueError, match="out of range"):
        eng.send(PING, 0, 1, fields={"x": 1})
    with pytest.raises(ValueError, match="fields"):
        eng.send(PING, 0, 0, fields={"y": 1})
    with pytest.raises(ValueError, match="counts are required"):
        eng.send(OFFER, 0, 0, fields={"price": 1.0}, items={"r": [1], "w": [1.0]})
    with pytest.raises(ValueError, match="values for"):
        eng.send(OFFER, 0, 0, fields={"price": 1.0}, items={"r": [1], "w": [1.0]}, counts=2)
    with pytest.raises(ValueError, match="topology has"):
        Engine(n_robots=3, n_tasks=1, n_services=1, topology=Topology(4))
    assert eng.stats().messages == 0


def test_shared_payloads_count_as_full_messages() -> None:
    n = 4
    base = np.array([3, -1, 2, 2])
    plain = Engine(n_robots=n, n_tasks=0, n_services=0)
    full = np.stack([base] * n)
    full[np.arange(n), np.arange(n)] = [9, 8, 7, 6]
    plain.broadcast(
        BELIEF,
        np.arange(n),
        scope="neighbours",
        fields={"e": 1},
        items={"t": full.reshape(-1)},
        counts=n,
    )
    shared = Engine(n_robots=n, n_tasks=0, n_services=0)
    sh = SharedItems(
        ({"t": base},),
        ref=np.zeros(n, dtype=np.int64),
        patch_at=np.arange(n),
        patch={"t": [9, 8, 7, 6]},
    )
    shared.broadcast(BELIEF, np.arange(n), scope="neighbours", fields={"e": 1}, shared=sh)
    assert shared.stats() == plain.stats()
    assert shared.stats().bytes == n * (12 + 4 + 4 + 4 * n)
    a, b = plain.deliver().get(BELIEF), shared.deliver().get(BELIEF)
    assert b.shared is not None and not base.flags.writeable
    assert np.array_equal(a.items["t"], b.items["t"]) and np.array_equal(a.offsets, b.offsets)
    assert b.records(2)["t"].tolist() == [3, -1, 7, 2]
    kept = b.select(np.array([False, True, False, True]))
    assert kept.items["t"].tolist() == [3, 8, 2, 2, 3, -1, 2, 6]
    with pytest.raises(ValueError, match="either shared"):
        shared.broadcast(BELIEF, [0], fields={"e": 1}, shared=sh.take(np.array([0])), counts=1)


def test_shared_batches_of_one_round_concatenate() -> None:
    eng = Engine(n_robots=3, n_tasks=0, n_services=0)
    p1, p2 = np.array([0, 1, 2]), np.array([5, 5, 5])
    eng.broadcast(BELIEF, [0], scope="all", fields={"e": 0}, shared=SharedItems(({"t": p1},), [0]))
    eng.broadcast(
        BELIEF,
        [1, 2],
        scope="all",
        fields={"e": [1, 2]},
        shared=SharedItems(({"t": p2},), [0, 0], patch_at=[1, -1], patch={"t": [9, 0]}),
    )
    batch = eng.deliver().get(BELIEF)
    assert batch.items["t"].tolist() == [0, 1, 2, 5, 9, 5, 5, 5, 5]
    assert eng.stats().bytes == 3 * (20 + 12)


def test_select_matches_a_loop() -> None:
    eng = Engine(n_robots=2, n_tasks=3, n_services=1)
    counts = [2, 0, 3]
    eng.send(
        OFFER,
        [0, 1, 2],
        0,
        fields={"price": [1.0, 2.0, 3.0]},
        items={"r": np.arange(5), "w": np.arange(5) * 0.5},
        counts=counts,
    )
    batch = eng.deliver().get(OFFER)
    for mask in ([True, False, True], [False, True, False], [False, False, False]):
        got = batch.select(np.array(mask))
        want = [r for k, keep in enumerate(mask) if keep for r in batch.records(k)["r"].tolist()]
        assert got.items["r"].tolist() == want
        assert got.fields["price"].tolist() == [
            p for p, k in zip([1.0, 2.0, 3.0], mask, strict=True) if k
        ]


class DelayOdd(Channel):
    """Delivers messages from odd senders one round late and loses those from sender 4."""

    def transmit(self, batch: Batch, round: int) -> list[tuple[int, Batch]]:
        odd = batch.src % 2 == 1
        lost = batch.src == 4
        return [(round, batch.select(~odd & ~lost)), (round + 1, batch.select(odd))]


def test_channel_hook_delays_and_loses_without_touching_counts() -> None:
    eng = Engine(n_robots=5, n_tasks=1, n_services=1, channel=DelayOdd())
    eng.send(PING, np.arange(5), 0, fields={"x": np.arange(5) * 10})
    assert eng.stats().messages == 5 and eng.stats().bytes == 5 * 16  # counted when sent
    first = eng.deliver().get(PING)
    assert first.src.tolist() == [0, 2] and first.fields["x"].tolist() == [0, 20]
    assert not eng.idle
    second = eng.deliver().get(PING)
    assert second.src.tolist() == [1, 3]
    assert eng.idle and eng.deliver().empty


def test_observer_sees_every_counted_batch() -> None:
    eng = path_engine(4)
    seen: list[tuple[str, list[int]]] = []
    eng.observe(lambda b, t: seen.append((b.type.name, t.tolist())))
    eng.send(CHAT, [0, 3], [3, 2], fields={"b": True})
    eng.broadcast(CHAT, [1], scope="neighbours", fields={"b": True})
    assert seen == [("chat", [3, 1]), ("chat", [1])]
    assert sum(sum(t) for _, t in seen) == eng.stats().transmissions


def test_critical_path_takes_the_busiest_share() -> None:
    eng = Engine(n_robots=4, n_tasks=1, n_services=1)
    with eng.compute(R, work=[1, 1, 2]):
        sum(range(20000))
    one = eng.stats().critical_path_s
    assert one > 0
    with eng.compute(R, work=[0, 0]):
        sum(range(20000))
    assert eng.stats().critical_path_s == one


def test_compute_reads_work_when_the_block_ends(monkeypatch: pytest.MonkeyPatch) -> None:
    """The documented contract: ``work`` filled in inside the block is what counts."""
    clock = iter([0.0, 1.0, 10.0, 11.0])
    monkeypatch.setattr("coalform.network.engine.time.perf_counter", lambda: next(clock))
    eng = Engine(n_robots=4, n_tasks=1, n_services=1)
    work = np.zeros(4)
    with eng.compute(R, work=work):
        work[:] = [3, 1, 0, 0]  # learnt while running: robot 0 did three quarters
    assert eng.stats().critical_path_s == pytest.approx(0.75)
    late = np.ones(4)
    with eng.compute(R, work=late):
        pass
    late[:] = [1, 0, 0, 0]  # after the block: no effect
    assert eng.stats().critical_path_s == pytest.approx(1.0)


def test_batch_machinery_is_re_exported_from_the_engine() -> None:
    import coalform.network.batch as batch_mod
    import coalform.network.engine as engine_mod

    for name in ("Batch", "Inbox", "SharedItems"):
        assert getattr(engine_mod, name) is getattr(batch_mod, name)


@st.composite
def graphs(draw: st.DrawFn) -> nx.Graph:
    n = draw(st.integers(2, 12))
    seed = draw(st.integers(0, 10_000))
    g = nx.connected_watts_strogatz_graph(n, 2 if n < 4 else 3, 0.5, seed=seed)
    return g


@given(graphs(), st.data())
def test_best_heard_equals_brute_force(g: nx.Graph, data: st.DataObject) -> None:
    n = g.number_of_nodes()
    for topo in (Topology(n, "g", g), Topology(n)):
        senders = data.draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=2 * n))
        keys = data.draw(st.lists(st.integers(0, 5), min_size=len(senders), max_size=len(senders)))
        for scope in ("neighbours", "all"):
            eng = Engine(n_robots=n, n_tasks=0, n_services=0, topology=topo)
            eng.broadcast(CHAT, senders, scope=scope, fields={"b": True})  # type: ignore[arg-type]
            batch = eng.deliver().get(CHAT)
            best = batch.best_heard(np.array(keys, dtype=float))
            msg, recv = batch.heard()
            for i in range(n):
                heard = sorted(msg[recv == i].tolist(), key=lambda k: (-keys[k], k))
                assert best[i] == (heard[0] if heard else -1)
            if scope == "neighbours" and not topo.complete:
                for k, r in zip(msg.tolist(), recv.tolist(), strict=True):
                    assert g.has_edge(senders[k], r)


def test_best_heard_unicast() -> None:
    eng = Engine(n_robots=3, n_tasks=2, n_services=1)
    eng.send(PING, [0, 1, 2], [1, 1, 0], fields={"x": 0})
    assert eng.deliver().get(PING).best_heard([5.0, 7.0, 1.0]).tolist() == [2, 1]


def test_empty_inbox_batch_knows_its_receivers() -> None:
    eng = Engine(n_robots=4, n_tasks=2, n_services=1)
    batch = eng.deliver().get(CHAT)
    assert len(batch) == 0 and batch.best_heard([]).tolist() == [-1, -1, -1, -1]
    assert eng.deliver().get(PING).best_heard([]).tolist() == [-1, -1]

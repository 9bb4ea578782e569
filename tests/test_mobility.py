"""Moving robots: recorded mobile runs reproduce exactly, and the fast link and hop kernels
(lazy per-round links, sorted CSR by one integer sort, breadth-first levels, the waypoint
step) equal the straightforward computations they replace."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components, shortest_path
from scipy.spatial import cKDTree

from coalform.errors import TopologyError
from coalform.network import AgentKind, Engine, message_type, parse_topology
from coalform.network import topology as topology_module
from coalform.network.mobility import MobilitySpec, Waypoint
from coalform.network.model import Network, _links_among_up
from coalform.network.topology import (
    Topology,
    bfs_distances,
    geometric_adjacency,
    pairs_adjacency,
)
from coalform.pipeline import solve
from coalform.problem import generate

BASELINE = Path(__file__).parent / "data" / "mobile_network_baseline.json"
"""Mobile runs (several algorithms, two geometric radii, with and without loss, delay, rate
limits, crashes and rejoins) recorded from main at commit 8cf3527 with the engine as it was
before the links of moving robots were made lazy (the same engine recorded the same engine
results at 5a97d11, before service-flow's ``drop=exact``): allocation, rounds, bytes, messages,
transmissions, losses and ``network_time_s`` must stay exactly as they were. The service-flow
runs pin ``transport=end-to-end``, the transport they were recorded with (custody transfer,
the default on multi-hop networks since, sends other messages). The ``rachna`` and
``rachna-dt`` entries were re-recorded, the engine unchanged, when the auction's recovery
changed (salary answers to offers not taken, the jump rebid, the roll call at once;
``coalform.algorithms.rachna``). ``network_time_s`` alone was re-recorded (issue 23) when the
radio model stopped charging messages between agents on one robot as a transmission (every
other field reproduced exactly before it was)."""

R = AgentKind.ROBOT
PING = message_type("ping", R, R, fields={"x": "int"})


@pytest.mark.parametrize(
    "case",
    json.loads(BASELINE.read_text()),
    ids=lambda c: f"{c['algorithm']}-{c['robots']}-{c['topology']}-{c['seed']}",
)
def test_mobile_runs_reproduce_the_recorded_results(case: dict[str, Any]) -> None:
    p = generate(case["robots"], case["percent_tasks"], case["S"], case["k"], seed=case["seed"])
    out = solve(
        p,
        case["algorithm"],
        params=case["params"],
        seed=case["seed"],
        topology=case["topology"],
        channel=case["channel"],
        failures=case["failures"],
        mobility=case["mobility"],
        lossless_rounds=case["lossless_rounds"],
    )
    assert out.status.value == case["status"]
    alloc = out.allocation
    got_alloc = (alloc.task.tolist(), alloc.service.tolist()) if alloc is not None else None
    want_alloc = (case["task"], case["service"]) if case["task"] is not None else None
    assert got_alloc == want_alloc
    got = (out.rounds, out.communication_bytes, out.messages, out.transmissions)
    assert got == (case["rounds"], case["bytes"], case["messages"], case["transmissions"])
    assert out.messages_lost == case["messages_lost"]
    assert out.network_time_s == case["network_time_s"]  # exact: the same float
    assert list(out.failed_robots) == case["failed_robots"]
    assert (out.utility, out.round_cap_hit) == (case["utility"], case["round_cap_hit"])


# ---------------------------------------------------------------- the link kernels
def _coo_adjacency(positions: np.ndarray, radius: float) -> sp.csr_array:
    """The links as scipy builds them from COO (the construction the fast one replaced)."""
    n = len(positions)
    pairs = cKDTree(positions).query_pairs(radius, output_type="ndarray")
    rows = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int32)
    cols = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.int32)
    data = np.ones(len(rows), dtype=np.int8)
    return sp.csr_array(sp.coo_array((data, (rows, cols)), shape=(n, n)).tocsr())


def _same_csr(a: sp.csr_array, b: sp.csr_array) -> bool:
    return (
        a.shape == b.shape
        and a.indptr.dtype == b.indptr.dtype
        and a.indices.dtype == b.indices.dtype
        and a.data.dtype == b.data.dtype
        and np.array_equal(a.indptr, b.indptr)
        and np.array_equal(a.indices, b.indices)
        and np.array_equal(a.data, b.data)
    )


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 400),
    radius=st.sampled_from([1e-4, 0.03, 0.1, 0.25, 1.5]),
    seed=st.integers(0, 2**16),
)
def test_geometric_adjacency_is_the_canonical_csr_of_the_k_d_tree_pairs(
    n: int, radius: float, seed: int
) -> None:
    pos = np.random.default_rng(seed).random((n, 2))
    adj = geometric_adjacency(pos, radius)
    assert _same_csr(adj, _coo_adjacency(pos, radius))
    assert adj.has_canonical_format


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 300), radius=st.sampled_from([0.05, 0.1, 0.3]), seed=st.integers(0, 999))
def test_links_among_the_robots_up_equal_masking_the_adjacency(
    n: int, radius: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    pos = rng.random((n, 2))
    up = rng.random(n) > 0.3
    pairs = cKDTree(pos).query_pairs(radius, output_type="ndarray")
    # the construction it replaced: both ends up, by a diagonal mask on either side
    mask = sp.csr_array(sp.diags(up.astype(np.int8), dtype=np.int8))  # diags_array: scipy 1.12
    want = sp.csr_array(mask @ geometric_adjacency(pos, radius) @ mask)
    want.eliminate_zeros()
    assert _same_csr(pairs_adjacency(n, pairs, up), want)
    assert _same_csr(geometric_adjacency(pos, radius, up), want)  # searched among those up
    assert _same_csr(_links_among_up(geometric_adjacency(pos, radius), up), want)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 300),
    radius=st.sampled_from([0.02, 0.08, 0.15, 0.4]),
    seed=st.integers(0, 2**16),
    n_sources=st.integers(1, 6),
)
def test_bfs_distances_equal_unweighted_shortest_paths(
    n: int, radius: float, seed: int, n_sources: int
) -> None:
    rng = np.random.default_rng(seed)
    adj = geometric_adjacency(rng.random((n, 2)), radius)  # often disconnected: -1 there
    sources = [int(v) for v in rng.integers(0, n, size=n_sources)]
    ref = shortest_path(adj, unweighted=True, indices=sources)
    ref = np.where(np.isfinite(ref), ref, -1).astype(np.int32)
    assert np.array_equal(bfs_distances(adj, sources), ref)


def test_bfs_distances_on_named_graphs() -> None:
    for g in (nx.path_graph(30), nx.cycle_graph(17), nx.grid_2d_graph(6, 7), nx.star_graph(9)):
        g = nx.convert_node_labels_to_integers(g)
        adj = sp.csr_array(nx.to_scipy_sparse_array(g, format="csr"))
        want = dict(nx.all_pairs_shortest_path_length(g))
        got = bfs_distances(adj, list(g.nodes))
        assert all(got[u, v] == d for u, row in want.items() for v, d in row.items())


class _MaskedWaypoint:
    """The waypoint model as first written (``(n, 2)`` arrays, masked updates): the reference
    for the fast one."""

    def __init__(self, positions: np.ndarray, *, speed: float, rng: np.random.Generator) -> None:
        self.positions = np.array(positions, dtype=float, copy=True)
        self.speed = float(speed)
        self.rng = rng
        self.target = rng.random(self.positions.shape)

    def step(self) -> None:
        delta = self.target - self.positions
        dist = np.sqrt((delta * delta).sum(axis=1))
        arrive = dist <= self.speed
        move = ~arrive
        self.positions[move] += delta[move] * (self.speed / dist[move])[:, None]
        self.positions[arrive] = self.target[arrive]
        k = int(arrive.sum())
        if k:
            self.target[arrive] = self.rng.random((k, 2))


@pytest.mark.parametrize(("n", "speed"), [(500, 0.01), (40, 0.3), (5, 2.0), (300, 1e-4)])
def test_the_waypoint_step_equals_the_masked_reference(n: int, speed: float) -> None:
    start = np.random.default_rng(n).random((n, 2))
    fast = Waypoint(start, speed=speed, rng=np.random.default_rng(7))
    ref = _MaskedWaypoint(start, speed=speed, rng=np.random.default_rng(7))
    for _ in range(600):
        fast.step()
        ref.step()
        assert np.array_equal(fast.positions, ref.positions)
        assert np.array_equal(fast.target, ref.target)


# ---------------------------------------------------------------- laziness
def _counting_links(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Count the link computations of moving robots (one k-d tree pair search each)."""
    calls: list[int] = []
    real = topology_module.geometric_pairs

    def counted(positions: np.ndarray, radius: float) -> np.ndarray:
        calls.append(len(positions))
        return real(positions, radius)

    monkeypatch.setattr(topology_module, "geometric_pairs", counted)
    return calls


def _mobile_engine(n: int = 60, radius: float = 0.3) -> tuple[Engine, Network]:
    topo = parse_topology(f"geometric:{radius}", n, np.random.default_rng(3))
    net = Network(
        topo,
        mobility=MobilitySpec(0.02),
        channel_rng=np.random.default_rng(0),
        mobility_rng=np.random.default_rng(1),
    )
    eng = Engine(n_robots=n, n_tasks=1, n_services=1, topology=topo, network=net)
    return eng, net


def test_links_are_computed_only_in_rounds_that_need_them_and_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls = _counting_links(monkeypatch)
    eng, _ = _mobile_engine()
    for _ in range(50):  # silent rounds: robots move, nobody asks for the links
        assert eng.deliver().empty
    assert calls == [] and eng.round == 50
    for r in range(10):
        eng.send(PING, src=np.zeros(3, dtype=int), dst=[1, 2, 3], fields={"x": r})
        eng.send(PING, src=[4], dst=[5], fields={"x": r})
        eng.deliver()
    assert len(calls) == 10  # one pair search per round that sent, shared by its messages


def test_lazy_links_are_the_links_of_the_round_they_describe() -> None:
    eng, net = _mobile_engine()
    topos, positions = [], []
    for _ in range(30):
        topos.append(eng.topology)  # not evaluated yet
        assert net.walk is not None
        positions.append(net.walk.positions.copy())
        eng.deliver()
    for topo, pos in zip(topos[1:], positions[1:], strict=True):  # read after the robots moved on
        want = geometric_adjacency(pos, 0.3)
        assert _same_csr(topo.adjacency, want)
        labels = connected_components(want, directed=False)[1]
        assert np.array_equal(topo.components(), labels)


def test_the_deferred_topology_checks_the_shape_it_is_given() -> None:
    topo = Topology.deferred(3, lambda: sp.csr_array(np.zeros((2, 2))), "wrong")
    with pytest.raises(TopologyError, match="shape"):
        _ = topo.adjacency

"""Topologies: parsing every spec, hop distances, connectivity errors."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from coalform.errors import TopologyError
from coalform.network import Topology, parse_topology


@pytest.mark.parametrize(
    ("spec", "n", "diameter"),
    [("complete", 7, 1), ("ring", 8, 4), ("path", 6, 5), ("line", 3, 2), ("grid", 9, 4)],
)
def test_deterministic_specs(spec: str, n: int, diameter: int) -> None:
    topo = parse_topology(spec, n)
    assert topo.n == n and topo.diameter() == diameter
    assert topo.complete == (spec == "complete")


def test_grid_with_a_partial_last_row_is_connected() -> None:
    topo = parse_topology("grid", 10)  # 4 columns: rows of 4, 4, 2
    assert topo.degree().tolist() == [2, 3, 3, 2, 3, 4, 3, 2, 2, 2]


def test_random_specs_reproduce_from_the_generator() -> None:
    a = parse_topology("geometric:0.5", 30, np.random.default_rng(3))
    b = parse_topology("geometric:0.5", 30, np.random.default_rng(3))
    assert a.spec == "geometric:0.5" and set(a.graph.edges) == set(b.graph.edges)
    sw = parse_topology("small-world:4,0.2", 20, np.random.default_rng(1))
    assert sw.spec == "small-world:4,0.2" and nx.is_connected(sw.graph)


def test_hops_against_networkx() -> None:
    topo = parse_topology("small-world:4,0.3", 25, np.random.default_rng(5))
    lengths = dict(nx.all_pairs_shortest_path_length(topo.graph))
    a = np.repeat(np.arange(25), 25)
    b = np.tile(np.arange(25), 25)
    want = [lengths[i][j] for i, j in zip(a.tolist(), b.tolist(), strict=True)]
    assert topo.hops(a, b).tolist() == want
    full = Topology(4)
    assert full.hops(np.array([0, 1, 2]), np.array([0, 3, 2])).tolist() == [0, 1, 0]
    assert full.flood_transmissions() == 1 and topo.flood_transmissions() == 25


def test_path_distances() -> None:
    topo = parse_topology("path", 5)
    assert topo.distances_from(np.array([0, 4])).tolist() == [[0, 1, 2, 3, 4], [4, 3, 2, 1, 0]]


def test_disconnected_topology_is_a_clear_error() -> None:
    with pytest.raises(TopologyError, match="disconnected"):
        parse_topology("geometric:0.01", 50, np.random.default_rng(0))
    g = nx.Graph([(0, 1), (2, 3)])
    with pytest.raises(TopologyError, match=r"disconnected \(2 components"):
        Topology(4, "two", g)


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("moon", "unknown topology"),
        ("geometric:abc", "geometric:abc"),
        ("geometric:-1", "radius"),
        ("small-world:4", "small-world:4"),
    ],
)
def test_bad_specs(spec: str, match: str) -> None:
    with pytest.raises(TopologyError, match=match):
        parse_topology(spec, 10)


def test_nodes_must_be_the_robots() -> None:
    with pytest.raises(TopologyError, match="nodes"):
        Topology(3, "x", nx.path_graph(4))


def test_hops_reuse_cached_sources_exactly() -> None:
    topo = parse_topology("grid", 30)
    lengths = dict(nx.all_pairs_shortest_path_length(topo.graph))
    rng = np.random.default_rng(2)
    for size in (10, 4, 10, 25, 3):  # supersets, subsets and new sets of sources
        a = rng.choice(30, size, replace=False).repeat(3)
        b = rng.integers(0, 30, len(a))
        want = [lengths[i][j] for i, j in zip(a.tolist(), b.tolist(), strict=True)]
        assert topo.hops(a, b).tolist() == want

"""Communication topologies over the robots: fully connected, or any connected networkx graph.

Non-robot agents (task agents, service agents) live on a *host* robot (see ``engine``); hop
counts between agents are hop counts between their hosts' nodes.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from coalform.errors import TopologyError

if TYPE_CHECKING:  # imported lazily: `coalform --help` and the complete network need neither
    import networkx as nx
    import scipy.sparse as sp

__all__ = [
    "TOPOLOGY_FORMS",
    "TOPOLOGY_NAMES",
    "Topology",
    "bfs_distances",
    "check_topology_size",
    "check_topology_spec",
    "geometric_adjacency",
    "geometric_pairs",
    "pairs_adjacency",
    "parse_topology",
]

_CACHE_CELLS = 16_000_000
"""Distance entries (int32) the BFS-row cache may hold: about 64 MB."""
_STACK_CELLS = 4_000_000
"""Up to this many distance entries, :meth:`Topology.hops` gathers from one stacked matrix."""


@dataclass(eq=False)
class Topology:
    """A topology over ``n`` robot nodes.

    ``graph`` is None for the fully connected network (the paper's assumption), where every
    message is one hop and a broadcast reaches everyone in one transmission.
    ``positions`` (``(n, 2)`` in the unit square) is set for geometric networks.

    :meth:`from_adjacency` builds a topology straight from a CSR adjacency (no networkx; used
    for the links among the robots still up), which may be disconnected: :meth:`hops` is then
    ``-1`` between nodes with no route. :meth:`deferred` takes a function that builds the
    adjacency instead, called on the first question that needs the links (the links of moving
    robots: most rounds nobody asks).
    """

    n: int
    spec: str = "complete"
    graph: nx.Graph | None = None
    positions: NDArray[np.float64] | None = field(default=None, repr=False)
    radius: float | None = None
    _adj: sp.csr_array | None = field(default=None, repr=False)
    _build: Callable[[], sp.csr_array] | None = field(default=None, repr=False)
    _sparse: bool = field(default=False, repr=False)
    _diameter_estimate: int | None = field(default=None, repr=False)
    _rows: dict[int, NDArray[np.int32]] = field(default_factory=dict, repr=False)
    _stacks: dict[bytes, tuple[NDArray[np.int64], NDArray[np.int32]]] = field(
        default_factory=dict, repr=False
    )

    def __post_init__(self) -> None:
        import scipy.sparse as sp

        if self.graph is None:
            return
        self._sparse = True
        import networkx as nx

        g = self.graph
        if set(g.nodes) != set(range(self.n)):
            raise TopologyError(f"topology {self.spec}: nodes must be the robots 0..{self.n - 1}")
        if self.n > 1 and not nx.is_connected(g):
            parts = nx.number_connected_components(g)
            raise TopologyError(
                f"topology {self.spec} is disconnected ({parts} components over {self.n} robots);"
                " every agent must be able to reach every other"
            )
        self._adj = sp.csr_array(nx.to_scipy_sparse_array(g, nodelist=range(self.n), format="csr"))
        self._adj.data[:] = 1

    @classmethod
    def from_adjacency(
        cls,
        n: int,
        adjacency: sp.csr_array,
        spec: str,
        *,
        positions: NDArray[np.float64] | None = None,
        radius: float | None = None,
    ) -> Topology:
        """A topology over ``n`` nodes with the given symmetric 0/1 CSR adjacency (may be
        disconnected; ``graph`` is then built only if asked for).

        Examples
        --------
        >>> import scipy.sparse as sp
        >>> adj = sp.csr_array(np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]]))
        >>> Topology.from_adjacency(3, adj, "two-and-one").hops(np.array([0, 0]), np.array([1, 2]))
        array([ 1, -1])
        """
        import scipy.sparse as sp

        adj = sp.csr_array(adjacency)
        if adj.shape != (n, n):
            raise TopologyError(f"topology {spec}: adjacency of shape {adj.shape} for {n} nodes")
        topo = cls(n, spec, None, positions, radius)
        topo._adj = adj
        topo._sparse = True
        return topo

    @classmethod
    def deferred(
        cls,
        n: int,
        build: Callable[[], sp.csr_array],
        spec: str,
        *,
        positions: NDArray[np.float64] | None = None,
        radius: float | None = None,
    ) -> Topology:
        """A sparse topology over ``n`` nodes whose adjacency ``build()`` returns when first
        needed (as for :meth:`from_adjacency`: symmetric, 0/1, may be disconnected).

        Examples
        --------
        >>> import scipy.sparse as sp
        >>> calls = []
        >>> def build():
        ...     calls.append(1)
        ...     return sp.csr_array(np.array([[0, 1], [1, 0]]))
        >>> t = Topology.deferred(2, build, "pair")
        >>> t.complete, calls
        (False, [])
        >>> t.hops(np.array([0]), np.array([1])).tolist(), t.degree().tolist(), calls
        ([1], [1, 1], [1])
        """
        topo = cls(n, spec, None, positions, radius)
        topo._build = build
        topo._sparse = True
        return topo

    @property
    def complete(self) -> bool:
        """True for the fully connected network."""
        return not self._sparse

    def networkx(self) -> nx.Graph:
        """The graph as networkx (built from the adjacency when constructed without one)."""
        import networkx as nx

        if self.graph is None:
            if self.complete:
                return nx.complete_graph(self.n)
            g = nx.from_scipy_sparse_array(self.adjacency)
            g.add_nodes_from(range(self.n))
            self.graph = g
        return self.graph

    def components(self) -> NDArray[np.int64]:
        """Connected-component label of every node (all 0 on the complete network)."""
        if self.complete:
            return np.zeros(self.n, dtype=np.int64)
        from scipy.sparse.csgraph import connected_components

        _, labels = connected_components(csgraph_input(self.adjacency), directed=False)
        return np.asarray(labels, dtype=np.int64)

    @property
    def adjacency(self) -> sp.csr_array:
        """``(n, n)`` 0/1 CSR adjacency (built on demand for the complete network)."""
        import scipy.sparse as sp

        if self._adj is None and self._build is not None:
            adj = sp.csr_array(self._build())
            if adj.shape != (self.n, self.n):
                raise TopologyError(
                    f"topology {self.spec}: adjacency of shape {adj.shape} for {self.n} nodes"
                )
            self._adj, self._build = adj, None
        if self._adj is None:
            full = np.ones((self.n, self.n), dtype=np.int8)
            np.fill_diagonal(full, 0)
            self._adj = sp.csr_array(full)
        return self._adj

    def degree(self) -> NDArray[np.int64]:
        """Neighbours of every node."""
        if self.complete:
            return np.full(self.n, self.n - 1, dtype=np.int64)
        return np.asarray(np.diff(self.adjacency.indptr), dtype=np.int64)

    def _row_budget(self) -> int:
        """How many BFS rows the cache keeps (about 64 MB of int32 distances)."""
        return max(64, _CACHE_CELLS // max(self.n, 1))

    def _ensure_rows(self, nodes: list[int]) -> None:
        missing = [v for v in nodes if v not in self._rows]
        if not missing:
            return
        for v, row in zip(missing, bfs_distances(self.adjacency, missing), strict=True):
            self._rows[v] = row
        excess = len(self._rows) - max(self._row_budget(), len(nodes))
        if excess > 0:  # forget the oldest rows, never the ones just asked for
            wanted = set(nodes)
            for v in [v for v in self._rows if v not in wanted][:excess]:
                del self._rows[v]

    def distances_from(self, nodes: NDArray[np.int64]) -> NDArray[np.int32]:
        """Hop distances from each of ``nodes`` to every node: ``(len(nodes), n)``."""
        nodes = np.asarray(nodes, dtype=np.int64).reshape(-1)
        if self.complete:
            out = np.ones((len(nodes), self.n), dtype=np.int32)
            out[np.arange(len(nodes)), nodes] = 0
            return out
        if not len(nodes):
            return np.zeros((0, self.n), dtype=np.int32)
        uniq = [int(v) for v in np.unique(nodes)]
        self._ensure_rows(uniq)
        return np.stack([self._rows[int(v)] for v in nodes])

    def hops(self, a: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.int64]:
        """Hop counts between node arrays ``a`` and ``b`` (elementwise; ``-1``: no route).

        BFS trees are computed from the side with fewer distinct nodes, a bounded number at a
        time, and cached (up to about 64 MB); memory stays ``O(pairs + cache)`` for any ``n``.
        """
        a = np.asarray(a, dtype=np.int64).reshape(-1)
        b = np.asarray(b, dtype=np.int64).reshape(-1)
        if self.complete:
            return np.asarray(a != b, dtype=np.int64)
        out = np.empty(len(a), dtype=np.int64)
        if not len(a):
            return out
        # Fewer BFS trees: search from whichever side has fewer distinct nodes (undirected).
        if len(np.unique(a)) > len(np.unique(b)):
            a, b = b, a
        ua, inv = np.unique(a, return_inverse=True)
        if len(ua) * self.n <= _STACK_CELLS:  # small enough: one vectorised gather
            # the same source sets recur (e.g. all task hosts, or a subset of them): reuse
            for known, rows in self._stacks.values():
                pos = np.searchsorted(known, ua)
                if (pos < len(known)).all() and (
                    known[np.minimum(pos, len(known) - 1)] == ua
                ).all():
                    return rows[pos[inv.reshape(-1)], b].astype(np.int64)
            sources = [int(v) for v in ua]
            self._ensure_rows(sources)
            rows = np.stack([self._rows[v] for v in sources])
            if len(self._stacks) >= 4:
                self._stacks.pop(next(iter(self._stacks)))
            self._stacks[ua.tobytes()] = (ua, rows)
            return rows[inv.reshape(-1), b].astype(np.int64)
        order = np.argsort(a, kind="stable")
        sa = a[order]
        starts = np.flatnonzero(np.concatenate([[True], sa[1:] != sa[:-1]]))
        ends = np.append(starts[1:], len(sa))
        chunk = self._row_budget()
        for c0 in range(0, len(starts), chunk):
            group = slice(c0, min(c0 + chunk, len(starts)))
            sources = [int(v) for v in sa[starts[group]]]
            self._ensure_rows(sources)
            for v, lo, hi in zip(sources, starts[group], ends[group], strict=True):
                sel = order[lo:hi]
                out[sel] = self._rows[v][b[sel]]
        return out

    def flood_transmissions(self) -> int:
        """Transmissions for one message to reach every node: 1 on the complete network, and
        ``n`` by flooding on a graph (every node rebroadcasts once)."""
        return 1 if self.complete else self.n

    def diameter(self) -> int:
        """The network's diameter in hops."""
        if self.complete:
            return 1 if self.n > 1 else 0
        import networkx as nx

        return int(nx.diameter(self.networkx())) if self.n > 1 else 0

    def diameter_estimate(self) -> int:
        """A cheap diameter estimate: the double sweep (the eccentricity of the node farthest
        from node 0's farthest node; two breadth-first searches). Exact on trees and on the
        complete network, a lower bound in general; on a disconnected topology, the largest
        such sweep within a component is taken from node 0's component only."""
        if self.complete or self.n < 2:
            return 1 if self.n > 1 else 0
        if self._diameter_estimate is None:
            first = self.distances_from(np.array([0]))[0]
            far = int(np.argmax(first))
            self._diameter_estimate = int(self.distances_from(np.array([far]))[0].max())
        return self._diameter_estimate


TOPOLOGY_NAMES: tuple[str, ...] = ("complete", "geometric", "grid", "ring", "path", "small-world")
"""Every topology name (``line`` is accepted as another name for ``path``); the grid loader
checks against this list too."""

TOPOLOGY_FORMS = "complete, geometric:RADIUS, grid, ring, path or small-world:K,P"
"""The spec forms, for messages and help texts."""

_MAX_RADIUS = math.sqrt(2.0)
_DECIMAL = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]{1,3})?")


def check_topology_spec(spec: object) -> tuple[str, tuple[float, ...]]:
    """Parse a topology spec strictly, without building it: ``(name, arguments)``.

    ``complete``, ``grid``, ``ring`` and ``path`` take no argument; ``geometric:RADIUS``
    needs ``0 < RADIUS <= sqrt(2)`` (the unit square's diagonal: at sqrt(2) every robot
    reaches every other); ``small-world:K,P`` needs an even integer ``K >= 2`` (K/2
    neighbours on either side of the ring) and ``0 <= P <= 1``. Raises
    :class:`TopologyError` with the reason.

    Examples
    --------
    >>> check_topology_spec("small-world:4,0.1")
    ('small-world', (4, 0.1))
    >>> check_topology_spec("grid:5")
    Traceback (most recent call last):
    ...
    coalform.errors.TopologyError: topology 'grid:5': grid takes no argument (write 'grid')
    """
    if not isinstance(spec, str):
        raise TopologyError(f"topology {spec!r}: must be a string ({TOPOLOGY_FORMS})")
    name, colon, arg = spec.strip().partition(":")
    name = name.strip().lower()
    arg = arg.strip()
    name = "path" if name == "line" else name
    if name not in TOPOLOGY_NAMES:
        raise TopologyError(f"unknown topology {spec!r}; use {TOPOLOGY_FORMS}")

    def bad(why: str) -> TopologyError:
        return TopologyError(f"topology {spec!r}: {why}")

    if name in ("complete", "grid", "ring", "path"):
        if colon:
            raise bad(f"{name} takes no argument (write {name!r})")
        return name, ()
    if name == "geometric":
        if not _DECIMAL.fullmatch(arg):
            if arg.lower().lstrip("+-") in ("nan", "inf", "infinity"):
                raise bad(f"the radius must be a finite number, got {arg!r}")
            raise bad("write geometric:RADIUS with RADIUS a number, e.g. geometric:0.3")
        radius = float(arg)
        if not 0 < radius <= _MAX_RADIUS:
            raise bad(
                f"the radius must be in (0, {_MAX_RADIUS:.4f}] (the unit square's diagonal), "
                f"got {radius:g}"
            )
        return name, (radius,)
    parts = [a.strip() for a in arg.split(",")] if colon else []
    if len(parts) != 2 or not parts[0].isdigit() or not _DECIMAL.fullmatch(parts[1]):
        raise bad("write small-world:K,P with K an even integer and P a probability, e.g. 4,0.1")
    k, p = int(parts[0]), float(parts[1])
    if k < 2 or k % 2:
        raise bad(f"K must be an even integer >= 2 (K/2 neighbours either side), got {k}")
    if not 0 <= p <= 1:
        raise bad(f"P is a rewiring probability and must be in [0, 1], got {p:g}")
    return name, (k, p)


def check_topology_size(spec: str, n: int) -> None:
    """Raise :class:`TopologyError` when a collective of ``n`` robots cannot have the topology
    ``spec`` (checked by :func:`check_topology_spec`): ``small-world:K,P`` needs ``K < n``.

    Examples
    --------
    >>> check_topology_size("small-world:30,0.1", 10)
    Traceback (most recent call last):
    ...
    coalform.errors.TopologyError: topology 'small-world:30,0.1': K must be below ... got 30
    """
    name, args = check_topology_spec(spec)
    if name == "small-world" and int(args[0]) >= n:
        raise TopologyError(
            f"topology {spec!r}: K must be below the number of robots ({n}), got {int(args[0])}"
        )


def parse_topology(spec: str, n: int, rng: np.random.Generator | None = None) -> Topology:
    """Build a topology from a spec string (checked by :func:`check_topology_spec`).

    ``complete``; ``geometric:RADIUS`` (robots uniform in the unit square, linked within
    RADIUS); ``grid`` (a near-square 4-neighbour grid, row by row); ``ring``; ``path`` (a line,
    robot ``i`` linked to ``i + 1``: the worst-case diameter);
    ``small-world:K,P`` (connected Watts-Strogatz, K neighbours, rewiring probability P;
    ``K < n``). Random topologies draw from ``rng``.

    Examples
    --------
    >>> parse_topology("ring", 5).diameter()
    2
    >>> parse_topology("complete", 5).complete
    True
    """
    name, args = check_topology_spec(spec)
    rng = rng if rng is not None else np.random.default_rng(0)
    if name == "complete":
        return Topology(n, "complete")
    import networkx as nx

    if name == "ring":
        return Topology(n, "ring", nx.cycle_graph(n))
    if name == "path":
        return Topology(n, "path", nx.path_graph(n))
    if name == "grid":
        cols = max(1, math.ceil(math.sqrt(n)))
        g = nx.Graph()
        g.add_nodes_from(range(n))
        for i in range(n):
            if (i + 1) % cols and i + 1 < n:
                g.add_edge(i, i + 1)
            if i + cols < n:
                g.add_edge(i, i + cols)
        return Topology(n, "grid", g)
    if name == "geometric":
        radius = args[0]
        pos = rng.random((n, 2))
        g = nx.random_geometric_graph(n, radius, pos=dict(enumerate(pos.tolist())))
        return Topology(n, f"geometric:{radius:g}", g, pos, radius)
    k, p = int(args[0]), args[1]
    canonical = f"small-world:{k},{p:g}"
    check_topology_size(spec, n)
    seed = int(rng.integers(0, 2**31 - 1))
    try:
        g = nx.connected_watts_strogatz_graph(n, k, p, tries=100, seed=seed)
    except nx.NetworkXError:
        raise TopologyError(
            f"topology {spec!r}: no connected small-world graph over {n} robots in 100 draws;"
            " raise K or lower P"
        ) from None
    return Topology(n, canonical, g)


def csgraph_input(adjacency: sp.csr_array) -> sp.csr_matrix:
    """``adjacency`` as scipy's graph routines take it: float64 CSR with int32 indices.

    It is what ``scipy.sparse.csgraph`` converts its input to on every call; scipy before 1.12
    refuses int64 indices (``Buffer dtype mismatch``) instead of converting them.
    """
    import scipy.sparse as sp

    graph = sp.csr_matrix(adjacency, dtype=np.float64)
    if graph.nnz < np.iinfo(np.int32).max:
        graph.indices = graph.indices.astype(np.int32, copy=False)
        graph.indptr = graph.indptr.astype(np.int32, copy=False)
    return graph


def bfs_distances(adjacency: sp.csr_array, sources: Sequence[int]) -> NDArray[np.int32]:
    """Hop distances from each of ``sources`` to every node of the symmetric ``adjacency``:
    ``(len(sources), n)`` int32, ``-1`` where there is no route.

    One breadth-first search per source (scipy's, in C); the levels come from the visiting
    order, where the nodes of one level are contiguous and the rank of a node's parent never
    decreases: level ``L + 1`` ends at the first node whose parent lies beyond level ``L``. No
    weights, no heap (several times faster than ``shortest_path(unweighted=True)``, the same
    distances).

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> path = sp.csr_array(np.array([[0, 1, 0, 0], [1, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 0]]))
    >>> bfs_distances(path, [0, 2]).tolist()
    [[0, 1, 2, -1], [2, 1, 0, -1]]
    """
    from scipy.sparse.csgraph import breadth_first_order

    n = adjacency.shape[0]
    graph = csgraph_input(adjacency)
    out = np.full((len(sources), n), -1, dtype=np.int32)
    rank = np.empty(n, dtype=np.int64)
    for row, s in zip(out, sources, strict=True):
        order, pred = breadth_first_order(graph, int(s), directed=True, return_predecessors=True)
        m = len(order)
        rank[order] = np.arange(m)
        parent_rank = rank[pred[order[1:]]]  # non-decreasing: a FIFO queue's children
        ends = [1]
        while ends[-1] < m:
            ends.append(1 + int(np.searchsorted(parent_rank, ends[-1], side="left")))
        row[order] = np.repeat(np.arange(len(ends), dtype=np.int32), np.diff([0, *ends]))
    return out


def geometric_adjacency(
    positions: NDArray[np.float64], radius: float, up: NDArray[np.bool_] | None = None
) -> sp.csr_array:
    """The 0/1 CSR adjacency linking points within ``radius`` (Euclidean), by a k-d tree:
    ``O(n log n + edges)``, no networkx (cheap enough to recompute every round). Canonical
    CSR: int8 data, int32 indices sorted within each row.

    Examples
    --------
    >>> pts = np.array([[0.0, 0.0], [0.05, 0.0], [0.5, 0.5]])
    >>> geometric_adjacency(pts, 0.1).toarray().tolist()
    [[0, 1, 0], [1, 0, 0], [0, 0, 0]]

    With ``up``, only the links between points ``up`` (the others' rows empty; the pairs
    are searched among those points only):

    >>> geometric_adjacency(pts, 0.1, np.array([False, True, True])).nnz
    0
    """
    n = len(positions)
    if up is None:
        return _sorted_csr(n, geometric_pairs(positions, radius), n)
    nodes = np.flatnonzero(up)
    return _sorted_csr(n, geometric_pairs(positions[nodes], radius), len(nodes), nodes)


def geometric_pairs(positions: NDArray[np.float64], radius: float) -> NDArray[np.int64]:
    """The pairs ``(i, j)``, ``i < j``, of points within ``radius`` (Euclidean, a k-d tree),
    as an ``(m, 2)`` array in no particular order.

    Examples
    --------
    >>> geometric_pairs(np.array([[0.0, 0.0], [0.05, 0.0], [0.5, 0.5]]), 0.1).tolist()
    [[0, 1]]
    """
    from scipy.spatial import cKDTree

    pairs = cKDTree(positions).query_pairs(radius, output_type="ndarray")
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def pairs_adjacency(
    n: int, pairs: NDArray[np.int64], keep: NDArray[np.bool_] | None = None
) -> sp.csr_array:
    """The symmetric 0/1 CSR adjacency of the undirected edges ``pairs`` (``(m, 2)``, no
    duplicates, no loops) over ``n`` nodes, keeping only the edges between nodes with
    ``keep`` set when given. Canonical CSR (int8 data, int32 indices sorted within rows),
    built by one integer sort rather than scipy's COO conversion (a few times faster).

    Examples
    --------
    >>> adj = pairs_adjacency(3, np.array([[2, 0], [0, 1]]))
    >>> adj.indptr.tolist(), adj.indices.tolist()
    ([0, 2, 3, 4], [1, 2, 0, 0])
    >>> pairs_adjacency(3, np.array([[2, 0], [0, 1]]), np.array([True, True, False])).nnz
    2
    """
    pairs = np.asarray(pairs).reshape(-1, 2)
    if keep is not None:
        pairs = pairs[keep[pairs[:, 0]] & keep[pairs[:, 1]]]
    return _sorted_csr(n, pairs, n)


def _sorted_csr(
    n: int, pairs: NDArray[np.int64], m: int, nodes: NDArray[np.intp] | None = None
) -> sp.csr_array:
    """The canonical symmetric CSR over ``n`` nodes of the edges ``pairs`` given among ``m``
    nodes: node ``v`` of ``pairs`` is ``nodes[v]`` (increasing), or ``v`` itself."""
    import scipy.sparse as sp

    # one key per directed entry, row-major: sorting it orders rows, then columns in a row
    key_t = np.int32 if m * m < 2**31 else np.int64
    ij: NDArray[np.signedinteger[Any]] = pairs.astype(key_t)
    i, j = ij[:, 0], ij[:, 1]
    key = np.concatenate([i * m + j, j * m + i])
    key.sort()
    local_ptr = np.searchsorted(key, np.arange(m + 1, dtype=key_t) * m)
    cols = key - np.repeat(np.arange(m, dtype=key_t) * m, np.diff(local_ptr))
    if nodes is None:
        indptr = local_ptr.astype(np.int32)
        indices = cols.astype(np.int32)
    else:  # increasing renumbering: the order of rows and of columns within rows is kept
        degree = np.zeros(n, dtype=np.int32)
        degree[nodes] = np.diff(local_ptr)
        indptr = np.zeros(n + 1, dtype=np.int32)
        np.cumsum(degree, out=indptr[1:])
        indices = nodes[cols].astype(np.int32)
    adj = sp.csr_array((np.ones(len(key), dtype=np.int8), indices, indptr), shape=(n, n))
    adj.has_sorted_indices = True
    return adj

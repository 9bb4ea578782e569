"""The exact pieces of the knapsack relaxation of a task selection, shared by the mission
runner's measurements (:mod:`coalform.dynamics.exact`) and service-flow's warm-start plan.

A task selection is constrained by flows from robot types to services. Keeping only the total
(a selection uses at most ``n`` robots, one per slot) leaves a 0-1 knapsack over the tasks,
with weights ``w_j = sum_s n_{j,s}``, that a dynamic program over the robots used solves
exactly in ``O(m n)`` (:func:`knapsack`, :func:`selection`); its table also lists every
selection above a value, pruned exactly (:func:`knapsack_rows`, :func:`list_subsets`). Whether
a selection can then be staffed is one max-flow (:func:`max_flow`), or its value by minimum
cut when there are few services (:func:`flow_value`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "UNREACHED",
    "flow_value",
    "knapsack",
    "knapsack_rows",
    "list_subsets",
    "max_flow",
    "selection",
]

_I64 = np.int64
UNREACHED = np.iinfo(np.int64).min // 4
"""The knapsack's value of a weight no subset has: below every reachable value, with room to
add."""
_CUT_SERVICES = 12  # up to 4,096 cuts: faster than a max-flow call


def knapsack(
    weights: NDArray[np.int64], values: NDArray[np.int64], capacity: int
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """The exact 0-1 knapsack by weight: ``best[c]`` is the largest total value of a subset of
    total weight exactly ``c`` (:data:`UNREACHED` where none has), and ``take`` the decisions
    (:func:`selection` reads a subset back from them).

    Examples
    --------
    >>> best, take = knapsack(np.array([2, 3, 4]), np.array([3, 4, 6]), 5)
    >>> best[[0, 2, 5]].tolist()
    [0, 3, 7]
    >>> np.flatnonzero(selection(take, np.array([2, 3, 4]), 5)).tolist()
    [0, 1]
    """
    w = np.asarray(weights, dtype=_I64)
    v = np.asarray(values, dtype=_I64)
    best = np.full(capacity + 1, UNREACHED, dtype=_I64)
    best[0] = 0
    take = np.zeros((len(w), capacity + 1), dtype=bool)
    cand = np.empty(capacity + 1, dtype=_I64)
    top = 0  # the largest total weight reached so far: the rows stop there
    for j, (wj, vj) in enumerate(zip(w.tolist(), v.tolist(), strict=True)):
        if wj > capacity:
            continue
        new_top = min(capacity, top + wj)
        k = new_top + 1 - wj
        np.add(best[:k], vj, out=cand[:k])  # from the row before item j, as 0-1 needs
        np.greater(cand[:k], best[wj : new_top + 1], out=take[j, wj : new_top + 1])
        np.maximum(best[wj : new_top + 1], cand[:k], out=best[wj : new_top + 1])
        top = new_top
    return best, take


def selection(
    take: NDArray[np.bool_], weights: NDArray[np.int64], weight: int
) -> NDArray[np.bool_]:
    """The subset of total weight ``weight`` that :func:`knapsack`'s ``best[weight]`` is the
    value of, as a mask over the items."""
    w = np.asarray(weights, dtype=_I64).tolist()
    chosen = np.zeros(len(w), dtype=bool)
    c = int(weight)
    for j in range(len(w) - 1, -1, -1):
        if take[j, c]:
            chosen[j] = True
            c -= w[j]
    return chosen


def knapsack_rows(
    weights: NDArray[np.int64], values: NDArray[np.int64], capacity: int
) -> NDArray[np.int64]:
    """:func:`knapsack`'s table by rows: ``rows[j][c]``, the best value of items ``< j`` at
    total weight exactly ``c``.

    Examples
    --------
    >>> knapsack_rows(np.array([1, 1]), np.array([2, 3]), 2)[2].tolist()
    [0, 3, 5]
    """
    w = np.asarray(weights, dtype=_I64)
    rows = np.full((len(w) + 1, capacity + 1), UNREACHED, dtype=_I64)
    rows[0, 0] = 0
    for j, (wj, vj) in enumerate(zip(w.tolist(), np.asarray(values).tolist(), strict=True)):
        rows[j + 1] = rows[j]
        if wj <= capacity:
            np.maximum(rows[j + 1, wj:], rows[j, : capacity + 1 - wj] + vj, out=rows[j + 1, wj:])
    return rows


def list_subsets(
    weights: NDArray[np.int64],
    values: NDArray[np.int64],
    rows: NDArray[np.int64],
    totals: NDArray[np.int64],
    need: NDArray[np.int64],
    *,
    limit: int,
) -> list[NDArray[np.bool_]]:
    """Every subset of total weight ``totals[i]`` and value at least ``need[i]``, for every
    ``i``, by a search that ``rows`` (:func:`knapsack_rows`) prunes exactly; it stops after
    ``limit + 1`` subsets (the caller's sign that there are more).

    Examples
    --------
    >>> w, v = np.array([1, 1, 2]), np.array([2, 3, 5])
    >>> found = list_subsets(w, v, knapsack_rows(w, v, 2), np.array([2]), np.array([5]),
    ...                      limit=10)
    >>> sorted(np.flatnonzero(s).tolist() for s in found)
    [[0, 1], [2]]
    """
    wl, vl = np.asarray(weights).tolist(), np.asarray(values).tolist()
    m = len(wl)
    out: list[NDArray[np.bool_]] = []
    for top, floor in zip(np.asarray(totals).tolist(), np.asarray(need).tolist(), strict=True):
        stack: list[tuple[int, int, int, tuple[int, ...]]] = [(m, int(top), 0, ())]
        while stack:
            j, c, acc, picked = stack.pop()
            if j == 0:
                chosen = np.zeros(m, dtype=bool)
                chosen[list(picked)] = True
                out.append(chosen)
                if len(out) > limit:
                    return out
                continue
            i = j - 1
            if rows[i, c] + acc >= floor:
                stack.append((i, c, acc, picked))
            if c >= wl[i] and rows[i, c - wl[i]] + vl[i] + acc >= floor:
                stack.append((i, c - wl[i], acc + vl[i], (*picked, i)))
    return out


def max_flow(
    types: NDArray[np.bool_], supply: NDArray[np.int64], demand: NDArray[np.int64]
) -> tuple[int, NDArray[np.int64]]:
    """The max-flow from robot types (``supply[T]`` robots, offering ``types[T]``) to services
    (``demand[s]`` slots): its value and ``f[T, s]``.

    Examples
    --------
    >>> value, f = max_flow(np.array([[1, 0], [1, 1]], bool), np.array([1, 1]), np.array([1, 1]))
    >>> value, f.tolist()
    (2, [[1, 0], [0, 1]])
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import maximum_flow

    T, S = types.shape
    f = np.zeros((T, S), dtype=_I64)
    supply = np.asarray(supply, dtype=_I64)
    demand = np.asarray(demand, dtype=_I64)
    live = np.flatnonzero(supply > 0)
    if not len(live) or int(demand.sum()) == 0:
        return 0, f
    sub = types[live]
    big = int(supply[live].sum()) + 1
    L = len(live)
    sink = L + S + 1
    tt, ss = np.nonzero(sub)  # row-major: the edges come sorted by row, then column
    # CSR built directly: source -> types, types -> services, services -> sink
    indices = np.concatenate([1 + np.arange(L), 1 + L + ss, np.full(S, sink)])
    degree = np.concatenate([[L], np.bincount(tt, minlength=L), np.ones(S, _I64), [0]])
    indptr = np.concatenate([[0], np.cumsum(degree)])
    data = np.concatenate([supply[live], np.full(len(tt), big), np.minimum(demand, big)])
    graph = sp.csr_array(
        (data.astype(np.int32), indices.astype(np.int32), indptr.astype(np.int32)),
        shape=(sink + 1, sink + 1),
    )
    res = maximum_flow(graph, 0, sink)
    flow = res.flow.tocoo()
    r, c, v = flow.row, flow.col, flow.data
    mid = (r >= 1) & (r <= L) & (c > L) & (c < sink) & (v > 0)
    np.add.at(f, (live[r[mid] - 1], c[mid] - 1 - L), v[mid])
    return int(res.flow_value), f


def flow_value(
    types: NDArray[np.bool_], supply: NDArray[np.int64], demand: NDArray[np.int64]
) -> int:
    """The value of :func:`max_flow`, by its minimum cut when there are few services: the arcs
    from types to services are uncapacitated, so a cut is a set ``A`` of services left on the
    source side, of capacity the demand outside ``A`` plus the supply of the types that offer
    a service in ``A`` (Gale's theorem); every ``A`` is tried at once.

    Examples
    --------
    >>> flow_value(np.array([[1, 0], [1, 1]], bool), np.array([1, 1]), np.array([2, 1]))
    2
    """
    S = types.shape[1]
    supply = np.asarray(supply, dtype=_I64)
    demand = np.asarray(demand, dtype=_I64)
    if S > _CUT_SERVICES:
        return max_flow(types, supply, demand)[0]
    live = supply > 0
    code = types[live].astype(_I64) @ np.left_shift(1, np.arange(S, dtype=_I64))
    subsets = np.arange(1 << S, dtype=_I64)
    inside = (subsets[:, None] >> np.arange(S, dtype=_I64)[None, :]) & 1  # (2^S, S)
    meets = (code[None, :] & subsets[:, None]) != 0
    cut = int(demand.sum()) - inside @ demand + meets.astype(_I64) @ supply[live]
    return int(cut.min())

"""Coalition search for one task: which robots can staff its slots, and the cheapest such bundle.

Shared by the auctions (SDA_SCO enumerates, SDA_M and RACHNA match); pure functions over a
candidate-by-required-service capability matrix, no agents and no engine.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from functools import lru_cache
from itertools import chain, combinations, islice
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.arrays import ranges, segment_ids

__all__ = [
    "cheapest_coalition",
    "combination_blocks",
    "matching_assignment",
    "matching_bundle",
    "popcount",
    "staffing_roles",
]

_I64 = np.int64
_TABLE_ROWS = 1 << 16
_CHUNK_BYTES = 1 << 25
_BYTE_BITS = np.array([bin(b).count("1") for b in range(256)], dtype=np.int64)


def popcount(words: NDArray[np.uint64]) -> NDArray[np.int64]:
    """The number of set bits of each 64-bit word, with the input's shape.

    numpy's ``bitwise_count`` where it exists (numpy 2.0 and newer), else a byte lookup table,
    so the declared floor numpy 1.26 computes the same counts.

    Examples
    --------
    >>> popcount(np.array([[0, 1], [255, 2**64 - 1]], dtype=np.uint64)).tolist()
    [[0, 1], [8, 64]]
    """
    if hasattr(np, "bitwise_count"):
        return np.bitwise_count(words).astype(np.int64, copy=False)
    return _popcount_table(words)


def _popcount_table(words: NDArray[np.uint64]) -> NDArray[np.int64]:
    flat = np.ascontiguousarray(words, dtype=np.uint64)
    counts: NDArray[np.int64] = _BYTE_BITS[flat.view(np.uint8)].reshape(*flat.shape, 8).sum(-1)
    return counts


def combination_blocks(c: int, k: int, block: int = 1 << 14) -> Iterator[NDArray[np.int64]]:
    """All ``k``-subsets of ``range(c)`` in lexicographic order, as ``(B, k)`` blocks.

    The same sequence as :func:`itertools.combinations`, generated vectorised: the last ``q``
    positions come from a cached table of the ``q``-subsets of ``range(c)`` (in lexicographic
    order those starting at ``s`` or later are its tail), the first ``k - q`` from itertools.

    Examples
    --------
    >>> np.concatenate(list(combination_blocks(4, 2, block=4))).tolist()
    [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    """
    if k < 0 or k > c:
        return
    if k == 0:
        yield np.zeros((1, 0), dtype=_I64)
        return
    q = 0
    while q < k and math.comb(c, q + 1) <= _TABLE_ROWS:
        q += 1
    table = _lex_table(c, q)
    if q == k:
        for lo in range(0, len(table), block):
            yield table[lo : lo + block].astype(_I64)
        return
    p = k - q
    # the suffixes of a prefix ending at e are the q-subsets of range(e + 1, c): a table tail
    sizes = np.array([math.comb(c - s, q) for s in range(c + 1)], dtype=_I64)
    offsets = len(table) - sizes
    per_prefix = max(int(sizes[p:].max()), 1)
    batch = max(1, block // per_prefix)
    prefixes = combinations(range(c - q), p)
    while True:
        flat = np.fromiter(chain.from_iterable(islice(prefixes, batch)), dtype=_I64)
        if not flat.size:
            return
        pre = flat.reshape(-1, p)
        start = pre[:, -1] + 1
        sz = sizes[start]
        rep = segment_ids(sz)
        within = ranges(np.zeros(len(sz), dtype=_I64), sz)
        rows = np.hstack([pre[rep], table[offsets[start][rep] + within]])
        for lo in range(0, len(rows), block):
            yield rows[lo : lo + block]


@lru_cache(maxsize=16)
def _lex_table(c: int, q: int) -> NDArray[np.int32]:
    """The ``q``-subsets of ``range(c)`` in lexicographic order (cached, read-only)."""
    flat = np.fromiter(chain.from_iterable(combinations(range(c), q)), dtype=np.int32)
    table = flat.reshape(-1, q) if q else np.zeros((1, 0), dtype=np.int32)
    table.flags.writeable = False
    return table


def _hall_sets(
    cap: NDArray[np.bool_], need: NDArray[np.int64]
) -> tuple[NDArray[np.uint64], NDArray[np.int64]]:
    """Hall's condition for staffing ``need`` (per required service) from candidates ``cap``.

    Returns ``(cover, demand)``: for every non-trivial set ``T`` of required services, the
    candidates offering some service of ``T`` as a bitset ``(T, W)`` of 64-bit words, and the
    robots ``T`` needs. A coalition can be staffed iff, for every ``T``, at least ``demand[T]``
    of its members are in ``cover[T]`` (Hall's theorem on the slots side).
    """
    c, r = cap.shape
    bits = (cap.astype(_I64) << np.arange(r, dtype=_I64)).sum(axis=1)
    subsets = np.arange(1, 1 << r, dtype=_I64)
    demand = ((subsets[:, None] >> np.arange(r)) & 1) @ need
    covered = (bits[None, :] & subsets[:, None]) != 0  # (T, c)
    # a set covered by every candidate always holds for a coalition of size sum(need)
    keep = ~covered.all(axis=1)
    covered, demand = covered[keep], demand[keep]
    words = max(1, -(-c // 64))
    cover = np.zeros((len(demand), words), dtype=np.uint64)
    weight = np.uint64(1) << np.arange(64, dtype=np.uint64)
    for w in range(words):
        part = covered[:, 64 * w : 64 * (w + 1)]
        cover[:, w] = np.bitwise_or.reduce(
            np.where(part, weight[: part.shape[1]], np.uint64(0)), axis=1
        )
    return cover, demand.astype(_I64)


def cheapest_coalition(
    cap: NDArray[np.bool_],
    need: NDArray[np.int64],
    salary: NDArray[np.float64],
    *,
    limit: int | None = None,
) -> tuple[NDArray[np.int64] | None, int, bool]:
    """Enumerate every coalition of ``sum(need)`` candidates and return the cheapest feasible one.

    ``cap[i, t]`` says whether candidate ``i`` offers the ``t``-th required service, ``need[t]``
    how many robots that service needs, ``salary[i]`` the candidate's salary. All
    ``C(c, sum(need))`` coalitions are examined in lexicographic order (exponential in the
    coalition size, by design); ties in cost go to the first, i.e. the lexicographically
    smallest. ``limit`` caps the coalitions examined (a safety valve: the result is then the
    best found so far, not necessarily the cheapest).

    Returns ``(members, examined, capped)``: candidate indices (ascending) or None when no
    examined coalition can be staffed.

    Examples
    --------
    >>> cap = np.array([[1, 0], [1, 0], [0, 1], [1, 1]], bool)
    >>> members, examined, capped = cheapest_coalition(cap, np.array([1, 1]), np.ones(4))
    >>> members.tolist(), examined, capped
    ([0, 2], 6, False)
    """
    c = cap.shape[0]
    k = int(need.sum())
    if k > c:
        return None, 0, False
    cover, demand = _hall_sets(cap, need)
    words = cover.shape[1]
    per_row = 8 * (max(len(demand), 1) * words + k)
    block = int(max(64, min(1 << 16, _CHUNK_BYTES // per_row)))
    best: NDArray[np.int64] | None = None
    best_cost = math.inf
    examined = 0
    capped = False
    for rows in combination_blocks(c, k, block):
        if limit is not None and examined + len(rows) > limit:
            rows = rows[: limit - examined]
            capped = True
        examined += len(rows)
        if len(demand):
            word = rows >> 6
            bit = np.uint64(1) << (rows & 63).astype(np.uint64)
            count = np.zeros((len(rows), len(demand)), dtype=np.int64)
            for w in range(words):
                members = np.bitwise_or.reduce(np.where(word == w, bit, np.uint64(0)), axis=1)
                count += popcount(members[:, None] & cover[None, :, w])
            feasible = (count >= demand).all(axis=1)
        else:
            feasible = np.ones(len(rows), dtype=bool)
        hits = np.flatnonzero(feasible)
        if hits.size:
            cost = salary[rows[hits]].sum(axis=1)
            i = int(np.argmin(cost))
            if cost[i] < best_cost:
                best_cost, best = float(cost[i]), rows[hits[i]].copy()
        if capped:
            break
    return best, examined, capped


def matching_bundle(
    cap: NDArray[np.bool_], need: NDArray[np.int64], cost: NDArray[Any] | None = None
) -> NDArray[np.int64] | None:
    """The cheapest staffable bundle by weighted bipartite matching of slots to candidates.

    Candidates are ranked (row order, or by ``cost`` when given: ascending, ties in row order);
    the cost of the candidate of rank ``i`` in any slot it can fill is ``i``;
    ``linear_sum_assignment`` finds the full assignment of the ``sum(need)`` slots of least
    total rank. Those bundles are the bases of a transversal matroid, so with distinct ranks the
    optimum is unique and equals the lexicographically smallest staffable coalition in rank
    order, the one :func:`cheapest_coalition` returns when all salaries are equal; and since the
    matroid greedy is optimal for every weight consistent with the ranking, it is also a bundle
    of least total ``cost``. Only the first ``sum(need)`` candidates of each service can belong
    to it (an exchange argument), so the matrix is pruned to those columns first.

    Examples
    --------
    >>> cap = np.array([[1, 0], [1, 0], [0, 1], [1, 1]], bool)
    >>> matching_bundle(cap, np.array([1, 1])).tolist()
    [0, 2]
    >>> matching_bundle(cap, np.array([1, 1]), cost=np.array([5.0, 4.0, 3.0, 1.0])).tolist()
    [2, 3]
    """
    found = matching_assignment(cap, need, cost)
    return None if found is None else found[0]


def matching_assignment(
    cap: NDArray[np.bool_], need: NDArray[np.int64], cost: NDArray[Any] | None = None
) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
    """:func:`matching_bundle` with the slot each member fills: ``(members, roles)`` or None.

    ``members`` ascending; ``roles[i]`` is the index (into ``need``) of the required service
    member ``members[i]`` performs in the matching found.

    Examples
    --------
    >>> cap = np.array([[1, 1], [1, 0], [0, 1]], bool)
    >>> members, roles = matching_assignment(cap, np.array([1, 1]))
    >>> members.tolist(), roles.tolist()
    ([0, 1], [1, 0])
    """
    if cost is not None:
        order = np.argsort(np.asarray(cost), kind="stable")
        found = matching_assignment(cap[order], need)
        if found is None:
            return None
        members, roles = order[found[0]], found[1]
        by = np.argsort(members)
        return members[by], roles[by]
    k = int(need.sum())
    if k > cap.shape[0] or (cap.sum(axis=0) < need).any():
        return None
    keep = (cap & (np.cumsum(cap, axis=0) <= k)).any(axis=1)
    cols = np.flatnonzero(keep)
    if len(cols) < k:
        return None
    slots = np.repeat(np.arange(len(need)), need)
    ok = cap[cols][:, slots].T  # (slots, candidates)
    big = float(cap.shape[0]) * (k + 1)
    weight = np.where(ok, cols[None, :].astype(float), big)
    from scipy.optimize import linear_sum_assignment  # lazily: `coalform algorithms` is fast

    rows, chosen = linear_sum_assignment(weight)
    if not ok[rows, chosen].all():
        return None
    members = cols[chosen]
    by = np.argsort(members)
    return members[by].astype(_I64), slots[rows][by].astype(_I64)


def staffing_roles(cap: NDArray[np.bool_], need: NDArray[np.int64]) -> NDArray[np.int64] | None:
    """For a bundle (rows of ``cap``), the required-service index each member performs."""
    slots = np.repeat(np.arange(len(need)), need)
    ok = cap[:, slots]
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment((~ok).astype(float))
    if not ok[rows, cols].all():
        return None
    out = np.empty(len(rows), dtype=_I64)
    out[rows] = slots[cols]
    return out

"""Small numpy idioms shared by the engine, the optimum and the algorithms, each named and tested
once (the bottom layer: it imports nothing from coalform).

Ragged data is kept flat: a list of variable-length segments is one array of items plus the
segments' ``counts`` (or their ``offsets``, ``offsets[i]:offsets[i + 1]`` being segment ``i``).
Every function here is deterministic except :func:`weighted_choice`, which draws from the
generator it is given, exactly one uniform per row.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "first_of_runs",
    "group_by",
    "offsets",
    "ranges",
    "rank_within_runs",
    "segment_ids",
    "unique_rows",
    "weighted_choice",
]

_I64 = np.int64


def offsets(counts: ArrayLike) -> NDArray[np.int64]:
    """``[0, c0, c0 + c1, ...]``: where each segment of a flat array starts, then the total.

    Examples
    --------
    >>> offsets([2, 0, 3]).tolist()
    [0, 2, 2, 5]
    >>> offsets([]).tolist()
    [0]
    """
    c = np.asarray(counts, dtype=_I64).reshape(-1)
    out = np.zeros(len(c) + 1, dtype=_I64)
    np.cumsum(c, out=out[1:])
    return out


def segment_ids(counts: ArrayLike) -> NDArray[np.int64]:
    """The segment of every item of a flat array: ``i`` repeated ``counts[i]`` times.

    Examples
    --------
    >>> segment_ids([2, 0, 3]).tolist()
    [0, 0, 2, 2, 2]
    """
    c = np.asarray(counts, dtype=_I64).reshape(-1)
    return np.repeat(np.arange(len(c), dtype=_I64), c)


def ranges(starts: ArrayLike, lengths: ArrayLike) -> NDArray[np.int64]:
    """Concatenated ``arange(start, start + length)`` for every pair, vectorised.

    ``ranges(np.zeros(k), counts)`` is every item's position within its segment.

    Examples
    --------
    >>> ranges([10, 0, 5], [2, 0, 3]).tolist()
    [10, 11, 5, 6, 7]
    >>> ranges([0, 0], [3, 2]).tolist()
    [0, 1, 2, 0, 1]
    """
    n = np.asarray(lengths, dtype=_I64).reshape(-1)
    s = np.asarray(starts, dtype=_I64).reshape(-1)
    total = int(n.sum())
    if total == 0:
        return np.zeros(0, dtype=_I64)
    ends = np.cumsum(n)
    out: NDArray[np.int64] = np.repeat(s - (ends - n), n) + np.arange(total, dtype=_I64)
    return out


def first_of_runs(keys: ArrayLike) -> NDArray[np.bool_]:
    """True at the first element of each run of equal keys (after a sort: of each group).

    ``order[first_of_runs(keys[order])]`` picks, for every key, the first element in ``order``
    (e.g. each robot's best offer after a lexsort by robot, then preference).

    Examples
    --------
    >>> first_of_runs([3, 3, 1, 1, 1, 3]).tolist()
    [True, False, True, False, False, True]
    >>> first_of_runs([]).tolist()
    []
    """
    k = np.asarray(keys).reshape(-1)
    if len(k) == 0:
        return np.zeros(0, dtype=bool)
    out = np.ones(len(k), dtype=bool)
    np.not_equal(k[1:], k[:-1], out=out[1:])
    return out


def rank_within_runs(keys: ArrayLike) -> NDArray[np.int64]:
    """Each element's 0-based position within its run of equal keys.

    Examples
    --------
    >>> rank_within_runs([3, 3, 1, 1, 1, 3]).tolist()
    [0, 1, 0, 1, 2, 0]
    """
    first = first_of_runs(keys)
    pos = np.arange(len(first), dtype=_I64)
    return pos - np.maximum.accumulate(np.where(first, pos, 0))


def group_by(keys: ArrayLike, n_groups: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(order, bounds)``: indices sorted by key (stably) and where each key's group starts.

    Group ``g`` (the indices whose key is ``g``, in their original order) is
    ``order[bounds[g]:bounds[g + 1]]``; keys must lie in ``range(n_groups)``.

    Examples
    --------
    >>> order, bounds = group_by([2, 0, 2, 1, 0], 4)
    >>> order.tolist(), bounds.tolist()
    ([1, 4, 3, 0, 2], [0, 2, 3, 5, 5])
    >>> order[bounds[2] : bounds[3]].tolist()
    [0, 2]
    """
    k = np.asarray(keys, dtype=_I64).reshape(-1)
    order = np.argsort(k, kind="stable").astype(_I64)
    return order, offsets(np.bincount(k, minlength=n_groups)[:n_groups])


def unique_rows(
    rows: ArrayLike,
) -> tuple[NDArray[Any], NDArray[np.int64], NDArray[np.int64]]:
    """``np.unique(rows, axis=0, return_inverse=True, return_counts=True)`` for a 2-D array of
    integers or booleans, by a lexicographic sort of its columns: the distinct rows in the same
    (lexicographic) order, each row's index among them, and how often each occurs. Several
    times faster than ``np.unique`` along an axis, which sorts the rows as opaque records.

    Examples
    --------
    >>> u, inv, n = unique_rows([[1, 0], [0, 2], [1, 0]])
    >>> u.tolist(), inv.tolist(), n.tolist()
    ([[0, 2], [1, 0]], [1, 0, 1], [1, 2])
    """
    a = np.asarray(rows)
    if a.ndim != 2:
        raise ValueError(f"unique_rows: a 2-D array is required, got shape {a.shape}")
    if not len(a):
        return a[:0].copy(), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order = np.lexsort(a.T[::-1]) if a.shape[1] else np.zeros(len(a), dtype=np.int64)
    s = a[order]
    new = np.ones(len(s), dtype=bool)
    new[1:] = (s[1:] != s[:-1]).any(axis=1)
    inverse = np.empty(len(a), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    counts = np.diff(np.append(starts, len(s))).astype(np.int64)
    return s[new], inverse, counts


def weighted_choice(rng: np.random.Generator, weights: ArrayLike) -> NDArray[np.int64]:
    """One column per row of ``weights``, drawn with probability proportional to its weight.

    Draws exactly one uniform per row (``rng.random(len(weights))``, also for rows of zero
    total, which give ``-1``); weights must be non-negative. The pick is the first column
    whose cumulative weight exceeds ``u * total``, never a column of zero weight.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> weighted_choice(rng, [[0, 1, 0], [0, 0, 0], [5, 0, 0]]).tolist()
    [1, -1, 0]
    """
    w = np.asarray(weights, dtype=float)
    if w.ndim != 2:
        raise ValueError(f"weights must be 2-D (one row per draw), got shape {w.shape}")
    total = w.sum(axis=1)
    draw = rng.random(len(w)) * total
    if w.shape[1] == 0:
        return np.full(len(w), -1, dtype=_I64)
    pick = (np.cumsum(w, axis=1) <= draw[:, None]).sum(axis=1)
    # float rounding can leave u * total at or past the last partial sum: take the last column
    # that has weight, never one without
    last = w.shape[1] - 1 - np.argmax(w[:, ::-1] > 0, axis=1)
    return np.where(total > 0, np.minimum(pick, last), -1).astype(_I64)

"""The shared numpy idioms agree with plain-Python references."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coalform.algorithms.arrays import (
    first_of_runs,
    group_by,
    offsets,
    ranges,
    rank_within_runs,
    segment_ids,
    unique_rows,
    weighted_choice,
)

counts_st = st.lists(st.integers(0, 6), max_size=12)
keys_st = st.lists(st.integers(0, 4), max_size=30)


@given(counts_st)
def test_offsets_and_segment_ids(counts: list[int]) -> None:
    assert offsets(counts).tolist() == [0, *itertools.accumulate(counts)]
    assert segment_ids(counts).tolist() == [i for i, c in enumerate(counts) for _ in range(c)]
    assert offsets(counts).dtype == segment_ids(counts).dtype == np.int64


@given(st.lists(st.tuples(st.integers(-20, 20), st.integers(0, 6)), max_size=12))
def test_ranges(pairs: list[tuple[int, int]]) -> None:
    starts = [s for s, _ in pairs]
    lengths = [n for _, n in pairs]
    expected = [v for s, n in pairs for v in range(s, s + n)]
    got = ranges(np.array(starts, dtype=np.int64), np.array(lengths, dtype=np.int64))
    assert got.tolist() == expected and got.dtype == np.int64


@given(keys_st)
def test_runs(keys: list[int]) -> None:
    first = [i == 0 or keys[i] != keys[i - 1] for i in range(len(keys))]
    rank = []
    for i in range(len(keys)):
        rank.append(0 if first[i] else rank[-1] + 1)
    assert first_of_runs(np.array(keys)).tolist() == first
    assert rank_within_runs(np.array(keys)).tolist() == rank


@given(keys_st, st.integers(0, 3))
def test_group_by(keys: list[int], extra: int) -> None:
    n = 5 + extra
    order, bounds = group_by(np.array(keys, dtype=np.int64), n)
    assert len(bounds) == n + 1
    for g in range(n):
        expected = [i for i, k in enumerate(keys) if k == g]
        assert order[bounds[g] : bounds[g + 1]].tolist() == expected


def _reference_choice(uniforms: np.ndarray, weights: list[list[int]]) -> list[int]:
    out = []
    for u, row in zip(uniforms, weights, strict=True):
        total = sum(row)
        if total == 0:
            out.append(-1)
            continue
        draw, cum = u * total, 0
        for i, w in enumerate(row):
            cum += w
            if cum > draw:
                out.append(i)
                break
    return out


@given(
    st.integers(1, 5).flatmap(
        lambda c: st.lists(st.lists(st.integers(0, 9), min_size=c, max_size=c), max_size=10)
    ),
    st.integers(0, 2**32 - 1),
)
def test_weighted_choice_matches_the_reference_draw_for_draw(
    weights: list[list[int]], seed: int
) -> None:
    width = len(weights[0]) if weights else 3
    w = np.array(weights, dtype=float).reshape(len(weights), width)
    rng = np.random.default_rng(seed)
    got = weighted_choice(rng, w)
    uniforms = np.random.default_rng(seed).random(len(weights))
    assert got.tolist() == _reference_choice(uniforms, weights)
    # exactly one uniform per row was used
    assert rng.random() == np.random.default_rng(seed).random(len(weights) + 1)[-1]


def test_weighted_choice_frequencies_follow_the_weights() -> None:
    rng = np.random.default_rng(12345)
    n = 40_000
    picks = weighted_choice(rng, np.tile([1.0, 0.0, 3.0, 4.0], (n, 1)))
    freq = np.bincount(picks, minlength=4) / n
    assert freq[1] == 0
    # binomial standard error at n = 40000 is below 0.0025: 4 of them is far in the tail
    assert freq == pytest.approx([1 / 8, 0, 3 / 8, 4 / 8], abs=0.01)


class _Top:
    """A generator stub drawing the largest uniform below 1."""

    def random(self, n: int) -> np.ndarray:
        return np.full(n, np.nextafter(1.0, 0.0))


def test_weighted_choice_never_picks_a_weightless_column_under_rounding() -> None:
    w = np.array([[0.1] * 10 + [0.0]])
    # the partial sums of 0.1 end below the pairwise total, so u * total passes all of them
    assert np.cumsum(w)[-1] <= np.nextafter(1.0, 0.0) * w.sum()
    assert weighted_choice(_Top(), w).tolist() == [9]  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="2-D"):
        weighted_choice(np.random.default_rng(0), [1.0, 2.0])


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 40),
    st.integers(1, 5),
    st.sampled_from(["bool", "small", "signed"]),
    st.integers(0, 2**32 - 1),
)
def test_unique_rows_is_numpys_unique_along_rows(n: int, k: int, kind: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    if kind == "bool":
        a = rng.random((n, k)) < 0.5
    elif kind == "small":
        a = rng.integers(0, 3, size=(n, k))
    else:
        a = rng.integers(-(2**40), 2**40, size=(n, k)) // rng.integers(1, 2**38, size=(n, k))
    u, inv, cnt = unique_rows(a)
    ref = np.unique(a, axis=0, return_inverse=True, return_counts=True)
    assert u.dtype == a.dtype and np.array_equal(u, ref[0])
    assert np.array_equal(inv, ref[1].reshape(-1)) and np.array_equal(cnt, ref[2])


def test_unique_rows_needs_a_matrix() -> None:
    with pytest.raises(ValueError, match="2-D"):
        unique_rows([1, 2, 3])

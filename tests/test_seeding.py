"""Seeds: the one place they become generators, and trial seeds derived from trial keys."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from coalform.errors import InvalidParameterError
from coalform.seeding import STREAMS, check_seed, derive_seed, make_rng, run_generators


def draws(gen: np.random.Generator) -> list[int]:
    return gen.integers(0, 2**62, 8).tolist()


@given(st.integers(0, 2**64))
def test_run_generators_reproduce_and_are_independent(seed: int) -> None:
    a, b = run_generators(seed), run_generators(seed)
    assert list(a) == list(STREAMS)
    streams = [draws(a[name]) for name in STREAMS]
    assert streams == [draws(b[name]) for name in STREAMS]
    assert len({tuple(s) for s in streams}) == len(STREAMS)


def test_none_means_seed_zero() -> None:
    assert draws(run_generators(None)["algorithm"]) == draws(run_generators(0)["algorithm"])
    assert draws(make_rng()) == draws(make_rng(0))


def test_make_rng() -> None:
    g = np.random.default_rng(3)
    assert make_rng(rng=g) is g
    assert draws(make_rng(5)) == draws(np.random.default_rng(5))
    with pytest.raises(InvalidParameterError, match="not both"):
        make_rng(1, g)
    with pytest.raises(InvalidParameterError, match="Generator"):
        make_rng(rng=np.random.RandomState(1))  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", [-1, 1.5, "3", True, None])
def test_bad_seeds(bad: object) -> None:
    with pytest.raises(InvalidParameterError, match="must be an integer >= 0"):
        check_seed(bad)
    if bad is not None:
        with pytest.raises(InvalidParameterError):
            run_generators(bad)  # type: ignore[arg-type]


def test_derive_seed_is_pinned() -> None:
    """Exact values: trial seeds must never change between versions, or results would."""
    assert derive_seed(1, 100, 10, 5, 2, 0) == 304025942542030500
    assert derive_seed("paper", 1000, 12.5) == 4787158497267251986


def test_derive_seed_normalises_scalars() -> None:
    base = derive_seed(1, 100, 10, 5, 2, 0)
    assert derive_seed(np.int64(1), 100, 10.0, np.float32(5), 2, 0) == base
    assert derive_seed(1, 100, 10, 5, 2, 1) != base
    assert derive_seed((1, 2)) == derive_seed([1, np.int32(2)])
    assert derive_seed(np.True_) == derive_seed(True)


@given(st.lists(st.integers(-(2**40), 2**40) | st.text("abcxyz-_.", max_size=5), max_size=6))
def test_derive_seed_range(key: list[object]) -> None:
    seed = derive_seed(*key)
    assert 0 <= seed < 2**63
    assert seed == derive_seed(*key)


def test_derive_seed_is_stable_in_a_fresh_process() -> None:
    code = "from coalform.seeding import derive_seed; print(derive_seed('paper', 1000, 12.5, 3))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert int(out.stdout) == derive_seed("paper", 1000, 12.5, 3)

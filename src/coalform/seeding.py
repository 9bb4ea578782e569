"""The one place where seeds become random generators.

A run's seed is split with :class:`numpy.random.SeedSequence` into independent streams by
purpose, so adding a consumer never shifts another's draws. Trial seeds for experiments are
derived from the trial's key (:func:`derive_seed`), never from scheduling order.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np

from coalform.errors import InvalidParameterError

__all__ = ["STREAMS", "derive_seed", "make_rng", "run_generators"]

STREAMS: tuple[str, ...] = ("algorithm", "topology", "channel")
"""Purposes of a run's independent streams, in spawn order (append only)."""


def make_rng(
    seed: int | None = None, rng: np.random.Generator | None = None
) -> np.random.Generator:
    """A generator from ``seed`` or ``rng`` (both is an error; neither: seed 0)."""
    if seed is not None and rng is not None:
        raise InvalidParameterError("pass either seed or rng, not both")
    if rng is not None:
        return rng
    return np.random.default_rng(0 if seed is None else seed)


def run_generators(seed: int | None) -> dict[str, np.random.Generator]:
    """Independent generators for one run, one per purpose in :data:`STREAMS`."""
    children = np.random.SeedSequence(0 if seed is None else seed).spawn(len(STREAMS))
    return {
        name: np.random.Generator(np.random.PCG64(c))
        for name, c in zip(STREAMS, children, strict=True)
    }


def derive_seed(*key: object) -> int:
    """A 63-bit seed from a key (e.g. ``(base_seed, robots, percent, S, k, instance)``).

    Stable across processes, machines and Python versions (SHA-256 of the key's repr).

    Examples
    --------
    >>> derive_seed(1, 100, 10, 5, 2, 0) == derive_seed(1, 100, 10, 5, 2, 0)
    True
    """
    text = repr(tuple(_plain(k) for k in key)).encode()
    return int.from_bytes(hashlib.sha256(text).digest()[:8], "big") >> 1


def _plain(value: object) -> object:
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, Sequence) and not isinstance(value, str):
        return tuple(_plain(v) for v in value)
    return value

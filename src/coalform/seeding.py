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

__all__ = [
    "STREAMS",
    "check_seed",
    "derive_seed",
    "make_rng",
    "network_generators",
    "run_generators",
]

STREAMS: tuple[str, ...] = ("algorithm", "topology", "channel", "failures", "mobility")
"""Purposes of a run's independent streams, in spawn order (append only: child ``i`` of a
seed's :class:`~numpy.random.SeedSequence` is the same whatever follows it).

``channel`` draws losses, bursts and delays (it follows the algorithm's traffic);
``failures`` (who crashes when) and ``mobility`` (waypoints) are taken from the *network seed*
(:func:`network_generators`), shared by every algorithm on one instance so that they all face
the same failures and movements (a paired comparison)."""


def check_seed(seed: object, *, name: str = "seed") -> int:
    """``seed`` as an ``int`` if it is an integer >= 0, else :class:`InvalidParameterError`.

    Examples
    --------
    >>> check_seed(7)
    7
    >>> check_seed(-1)
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: seed: must be an integer >= 0, got -1
    """
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidParameterError(f"{name}: must be an integer >= 0, got {seed!r}")
    return int(seed)


def make_rng(
    seed: int | None = None, rng: np.random.Generator | None = None
) -> np.random.Generator:
    """A generator from ``seed`` or ``rng`` (both is an error; neither: seed 0).

    Examples
    --------
    >>> int(make_rng(3).integers(100)) == int(make_rng(3).integers(100))
    True
    """
    if seed is not None and rng is not None:
        raise InvalidParameterError("pass either seed or rng, not both")
    if rng is not None:
        if not isinstance(rng, np.random.Generator):
            raise InvalidParameterError(f"rng must be a numpy.random.Generator, got {rng!r}")
        return rng
    return np.random.default_rng(0 if seed is None else check_seed(seed))


def run_generators(seed: int | None) -> dict[str, np.random.Generator]:
    """Independent generators for one run, one per purpose in :data:`STREAMS`.

    Examples
    --------
    >>> g = run_generators(5)
    >>> sorted(g) == sorted(STREAMS)
    True
    >>> int(g["algorithm"].integers(10**9)) == int(run_generators(5)["algorithm"].integers(10**9))
    True
    """
    seed = 0 if seed is None else check_seed(seed)
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {
        name: np.random.Generator(np.random.PCG64(c))
        for name, c in zip(STREAMS, children, strict=True)
    }


def network_generators(seed: int | None) -> dict[str, np.random.Generator]:
    """The ``failures`` and ``mobility`` streams of a network seed (the same streams as
    :func:`run_generators` gives for that seed, so a run whose network seed is its own seed
    draws them from its own streams).

    Examples
    --------
    >>> a = network_generators(9)["failures"].random()
    >>> a == run_generators(9)["failures"].random()
    True
    """
    gens = run_generators(seed)
    return {name: gens[name] for name in ("failures", "mobility")}


def derive_seed(*key: object) -> int:
    """A 63-bit seed from a key (e.g. ``(base_seed, robots, percent, S, k, instance)``).

    Stable across processes, machines and Python and numpy versions: the SHA-256 of the repr of
    the key made plain (numpy scalars as Python scalars, integral floats as ints so that a
    percentage of ``10`` and ``10.0`` give one seed, sequences as tuples).

    Examples
    --------
    >>> derive_seed(1, 100, 10, 5, 2, 0) == derive_seed(1, 100, 10, 5, 2, 0)
    True
    """
    text = repr(tuple(_plain(k) for k in key)).encode()
    return int.from_bytes(hashlib.sha256(text).digest()[:8], "big") >> 1


def _plain(value: object) -> object:
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        return int(f) if f.is_integer() else f
    if isinstance(value, Sequence) and not isinstance(value, str):
        return tuple(_plain(v) for v in value)
    return value

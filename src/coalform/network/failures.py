"""Robots that crash (and optionally rejoin): the spec, and the schedule drawn from a run's
``failures`` stream, independently of the algorithm (every algorithm faces the same failures).

Spec grammar: ``crash=F[,at=A-B][,rejoin=T]`` (``none`` for no failures).
:func:`crash_count` robots crash: ``floor(F n + 1/2)``, ``F n`` rounded half up, computed exactly
on the decimal ``F`` (``0.05 x 50 = 2.5`` gives 3, ``0.285 x 100 = 28.5`` gives 29), each at a
round uniform in ``[A, B]``; with ``rejoin=T`` each comes back
``T`` rounds after its crash (a temporary disconnection). A crashed robot is *down* from the
start of its crash round: it sends nothing and receives nothing, nor do the agents it hosts.

Without ``at``, the window is the first half of the *lossless run's* rounds: ``[0,
ceil(R / 2) - 1]`` where ``R`` is the rounds the same algorithm needs on the same problem, seed
and topology on the perfect network (no channel, failures or mobility); :func:`coalform.solve`
runs that reference once when it is not given. The draw is made as ``u`` in ``[0, 1)`` per
robot, the round being ``A + floor(u (B - A + 1))``: with the default window every algorithm
loses the same robots at the same *fraction* of its lossless run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
from numpy.typing import NDArray

from coalform.errors import InvalidParameterError
from coalform.network.channel import (
    MAX_ROUNDS,
    parse_float,
    parse_int,
    parse_pairs,
    parse_range,
)

__all__ = ["FailureSchedule", "FailureSpec", "crash_count", "default_window", "parse_failures"]


@dataclass(frozen=True)
class FailureSpec:
    """``crash`` fraction in ``[0, 1]``; ``at`` ``(A, B)`` rounds or ``None`` (the default
    window); ``rejoin`` rounds down before coming back, or ``None`` (never).

    Examples
    --------
    >>> str(FailureSpec(crash=0.05, rejoin=10))
    'crash=0.05,rejoin=10'
    """

    crash: float = 0.0
    at: tuple[int, int] | None = None
    rejoin: int | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.crash <= 1.0:
            raise InvalidParameterError(f"failures: crash must be in [0, 1], got {self.crash}")
        if self.at is not None and not 0 <= self.at[0] <= self.at[1]:
            raise InvalidParameterError(f"failures: at needs 0 <= A <= B, got {self.at}")
        if self.at is not None and self.at[1] > MAX_ROUNDS:
            raise InvalidParameterError(
                f"failures: at must be at most round {MAX_ROUNDS:,}, got {self.at[0]}-{self.at[1]}"
            )
        if self.rejoin is not None and self.rejoin < 1:
            raise InvalidParameterError(f"failures: rejoin must be >= 1 round, got {self.rejoin}")
        if self.rejoin is not None and self.rejoin > MAX_ROUNDS:
            raise InvalidParameterError(
                f"failures: rejoin must be at most {MAX_ROUNDS:,} rounds, got {self.rejoin}"
            )

    @property
    def none(self) -> bool:
        """True when no robot ever fails."""
        return self.crash == 0.0

    def __str__(self) -> str:
        if self.none:
            return "none"
        parts = [f"crash={self.crash:g}"]
        if self.at is not None:
            parts.append(f"at={self.at[0]}-{self.at[1]}")
        if self.rejoin is not None:
            parts.append(f"rejoin={self.rejoin}")
        return ",".join(parts)


def parse_failures(spec: str | FailureSpec | None) -> FailureSpec:
    """Parse ``crash=F[,at=A-B][,rejoin=T]`` (``none`` or empty: no failures).

    Examples
    --------
    >>> parse_failures("crash=0.05,at=2-9")
    FailureSpec(crash=0.05, at=(2, 9), rejoin=None)
    >>> parse_failures("at=2-9")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: failures 'at=2-9': crash=F is required
    """
    if isinstance(spec, FailureSpec):
        return spec
    text = (spec or "").strip()
    if text.lower() in ("", "none"):
        return FailureSpec()
    what = "failures"
    kv = parse_pairs(text, what, ("crash", "at", "rejoin"))
    if "crash" not in kv:
        raise InvalidParameterError(f"{what} {text!r}: crash=F is required")
    return FailureSpec(
        crash=parse_float(kv["crash"], what, "crash"),
        at=parse_range(kv["at"], what, "at") if "at" in kv else None,
        rejoin=parse_int(kv["rejoin"], what, "rejoin") if "rejoin" in kv else None,
    )


def default_window(lossless_rounds: int) -> tuple[int, int]:
    """The first half of a lossless run of ``lossless_rounds`` rounds: ``(0, ceil(R/2) - 1)``.

    Examples
    --------
    >>> default_window(10), default_window(7), default_window(0)
    ((0, 4), (0, 3), (0, 0))
    """
    return 0, max(0, math.ceil(lossless_rounds / 2) - 1)


def crash_count(fraction: float, n: int) -> int:
    """How many of ``n`` robots crash at ``crash=fraction``: ``floor(F n + 1/2)``, the
    product rounded half up, computed exactly on ``F`` as written in decimal (its shortest
    repr), so that a product ending in .5 in decimal rounds up even where floating point
    multiplication falls just below (``0.285 * 100`` is ``28.499999999999996``).

    Examples
    --------
    >>> crash_count(0.05, 50), crash_count(0.285, 100), crash_count(0.05, 1000)
    (3, 29, 50)
    """
    exact = Fraction(repr(float(fraction))) * n
    return min(n, math.floor(exact + Fraction(1, 2)))


@dataclass(frozen=True, eq=False)
class FailureSchedule:
    """Which robots go down when: ``robots`` (sorted ids 0..n-1), ``crash_round`` and
    ``rejoin_round`` (``-1``: never) per listed robot.

    Examples
    --------
    >>> s = FailureSchedule.draw(FailureSpec(crash=0.5, at=(3, 3), rejoin=2), 4,
    ...                          np.random.default_rng(1))
    >>> len(s.robots), s.crash_round.tolist(), s.rejoin_round.tolist()
    (2, [3, 3], [5, 5])
    >>> [int(s.down(r, 4).sum()) for r in (2, 3, 5)]
    [0, 2, 0]
    """

    n: int
    robots: NDArray[np.int64]
    crash_round: NDArray[np.int64]
    rejoin_round: NDArray[np.int64]

    @classmethod
    def draw(
        cls,
        spec: FailureSpec,
        n: int,
        rng: np.random.Generator,
        *,
        window: tuple[int, int] | None = None,
    ) -> FailureSchedule:
        """Draw the schedule: which robots (a uniform subset) and when (see the module).

        ``window`` is required when ``spec.at`` is None (the default window, from the
        lossless run). The draws do not depend on the window, only their rounds do.
        """
        at = spec.at if spec.at is not None else window
        if at is None:
            raise InvalidParameterError(
                "failures: no crash window: give at=A-B or the lossless run's rounds"
            )
        k = crash_count(spec.crash, n)
        order = rng.permutation(n)
        u = rng.random(n)  # drawn for every robot: the chosen ones' draws do not depend on k
        robots = np.sort(order[:k]).astype(np.int64)
        a, b = at
        crash = (a + np.floor(u[robots] * (b - a + 1))).astype(np.int64)
        rejoin = crash + spec.rejoin if spec.rejoin is not None else np.full(k, -1, np.int64)
        return cls(n, robots, crash, rejoin.astype(np.int64))

    def down(self, round: int, n: int | None = None) -> NDArray[np.bool_]:
        """Which robots are down during ``round``."""
        out = np.zeros(self.n if n is None else n, dtype=bool)
        on = (self.crash_round <= round) & ((self.rejoin_round < 0) | (round < self.rejoin_round))
        out[self.robots[on]] = True
        return out

    def events(self) -> NDArray[np.int64]:
        """The rounds where some robot goes down or comes back (sorted, distinct)."""
        both = np.concatenate([self.crash_round, self.rejoin_round[self.rejoin_round >= 0]])
        return np.unique(both)

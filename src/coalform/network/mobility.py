"""Moving robots: random waypoint in the unit square, and the geometric links recomputed from
their positions. Spec grammar: ``waypoint:V`` (speed ``V`` per round; ``none`` for static).

Random waypoint (no pause): every robot heads for a waypoint drawn uniformly in the unit square
and moves ``V`` towards it each round; on reaching it (within ``V``) it stops there for the
rest of the round and draws its next waypoint. Robots start at the geometric topology's
positions. Links: robots within the topology's radius, recomputed by a k-d tree
(:func:`~coalform.network.topology.geometric_adjacency`) only for rounds where some message
needs them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coalform.errors import InvalidParameterError

__all__ = ["MobilitySpec", "Waypoint", "parse_mobility"]


@dataclass(frozen=True)
class MobilitySpec:
    """``speed`` per round of the random waypoint model (``0``: static).

    Examples
    --------
    >>> str(MobilitySpec(0.01)), MobilitySpec().static
    ('waypoint:0.01', True)
    """

    speed: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.speed <= 2.0:
            raise InvalidParameterError(f"mobility: speed must be in [0, 2], got {self.speed}")

    @property
    def static(self) -> bool:
        """True when nothing moves."""
        return self.speed == 0.0

    def __str__(self) -> str:
        return "none" if self.static else f"waypoint:{self.speed:g}"


def parse_mobility(spec: str | MobilitySpec | None) -> MobilitySpec:
    """Parse ``waypoint:V`` (``none``, ``static`` or empty: robots do not move).

    Examples
    --------
    >>> parse_mobility("waypoint:0.01")
    MobilitySpec(speed=0.01)
    >>> parse_mobility("levy:1")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: mobility 'levy:1': use waypoint:V (speed per round)
    """
    if isinstance(spec, MobilitySpec):
        return spec
    text = (spec or "").strip()
    if text.lower() in ("", "none", "static"):
        return MobilitySpec()
    m = re.fullmatch(r"waypoint:([0-9]+(?:\.[0-9]*)?(?:[eE][-+]?[0-9]+)?)", text, re.IGNORECASE)
    if not m:
        raise InvalidParameterError(f"mobility {text!r}: use waypoint:V (speed per round)")
    return MobilitySpec(float(m.group(1)))


class Waypoint:
    """Random-waypoint positions of ``n`` robots, one :meth:`step` per round.

    Examples
    --------
    >>> w = Waypoint(np.zeros((2, 2)), speed=0.01, rng=np.random.default_rng(0))
    >>> w.step(); bool(np.allclose(np.linalg.norm(w.positions, axis=1), 0.01))
    True
    """

    def __init__(
        self, positions: NDArray[np.float64], *, speed: float, rng: np.random.Generator
    ) -> None:
        # stored by coordinate (x row, y row): the step works on contiguous coordinates
        self._xy = np.array(np.asarray(positions, dtype=float).T, order="C", copy=True)
        self.speed = float(speed)
        self.rng = rng
        self._target = np.ascontiguousarray(rng.random(self._xy.T.shape).T)

    @property
    def positions(self) -> NDArray[np.float64]:
        """``(n, 2)`` current positions (a view: it changes as the robots move)."""
        return self._xy.T

    @property
    def target(self) -> NDArray[np.float64]:
        """``(n, 2)`` current waypoints (a view)."""
        return self._target.T

    def step(self) -> None:
        """Move every robot one round's distance towards its waypoint (new waypoint on arrival)."""
        x, y = self._xy
        tx, ty = self._target
        dx, dy = tx - x, ty - y
        dist = np.sqrt(dx * dx + dy * dy)
        arrive = dist <= self.speed
        # every robot's step computed (the arriving ones' discarded): per robot the same
        # arithmetic as moving only the others, without masked copies
        with np.errstate(divide="ignore", invalid="ignore"):
            f = self.speed / dist
        np.copyto(x, np.where(arrive, tx, x + dx * f))
        np.copyto(y, np.where(arrive, ty, y + dy * f))
        k = int(np.count_nonzero(arrive))
        if k:
            new = self.rng.random((k, 2))  # row-major: robot by robot, x then y
            tx[arrive] = new[:, 0]
            ty[arrive] = new[:, 1]

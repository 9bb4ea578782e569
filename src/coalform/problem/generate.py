"""The paper's random *achievable missions*, with exactly the minimum number of robots.

Procedure (``generate``), with one ``numpy.random.Generator`` made from the seed
(``numpy.random.default_rng(seed)``, PCG64) and drawn from in exactly this order:

1. Arguments: ``n >= 1`` robots, ``0 < P <= 100``, ``S >= 1``, ``1 <= k <= S``, ``seed >= 0``;
   ``m = floor(n * P / 100)`` tasks (exact decimal arithmetic), an error if ``m < 1``.
2. Services: every robot draws ``k`` distinct service types out of ``S`` uniformly at random
   (the ``k`` smallest of ``S`` uniform keys per robot: ``rng.random((n, S))``).
3. Planted service: every robot performs one of its ``k`` services, uniformly
   (``rng.integers(0, k, n)``).
4. Planted task: a uniform random permutation of the robots (``rng.permutation(n)``); its first
   ``m`` robots go to tasks ``0..m-1`` (so every task has at least one robot), every other robot
   to a uniform random task (``rng.integers(0, m, n - m)``).
5. Requirements: ``n_{j,s}`` = number of planted robots at task ``j`` performing ``s``.
6. Utilities: uniform integers in ``[1, 50]`` (``rng.integers(1, 51, m)``).

The planted allocation uses every robot exactly once, so the mission is achievable and needs all
``n`` robots: every complete solution uses every robot. The planted allocation is discarded: an
algorithm sees only the problem.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from coalform.errors import InvalidParameterError
from coalform.problem.model import MAX_SERVICE_TYPES, Problem

__all__ = ["UTILITY_RANGE", "GeneratorParams", "generate"]

UTILITY_RANGE = (1, 50)
"""Inclusive range of task utilities (the paper's experimental design)."""


@dataclass(frozen=True, slots=True)
class GeneratorParams:
    """The generator's arguments, as stored in problem files under ``"generator"``."""

    robots: int
    percent_tasks: float
    service_types: int
    services_per_robot: int
    seed: int

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> InvalidParameterError:
            return InvalidParameterError(f"generator: {name}: {why}")

        for name in ("robots", "service_types", "services_per_robot", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise bad(name, f"must be an integer, got {value!r}")
        if self.robots < 1:
            raise bad("robots", f"must be >= 1, got {self.robots}")
        if not 1 <= self.service_types <= MAX_SERVICE_TYPES:
            raise bad(
                "service_types", f"must be in 1..{MAX_SERVICE_TYPES}, got {self.service_types}"
            )
        if not 1 <= self.services_per_robot <= self.service_types:
            raise bad(
                "services_per_robot",
                f"must be in 1..service_types={self.service_types}, got {self.services_per_robot}",
            )
        if self.seed < 0:
            raise bad("seed", f"must be >= 0, got {self.seed}")
        p = self.percent_tasks
        if isinstance(p, bool) or not isinstance(p, int | float | np.integer | np.floating):
            raise bad("percent_tasks", f"must be a number, got {p!r}")
        if not 0 < float(p) <= 100:
            raise bad("percent_tasks", f"must be in (0, 100], got {self.percent_tasks}")
        if self.n_tasks < 1:
            raise bad(
                "percent_tasks",
                f"floor({self.robots} * {self.percent_tasks} / 100) = 0 tasks; "
                "at least 1 is needed",
            )

    @property
    def n_tasks(self) -> int:
        """``m = floor(n * P / 100)``, computed exactly for integral and decimal ``P``."""
        from fractions import Fraction

        return int(Fraction(self.robots) * Fraction(str(self.percent_tasks)) // 100)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (percent tasks as an int when integral)."""
        d = asdict(self)
        p = float(self.percent_tasks)
        d["percent_tasks"] = int(p) if p.is_integer() else p
        return d


def generate(
    robots: int,
    percent_tasks: float,
    service_types: int,
    services_per_robot: int,
    seed: int,
) -> Problem:
    """Generate a random achievable mission (see the module docstring for the exact procedure).

    Parameters
    ----------
    robots
        ``n``, the collective size.
    percent_tasks
        ``P``: the number of tasks is ``floor(n * P / 100)``.
    service_types
        ``S``, the number of service types.
    services_per_robot
        ``k``, services per robot; the collective is homogeneous iff ``k == S``.
    seed
        The only source of randomness; the same arguments give the same problem.

    Examples
    --------
    >>> p = generate(100, 10, 5, 2, seed=7)
    >>> p.n_robots, p.n_tasks, int(p.requirements.sum())
    (100, 10, 100)
    >>> generate(100, 10, 5, 2, seed=7).fingerprint() == p.fingerprint()
    True
    """
    params = GeneratorParams(robots, percent_tasks, service_types, services_per_robot, seed)
    n, S, k, m = robots, service_types, services_per_robot, params.n_tasks
    rng = np.random.default_rng(seed)
    keys = rng.random((n, S))
    services = np.argsort(keys, axis=1, kind="stable")[:, :k]
    capability = np.zeros((n, S), dtype=bool)
    np.put_along_axis(capability, services, True, axis=1)
    planted_service = np.take_along_axis(services, rng.integers(0, k, n)[:, None], axis=1)[:, 0]
    order = rng.permutation(n)
    planted_task = np.empty(n, dtype=np.int64)
    planted_task[order[:m]] = np.arange(m)
    planted_task[order[m:]] = rng.integers(0, m, n - m)
    requirements = np.zeros((m, S), dtype=np.int64)
    np.add.at(requirements, (planted_task, planted_service), 1)
    lo, hi = UTILITY_RANGE
    utilities = rng.integers(lo, hi + 1, m)
    return Problem.from_arrays(capability, requirements, utilities, generator=params.to_dict())

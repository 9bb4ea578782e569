"""The paper's random *achievable missions*, with exactly the minimum number of robots.

Procedure (``generate``), with one ``numpy.random.Generator`` made from the seed
(``numpy.random.default_rng(seed)``, PCG64) and drawn from in exactly this order:

1. Arguments: ``n >= 1`` robots, ``0 < P <= 100``, ``1 <= S <= 1000``, ``1 <= k <= S``,
   ``seed >= 0``; ``m = floor(n * P / 100)`` tasks, computed exactly on the decimal that ``P``
   prints as (``12.5`` is 12.5, not a binary float); an error if ``m < 1``.
2. Services: ``rng.random((n, S))`` gives every robot ``S`` uniform keys; its services are the
   service types of its ``k`` smallest keys (ties, which have probability 0, by index), listed
   in increasing key order: ``k`` distinct services, uniformly at random.
3. Planted service: ``rng.integers(0, k, n)`` picks, for every robot, the position of the
   service it performs in that list: one of its ``k`` services, uniformly.
4. Planted task: ``rng.permutation(n)`` orders the robots; the first ``m`` of them go to tasks
   ``0..m-1`` in turn (so every task has at least one robot), every other robot to a uniform
   random task, ``rng.integers(0, m, n - m)``, in permutation order.
5. Requirements: ``n_{j,s}`` = the number of planted robots at task ``j`` performing ``s``.
6. Utilities: ``rng.integers(1, 51, m)``, uniform integers in ``[1, 50]``.

Robots get ids ``0..n-1`` and tasks ``0..m-1``; the arguments are kept as the problem's
``generator``. The planted allocation uses every robot exactly once, for one of its services, so
the mission is achievable and needs all ``n`` robots (``sum n_{j,s} = n``: every complete
solution uses every robot). The planted allocation is then discarded: an algorithm sees only
the problem.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.errors import InvalidParameterError
from coalform.problem.model import MAX_SERVICE_TYPES, Problem

__all__ = [
    "UTILITY_RANGE",
    "GeneratorParams",
    "check_memory",
    "generate",
    "memory_needed",
    "plant_tasks",
]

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
    check_memory(params)
    rng = np.random.default_rng(seed)
    # Step 2 in blocks of rows: rng.random fills C order, so consecutive blocks draw exactly
    # the keys of one (n, S) draw, without holding n * S keys and their argsort at once.
    small = np.int16 if S <= np.iinfo(np.int16).max else np.int64
    services = np.empty((n, k), dtype=small)
    block = max(1, _BLOCK_KEYS // S)
    for lo in range(0, n, block):
        keys = rng.random((min(block, n - lo), S))
        services[lo : lo + len(keys)] = np.argsort(keys, axis=1, kind="stable")[:, :k]
    capability = np.zeros((n, S), dtype=bool)
    np.put_along_axis(capability, services, True, axis=1)
    requirements, utilities = plant_tasks(services, S, m, rng)
    del services
    return Problem.from_arrays(capability, requirements, utilities, generator=params.to_dict())


def plant_tasks(
    services: NDArray[np.integer[Any]], service_types: int, tasks: int, rng: np.random.Generator
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Steps 3 to 6 of the procedure: ``tasks`` tasks planted on the robots ``services`` lists.

    ``services[i]`` lists robot ``i``'s ``k`` services (any order: the planted one is drawn
    uniformly among them). Every robot is planted at one task (each task gets at least one), so
    the requirements sum to the number of robots. Returns ``(requirements, utilities)``, of
    shapes ``(tasks, service_types)`` and ``(tasks,)``. :func:`generate` calls it on the robots
    it draws; :func:`coalform.dynamics.generate_timeline` on the collective of a mission, to draw
    the tasks that arrive from the same distribution.

    Examples
    --------
    >>> req, util = plant_tasks(np.array([[0, 1], [1, 2], [2, 0]]), 3, 2, np.random.default_rng(0))
    >>> req.shape, int(req.sum()), bool(((util >= 1) & (util <= 50)).all())
    ((2, 3), 3, True)
    """
    n, k = services.shape
    m, S = tasks, service_types
    if not 1 <= m <= n:
        raise InvalidParameterError(f"plant_tasks: tasks must be in 1..{n} (robots), got {m}")
    picks = rng.integers(0, k, n).reshape(n, 1)
    planted_service = np.take_along_axis(services, picks, axis=1)[:, 0]
    order = rng.permutation(n)
    planted_task = np.empty(n, dtype=np.int64)
    planted_task[order[:m]] = np.arange(m)
    planted_task[order[m:]] = rng.integers(0, m, n - m)
    del order
    requirements = np.bincount(
        planted_task * S + planted_service.astype(np.int64), minlength=m * S
    ).reshape(m, S)
    lo, hi = UTILITY_RANGE
    utilities = rng.integers(lo, hi + 1, m)
    return requirements.astype(np.int64), utilities.astype(np.int64)


_BLOCK_KEYS = 1 << 22
"""Random keys drawn per block in step 2 (32 MiB of doubles)."""


def memory_needed(params: GeneratorParams) -> int:
    """Bytes ``generate`` and writing its JSON need at their peak, estimated from the sizes.

    Per robot: the capability row (``S`` bytes), the planted services (``2k``), the planted
    task, permutation and id columns (8 each), the JSON line and its Python string (~3 times the
    line, ~``20 + 3k`` characters); per task: the requirement row (``8S``, twice while checked)
    and its line; plus the key block.
    """
    n, S, k, m = params.robots, params.service_types, params.services_per_robot, params.n_tasks
    line = 24 + 3 * k + len(str(n))
    per_robot = S + 2 * k + 8 * 4 + 3 * line + 64
    per_task = 16 * S + 8 * 3 + 3 * (40 + 8 * min(S, k * max(1, n // m))) + 64
    return n * per_robot + m * per_task + 3 * 8 * _BLOCK_KEYS


def check_memory(params: GeneratorParams, available: int | None = None) -> None:
    """Refuse, with :class:`InvalidParameterError`, a problem that would not fit in memory.

    ``available`` defaults to what the machine has available now (``psutil``).

    Examples
    --------
    >>> check_memory(GeneratorParams(10**9, 10, 10, 5, 0), available=16 * 2**30)
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: generator: robots: 1000000000 robots need about ...
    """
    if available is None:
        import psutil

        available = int(psutil.virtual_memory().available)
    need = memory_needed(params)
    if need > available:
        raise InvalidParameterError(
            f"generator: robots: {params.robots} robots need about {need / 2**30:.1f} GiB of "
            f"memory, {available / 2**30:.1f} GiB available"
        )

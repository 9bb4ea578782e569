"""The timeline generator: Poisson task arrivals with exponential lifetimes, robot failures at a
constant rate and rejoins after a fixed time, drawn from one explicit generator.

Procedure (:func:`generate_timeline`), drawing from ``rng`` in exactly this order:

1. the lifetime of every task present at the start, ``rng.exponential(L, m)`` (the process is
   memoryless, so a task present at time 0 leaves like one that has just arrived);
2. the arrival times: exponential gaps of mean ``1/λ``, drawn in blocks of 64, until the
   horizon ``H`` is passed;
3. the arriving tasks' lifetimes, ``rng.exponential(L, a)``;
4. the arriving tasks: batches of :func:`coalform.problem.generate.plant_tasks` on the
   mission's collective with the mission's task count ``m`` (the paper's distribution: a task
   is what the planted allocation of the problem generator gives one of ``m`` tasks), used in
   order; ids follow the largest task id of the problem;
5. per robot, in order of position: failure times at rate ``F`` (exponential gaps) and each
   rejoin ``T`` seconds after its failure, the next failure drawn from the rejoin on.

Events past the horizon are not kept. Events are sorted by time (ties: the order of the steps
above). Same problem, same arguments, same seed: the same timeline, byte for byte.
"""

from __future__ import annotations

import math

import numpy as np

from coalform.dynamics.timeline import Event, Timeline
from coalform.errors import InvalidParameterError
from coalform.problem.generate import plant_tasks
from coalform.problem.model import Problem, Robot, Task

__all__ = ["generate_timeline"]

_BLOCK = 64


def _check(name: str, value: float, *, zero: bool, inf: bool) -> float:
    value = float(value)
    if math.isnan(value) or value < 0 or (value == 0 and not zero):
        raise InvalidParameterError(f"{name}: must be {'>= 0' if zero else '> 0'}, got {value}")
    if math.isinf(value) and not inf:
        raise InvalidParameterError(f"{name}: must be finite, got {value}")
    return value


def generate_timeline(
    problem: Problem,
    *,
    arrival_rate: float,
    lifetime: float,
    fail_rate: float = 0.0,
    rejoin_after: float = math.inf,
    horizon: float,
    rng: np.random.Generator,
) -> Timeline:
    """Draw a mission timeline for ``problem`` (see the module docstring for the procedure).

    Parameters
    ----------
    problem
        The mission at time 0 (its robots and tasks are present).
    arrival_rate
        ``λ``: tasks arriving per second (Poisson), ``>= 0``.
    lifetime
        ``L``: mean seconds a task stays (exponential), ``> 0``; ``inf``: tasks never leave.
    fail_rate
        ``F``: failures per robot per second, ``>= 0``.
    rejoin_after
        ``T``: seconds from a robot's failure to its rejoining, ``> 0``; ``inf``: never.
    horizon
        ``H``: the mission's length in seconds, ``> 0``, finite.
    rng
        The only source of randomness.

    Examples
    --------
    >>> from coalform.problem import generate
    >>> p = generate(100, 10, 5, 2, seed=0)
    >>> t = generate_timeline(p, arrival_rate=0.5, lifetime=20, horizon=30,
    ...                       rng=np.random.default_rng(1))
    >>> t.horizon, all(a.time <= b.time for a, b in zip(t.events, t.events[1:]))
    (30.0, True)
    """
    lam = _check("arrival_rate", arrival_rate, zero=True, inf=False)
    life = _check("lifetime", lifetime, zero=False, inf=True)
    fail = _check("fail_rate", fail_rate, zero=True, inf=False)
    rejoin = _check("rejoin_after", rejoin_after, zero=False, inf=True)
    H = _check("horizon", horizon, zero=False, inf=False)
    keyed: list[tuple[float, int, Event]] = []  # (time, order of drawing, event)

    def add(time: float, event: Event) -> None:
        if time <= H:
            keyed.append((time, len(keyed), event))

    m0 = problem.n_tasks
    start_life = rng.exponential(life, m0) if math.isfinite(life) else np.full(m0, np.inf)
    for j, tid in enumerate(problem.task_ids.tolist()):
        add(float(start_life[j]), Event(float(start_life[j]), "task-leave", int(tid)))
    arrivals: list[float] = []
    if lam > 0:
        t = 0.0
        while t <= H:
            for gap in rng.exponential(1.0 / lam, _BLOCK).tolist():
                t += gap
                if t > H:
                    break
                arrivals.append(t)
    a = len(arrivals)
    lives = rng.exponential(life, a) if math.isfinite(life) else np.full(a, np.inf)
    cap = np.asarray(problem.capability)
    services = np.sort(np.argsort(~cap, axis=1, kind="stable")[:, : int(cap.sum(1).min())], axis=1)
    # robots offer k services each in generated problems; with unequal k the planted service
    # is drawn among each robot's first min-k services (documented in docs/guide/missions.md)
    S = problem.service_types
    next_id = int(problem.task_ids.max()) + 1 if m0 else 0
    drawn: list[Task] = []
    while len(drawn) < a:
        req, util = plant_tasks(services, S, max(1, m0), rng)
        for row, u in zip(req, util.tolist(), strict=True):
            reqs = {int(s): int(c) for s, c in enumerate(row.tolist()) if c}
            drawn.append(Task(next_id + len(drawn), int(u), reqs))
            if len(drawn) == a:
                break
    for k, (time, task) in enumerate(zip(arrivals, drawn, strict=True)):
        add(time, Event(time, "task-arrive", task.id, task=task))
        leave = time + float(lives[k])
        add(leave, Event(leave, "task-leave", task.id))
    if fail > 0:
        for i, rid in enumerate(problem.robot_ids.tolist()):
            robot = Robot(int(rid), frozenset(np.flatnonzero(cap[i]).tolist()))
            t = 0.0
            while True:
                t += float(rng.exponential(1.0 / fail))
                if t > H:
                    break
                add(t, Event(t, "robot-fail", robot.id))
                t += rejoin
                if t > H:
                    break
                add(t, Event(t, "robot-join", robot.id, robot=robot))
    keyed.sort(key=lambda x: (x[0], x[1]))
    return Timeline(H, tuple(e for _, _, e in keyed))

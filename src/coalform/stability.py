"""Nash stability of a partition of robots into task coalitions, checked independently.

Written from the definitions, sharing no code with any algorithm (in particular not with
GRAPE): a partition is *Nash stable* under a reward rule and a join rule when no robot strictly
gains (beyond a tolerance) by moving alone to another coalition it is allowed to join, or to
the void coalition (worth 0).

Reward rules, for a robot in a coalition of ``c`` robots (itself counted) on a task of utility
``u`` that needs ``n`` robots:

* ``equal-share``: ``(u / n) * e^(1 - c / n)`` (the paper's eq. 1);
* ``marginal``: ``P(c) - P(c - 1)`` with the coalition's peaked reward ``P(c) = u (c/n) e^(1-c/n)``.

Join rules: ``any`` (every coalition may be joined) or ``open`` (only coalitions with fewer
than ``n`` members before the robot joins; the void is always allowed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from coalform.problem.model import Problem

__all__ = ["Deviation", "is_nash_stable", "member_reward", "nash_deviations"]

Reward = Literal["equal-share", "marginal"]
Join = Literal["any", "open"]


def member_reward(utility: float, needed: int, members: int, rule: Reward) -> float:
    """The reward of one member of a coalition of ``members`` robots (itself counted).

    Examples
    --------
    >>> member_reward(10, 2, 2, "equal-share")
    5.0
    >>> round(member_reward(10, 2, 1, "marginal"), 4)
    8.2436
    """
    if members < 1:
        raise ValueError("a member's coalition has at least one robot")

    def peaked(c: int) -> float:
        return utility * (c / needed) * math.exp(1.0 - c / needed)

    if rule == "equal-share":
        return utility / needed * math.exp(1.0 - members / needed)
    if rule == "marginal":
        return peaked(members) - peaked(members - 1)
    raise ValueError(f"unknown reward rule {rule!r}")


@dataclass(frozen=True, slots=True)
class Deviation:
    """A profitable unilateral move: robot position, from task, to task (-1 = void), gain."""

    robot: int
    from_task: int
    to_task: int
    gain: float


def nash_deviations(
    problem: Problem,
    tasks: ArrayLike,
    *,
    reward: Reward = "equal-share",
    join: Join = "any",
    tolerance: float = 1e-9,
) -> list[Deviation]:
    """Every robot's best strictly profitable move (empty when the partition is Nash stable).

    ``tasks[i]`` is robot ``i``'s task position or ``-1`` (void). A move counts when its gain
    exceeds ``tolerance * max(1, |current reward|)``.

    Examples
    --------
    >>> from coalform.problem import Problem
    >>> p = Problem.from_arrays(np.ones((3, 1), bool), np.array([[2], [1]]), [10, 10])
    >>> nash_deviations(p, [0, 0, 1])
    []
    >>> [d.to_task for d in nash_deviations(p, [0, 0, 0])]
    [1, 1, 1]
    """
    if problem.service_types != 1:
        raise ValueError("Nash stability of anonymous coalitions needs one service type")
    assignment = [int(t) for t in np.asarray(tasks).reshape(-1)]
    if len(assignment) != problem.n_robots:
        raise ValueError(f"{len(assignment)} entries for {problem.n_robots} robots")
    sizes = [int(x) for x in problem.task_sizes]
    utils = [float(x) for x in problem.utilities]
    m = problem.n_tasks
    members = [0] * m
    for t in assignment:
        if t != -1:
            if not 0 <= t < m:
                raise ValueError(f"task position {t} out of range")
            members[t] += 1
    found: list[Deviation] = []
    for i, here in enumerate(assignment):
        current = (
            0.0 if here == -1 else member_reward(utils[here], sizes[here], members[here], reward)
        )
        best_gain, best_to = 0.0, None
        options = [-1, *range(m)]
        for there in options:
            if there == here:
                continue
            if there == -1:
                value = 0.0
            else:
                if join == "open" and members[there] >= sizes[there]:
                    continue
                value = member_reward(utils[there], sizes[there], members[there] + 1, reward)
            gain = value - current
            if gain > tolerance * max(1.0, abs(current)) and gain > best_gain:
                best_gain, best_to = gain, there
        if best_to is not None:
            found.append(Deviation(i, here, best_to, best_gain))
    return found


def is_nash_stable(
    problem: Problem,
    tasks: ArrayLike,
    *,
    reward: Reward = "equal-share",
    join: Join = "any",
    tolerance: float = 1e-9,
) -> bool:
    """True when no robot strictly gains by moving alone (see :func:`nash_deviations`).

    Examples
    --------
    >>> from coalform.problem import Problem
    >>> p = Problem.from_arrays(np.ones((2, 1), bool), np.array([[1], [1]]), [5, 9])
    >>> is_nash_stable(p, [1, 0]), is_nash_stable(p, [1, 1])
    (True, False)
    """
    return not nash_deviations(problem, tasks, reward=reward, join=join, tolerance=tolerance)

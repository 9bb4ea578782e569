"""The warm start's plan answered by the knapsack relaxation equals the plan of the integer
program (``churn_plan(..., relaxation=False)``): the same utility and the same moves, and
orders that leave every service holding exactly its demand."""

from __future__ import annotations

import collections

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import coalform.algorithms.service_flow.plan as plan_mod
from coalform.algorithms.service_flow.plan import Census, Plan, churn_plan
from coalform.problem import generate
from coalform.problem.model import Problem


def _census(p: Problem, rng: np.random.Generator, standing: float) -> Census:
    """Robots standing at random pairs (some at a service they do not offer, some pairs
    crowded), the others idle, each held by the service of its pair or one it offers."""
    n = p.n_robots
    jj, ss = np.nonzero(p.requirements)
    on = rng.random(n) < standing
    pick = rng.integers(0, len(jj), n)
    task = np.where(on, jj[pick], -1)
    holder = np.where(on, ss[pick], np.argmax(p.capability, axis=1))
    mine = on & (rng.random(n) < 0.8)  # most stand at a service they offer
    offered = np.argmax(p.capability & p.requirements[task], axis=1)
    holder = np.where(mine & p.requirements[task, offered].astype(bool), offered, holder)
    types, type_of, _ = p.robot_types
    groups, count = np.unique(np.stack([holder, type_of, task], axis=1), axis=0, return_counts=True)
    return Census(types, groups[:, 1], groups[:, 0], groups[:, 2], count.astype(np.int64))


def _held(c: Census, plan: Plan, S: int) -> np.ndarray:
    """Robots each service holds once the plan's orders are carried out (the robots no
    order names stay with their holder), after checking that every robot offers its service."""
    held = np.bincount(c.holder, weights=c.count, minlength=S)
    ordered = np.bincount(plan.group, weights=plan.count, minlength=len(c.count))
    assert (ordered <= c.count).all()
    np.subtract.at(held, c.holder[plan.group], plan.count)
    to = plan.to >= 0
    np.add.at(held, plan.to[to], plan.count[to])
    assert c.types[c.type[plan.group[to]], plan.to[to]].all()
    return held.astype(np.int64)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(4, 40),
    shape=st.sampled_from([(2, 1), (3, 2), (4, 2), (5, 3)]),
    standing=st.floats(0.0, 1.0),
    short=st.floats(0.0, 0.6),
)
def test_the_relaxation_answers_as_the_integer_program(
    seed: int, n: int, shape: tuple[int, int], standing: float, short: float
) -> None:
    rng = np.random.default_rng(seed)
    S, k = shape
    p = generate(n, 40, S, k, seed=seed % 1009)
    keep_robot = rng.random(p.n_robots) >= short  # fewer robots than the tasks need, often
    if not keep_robot.any():
        return
    p = Problem.from_arrays(p.capability[keep_robot], p.requirements, p.utilities)
    c = _census(p, rng, standing)
    req, util = p.requirements, p.utilities.astype(float)
    fast = churn_plan(c, req, util, time_limit=None)
    slow = churn_plan(c, req, util, time_limit=None, relaxation=False)
    assert fast is not None and slow is not None and fast.solved and slow.solved
    assert util[fast.keep].sum() == util[slow.keep].sum()
    assert fast.moves == slow.moves
    for plan in (fast, slow):
        assert (_held(c, plan, S) == req[plan.keep].sum(axis=0)).all()
        assert (plan.count > 0).all()


def test_every_path_of_the_relaxation_is_taken(monkeypatch: pytest.MonkeyPatch) -> None:
    """Small missions over every path: the plan proven at its bound (a tuple), the listing of
    the selections below the chosen one's moves (a ``_Listing``), and the integer program
    where neither answers (``None``); each agrees with the integer program."""
    rng = np.random.default_rng(7)
    paths: collections.Counter[str] = collections.Counter()
    real = plan_mod._relaxed_plan

    def counted(*args):  # type: ignore[no-untyped-def]
        found = real(*args)
        paths[type(found).__name__] += 1
        return found

    monkeypatch.setattr(plan_mod, "_relaxed_plan", counted)
    for _ in range(300):
        p = generate(int(rng.integers(6, 30)), 60, 3, 2, seed=int(rng.integers(1000)))
        keep_robot = rng.random(p.n_robots) >= 0.4
        p = Problem.from_arrays(p.capability[keep_robot], p.requirements, p.utilities)
        c = _census(p, rng, float(rng.random()))
        util = p.utilities.astype(float)
        fast = churn_plan(c, p.requirements, util, time_limit=None)
        slow = churn_plan(c, p.requirements, util, time_limit=None, relaxation=False)
        assert fast is not None and slow is not None
        assert (util[fast.keep].sum(), fast.moves) == (util[slow.keep].sum(), slow.moves)
        if min(paths["tuple"], paths["_Listing"], paths["NoneType"]) >= 3:
            break
    assert min(paths["tuple"], paths["_Listing"], paths["NoneType"]) >= 3, paths

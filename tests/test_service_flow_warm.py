"""service-flow's warm start moves the fewest robots: its leader's plan against the runner's
independent minimum churn (``coalform.dynamics.churn.min_churn``), on the plan alone and on
whole missions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from coalform.algorithms.service_flow.plan import Census, churn_plan
from coalform.dynamics import generate_timeline, run_mission
from coalform.dynamics.churn import min_churn
from coalform.optimum import optimal
from coalform.problem import generate
from coalform.problem.model import Problem


def _standing(p: Problem, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A standing assignment: some tasks exactly staffed, some of them with a robot gone."""
    n, (m, S) = p.n_robots, p.requirements.shape
    task = np.full(n, -1, dtype=np.int64)
    service = np.full(n, -1, dtype=np.int64)
    free = list(rng.permutation(n))
    for j in rng.permutation(m):
        slots = [s for s in range(S) for _ in range(int(p.requirements[j, s]))]
        picks = []
        for s in slots:
            who = next((r for r in free if p.capability[r, s] and r not in picks), None)
            if who is None:
                break
            picks.append(who)
        if len(picks) < len(slots) or rng.random() < 0.3:
            continue
        for r, s in zip(picks, slots, strict=True):
            free.remove(r)
            if rng.random() < 0.9:  # else the robot is gone from its task: it idles
                task[r], service[r] = j, s
    return task, service


def _census(p: Problem, task: np.ndarray, service: np.ndarray) -> Census:
    types, type_of, _ = p.robot_types
    holder = np.where(task >= 0, service, 0)  # an idle robot is held by some service it offers
    idle = task < 0
    holder[idle] = np.argmax(p.capability[idle], axis=1)
    key = np.stack([holder, type_of, task], axis=1)
    groups, count = np.unique(key, axis=0, return_counts=True)
    return Census(types, groups[:, 1], groups[:, 0], groups[:, 2], count.astype(np.int64))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), pct=st.sampled_from([20, 40, 60]))
def test_the_plan_staffs_the_optimum_with_the_minimum_churn(seed: int, pct: int) -> None:
    rng = np.random.default_rng(seed)
    p = generate(30, pct, 4, 2, seed=seed % 991)
    drop = rng.random(p.n_robots) < 0.3  # fewer robots than the tasks need: a selection
    p = Problem.from_arrays(p.capability[~drop], p.requirements, p.utilities)
    task, service = _standing(p, rng)
    opt = optimal(p, cache=False).utility
    plan = churn_plan(
        _census(p, task, service), p.requirements, p.utilities.astype(float), time_limit=None
    )
    assert plan is not None and plan.solved
    assert int(p.utilities[plan.keep].sum()) == opt
    assert plan.moves == min_churn(p, task, service, opt)
    assert (plan.count > 0).all()


@pytest.mark.timeout(120)
@settings(max_examples=4, deadline=None)
@example(seed=2, rate=1.0, fail=0.02)  # 14 of its 30 re-formations run the leader's plan
@given(
    seed=st.integers(0, 2**32 - 1),
    rate=st.floats(0.3, 1.5),
    fail=st.floats(0.0, 0.03),
)
def test_warm_moves_the_fewest_robots_at_every_event(seed: int, rate: float, fail: float) -> None:
    p = generate(40, 20, 4, 2, seed=seed % 997)
    t = generate_timeline(
        p, arrival_rate=rate, lifetime=6, fail_rate=fail, rejoin_after=2, horizon=10,
        rng=np.random.default_rng(seed),
    )  # fmt: skip
    r = run_mission(p, t, "service-flow", strategy="warm", seed=seed % 1000)
    assert r.all_valid
    ran = [e for e in r.events if "rounds" in e]
    assert all(e["strategy_used"] == "warm" for e in ran)
    assert all(e["utility"] == e["optimum"] for e in ran)
    assert [e["churn"] for e in ran] == [e["min_churn"] for e in ran]

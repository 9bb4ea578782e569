"""The runner's exact shortcuts (coalform.dynamics.exact): wherever the knapsack relaxation
answers, it equals the integer programs and brute force; the runner's figures are unchanged."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coalform.allocation import check
from coalform.dynamics import min_churn
from coalform.dynamics.exact import knapsack, relaxed_min_churn, relaxed_optimum, selection
from coalform.optimum import optimal
from coalform.problem import generate
from coalform.problem.model import Problem


def _mission(rng: np.random.Generator, n: int, m: int, S: int, k: int) -> Problem:
    """Robots offering ``k`` of ``S`` services (or any, ``k = 0``), tasks of 1-3 slots per
    service on 1-2 services: over-full or not, with binding service constraints or not."""
    if k:
        cap = np.zeros((n, S), bool)
        for i in range(n):
            cap[i, rng.choice(S, k, replace=False)] = True
    else:
        cap = rng.random((n, S)) < 0.5
        cap[np.arange(n), rng.integers(0, S, n)] = True
    req = np.zeros((m, S), np.int64)
    for j in range(m):
        req[j, rng.choice(S, int(rng.integers(1, min(S, 2) + 1)), replace=False)] = rng.integers(
            1, 4
        )
    return Problem.from_arrays(cap, req, rng.integers(1, 12, m))


def _standing(rng: np.random.Generator, p: Problem, staffed: float) -> tuple[np.ndarray, ...]:
    """A standing assignment: an optimal allocation, perturbed (robots idled, moved, placed on
    a service they do not offer)."""
    alloc = optimal(p).allocation
    task, service = alloc.task.copy(), alloc.service.copy()
    for i in range(p.n_robots):
        r = rng.random()
        if r > staffed:
            task[i] = service[i] = -1
        elif r > staffed * 0.8:
            task[i] = rng.integers(0, p.n_tasks)
            service[i] = rng.integers(0, p.service_types)
    return task, service


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 30),
    m=st.integers(1, 9),
    shape=st.sampled_from([(1, 1), (2, 1), (3, 1), (3, 2), (4, 2), (6, 3), (3, 0)]),
    staffed=st.floats(0.0, 1.0),
)
def test_relaxation_equals_the_integer_programs(
    seed: int, n: int, m: int, shape: tuple[int, int], staffed: float
) -> None:
    rng = np.random.default_rng(seed)
    p = _mission(rng, n, m, *shape)
    exact = optimal(p, cache=False)
    fast = relaxed_optimum(p)
    if fast is not None:
        value, alloc = fast
        assert value == exact.utility
        checked = check(p, alloc)
        assert checked.feasible and checked.utility == value
    task, service = _standing(rng, p, staffed)
    plain = min_churn(p, task, service, exact.utility)
    for upper in (None, plain, plain + 3):
        got = relaxed_min_churn(p, task, service, exact.utility, upper=upper)
        assert got is None or got == plain


def _brute_min_churn(p: Problem, task: np.ndarray, service: np.ndarray) -> tuple[int, int]:
    """(optimum, minimum churn) over every exact staffing, robot by robot."""
    options = [
        [(-1, -1)] + [(j, s) for j in range(p.n_tasks) for s in np.flatnonzero(p.capability[i])]
        for i in range(p.n_robots)
    ]
    best: tuple[int, int] = (-1, 0)
    for choice in itertools.product(*options):
        got = np.zeros_like(p.requirements)
        for j, s in choice:
            if j >= 0:
                got[j, s] += 1
        staffed = (got == p.requirements).all(axis=1)
        if not ((got == 0).all(axis=1) | staffed).all():
            continue
        u = int(p.utilities[staffed].sum())
        moved = sum(
            (j, s) != (int(task[i]), int(service[i])) and not (j < 0 and task[i] < 0)
            for i, (j, s) in enumerate(choice)
        )
        if u > best[0] or (u == best[0] and moved < best[1]):
            best = (u, moved)
    return best


@pytest.mark.parametrize("seed", range(12))
def test_relaxation_equals_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = _mission(rng, int(rng.integers(2, 6)), int(rng.integers(1, 4)), 2, 0)
    task, service = _standing(rng, p, 0.8)
    opt, least = _brute_min_churn(p, task, service)
    fast = relaxed_optimum(p)
    assert fast is None or fast[0] == opt
    got = relaxed_min_churn(p, task, service, opt)
    assert got is None or got == least


def test_relaxation_answers_on_over_full_missions_like_the_benchmark() -> None:
    """Robots offering half the services: the total is the binding constraint, and the
    relaxation answers (the runner's fast path is the one exercised)."""
    p = generate(200, 10, 10, 5, seed=3)
    extra = generate(200, 3, 10, 5, seed=4)  # 6 more tasks: more demand than robots
    q = Problem.from_arrays(
        p.capability,
        np.vstack([p.requirements, extra.requirements]),
        np.concatenate([p.utilities, extra.utilities]),
    )
    exact = optimal(q, cache=False)
    assert exact.method == "milp" and exact.utility < int(q.utilities.sum())
    fast = relaxed_optimum(q)
    assert fast is not None and fast[0] == exact.utility
    rng = np.random.default_rng(0)
    task, service = _standing(rng, q, 0.9)
    plain = min_churn(q, task, service, exact.utility)
    assert relaxed_min_churn(q, task, service, exact.utility) == plain


@given(
    w=st.lists(st.integers(0, 6), min_size=0, max_size=7),
    seed=st.integers(0, 2**16),
    capacity=st.integers(0, 15),
)
def test_knapsack_is_exact_by_weight(w: list[int], seed: int, capacity: int) -> None:
    values = np.random.default_rng(seed).integers(-3, 20, len(w))
    weights = np.asarray(w, dtype=np.int64)
    best, take = knapsack(weights, values, capacity)
    for c in range(capacity + 1):
        subsets = [
            int(values[list(s)].sum())
            for r in range(len(w) + 1)
            for s in itertools.combinations(range(len(w)), r)
            if int(weights[list(s)].sum()) == c
        ]
        if not subsets:
            assert best[c] < -(2**60)
            continue
        assert best[c] == max(subsets)
        chosen = selection(take, weights, c)
        assert int(weights[chosen].sum()) == c and int(values[chosen].sum()) == best[c]


_SHAPES = [(1, 1), (2, 1), (3, 1), (3, 2), (4, 2), (6, 3), (3, 0)]


@pytest.mark.parametrize("seed", [2, 17, 54, 67, 127, 213, 258])
def test_listed_selections_equal_the_integer_program(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Standing assignments where the bound of the relaxation's selection is not reached: the
    selections below the best churn known are listed, each one's churn taken exactly."""
    import coalform.dynamics.exact as exact_mod

    listed = []
    real = exact_mod._subsets

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        listed.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(exact_mod, "_subsets", counted)
    rng = np.random.default_rng(seed)
    p = _mission(rng, int(rng.integers(2, 30)), int(rng.integers(1, 9)), *_SHAPES[seed % 7])
    opt = optimal(p, cache=False).utility
    task, service = _standing(rng, p, rng.random())
    assert relaxed_min_churn(p, task, service, opt) == min_churn(p, task, service, opt)
    assert listed


@given(seed=st.integers(0, 2**32 - 1), S=st.integers(1, 5), T=st.integers(1, 8))
def test_flow_value_by_cuts_equals_the_max_flow(seed: int, S: int, T: int) -> None:
    from coalform.dynamics.exact import flow_value, max_flow

    rng = np.random.default_rng(seed)
    types = rng.random((T, S)) < 0.5
    supply, demand = rng.integers(0, 5, T), rng.integers(0, 6, S)
    assert flow_value(types, supply, demand) == max_flow(types, supply, demand)[0]

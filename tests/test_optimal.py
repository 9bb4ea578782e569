"""The exact optimum: max-flow on achievable missions, the MILP against brute force."""

from __future__ import annotations

import importlib
import itertools
import time
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coalform.algorithms.optimal import Optimal
from coalform.allocation import check
from coalform.errors import InvalidParameterError, NotApplicableError
from coalform.optimum import optimal, type_service_flow
from coalform.pipeline import solve
from coalform.problem.generate import generate
from coalform.problem.model import Problem

# the module whose ``milp`` the selection program calls (replaced by fakes below)
selection_module = importlib.import_module("coalform.optimum.selection")


def can_staff_all(cap: list[list[bool]], req: list[list[int]], tasks: tuple[int, ...]) -> bool:
    """Kuhn's augmenting paths: can the robots fill every slot of ``tasks`` at once?"""
    slots = [s for j in tasks for s, c in enumerate(req[j]) for _ in range(c)]
    if len(slots) > len(cap):
        return False
    owner = [-1] * len(cap)  # robot -> slot

    def augment(k: int, seen: set[int]) -> bool:
        for i, row in enumerate(cap):
            if row[slots[k]] and i not in seen:
                seen.add(i)
                if owner[i] == -1 or augment(owner[i], seen):
                    owner[i] = k
                    return True
        return False

    return all(augment(k, set()) for k in range(len(slots)))


def brute_force(problem: Problem) -> int:
    """The best total utility over every subset of tasks that can be staffed at once."""
    cap = problem.capability.tolist()
    req = problem.requirements.tolist()
    util = problem.utilities.tolist()
    best = 0
    for r in range(problem.n_tasks + 1):
        for subset in itertools.combinations(range(problem.n_tasks), r):
            value = sum(util[j] for j in subset)
            if value > best and can_staff_all(cap, req, subset):
                best = value
    return best


@st.composite
def tiny_problems(draw: st.DrawFn) -> Problem:
    """Random problems, most of them not achievable: up to 7 robots and 5 tasks."""
    S = draw(st.integers(1, 3))
    n = draw(st.integers(1, 7))
    m = draw(st.integers(1, 5))
    cap = np.zeros((n, S), bool)
    for i in range(n):
        cap[i, draw(st.lists(st.integers(0, S - 1), min_size=1, max_size=S))] = True
    req = np.zeros((m, S), int)
    for j in range(m):
        for s in draw(st.lists(st.integers(0, S - 1), min_size=1, max_size=3)):
            req[j, s] += 1
    util = draw(st.lists(st.integers(1, 50), min_size=m, max_size=m))
    return Problem.from_arrays(cap, req, util)


@settings(max_examples=150)
@given(tiny_problems())
def test_milp_equals_brute_force(problem: Problem) -> None:
    expected = brute_force(problem)
    for method in ("milp", "auto"):
        sol = optimal(problem, method=method, cache=False)  # type: ignore[arg-type]
        assert sol.proven and sol.utility == expected == sol.bound
        checked = check(problem, sol.allocation)
        assert checked.feasible and checked.utility == expected


@settings(max_examples=30)
@given(
    st.integers(1, 400),
    st.sampled_from([1, 10, 50]),
    st.integers(1, 10),
    st.data(),
)
def test_optimum_of_an_achievable_mission_is_every_utility(n, p, S, data) -> None:
    if n * p < 100:
        n = -(-100 // p)
    problem = generate(n, p, S, data.draw(st.integers(1, S)), data.draw(st.integers(0, 10**6)))
    sol = optimal(problem, cache=False)
    total = int(problem.utilities.sum())
    assert (sol.method, sol.proven, sol.utility, sol.bound) == ("flow", True, total, total)
    checked = check(problem, sol.allocation)
    assert checked.feasible and checked.utility == total
    assert checked.tasks_complete == problem.n_tasks
    assert checked.robots_assigned == problem.n_robots  # exactly the minimum collective


@settings(max_examples=10)
@given(st.integers(20, 80), st.integers(0, 10**6))
def test_milp_agrees_with_the_flow_on_achievable_missions(n, seed) -> None:
    problem = generate(n, 25, 4, 2, seed)
    milp = optimal(problem, method="milp", cache=False)
    assert milp.proven and milp.utility == int(problem.utilities.sum())
    assert check(problem, milp.allocation).utility == milp.utility


def drop_robots(problem: Problem, k: int) -> Problem:
    return Problem.from_arrays(problem.capability[k:], problem.requirements, problem.utilities)


@settings(max_examples=10)
@given(st.integers(40, 150), st.integers(1, 15), st.integers(0, 10**6))
def test_milp_realised_allocation_reaches_its_value(n, missing, seed) -> None:
    problem = drop_robots(generate(n, 20, 5, 2, seed), missing)
    sol = optimal(problem, cache=False)
    assert sol.method == "milp" and sol.proven
    assert sol.utility < int(problem.utilities.sum())
    assert check(problem, sol.allocation).utility == sol.utility


def test_type_service_flow_detects_unachievable_missions() -> None:
    problem = Problem.from_arrays(
        np.array([[1, 0], [1, 0], [0, 1]], bool), np.array([[2, 0], [0, 2]]), [5, 7]
    )
    value, f = type_service_flow(problem)
    assert value == 3
    assert f.sum() == 3
    with pytest.raises(NotApplicableError):
        optimal(problem, method="flow")
    sol = optimal(problem)
    assert (sol.method, sol.utility, sol.proven) == ("milp", 5, True)
    algo = Optimal.from_options({"method": "flow"})
    assert algo.not_applicable(problem) is not None
    assert Optimal().not_applicable(problem) is None


def test_huge_demands_do_not_overflow_the_flow() -> None:
    problem = Problem.from_arrays(
        np.ones((2, 1), bool), np.array([[10**9], [10**9], [1]]), [1, 2, 3]
    )
    assert type_service_flow(problem)[0] == 2
    assert optimal(problem).utility == 3


def fake_milp(status: int, x: np.ndarray | None, dual: float, message: str = "fake"):
    def run(*args, **kwargs):
        return SimpleNamespace(status=status, x=x, mip_dual_bound=dual, message=message)

    return run


def test_time_limited_milp_reports_a_negated_dual_bound(monkeypatch) -> None:
    # one robot of one type; tasks u=5 and u=7 each need it; variables f(type 0, service 0), y0, y1
    problem = Problem.from_arrays(np.ones((1, 1), bool), np.array([[1], [1]]), [5, 7])
    # time limit reached with the incumbent "task 0" (value 5) and dual bound -7.4 (minimising)
    monkeypatch.setattr(selection_module, "milp", fake_milp(1, np.array([1, 1, 0.0]), -7.4))
    sol = optimal(problem, method="milp", cache=False)
    assert (sol.utility, sol.proven, sol.bound) == (5, False, 7)
    assert check(problem, sol.allocation).utility == 5
    # no incumbent at all: utility 0, the bound still comes from the dual bound
    monkeypatch.setattr(selection_module, "milp", fake_milp(1, None, -12.0))
    sol = optimal(problem, method="milp", cache=False)
    assert (sol.utility, sol.proven, sol.bound) == (0, False, 12)
    # no dual bound: the sum of utilities bounds the optimum
    monkeypatch.setattr(selection_module, "milp", fake_milp(1, None, float("nan")))
    assert optimal(problem, method="milp", cache=False).bound == 12
    # "optimal" status whose bound is not closed is not a proof
    monkeypatch.setattr(selection_module, "milp", fake_milp(0, np.array([1, 1, 0.0]), -6.5))
    sol = optimal(problem, method="milp", cache=False)
    assert (sol.utility, sol.proven, sol.bound) == (5, False, 6)


def test_a_real_time_limit_gives_a_consistent_answer() -> None:
    """Either proven, or the bound covers the value; the allocation reaches the value."""
    problem = drop_robots(generate(1000, 50, 10, 5, seed=3), 100)  # ~0.1 s to prove
    start = time.perf_counter()
    sol = optimal(problem, time_limit=0.005, cache=False)
    assert time.perf_counter() - start < 5
    assert sol.method == "milp" and not sol.proven
    assert int(problem.utilities.sum()) >= sol.bound >= sol.utility
    assert check(problem, sol.allocation).utility == sol.utility


def test_results_are_cached_per_problem() -> None:
    problem = drop_robots(generate(60, 20, 4, 2, seed=8), 5)
    first = optimal(problem)
    assert optimal(problem) is first
    assert optimal(problem, cache=False) is not first
    achievable = generate(60, 20, 4, 2, seed=8)
    assert optimal(achievable) is optimal(achievable)


def test_bad_arguments() -> None:
    problem = generate(10, 10, 2, 1, seed=0)
    with pytest.raises(InvalidParameterError):
        optimal(problem, time_limit=0)
    with pytest.raises(InvalidParameterError):
        optimal(problem, method="greedy")  # type: ignore[arg-type]
    with pytest.raises(InvalidParameterError):
        Optimal.from_options({"time_limit": "-1"})


def test_ten_thousand_robots_in_a_few_seconds() -> None:
    problem = generate(10_000, 10, 10, 5, seed=1)
    start = time.perf_counter()
    sol = optimal(problem, cache=False)
    elapsed = time.perf_counter() - start
    assert sol.method == "flow" and sol.proven
    assert check(problem, sol.allocation).utility == int(problem.utilities.sum())
    assert elapsed < 5.0, elapsed


def test_solve_with_the_optimal_algorithm() -> None:
    problem = drop_robots(generate(50, 20, 3, 2, seed=4), 3)
    out = solve(problem, "optimal")
    assert out.status.value == "ok" and out.success
    assert out.utility == out.optimal_utility and out.percent_utility == 100.0
    assert out.optimal_proven
    assert out.messages == 0 and out.communication_bytes == 0

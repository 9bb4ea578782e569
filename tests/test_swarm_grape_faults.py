"""GRAPE per agent off the perfect transport: under injected loss and with a killed process,
the robots reach the same coalition utility as the simulator's GRAPE on the same seed (on the
survivors, for a kill: the crashed robots presumed failed and voided)."""

from __future__ import annotations

import numpy as np
import pytest

from coalform.allocation import Allocation, check
from coalform.problem import Problem
from coalform.stability import is_nash_stable
from coalform.swarm.launcher import run_swarm, simulated
from coalform.swarm.runtime import ReliableSpec

FAST = {"reliable_spec": ReliableSpec(rto=0.05, max_rto=0.2, retries=5), "simulate": False}


def _one_service(n: int, seed: int) -> Problem:
    rng = np.random.default_rng(seed)
    m = max(1, n // 8)
    sizes = rng.integers(1, 8, m).reshape(-1, 1)
    return Problem.from_arrays(np.ones((n, 1), bool), sizes, rng.integers(10, 100, m))


def _survivors(problem: Problem, failed: list[int]) -> Problem:
    keep = [i for i in range(problem.n_robots) if i not in set(failed)]
    return Problem.from_arrays(problem.capability[keep], problem.requirements, problem.utilities)


@pytest.mark.timeout(60)
def test_grape_under_loss_reaches_the_simulators_utility() -> None:
    p = _one_service(32, 1)
    doc = run_swarm(p, algorithm="grape", transport="inproc", processes=2, loss=0.1, seed=1, **FAST)
    alloc = Allocation.from_records(p, doc["allocation"])
    verdict = check(p, alloc)
    assert verdict.feasible and doc["status"] == "ok"
    assert doc["frames_lost"] > 0
    assert is_nash_stable(p, alloc.task)
    assert doc["utility"] == simulated(p, 1, "grape")["utility"]


@pytest.mark.timeout(60)
def test_grape_with_a_killed_process_reaches_the_simulators_utility_on_the_survivors() -> None:
    p = _one_service(32, 2)
    doc = run_swarm(
        p, algorithm="grape", transport="inproc", processes=4, kill=(1, 0.0), seed=2, **FAST
    )
    ids = doc["failed_robots"]
    assert ids and doc["messages_by_type"]["probe"] > 0
    failed = [int(p.robot_index[i]) for i in ids]
    alloc = Allocation.from_records(p, doc["allocation"])
    verdict = check(p, alloc, failed=ids)
    assert verdict.feasible, verdict.violations
    live = [i for i in range(p.n_robots) if i not in set(failed)]
    assert is_nash_stable(_survivors(p, failed), alloc.task[live])
    assert doc["utility"] == simulated(_survivors(p, failed), 2, "grape")["utility"]

"""service-flow's greedy drop rules (``drop=cheapest|cover``) and re-admission as independent
agents: valid, maximal (an independent max-flow), and the simulator's utility on most of the
same problems (the flows differ with the robots' own draws, so a different task can be the
cheapest to drop: docs/guide/deploying.md)."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from coalform.allocation import Allocation, check
from coalform.problem import Problem, generate
from coalform.swarm.launcher import SwarmInputError, run_swarm
from coalform.swarm.runtime import ReliableSpec
from coalform.swarm.service_flow import SwarmParams


def _fits(problem: Problem, tasks: list[int]) -> bool:
    """Independent check (networkx max-flow): can the robots staff all of ``tasks`` at once?"""
    need = np.asarray(problem.requirements)[tasks].sum(axis=0)
    if not len(tasks) or need.sum() == 0:
        return True
    g = nx.DiGraph()
    for i in range(problem.n_robots):
        g.add_edge("src", ("r", i), capacity=1)
        for s in np.flatnonzero(np.asarray(problem.capability)[i]):
            g.add_edge(("r", i), ("s", int(s)), capacity=1)
    for s in np.flatnonzero(need):
        g.add_edge(("s", int(s)), "dst", capacity=int(need[s]))
    return bool(nx.maximum_flow_value(g, "src", "dst") == need.sum())


def _kept(problem: Problem, doc: dict) -> list[int]:
    verdict = check(problem, Allocation.from_records(problem, doc["allocation"]))
    assert verdict.feasible, verdict.violations
    assert doc["status"] == "ok"
    kept = [int(j) for j in np.flatnonzero(verdict.complete)]
    assert _fits(problem, kept)
    for j in range(problem.n_tasks):  # maximal: no left-out task fits beside the kept ones
        if j not in kept:
            assert not _fits(problem, [*kept, j]), j
    return kept


def _unachievable(seed: int) -> Problem:
    base = generate(30, 10, 4, 2, seed=seed)
    keep = [i for i in range(base.n_robots) if i % 3]  # a third of the robots gone
    return Problem.from_arrays(base.capability[keep], base.requirements, base.utilities)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("drop", ["cheapest", "cover"])
def test_greedy_rules_are_maximal_and_mostly_the_simulators_utility(drop: str) -> None:
    same = 0
    seeds = range(3)
    for seed in seeds:
        p = _unachievable(seed)
        doc = run_swarm(
            p, transport="inproc", processes=2, seed=seed, params=SwarmParams(drop=drop)
        )
        _kept(p, doc)
        assert doc["messages_by_type"].get("drop", 0) >= 1
        same += doc["utility"] == doc["simulated"]["utility"]  # the simulator's, same drop
    # measured on 40 robots less a third, seeds 0-19: equal on 18 (cheapest), 20 (cover)
    assert same >= len(seeds) - 1


@pytest.mark.timeout(60)
def test_readmission_recalls_idle_robots_behind_a_full_service() -> None:
    # the simulator's regression example: tasks {0, 1, 2, 4} fit, task 3 never fits beside
    # them; trying task 4 again needs a released {0}-robot to register with the full service 0
    # so that a {0, 1}-robot there can move on to service 1
    cap = np.zeros((11, 2), bool)
    cap[:, 0] = True
    cap[7:, 1] = True
    req = np.array([[1, 0], [1, 0], [3, 1], [4, 2], [0, 3]])
    p = Problem.from_arrays(cap, req, [1] * 5)
    for drop in ("cheapest", "cover"):
        for seed in range(2):
            doc = run_swarm(
                p,
                transport="inproc",
                processes=2,
                seed=seed,
                simulate=False,
                params=SwarmParams(drop=drop),
            )
            assert sorted(_kept(p, doc)) == [0, 1, 2, 4], (drop, seed)


def test_an_unknown_drop_rule_is_refused() -> None:
    with pytest.raises(SwarmInputError, match="--drop"):
        run_swarm(generate(10, 10, 2, 1, seed=0), drop="random")


@pytest.mark.timeout(60)
def test_greedy_under_loss_is_maximal() -> None:
    p = _unachievable(3)
    doc = run_swarm(
        p,
        transport="inproc",
        processes=2,
        seed=3,
        loss=0.1,
        simulate=False,
        params=SwarmParams(drop="cheapest", repeats=3, join_window=0.3, open_wait=0.2),
        reliable_spec=ReliableSpec(rto=0.05, max_rto=0.2, retries=5),
    )
    assert doc["frames_lost"] > 0
    _kept(p, doc)
    assert doc["messages_by_type"]["recall"] >= 1

"""The swarm's recovery when every robot hosting service agents crashes: the reserve robots
detect it (their probes go unacknowledged) and take every service agent over, and the run
reaches the survivors' optimum."""

from __future__ import annotations

import random

import pytest

from coalform.allocation import Allocation, check
from coalform.optimum import optimal_utility_survivors
from coalform.problem import Problem, generate
from coalform.swarm.deploy import primary_hosts, reserve_hosts
from coalform.swarm.launcher import run_swarm
from coalform.swarm.runtime import ReliableSpec
from coalform.swarm.service_flow import Placement, SwarmParams

swarm_extra = pytest.mark.extra("swarm")
# loopback timers: a silent robot is given up in 1.6 s over Zenoh, 0.6 s in one process
FAST = {
    "params": SwarmParams(repeats=3, join_window=1.0, watch=0.5),
    "reliable_spec": ReliableSpec(rto=0.1, max_rto=0.4, retries=5),
}
QUICK = {
    "params": SwarmParams(repeats=3, join_window=0.4, watch=0.3),
    "reliable_spec": ReliableSpec(rto=0.05, max_rto=0.2, retries=4),
    "simulate": False,
}


def _victims(processes: int, k: int, seed: int) -> list[int]:
    """The processes ``--kill k@T`` kills with ``seed`` (the launcher's own draw)."""
    return sorted(random.Random(seed).sample(range(processes), k))


def _survivors_optimum(problem: Problem, doc: dict) -> None:
    ids = doc["failed_robots"]
    assert ids
    alloc = Allocation.from_records(problem, doc["allocation"])
    verdict = check(problem, alloc, failed=ids)
    assert verdict.feasible, verdict.violations
    assert doc["status"] == "ok"
    failed = [int(problem.robot_index[i]) for i in ids]
    assert doc["utility"] == verdict.utility == optimal_utility_survivors(problem, failed)[0]
    assert doc["messages_by_type"].get("probe", 0) > 0


def test_the_takeover_chain_follows_the_primaries_then_the_reserve() -> None:
    primary = primary_hosts(30, 2, 3)
    reserve = reserve_hosts(30, 2, 3)
    assert primary == (0, 10) and reserve == (1, 11, 20)
    place = Placement(30, primary, reserve)
    assert place.service_host(1, {10}) == 0  # a live primary first
    assert place.service_host(0, {0, 10}) == place.service_host(1, {0, 10}) == 1
    assert place.service_host(0, {0, 10, 1, 11}) == 20
    assert place.before(20) == (0, 10, 1, 11)
    assert place.service_host(0, {0, 10, 1, 11, 20}) is None


@pytest.mark.timeout(60)
def test_the_only_service_host_killed_gives_the_survivors_optimum() -> None:
    # S = 1: the one service agent's robot crashes, and no service is left to notice
    p = generate(30, 10, 1, 1, seed=3)
    assert _victims(2, 1, 1) == [0]  # the process of the service host
    doc = run_swarm(p, transport="inproc", processes=2, kill=(1, 0.0), seed=1, **QUICK)
    _survivors_optimum(p, doc)
    assert doc["messages_by_type"].get("restart", 0) >= 1


@pytest.mark.timeout(60)
def test_every_service_host_and_the_first_reserve_killed() -> None:
    # S = 2 on processes 0 and 1, both killed: the first reserve robot (process 0) is gone too,
    # so the second-next takes over once its probes found the whole chain before it silent
    p = generate(30, 10, 2, 2, seed=3)
    assert _victims(3, 2, 4) == [0, 1]
    doc = run_swarm(p, transport="inproc", processes=3, kill=(2, 0.0), seed=4, **QUICK)
    _survivors_optimum(p, doc)


@swarm_extra
@pytest.mark.timeout(120)
def test_zenoh_the_only_service_host_killed_gives_the_survivors_optimum() -> None:
    p = generate(30, 10, 1, 1, seed=3)
    doc = run_swarm(p, transport="zenoh", processes=2, kill=(1, 0.0), seed=1, **FAST)
    _survivors_optimum(p, doc)

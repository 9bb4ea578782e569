"""service-flow's warm start on an unreliable deployment (``warm_lossy``): every event's
allocation valid, the utility of a restart or better, seeded runs reproduced byte for byte,
a crash during a warm re-formation recovered."""

from __future__ import annotations

import json

import numpy as np
import pytest

from coalform.algorithms.base import WarmStart
from coalform.algorithms.registry import create
from coalform.allocation import check
from coalform.dynamics import MissionNetwork, generate_timeline, run_mission
from coalform.network.channel import parse_channel
from coalform.network.engine import Engine
from coalform.network.failures import FailureSchedule
from coalform.network.message import AgentKind
from coalform.network.model import Network
from coalform.network.topology import Topology
from coalform.optimum import optimal
from coalform.problem import generate
from coalform.problem.model import Problem

LOSSY = MissionNetwork(channel="loss=0.1")


def _mission(seed: int):  # type: ignore[no-untyped-def]
    p = generate(40, 10, 4, 2, seed=seed)
    t = generate_timeline(
        p, arrival_rate=0.4, lifetime=10.0, fail_rate=0.01, rejoin_after=3.0, horizon=8.0,
        rng=np.random.default_rng(seed),
    )  # fmt: skip
    return p, t


@pytest.mark.timeout(120)
@pytest.mark.parametrize("seed", range(2))
def test_warm_under_loss_is_valid_after_every_event_and_reaches_restart(seed: int) -> None:
    p, t = _mission(seed)
    assert {"robot-fail", "task-arrive"} <= {e.kind for e in t.events}
    runs = {s: run_mission(p, t, "service-flow", strategy=s, network=LOSSY, seed=seed)
            for s in ("restart", "warm")}  # fmt: skip
    warm = runs["warm"]
    ran = [e for e in (warm.initial, *warm.events) if "rounds" in e]
    assert warm.all_valid and all(e["valid"] for e in ran)
    assert all(e["strategy_used"] == "warm" for e in ran[1:]) and len(ran) > 3
    # the fault-tolerant protocol staffs the optimum of every state on a lossy network
    assert all(e["utility"] == e["optimum"] for e in ran)
    assert warm.percent_integrated_utility >= runs["restart"].percent_integrated_utility
    assert warm.summary()["mean_event_bytes"] < 0.5 * runs["restart"].summary()["mean_event_bytes"]


def test_warm_missions_under_loss_reproduce_byte_for_byte() -> None:
    p, t = _mission(3)
    docs = [
        json.dumps(run_mission(p, t, "service-flow", strategy="warm", network=LOSSY, seed=5)
                   .to_json())
        for _ in range(2)
    ]  # fmt: skip
    assert docs[0] == docs[1]
    assert '"strategy_used": "warm"' in docs[0]


def _engine(p: Problem, seed: int, down: list[int] | None = None) -> Engine:
    """A lossy complete network; the robots ``down`` crash at round 0 for good."""
    topo = Topology(p.n_robots)
    schedule = None
    if down:
        r = np.asarray(down, dtype=np.int64)
        schedule = FailureSchedule(p.n_robots, r, np.zeros(len(r), np.int64), np.full_like(r, -1))
    net = Network(topo, channel=parse_channel("loss=0.1"), failures=schedule,
                  channel_rng=np.random.default_rng(seed))  # fmt: skip
    return Engine(n_robots=p.n_robots, n_tasks=p.n_tasks, n_services=p.service_types,
                  topology=topo, network=net)  # fmt: skip


def _without_task(p: Problem, j: int) -> Problem:
    keep = np.arange(p.n_tasks) != j
    return Problem.from_arrays(
        p.capability, p.requirements[keep], p.utilities[keep], robot_ids=p.robot_ids,
        task_ids=p.task_ids[keep],
    )  # fmt: skip


@pytest.mark.timeout(60)
@pytest.mark.parametrize("seed", [0, 2])
def test_a_service_agent_crashing_during_a_warm_reformation_is_recovered(seed: int) -> None:
    """A task arrives; the robot hosting service 1 is down from the first round of the warm
    re-formation: service 1 is found silent, re-hosted and rebuilt, its robot leaves the
    staffing, and the survivors' optimum is staffed (on seed 2 that robot stood on a task of
    another service, which the repair refills)."""
    algo = create("service-flow")
    p = generate(30, 10, 3, 2, seed=seed)
    before = _without_task(p, 0)
    first = algo.run(before, engine=_engine(before, seed), rng=np.random.default_rng(seed))
    host = int(_engine(p, seed).host(AgentKind.SERVICE, [1])[0])
    warm = WarmStart(first.memory, arrived_tasks=[int(p.task_ids[0])])
    out = algo.warm_start(p, warm, engine=_engine(p, seed, [host]), rng=np.random.default_rng(1))
    assert out is not None and not out.round_cap_hit
    assert out.extras["restarts"] == 1
    checked = check(p, out.allocation, failed=np.array([host]))
    assert checked.feasible, checked.violations
    assert out.allocation.task[host] < 0
    alive = np.arange(p.n_robots) != host
    survivors = Problem.from_arrays(p.capability[alive], p.requirements, p.utilities)
    assert checked.utility == optimal(survivors).utility


def test_a_warm_start_without_a_change_on_a_lossy_network_sends_nothing() -> None:
    algo = create("service-flow")
    p = generate(40, 10, 4, 2, seed=1)
    first = algo.run(p, engine=_engine(p, 1), rng=np.random.default_rng(1))
    engine = _engine(p, 2)
    again = algo.warm_start(p, WarmStart(first.memory), engine=engine, rng=np.random.default_rng(2))
    assert again is not None
    assert engine.stats().bytes == 0
    assert (again.allocation.task == first.allocation.task).all()
    assert (again.allocation.service == first.allocation.service).all()


@pytest.mark.timeout(60)
def test_crashes_on_a_ring_keep_every_warm_allocation_valid() -> None:
    """Crashed relays cut a ring: some services hear no peer, so the retraction of a departed
    task's census record never reaches the leader (this mission has two such records)."""
    p = generate(30, 10, 3, 2, seed=7)
    t = generate_timeline(
        p, arrival_rate=0.5, lifetime=6.0, fail_rate=0.01, rejoin_after=3.0, horizon=6.0,
        rng=np.random.default_rng(7),
    )  # fmt: skip
    net = MissionNetwork(topology="ring", channel="loss=0.1", failures="crash=0.1,at=0-6")
    r = run_mission(p, t, "service-flow", strategy="warm", network=net, seed=7)
    ran = [e for e in (r.initial, *r.events) if "rounds" in e]
    assert r.all_valid and all(e["strategy_used"] == "warm" for e in ran[1:])


@pytest.mark.timeout(60)
@pytest.mark.parametrize("seed", [3, 4])
def test_the_plans_handovers_all_arrive_and_one_selection_reaches_the_optimum(seed: int) -> None:
    """A task arrives and the leader's plan moves robots of several service sets from one
    service to another: the handovers of one (holder, service) pair go as one message (two
    unicasts of one type between one pair in one step would lose one to the receiver's
    duplicate filter: a service was left short, a second, from-scratch selection ran and on
    these seeds staffed less than the optimum)."""
    algo = create("service-flow")
    p = generate(200, 10, 10, 5, seed=seed)
    before = _without_task(p, 2)
    first = algo.run(before, engine=_engine(before, seed), rng=np.random.default_rng(seed))
    warm = WarmStart(first.memory, arrived_tasks=[int(p.task_ids[2])])
    out = algo.warm_start(p, warm, engine=_engine(p, seed + 1), rng=np.random.default_rng(1))
    assert out is not None and out.extras["selections"] == 1
    checked = check(p, out.allocation)
    assert checked.feasible, checked.violations
    assert checked.utility == optimal(p).utility

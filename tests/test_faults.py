"""Every algorithm on an imperfect network (issue 13, section 2): termination, validity, the
recovery policies, and the perfect network unchanged."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coalform.algorithms import available
from coalform.algorithms.registry import create
from coalform.allocation import check
from coalform.errors import InvalidParameterError
from coalform.network.channel import ChannelSpec
from coalform.network.engine import Engine
from coalform.network.failures import FailureSchedule
from coalform.network.mobility import MobilitySpec
from coalform.network.model import Network
from coalform.network.topology import Topology
from coalform.pipeline import solve
from coalform.problem import generate
from coalform.testing import outcome_key

OURS = ("grape", "grape-paper", "rachna", "rachna-dt", "sda-m", "sda-sco")
"""The algorithms made fault-tolerant here (service-flow has its own)."""

BUILT_IN = (*OURS, "service-flow", "optimal")
"""The shipped algorithms (plugins registered by other tests or entry points are left out: an
example plugin without recovery runs to its round cap, which takes minutes)."""

PENDING: dict[str, str] = {}
"""Algorithms left out of the random-network property until their fault tolerance lands
(delete the entry when it does: the property then covers them)."""

BASELINE = Path(__file__).parent / "data" / "perfect_network_baseline.json"
"""Allocations, rounds and bytes on the perfect network, recorded from main at commit 51c7614
(before any recovery existed) by running each case below through ``solve``."""


def _policies(name: str) -> list[dict[str, Any]]:
    extra = [] if name.startswith("grape") else [{"recovery": "timeout"}]
    if name.startswith("rachna"):
        extra.append({"rebid": "threshold"})
    return [{}, {"recovery": "none"}, *extra]


@pytest.mark.parametrize("case", json.loads(BASELINE.read_text()), ids=lambda c: c["algorithm"])
def test_the_perfect_network_reproduces_the_recorded_results_under_every_policy(
    case: dict[str, Any],
) -> None:
    p = generate(case["robots"], case["percent_tasks"], case["S"], case["k"], seed=case["seed"])
    for params in _policies(case["algorithm"]):
        out = solve(
            p, case["algorithm"], params=params, seed=case["seed"], topology=case["topology"]
        )
        assert out.allocation is not None
        got = (out.allocation.task.tolist(), out.allocation.service.tolist(), out.rounds)
        assert got == (case["task"], case["service"], case["rounds"]), params
        assert (out.communication_bytes, out.messages) == (case["bytes"], case["messages"])
        assert out.utility == case["utility"] and out.round_cap_hit == case["round_cap_hit"]
        if case["algorithm"] in OURS:
            assert out.extras["tasks_lost_to_crash"] == []


# ---------------------------------------------------------------- random networks
@st.composite
def networks(draw: st.DrawFn) -> dict[str, Any]:
    parts = []
    loss = draw(st.sampled_from([0.0, 0.05, 0.1, 0.3]))
    if loss:
        parts.append(f"loss={loss}")
        if draw(st.booleans()):
            parts.append(f"burst={draw(st.sampled_from([1.5, 3]))}")
    if draw(st.booleans()):
        a = draw(st.integers(0, 2))
        parts.append(f"delay={a}-{a + draw(st.integers(0, 2))}")
    if draw(st.integers(0, 4)) == 0:
        parts.append(f"rate={draw(st.sampled_from([40, 200]))}")
    crash = draw(st.sampled_from([0.0, 0.1, 0.2, 0.4]))
    failures = None
    if crash:
        # the harness's crash window (the first half of the lossless run): a robot crashing
        # in a run's last `timeout` rounds may stay in GRAPE's allocation (documented)
        failures = f"crash={crash}"
        if draw(st.integers(0, 3)) == 0:
            failures += f",rejoin={draw(st.integers(1, 20))}"
    mobile = draw(st.integers(0, 3)) == 0
    topology = "geometric:0.5" if mobile else draw(st.sampled_from(["complete", "ring"]))
    return {
        "channel": ",".join(parts) or None,
        "failures": failures,
        "mobility": "waypoint:0.05" if mobile else None,
        "topology": topology,
    }


@st.composite
def small_problems(draw: st.DrawFn) -> tuple[int, int, int, int, int]:
    n = draw(st.integers(6, 14))
    S = draw(st.integers(1, 3))
    return (
        n,
        draw(st.sampled_from([25, 50])),
        S,
        draw(st.integers(1, S)),
        draw(st.integers(0, 99)),
    )


@settings(
    max_examples=10,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
@given(small_problems(), networks(), st.integers(0, 2**16))
def test_every_algorithm_ends_with_a_valid_allocation_of_survivors(
    shape: tuple[int, int, int, int, int], net: dict[str, Any], seed: int
) -> None:
    n, pct, S, k, pseed = shape
    p = generate(n, pct, S, k, seed=pseed)
    for name in [a for a in available() if a in BUILT_IN and a not in PENDING]:
        out = solve(p, name, seed=seed, **net)
        if out.status.value == "not_applicable":
            continue
        if "TopologyError" in out.message:  # a disconnected random topology: not a network fault
            return
        if name not in OURS:
            # service-flow (made fault-tolerant on its own branch) and optimal (no network, so
            # it cannot know who crashed): termination, and valid but for crashed robots
            ok = out.status.value in ("ok", "no_assignment") or "crashed" in out.message
            assert ok, (name, net, out.message)
            continue
        assert out.status.value in ("ok", "no_assignment"), (name, net, out.message)
        alloc = out.allocation
        assert alloc is not None
        failed = np.asarray(out.failed_robots, dtype=np.int64)
        assert check(p, alloc, failed=failed).feasible  # no crashed robot is used
        if name in OURS:
            assert not out.round_cap_hit, (name, net, out.message)
            lost = out.extras["tasks_lost_to_crash"]
            done = check(p, alloc).complete
            assert all(0 <= j < p.n_tasks and not done[j] for j in lost), (name, lost)


@pytest.mark.parametrize("name", OURS)
def test_seeded_faulty_runs_reproduce_exactly(name: str) -> None:
    S, k = (1, 1) if name.startswith("grape") else (3, 2)
    p = generate(14 if name == "sda-sco" else 30, 25, S, k, seed=3)
    net = {"channel": "loss=0.1,delay=0-2", "failures": "crash=0.1,rejoin=6"}
    first = outcome_key(solve(p, name, seed=5, **net))
    assert first == outcome_key(solve(p, name, seed=5, **net))
    assert first != outcome_key(solve(p, name, seed=5, network_seed=6, **net))


# ---------------------------------------------------------------- what recovery adds
def _late_crash(name: str, p: Any, seed: int = 1) -> tuple[Any, Any]:
    """A crash in the second half of the lossless run (assigned robots fail)."""
    rounds = solve(p, name, seed=seed).rounds
    failures = f"crash=0.4,at={rounds - rounds // 4}-{rounds - 2}"
    none = solve(p, name, seed=seed, params={"recovery": "none"}, failures=failures)
    default = solve(p, name, seed=seed, failures=failures)
    return none, default


@pytest.mark.parametrize("name", ["grape", "grape-paper", "sda-m", "rachna-dt"])
def test_published_allocation_keeps_crashed_robots_and_recovery_drops_them(name: str) -> None:
    S, k = (1, 1) if name.startswith("grape") else (2, 1)
    invalid = 0
    for pseed in range(6):
        p = generate(40, 20, S, k, seed=pseed)
        none, default = _late_crash(name, p)
        invalid += none.status.value == "error"
        assert default.status.value in ("ok", "no_assignment"), default.message
        assert not default.round_cap_hit
    assert invalid >= 1  # the published algorithm does assign robots that crashed later


def _crash_engine(
    n: int, m: int, services: int, robots: list[int], at: list[int]
) -> tuple[Engine, Network]:
    """A complete, lossless network of ``n`` robots where ``robots[k]`` crashes at ``at[k]``."""
    topo = Topology(n)
    sched = FailureSchedule(
        n,
        np.array(robots, dtype=np.int64),
        np.array(at, dtype=np.int64),
        np.full(len(robots), -1, dtype=np.int64),
    )
    net = Network(
        topo,
        channel=ChannelSpec(),
        failures=sched,
        mobility=MobilitySpec(),
        channel_rng=np.random.default_rng(0),
        mobility_rng=np.random.default_rng(0),
    )
    engine = Engine(n_robots=n, n_tasks=m, n_services=services, topology=topo, network=net)
    return engine, net


def _crash_robots(name: str, p: Any, robots: list[int], at: int) -> Any:
    """Run ``name`` directly on an engine where ``robots`` crash at round ``at``."""
    engine, _ = _crash_engine(p.n_robots, p.n_tasks, p.service_types, robots, [at] * len(robots))
    return create(name).run(p, engine=engine, rng=np.random.default_rng(1))


@pytest.mark.parametrize("name", ["sda-m", "rachna", "rachna-dt"])
def test_a_task_whose_agent_crashed_after_staffing_is_reported_lost(name: str) -> None:
    p = generate(20, 10, 2, 1, seed=2)  # 2 tasks: agents on robots 0 and 10
    clean = solve(p, name, seed=1)
    assert clean.allocation is not None
    staffed = np.flatnonzero(check(p, clean.allocation).complete).tolist()
    assert staffed
    j = staffed[0]
    host = j * p.n_robots // p.n_tasks
    result = _crash_robots(name, p, [host], clean.rounds - 1)
    failed = [int(p.robot_ids[host])]
    assert check(p, result.allocation, failed=failed).feasible
    assert j in result.extras["tasks_lost_to_crash"]
    assert not check(p, result.allocation).complete[j]


@pytest.mark.parametrize(
    ("name", "bad"),
    [
        ("sda-m", {"recovery": "sometimes"}),
        ("rachna", {"timeout": 0}),
        ("sda-sco", {"roll_call_tries": 0}),
        ("grape", {"recovery": "retransmit"}),
        ("grape-paper", {"timeout": 0}),
        ("rachna-dt", {"rebid": "sometimes"}),
    ],
)
def test_bad_recovery_parameters_are_refused(name: str, bad: dict[str, Any]) -> None:
    with pytest.raises(InvalidParameterError):
        create(name, bad)


# ---------------------------------------------------------------- RACHNA under crashes
def _rachna_dt_under_crash(seed: int, params: dict[str, Any] | None = None) -> tuple[Any, Any]:
    """RACHNA_dt on a 100-robot mission that needs every robot, 5 of them crashing."""
    p = generate(100, 10, 1, 1, seed=seed)
    lossless = solve(p, "rachna-dt", seed=seed)
    out = solve(
        p, "rachna-dt", params=params, seed=seed, failures="crash=0.05", lossless_rounds=lossless
    )
    return lossless, out


@pytest.mark.parametrize("seed", [0, 1])
def test_a_crash_starts_no_endless_bidding_war(seed: int) -> None:
    """The survivors cannot staff every task; before, at eps = 1/n the auction took 30,828 and
    36,837 rounds here (lossless: 78) to price the weakest task out, and at 1,000 robots was
    still bidding after 8 minutes; the jump bid (rebid="double") ends it by its own rule within
    a few times the lossless run, with a valid allocation of survivors."""
    lossless, out = _rachna_dt_under_crash(seed)
    assert out.status.value in ("ok", "no_assignment") and not out.round_cap_hit
    assert out.allocation is not None
    p = generate(100, 10, 1, 1, seed=seed)
    assert check(p, out.allocation, failed=list(out.failed_robots)).feasible
    assert out.extras["auction_rounds"] <= 5 * lossless.extras["auction_rounds"]
    assert out.extras["max_salary"] <= float(p.utilities.max())  # no task pays beyond u_j


def test_a_live_robot_offered_a_job_is_never_presumed_down() -> None:
    """Without loss or delay silence means down: a service agent must time out only crashed
    robots. Before, a robot whose reservation was cancelled (atomic acceptance) stayed silent,
    was delisted after `timeout` such offers and, free, never spoke again (33 to 46 robots lost
    from the market for 5 crashed)."""
    for seed in (0, 1):
        _, out = _rachna_dt_under_crash(seed, {"max_auction_rounds": 60})
        assert out.extras["robots_timed_out"] <= len(out.failed_robots)  # (1, 1): one agent
        assert out.extras["salaries_resent"] > 0


def test_the_roll_call_at_once_ends_the_run_with_every_kept_member_up() -> None:
    """Robot 1 answers its task's first poll, then crashes; robot 2 is down all along, so a
    sequential roll call polls again (2 more tries) and keeps robot 1, down at the end. At
    once, the polls and answers are the run's last exchange."""
    from coalform.algorithms.recovery import RollCallSchedule, roll_call
    from coalform.network.message import AgentKind, message_type

    poll = message_type("t.poll", AgentKind.TASK, AgentKind.ROBOT, fields={"service": "int"})
    ready = message_type("t.ready", AgentKind.ROBOT, AgentKind.TASK)
    kept = {}
    schedules: tuple[RollCallSchedule, ...] = ("sequential", "at-once")
    for schedule in schedules:
        eng, net = _crash_engine(3, 1, 1, [1, 2], [2, 0])
        rc = roll_call(
            eng,
            poll,
            ready,
            task=np.array([0, 0]),
            robot=np.array([1, 2]),
            service=np.array([0, 0]),
            robot_task=np.array([-1, 0, 0]),
            robot_service=np.array([-1, 0, 0]),
            tries=3,
            wait=0,
            schedule=schedule,
        )
        failed = set(net.failed_robots(eng.stats().rounds).tolist())
        kept[schedule] = (set(np.array([1, 2])[rc.confirmed].tolist()), failed)
    assert kept["sequential"] == ({1}, {1, 2})  # the defect: a crashed member kept
    assert kept["at-once"] == ({1}, {2})  # answered in the run's last round: up at the end


@pytest.mark.parametrize("name", ["rachna", "rachna-dt"])
def test_robots_crashing_during_the_roll_call_are_never_assigned(name: str) -> None:
    """Crashes timed at the end of lossy runs, where the roll call is. Before, 27 of 140 such
    runs (40 robots, seeds 0-9, a crash 2 to 8 rounds before the end) assigned a robot that
    answered the roll call and crashed during its next tries."""
    for seed in (4, 8, 9):
        p = generate(40, 20, 2, 1, seed=seed)
        rounds = solve(p, name, seed=seed, channel="loss=0.1").rounds
        for back in (1, 2, 3, 5):
            at = rounds - back
            out = solve(p, name, seed=seed, channel="loss=0.1", failures=f"crash=0.3,at={at}-{at}")
            assert out.status.value in ("ok", "no_assignment"), (seed, back, out.message)

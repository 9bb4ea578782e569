"""Tests of ``service-flow``: optimality on achievable missions against the exact optimum,
feasibility and complete-tasks-only on arbitrary problems (independent checker), termination
under the round cap, message counts by hand, multi-hop topologies."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from coalform.algorithms.registry import create, get
from coalform.algorithms.service_flow import ServiceFlow, message_types
from coalform.allocation import check
from coalform.errors import InvalidParameterError
from coalform.network.batch import Batch
from coalform.network.engine import Channel, Engine
from coalform.network.topology import parse_topology
from coalform.optimum import optimal, type_service_flow
from coalform.pipeline import solve
from coalform.problem import generate
from coalform.problem.model import Problem
from strategies import arbitrary_problems


class Transparent(Channel):
    """A channel hook that delivers everything at once, but is not the engine's
    :class:`PerfectChannel`: the deployment is not ``engine.reliable``, so the fault-tolerant
    protocol runs, on a network that loses nothing."""

    def transmit(self, batch: Batch, round: int) -> list[tuple[int, Batch]]:
        return [(round, batch)]


def _run(
    problem: Problem,
    seed: int = 0,
    topology: str = "complete",
    *,
    unreliable: bool = False,
    **params: object,
):
    algo = create("service-flow", dict(params))
    engine = Engine(
        n_robots=problem.n_robots,
        n_tasks=problem.n_tasks,
        n_services=problem.service_types,
        topology=parse_topology(topology, problem.n_robots, np.random.default_rng(seed)),
        channel=Transparent() if unreliable else None,
    )
    result = algo.run(problem, engine=engine, rng=np.random.default_rng(seed))
    return result, engine.stats()


def _only_complete_tasks(problem: Problem, result) -> None:
    """Feasible per the checker, and every assigned robot belongs to a complete task."""
    checked = check(problem, result.allocation)
    assert checked.feasible, checked.violations
    task = result.allocation.task
    assigned = task >= 0
    assert checked.complete[task[assigned]].all()


missions = st.builds(
    lambda n, p, s, k_frac, seed: (n, p, s, max(1, round(k_frac * s)), seed),
    st.integers(2, 120),
    st.sampled_from([1, 10, 50, 100]),
    st.integers(1, 10),
    st.floats(0.0, 1.0),
    st.integers(0, 10_000),
)


@settings(max_examples=30, deadline=None)
@given(missions, st.integers(0, 3), st.sampled_from(["demand", "uniform"]))
def test_optimal_on_achievable_missions(args, seed, initial):
    n, p, s, k, gseed = args
    if n * p // 100 < 1:
        return
    problem = generate(n, p, s, k, gseed)
    result, _ = _run(problem, seed=seed, initial=initial)
    _only_complete_tasks(problem, result)
    assert not result.round_cap_hit
    assert check(problem, result.allocation).utility == optimal(problem).utility
    # every robot is used: the missions need exactly n robots
    assert (result.allocation.task >= 0).all()


any_problem = functools.partial(
    arbitrary_problems, max_robots=12, max_services=4, max_tasks=5, max_count=3
)


@settings(max_examples=40, deadline=None)
@given(any_problem(), st.sampled_from(["cheapest", "cover"]), st.integers(0, 5))
def test_any_problem_feasible_complete_tasks_only(problem, drop, seed):
    result, stats = _run(problem, seed=seed, drop=drop)
    _only_complete_tasks(problem, result)
    assert not result.round_cap_hit
    value = check(problem, result.allocation).utility
    best = optimal(problem)
    assert value <= best.utility
    if best.method == "flow":  # all tasks can be staffed at once: nothing dropped
        assert value == best.utility
        assert result.extras["dropped_tasks"] == 0
    assert stats.rounds <= ServiceFlow.Params().max_rounds


def _staffable(problem: Problem, tasks: np.ndarray) -> bool:
    """Whether the tasks can all be staffed at once: an independent max-flow."""
    if not len(tasks):
        return True
    sub = Problem.from_arrays(
        problem.capability, problem.requirements[tasks], problem.utilities[tasks]
    )
    value, _ = type_service_flow(sub)
    return value == int(problem.requirements[tasks].sum())


@settings(max_examples=40, deadline=None)
@given(any_problem(), st.sampled_from(["cheapest", "cover"]), st.integers(0, 5))
def test_readmission_leaves_a_maximal_set_of_tasks(problem, drop, seed):
    result, _ = _run(problem, seed=seed, drop=drop)
    complete = check(problem, result.allocation).complete
    kept = np.flatnonzero(complete)
    assert _staffable(problem, kept)
    for j in np.flatnonzero(~complete):  # no left-out task fits next to the kept ones
        assert not _staffable(problem, np.append(kept, j))


def test_readmission_recalls_idle_robots_behind_a_full_service():
    # the falsifying example of the maximality property (drop=cheapest, seed=2): robots 0..6
    # offer {0}, robots 7..10 offer {0, 1}; tasks 0, 1: {0: 1}; task 2: {0: 3, 1: 1};
    # task 3: {0: 4, 1: 2}; task 4: {1: 3}. Tasks {0, 1, 2, 4} fit (5 x s0, 4 x s1), task 3
    # never fits next to them. Trying task 4 again needs an idle {0}-robot to join the full
    # service 0 so that a {0, 1}-robot there can move on to service 1: a recall that only
    # reached robots offering a short service left task 4 out.
    cap = np.zeros((11, 2), bool)
    cap[:, 0] = True
    cap[7:, 1] = True
    req = np.array([[1, 0], [1, 0], [3, 1], [4, 2], [0, 3]])
    problem = Problem.from_arrays(cap, req, [1] * 5)
    assert _staffable(problem, np.array([0, 1, 2, 4]))
    for drop in ("cheapest", "cover"):
        for seed in range(6):
            result, _ = _run(problem, seed=seed, drop=drop)
            _only_complete_tasks(problem, result)
            assert not result.round_cap_hit
            complete = check(problem, result.allocation).complete
            assert np.flatnonzero(complete).tolist() == [0, 1, 2, 4], (drop, seed)


@settings(max_examples=40, deadline=None)
@given(any_problem(), st.sampled_from(["none", "retransmit"]), st.integers(0, 5))
def test_exact_selection_is_optimal_on_any_problem(problem, recovery, seed):
    """drop=exact (default): on a network that loses nothing the leader's selection is the
    optimum, on any problem (achievable or not), with either protocol."""
    result, _ = _run(problem, seed=seed, recovery=recovery, unreliable=recovery != "none")
    _only_complete_tasks(problem, result)
    assert not result.round_cap_hit
    best = optimal(problem, method="milp", cache=False)
    assert best.proven
    assert check(problem, result.allocation).utility == best.utility
    if best.method == "flow" or best.utility == int(problem.utilities.sum()):
        assert result.extras["selections"] == 0


def test_unachievable_drops_the_cheapest_task():
    # three robots each offering service 0 only; tasks need 2 and 2 robots: only one fits,
    # the one of higher utility per slot (task 1) must stay
    problem = Problem.from_arrays(np.ones((3, 1), bool), np.array([[2], [2]]), [10, 30])
    for drop in ("cheapest", "cover"):
        result, _ = _run(problem, drop=drop)
        _only_complete_tasks(problem, result)
        assert check(problem, result.allocation).utility == 30
        assert result.extras["dropped_tasks"] == 1
        assert (result.allocation.task >= 0).sum() == 2


def test_readmission_recovers_a_task_dropped_too_early():
    # robots {0, 1} and {0}; task 0 needs s0 (utility 7), task 1 needs 3 x s0 + s1 (41):
    # task 0 is worth less per missing slot and is dropped first; then task 1 cannot be
    # staffed either; trying task 0 again (idle robots recalled) keeps it
    problem = Problem.from_arrays(
        np.array([[1, 1], [1, 0]], bool), np.array([[1, 0], [3, 1]]), [7, 41]
    )
    result, _ = _run(problem, drop="cheapest")
    assert check(problem, result.allocation).utility == 7
    assert result.extras["readmitted_tasks"] == 1
    off, _ = _run(problem, drop="cheapest", readmit=False)
    assert check(problem, off.allocation).utility == 0
    # drop=exact (default): the leader's selection keeps task 0 at once, nothing to re-admit
    for recovery in ("none", "retransmit"):
        exact, _ = _run(problem, recovery=recovery, unreliable=recovery != "none")
        assert check(problem, exact.allocation).utility == 7
        assert exact.extras["selections"] == 1 and exact.extras["readmit_attempts"] == 0


def test_service_nobody_offers_and_surplus_robots():
    # service 1 is offered by no robot: task 0 can never be staffed; robot 3 is surplus
    cap = np.array([[1, 0], [1, 0], [1, 0], [1, 0]], bool)
    problem = Problem.from_arrays(cap, np.array([[1, 1], [2, 0]]), [50, 5])
    result, _ = _run(problem)
    _only_complete_tasks(problem, result)
    assert check(problem, result.allocation).utility == 5
    assert (result.allocation.task >= 0).sum() == 2


@pytest.mark.parametrize("cap", [6, 7, 9, 12])
def test_round_cap_terminates_with_complete_tasks_only(cap):
    problem = generate(200, 10, 10, 5, seed=4)
    result, stats = _run(problem, max_rounds=cap)
    assert stats.rounds <= cap
    _only_complete_tasks(problem, result)
    full, full_stats = _run(problem)
    assert not full.round_cap_hit
    assert result.round_cap_hit == (full_stats.rounds > cap)


def test_invalid_round_cap():
    with pytest.raises(InvalidParameterError):
        create("service-flow", {"max_rounds": 3})


def _tiny(second_robot_services: list[int]) -> Problem:
    cap = np.zeros((2, 2), bool)
    cap[0, 0] = True
    cap[1, second_robot_services] = True
    return Problem.from_arrays(cap, np.array([[1, 1]]), [9])


def test_message_counts_by_hand_without_push():
    # robot 0 offers {0}, robot 1 offers {1}; one task needs one of each: no choice, no push
    result, stats = _run(_tiny([1]), recovery="none")
    # demand 2 x 16, open 2 x 16 (one broadcast transmission each), join 2 x 16,
    # assign 2 x 16, roster 2 x (16 + 4); no status: no service has excess or a new height
    assert stats.bytes == 32 + 32 + 32 + 32 + 40
    assert stats.messages == 10
    assert stats.rounds == 3 + 1 + 2
    assert stats.bytes_by_type.get("sf-status", 0) == 0
    assert result.allocation.task.tolist() == [0, 0]
    assert result.allocation.service.tolist() == [0, 1]


def test_message_counts_by_hand_with_push():
    # robot 1 offers {0, 1} and draws one of them (D = 1 each): if it joins service 0, that
    # service relabels to height 1 and pushes it to service 1 (one handover of one record)
    seen = set()
    for seed in range(20):
        result, stats = _run(_tiny([0, 1]), seed=seed, recovery="none")
        assert result.allocation.service.tolist() == [0, 1]
        pushed = result.extras["pushed_registrations"]
        seen.add(pushed)
        base = 32 + 32 + 32 + 32 + 40
        if pushed == 0:
            assert (stats.bytes, stats.messages, stats.rounds) == (base, 10, 6)
        else:
            # + status (height 1, excess 1) from s0 and (0, -1) from s1: 2 x 20, broadcast
            # + handover s0 -> s1 with one record (robot, mask): 16 + 8
            assert pushed == 1
            assert stats.bytes_by_type["sf-status"] == 40
            assert stats.bytes_by_type["sf-handover"] == 24
            assert (stats.bytes, stats.messages, stats.rounds) == (base + 64, 13, 8)
    assert seen == {0, 1}


def test_message_sizes_follow_the_size_model():
    mt = message_types(1)
    assert mt["demand"].size() == 16
    assert mt["status"].size() == 20
    assert mt["handover"].size(5) == 16 + 5 * 8
    assert mt["roster"].size(3) == 16 + 12
    assert mt["candidate"].size() == 24
    assert message_types(2)["join"].size() == 20  # 33..64 service types: two mask words


def test_many_service_types_use_several_mask_words():
    problem = generate(120, 10, 40, 7, seed=3)
    result, stats = _run(problem, recovery="none")
    _only_complete_tasks(problem, result)
    assert check(problem, result.allocation).utility == optimal(problem).utility
    assert stats.bytes_by_type["sf-join"] == 120 * message_types(2)["join"].size()


def test_multi_hop_path_counts_every_hop():
    problem = _tiny([1])
    _, stats = _run(problem, topology="path", recovery="none")
    # hosts: task 0 and service 0 on robot 0, service 1 on robot 1 (a path of two robots):
    # every unicast is one transmission, each open broadcast floods to 2 robots
    assert stats.bytes == 32 + 2 * 2 * 16 + 32 + 32 + 40
    # path 0-1-2-3; robots {0}, {1}, {1}, {1}; one task needing s0: 1, s1: 3.
    # hosts: task 0 and service 0 on robot 0, service 1 on robot floor(1 * 4 / 2) = 2
    cap = np.array([[1, 0], [0, 1], [0, 1], [0, 1]], bool)
    _, st4 = _run(
        Problem.from_arrays(cap, np.array([[1, 3]]), [9]), topology="path", recovery="none"
    )
    demand = 16 * (1 + 2)  # t0 -> s0 on the same robot (1 transmission), t0 -> s1: 2 hops
    open_ = 2 * 4 * 16  # two open broadcasts, each flooded to 4 robots
    join = 16 * (1 + 1 + 1 + 1)  # r0 -> s0: 0 hops; r1, r3 -> s1: 1 hop; r2 -> s1: 0 hops
    assign = join  # the same pairs, reversed
    roster = 20 * 1 + 28 * 2  # s0 -> t0 with one robot; s1 -> t0 with three, 2 hops
    assert st4.bytes == demand + open_ + join + assign + roster
    assert st4.transmissions == 3 + 8 + 4 + 4 + 3


@pytest.mark.parametrize("topology", ["grid", "geometric:0.3", "ring", "small-world:4,0.2"])
def test_multi_hop_topologies_stay_optimal(topology):
    problem = generate(150, 10, 10, 5, seed=11)
    out = solve(problem, "service-flow", topology=topology, seed=2)
    complete = solve(problem, "service-flow", topology="complete", seed=2)
    assert out.status.value == "ok" and out.percent_utility == 100.0
    assert out.communication_bytes > complete.communication_bytes


def test_reproducible_and_registered():
    problem = generate(300, 50, 10, 5, seed=8)
    a, sa = _run(problem, seed=5)
    b, sb = _run(problem, seed=5)
    assert a.allocation.task.tolist() == b.allocation.task.tolist()
    assert sa.bytes == sb.bytes and sa.rounds == sb.rounds
    info = get("service-flow").describe()
    assert info["source"] == "coalform"
    assert set(info["params"]) == {
        "max_rounds",
        "initial",
        "drop",
        "readmit",
        "recovery",
        "rto",
        "retries",
        "repeats",
        "select_nodes",
        "select_time",
        "recover",
        "transport",
        "hop_retries",
    }


def test_budget_at_1000_robots():
    # the budget (1 MB per trial at 1,000 robots) with a wide margin
    problem = generate(1000, 50, 10, 5, seed=1)
    out = solve(problem, "service-flow", seed=1)
    assert out.percent_utility == 100.0
    assert out.communication_bytes < 70_000  # the lossless protocol: about 68 bytes a robot


def test_achievable_missions_never_reveal_utilities():
    # on a mission whose tasks can all be staffed, no service agent learns any utility
    _, stats = _run(generate(400, 10, 10, 5, seed=2))
    assert "sf-bid" not in stats.bytes_by_type
    assert "sf-shortage" not in stats.bytes_by_type


def test_long_augmenting_chain():
    # robot types {i, i+1} (and {S-1, 0}); each service needs c robots: registrations may
    # have to travel around the ring of services, one hop per height level
    S, c = 12, 20
    cap = np.zeros((S * c, S), bool)
    for i in range(S):
        cap[i * c : (i + 1) * c, [i, (i + 1) % S]] = True
    problem = Problem.from_arrays(cap, np.eye(S, dtype=np.int64) * c, list(range(1, S + 1)))
    for seed in range(3):
        result, _ = _run(problem, seed=seed)
        assert not result.round_cap_hit
        assert check(problem, result.allocation).utility == sum(range(1, S + 1))


# ---------------------------------------------------------------------- fault tolerance
def _fits(problem: Problem, tasks: np.ndarray, alive: np.ndarray) -> bool:
    """Independent check (max-flow by networkx, not coalform.optimal): can the robots
    ``alive`` staff every task of ``tasks`` at once?"""
    import networkx as nx

    need = np.asarray(problem.requirements)[tasks].sum(axis=0)
    if need.sum() == 0:
        return True
    g = nx.DiGraph()
    for i in np.flatnonzero(alive):
        g.add_edge("src", ("r", int(i)), capacity=1)
        for s in np.flatnonzero(np.asarray(problem.capability)[i]):
            g.add_edge(("r", int(i)), ("s", int(s)), capacity=1)
    for s in np.flatnonzero(need):
        g.add_edge(("s", int(s)), "dst", capacity=int(need[s]))
    if "src" not in g:
        return False
    return bool(nx.maximum_flow_value(g, "src", "dst") == need.sum())


faulty_networks = st.tuples(
    st.sampled_from(["none", "loss=0.1", "loss=0.3,delay=1-3", "delay=0-2", "burst=3,loss=0.2"]),
    st.sampled_from(["none", "crash=0.1", "crash=0.3", "crash=0.2,at=0-4"]),
    st.integers(0, 1_000),
)


def _faulty(problem: Problem, channel: str, failures: str, seed: int, **kw: object):
    return solve(problem, "service-flow", seed=seed, channel=channel, failures=failures, **kw)


def _valid_without_crashed(problem: Problem, out) -> np.ndarray:
    """The outcome is checker-valid and uses no crashed robot; returns the alive mask."""
    assert out.status.value in ("ok", "no_assignment"), (out.status, out.message)
    assert not out.round_cap_hit
    failed = np.asarray(out.failed_robots, dtype=np.int64)
    checked = check(problem, out.allocation, failed=failed)
    assert checked.feasible, checked.violations
    task = out.allocation.task
    assert (task[failed] < 0).all()
    assigned = task >= 0
    assert checked.complete[task[assigned]].all()
    alive = np.ones(problem.n_robots, dtype=bool)
    alive[failed] = False
    return alive


# derandomized: maximality under loss holds with high probability only (a robot can miss every
# copy of a recall, about P^repeats; docs/service-flow.md), so a fixed set of examples keeps
# the suite deterministic; the exploration with random seeds is in the docs' figures
@settings(max_examples=40, deadline=None, derandomize=True)
@given(arbitrary_problems(max_robots=12, max_services=3, max_tasks=4), faulty_networks)
def test_faults_valid_and_optimal_or_maximal_on_survivors(problem, net):
    _check_optimal_or_maximal_on_survivors(problem, net, "complete")


@settings(max_examples=25, deadline=None, derandomize=True)
@given(arbitrary_problems(max_robots=12, max_services=3, max_tasks=4), faulty_networks)
def test_faults_on_a_multi_hop_network_with_custody_transfer(problem, net):
    """The same property on a ring (up to 6 hops), where the unicasts travel with custody
    transfer (transport=auto)."""
    _check_optimal_or_maximal_on_survivors(problem, net, "ring")


def test_two_service_agents_on_one_crashed_robot_are_both_rehosted_on_a_live_one():
    """Regression: services 0 and 1 live on robot 0, which crashes; service 2 (robot 1) finds
    both silent. Both must be re-hosted on a live robot in one recovery: re-hosting onto the
    lowest service not declared failed picked the crashed robot again, until the round cap."""
    problem = Problem.from_arrays(
        np.array([[True, False, True], [False, False, True]]),
        np.array([[2, 2, 1], [2, 1, 2]]),
        [1, 1],
    )
    out = solve(problem, "service-flow", seed=12, failures="crash=0.3")
    assert out.failed_robots == (0,) and out.extras["service_hosts"] == [0, 0, 1]
    assert not out.round_cap_hit and out.extras["restarts"] == 1
    _valid_without_crashed(problem, out)


def test_custody_transfer_keeps_far_robots_in_the_staffing():
    """20 x 20 grid (38 hops across), 10 % loss per hop: end to end, a round trip to a far robot
    mostly fails, so robots are declared failed and tasks lost; custody transfer staffs all."""
    problem = generate(400, 10, 5, 5, seed=2)
    kw = {"seed": 3, "topology": "grid", "channel": "loss=0.1"}
    custody = solve(problem, "service-flow", **kw)
    e2e = solve(problem, "service-flow", params={"transport": "end-to-end"}, **kw)
    assert custody.extras["transport"] == "custody" and e2e.extras["transport"] == "end-to-end"
    assert custody.percent_utility_survivors == 100.0
    assert custody.extras["robots_declared_failed"] == 0
    assert e2e.percent_utility_survivors < 90.0 and e2e.extras["robots_declared_failed"] > 50
    assert custody.rounds < e2e.rounds / 10


def _reachable(problem: Problem, out, topology: str, alive: np.ndarray) -> np.ndarray | None:
    """The robots alive at the end and connected to the service agents' robots (crashed robots
    relay nothing, so on a multi-hop network crashes can cut survivors off); ``None`` when the
    surviving service agents' robots are themselves split."""
    if topology == "complete" or "service_hosts" not in out.extras:
        return alive  # (no service_hosts: the perfect deployment, everything up and reached)
    import networkx as nx

    adj = parse_topology(topology, problem.n_robots).adjacency
    g = nx.from_scipy_sparse_array(adj).subgraph(np.flatnonzero(alive).tolist())
    hosts = [h for h in out.extras["service_hosts"] if alive[h]]
    comps = {min(nx.node_connected_component(g, h)) for h in hosts}
    if len(comps) > 1:
        return None
    reach = np.zeros(problem.n_robots, dtype=bool)
    reach[list(nx.node_connected_component(g, hosts[0]))] = True
    return reach


def _check_optimal_or_maximal_on_survivors(problem, net, topology):
    channel, failures, seed = net
    out = _faulty(problem, channel, failures, seed, topology=topology)
    alive = _valid_without_crashed(problem, out)
    # (no service_hosts: the perfect deployment, where the lossless protocol ran, no crash)
    hosts = np.asarray(out.extras.get("service_hosts", []), dtype=np.int64)
    if len(hosts) and not alive[hosts].any():
        return  # every service agent's robot crashed: no agent is left to detect it (documented)
    reach = _reachable(problem, out, topology, alive)
    if reach is None:
        return  # the surviving service agents are cut off from each other: valid is all we ask
    kept = np.unique(out.allocation.task[out.allocation.task >= 0])
    everything = np.arange(problem.n_tasks)
    if _fits(problem, everything, reach):
        # the survivors they can reach can staff every task: every task is staffed
        assert len(kept) == problem.n_tasks
        if reach.sum() == alive.sum():
            assert out.utility == pytest.approx(out.optimal_utility_survivors)
    else:  # maximal: no dropped task fits beside the kept ones
        for j in np.setdiff1d(everything, kept):
            if np.asarray(problem.requirements)[j].sum() == 0:
                continue
            assert not _fits(problem, np.append(kept, j), reach), (
                j,
                kept,
                problem.capability.tolist(),
                problem.requirements.tolist(),
                out.extras,
            )


@settings(max_examples=15, deadline=None, derandomize=True)
@given(
    arbitrary_problems(max_robots=15, max_services=3, max_tasks=4),
    faulty_networks,
    st.sampled_from(["waypoint:0.02", "waypoint:0.1"]),
)
def test_faults_with_mobility_terminate_valid(problem, net, mobility):
    channel, failures, seed = net
    out = _faulty(problem, channel, failures, seed, mobility=mobility, topology="geometric:0.6")
    assume(not (out.status.value == "error" and "disconnected" in out.message))
    _valid_without_crashed(problem, out)


def test_faults_seeded_runs_reproduce_exactly():
    problem = generate(150, 10, 10, 5, seed=3)
    kw = {"channel": "loss=0.1,delay=1-3", "failures": "crash=0.05", "seed": 4}
    a = solve(problem, "service-flow", **kw)
    b = solve(problem, "service-flow", **kw)
    assert a.allocation.task.tolist() == b.allocation.task.tolist()
    assert (a.communication_bytes, a.rounds, a.failed_robots) == (
        b.communication_bytes,
        b.rounds,
        b.failed_robots,
    )
    assert a.extras == b.extras


@pytest.mark.parametrize("topology", ["complete", "geometric:0.25"])
def test_faults_at_scale_stay_near_the_survivors_optimum(topology):
    problem = generate(300, 10, 10, 5, seed=5)
    out = solve(
        problem,
        "service-flow",
        seed=1,
        topology=topology,
        channel="loss=0.1,delay=1-3",
        failures="crash=0.05",
    )
    _valid_without_crashed(problem, out)
    assert out.robots_failed > 0
    assert out.percent_utility_survivors >= 97.0


def test_recovery_none_is_the_lossless_protocol_and_default_matches_its_allocation():
    """On a network that loses nothing but is not known to be perfect, the fault-tolerant
    protocol gets the lossless one's utility, resending nothing; on the perfect deployment
    (``engine.reliable``) every ``recovery`` runs the lossless protocol, byte for byte."""
    problem = generate(300, 10, 10, 5, seed=8)
    none, s_none = _run(problem, seed=5, recovery="none")
    ft, s_ft = _run(problem, seed=5, unreliable=True)
    assert check(problem, none.allocation).utility == check(problem, ft.allocation).utility
    assert s_none.rounds < s_ft.rounds
    assert "sf-ack-rs" not in s_none.bytes_by_type and "sf-ack-rs" in s_ft.bytes_by_type
    assert ft.extras["resent_messages"] == 0 and ft.extras["restarts"] == 0
    for recovery in ("retransmit", "timeout"):
        same, s_same = _run(problem, seed=5, recovery=recovery)
        assert np.array_equal(same.allocation.task, none.allocation.task)
        assert np.array_equal(same.allocation.service, none.allocation.service)
        assert (s_same.bytes, s_same.rounds) == (s_none.bytes, s_none.rounds)
        assert dict(s_same.bytes_by_type) == dict(s_none.bytes_by_type)
        assert "recovery" not in same.extras  # the fault-tolerant protocol did not run


def test_timeout_policy_gives_up_without_resending():
    problem = generate(100, 10, 10, 5, seed=2)
    out = solve(
        problem,
        "service-flow",
        seed=3,
        channel="loss=0.2",
        params={"recovery": "timeout"},
    )
    _valid_without_crashed(problem, out)
    assert out.extras["resent_messages"] == 0


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 70), st.integers(0, 40), st.integers(0, 2**32 - 1))
def test_mask_encoding_matches_the_padded_reference(s: int, k: int, seed: int) -> None:
    """The bitmask fields equal the plain padded shift-and-sum, and decode back exactly."""
    from coalform.algorithms.service_flow import MASK_BITS, _decode, _encode

    caps = np.random.default_rng(seed).random((k, s)) < 0.4
    words = -(-s // MASK_BITS)
    padded = np.zeros((k, words * MASK_BITS), dtype=np.int64)
    padded[:, :s] = caps
    ref = (padded.reshape(k, words, MASK_BITS) << np.arange(MASK_BITS, dtype=np.int64)).sum(2)
    got = _encode(caps, words)
    for w in range(words):
        assert got[f"mask{w}"].dtype == np.int64
        assert np.array_equal(got[f"mask{w}"], ref[:, w])
    assert np.array_equal(_decode(got, s, words), caps)


@pytest.mark.parametrize("recover", ["partial", "epoch"])
def test_a_crashed_service_agent_is_rehosted_and_the_survivors_optimum_kept(recover):
    """Runs in which a service agent's robot crashes (restarts == 1): re-hosted with only its own
    state rebuilt (``partial``: its tasks' demands, the re-hosted tasks' demands to all their
    services, its robots registering again) or with a new epoch, the result is still the
    survivors' optimum and checker-valid."""
    problem = generate(200, 10, 10, 5, seed=2)
    for seed in (0, 3, 5):
        out = solve(
            problem,
            "service-flow",
            seed=seed,
            topology="geometric:0.3",
            channel="loss=0.1,delay=1-3",
            failures="crash=0.1,at=0-4",
            params={"recover": recover},
        )
        _valid_without_crashed(problem, out)
        assert out.extras["restarts"] == 1, seed
        assert out.utility == pytest.approx(out.optimal_utility_survivors), seed

"""The simultaneous descending auction: hand-worked auctions round by round, the coalition
enumeration and the matching against brute force, SDA_SCO == SDA_M, and checked allocations."""

from __future__ import annotations

import functools
import json
import math
from itertools import combinations, permutations
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coalform.algorithms.bundles import cheapest_coalition, combination_blocks, matching_bundle
from coalform.algorithms.registry import create
from coalform.algorithms.sda import (
    _ENGINE_ROUNDS_PER_AUCTION_ROUND,
    _SETUP_ENGINE_ROUNDS,
    BID,
    BUY,
    COALITION,
    CONFIRM,
    DONE,
    LEAVE,
    LISTING,
    MESSAGE_TYPES,
    NEED,
    PRICE,
    REGISTER,
    SALARY,
    SOLD,
    STATUS,
    SYNC,
    TIE_BREAKS,
    WITHDRAW,
    SdaM,
    SdaParams,
    SdaSco,
    SdaScoParams,
    descent_rounds,
    min_engine_rounds,
)
from coalform.allocation import check
from coalform.errors import InvalidParameterError
from coalform.network.engine import Engine
from coalform.outcome import Status
from coalform.pipeline import solve
from coalform.problem import Problem, generate
from strategies import arbitrary_problems

ALGOS = ("sda-m", "sda-sco")


def run(problem: Problem, name: str, seed: int = 0, **params: Any) -> tuple[Any, Engine]:
    algo = create(name, {"trace": True, **params})
    engine = Engine(
        n_robots=problem.n_robots, n_tasks=problem.n_tasks, n_services=problem.service_types
    )
    return algo.run(problem, engine=engine, rng=np.random.default_rng(seed)), engine


def auction_rounds(result: Any) -> dict[int, dict[str, Any]]:
    return {r["round"]: r for r in result.extras["trace"]}


# ---------------------------------------------------------------------------- hand-worked
@pytest.fixture
def four_robots() -> Problem:
    """Four robots offering service 0; T0 needs 2 (u=6), T1 needs 1 (u=3), T2 needs 2 (u=4)."""
    return Problem.from_arrays(np.ones((4, 1), bool), np.array([[2], [1], [2]]), [6, 3, 4])


@pytest.mark.parametrize("name", ALGOS)
def test_conflicts_surplus_then_utility_rebid_and_stuck(four_robots: Problem, name: str) -> None:
    res, _ = run(four_robots, name, tie_break="lowest-id")
    rounds = auction_rounds(res)
    # salary u_max + 1 - t: rounds 1-3 at 6, 5, 4: nobody can afford n_j * p
    assert [rounds[t]["price"] for t in range(1, 7)] == [6, 5, 4, 3, 2, 1]
    for t in (1, 2, 3):
        assert rounds[t]["affordable"] == [] and rounds[t]["bids"] == {}
    # round 4, salary 3: T0 (2 x 3 <= 6) and T1 (3 <= 3) both want robot 0; both have surplus
    # 0, so the larger utility (T0) wins; T1 loses and bids again
    r4 = rounds[4]
    assert r4["affordable"] == [0, 1]
    assert r4["bids"] == {0: [0, 1], 1: [0]}
    assert r4["bought"] == {0: [0, 1]} and r4["lost"] == [1]
    # round 5, salary 2: T1 (surplus 1, u 3) beats T2 (surplus 0, u 4) on robot 2
    r5 = rounds[5]
    assert r5["bids"] == {1: [2], 2: [2, 3]}
    assert r5["bought"] == {1: [2]} and r5["lost"] == [2]
    # round 6, salary 1: T2 can pay but one robot is left: it withdraws for good
    r6 = rounds[6]
    assert r6["affordable"] == [2] and r6["stuck"] == [2] and r6["bids"] == {}
    assert len(rounds) == 6
    assert res.allocation.task.tolist() == [0, 0, 1, -1]
    assert res.extras["ended"] == "no task agent is still bidding"
    # purchases are final, so the auction misses the optimum (T0 + T2 = 10)
    assert check(four_robots, res.allocation).utility == 9


@pytest.mark.parametrize("name", ALGOS)
def test_final_purchase_blocks_a_better_task(name: str) -> None:
    problem = Problem.from_arrays(np.ones((2, 1), bool), np.array([[1], [2]]), [5, 8])
    res, _ = run(problem, name, tie_break="lowest-id")
    rounds = auction_rounds(res)
    assert rounds[4]["price"] == 5 and rounds[4]["bought"] == {0: [0]}
    assert rounds[5]["stuck"] == [1]
    assert check(problem, res.allocation).utility == 5


def test_messages_of_a_two_service_auction_by_hand() -> None:
    # r0 offers {0, 1}, r1 offers {1}; one task needs one robot of each, utility 4
    problem = Problem.from_arrays(np.array([[1, 1], [0, 1]], bool), np.array([[1, 1]]), [4])
    res, engine = run(problem, "sda-m")
    rounds = auction_rounds(res)
    assert [r["price"] for r in rounds.values()] == [4, 3, 2]
    # bundles are listed in the task's rank order: fewest services first, r1 has one
    assert rounds[3]["bought"] == {0: [1, 0]}
    # r0 performs service 0 (r1 cannot), r1 service 1
    assert res.allocation.service.tolist() == [0, 1]
    stats = engine.stats()
    expected = {
        REGISTER: 3,  # one per (robot, service)
        NEED: 2,  # the task tells both service agents
        LISTING: 2,  # agent 0 lists r0; agent 1 lists r0, r1
        SYNC: 8,  # 2 agents x (setup + 3 rounds)
        PRICE: 6,  # 2 agents x 1 active task x 3 rounds
        SALARY: 6,  # each robot by its home agent, 3 rounds
        BID: 2,
        STATUS: 2,  # both requests top
        BUY: 2,
        CONFIRM: 2,
        SOLD: 2,
        LEAVE: 1,  # r0 leaves agent 1 (agent 0, its home, sold it)
        DONE: 2,  # staffed: to both agents
    }
    assert {k: v for k, v in stats.messages_by_type.items() if v} == {
        t.name: c for t, c in expected.items()
    }
    listing_records = 3
    total = sum(t.size() * c for t, c in expected.items()) + listing_records * LISTING.item_size
    assert stats.bytes == total
    assert WITHDRAW.name not in stats.messages_by_type
    assert res.extras["ended"] == "all robots bought"


def test_eps_dec_and_the_zero_round() -> None:
    problem = Problem.from_arrays(np.array([[1, 1], [0, 1]], bool), np.array([[1, 1]]), [4])
    res, _ = run(problem, "sda-m", eps_dec=0.5)
    assert [r["price"] for r in res.extras["trace"]] == [4, 3.5, 3, 2.5, 2]
    # a task with u_j < n_j can only afford a bundle at salary 0
    cheap = Problem.from_arrays(np.ones((2, 1), bool), np.array([[2]]), [1])
    for name in ALGOS:
        res, _ = run(cheap, name)
        assert [r["price"] for r in res.extras["trace"]] == [1, 0]
        assert sorted(res.extras["trace"][-1]["bought"][0]) == [0, 1]
        res, _ = run(cheap, name, bid_at_zero=False)
        assert res.allocation.assigned.sum() == 0
        assert res.extras["ended"].startswith("no task can buy a bundle")
        res, _ = run(cheap, name, bid_at_zero=False, end="at-floor")
        assert res.allocation.assigned.sum() == 0
        assert res.extras["ended"] == "salaries reached zero"
    out = solve(cheap, "sda-m", params={"bid_at_zero": "false"})
    assert out.status is Status.NO_ASSIGNMENT and not out.success


def test_equal_surplus_and_utility_go_to_the_larger_random_key() -> None:
    problem = Problem.from_arrays(np.ones((1, 1), bool), np.array([[1], [1]]), [3, 3])
    winners = set()
    for seed in range(12):
        res, _ = run(problem, "sda-m", seed=seed)
        r = res.extras["trace"][0]
        assert r["bids"] == {0: [0], 1: [0]}
        (winner,) = r["bought"]
        assert winner == max(r["keys"], key=r["keys"].get)
        winners.add(winner)
    assert winners == {0, 1}


def test_round_bound_and_reproducibility() -> None:
    problem = generate(60, 10, 4, 2, seed=3)
    umax = int(problem.utilities.max())
    a, _ = run(problem, "sda-m", seed=5)
    b, _ = run(problem, "sda-m", seed=5)
    # the descent, then at most one floor sub-round per task (each staffs one)
    assert a.extras["auction_rounds"] <= umax + 1 + a.extras["floor_rounds"]
    assert a.extras["floor_rounds"] <= problem.n_tasks
    assert a.extras["trace"] == b.extras["trace"]
    assert a.allocation.task.tolist() == b.allocation.task.tolist()


# ---------------------------------------------------------------------------- parameters
@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("sda-m", {"eps_dec": "0"}),
        ("sda-m", {"eps_dec": "-1"}),
        ("sda-m", {"eps_dec": "inf"}),
        ("sda-m", {"tie_break": "cheapest"}),
        ("sda-sco", {"max_coalitions": "0"}),
        ("sda-m", {"max_coalitions": "5"}),
        ("sda-m", {"eps_dec": "nan"}),
        ("sda-m", {"end": "never"}),
        ("sda-m", {"max_rounds": "5"}),
        ("sda-sco", {"max_rounds": "-1"}),
        ("sda-m", {"max_rounds": "1.5"}),
    ],
)
def test_bad_parameters(name: str, options: dict[str, str]) -> None:
    with pytest.raises(InvalidParameterError):
        create(name, options)


def test_params_documented_and_defaults() -> None:
    for cls in (SdaM, SdaSco):
        info = cls.describe()
        assert info["params"]["eps_dec"]["default"] == 1.0
        assert info["params"]["tie_break"]["default"] == "fewest-services"
        assert all(p["doc"] for p in info["params"].values())
    assert SdaSco.describe()["params"]["max_coalitions"]["default"] is None
    assert set(TIE_BREAKS) == {"fewest-services", "random", "least-contended", "lowest-id"}
    assert len({t.name for t in MESSAGE_TYPES}) == len(MESSAGE_TYPES)


def test_not_applicable_beyond_32_service_types() -> None:
    problem = Problem.from_arrays(np.ones((1, 33), bool), np.eye(1, 33, dtype=int), [1])
    for name in ALGOS:
        out = solve(problem, name)
        assert out.status is Status.NOT_APPLICABLE and "32" in out.message


def test_max_coalitions_is_a_reported_safety_valve() -> None:
    problem = generate(14, 15, 2, 1, seed=1)
    res, _ = run(problem, "sda-sco", max_coalitions=3)
    assert res.extras["coalition_cap_hits"] > 0
    assert "max_coalitions" in res.message
    assert check(problem, res.allocation).feasible
    full, _ = run(problem, "sda-sco")
    assert full.extras["coalition_cap_hits"] == 0
    assert full.extras["coalitions_enumerated"] > res.extras["coalitions_enumerated"]


# ---------------------------------------------------------------------------- the searches
@pytest.mark.parametrize(
    ("c", "k"), [(0, 0), (3, 0), (5, 5), (6, 2), (9, 4), (20, 3), (18, 8), (30, 5)]
)
def test_combination_blocks_is_itertools_order(c: int, k: int) -> None:
    got = [tuple(r) for b in combination_blocks(c, k, block=37) for r in b.tolist()]
    assert got == list(combinations(range(c), k))
    assert all(len(b) <= 37 for b in combination_blocks(c, k, block=37)) or k == 0


def test_combination_blocks_empty_when_k_exceeds_c() -> None:
    assert list(combination_blocks(3, 4)) == []


def _staffable(cap: np.ndarray, need: np.ndarray, members: tuple[int, ...]) -> bool:
    slots = np.repeat(np.arange(len(need)), need)
    return any(
        all(cap[r, s] for r, s in zip(perm, slots, strict=True)) for perm in permutations(members)
    )


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_enumeration_and_matching_against_brute_force(data: st.DataObject) -> None:
    c = data.draw(st.integers(1, 7))
    r = data.draw(st.integers(1, 3))
    cap = np.array(
        data.draw(st.lists(st.lists(st.booleans(), min_size=r, max_size=r), min_size=c, max_size=c))
    )
    need = np.array(data.draw(st.lists(st.integers(1, 2), min_size=r, max_size=r)))
    k = int(need.sum())
    feasible = [m for m in combinations(range(c), k) if _staffable(cap, need, m)]
    members, examined, capped = cheapest_coalition(cap, need, np.full(c, 2.5))
    assert not capped and examined == (math.comb(c, k) if k <= c else 0)
    bundle = matching_bundle(cap, need)
    if not feasible:
        assert members is None and bundle is None
        return
    # all salaries equal: the first staffable coalition in lexicographic (rank) order
    assert tuple(members.tolist()) == feasible[0]
    assert tuple(bundle.tolist()) == feasible[0]


def test_cheapest_coalition_takes_the_cheapest_when_salaries_differ() -> None:
    cap = np.ones((4, 1), bool)
    members, _, _ = cheapest_coalition(cap, np.array([2]), np.array([3.0, 1.0, 5.0, 1.0]))
    assert members.tolist() == [1, 3]


# ---------------------------------------------------------------------------- SCO == M
@st.composite
def small_missions(draw: st.DrawFn) -> tuple[Problem, str, int]:
    n = draw(st.integers(3, 11))
    S = draw(st.integers(1, 3))
    k = draw(st.integers(1, S))
    m = draw(st.integers(1, max(1, n // 2)))
    seed = draw(st.integers(0, 10_000))
    problem = generate(n, 100 * m / n + 1e-9, S, k, seed=seed)
    return problem, draw(st.sampled_from(TIE_BREAKS)), seed


@settings(max_examples=30, deadline=None)
@given(small_missions())
def test_sco_and_m_agree_exactly(case: tuple[Problem, str, int]) -> None:
    """Same seed and policy: the same bundles every round, hence the same allocation (task and
    service of every robot), utility and message counts; only the search effort differs."""
    problem, policy, seed = case
    a, ea = run(problem, "sda-m", seed=seed, tie_break=policy)
    b, eb = run(problem, "sda-sco", seed=seed, tie_break=policy)
    assert a.extras["trace"] == b.extras["trace"]
    assert a.allocation.task.tolist() == b.allocation.task.tolist()
    assert a.allocation.service.tolist() == b.allocation.service.tolist()
    assert ea.stats().bytes == eb.stats().bytes
    assert ea.stats().messages_by_type == eb.stats().messages_by_type


# ---------------------------------------------------------------------------- checked results
any_problem = functools.partial(
    arbitrary_problems, max_robots=9, max_services=3, max_tasks=4, max_count=2
)


@settings(max_examples=30, deadline=None)
@given(any_problem(), st.sampled_from(ALGOS), st.sampled_from(TIE_BREAKS), st.integers(0, 99))
def test_every_allocation_passes_the_checker(
    problem: Problem, name: str, policy: str, seed: int
) -> None:
    out = solve(problem, name, params={"tie_break": policy}, seed=seed)
    assert out.status in (Status.OK, Status.NO_ASSIGNMENT), out.message
    checked = check(problem, out.allocation)
    assert checked.feasible and checked.utility == out.utility
    # every assigned robot is in a complete task: bundles are bought whole
    assigned_tasks = set(out.allocation.task[out.allocation.assigned].tolist())
    assert assigned_tasks == set(np.flatnonzero(checked.complete).tolist())
    assert out.utility <= out.optimal_utility


def test_sda_m_on_a_generated_mission_is_near_optimal() -> None:
    out = solve(generate(200, 50, 5, 2, seed=4), "sda-m")
    assert out.status is Status.OK
    assert out.percent_utility > 90


# ---------------------------------------------------------------------------- the end rule
@pytest.mark.parametrize("name", ALGOS)
def test_floor_sub_rounds_staff_the_tasks_that_lost_at_salary_zero(name: str) -> None:
    """Two tasks of two robots, utility 1 each: only affordable at salary 0, where both want
    the same robots (lowest-id). One wins; at-floor ends there, exhausted clears once more."""
    problem = Problem.from_arrays(np.ones((4, 1), bool), np.array([[2], [2]]), [1, 1])
    old, _ = run(problem, name, tie_break="lowest-id", end="at-floor")
    assert old.extras["ended"] == "salaries reached zero"
    assert old.extras["tasks_staffed"] == 1 and old.extras["floor_rounds"] == 0
    new, _ = run(problem, name, tie_break="lowest-id")
    rounds = auction_rounds(new)
    last = max(rounds)
    # round last - 1 at salary 0: both bid robots 0, 1; the loser re-plans from robots 2, 3
    zero = rounds[last - 1]
    assert zero["price"] == 0 and zero["bids"] == {0: [0, 1], 1: [0, 1]}
    (winner,) = zero["bought"]
    assert zero["lost"] == [1 - winner]
    assert rounds[last]["price"] == 0 and rounds[last]["bids"] == {1 - winner: [2, 3]}
    assert rounds[last]["bought"] == {1 - winner: [2, 3]}
    assert new.extras["floor_rounds"] == 1 and new.extras["tasks_staffed"] == 2
    assert new.extras["ended"] == "all robots bought"
    assert check(problem, new.allocation).utility == 2


def test_floor_sub_rounds_end_when_no_task_can_form_a_bundle() -> None:
    # three robots, two tasks of two: after one purchase a single robot is left
    problem = Problem.from_arrays(np.ones((3, 1), bool), np.array([[2], [2]]), [1, 1])
    res, engine = run(problem, "sda-m", tie_break="lowest-id")
    rounds = auction_rounds(res)
    assert rounds[max(rounds)]["stuck"] and rounds[max(rounds)]["bids"] == {}
    assert res.extras["tasks_staffed"] == 1 and res.extras["tasks_stuck"] == 1
    # every sub-round's messages go through the engine: a price round's worth at least
    assert engine.stats().rounds >= _SETUP_ENGINE_ROUNDS + 4 * res.extras["auction_rounds"]


@st.composite
def homogeneous_missions(draw: st.DrawFn) -> Problem:
    """Achievable missions in which every robot offers every service: any robot fits any slot."""
    S = draw(st.integers(1, 3))
    m = draw(st.integers(1, 6))
    req = np.array(
        draw(st.lists(st.lists(st.integers(0, 3), min_size=S, max_size=S), min_size=m, max_size=m))
    )
    req[req.sum(axis=1) == 0, 0] = 1
    spare = draw(st.integers(0, 3))
    n = int(req.sum()) + spare
    utilities = draw(st.lists(st.integers(1, 50), min_size=m, max_size=m))
    return Problem.from_arrays(np.ones((n, S), bool), req, utilities)


@settings(max_examples=60, deadline=None)
@given(
    homogeneous_missions(),
    st.sampled_from(TIE_BREAKS),
    st.sampled_from([1.0, 0.5, 3.0, 60.0]),
    st.integers(0, 99),
)
def test_sda_m_staffs_every_task_of_a_homogeneous_achievable_mission(
    problem: Problem, policy: str, eps: float, seed: int
) -> None:
    out = solve(problem, "sda-m", params={"tie_break": policy, "eps_dec": eps}, seed=seed)
    assert out.status is Status.OK, out.message
    assert out.tasks_complete == problem.n_tasks, out.message
    assert out.percent_utility == 100


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([(25, 10, 5, 5), (50, 10, 1, 1), (100, 1, 1, 1)]))
def test_sda_m_on_generated_homogeneous_missions_is_optimal(
    seed: int, cell: tuple[int, int, int, int]
) -> None:
    out = solve(generate(*cell, seed=seed), "sda-m", seed=seed)
    assert out.percent_utility == 100, out.message


# ---------------------------------------------------------------------------- before/after
_BASELINE = Path(__file__).parent / "data" / "sda_at_floor_baseline.json"


def _baseline_cases() -> list[dict[str, Any]]:
    # recorded at 08476b7 (before end=exhausted and the template); the slow enumeration at 25
    # robots, coalition size 10, is left out to keep the test fast
    cases = json.loads(_BASELINE.read_text())
    return [c for c in cases if not (c["algorithm"] == "sda-sco" and c["n"] == 25)]


def test_end_at_floor_is_the_recorded_behaviour() -> None:
    for c in _baseline_cases():
        problem = generate(c["n"], c["p"], c["S"], c["k"], seed=c["seed"])
        params = {"tie_break": c["tie_break"], "bid_at_zero": c["bid_at_zero"], "end": "at-floor"}
        algo = create(c["algorithm"], params)
        engine = Engine(
            n_robots=problem.n_robots, n_tasks=problem.n_tasks, n_services=problem.service_types
        )
        res = algo.run(problem, engine=engine, rng=np.random.default_rng(c["seed"] + 7))
        stats = engine.stats()
        where = f"{c['algorithm']} {c['n']},{c['p']},{c['S']},{c['k']} seed {c['seed']}"
        assert res.allocation.task.tolist() == c["task"], where
        assert res.allocation.service.tolist() == c["service"], where
        assert (stats.rounds, stats.bytes, stats.messages) == (
            c["rounds"],
            c["bytes"],
            c["messages"],
        ), where
        assert res.extras["auction_rounds"] == c["auction_rounds"], where
        assert res.message == c["message"], where


# ---------------------------------------------------------------------------- the clearing
def reference_clearing(
    bids: dict[int, list[int]], prio: dict[int, tuple[float, float, float]]
) -> tuple[dict[int, list[int]], list[int]]:
    """The clearing agent by agent, in plain Python: every robot's home agent keeps the live
    requests on its robot and names the best (surplus, utility, key, then lower task); a task
    named at every robot of its bundle buys it; a sale kills the other requests on the robot,
    and their tasks withdraw their whole bundle. Returns the purchases and the losers."""
    requests: dict[int, set[int]] = {}
    for j, robots in bids.items():
        for r in robots:
            requests.setdefault(r, set()).add(j)
    live = set(bids)
    bought: dict[int, list[int]] = {}
    lost: set[int] = set()
    while live:
        top = {
            r: max(tasks, key=lambda j: (*prio[j], -j)) for r, tasks in requests.items() if tasks
        }
        winners = [j for j in sorted(live) if all(top.get(r) == j for r in bids[j])]
        assert winners, "the best live bid is always top at all its robots"
        for j in winners:
            bought[j] = bids[j]
            for r in bids[j]:
                lost |= requests[r] - {j}
        for j in {*winners, *lost} & live:
            live.discard(j)
            for r in bids[j]:
                requests[r].discard(j)
    return bought, sorted(lost)


@settings(max_examples=40, deadline=None)
@given(
    any_problem(),
    st.sampled_from(["lowest-id", "random", "fewest-services"]),
    st.sampled_from(["exhausted", "at-floor"]),
    st.integers(0, 99),
)
def test_fast_clearing_agrees_with_the_reference(
    problem: Problem, policy: str, end: str, seed: int
) -> None:
    res, _ = run(problem, "sda-m", seed=seed, tie_break=policy, end=end)
    for rec in res.extras["trace"]:
        price = rec["price"]
        prio = {}
        for j, robots in rec["bids"].items():
            cost = float(np.full(len(robots), price).sum())
            u = float(problem.utilities[j])
            prio[j] = (u - cost, u, rec["keys"][j])
        bought, lost = reference_clearing(rec["bids"], prio)
        assert rec["bought"] == bought
        assert rec["lost"] == lost


# ---------------------------------------------------------------------------- round cap
def test_eps_dec_that_needs_more_rounds_than_the_cap_is_refused() -> None:
    problem = generate(30, 10, 2, 1, seed=1)
    for name in ALGOS:
        with pytest.raises(InvalidParameterError, match="max_rounds"):
            solve(problem, name, params={"eps_dec": "1e-300"})
        # the same eps fits once the cap allows the descent
        umax = float(problem.utilities.max())
        need = min_engine_rounds(umax, SdaParams(eps_dec=0.01))
        with pytest.raises(InvalidParameterError, match="engine rounds"):
            solve(problem, name, params={"eps_dec": 0.01, "max_rounds": need - 1})
    out = solve(problem, "sda-m", params={"eps_dec": 0.01, "max_rounds": need})
    assert out.status is Status.OK


def test_max_rounds_caps_engine_rounds() -> None:
    problem = generate(40, 10, 3, 2, seed=2)
    full, efull = run(problem, "sda-m")
    cap = 40
    res, engine = run(problem, "sda-m", max_rounds=cap)
    assert res.round_cap_hit and "round cap" in res.extras["ended"]
    assert res.extras["auction_rounds"] < full.extras["auction_rounds"]
    # checked between auction rounds: it stopped because another round would not fit
    assert cap - _ENGINE_ROUNDS_PER_AUCTION_ROUND < engine.stats().rounds < efull.stats().rounds
    assert check(problem, res.allocation).feasible


def test_descent_rounds_is_what_the_auction_holds() -> None:
    assert descent_rounds(50, 1) == 51
    assert descent_rounds(50, 1, bid_at_zero=False) == 50
    assert descent_rounds(1e300, 1e-300) == 2**63
    for umax, eps in [(4, 1), (4, 0.5), (4, 3), (7, 10), (50, 0.3)]:
        # T1 (1,000 robots, utility 1) can afford a bundle only at salary 0, so the auction
        # descends all the way whatever T0 does
        problem = Problem.from_arrays(np.ones((2, 1), bool), np.array([[1], [1000]]), [umax, 1])
        for bid_at_zero in (True, False):
            res, engine = run(
                problem, "sda-m", eps_dec=eps, end="at-floor", bid_at_zero=bid_at_zero
            )
            assert res.extras["ended"] == "salaries reached zero"
            held = len(res.extras["trace"])
            assert held == descent_rounds(umax, eps, bid_at_zero=bid_at_zero)
            params = SdaParams(eps_dec=eps, bid_at_zero=bid_at_zero)
            assert engine.stats().rounds >= min_engine_rounds(umax, params)


def test_params_classes() -> None:
    assert SdaM.Params is SdaParams and SdaSco.Params is SdaScoParams
    assert issubclass(SdaScoParams, SdaParams)
    assert SdaParams().end == "exhausted"
    assert "max_coalitions" not in SdaM.describe()["params"]


# ---------------------------------------------------------------------------- coalition bids
def _evaluated_by_hand(problem: Problem, trace: list[dict[str, Any]]) -> tuple[int, int]:
    """Coalitions the active tasks evaluate over the trace, and their bytes, from the problem:
    ``C(c_j, n_j)`` per round for every task not yet staffed or stuck, ``c_j`` the unsold
    robots offering a service the task needs."""
    sold: set[int] = set()
    done: set[int] = set()
    count = nbytes = 0
    for rec in trace:
        for j in range(problem.n_tasks):
            if j in done:
                continue
            needs = np.flatnonzero(problem.requirements[j])
            c = sum(
                1
                for r in range(problem.n_robots)
                if r not in sold and problem.capability[r, needs].any()
            )
            k = int(problem.requirements[j].sum())
            combos = math.comb(c, k) if k <= c else 0
            count += combos
            nbytes += combos * (COALITION.size() + k * COALITION.item_size)
        for j, robots in rec["bought"].items():
            sold.update(robots)
            done.add(j)
        done.update(rec["stuck"])
    return count, nbytes


@settings(max_examples=25, deadline=None)
@given(small_missions(), st.sampled_from(["exhausted", "at-floor"]))
def test_evaluated_coalitions_travel_and_change_nothing_else(
    case: tuple[Problem, str, int], end: str
) -> None:
    problem, policy, seed = case
    a, ea = run(problem, "sda-sco", seed=seed, tie_break=policy, end=end)
    b, eb = run(
        problem, "sda-sco", seed=seed, tie_break=policy, end=end, coalition_bids="evaluated"
    )
    assert a.extras["trace"] == b.extras["trace"]
    assert a.allocation.task.tolist() == b.allocation.task.tolist()
    assert ea.stats().rounds == eb.stats().rounds
    count, nbytes = _evaluated_by_hand(problem, b.extras["trace"])
    assert b.extras["coalitions_sent"] == count
    assert eb.stats().messages_by_type.get(COALITION.name, 0) == count
    assert eb.stats().bytes == ea.stats().bytes + nbytes
    assert a.extras["coalitions_sent"] == 0


def test_evaluated_coalitions_respect_max_coalitions() -> None:
    problem = generate(14, 15, 2, 1, seed=1)
    res, engine = run(problem, "sda-sco", max_coalitions=3, coalition_bids="evaluated")
    searches = res.extras["auction_rounds"] * problem.n_tasks
    assert 0 < res.extras["coalitions_sent"] <= 3 * searches
    assert engine.stats().messages_by_type[COALITION.name] == res.extras["coalitions_sent"]


@given(st.lists(st.integers(0, 2**64 - 1), min_size=0, max_size=40), st.integers(1, 4))
def test_popcount_table_equals_the_bit_count_of_every_word(words: list[int], cols: int) -> None:
    """The byte-table popcount (numpy < 2.0) counts what int.bit_count counts, in any shape."""
    from coalform.algorithms.bundles import _popcount_table, popcount

    arr = np.array(words * cols, dtype=np.uint64).reshape(cols, len(words))
    expect = [[w.bit_count() for w in words]] * cols
    assert _popcount_table(arr).tolist() == expect
    assert popcount(arr).tolist() == expect
    assert _popcount_table(arr[:, ::2]).tolist() == [row[::2] for row in expect]

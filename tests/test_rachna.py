"""RACHNA and RACHNA_dt: hand-worked auctions step by step, termination, properties."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from coalform.algorithms import create, get
from coalform.algorithms.bundles import cheapest_coalition, matching_assignment, matching_bundle
from coalform.algorithms.rachna import (
    BID,
    COMMIT,
    HIRE,
    JOINED,
    LISTING,
    PHASES_PER_ROUND,
    REGISTER,
    REQUEST,
    RESERVE,
    SALARY,
    Auction,
    BidTrace,
    HireTrace,
    RachnaParams,
    round_bound,
)
from coalform.allocation import check
from coalform.errors import InvalidParameterError
from coalform.network.engine import Engine
from coalform.outcome import Status
from coalform.pipeline import solve
from coalform.problem import Problem, generate
from strategies import arbitrary_problems

PHASES = PHASES_PER_ROUND["atomic"]


def problem(cap: list[list[int]], req: list[list[int]], util: list[int]) -> Problem:
    return Problem.from_arrays(np.array(cap, dtype=bool), np.array(req), util)


def auction(p: Problem, eps: float = 1.0, **kw: Any) -> Auction:
    eng = Engine(n_robots=p.n_robots, n_tasks=p.n_tasks, n_services=p.service_types)
    params = RachnaParams(eps_inc=eps, trace=kw.pop("trace", True), **kw)
    return Auction(p, params, engine=eng, rng=np.random.default_rng(kw.pop("seed", 1)))


# ------------------------------------------------------------------ hand-worked auctions
def test_acceptance_rejection_and_salary_rise() -> None:
    # two identical robots, two one-robot tasks worth 5 and 3
    auc = auction(problem([[1], [1]], [[1], [1]], [5, 3]))
    t = auc.step()
    assert t is not None
    assert t.requests == ((0, 0, 1), (1, 0, 1))
    # both want robot 0 (salary 0, lowest index) at 0 + eps; surplus 5-1 and 3-1
    assert t.bids == (BidTrace(0, 0, (0,), (1.0,), 4.0), BidTrace(1, 0, (0,), (1.0,), 2.0))
    assert t.accepted == ((0, 0),) and t.rejected == ((1, 0),)
    assert t.hires == (HireTrace(robot=0, task=0, service=0, salary=1.0, left=-1),)
    assert auc.salaries.tolist() == [1.0, 0.0]
    # the rejected task rebids: robot 1 is now the cheapest
    t = auc.step()
    assert t is not None
    assert t.requests == ((1, 0, 1),)
    assert t.bids == (BidTrace(1, 0, (1,), (1.0,), 2.0),)
    assert t.hires == (HireTrace(1, 1, 0, 1.0, -1),)
    t = auc.step()
    assert t is not None and t.requests == () and t.bids == () and auc.finished
    alloc = auc.allocation()
    assert alloc.task.tolist() == [0, 1] and alloc.service.tolist() == [0, 0]
    assert auc.engine.round == 1 + 3 * PHASES


def test_outbidding_rebidding_and_retirement() -> None:
    # one robot, two tasks worth 3 and 2: a bidding war up to the smaller utility
    auc = auction(problem([[1]], [[1], [1]], [3, 2]))
    t = auc.step()
    assert t is not None and t.accepted == ((0, 0),) and t.rejected == ((1, 0),)
    # task 1 outbids at salary 1 + eps = 2 (its whole utility: surplus 0)
    t = auc.step()
    assert t is not None
    assert t.bids == (BidTrace(1, 0, (0,), (2.0,), 0.0),)
    assert t.hires == (HireTrace(0, 1, 0, 2.0, left=0),)
    # task 0 was told, rebids 3 = its utility
    t = auc.step()
    assert t is not None
    assert t.requests == ((0, 0, 1),)
    assert t.bids == (BidTrace(0, 0, (0,), (3.0,), 0.0),)
    assert t.hires == (HireTrace(0, 0, 0, 3.0, left=1),)
    # task 1 cannot pay 4 > 2 and holds nothing: it retires; no bid ends the auction
    t = auc.step()
    assert t is not None and t.bids == () and t.retired == (1,) and t.withdrawals == ()
    assert auc.finished and not auc.round_cap_hit
    assert auc.allocation().task.tolist() == [0]
    assert auc.salaries.tolist() == [3.0]


def test_withdrawal_releases_robots() -> None:
    # task 0 needs both robots for 3; task 1 needs one robot for 10
    auc = auction(problem([[1], [1]], [[2], [1]], [3, 10]))
    t = auc.step()
    assert t is not None
    assert t.bids == (BidTrace(0, 0, (0, 1), (1.0, 1.0), 1.0), BidTrace(1, 0, (0,), (1.0,), 9.0))
    assert t.accepted == ((1, 0),) and t.rejected == ((0, 0),)  # best surplus first
    t = auc.step()
    assert t is not None
    # robot 1 (salary 0) is cheaper than robot 0 (salary 1); 1 + 2 = 3 fits the utility
    assert t.bids == (BidTrace(0, 0, (1, 0), (1.0, 2.0), 0.0),)
    assert set(t.hires) == {HireTrace(1, 0, 0, 1.0, -1), HireTrace(0, 0, 0, 2.0, left=1)}
    t = auc.step()  # task 1 lost robot 0 and takes robot 1 back at 2
    assert t is not None
    assert t.bids == (BidTrace(1, 0, (1,), (2.0,), 8.0),)
    assert t.hires == (HireTrace(1, 1, 0, 2.0, left=0),)
    t = auc.step()  # task 0 holds robot 0 (paid 2) and would need 3 more: 5 > 3
    assert t is not None and t.bids == () and t.withdrawals == ((0, (0,)),)
    assert not auc.finished  # a withdrawal is not the end
    assert auc.r_task.tolist() == [-1, 1] and auc.salaries.tolist() == [2.0, 2.0]
    t = auc.step()  # the whole bundle now costs 6 > 3: task 0 retires, the auction ends
    assert t is not None and t.retired == (0,) and auc.finished
    assert auc.allocation().task.tolist() == [-1, 1]


def test_multi_service_robot_one_salary_and_declined_offer() -> None:
    # both robots offer services 0 and 1; task 0 needs service 0 (worth 5), task 1 service 1 (9)
    auc = auction(problem([[1, 1], [1, 1]], [[1, 0], [0, 1]], [5, 9]))
    t = auc.step()
    assert t is not None
    # both service agents rank robot 0 first, so each accepts its only bid for robot 0 ...
    assert set(t.accepted) == {(0, 0), (1, 1)} and t.rejected == ()
    # ... and the robot takes the better offer (surplus 8 > 4), declining the other
    assert t.hires == (HireTrace(0, 1, 1, 1.0, -1),) and t.declined == ((0, 0),)
    # the robot told both its service agents: one salary everywhere
    assert auc.s_ticks[:, 0].tolist() == [1, 1]
    t = auc.step()
    assert t is not None and t.bids == (BidTrace(0, 0, (1,), (1.0,), 4.0),)
    auc.run()
    a = auc.allocation()
    assert a.task.tolist() == [1, 0] and a.service.tolist() == [1, 0]
    assert check(auc.problem, a).utility == 14


def test_task_never_picks_one_robot_for_two_services() -> None:
    # one robot with both services; the task needs one of each: it cannot bid at all
    auc = auction(problem([[1, 1]], [[1, 1]], [10]))
    t = auc.step()
    assert t is not None and t.bids == () and t.retired == (0,) and auc.finished
    # with a second robot it takes one robot per service
    auc = auction(problem([[1, 1], [1, 1]], [[1, 1]], [10]))
    t = auc.step()
    assert t is not None
    assert t.bids == (BidTrace(0, 0, (0,), (1.0,), 8.0), BidTrace(0, 1, (1,), (1.0,), 8.0))
    auc.run()
    assert sorted(auc.allocation().service.tolist()) == [0, 1]


def test_message_accounting_of_one_round() -> None:
    p = problem([[1], [1]], [[1], [1]], [5, 3])
    eng = Engine(n_robots=2, n_tasks=2, n_services=1)
    auc = Auction(p, RachnaParams(), engine=eng, rng=np.random.default_rng(0))
    auc.step()
    st_ = eng.stats()
    by = st_.bytes_by_type
    assert by[REGISTER.name] == 2 * (12 + 4 + 8)
    assert by[REQUEST.name] == 2 * (12 + 4 + 4)
    assert by[LISTING.name] == 2 * (12 + 4 + 2 * (4 + 8))  # full listings: both robots
    assert by[BID.name] == 2 * (12 + 8 + 4 + 4 + (4 + 4 + 8))
    assert by[HIRE.name] == 12 + 4 + 4 + 8 + 8 + 4
    assert by[RESERVE.name] == 12 + 4 + 8  # atomic acceptance: reserve, then commit
    assert by[COMMIT.name] == 12
    assert by[JOINED.name] == 12 + 4 + 8
    assert by[SALARY.name] == 12 + 8
    assert st_.bytes == sum(by.values())
    assert st_.messages == 2 + 2 + 2 + 2 + 1 + 1 + 1 + 1 + 1
    assert st_.rounds == 1 + PHASES


# ------------------------------------------------------------------ termination
def test_adversarial_many_tasks_few_multi_service_robots() -> None:
    # 40 rich tasks all needing the same three all-service robots
    rng = np.random.default_rng(5)
    req = np.zeros((40, 3), dtype=np.int64)
    req[np.arange(40), rng.integers(0, 3, 40)] = 1
    req[::3, 0] += 1
    p = Problem.from_arrays(np.ones((3, 3), bool), req, rng.integers(40, 51, 40))
    for eps in (1.0, 0.25):
        auc = auction(p, eps)
        auc.run()
        assert auc.finished and not auc.round_cap_hit
        assert auc.rounds <= round_bound(p, eps)
        res = check(p, auc.allocation())
        assert res.feasible and res.utility > 0
        assert auc.salaries.max() <= p.utilities.max()


def test_unstaffable_tasks_do_not_stall() -> None:
    # task 0 needs a service nobody has; task 1 more robots than exist; task 2 is fine
    p = problem([[1, 0], [1, 0]], [[0, 1], [3, 0], [1, 0]], [50, 50, 2])
    out = solve(p, "rachna-dt")
    assert out.status is Status.OK and out.utility == 2 and not out.round_cap_hit


def test_round_cap_is_reported() -> None:
    p = generate(40, 25, 3, 2, seed=4)
    out = solve(p, "rachna-dt", params={"max_auction_rounds": 2})
    assert out.round_cap_hit and out.status in (Status.OK, Status.NO_ASSIGNMENT)
    algo = create("rachna-dt", {"max_auction_rounds": "2"})
    eng = Engine(n_robots=p.n_robots, n_tasks=p.n_tasks, n_services=p.service_types)
    res = algo.run(p, engine=eng, rng=np.random.default_rng(0))
    assert res.round_cap_hit and "round cap" in res.message and res.extras["auction_rounds"] == 2


def test_eps_limitation_rachna_vs_rachna_dt() -> None:
    # a 3-robot task worth 2: |S| * 1 = 3 > 2 prices it out of RACHNA, not out of RACHNA_dt
    p = problem([[1], [1], [1]], [[3]], [2])
    assert solve(p, "rachna").status is Status.NO_ASSIGNMENT
    assert solve(p, "rachna-dt").utility == 2


# ------------------------------------------------------------------ parameters
def test_parameters() -> None:
    assert create("rachna").params.eps_inc == 1.0
    assert create("rachna", {"eps_inc": "0.5"}).params.eps_inc == 0.5
    assert create("rachna-dt").params.eps_inc is None
    p = generate(20, 25, 2, 1, seed=3)
    eng = Engine(n_robots=20, n_tasks=p.n_tasks, n_services=2)
    res = create("rachna-dt").run(p, engine=eng, rng=np.random.default_rng(0))
    assert res.extras["eps_inc"] == pytest.approx(1 / 20)
    for bad in ("0", "-1", "inf"):
        with pytest.raises(InvalidParameterError):
            create("rachna", {"eps_inc": bad})
    with pytest.raises(InvalidParameterError):
        create("rachna-dt", {"listing": "some"})
    assert get("rachna-dt").describe()["params"]["eps_inc"]["default"] is None


# ------------------------------------------------------------------ properties
problems = functools.partial(
    arbitrary_problems, max_robots=8, max_services=3, max_tasks=6, max_count=2, max_utility=12
)


@given(problems(), st.sampled_from([1.0, 0.5, 0.2]), st.sampled_from(["index", "random"]))
def test_auction_invariants(p: Problem, eps: float, tie: str) -> None:
    auc = auction(p, eps, tie_break=tie, trace=False)
    auc.run()
    assert auc.finished and not auc.round_cap_hit and auc.rounds <= round_bound(p, eps)
    # one salary per robot, the same at every service agent it is listed with
    known = auc.s_known
    assert np.array_equal(known, p.capability.T)
    assert (auc.s_ticks[known] == np.broadcast_to(auc.r_ticks, known.shape)[known]).all()
    # the task agents' member lists agree with the robots' own employers
    assert np.array_equal(auc.t_holder, auc.r_task)
    # no task pays more than its utility; no robot earns more than the richest task
    assert (auc.t_committed <= auc.t_budget).all()
    assert (auc.r_ticks <= auc.t_budget.max()).all()
    res = check(p, auc.allocation())
    assert res.feasible and res.tasks_complete == int(auc.complete.sum())


@given(problems(), st.sampled_from(["rachna", "rachna-dt"]), st.integers(0, 3))
def test_solve_allocations_pass_the_checker(p: Problem, name: str, seed: int) -> None:
    out = solve(p, name, seed=seed)
    assert out.status in (Status.OK, Status.NO_ASSIGNMENT), out.message
    assert not out.round_cap_hit
    assert out.allocation is not None and check(p, out.allocation).feasible


@given(problems(), st.sampled_from([1.0, 0.25]))
def test_prefix_listing_gives_the_same_auction(p: Problem, eps: float) -> None:
    runs = {}
    for listing in ("full", "prefix"):
        auc = auction(p, eps, listing=listing)
        auc.run()
        runs[listing] = (auc, auc.engine.stats())
    (full, sf), (pre, sp) = runs["full"], runs["prefix"]
    assert full.history == pre.history
    assert np.array_equal(full.allocation().task, pre.allocation().task)
    assert sp.bytes <= sf.bytes and sp.messages == sf.messages


def test_generated_missions_heterogeneous_and_homogeneous() -> None:
    for S, k in ((4, 4), (6, 3), (1, 1)):
        p = generate(60, 10, S, k, seed=S + k)
        out = solve(p, "rachna-dt", seed=1)
        assert out.status is Status.OK and not out.round_cap_hit
        assert out.percent_utility is not None and out.percent_utility >= 80
        assert out.allocation is not None and check(p, out.allocation).feasible


def test_reproducible_from_seed() -> None:
    p = generate(40, 25, 4, 2, seed=9)
    a = solve(p, "rachna-dt", params={"tie_break": "random"}, seed=3)
    b = solve(p, "rachna-dt", params={"tie_break": "random"}, seed=3)
    assert a.allocation is not None and b.allocation is not None
    assert np.array_equal(a.allocation.task, b.allocation.task)
    assert (a.communication_bytes, a.rounds) == (b.communication_bytes, b.rounds)


def test_end_rule_no_bids_stops_at_the_withdrawal_round() -> None:
    p = problem([[1], [1]], [[2], [1]], [3, 10])
    auc = auction(p, end="no-bids")
    auc.run()
    assert auc.rounds == 4 and auc.history[-1].withdrawals == ((0, (0,)),)
    assert not auc.t_retired[0]  # it never got the extra round
    quiet = auction(p)
    quiet.run()
    assert quiet.rounds == 5 and quiet.t_retired[0]
    assert np.array_equal(auc.allocation().task, quiet.allocation().task)


@given(problems(), st.sampled_from([1.0, 0.5]))
def test_termination_argument_holds_round_by_round(p: Problem, eps: float) -> None:
    # the proof of round_bound: salaries never fall, and every round with a bid hires someone
    auc = auction(p, eps)
    before = auc.r_ticks.copy()
    while not auc.finished:
        t = auc.step()
        assert t is not None
        assert (auc.r_ticks >= before).all()
        if t.bids:
            assert t.hires
            assert int((auc.r_ticks - before).sum()) == len(t.hires)
        elif not auc.finished:
            assert t.withdrawals
        before = auc.r_ticks.copy()


# ------------------------------------------------------------------ issue 17: bundles whole
@st.composite
def achievable_problems(
    draw: st.DrawFn, *, max_robots: int = 9, max_services: int = 3, max_tasks: int = 3
) -> Problem:
    """A small mission all of whose tasks can be staffed at once: requirements are read off a
    random assignment of robots (each performing one of its services) to tasks."""
    n = draw(st.integers(1, max_robots))
    S = draw(st.integers(1, max_services))
    m = draw(st.integers(1, max_tasks))
    cap = np.array(
        draw(st.lists(st.lists(st.booleans(), min_size=S, max_size=S), min_size=n, max_size=n)),
        dtype=bool,
    )
    cap[np.arange(n), draw(st.lists(st.integers(0, S - 1), min_size=n, max_size=n))] = True
    owner = np.array(draw(st.lists(st.integers(-1, m - 1), min_size=n, max_size=n)))
    owner[: min(n, m)] = np.arange(min(n, m))  # every task gets at least one robot
    m = min(n, m)
    req = np.zeros((m, S), dtype=np.int64)
    for r in np.flatnonzero(owner >= 0):
        services = np.flatnonzero(cap[r])
        req[owner[r], services[draw(st.integers(0, len(services) - 1))]] += 1
    util = draw(st.lists(st.integers(1, 30), min_size=m, max_size=m))
    return Problem.from_arrays(cap, req, util)


def test_issue_17_failing_case_is_staffed() -> None:
    # one task needing all ten robots ({1: 1, 2: 3, 3: 4, 4: 2}, utility 24)
    p = generate(10, 10, 5, 2, seed=5)
    out = solve(p, "rachna-dt")
    assert out.status is Status.OK and out.tasks_complete == 1 and out.percent_utility == 100
    # the earlier rules (greedy pick, per-service acceptance) miss the bundle that exists
    old = solve(p, "rachna-dt", params={"pick": "greedy", "acceptance": "per-service"})
    assert old.status is Status.NO_ASSIGNMENT


def test_matching_pick_finds_what_greedy_misses() -> None:
    # robot 0 offers services 0 and 1, robot 1 services 0 and 2; the task needs 0 and 1.
    # Greedy (service 0 first, robot 0 ranks first) takes robot 0 for service 0 and finds
    # nobody for service 1; the matching swaps them
    p = problem([[1, 1, 0], [1, 0, 1]], [[1, 1, 0]], [10])
    greedy = auction(p, pick="greedy")
    t = greedy.step()
    assert t is not None and t.bids == () and t.retired == (0,)
    auc = auction(p)
    t = auc.step()
    assert t is not None
    assert t.bids == (BidTrace(0, 0, (1,), (1.0,), 8.0), BidTrace(0, 1, (0,), (1.0,), 8.0))
    auc.run()
    assert auc.allocation().service.tolist() == [1, 0]


def test_atomic_acceptance_cancels_a_bundle_not_reserved_whole() -> None:
    # task 0 (worth 9) needs robots of services 0 and 1; task 1 (worth 20) one robot of
    # service 1. Robot 1 (service 1 only) is the cheapest for both; it reserves for task 1
    # (better surplus), so task 0's bundle is cancelled whole: robot 0 stays free.
    p = problem([[1, 0], [0, 1], [0, 1]], [[1, 1], [0, 1]], [9, 20])
    auc = auction(p)
    t = auc.step()
    assert t is not None
    assert set(t.reserved) == {(0, 0), (1, 1)} and t.cancelled == (0,)
    assert t.hires == (HireTrace(1, 1, 1, 1.0, -1),)
    assert auc.r_task.tolist() == [-1, 1, -1]
    # per-service acceptance lets task 0 keep robot 0 alone (part of a bundle)
    per = auction(p, acceptance="per-service")
    t = per.step()
    assert t is not None and {h.robot for h in t.hires} == {0, 1}
    assert per.partial.tolist() == [True, False]
    for a in (auc, per):
        a.run()
        assert a.allocation().task.tolist() == [0, 1, 0]


@given(achievable_problems(max_tasks=1), st.sampled_from(["index", "random"]))
def test_single_task_achievable_mission_is_staffed(p: Problem, tie: str) -> None:
    out = solve(p, "rachna-dt", params={"tie_break": tie})
    assert out.status is Status.OK and out.tasks_complete == 1, out.message


@given(
    st.one_of(achievable_problems(), problems()),
    st.sampled_from([None, 1.0, 0.5]),
    st.sampled_from(["index", "random"]),
)
def test_no_task_ever_gains_or_ends_with_part_of_a_bundle(
    p: Problem, eps: float | None, tie: str
) -> None:
    auc = auction(p, eps if eps is not None else 1 / p.n_robots, tie_break=tie)
    while not auc.finished:
        t = auc.step()
        assert t is not None
        # every task that bid gained all the robots it bid for, or none of them
        bid = {b.task: 0 for b in t.bids}
        for b in t.bids:
            bid[b.task] += len(b.robots)
        joined: dict[int, int] = {}
        for h in t.hires:
            joined[h.task] = joined.get(h.task, 0) + 1
        assert all(joined.get(j, 0) in (0, size) for j, size in bid.items())
        assert set(t.cancelled) == {j for j, size in bid.items() if joined.get(j, 0) == 0}
    assert not auc.round_cap_hit and not auc.partial.any()


@given(achievable_problems(max_robots=10, max_tasks=4))
def test_achievable_missions_all_staffed_by_rachna_dt(p: Problem) -> None:
    out = solve(p, "rachna-dt")
    assert out.status is Status.OK and not out.round_cap_hit
    assert out.allocation is not None and check(p, out.allocation).feasible


# ------------------------------------------------------------------ references for the picks
def reference_greedy_pick(auc: Auction, j: int, need: np.ndarray) -> list[tuple[int, int]] | None:
    """Task ``j``'s per-service pick, agent by agent: ``[(service, robot)]`` or None if short.

    Each service agent ranks its robots by its own records (salary, services, index); the
    task walks the services in ascending order and takes the first robots it neither holds
    nor already picked.
    """
    picked: list[tuple[int, int]] = []
    taken: set[int] = set()
    for s in range(auc.S):
        if need[s] <= 0:
            continue
        ranking = sorted(
            (int(auc.s_ticks[s, r]), int(auc.s_services[s, r]), r)
            for r in range(auc.n)
            if auc.s_known[s, r]
        )
        got = 0
        for _, _, r in ranking:
            if got == need[s]:
                break
            if auc.t_holder[r] == j or r in taken:
                continue
            picked.append((s, r))
            taken.add(r)
            got += 1
        if got < need[s]:
            return None
    return picked


def reference_cheapest_cost(auc: Auction, j: int, need: np.ndarray) -> int | None:
    """Least total salary (in eps steps) of a bundle staffing task ``j``'s open slots."""
    services = np.flatnonzero(need > 0)
    cands = np.flatnonzero(auc.s_known[services].any(axis=0) & (auc.t_holder != j))
    cap = auc.s_known[services][:, cands].T
    members, _, _ = cheapest_coalition(cap, need[services], auc.r_ticks[cands].astype(float))
    return None if members is None else int(auc.r_ticks[cands[members]].sum())


def _bids_of(t: Any) -> dict[int, list[tuple[int, int, float]]]:
    out: dict[int, list[tuple[int, int, float]]] = {}
    for b in t.bids:
        out.setdefault(b.task, []).extend(
            (b.service, r, p) for r, p in zip(b.robots, b.prices, strict=True)
        )
    return out


@given(problems(), st.sampled_from([1.0, 0.25]), st.sampled_from(["full", "prefix"]))
def test_vectorised_greedy_pick_agrees_with_the_per_agent_reference(
    p: Problem, eps: float, listing: str
) -> None:
    auc = auction(p, eps, pick="greedy", listing=listing)
    while not auc.finished:
        need = auc.t_req - auc.t_count
        need[auc.t_retired] = 0
        committed, budget = auc.t_committed.copy(), auc.t_budget
        asking = [j for j in range(auc.m) if need[j].sum() > 0]
        ref = {j: reference_greedy_pick(auc, j, need[j]) for j in asking}
        ticks = auc.r_ticks.copy()
        t = auc.step()
        assert t is not None
        bids = _bids_of(t)
        for j in asking:
            pick = ref[j]
            price = None if pick is None else sum(int(ticks[r]) + 1 for _, r in pick)
            if pick is None or committed[j] + price > budget[j]:
                assert j not in bids
            else:
                assert sorted((s, r) for s, r, _ in bids[j]) == sorted(pick)


@given(problems(), st.sampled_from([1.0, 0.25]), st.sampled_from(["full", "prefix"]))
def test_matching_pick_is_a_cheapest_complete_bundle(p: Problem, eps: float, listing: str) -> None:
    auc = auction(p, eps, listing=listing)
    while not auc.finished:
        need = auc.t_req - auc.t_count
        need[auc.t_retired] = 0
        committed, budget = auc.t_committed.copy(), auc.t_budget
        asking = [j for j in range(auc.m) if need[j].sum() > 0]
        ref = {j: reference_cheapest_cost(auc, j, need[j]) for j in asking}
        t = auc.step()
        assert t is not None
        bids = _bids_of(t)
        for j in asking:
            cost = ref[j]
            if cost is None or committed[j] + cost + need[j].sum() > budget[j]:
                assert j not in bids
                continue
            parts = bids[j]
            assert sum(round(pr / eps) - 1 for _, _, pr in parts) == cost
            # a valid staffing: each robot offers the service it is bid for, counts match
            assert all(p.capability[r, s] for s, r, _ in parts)
            assert np.array_equal(
                np.bincount([s for s, _, _ in parts], minlength=p.service_types), need[j]
            )


@given(problems(max_tasks=1), st.integers(0, 2**32 - 1))
def test_matching_assignment_with_costs_is_cheapest(p: Problem, seed: int) -> None:
    cap, need = p.capability, p.requirements[0].astype(np.int64)
    cost = np.random.default_rng(seed).integers(0, 4, p.n_robots).astype(float)
    found = matching_assignment(cap, need, cost)
    members, _, _ = cheapest_coalition(cap, need, cost)
    assert (found is None) == (members is None)
    if found is not None and members is not None:
        got, roles = found
        assert cost[got].sum() == cost[members].sum()
        assert all(cap[got, roles]) and np.array_equal(
            np.bincount(roles, minlength=len(need)), need
        )
        bundle = matching_bundle(cap, need, cost)
        assert bundle is not None and np.array_equal(bundle, got)


# ------------------------------------------------------------------ issue 12 and 15: parameters
def test_tiny_eps_is_refused_up_front_with_the_reason() -> None:
    p = generate(10, 10, 5, 2, seed=5)
    for name in ("rachna", "rachna-dt"):
        with pytest.raises(InvalidParameterError, match=r"2\*\*53.*use eps_inc >="):
            solve(p, name, params={"eps_inc": 1e-300})
    with pytest.raises(InvalidParameterError):
        Auction(
            p,
            RachnaParams(eps_inc=1e-300),
            engine=Engine(n_robots=10, n_tasks=1, n_services=5),
            rng=np.random.default_rng(0),
        )
    assert solve(p, "rachna-dt", params={"eps_inc": 1e-6}).status is Status.OK


def test_numeric_parameters_are_checked() -> None:
    for bad in (
        {"eps_inc": "nan"},
        {"eps_inc": "-inf"},
        {"max_rounds": "0"},
        {"max_auction_rounds": "-1"},
        {"max_rounds": str(2**53 + 1)},
        {"pick": "best"},
        {"acceptance": "some"},
    ):
        with pytest.raises(InvalidParameterError):
            create("rachna-dt", bad)
    assert create("rachna", {"max_auction_rounds": "0"}).params.max_auction_rounds == 0


@pytest.mark.parametrize("acceptance", ["atomic", "per-service"])
def test_max_rounds_counts_engine_rounds(acceptance: str) -> None:
    p = generate(40, 25, 3, 2, seed=4)
    free = solve(p, "rachna-dt", params={"acceptance": acceptance})
    phases = PHASES_PER_ROUND[acceptance]
    cap = 1 + 3 * phases + 2  # registration, three auction rounds, part of a fourth
    out = solve(p, "rachna-dt", params={"acceptance": acceptance, "max_rounds": cap})
    assert out.round_cap_hit and out.rounds == 1 + 3 * phases <= cap < free.rounds
    assert "engine-round cap" in out.message
    enough = solve(p, "rachna-dt", params={"acceptance": acceptance, "max_rounds": free.rounds})
    assert not enough.round_cap_hit and enough.rounds == free.rounds


def test_trace_extras_are_json() -> None:
    import json

    p = problem([[1], [1]], [[1], [1]], [5, 3])
    algo = create("rachna", {"trace": "true"})
    eng = Engine(n_robots=2, n_tasks=2, n_services=1)
    res = algo.run(p, engine=eng, rng=np.random.default_rng(0))
    trace = json.loads(json.dumps(res.extras))["trace"]
    assert trace[0]["bids"][0]["robots"] == [0] and trace[-1]["bids"] == []

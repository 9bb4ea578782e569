"""RACHNA and RACHNA_dt: hand-worked auctions step by step, termination, properties."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from coalform.algorithms import create, get
from coalform.algorithms.rachna import (
    BID,
    CANCEL,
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
from coalform.problem import Problem, generate
from coalform.solve import solve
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

"""GRAPE: Nash stability under every policy (independent checker), hand-checked tiny cases,
the mutex, multi-hop runs, applicability, the copy-on-write beliefs against plain copies, what
each policy guarantees (marginal: stable means exact; open: exact from the void), grape-paper,
the parameters' ranges, the declared work; and the stability checker itself."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from coalform.algorithms import create
from coalform.algorithms.grape import STATE, Grape, GrapeParams, _GrapeRun
from coalform.cli import app
from coalform.errors import InvalidParameterError
from coalform.network import Engine, parse_topology
from coalform.pipeline import solve
from coalform.problem import Problem, generate
from coalform.problem.io import save_problem
from coalform.stability import is_nash_stable, member_reward, nash_deviations

POLICIES = [(j, r) for j in ("any", "open") for r in ("equal-share", "marginal")]


def one_service(sizes: list[int], utils: list[int], robots: int) -> Problem:
    return Problem.from_arrays(np.ones((robots, 1), bool), np.array(sizes)[:, None], utils)


def run(problem: Problem, topology: str = "complete", seed: int = 0, **params: object):
    return solve(problem, "grape", params=params, seed=seed, topology=topology)


# ---------------------------------------------------------------- the property test
@settings(max_examples=20, deadline=None)
@given(
    n=st.integers(10, 40),
    percent=st.sampled_from([10, 20, 34, 50]),
    gen_seed=st.integers(0, 10_000),
    topology=st.sampled_from(["complete", "ring", "small-world:4,0.3"]),
)
def test_partitions_are_nash_stable_under_every_policy(
    n: int, percent: int, gen_seed: int, topology: str
) -> None:
    problem = generate(n, percent, 1, 1, seed=gen_seed)
    for join, reward in POLICIES:
        out = run(problem, topology, seed=gen_seed, join=join, reward=reward)
        assert out.status.value in ("ok", "no_assignment") and not out.round_cap_hit
        assert out.message == "Nash stable"
        task = out.allocation.task
        assert nash_deviations(problem, task, reward=reward, join=join) == []
        assigned = task != -1
        assert (out.allocation.service[assigned] == 0).all()
        assert (out.allocation.service[~assigned] == -1).all()


# ---------------------------------------------------------------- hand-checked cases
def test_two_robots_one_task_by_hand() -> None:
    # round 0: both void robots join, the mutex keeps one move; round 1: the other joins;
    # round 2: nobody moves, all satisfied -> stop. 2 robots x 3 rounds broadcasts.
    out = run(one_service([2], [10], 2))
    assert out.allocation.task.tolist() == [0, 0] and out.utility == 10
    assert out.rounds == 3 and out.messages == 6 and out.transmissions == 6
    assert STATE.size(2) == 12 + 4 + 8 + 4 + 2 * 4
    assert out.communication_bytes == 6 * 36 and out.bytes_by_kind == {"robot": 216}


def test_policies_differ_as_documented() -> None:
    # task 0: u=50, needs 1; task 1: u=10, needs 1; two robots.
    p = one_service([1, 1], [50, 10], 2)
    # equal-share + any: the second robot prefers sharing task 0 (50/e = 18.4 > 10)
    any_eq = run(p)
    assert sorted(any_eq.allocation.task.tolist()) == [0, 0] and any_eq.utility == 50
    assert 50 * math.exp(-1) > 10
    # open: task 0 is full, so the second robot takes task 1
    assert sorted(run(p, join="open").allocation.task.tolist()) == [0, 1]
    # marginal: joining task 0 would lower its reward (50*2/e - 50 < 0)
    assert sorted(run(p, reward="marginal").allocation.task.tolist()) == [0, 1]


def test_marginal_reward_leaves_surplus_robots_void() -> None:
    p = one_service([1], [10], 3)
    assert sorted(run(p).allocation.task.tolist()) == [0, 0, 0]  # equal-share never leaves
    for params in ({"reward": "marginal"}, {"join": "open"}):
        task = run(p, **params).allocation.task
        assert sorted(task.tolist()) == [-1, -1, 0]


def test_ties_do_not_move_a_robot() -> None:
    p = one_service([1, 1], [10, 10], 1)
    out = run(p)
    assert out.allocation.task.tolist() == [0]  # lowest index among equals, then stays
    assert out.rounds == 2


def test_mutex_accepts_one_move_per_round_on_the_complete_network() -> None:
    p = one_service([6], [30], 6)
    for cap in (1, 2, 4):
        out = run(p, max_rounds=cap)
        assert out.round_cap_hit and out.rounds == cap
        assert int((out.allocation.task != -1).sum()) == cap
    full = run(p)
    assert full.rounds == 7 and not full.round_cap_hit and full.utility == 30


def test_multi_hop_path_takes_longer_and_counts_every_broadcast() -> None:
    p = one_service([3, 2], [20, 30], 5)
    complete, path = run(p), run(p, "path")
    assert path.rounds > complete.rounds
    for out in (complete, path):
        assert out.messages == 5 * out.rounds  # every robot broadcasts once per round
        assert out.communication_bytes == out.messages * STATE.size(5)
        assert is_nash_stable(p, out.allocation.task)


def test_not_applicable_with_several_service_types() -> None:
    p = generate(20, 20, 2, 2, seed=1)
    reason = Grape().not_applicable(p)
    assert reason is not None and "one service type" in reason
    out = solve(p, "grape")
    assert out.status.value == "not_applicable" and not out.success and out.message == reason
    assert Grape().not_applicable(generate(20, 20, 1, 1, seed=1)) is None


def test_parameters_are_validated() -> None:
    with pytest.raises(InvalidParameterError, match="join"):
        create("grape", {"join": "closed"})
    with pytest.raises(InvalidParameterError, match="reward"):
        create("grape", {"reward": "greedy"})
    with pytest.raises(InvalidParameterError, match="max_rounds"):
        create("grape", {"max_rounds": "0"})
    assert create("grape", {"join": "open", "max_rounds": "9"}).params.max_rounds == 9


def test_seeded_runs_reproduce() -> None:
    p = generate(40, 20, 1, 1, seed=4)
    a, b = run(p, "ring", seed=3), run(p, "ring", seed=3)
    assert a.allocation.task.tolist() == b.allocation.task.tolist()
    assert (a.rounds, a.communication_bytes) == (b.rounds, b.communication_bytes)


# ---------------------------------------------------------------- the decision step
def decide_on(
    problem: Problem, params: GrapeParams, shared: np.ndarray, own: np.ndarray
) -> np.ndarray:
    """One decision step of a run whose robots all share the version ``shared`` of the
    partition, robot ``i``'s own entry being ``own[i]``."""
    n = problem.n_robots
    eng = Engine(n_robots=n, n_tasks=problem.n_tasks, n_services=1)
    state = _GrapeRun(problem, params, engine=eng, rng=np.random.default_rng(0))
    vid = state.store.add(shared.astype(np.int64))
    state.r_ver[:] = vid
    state.r_counted[:] = shared
    state.r_own[:] = own
    return state.decide()


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(2, 25),
    m=st.integers(1, 6),
    seed=st.integers(0, 10_000),
    policy=st.sampled_from(POLICIES),
)
def test_decision_moves_exactly_the_robots_with_a_profitable_deviation(
    n: int, m: int, seed: int, policy: tuple[str, str]
) -> None:
    """One decision step on a shared random belief agrees with the independent checker."""
    rng = np.random.default_rng(seed)
    sizes = rng.integers(1, 5, m)
    p = one_service(sizes.tolist(), rng.integers(1, 51, m).tolist(), n)
    belief = rng.integers(-1, m, n)
    join, reward = policy
    params = GrapeParams(join=join, reward=reward)  # type: ignore[arg-type]
    choice = decide_on(p, params, belief, belief)
    devs = {d.robot: d for d in nash_deviations(p, belief, reward=reward, join=join)}
    assert set(np.flatnonzero(choice != belief).tolist()) == set(devs)
    counts = np.bincount(belief[belief >= 0], minlength=m)
    for i, d in devs.items():
        here, there = int(belief[i]), int(choice[i])
        cur = (
            0.0
            if here == -1
            else member_reward(p.utilities[here], sizes[here], counts[here], reward)
        )
        new = (
            0.0
            if there == -1
            else member_reward(p.utilities[there], sizes[there], counts[there] + 1, reward)
        )
        assert math.isclose(new - cur, d.gain, rel_tol=1e-9, abs_tol=1e-9)
    # a robot whose own entry was changed since the shared version (it just moved)
    j, moved_to = int(rng.integers(n)), int(rng.integers(-1, m))
    own = belief.copy()
    own[j] = moved_to
    choice = decide_on(p, params, belief, own)
    patched = belief.copy()
    patched[j] = moved_to
    wants = {d.robot for d in nash_deviations(p, patched, reward=reward, join=join)}
    assert (choice[j] != moved_to) == (j in wants)


def test_beliefs_are_shared_not_copied_on_the_complete_network() -> None:
    p = generate(60, 20, 1, 1, seed=2)
    eng = Engine(n_robots=60, n_tasks=p.n_tasks, n_services=1)
    res = Grape().run(p, engine=eng, rng=np.random.default_rng(0))
    assert res.extras["max_distinct_beliefs"] <= 2


def test_cli_solve_on_a_geometric_topology(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    save_problem(generate(120, 10, 1, 1, seed=3), path)
    parse_topology("geometric:0.2", 120, np.random.default_rng(0))  # connected at this size
    res = CliRunner().invoke(
        app, ["solve", str(path), "--algorithm", "grape", "--json", "--topology", "geometric:0.2"]
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["status"] == "ok" and out["topology"] == "geometric:0.2"
    assert out["transmissions"] == out["messages"] and out["round_cap_hit"] is False


# ---------------------------------------------------------------- the checker itself
def test_stability_checker_by_hand() -> None:
    p = one_service([2, 1], [10, 4], 3)
    # [0, 0, 1]: members of task 0 earn 5, task 1 robot earns 4 * e^0 / 1 = 4;
    # moving the task-1 robot to task 0 gives 10/2 * e^(1 - 3/2) = 3.03 < 4: stable
    assert is_nash_stable(p, [0, 0, 1])
    devs = nash_deviations(p, [0, 0, 0])  # 10/2 e^(-1/2) = 3.03 < task 1 alone 4
    assert [(d.robot, d.to_task) for d in devs] == [(0, 1), (1, 1), (2, 1)]
    assert math.isclose(devs[0].gain, 4 - 5 * math.exp(-0.5))
    # open: a full coalition cannot be joined
    assert nash_deviations(p, [-1, 0, 0], join="open")[0].to_task == 1
    assert is_nash_stable(p, [0, 0, 1], join="open")
    solo = one_service([1], [10], 2)  # the void robot would share: 10 e^(-1) = 3.7 > 0
    assert is_nash_stable(solo, [0, -1], join="open")
    assert not is_nash_stable(solo, [0, -1], join="any")
    # marginal: the void beats an over-full coalition
    # (10 * 2 / e - 10 = -2.64 each: both would rather leave)
    assert [d.to_task for d in nash_deviations(solo, [0, 0], reward="marginal")] == [-1, -1]
    assert is_nash_stable(solo, [0, -1], reward="marginal")
    with pytest.raises(ValueError, match="one service type"):
        nash_deviations(generate(20, 20, 2, 2, seed=1), np.full(20, -1))


def test_runs_unchanged_on_a_lossy_delaying_channel() -> None:
    """The channel hook: GRAPE itself is untouched when messages are lost or late."""
    from coalform.allocation import check
    from coalform.network import Batch, Channel

    class Flaky(Channel):
        def transmit(self, batch: Batch, round: int) -> list[tuple[int, Batch]]:
            late = (batch.src % 3 == 0) & (round % 2 == 0)
            lost = (batch.src % 3 == 1) & (round % 3 == 0)
            return [(round, batch.select(~late & ~lost)), (round + 1, batch.select(late))]

    p = generate(30, 20, 1, 1, seed=8)
    eng = Engine(n_robots=30, n_tasks=p.n_tasks, n_services=1, channel=Flaky())
    res = Grape(Grape.Params(max_rounds=2000)).run(p, engine=eng, rng=np.random.default_rng(1))
    assert check(p, res.allocation).feasible and not res.round_cap_hit
    assert eng.stats().messages == 30 * eng.stats().rounds  # lost messages are still counted


# ---------------------------------------------------------------- a literal reference version
def reference_grape(
    problem: Problem, neighbours: list[list[int]], join: str, reward: str, rng: np.random.Generator
) -> tuple[list[int], int]:
    """GRAPE exactly as algorithms.md states it, one robot at a time, full belief copies."""
    n, m = problem.n_robots, problem.n_tasks
    util = [float(u) for u in problem.utilities]
    need = [int(x) for x in problem.task_sizes]
    belief = [[-1] * n for _ in range(n)]
    r = [0] * n
    s = [float(x) for x in rng.random(n)]
    rounds = 0
    while True:
        rounds += 1
        movers = []
        for i in range(n):  # 1. decision on the robot's own belief
            size = [sum(1 for k in range(n) if k != i and belief[i][k] == j) for j in range(m)]
            here = belief[i][i]
            cur = (
                0.0 if here == -1 else member_reward(util[here], need[here], size[here] + 1, reward)
            )
            best_v, best_j = -math.inf, -1
            for j in range(m):
                if j == here or (join == "open" and size[j] >= need[j]):
                    continue
                v = member_reward(util[j], need[j], size[j] + 1, reward)
                if v > best_v:
                    best_v, best_j = v, j
            if here != -1 and best_v < 0:
                best_v, best_j = 0.0, -1
            if best_v > -math.inf and best_v - cur > 1e-9 * max(1.0, abs(cur)):
                movers.append((i, best_j))
        fresh = rng.random(len(movers))
        for (i, j), stamp in zip(movers, fresh, strict=True):
            belief[i][i] = j
            r[i] += 1
            s[i] = float(stamp)
        sent = [(r[i], s[i], list(belief[i])) for i in range(n)]  # 2. broadcast
        satisfied = [True] * n
        for i in range(n):  # 3. mutex on the pre-step states
            heard = [sent[k] for k in neighbours[i]]
            if not heard:
                continue
            top = max(heard, key=lambda msg: (msg[0], msg[1]))
            if (top[0], top[1]) > (sent[i][0], sent[i][1]):
                if top[2] != belief[i]:
                    satisfied[i] = False
                r[i], s[i], belief[i] = top[0], top[1], list(top[2])
        if not movers and all(satisfied):
            return [belief[i][i] for i in range(n)], rounds


@pytest.mark.parametrize("spec", ["complete", "ring", "grid", "small-world:4,0.3"])
@pytest.mark.parametrize(("join", "reward"), POLICIES)
def test_fast_grape_equals_the_literal_reference(spec: str, join: str, reward: str) -> None:
    for seed in range(3):
        p = generate(18, [10, 20, 50][seed], 1, 1, seed=seed + 40)
        topo = parse_topology(spec, p.n_robots, np.random.default_rng(seed))
        if topo.complete:
            nbrs = [[k for k in range(p.n_robots) if k != i] for i in range(p.n_robots)]
        else:
            nbrs = [sorted(topo.graph.neighbors(i)) for i in range(p.n_robots)]
        want_task, want_rounds = reference_grape(p, nbrs, join, reward, np.random.default_rng(seed))
        eng = Engine(n_robots=p.n_robots, n_tasks=p.n_tasks, n_services=1, topology=topo)
        algo = Grape(Grape.Params(join=join, reward=reward))  # type: ignore[arg-type]
        res = algo.run(p, engine=eng, rng=np.random.default_rng(seed))
        assert res.allocation.task.tolist() == want_task
        assert eng.stats().rounds == want_rounds


# ---------------------------------------------------------------- declared work
class _WorkSpy(Engine):
    """An engine that records the work every compute block declares."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self.declared: list[np.ndarray | None] = []

    def compute(self, kind, work=None):  # type: ignore[no-untyped-def, override]
        self.declared.append(None if work is None else np.asarray(work, dtype=float))
        return super().compute(kind, work)


@pytest.mark.parametrize("spec", ["complete", "ring"])
def test_work_is_declared_per_acting_robot(spec: str) -> None:
    """Decision and scan: one entry per robot (the scan weighted by its degree); adoption: one
    per adopter, however many distinct beliefs the simulation computed."""
    p = generate(30, 20, 1, 1, seed=5)
    topo = parse_topology(spec, 30, np.random.default_rng(0))
    eng = _WorkSpy(n_robots=30, n_tasks=p.n_tasks, n_services=1, topology=topo)
    state = _GrapeRun(p, GrapeParams(), engine=eng, rng=np.random.default_rng(0))
    for _ in range(4):
        eng.declared.clear()
        state.decide_and_move()
        assert [len(w) for w in eng.declared if w is not None] == [30, 30]
        assert all(w is not None and (w == 1).all() for w in eng.declared)
        batch = state.broadcast()
        before = (state.r_evo.copy(), state.r_stamp.copy())
        eng.declared.clear()
        state.mutex(batch)
        adopters = int(((state.r_evo != before[0]) | (state.r_stamp != before[1])).sum())
        scan = eng.declared[0]
        assert scan is not None and scan.tolist() == topo.degree().tolist()
        assert [len(w) for w in eng.declared[1:] if w is not None] == (
            [adopters] if adopters else []
        )


# ---------------------------------------------------------------- copy-on-write beliefs
def cow_state(
    problem: Problem, topo_spec: str, data: st.DataObject, params: GrapeParams
) -> tuple[_GrapeRun, Engine]:
    """A run state whose robots hold random beliefs spread over a few shared versions, with
    their own entries patched (as after a decision step), random (r, s)."""
    n, m = problem.n_robots, problem.n_tasks
    topo = parse_topology(topo_spec, n, np.random.default_rng(0))
    eng = Engine(n_robots=n, n_tasks=m, n_services=1, topology=topo)
    state = _GrapeRun(problem, params, engine=eng, rng=np.random.default_rng(0))
    # few distinct task values make coincident beliefs (the sharing cases) frequent
    task = st.integers(-1, data.draw(st.integers(0, m - 1), label="tasks used"))
    versions = data.draw(
        st.lists(st.lists(task, min_size=n, max_size=n), min_size=1, max_size=4), label="versions"
    )
    vids = [state.store.add(np.array(v, dtype=np.int64)) for v in versions]
    which = data.draw(st.lists(st.integers(0, len(vids) - 1), min_size=n, max_size=n))
    state.r_ver[:] = [vids[k] for k in which]
    state.r_counted[:] = [versions[k][i] for i, k in enumerate(which)]
    moved = data.draw(st.lists(st.booleans(), min_size=n, max_size=n), label="moved")
    own = data.draw(st.lists(task, min_size=n, max_size=n), label="own")
    state.r_own[:] = np.where(moved, own, state.r_counted)
    # robots that adopted another's belief (then maybe moved): the sharing cases of a real run
    robot = st.integers(0, n - 1)
    for j, i, moves in data.draw(st.lists(st.tuples(robot, robot, st.booleans())), label="copies"):
        arr = state.belief(j)
        state.r_ver[i] = state.store.add(arr)
        state.r_counted[i] = arr[i]
        state.r_own[i] = data.draw(task) if moves else arr[i]
    state.r_evo[:] = data.draw(st.lists(st.integers(0, 3), min_size=n, max_size=n), label="r")
    state.r_stamp[:] = np.random.default_rng(data.draw(st.integers(0, 99))).random(n)
    state.r_satisfied[:] = True
    return state, eng


def plain_mutex(
    beliefs: list[list[int]], r: list[int], s: list[float], neighbours: list[list[int]]
) -> tuple[list[list[int]], list[int], list[float], list[bool]]:
    """Step 3 on full belief copies: adopt the best heard (r, s) if it beats one's own."""
    sent = [(r[i], s[i], list(beliefs[i])) for i in range(len(r))]
    out_b, out_r, out_s = [list(b) for b in beliefs], list(r), list(s)
    satisfied = [True] * len(r)
    for i, nbrs in enumerate(neighbours):
        if not nbrs:
            continue
        top = max((sent[k] for k in nbrs), key=lambda msg: (msg[0], msg[1]))
        if (top[0], top[1]) > (sent[i][0], sent[i][1]):
            satisfied[i] = top[2] == beliefs[i]
            out_r[i], out_s[i], out_b[i] = top[0], top[1], list(top[2])
    return out_b, out_r, out_s, satisfied


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 14),
    m=st.integers(1, 5),
    topo_spec=st.sampled_from(["complete", "ring", "path", "grid"]),
    data=st.data(),
)
def test_copy_on_write_mutex_equals_plain_belief_copies(
    n: int, m: int, topo_spec: str, data: st.DataObject
) -> None:
    p = one_service([1] * m, list(range(1, m + 1)), n)
    state, eng = cow_state(p, topo_spec, data, GrapeParams())
    beliefs = [state.belief(i).tolist() for i in range(n)]
    topo = eng.topology
    nbrs = [
        [k for k in range(n) if k != i] if topo.complete else sorted(topo.graph.neighbors(i))
        for i in range(n)
    ]
    want_b, want_r, want_s, want_sat = plain_mutex(
        beliefs, state.r_evo.tolist(), state.r_stamp.tolist(), nbrs
    )
    state.mutex(state.broadcast())
    state.store.prune(state.r_ver)
    assert [state.belief(i).tolist() for i in range(n)] == want_b
    assert state.r_evo.tolist() == want_r and state.r_stamp.tolist() == want_s
    assert state.r_satisfied.tolist() == want_sat
    # the invariant the decision step relies on: counted[i] is robot i's entry in its version
    for i in range(n):
        assert state.r_counted[i] == state.store.arrays[int(state.r_ver[i])][i]
        assert (
            state.store.counts[int(state.r_ver[i])].tolist()
            == np.bincount(state.store.arrays[int(state.r_ver[i])] + 1, minlength=m + 1)[
                1:
            ].tolist()
        )


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(2, 14),
    m=st.integers(1, 5),
    policy=st.sampled_from(POLICIES),
    data=st.data(),
)
def test_copy_on_write_decision_equals_each_robots_own_belief(
    n: int, m: int, policy: tuple[str, str], data: st.DataObject
) -> None:
    """With beliefs spread over several versions and stale own entries, every robot decides
    exactly as the independent checker says it should on its own plain belief."""
    sizes = data.draw(st.lists(st.integers(1, 4), min_size=m, max_size=m), label="sizes")
    utils = data.draw(st.lists(st.integers(1, 50), min_size=m, max_size=m), label="utils")
    p = one_service(sizes, utils, n)
    join, reward = policy
    params = GrapeParams(join=join, reward=reward)  # type: ignore[arg-type]
    state, _ = cow_state(p, "complete", data, params)
    choice = state.decide()
    for i in range(n):
        belief = state.belief(i)
        dev = [
            d
            for d in nash_deviations(p, belief, reward=reward, join=join)  # type: ignore[arg-type]
            if d.robot == i
        ]
        assert (choice[i] != belief[i]) == bool(dev)
        if dev:
            counts = np.bincount(belief[belief >= 0], minlength=m)
            here, there = int(belief[i]), int(choice[i])
            cur = (
                0.0 if here == -1 else member_reward(utils[here], sizes[here], counts[here], reward)
            )  # type: ignore[arg-type]
            new = (
                0.0
                if there == -1
                else member_reward(utils[there], sizes[there], counts[there] + 1, reward)  # type: ignore[arg-type]
            )
            assert math.isclose(new - cur, dev[0].gain, rel_tol=1e-9, abs_tol=1e-9)


# ---------------------------------------------------------------- what each policy guarantees
@st.composite
def achievable_partition(draw: st.DrawFn) -> tuple[Problem, np.ndarray]:
    """A one-service mission with sum n_j <= n and an arbitrary partition of its robots."""
    sizes = draw(st.lists(st.integers(1, 4), min_size=1, max_size=5))
    n = sum(sizes) + draw(st.integers(0, 3))
    utils = draw(st.lists(st.integers(1, 50), min_size=len(sizes), max_size=len(sizes)))
    tasks = draw(st.lists(st.integers(-1, len(sizes) - 1), min_size=n, max_size=n))
    return one_service(sizes, utils, n), np.array(tasks)


def exact(problem: Problem, task: np.ndarray) -> bool:
    counts = np.bincount(task[task >= 0], minlength=problem.n_tasks)
    return bool((counts == problem.task_sizes).all())


@settings(max_examples=150, deadline=None)
@given(case=achievable_partition(), join=st.sampled_from(["any", "open"]))
def test_marginal_every_nash_stable_partition_staffs_every_task_exactly(
    case: tuple[Problem, np.ndarray], join: str
) -> None:
    problem, task = case
    stable = is_nash_stable(problem, task, reward="marginal", join=join)  # type: ignore[arg-type]
    assert not stable or exact(problem, task)


def test_open_with_equal_share_has_stable_partitions_that_are_not_exact() -> None:
    """The claim the docs used to make is false: under open + equal-share an over-full
    coalition can be Nash stable. GRAPE from the void still never builds one."""
    p = one_service([1, 1], [50, 2], 2)
    assert 50 * math.exp(1 - 2) > 2  # sharing task 0 beats task 1 alone
    assert is_nash_stable(p, [0, 0], join="open") and not exact(p, np.array([0, 0]))
    assert not is_nash_stable(p, [0, 0], reward="marginal", join="open")
    out = solve(p, "grape-paper")
    assert sorted(out.allocation.task.tolist()) == [0, 1] and out.percent_utility == 100


@settings(max_examples=12, deadline=None)
@given(
    n=st.integers(10, 40),
    percent=st.sampled_from([10, 25, 50]),
    gen_seed=st.integers(0, 10_000),
    topology=st.sampled_from(["complete", "ring", "grid", "small-world:4,0.3"]),
    reward=st.sampled_from(["equal-share", "marginal"]),
)
def test_open_from_the_void_staffs_every_task_exactly_on_any_topology(
    n: int, percent: int, gen_seed: int, topology: str, reward: str
) -> None:
    problem = generate(n, percent, 1, 1, seed=gen_seed)
    out = run(problem, topology, seed=gen_seed, join="open", reward=reward)
    assert out.message == "Nash stable" and exact(problem, out.allocation.task)
    assert out.percent_utility == 100


def test_grape_paper_is_grape_with_join_open() -> None:
    algo = create("grape-paper")
    assert algo.name == "grape-paper" and isinstance(algo, Grape)
    assert (algo.params.join, algo.params.reward) == ("open", "equal-share")
    assert create("grape").params.join == "any"
    assert create("grape-paper", {"join": "any"}).params.join == "any"
    assert algo.describe()["params"]["join"]["default"] == "open"
    for seed in range(3):
        p = generate(60, [10, 50, 25][seed], 1, 1, seed=seed)
        a = solve(p, "grape-paper", seed=seed)
        b = run(p, seed=seed, join="open")
        assert a.allocation.task.tolist() == b.allocation.task.tolist()
        assert (a.rounds, a.communication_bytes) == (b.rounds, b.communication_bytes)
        assert a.percent_utility == 100 and a.rounds <= 1.1 * p.n_robots + 1


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"tolerance": "nan"}, "tolerance"),
        ({"tolerance": "inf"}, "tolerance"),
        ({"tolerance": "-1e-9"}, "tolerance"),
        ({"tolerance": "1"}, "tolerance"),
        ({"max_rounds": "-3"}, "max_rounds"),
        ({"max_rounds": "2.5"}, "max_rounds"),
    ],
)
def test_numeric_parameters_are_finite_and_in_range(options: dict[str, str], match: str) -> None:
    for name in ("grape", "grape-paper"):
        with pytest.raises(InvalidParameterError, match=match):
            create(name, options)


def test_params_are_checked_when_built_directly() -> None:
    with pytest.raises(ValueError, match="join"):
        GrapeParams(join="closed")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_rounds"):
        GrapeParams(max_rounds=True)
    with pytest.raises(ValueError, match="tolerance"):
        GrapeParams(tolerance=float("nan"))
    assert GrapeParams(tolerance=0).tolerance == 0
